//! The simulated endoscope inside egui's frame: what the video panel keeps
//! of it (`SimView`) and the paint callback that draws it, when due, in the
//! callback's `prepare`, and places it in the panel.

use crate::ui::endoscope::{EndoscopeRenderer, Output, Placement};
use crate::ui::gpu_timing::CallbackCosts;
use nalgebra::Isometry3;
use std::time::Instant;

/// The simulated endoscope: its renderer lives in egui's callback
/// resources and draws, when due, inside egui's own frame (a paint
/// callback's `prepare`), into a texture registered with egui.
pub(crate) struct SimView {
    pub(crate) rs: egui_wgpu::RenderState,
    /// The image drawn last (of the renderer's two).
    pub(crate) current: usize,
    pub(crate) last_pose: Option<Isometry3<f64>>,
    pub(crate) last_render: Option<Instant>,
    /// The size of the image drawn last.
    pub(crate) last_size: Option<[u32; 2]>,
}

/// A new simulated image: the phantom, the camera pose, the optics, and
/// which of the renderer's two images to draw into.
pub(crate) type SimDraw = (
    std::sync::Arc<dissector_core::phantom::Phantom>,
    Isometry3<f64>,
    crate::config::video::EndoscopeSettings,
    usize,
);

/// Each frame: where the image sits; when due, a new image to draw first.
pub(crate) struct SimCallback {
    pub(crate) draw: Option<SimDraw>,
    pub(crate) placement: Placement,
}

impl egui_wgpu::CallbackTrait for SimCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _sd: &egui_wgpu::ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        res: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let mut cost = None;
        if let Some(r) = res.get_mut::<EndoscopeRenderer>() {
            let gpu_ms = r.timer.as_mut().map(|t| {
                t.collect(device, queue);
                t.take_ms()
            });
            let mut cpu_ms = None;
            if let Some((phantom, pose, settings, which)) = &self.draw {
                // the frame budget may have chosen another size: new
                // images, drawn now (a size changes only with a draw)
                let began = Instant::now();
                r.ensure_target(device, settings);
                r.encode(device, queue, encoder, phantom, pose, settings, Output::Image, *which);
                cpu_ms = Some(began.elapsed().as_secs_f64() * 1e3);
            }
            r.place(queue, &self.placement);
            cost = Some((gpu_ms, cpu_ms));
        }
        if let (Some((gpu_ms, cpu_ms)), Some(c)) = (cost, res.get_mut::<CallbackCosts>()) {
            c.endoscope.record(gpu_ms, cpu_ms);
        }
        Vec::new()
    }
    fn paint(&self, _info: egui::PaintCallbackInfo, pass: &mut wgpu::RenderPass<'static>, res: &egui_wgpu::CallbackResources) {
        if let Some(r) = res.get::<EndoscopeRenderer>() {
            r.paint(pass);
        }
    }
}

//! The 3D view: the tube the model predicts from the commanded joints, the
//! ghost of the measured ones, the tip frame, camera frustum and target,
//! the phantom and the workspace boundary, drawn by `scene_renderer` inside
//! egui's frame through a paint callback.

use crate::control::contract::Snapshot;
use crate::ui::scene::{self, OrbitCamera, Scene};
use crate::ui::scene_renderer::{SceneRenderer, sample_count};
use crate::ui::style::GREY;
use dissector_core::Robot;
use dissector_core::kinematics::Section;
use dissector_core::workspace::OutlineSegment;
use egui::Color32;
use std::sync::{Arc, OnceLock};

/// The view's state (its camera, what it shows) and its renderer's place.
pub struct View3d {
    robot: Robot,
    camera: OrbitCamera,
    has_3d: bool,
    pub show_ghost: bool,
    pub show_phantom: bool,
    pub show_workspace: bool,
    /// The workspace boundary in (r, z), computed once in the background.
    outline: Arc<OnceLock<Vec<OutlineSegment>>>,
    /// The phantom's translucent mesh, built once.
    phantom_mesh: Vec<scene::Vertex>,
    /// The simulated endoscope's field of view (its frustum).
    fov_rad: f64,
    /// Resolution of the view's image relative to the screen (the frame
    /// budget's choice, `ui::budget`).
    view_scale: f32,
    /// What the last image shows: the scene, the camera, its size. The same
    /// again is not drawn again; the last image is shown.
    drawn: Option<(Scene, OrbitCamera, (u32, u32))>,
    /// Images drawn, frames shown (for the frame statistics).
    pub renders: u64,
    /// The measured joints the ghost shows: moved only when the measurement
    /// moved more than the view can show.
    ghost: Option<dissector_core::Joints>,
}

impl View3d {
    /// The view of `robot` in `phantom`; its renderer goes into egui's
    /// callback resources when there is a wgpu renderer.
    #[must_use]
    pub fn new(
        robot: Robot,
        wgpu: Option<&egui_wgpu::RenderState>,
        phantom: &dissector_core::phantom::Phantom,
        fov_rad: f64,
        show_phantom: bool,
    ) -> Self {
        let mut phantom_scene = Scene::default();
        phantom_scene.phantom(phantom);
        let view_scale = 1.0;
        let has_3d = if let Some(rs) = wgpu {
            let samples = sample_count(&rs.adapter);
            let r = SceneRenderer::new(&rs.device, samples, Some(rs.target_format));
            rs.renderer.write().callback_resources.insert(r);
            true
        } else {
            false
        };
        Self {
            robot,
            camera: OrbitCamera::default(),
            has_3d,
            show_ghost: true,
            show_phantom,
            show_workspace: false,
            outline: Arc::default(),
            phantom_mesh: phantom_scene.backdrop,
            fov_rad,
            view_scale,
            drawn: None,
            renders: 0,
            ghost: None,
        }
    }

    /// The camera the view looks through.
    #[must_use]
    pub fn camera(&self) -> OrbitCamera {
        self.camera
    }

    /// The view's image at `scale` of the screen's pixels (linear).
    pub fn set_resolution(&mut self, scale: f32) {
        self.view_scale = scale.clamp(0.1, 1.0);
    }

    /// The view's image size at its present resolution, pixels.
    #[must_use]
    pub fn image_size(&self) -> Option<(u32, u32)> {
        self.drawn.as_ref().map(|d| d.2)
    }

    /// The workspace boundary on or off; the first time on, it is computed
    /// on its own thread (about a second; the view shows it once ready).
    pub fn workspace_checkbox(&mut self, ui: &mut egui::Ui) {
        if ui.checkbox(&mut self.show_workspace, "Workspace boundary").changed() && self.show_workspace && self.outline.get().is_none() {
            let (robot, slot) = (self.robot.clone(), self.outline.clone());
            let _ = std::thread::Builder::new().name("workspace".into()).spawn(move || {
                let opts = dissector_core::workspace::WorkspaceOptions {
                    samples_per_axis: 12,
                    cell_mm: 0.5,
                };
                // a partial phi_p range has no solid of revolution to draw
                if let Ok(o) = dissector_core::workspace::workspace_outline(&robot, &opts) {
                    let _ = slot.set(o);
                }
            });
        }
    }
}

impl View3d {
    /// The scene of snapshot `s`: the commanded tube (the measured one
    /// where nothing is commanded), its tip frame and camera frustum, the
    /// measured ghost, the tip target, the phantom, the workspace boundary.
    pub fn scene(&self, s: &Snapshot) -> Scene {
        let mut scene = Scene::default();
        scene.grid(-18.0);
        // rigid shaft behind the base
        scene.line(
            nalgebra::Point3::new(0.0, 0.0, -25.0),
            nalgebra::Point3::origin(),
            [0.5, 0.5, 0.55, 1.0],
        );
        let radius = |sec: Section| match sec {
            Section::Proximal => self.robot.proximal.diameter_mm() / 2.0,
            Section::Distal => self.robot.distal.diameter_mm() / 2.0,
            Section::Tool => 0.4,
        };
        let color = |sec: Section| match sec {
            Section::Proximal => scene::PROXIMAL_COLOR,
            Section::Distal => scene::DISTAL_COLOR,
            Section::Tool => scene::TOOL_COLOR,
        };
        if let Some(c) = s.device.commanded.or(s.device.measured) {
            scene.tube(&self.robot.backbone(&c, 0.8), radius, color, false);
            let f = self.robot.forward(&c);
            scene.axes(&f.base_from_tip, 6.0);
            scene.frustum(&f.base_from_tip, self.fov_rad, 10.0);
        }
        if self.show_ghost
            && let Some(m) = self.ghost
        {
            scene.tube(
                &self.robot.backbone(&m, 0.8),
                |sec| radius(sec) * 1.12,
                |_| scene::GHOST_COLOR,
                true,
            );
        }
        if let Some(t) = s.target_in_base {
            scene.marker(t, 2.5, [1.0, 0.3, 0.9, 1.0]);
        }
        if self.show_phantom {
            scene.backdrop.extend_from_slice(&self.phantom_mesh);
            if let Some(c) = s.clearance.filter(|c| c.contact()) {
                scene.marker(c.point_in_base, 3.0, [1.0, 0.2, 0.2, 1.0]);
            }
        }
        if let Some(outline) = self.outline.get().filter(|_| self.show_workspace) {
            // the (r, z) boundary revolved: twelve meridians
            let c = [0.45, 0.8, 0.55, 0.35];
            for k in 0..12 {
                let a = f64::from(k) / 12.0 * std::f64::consts::TAU;
                let (ca, sa) = (a.cos(), a.sin());
                for seg in outline {
                    let p = |(r, z): (f64, f64)| nalgebra::Point3::new(r * ca, r * sa, z);
                    scene.line(p(seg[0]), p(seg[1]), c);
                }
            }
        }
        scene
    }

    /// The view in all the space `ui` has: drag to orbit, right-drag to pan,
    /// wheel to zoom.
    pub fn show(&mut self, ui: &mut egui::Ui, s: &Snapshot) {
        let (rect, response) = ui.allocate_exact_size(ui.available_size(), egui::Sense::click_and_drag());
        if response.dragged_by(egui::PointerButton::Primary) {
            let d = response.drag_delta();
            self.camera.orbit(f64::from(d.x), f64::from(d.y));
        }
        if response.dragged_by(egui::PointerButton::Secondary) || response.dragged_by(egui::PointerButton::Middle) {
            let d = response.drag_delta();
            self.camera.pan(f64::from(d.x), f64::from(d.y));
        }
        if response.hovered() {
            let scroll = ui.input(|i| i.smooth_scroll_delta.y);
            if scroll != 0.0 {
                self.camera.zoom((-f64::from(scroll) * 0.002).exp());
            }
        }
        if !self.has_3d {
            ui.painter().rect_filled(rect, 0.0, Color32::from_rgb(18, 20, 26));
            ui.painter().text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "3D view needs the wgpu renderer",
                egui::FontId::proportional(16.0),
                GREY,
            );
            return;
        }
        let ppp = ui.ctx().pixels_per_point() * self.view_scale;
        let size = (
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        );
        // drawn only when something it shows changed (the pose, the camera,
        // the size, a display option: they all end in the scene or here)
        self.ghost = match (self.ghost, s.device.measured) {
            (Some(g), Some(m)) if !moved(&g, &m) => Some(g),
            (_, m) => m,
        };
        let scene = self.scene(s);
        let same = self
            .drawn
            .as_ref()
            .is_some_and(|(sc, cam, sz)| *sz == size && *cam == self.camera && *sc == scene);
        let cb = SceneCallback {
            scene: if same {
                None
            } else {
                self.renders += 1;
                self.drawn = Some((scene.clone(), self.camera, size));
                Some(scene)
            },
            camera: self.camera,
            size,
        };
        ui.painter().add(egui_wgpu::Callback::new_paint_callback(rect, cb));
        ui.painter().text(
            rect.left_bottom() + egui::vec2(8.0, -8.0),
            egui::Align2::LEFT_BOTTOM,
            "grid 5 mm · drag: orbit · right-drag: pan · wheel: zoom",
            egui::FontId::proportional(12.0),
            GREY,
        );
    }
}

/// Whether measured joints `new` differ from those shown by more than the
/// view can show (0.02 mm, 0.002 rad: a tenth of a millimetre at the tip):
/// within that, the encoders' noise does not redraw a still tube.
fn moved(shown: &dissector_core::Joints, new: &dissector_core::Joints) -> bool {
    let d = (shown.to_vector() - new.to_vector()).abs();
    d[0] > 0.02 || d[1] > 0.02 || d[3] > 0.02 || d[4] > 0.02 || d[2] > 0.002 || d[5] > 0.002
}

struct SceneCallback {
    /// `None`: nothing changed, the last image is shown again.
    scene: Option<Scene>,
    camera: OrbitCamera,
    size: (u32, u32),
}

impl egui_wgpu::CallbackTrait for SceneCallback {
    fn prepare(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        _sd: &egui_wgpu::ScreenDescriptor,
        encoder: &mut wgpu::CommandEncoder,
        res: &mut egui_wgpu::CallbackResources,
    ) -> Vec<wgpu::CommandBuffer> {
        let mut cost = None;
        if let Some(r) = res.get_mut::<SceneRenderer>() {
            let gpu_ms = r.timer.as_mut().map(|t| {
                t.collect(device, queue);
                t.take_ms()
            });
            let mut cpu_ms = None;
            if let Some(scene) = &self.scene {
                let began = std::time::Instant::now();
                r.render(device, queue, encoder, scene, &self.camera, self.size);
                cpu_ms = Some(began.elapsed().as_secs_f64() * 1e3);
            }
            cost = Some((gpu_ms, cpu_ms));
        }
        if let (Some((gpu_ms, cpu_ms)), Some(c)) = (cost, res.get_mut::<crate::ui::gpu_timing::CallbackCosts>()) {
            c.view3d.record(gpu_ms, cpu_ms);
        }
        Vec::new()
    }
    fn paint(&self, _info: egui::PaintCallbackInfo, pass: &mut wgpu::RenderPass<'static>, res: &egui_wgpu::CallbackResources) {
        if let Some(r) = res.get::<SceneRenderer>() {
            r.blit(pass);
        }
    }
}

//! The teleoperation screen (eframe, wgpu renderer).
//!
//! The UI thread only draws the latest control snapshot and sends intents;
//! it never waits on the robot.

use crate::control::{
    self, ControlConfig, ControlPort, Controller, InputSample, InputSource, Intent, Mode, SegmentSel, Severity, Snapshot,
};
use crate::scene::{self, OrbitCamera, Scene, SceneRenderer};
use dissector_core::kinematics::Section;
use dissector_core::{IkStatus, Robot};
use dissector_device::link::LinkState;
use egui::{Color32, RichText};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

pub struct Options {
    /// The device: demo mode (the simulated unit) when its transport is `Sim`.
    pub device: crate::config::DeviceConfig,
    /// Print the screen's frame rate to stderr every 10 s.
    pub frame_stats: bool,
    /// Record the session into this folder.
    pub record_dir: Option<std::path::PathBuf>,
}

/// The console window.
pub struct ConsoleApp {
    control: Box<dyn ControlPort>,
    robot: Robot,
    camera: OrbitCamera,
    has_3d: bool,
    show_ghost: bool,
    frames: std::collections::VecDeque<Instant>,
    last: Option<Arc<Snapshot>>,
    /// Smoothed time to build a frame's UI, ms.
    ui_ms: f64,
    /// The on-screen deadman button is held.
    deadman_button: bool,
    /// The workspace boundary in (r, z), computed once in the background.
    outline: Arc<std::sync::OnceLock<Vec<dissector_core::workspace::OutlineSegment>>>,
    show_workspace: bool,
    /// Frame counting for `--frame-stats`: (window start, frames in it).
    frame_stats: Option<(Instant, u32)>,
    video: crate::video_view::VideoPanel,
    /// The phantom's translucent mesh, built once.
    phantom_mesh: Vec<scene::Vertex>,
    show_phantom: bool,
    validation: crate::validation_view::ValidationPanel,
    calibration: crate::calibration_view::CalibrationWindow,
    fov_rad: f64,
    /// Resolution of the 3D view's image relative to the screen.
    view_scale: f32,
    /// SIGINT/SIGTERM: close the window as the close button would.
    stop: Option<crate::signals::StopRequest>,
}

impl ConsoleApp {
    /// A console over `control`; `wgpu` is the renderer's state when there is one.
    #[must_use]
    pub fn new(control: Box<dyn ControlPort>, robot: Robot, wgpu: Option<&egui_wgpu::RenderState>) -> Self {
        let start = Instant::now();
        let clock: crate::video::Clock = Arc::new(move || start.elapsed().as_micros() as u64);
        Self::with_video(control, robot, wgpu, crate::config::VideoConfig::default(), true, clock)
    }

    /// A console whose video panel follows `video` (`demo`: the simulated
    /// endoscope unless configured otherwise; the phantom drawn and measured).
    #[must_use]
    pub fn with_video(
        control: Box<dyn ControlPort>,
        robot: Robot,
        wgpu: Option<&egui_wgpu::RenderState>,
        video: crate::config::VideoConfig,
        demo: bool,
        clock: crate::video::Clock,
    ) -> Self {
        let mut phantom_scene = Scene::default();
        phantom_scene.phantom(&video.phantom);
        let fov_rad = video.simulated.fov_deg.to_radians();
        let panel = crate::video_view::VideoPanel::new(video, demo, clock, wgpu);
        // A software rasteriser draws the 3D view at half resolution (a
        // quarter of the pixels), scaled up: it is the secondary view.
        let view_scale = if wgpu.is_some_and(|rs| rs.adapter.get_info().device_type == wgpu::DeviceType::Cpu) {
            0.5
        } else {
            1.0
        };
        let has_3d = if let Some(rs) = wgpu {
            let samples = scene::sample_count(&rs.adapter);
            let r = SceneRenderer::new(&rs.device, samples, Some(rs.target_format));
            rs.renderer.write().callback_resources.insert(r);
            true
        } else {
            false
        };
        Self {
            control,
            robot,
            camera: OrbitCamera::default(),
            has_3d,
            show_ghost: true,
            frames: Default::default(),
            last: None,
            ui_ms: 0.0,
            deadman_button: false,
            frame_stats: None,
            outline: Arc::default(),
            show_workspace: false,
            video: panel,
            phantom_mesh: phantom_scene.backdrop,
            show_phantom: demo,
            validation: crate::validation_view::ValidationPanel::new(),
            calibration: crate::calibration_view::CalibrationWindow::new("calibration".into()),
            fov_rad,
            view_scale,
            stop: None,
        }
    }

    /// The video panel (tests give it their own sources).
    pub fn video_mut(&mut self) -> &mut crate::video_view::VideoPanel {
        &mut self.video
    }

    /// The sentence over the video, if any (tests).
    #[must_use]
    pub fn video_message(&self) -> Option<String> {
        self.video.message()
    }

    /// The sequence number of the camera frame on screen, 0 before the first (tests).
    #[must_use]
    pub fn video_shown_seq(&self) -> u64 {
        self.video.shown_seq()
    }

    /// Starts computing the workspace boundary on its own thread (it takes
    /// about a second; the view shows it once ready).
    fn start_outline(&self) {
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

    /// Print the frame rate every 10 s (`--frame-stats`).
    pub fn log_frame_stats(&mut self) {
        self.frame_stats = Some((Instant::now(), 0));
    }

    /// The snapshot on screen.
    #[must_use]
    pub fn snapshot(&self) -> Option<&Snapshot> {
        self.last.as_deref()
    }

    fn fps(&self) -> f64 {
        match (self.frames.front(), self.frames.back()) {
            (Some(a), Some(b)) if self.frames.len() > 1 => (self.frames.len() - 1) as f64 / b.duration_since(*a).as_secs_f64().max(1e-6),
            _ => 0.0,
        }
    }

    fn keys(&self, ui: &egui::Ui) {
        let (sample, intents) = ui.input(|i| {
            let axis = |neg, pos| f64::from(u8::from(i.key_down(pos))) - f64::from(u8::from(i.key_down(neg)));
            let s = InputSample {
                t_us: self.control.now_us(),
                source: InputSource::Keyboard,
                x: axis(egui::Key::ArrowLeft, egui::Key::ArrowRight),
                y: axis(egui::Key::ArrowDown, egui::Key::ArrowUp),
                advance: f64::from(u8::from(i.key_down(egui::Key::PageUp))),
                retract: f64::from(u8::from(i.key_down(egui::Key::PageDown))),
                deadman: i.key_down(egui::Key::Space) || self.deadman_button,
                clutch: i.modifiers.shift,
                segment: None,
                toggle_segment: false,
                estop: false,
            };
            let mut intents = Vec::new();
            if i.key_pressed(egui::Key::Escape) {
                intents.push(Intent::EStop);
            }
            if i.key_pressed(egui::Key::Tab) {
                intents.push(Intent::ToggleSegment);
            }
            if i.key_pressed(egui::Key::M) {
                intents.push(Intent::SetMode(if self.last.as_ref().is_some_and(|s| s.mode == Mode::Tip) {
                    Mode::Segment
                } else {
                    Mode::Tip
                }));
            }
            (s, intents)
        });
        for it in intents {
            self.control.send(it);
        }
        self.control.send(Intent::Keys(sample));
    }
}

fn chip(ui: &mut egui::Ui, label: &str, value: &str, color: Color32) {
    egui::Frame::new()
        .fill(color.gamma_multiply(0.25))
        .stroke(egui::Stroke::new(2.0, color))
        .inner_margin(egui::Margin::symmetric(10, 4))
        .corner_radius(4.0)
        .show(ui, |ui| {
            ui.vertical(|ui| {
                ui.label(RichText::new(label).size(11.0).color(Color32::GRAY));
                ui.label(RichText::new(value).size(22.0).strong().color(color));
            });
        });
}

const GREEN: Color32 = Color32::from_rgb(80, 200, 120);
const AMBER: Color32 = Color32::from_rgb(240, 180, 60);
const RED: Color32 = Color32::from_rgb(240, 70, 60);
const GREY: Color32 = Color32::from_rgb(150, 150, 150);

fn status_strip(ui: &mut egui::Ui, s: &Snapshot) {
    ui.horizontal_wrapped(|ui| {
        if s.replay {
            chip(ui, "SESSION", "REPLAY", AMBER);
        }
        let (link, lc) = match &s.device.link {
            // a replay has no link: the recording does not say it
            _ if s.replay => ("-", GREY),
            LinkState::Connected => ("CONNECTED", GREEN),
            LinkState::Connecting => ("CONNECTING", AMBER),
            LinkState::Lost => ("LOST", RED),
            LinkState::Incompatible { .. } => ("INCOMPATIBLE", RED),
        };
        chip(ui, "LINK", link, lc);
        chip(
            ui,
            "DRIVES",
            if s.device.enabled { "ON" } else { "OFF" },
            if s.device.enabled { GREEN } else { GREY },
        );
        chip(
            ui,
            "E-STOP",
            if s.device.estop { "PRESSED" } else { "clear" },
            if s.device.estop { RED } else { GREY },
        );
        chip(ui, "MODE", if s.mode == Mode::Tip { "TIP" } else { "SEGMENT" }, Color32::WHITE);
        chip(ui, "SEGMENT", &s.segment.name().to_uppercase(), Color32::WHITE);
        let (dm, dc) = if s.deadman {
            ("HELD", GREEN)
        } else if s.tour {
            ("TOUR", AMBER)
        } else {
            ("released", GREY)
        };
        chip(ui, "DEADMAN", dm, dc);
        let limited = s.device.limited.iter().any(|&l| l);
        chip(
            ui,
            "LIMITS",
            if limited { "AT LIMIT" } else { "ok" },
            if limited { AMBER } else { GREY },
        );
        chip(
            ui,
            "SINGULAR",
            if s.singular { "YES" } else { "no" },
            if s.singular { AMBER } else { GREY },
        );
        let (ik, ic) = match (s.mode, s.ik_status, s.out_of_reach) {
            (Mode::Segment, _, _) => ("-", GREY),
            (_, _, true) => ("OUT OF REACH", AMBER),
            (_, Some(IkStatus::Converged), _) => ("on target", GREEN),
            (_, Some(IkStatus::PositionOnly), _) => ("position only", AMBER),
            (_, Some(IkStatus::Unreachable), _) => ("following", AMBER),
            (_, None, _) => ("idle", GREY),
        };
        chip(ui, "IK", ik, ic);
        if !s.replay {
            use crate::calibration::CalibrationState as C;
            let (cal, cc) = match &s.calibration {
                C::Waiting => ("-", GREY),
                C::Loaded { simulated: true, .. } => ("built in", GREY),
                C::Loaded { .. } => ("ok", GREEN),
                C::Missing(_) => ("NONE", RED),
            };
            chip(ui, "CALIBRATION", cal, cc);
        }
        if !s.device.faults.is_empty() {
            chip(ui, "FAULT", &s.device.faults[0].to_string(), RED);
        }
    });
}

impl ConsoleApp {
    fn scene(&self, s: &Snapshot) -> Scene {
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
            && let Some(m) = s.device.measured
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

    fn view_3d(&mut self, ui: &mut egui::Ui, s: &Snapshot) {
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
        let cb = SceneCallback {
            scene: self.scene(s),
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

struct SceneCallback {
    scene: Scene,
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
        if let Some(r) = res.get_mut::<SceneRenderer>() {
            r.render(device, queue, encoder, &self.scene, &self.camera, self.size);
        }
        Vec::new()
    }
    fn paint(&self, _info: egui::PaintCallbackInfo, pass: &mut wgpu::RenderPass<'static>, res: &egui_wgpu::CallbackResources) {
        if let Some(r) = res.get::<SceneRenderer>() {
            r.blit(pass);
        }
    }
}

/// A panel frame that paints nothing: the window's clear colour is the
/// background. On a software rasteriser every full-window fill costs a
/// frame's worth of time.
fn bare() -> egui::Frame {
    egui::Frame::NONE.inner_margin(egui::Margin::same(6))
}

impl eframe::App for ConsoleApp {
    fn clear_color(&self, visuals: &egui::Visuals) -> [f32; 4] {
        visuals.panel_fill.to_normalized_gamma_f32()
    }

    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        if self.stop.as_ref().is_some_and(crate::signals::StopRequest::requested) {
            ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
        }
        let began = Instant::now();
        self.ui_inner(ui);
        let ms = began.elapsed().as_secs_f64() * 1e3;
        if let Some((since, n)) = &mut self.frame_stats {
            *n += 1;
            let secs = since.elapsed().as_secs_f64();
            if secs >= 10.0 {
                let st = self.last.as_ref().map(|s| s.stats).unwrap_or_default();
                eprintln!(
                    "dissector-console: screen {:.1} fps over {secs:.1} s; control loop {:.0} Hz, overruns {}, late wake-ups {}, jitter p99 {:.0} us",
                    f64::from(*n) / secs,
                    st.rate_hz,
                    st.overruns,
                    st.late_ticks,
                    st.jitter_p99_us
                );
                if let Some(w) = self
                    .last
                    .as_ref()
                    .and_then(|s| s.log.iter().rev().find(|l| l.severity != Severity::Info))
                {
                    eprintln!("dissector-console: last warning at {:.1} s: {}", w.t_us as f64 * 1e-6, w.text);
                }
                *since = Instant::now();
                *n = 0;
            }
        }
        self.ui_ms = 0.9 * self.ui_ms + 0.1 * ms;
    }
}

impl ConsoleApp {
    fn ui_inner(&mut self, ui: &mut egui::Ui) {
        self.frames.push_back(Instant::now());

        while self.frames.len() > 120 {
            self.frames.pop_front();
        }
        if let Some(s) = self.control.latest() {
            self.last = Some(s);
        }
        self.keys(ui);
        let Some(s) = self.last.clone() else {
            ui.label("Starting the control loop …");
            ui.ctx().request_repaint();
            return;
        };
        egui::Panel::top("status").frame(bare()).show(ui, |ui| status_strip(ui, &s));
        egui::Panel::bottom("log").frame(bare()).default_size(110.0).show(ui, |ui| {
            egui::ScrollArea::vertical().stick_to_bottom(true).show(ui, |ui| {
                for l in s.log.iter().rev().take(40).rev() {
                    let c = match l.severity {
                        Severity::Info => GREY,
                        Severity::Warning => AMBER,
                        Severity::Error => RED,
                    };
                    ui.label(
                        RichText::new(format!("{:>8.2} s  {}", l.t_us as f64 * 1e-6, l.text))
                            .color(c)
                            .monospace(),
                    );
                }
            });
        });
        egui::Panel::right("controls")
            .frame(bare())
            .default_size(330.0)
            .show(ui, |ui| self.controls(ui, &s));
        egui::CentralPanel::default().frame(bare()).show(ui, |ui| {
            // The endoscope video takes the larger share, the 3D view the rest.
            let all = ui.available_rect_before_wrap();
            let split = all.left() + all.width() * 0.58;
            let left = egui::Rect::from_min_max(all.min, egui::pos2(split - 4.0, all.bottom()));
            let right = egui::Rect::from_min_max(egui::pos2(split + 4.0, all.top()), all.max);
            ui.scope_builder(egui::UiBuilder::new().max_rect(right), |ui| self.view_3d(ui, &s));
            ui.scope_builder(egui::UiBuilder::new().max_rect(left), |ui| {
                self.video.toolbar(ui);
                let video = egui::Rect::from_min_max(egui::pos2(left.left(), ui.min_rect().bottom() + 4.0), left.max);
                self.video.show(ui, video, &s, &self.robot);
            });
            ui.allocate_rect(all, egui::Sense::hover());
        });
        self.validation.window(ui.ctx());
        if let Some(w) = &s.wizard {
            self.calibration.show(ui.ctx(), self.control.as_ref(), w);
        }
        // Live state: the next frame soon, but at most ~60 a second. A
        // software rasteriser's swapchain that is outrun stalls for hundreds
        // of milliseconds waiting for the X server to release an image.
        let next = std::time::Duration::from_millis(16);
        let spent = self.frames.back().map_or(std::time::Duration::ZERO, Instant::elapsed);
        ui.ctx().request_repaint_after(next.saturating_sub(spent));
    }
}

impl ConsoleApp {
    /// Where the calibration wizard saves (`<dir>/<serial>.toml`).
    pub fn set_calibration_dir(&mut self, dir: std::path::PathBuf) {
        self.calibration.dir = dir;
    }

    fn controls(&mut self, ui: &mut egui::Ui, s: &Snapshot) {
        if let Some(r) = self.control.replay() {
            ui.heading("Replay");
            ui.label(RichText::new("A recorded session: nothing is sent to any unit.").color(AMBER));
            let (a, b) = r.span_us();
            ui.horizontal(|ui| {
                let label = if r.playing() { "Pause" } else { "Play" };
                if ui.button(label).clicked() {
                    r.set_playing(!r.playing());
                }
                let was = (r.position_us().saturating_sub(a)) as f64 * 1e-6;
                let mut t = was;
                let len = b.saturating_sub(a) as f64 * 1e-6;
                // seek only on a real move of the slider (not its rounding)
                let moved = ui
                    .add(egui::Slider::new(&mut t, 0.0..=len).text("Time s").smart_aim(false))
                    .changed();
                if moved && (t - was).abs() > 1e-4 {
                    r.seek(a + (t * 1e6) as u64);
                }
            });
            ui.separator();
            self.validation.controls(ui, r);
            ui.separator();
        }
        if self.control.replay().is_some() {
            // a replay moves nothing: only what the views show
            ui.checkbox(&mut self.show_ghost, "Measured shape (ghost)");
            ui.checkbox(&mut self.show_phantom, "Vessel phantom");
        } else {
            self.operator_controls(ui, s);
        }
        ui.separator();
        let st = &s.stats;
        // a replay runs no loop: its figures are the recording's, in /control/stats
        if !s.replay {
            ui.label(format!(
                "Control loop {:.0} Hz (period {:.0} µs), jitter p99 {:.0} µs",
                st.rate_hz, st.period_us, st.jitter_p99_us
            ));
            ui.label(format!(
                "Overruns {} · late wake-ups {} · work p99 {:.0} µs",
                st.overruns, st.late_ticks, st.work_p99_us
            ));
        }
        if s.replay {
            ui.label(format!("Screen {:.0} fps (UI {:.1} ms)", self.fps(), self.ui_ms));
        } else {
            // no input yet (the tour, or nobody at the stick): no latency to show
            let latency = if st.latency_p99_us > 0.0 {
                format!("{:.0} µs", st.latency_p99_us)
            } else {
                "- (no input yet)".to_owned()
            };
            ui.label(format!(
                "Input to command p99 {latency} · screen {:.0} fps (UI {:.1} ms)",
                self.fps(),
                self.ui_ms
            ));
        }
        if let Some(u) = &s.device.unit {
            ui.label(format!(
                "Unit {} · firmware {}.{}.{}",
                u.serial, u.firmware[0], u.firmware[1], u.firmware[2]
            ));
        }
        if let Some(c) = s.device.commanded {
            let p = self.robot.forward(&c).tip_in_base();
            ui.label(format!("Tip ({:.1}, {:.1}, {:.1}) mm", p.x, p.y, p.z));
        }
        ui.separator();
        self.plots(ui, s);
    }

    /// Mode, segment, scale, tour, views, e-stop, drives, deadman.
    fn operator_controls(&mut self, ui: &mut egui::Ui, s: &Snapshot) {
        ui.heading("Control");
        ui.horizontal(|ui| {
            ui.label("Mode");
            if ui.selectable_label(s.mode == Mode::Segment, "Segment mode").clicked() {
                self.control.send(Intent::SetMode(Mode::Segment));
            }
            if ui.selectable_label(s.mode == Mode::Tip, "Tip mode").clicked() {
                self.control.send(Intent::SetMode(Mode::Tip));
            }
        });
        ui.horizontal(|ui| {
            ui.label("Segment");
            if ui.selectable_label(s.segment == SegmentSel::Proximal, "Proximal").clicked() {
                self.control.send(Intent::SelectSegment(SegmentSel::Proximal));
            }
            if ui.selectable_label(s.segment == SegmentSel::Distal, "Distal").clicked() {
                self.control.send(Intent::SelectSegment(SegmentSel::Distal));
            }
        });
        let mut scale = s.scale;
        if ui.add(egui::Slider::new(&mut scale, 0.1..=2.0).text("Motion scale")).changed() {
            self.control.send(Intent::Scale(scale));
        }
        let mut tour = s.tour;
        if ui.checkbox(&mut tour, "Demo tour").changed() {
            self.control.send(Intent::Tour(tour));
        }
        ui.checkbox(&mut self.show_ghost, "Measured shape (ghost)");
        ui.checkbox(&mut self.show_phantom, "Vessel phantom");
        if ui.checkbox(&mut self.show_workspace, "Workspace boundary").changed() && self.show_workspace && self.outline.get().is_none() {
            self.start_outline();
        }
        ui.add_space(6.0);
        let estop = egui::Button::new(RichText::new("E-STOP  (Esc)").size(26.0).strong().color(Color32::WHITE))
            .fill(RED)
            .min_size(egui::vec2(300.0, 56.0));
        if ui.add(estop).clicked() {
            self.control.send(Intent::EStop);
        }
        ui.horizontal(|ui| {
            if ui.button("Reset").clicked() {
                self.control.send(Intent::Reset);
            }
            if ui.button("Enable drives").clicked() {
                self.control.send(Intent::Enable);
            }
            if ui.button("Disable drives").clicked() {
                self.control.send(Intent::Disable);
            }
            if s.wizard.is_none() && ui.button("Calibration…").clicked() {
                self.calibration.open(self.control.as_ref());
            }
        });
        let hold = ui.add(
            egui::Button::new(RichText::new("Hold to move (deadman)").size(16.0))
                .min_size(egui::vec2(300.0, 34.0))
                .sense(egui::Sense::click_and_drag()),
        );
        self.deadman_button = hold.is_pointer_button_down_on();
        ui.label(
            RichText::new(
                "Keys: Space deadman · arrows stick · PgUp/PgDn advance/retract · Tab segment · M mode · Shift clutch · Esc e-stop",
            )
            .size(11.0)
            .color(GREY),
        );
    }

    fn plots(&self, ui: &mut egui::Ui, s: &Snapshot) {
        use egui_plot::{Line, Plot, PlotPoints};
        let names = ["q_p mm", "d_p mm", "φ_p rad", "q_d mm", "d_d mm", "φ_d rad"];
        let colors = [
            Color32::from_rgb(240, 110, 100),
            Color32::from_rgb(110, 210, 120),
            Color32::from_rgb(110, 160, 250),
        ];
        // both plots fit in what the panel has left (a smaller window gets
        // shorter plots, never a plot cut off at the bottom)
        let row = ui.text_style_height(&egui::TextStyle::Body) + ui.spacing().item_spacing.y;
        let plot_h = ((ui.available_height() - 3.0 * row - 2.0 * ui.spacing().item_spacing.y) / 2.0).clamp(40.0, 105.0);
        let plot_for = |ui: &mut egui::Ui, id: &str, title: &str, idx: [usize; 3]| {
            // A legend as one row of coloured words: egui_plot's legend boxes
            // cost a software rasteriser more than the traces.
            ui.horizontal(|ui| {
                ui.label(title);
                for (k, &i) in idx.iter().enumerate() {
                    ui.label(RichText::new(names[i]).color(colors[k]));
                }
            });
            Plot::new(id)
                .height(plot_h)
                .allow_scroll(false)
                .allow_drag(false)
                .show_background(false)
                .show(ui, |p| {
                    for (k, &i) in idx.iter().enumerate() {
                        // the history: the last 10 s at 10 Hz, enough for the eye
                        let recent = s.history.iter();
                        let cmd: PlotPoints = recent.clone().map(|(t, c, _)| [*t, c.to_vector()[i]]).collect();
                        let meas: PlotPoints = recent.filter_map(|(t, _, m)| m.map(|m| [*t, m.to_vector()[i]])).collect();
                        p.line(Line::new(format!("{} commanded", names[i]), cmd).color(colors[k]).width(2.0));
                        p.line(
                            Line::new(format!("{} measured", names[i]), meas)
                                .color(colors[k].gamma_multiply(0.6))
                                .width(1.0),
                        );
                    }
                });
        };
        ui.label(RichText::new("Commanded (thick) and measured (thin) joints").size(12.0).color(GREY));
        plot_for(ui, "prox", "Proximal joints", [0, 1, 2]);
        plot_for(ui, "dist", "Distal joints", [3, 4, 5]);
    }
}

/// The device a configuration names.
///
/// # Errors
/// The transport could not be opened, in words.
pub fn open_device(cfg: &crate::config::DeviceConfig, robot: &Robot) -> Result<dissector_device::supervisor::Device, String> {
    use crate::config::Transport as T;
    use dissector_device::link::{Link, LinkTiming, SerialTransport, Transport, UdpTransport};
    use dissector_device::supervisor::{Device, SupervisorConfig};
    let transport: Box<dyn Transport> = match &cfg.transport {
        T::Sim => return Ok(crate::demo::demo_device(robot.clone(), 1)),
        T::Serial { path, baud } => Box::new(SerialTransport::open(path, *baud).map_err(|e| e.to_string())?),
        T::Udp { unit, local } => Box::new(UdpTransport::open(*local, *unit).map_err(|e| e.to_string())?),
    };
    Ok(Device::new(
        Link::new(transport, LinkTiming::default()),
        robot.clone(),
        SupervisorConfig::default(),
    ))
}

/// Opens the console window on a recorded session (`--replay FILE`).
pub fn run_replay(path: &std::path::Path) -> ExitCode {
    let rec = match crate::replay::Recording::load(path) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("dissector-console: {e}");
            return ExitCode::from(2);
        }
    };
    let control = crate::replay::ReplayControl::new(rec);
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title(format!("dissector-console — replay of {}", path.display()))
            .with_inner_size([1280.0, 800.0]),
        renderer: eframe::Renderer::Wgpu,
        dithering: false,
        ..eframe::NativeOptions::default()
    };
    let stop = crate::signals::StopRequest::install();
    let result = run_window(
        native,
        Box::new(move |cc| {
            let start = Instant::now();
            let clock: crate::video::Clock = Arc::new(move || start.elapsed().as_micros() as u64);
            let mut app = ConsoleApp::with_video(
                Box::new(control),
                Robot::default(),
                cc.wgpu_render_state.as_ref(),
                crate::config::VideoConfig::default(),
                true,
                clock,
            );
            app.stop = Some(stop);
            Ok(Box::new(app))
        }),
    );
    window_exit(result)
}

/// How the window's event loop ended, when not by closing it.
enum WindowEnd {
    /// It could not start (no display, no adapter).
    NotOpened(eframe::Error),
    /// The window system failed under it: winit unwraps its X11 requests,
    /// so an X server going away panics inside the event loop.
    Failed(String),
}

thread_local! {
    /// Set while this thread runs the window's event loop.
    static IN_WINDOW: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}
/// The message of a panic caught in the window's event loop.
static WINDOW_PANIC: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);

/// Runs the window's event loop. A panic inside it is caught and said once,
/// in plain words ([`window_exit`]), after what follows the window still
/// ran: the control loop stopped (its handle is dropped with the app) and
/// the recording finished. A panic of any other thread is reported as
/// before.
fn run_window(native: eframe::NativeOptions, create: eframe::AppCreator<'_>) -> Result<(), WindowEnd> {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if IN_WINDOW.with(std::cell::Cell::get) {
                let what = info
                    .payload()
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_owned())
                    .or_else(|| info.payload().downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "no message".into());
                let at = info.location().map_or(String::new(), |l| format!(" at {}:{}", l.file(), l.line()));
                if let Ok(mut slot) = WINDOW_PANIC.lock() {
                    *slot = Some(format!("{what}{at}"));
                }
            } else {
                default(info);
            }
        }));
    });
    IN_WINDOW.with(|w| w.set(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        eframe::run_native("dissector-console", native, create)
    }));
    IN_WINDOW.with(|w| w.set(false));
    match result {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(WindowEnd::NotOpened(e)),
        Err(_) => {
            let what = WINDOW_PANIC.lock().ok().and_then(|mut m| m.take());
            Err(WindowEnd::Failed(what.unwrap_or_else(|| "no message".into())))
        }
    }
}

fn window_exit(result: Result<(), WindowEnd>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(WindowEnd::NotOpened(e)) => {
            eprintln!("dissector-console: cannot open the console window: {e}");
            ExitCode::from(1)
        }
        Err(WindowEnd::Failed(what)) => {
            eprintln!(
                "dissector-console: the window system failed under the console window (the display went away?); \
                 the control loop was stopped. Details: {what}"
            );
            ExitCode::from(1)
        }
    }
}

/// Opens the console window on the configured device (demo mode: the
/// simulated unit, drives enabled by themselves).
pub fn run(opts: Options) -> ExitCode {
    let frame_stats = opts.frame_stats;
    let robot = Robot::default();
    let demo = opts.device.transport == crate::config::Transport::Sim;
    let device = match open_device(&opts.device, &robot) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("dissector-console: {e}");
            return ExitCode::from(2);
        }
    };
    let start = Instant::now();
    let cfg = ControlConfig {
        rate_hz: opts.device.rate_hz,
        tour_after_idle_us: demo.then_some(3_000_000),
        ..ControlConfig::default()
    };
    let mut controller = Controller::new(device, cfg, demo);
    controller.expect_unit(opts.device.unit_serial.clone());
    // the simulated unit of demo mode ships its calibration; a real one's
    // is the wizard's file
    let calibration_dir = opts.device.calibration_dir.clone();
    controller.set_calibration_source(if demo {
        crate::calibration::CalibrationSource::BuiltIn
    } else {
        crate::calibration::CalibrationSource::Dir(calibration_dir.clone())
    });
    // the simulated tube moves in the phantom; a real one in a patient
    controller.set_phantom(demo.then(|| opts.device.video.phantom.clone()));
    // Every session is recorded; a recording that cannot start is said, and
    // the console runs on.
    let serial = if demo {
        "SIM-DEMO".to_owned()
    } else {
        opts.device.unit_serial.clone().unwrap_or_else(|| "unit".into())
    };
    let recorder = opts.record_dir.as_ref().and_then(|dir| {
        let started = std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))
            .and_then(|()| {
                let path = dir.join(crate::record::file_name(jiff::Timestamp::now(), &serial));
                let meta = [
                    ("unit_serial", serial.clone()),
                    ("mode", if demo { "demo" } else { "teleoperation" }.to_owned()),
                    ("started_utc", jiff::Timestamp::now().to_string()),
                    ("console", env!("CARGO_PKG_VERSION").to_owned()),
                ];
                crate::record::Recorder::start(&path, &meta).map_err(|e| e.to_string())
            });
        match started {
            Ok(r) => {
                controller.set_recorder(Some(r.sink()));
                controller.inform(0, format!("Recording this session to {}.", r.path().display()));
                Some(r)
            }
            Err(e) => {
                controller.warn(0, format!("This session is not recorded: {e}"));
                None
            }
        }
    });
    // the control loop's clock: the gamepad's samples, the video's frames
    let clock: crate::video::Clock = Arc::new(move || start.elapsed().as_micros() as u64);
    let gamepad_clock = clock.clone();
    let mut pollers: Vec<Box<dyn control::InputPoller>> =
        crate::input::gamepad_poller(opts.device.gamepad.clone(), move || gamepad_clock())
            .into_iter()
            .collect();
    if let Some(j) = &opts.device.joystick {
        match crate::input::JoystickPoller::bind(j) {
            Ok(p) => pollers.push(Box::new(p)),
            Err(e) => {
                eprintln!("dissector-console: {e}");
                return ExitCode::from(2);
            }
        }
    }
    let handle = control::spawn(controller, pollers, start);
    let video = opts.device.video.clone();
    let title = if demo {
        "dissector-console — demo (simulated unit)".to_owned()
    } else {
        format!(
            "dissector-console — {}",
            opts.device.unit_serial.as_deref().unwrap_or("actuation unit")
        )
    };
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default().with_title(title).with_inner_size([1280.0, 800.0]),
        renderer: eframe::Renderer::Wgpu,
        // dithering costs every pixel of a software rasteriser a noise function
        dithering: false,
        // Frames as fast as they come: the screen shows live state, and a
        // software rasteriser without a vertical blank waits long on vsync.
        wgpu_options: egui_wgpu::WgpuConfiguration {
            surface: egui_wgpu::SurfaceConfig {
                present_mode: wgpu::PresentMode::AutoNoVsync,
                ..egui_wgpu::SurfaceConfig::LOW_LATENCY
            },
            ..egui_wgpu::WgpuConfiguration::default()
        },
        ..eframe::NativeOptions::default()
    };
    let stop = crate::signals::StopRequest::install();
    let result = run_window(
        native,
        Box::new(move |cc| {
            // the renderer's threads exist by now and keep every processor
            control::keep_off_control_cpu();
            let mut app = ConsoleApp::with_video(Box::new(handle), robot, cc.wgpu_render_state.as_ref(), video, demo, clock);
            app.stop = Some(stop);
            app.set_calibration_dir(calibration_dir);
            if frame_stats {
                app.log_frame_stats();
            }
            Ok(Box::new(app))
        }),
    );
    if let Some(r) = recorder {
        let path = r.path().display().to_string();
        match r.finish() {
            Ok(n) => eprintln!("dissector-console: {n} messages recorded in {path}"),
            Err(e) => eprintln!("dissector-console: {e}"),
        }
    }
    window_exit(result)
}

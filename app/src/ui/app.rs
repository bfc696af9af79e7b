//! The teleoperation screen (eframe, wgpu renderer): the status strip,
//! the endoscope panel (the larger share), the 3D view, the controls and
//! plots, the log; the calibration and validation windows over them.
//!
//! The UI thread only draws the latest control snapshot and sends intents;
//! it never waits on the robot.

use crate::config::video::VideoConfig;
use crate::control::contract::{ControlPort, InputSample, InputSource, Intent, Mode, SegmentSel, Severity, Snapshot};
use crate::signals::StopRequest;
use crate::ui::budget::FrameBudget;
use crate::ui::calibration_window::CalibrationWindow;
use crate::ui::homing_window;
use crate::ui::plots::plots;
use crate::ui::status::{log_lines, status_strip};
use crate::ui::style::{AMBER, GREY, RED, bare};
use crate::ui::validation_panel::ValidationPanel;
use crate::ui::video_panel::VideoPanel;
use crate::ui::view3d::View3d;
use crate::video::feed::Clock;
use dissector_core::Robot;
use egui::{Color32, RichText};
use std::sync::Arc;
use std::time::Instant;

/// The frame interval the screen holds by choosing its views' resolutions:
/// 28 ms, 36 frames a second, a margin over the 30 a surgeon's screen needs.
pub const FRAME_BUDGET_MS: f64 = 28.0;

/// The console window.
pub struct ConsoleApp {
    control: Box<dyn ControlPort>,
    robot: Robot,
    view3d: View3d,
    frames: std::collections::VecDeque<Instant>,
    last: Option<Arc<Snapshot>>,
    /// Smoothed time to build a frame's UI, ms.
    ui_ms: f64,
    /// The on-screen deadman button is held.
    deadman_button: bool,
    /// Frame counting for `--frame-stats`: (window start, frames in it).
    frame_stats: Option<(Instant, u32)>,
    video: VideoPanel,
    validation: ValidationPanel,
    calibration: CalibrationWindow,
    /// SIGINT/SIGTERM: close the window as the close button would.
    stop: Option<StopRequest>,
    /// Demo mode: the simulated unit (and operator).
    demo: bool,
    /// The views' resolutions, chosen to hold the frame interval.
    budget: FrameBudget,
    /// The renderer's state: the paint callbacks' costs are kept in it.
    wgpu: Option<egui_wgpu::RenderState>,
    /// The budget's rung held where a test put it (the frames' wall-clock
    /// intervals ignored).
    resolution_held: bool,
}

impl ConsoleApp {
    /// A console over `control`; `wgpu` is the renderer's state when there is one.
    #[must_use]
    pub fn new(control: Box<dyn ControlPort>, robot: Robot, wgpu: Option<&egui_wgpu::RenderState>) -> Self {
        let start = Instant::now();
        let clock: Clock = Arc::new(move || start.elapsed().as_micros() as u64);
        Self::with_video(control, robot, wgpu, VideoConfig::default(), true, clock)
    }

    /// A console whose video panel follows `video` (`demo`: the simulated
    /// endoscope unless configured otherwise; the phantom drawn and measured).
    #[must_use]
    pub fn with_video(
        control: Box<dyn ControlPort>,
        robot: Robot,
        wgpu: Option<&egui_wgpu::RenderState>,
        video: VideoConfig,
        demo: bool,
        clock: Clock,
    ) -> Self {
        let mut view3d = View3d::new(robot.clone(), wgpu, &video.phantom, video.simulated.fov_deg.to_radians(), demo);
        let mut panel = VideoPanel::new(video, demo, clock, wgpu);
        // full resolution first, on a software rasteriser too (since issue 18
        // its views cost 8 ms a frame there); the budget moves on from there
        let budget = FrameBudget::new(FRAME_BUDGET_MS, 0);
        view3d.set_resolution(budget.resolution().view3d);
        panel.set_sim_resolution(budget.resolution().endoscope);
        if let Some(rs) = wgpu {
            rs.renderer
                .write()
                .callback_resources
                .insert(crate::ui::gpu_timing::CallbackCosts::default());
        }
        Self {
            control,
            robot,
            view3d,
            frames: Default::default(),
            last: None,
            ui_ms: 0.0,
            deadman_button: false,
            frame_stats: None,
            video: panel,
            validation: ValidationPanel::new(),
            calibration: CalibrationWindow::new("calibration".into()),
            stop: None,
            demo,
            budget,
            wgpu: wgpu.cloned(),
            resolution_held: false,
        }
    }

    /// The video panel (tests give it their own sources).
    pub fn video_mut(&mut self) -> &mut VideoPanel {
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

impl eframe::App for ConsoleApp {
    fn clear_color(&self, visuals: &egui::Visuals) -> [f32; 4] {
        visuals.panel_fill.to_normalized_gamma_f32()
    }

    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        if self.stop.as_ref().is_some_and(StopRequest::requested) {
            ui.ctx().send_viewport_cmd(egui::ViewportCommand::Close);
        }
        let began = Instant::now();
        self.ui_inner(ui);
        let ms = began.elapsed().as_secs_f64() * 1e3;
        let resolutions = if self.frame_stats.is_some() {
            self.resolutions()
        } else {
            String::new()
        };
        if let Some((since, n)) = &mut self.frame_stats {
            *n += 1;
            let secs = since.elapsed().as_secs_f64();
            if secs >= 10.0 {
                let st = self.last.as_ref().map(|s| s.stats).unwrap_or_default();
                eprintln!(
                    "dissector-console: screen {:.1} fps over {secs:.1} s ({}); control loop {:.0} Hz, overruns {}, late wake-ups {}, jitter p99 {:.0} us",
                    f64::from(*n) / secs,
                    resolutions,
                    st.rate_hz,
                    st.overruns,
                    st.late_ticks,
                    st.jitter_p99_us
                );
                if let Some(c) = self.wgpu.as_ref().and_then(|rs| {
                    rs.renderer
                        .write()
                        .callback_resources
                        .get_mut::<crate::ui::gpu_timing::CallbackCosts>()
                        .map(|c| (c.view3d.summary(), c.endoscope.summary()))
                }) {
                    eprintln!("dissector-console: paint callbacks: 3D view {}; simulated endoscope {}", c.0, c.1);
                }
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
        // what the views' passes cost the GPU, where the adapter says
        let views_gpu_ms = self.wgpu.as_ref().and_then(|rs| {
            rs.renderer
                .write()
                .callback_resources
                .get_mut::<crate::ui::gpu_timing::CallbackCosts>()
                .and_then(crate::ui::gpu_timing::CallbackCosts::take_gpu_ms)
        });
        if let [.., a, b] = self.frames.make_contiguous()
            && !self.resolution_held
            && self.budget.frame(b.duration_since(*a).as_secs_f64() * 1e3, views_gpu_ms)
        {
            let r = self.budget.resolution();
            self.view3d.set_resolution(r.view3d);
            self.video.set_sim_resolution(r.endoscope);
        }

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
        egui::Panel::bottom("log")
            .frame(bare())
            .default_size(110.0)
            .show(ui, |ui| log_lines(ui, &s));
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
            ui.scope_builder(egui::UiBuilder::new().max_rect(right), |ui| self.view3d.show(ui, &s));
            ui.scope_builder(egui::UiBuilder::new().max_rect(left), |ui| {
                self.video.toolbar(ui);
                // a replay shows the video it recorded, in step with its ticks
                self.video
                    .set_recorded(self.control.replay().and_then(|r| r.image_at(r.position_us())));
                let video = egui::Rect::from_min_max(egui::pos2(left.left(), ui.min_rect().bottom() + 4.0), left.max);
                self.video.show(ui, video, &s, &self.robot);
            });
            ui.allocate_rect(all, egui::Sense::hover());
        });
        self.validation.window(ui.ctx());
        if let Some(w) = &s.wizard {
            self.calibration.show(ui.ctx(), self.control.as_ref(), w);
        } else if !s.replay {
            homing_window::show(ui.ctx(), self.control.as_ref(), &s.homing, self.demo);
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
    /// Pins the views' resolutions to `rung` of the budget's ladder (the
    /// frame-cost benchmark compares rungs); the budget goes on from there.
    /// Holds the views' resolutions at `rung` whatever the frames cost
    /// (tests whose frames' wall-clock pace must not change what is drawn).
    pub fn hold_resolution_rung(&mut self, rung: usize) {
        self.set_resolution_rung(rung);
        self.resolution_held = true;
    }

    pub fn set_resolution_rung(&mut self, rung: usize) {
        self.budget = FrameBudget::new(FRAME_BUDGET_MS, rung);
        let r = self.budget.resolution();
        self.view3d.set_resolution(r.view3d);
        self.video.set_sim_resolution(r.endoscope);
    }

    /// Images the 3D view has drawn (it draws one only when what it shows
    /// changed).
    #[must_use]
    pub fn view3d_images(&self) -> u64 {
        self.view3d.renders
    }

    /// The views' resolutions and the frame interval, in words (the frame
    /// statistics).
    #[must_use]
    pub fn resolutions(&self) -> String {
        let r = self.budget.resolution();
        let e = self.video.sim_settings();
        let view = self.view3d.image_size().map_or(String::new(), |(w, h)| format!(" {w}×{h} px"));
        let views = self
            .budget
            .views_ms()
            .map_or(String::new(), |v| format!(", the views {v:.1} ms of it on the GPU"));
        format!(
            "frame interval {:.0} ms{views} for a budget of {FRAME_BUDGET_MS:.0}; 3D view at {:.0} %{view}, {} images; simulated endoscope {}×{} px",
            self.budget.smoothed_ms().unwrap_or(0.0),
            r.view3d * 100.0,
            self.view3d.renders,
            e.width_px,
            e.height_px
        )
    }

    /// SIGINT or SIGTERM closes the window as its close button would.
    pub fn set_stop(&mut self, stop: StopRequest) {
        self.stop = Some(stop);
    }

    /// Records the endoscope panel's images into the session's recording.
    pub fn set_video_tap(&mut self, tap: crate::session::video::VideoTap) {
        self.video.set_video_tap(tap);
    }

    /// Where the calibration wizard saves (`<dir>/<serial>.toml`).
    pub fn set_calibration_dir(&mut self, dir: std::path::PathBuf) {
        self.calibration.dir = dir;
    }

    fn controls(&mut self, ui: &mut egui::Ui, s: &Snapshot) {
        if let Some(r) = self.control.replay() {
            ui.heading("Replay");
            ui.label(RichText::new("A recorded session: nothing is sent to any unit.").color(AMBER));
            if let Some(d) = r.damage() {
                // the banner of a damaged file: what was lost and when
                egui::Frame::new().fill(RED).inner_margin(6.0).show(ui, |ui| {
                    ui.label(
                        RichText::new(format!("RECORDING DAMAGED — {d}"))
                            .color(egui::Color32::WHITE)
                            .strong(),
                    );
                });
            }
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
            ui.checkbox(&mut self.view3d.show_ghost, "Measured shape (ghost)");
            ui.checkbox(&mut self.view3d.show_phantom, "Vessel phantom");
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
        plots(ui, s);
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
        let mut tour = s.tour.is_some();
        if ui.checkbox(&mut tour, "Demo tour").changed() {
            self.control.send(Intent::Tour(tour));
        }
        ui.checkbox(&mut self.view3d.show_ghost, "Measured shape (ghost)");
        ui.checkbox(&mut self.view3d.show_phantom, "Vessel phantom");
        self.view3d.workspace_checkbox(ui);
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
}

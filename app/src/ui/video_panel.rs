//! The endoscope panel: the camera's newest frame or the simulated
//! endoscope, turned and zoomed, with the robot's state drawn over it (the
//! HUD), the frame's age and rate, snapshots, and a message in words when
//! the camera is missing, lost or stalled.

use crate::config::video::{VideoConfig, VideoSourceKind};
use crate::control::contract::{Mode, SegmentSel, Snapshot, TrackState};
use crate::ui::endoscope::{EndoscopeRenderer, Placement};
use crate::ui::image_motion::image_motion;
use crate::ui::sim_callback::{SimCallback, SimDraw, SimView};
use crate::video::camera::CameraSource;
use crate::video::feed::{Clock, FrameSource, VideoFeed};
use dissector_core::{Joints, Robot};
use egui::{Color32, Pos2, Vec2};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// What the panel shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Simulated,
    Camera(u32),
    /// A feed given by the program (tests' synthetic sources).
    Injected,
}

pub struct VideoPanel {
    cfg: VideoConfig,
    phantom: std::sync::Arc<dissector_core::phantom::Phantom>,
    source: Source,
    feed: Option<VideoFeed>,
    clock: Clock,
    texture: Option<egui::TextureHandle>,
    shown_seq: u64,
    sim: Option<SimView>,
    /// Simulated renders over the last second.
    sim_frames: VecDeque<Instant>,
    pub zoom: f64,
    pub rotation_deg: f64,
    cameras: Vec<(u32, String)>,
    /// The last snapshot's outcome, shown for a few seconds.
    note: Option<(String, Instant)>,
    /// A snapshot being written off the UI thread.
    saving: Option<std::sync::mpsc::Receiver<Result<std::path::PathBuf, String>>>,
    /// Where the panel's images go into the recording, when one runs.
    tap: Option<crate::session::video::VideoTap>,
    /// A replay's image at its position: (its index, JPEG), and the index shown.
    recorded: Option<(u64, std::sync::Arc<Vec<u8>>)>,
    recorded_shown: Option<(u64, [u32; 2])>,
    /// The simulated endoscope's resolution, a share of its configured size
    /// (the frame budget's choice, `ui::budget`).
    sim_scale: f32,
}

const HUD_BG: Color32 = Color32::from_rgba_premultiplied(0, 0, 0, 170);
const GREEN: Color32 = Color32::from_rgb(90, 230, 130);
const AMBER: Color32 = Color32::from_rgb(255, 195, 60);
const RED: Color32 = Color32::from_rgb(255, 80, 70);
const WHITE: Color32 = Color32::from_rgb(240, 240, 240);
/// How often the simulated endoscope is drawn at most (25 images a second).
const SIM_PERIOD: Duration = Duration::from_millis(40);

impl VideoPanel {
    /// The panel on its configured source; `demo` picks the simulated
    /// endoscope unless the configuration names a source.
    #[must_use]
    pub fn new(cfg: VideoConfig, demo: bool, clock: Clock, wgpu: Option<&egui_wgpu::RenderState>) -> Self {
        let source = match cfg.source {
            Some(VideoSourceKind::Simulated) => Source::Simulated,
            Some(VideoSourceKind::Camera) => Source::Camera(cfg.camera),
            None if demo => Source::Simulated,
            None => Source::Camera(cfg.camera),
        };
        let phantom = std::sync::Arc::new(cfg.phantom.clone());
        let settings = cfg.simulated;
        let mut p = Self {
            phantom,
            zoom: cfg.zoom,
            rotation_deg: cfg.rotation_deg,
            cfg,
            source,
            feed: None,
            clock,
            texture: None,
            shown_seq: 0,
            sim: wgpu.map(|rs| {
                let mut r = EndoscopeRenderer::new(&rs.device).with_blit(&rs.device, rs.target_format);
                r.ensure_target(&rs.device, &settings);
                rs.renderer.write().callback_resources.insert(r);
                SimView {
                    rs: rs.clone(),
                    current: 1,
                    last_pose: None,
                    last_render: None,
                    last_size: None,
                }
            }),
            sim_frames: VecDeque::new(),
            cameras: Vec::new(),
            note: None,
            saving: None,
            tap: None,
            recorded: None,
            recorded_shown: None,
            sim_scale: 1.0,
        };
        p.select(source);
        p
    }

    /// The simulated endoscope at `scale` of its configured size (linear).
    pub fn set_sim_resolution(&mut self, scale: f32) {
        self.sim_scale = scale.clamp(0.25, 1.0);
    }

    /// The simulated endoscope's settings at the present resolution.
    #[must_use]
    pub fn sim_settings(&self) -> crate::config::video::EndoscopeSettings {
        let mut s = self.cfg.simulated;
        if self.sim_scale < 1.0 {
            let scaled = |px: u32| ((px as f32 * self.sim_scale).round() as u32).max(16);
            s.width_px = scaled(s.width_px);
            s.height_px = scaled(s.height_px);
        }
        s
    }

    /// Shows frames from `source` (a test's synthetic source, for one),
    /// called `name`.
    pub fn use_feed(&mut self, name: &str, make: impl FnOnce() -> Box<dyn FrameSource> + Send + 'static) {
        self.source = Source::Injected;
        self.texture = None;
        self.shown_seq = 0;
        self.feed = Some(VideoFeed::start(name, make, self.clock.clone(), Duration::from_secs(1)));
    }

    fn select(&mut self, source: Source) {
        self.source = source;
        self.feed = None;
        self.texture = None;
        self.shown_seq = 0;
        if let Source::Camera(index) = source {
            let request = self.cfg.request;
            self.feed = Some(VideoFeed::start(
                &format!("Camera {index}"),
                move || Box::new(CameraSource::new(index, request)),
                self.clock.clone(),
                Duration::from_secs(1),
            ));
        }
    }

    /// The message over the video, if any.
    #[must_use]
    pub fn message(&self) -> Option<String> {
        match self.source {
            Source::Simulated if self.sim.is_none() => Some("The simulated endoscope needs the wgpu renderer".into()),
            Source::Simulated => None,
            Source::Camera(_) | Source::Injected => self.feed.as_ref().and_then(VideoFeed::message),
        }
    }

    /// The toolbar: source, zoom, rotation, snapshot.
    pub fn toolbar(&mut self, ui: &mut egui::Ui) {
        ui.horizontal(|ui| {
            let name = |s: Source, cams: &[(u32, String)]| match s {
                Source::Simulated => "Simulated endoscope".to_owned(),
                Source::Injected => "Test source".to_owned(),
                Source::Camera(i) => cams
                    .iter()
                    .find(|(k, _)| *k == i)
                    .map_or(format!("Camera {i}"), |(_, n)| format!("Camera {i}: {n}")),
            };
            let mut chosen = self.source;
            egui::ComboBox::from_label("Video")
                .selected_text(name(self.source, &self.cameras))
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut chosen, Source::Simulated, "Simulated endoscope");
                    let mut listed: Vec<u32> = self.cameras.iter().map(|(i, _)| *i).collect();
                    if let Source::Camera(i) = self.source
                        && !listed.contains(&i)
                    {
                        listed.push(i);
                    }
                    for i in listed {
                        ui.selectable_value(&mut chosen, Source::Camera(i), name(Source::Camera(i), &self.cameras));
                    }
                });
            if chosen != self.source {
                self.select(chosen);
            }
            if ui.button("Find cameras").clicked() {
                self.cameras = crate::video::camera::list_cameras();
                self.note = Some((
                    if self.cameras.is_empty() {
                        "No camera found (no /dev/video device).".into()
                    } else {
                        format!("{} camera(s) found.", self.cameras.len())
                    },
                    Instant::now(),
                ));
            }
            ui.add(egui::Slider::new(&mut self.zoom, 1.0..=4.0).text("Zoom").fixed_decimals(1));
            ui.add(
                egui::Slider::new(&mut self.rotation_deg, -180.0..=180.0)
                    .text("Turn °")
                    .fixed_decimals(0),
            );
            if ui.button("Snapshot").clicked() {
                self.snapshot();
            }
        });
        if let Some(st) = self.feed.as_ref().map(VideoFeed::status)
            && !st.formats.is_empty()
            && let crate::video::feed::FeedState::Streaming { format } = &st.state
        {
            // the camera's formats: choosing one reopens it in that format
            let mut chosen = None;
            egui::ComboBox::from_label("Camera format")
                .selected_text(format.as_str())
                .show_ui(ui, |ui| {
                    for m in &st.formats {
                        if ui.selectable_label(m.label == *format, &m.label).clicked() {
                            chosen = Some(m.clone());
                        }
                    }
                });
            if let Some(m) = chosen {
                self.cfg.request = crate::video::camera::FormatRequest {
                    width: Some(m.width),
                    height: Some(m.height),
                    fps: Some(m.fps),
                };
                self.select(self.source);
            }
        }
    }

    /// The pixels on screen now: (width, height, RGBA).
    fn current_pixels(&self) -> Option<(u32, u32, Vec<u8>)> {
        match self.source {
            Source::Simulated => {
                let sim = self.sim.as_ref()?;
                let r = sim.rs.renderer.read();
                let tex = r.callback_resources.get::<EndoscopeRenderer>()?.texture()?;
                crate::ui::gpu::read_rgba(&sim.rs.device, &sim.rs.queue, tex).ok()
            }
            Source::Camera(_) | Source::Injected => {
                let f = self.feed.as_ref()?.latest()?;
                Some((f.width, f.height, f.rgba.to_vec()))
            }
        }
    }

    /// Writes the image on screen as a PNG (off the UI thread).
    pub fn snapshot(&mut self) {
        let Some((w, h, px)) = self.current_pixels() else {
            self.note = Some(("No image to save.".into(), Instant::now()));
            return;
        };
        let dir = self.cfg.snapshot_dir.clone();
        let at = jiff::Timestamp::now();
        let (tx, rx) = std::sync::mpsc::channel();
        let spawned = std::thread::Builder::new().name("snapshot".into()).spawn(move || {
            let _ = tx.send(crate::video::snapshot::save_snapshot(&dir, w, h, &px, at));
        });
        match spawned {
            Ok(_) => self.saving = Some(rx),
            Err(e) => self.note = Some((format!("Snapshot not saved: {e}"), Instant::now())),
        }
    }

    /// The last snapshot's outcome, while it is shown.
    #[must_use]
    pub fn note(&self) -> Option<&str> {
        self.note
            .as_ref()
            .filter(|(_, at)| at.elapsed() < Duration::from_secs(6))
            .map(|(t, _)| t.as_str())
    }

    fn poll_saving(&mut self) {
        if let Some(rx) = &self.saving
            && let Ok(r) = rx.try_recv()
        {
            self.note = Some((
                match r {
                    Ok(p) => format!("Snapshot saved: {}", p.display()),
                    Err(e) => format!("Snapshot not saved: {e}"),
                },
                Instant::now(),
            ));
            self.saving = None;
        }
    }

    /// The texture to draw and its size in pixels, updated from the source.
    fn image(&mut self, ui: &egui::Ui, measured: Option<&Joints>, robot: &Robot) -> Option<Shown> {
        if let Some((k, jpeg)) = self.recorded.clone() {
            return self.recorded_image(ui, k, &jpeg);
        }
        match self.source {
            Source::Simulated => {
                let settings = self.sim_settings();
                let sim = self.sim.as_mut()?;
                let pose = measured.map(|j| robot.forward(j).base_from_tip)?;
                let due = sim.last_render.is_none_or(|t| t.elapsed() >= SIM_PERIOD);
                let moved = sim.last_pose.is_none_or(|p| {
                    (p.translation.vector - pose.translation.vector).norm() > 1e-4 || p.rotation.angle_to(&pose.rotation) > 1e-5
                });
                let mut draw = None;
                let resized = sim.last_size != Some([settings.width_px, settings.height_px]);
                if due && (moved || resized) {
                    // drawn in egui's frame (the callback's prepare), into
                    // the image the last frame did not show
                    sim.current = (sim.current + 1) % 2;
                    sim.last_size = Some([settings.width_px, settings.height_px]);
                    draw = Some((self.phantom.clone(), pose, settings, sim.current));
                    sim.last_pose = Some(pose);
                    sim.last_render = Some(Instant::now());
                    self.sim_frames.push_back(Instant::now());
                }
                while self.sim_frames.front().is_some_and(|t| t.elapsed() > Duration::from_secs(1)) {
                    self.sim_frames.pop_front();
                }
                let s = &settings;
                let age_ms = sim.last_render.map_or(0.0, |t| t.elapsed().as_secs_f64() * 1e3);
                let info = format!(
                    "Simulated endoscope (phantom, not the patient) · {}×{} · {} fps · image age {age_ms:.0} ms",
                    s.width_px,
                    s.height_px,
                    self.sim_frames.len()
                );
                Some(Shown::Simulated {
                    draw,
                    size: [s.width_px, s.height_px],
                    info,
                })
            }
            Source::Camera(_) | Source::Injected => {
                let feed = self.feed.as_ref()?;
                let f = feed.latest()?;
                if f.seq != self.shown_seq {
                    let img = egui::ColorImage::from_rgba_unmultiplied([f.width as usize, f.height as usize], &f.rgba);
                    match &mut self.texture {
                        Some(t) => t.set(img, egui::TextureOptions::LINEAR),
                        None => self.texture = Some(ui.ctx().load_texture("endoscope", img, egui::TextureOptions::LINEAR)),
                    }
                    self.shown_seq = f.seq;
                }
                let st = feed.status();
                let age_ms = (self.clock)().saturating_sub(f.captured_us) as f64 * 1e-3;
                let latency = f.source_latency_us.map_or(String::new(), |l| {
                    format!(" · capture to display {:.0} ms", l as f64 * 1e-3 + age_ms)
                });
                let info = format!(
                    "{} · {}×{} · {:.0} fps · frame age {age_ms:.0} ms{latency}",
                    st.source, f.width, f.height, st.fps
                );
                self.texture.as_ref().map(|t| Shown::Texture {
                    id: t.id(),
                    size: [f.width, f.height],
                    info,
                })
            }
        }
    }

    /// A replay's recorded image, decoded when it changes.
    fn recorded_image(&mut self, ui: &egui::Ui, k: u64, jpeg: &[u8]) -> Option<Shown> {
        if self.recorded_shown.is_none_or(|(shown, _)| shown != k) {
            let img = image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg).ok()?.to_rgba8();
            let size = [img.width(), img.height()];
            let c = egui::ColorImage::from_rgba_unmultiplied([size[0] as usize, size[1] as usize], img.as_raw());
            match &mut self.texture {
                Some(t) => t.set(c, egui::TextureOptions::LINEAR),
                None => self.texture = Some(ui.ctx().load_texture("endoscope", c, egui::TextureOptions::LINEAR)),
            }
            self.recorded_shown = Some((k, size));
        }
        let size = self.recorded_shown.map_or([0, 0], |(_, s)| s);
        self.texture.as_ref().map(|t| Shown::Texture {
            id: t.id(),
            size,
            info: format!("Recorded endoscope video · {}×{} · image {k}", size[0], size[1]),
        })
    }

    /// Records the panel's images into the session's recording.
    pub fn set_video_tap(&mut self, tap: crate::session::video::VideoTap) {
        self.tap = Some(tap);
    }

    /// A replay's recorded image to show in place of the source.
    pub fn set_recorded(&mut self, frame: Option<(u64, std::sync::Arc<Vec<u8>>)>) {
        self.recorded = frame;
    }

    /// Hands the image on screen to the recording when it wants one.
    fn feed_tap(&mut self) {
        let now = (self.clock)();
        if self.recorded.is_none()
            && self.tap.as_mut().is_some_and(|t| t.wants(now))
            && let Some((w, h, px)) = self.current_pixels()
            && let Some(t) = self.tap.as_mut()
        {
            t.offer(now, w, h, px);
        }
    }

    /// Draws the panel into `rect`.
    pub fn show(&mut self, ui: &mut egui::Ui, rect: egui::Rect, s: &Snapshot, robot: &Robot) {
        self.poll_saving();
        let painter = ui.painter_at(rect);
        let measured = s.device.measured.or(s.device.commanded);
        let image = self.image(ui, measured.as_ref(), robot);
        if image.is_some() {
            self.feed_tap();
        }
        painter.rect_stroke(
            rect,
            4.0,
            egui::Stroke::new(1.0, Color32::from_rgb(90, 40, 45)),
            egui::StrokeKind::Inside,
        );
        let rot = self.rotation_deg.to_radians() as f32;
        if let Some(shown) = &image {
            let [w, h] = shown.size();
            // fit, keep the aspect; zoom crops the centre; turn about the centre
            let aspect = w as f32 / h.max(1) as f32;
            let mut size = rect.size();
            if size.x / size.y > aspect {
                size.x = size.y * aspect;
            } else {
                size.y = size.x / aspect;
            }
            match shown {
                Shown::Simulated { draw, .. } => {
                    let ppp = ui.ctx().pixels_per_point();
                    // only the pixels the turned, zoomed image covers (a
                    // software rasteriser pays for every one)
                    let (sin, cos) = (rot.sin().abs(), rot.cos().abs());
                    let z = self.zoom as f32;
                    let bbox = egui::vec2(z * (size.x * cos + size.y * sin), z * (size.x * sin + size.y * cos));
                    let area = egui::Rect::from_center_size(rect.center(), bbox.min(rect.size()));
                    ui.painter().add(egui_wgpu::Callback::new_paint_callback(
                        area,
                        SimCallback {
                            draw: draw.clone(),
                            placement: Placement {
                                fit: [size.x / area.width(), size.y / area.height()],
                                zoom: self.zoom as f32,
                                turn_rad: rot,
                                panel_px: [area.width() * ppp, area.height() * ppp],
                            },
                        },
                    ));
                }
                Shown::Texture { id, .. } => {
                    let c = rect.center();
                    let half = 0.5 / self.zoom as f32;
                    let (sin, cos) = rot.sin_cos();
                    let turn = |v: Vec2| Vec2::new(v.x * cos - v.y * sin, v.x * sin + v.y * cos);
                    let mut mesh = egui::Mesh::with_texture(*id);
                    for (dx, dy) in [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)] {
                        let pos = c + turn(Vec2::new(dx * size.x, dy * size.y));
                        let uv = Pos2::new(0.5 + dx * 2.0 * half, 0.5 + dy * 2.0 * half);
                        mesh.vertices.push(egui::epaint::Vertex {
                            pos,
                            uv,
                            color: Color32::WHITE,
                        });
                    }
                    mesh.indices.extend_from_slice(&[0, 1, 2, 0, 2, 3]);
                    painter.add(egui::Shape::mesh(mesh));
                }
            }
            hud_text(
                &painter,
                rect.left_bottom() + egui::vec2(8.0, -8.0),
                egui::Align2::LEFT_BOTTOM,
                shown.info(),
                13.0,
                WHITE,
            );
        }
        self.hud(&painter, rect, s, robot, rot);
        if let Some(m) = self.message() {
            hud_text(&painter, rect.center(), egui::Align2::CENTER_CENTER, &m, 18.0, AMBER);
        } else if image.is_none() {
            // the simulated view follows the tip's pose, unknown until homed
            let text = if self.source == Source::Simulated && !s.homing.homed() && !s.replay {
                "No view until the unit is homed: the tip's pose is not known yet."
            } else {
                "Waiting for the first image …"
            };
            hud_text(&painter, rect.center(), egui::Align2::CENTER_CENTER, text, 18.0, WHITE);
        }
        if let Some(n) = self.note() {
            hud_text(
                &painter,
                rect.center_bottom() + egui::vec2(0.0, -34.0),
                egui::Align2::CENTER_BOTTOM,
                n,
                14.0,
                WHITE,
            );
        }
    }

    /// The state over the image: mode, segment, deadman, e-stop, warnings,
    /// and where the stick would move the tip in this image.
    fn hud(&self, painter: &egui::Painter, rect: egui::Rect, s: &Snapshot, robot: &Robot, rot: f32) {
        let m = 10.0;
        // while the calibration wizard has the unit, that is the mode
        let calibrating = s.wizard.is_some();
        let mode = match (calibrating, s.mode) {
            (true, _) => "CALIBRATION",
            (false, Mode::Tip) => "TIP MODE",
            (false, Mode::Segment) => match s.segment {
                SegmentSel::Proximal => "SEGMENT MODE · PROXIMAL",
                SegmentSel::Distal => "SEGMENT MODE · DISTAL",
            },
        };
        hud_text(
            painter,
            rect.left_top() + egui::vec2(m, m),
            egui::Align2::LEFT_TOP,
            mode,
            20.0,
            if calibrating { AMBER } else { WHITE },
        );
        let (dm, dc) = if s.deadman {
            ("DEADMAN HELD", GREEN)
        } else if s.tour.is_some() {
            ("DEMO TOUR", AMBER)
        } else {
            ("DEADMAN RELEASED", Color32::from_gray(190))
        };
        // the deadman moves nothing while the wizard has the unit
        if !calibrating {
            hud_text(painter, rect.right_top() + egui::vec2(-m, m), egui::Align2::RIGHT_TOP, dm, 20.0, dc);
        }
        let mut warnings: Vec<(String, Color32)> = Vec::new();
        if s.device.estop {
            warnings.push(("E-STOP".into(), RED));
        }
        if !s.device.faults.is_empty() {
            warnings.push(("FAULT".into(), RED));
        }
        if s.clearance.is_some_and(|c| c.contact()) {
            warnings.push(("WALL CONTACT".into(), RED));
        }
        if s.device.limited.iter().any(|&l| l) {
            warnings.push(("JOINT LIMIT".into(), AMBER));
        }
        // a singular pose (the straight tube is one) matters only where
        // it holds the tip back: in tip mode, off its target (the status
        // bar says it always)
        if s.singular && s.tracking.is_some_and(|t| t.state != TrackState::Following) {
            warnings.push(("SINGULAR".into(), AMBER));
        }
        if let Some(t) = s.tracking.filter(|t| t.state == TrackState::OutOfReach) {
            warnings.push((format!("OUT OF REACH by {:.1} mm", t.lag_mm), AMBER));
        }
        let mut y = rect.top() + m + 34.0;
        for (w, c) in warnings {
            hud_text(painter, egui::pos2(rect.center().x, y), egui::Align2::CENTER_TOP, &w, 26.0, c);
            y += 38.0;
        }
        if let Some(d) = s.clot_distance_mm {
            hud_text(
                painter,
                rect.right_bottom() + egui::vec2(-m, -m - 120.0),
                egui::Align2::RIGHT_BOTTOM,
                &format!("clot {d:.1} mm"),
                if s.tour.is_some() { 20.0 } else { 16.0 },
                WHITE,
            );
        }
        // bottom left, above the source line: the tour's chapter, and above
        // it tip mode's tracking (out of reach is a warning above)
        let mut y = rect.bottom() - m - 26.0;
        if let Some(ch) = s.tour {
            hud_text(
                painter,
                egui::pos2(rect.left() + m, y),
                egui::Align2::LEFT_BOTTOM,
                &format!("TOUR · {ch}"),
                16.0,
                AMBER,
            );
            y -= 24.0;
        }
        if let Some(t) = s.tracking.filter(|t| t.state != TrackState::OutOfReach) {
            let text = crate::ui::status::tracking_words(t);
            let color = crate::ui::status::tracking_color(t.state);
            hud_text(
                painter,
                egui::pos2(rect.left() + m, y),
                egui::Align2::LEFT_BOTTOM,
                &text,
                15.0,
                color,
            );
        }
        // the stick compass, bottom right: the thick arrow is where the stick
        // moves the tip now; the thin one where "stick up" would
        let r = 44.0;
        let c = rect.right_bottom() + egui::vec2(-m - r - 6.0, -m - r - 6.0);
        painter.circle_filled(c, r + 6.0, HUD_BG);
        painter.circle_stroke(c, r, egui::Stroke::new(1.0, Color32::from_gray(120)));
        let to_screen = |d: [f64; 2]| {
            // image (right, up) -> screen (x, y down), turned with the image
            let v = Vec2::new(d[0] as f32, -d[1] as f32);
            let (sin, cos) = rot.sin_cos();
            Vec2::new(v.x * cos - v.y * sin, v.x * sin + v.y * cos)
        };
        if let Some(up) = image_motion(s, robot, [0.0, 1.0]) {
            painter.arrow(c, to_screen(up) * r * 0.8, egui::Stroke::new(1.5, Color32::from_gray(200)));
            painter.text(
                c + to_screen(up) * (r + 1.0),
                egui::Align2::CENTER_CENTER,
                "up",
                egui::FontId::proportional(11.0),
                Color32::from_gray(220),
            );
        }
        let stick = s.stick;
        if stick[0].hypot(stick[1]) > 0.05
            && let Some(d) = image_motion(s, robot, stick)
        {
            let k = stick[0].hypot(stick[1]).min(1.0) as f32;
            painter.arrow(c, to_screen(d) * r * k, egui::Stroke::new(4.0, GREEN));
        }
        painter.text(
            c + egui::vec2(0.0, r + 4.0),
            egui::Align2::CENTER_TOP,
            "stick moves the view",
            egui::FontId::proportional(10.0),
            Color32::from_gray(200),
        );
    }

    /// For UI tests: the texture shown from a camera feed, if any.
    #[must_use]
    pub fn shown_seq(&self) -> u64 {
        self.shown_seq
    }
}

/// What the panel draws this frame.
enum Shown {
    /// The simulated endoscope, drawn by a paint callback; `draw` when a new
    /// image is due.
    Simulated {
        draw: Option<SimDraw>,
        size: [u32; 2],
        info: String,
    },
    /// A camera frame in an egui texture.
    Texture { id: egui::TextureId, size: [u32; 2], info: String },
}

impl Shown {
    fn size(&self) -> [u32; 2] {
        match self {
            Shown::Simulated { size, .. } | Shown::Texture { size, .. } => *size,
        }
    }
    fn info(&self) -> &str {
        match self {
            Shown::Simulated { info, .. } | Shown::Texture { info, .. } => info,
        }
    }
}

/// Text on a dark box, readable over a dark red image.
fn hud_text(painter: &egui::Painter, at: Pos2, align: egui::Align2, text: &str, size: f32, color: Color32) {
    // wrapped to the panel (the painter's clip rect), less the box's margins
    let width = (painter.clip_rect().width() - 24.0).max(40.0);
    let galley = painter.layout(text.to_owned(), egui::FontId::proportional(size), color, width);
    let rect = align.anchor_size(at, galley.size()).expand2(egui::vec2(6.0, 3.0));
    painter.rect_filled(rect, 4.0, HUD_BG);
    painter.galley(rect.min + egui::vec2(6.0, 3.0), galley, color);
}

//! The teleoperation screen driven through its real widgets (egui_kittest,
//! found by label), on the simulated unit and a simulated clock: mode
//! switch, segment selection, deadman, e-stop, and the status strip
//! reacting to each.

use crate::support::mcap_bytes;

use dissector_console::control::controller::{ControlConfig, Controller};
use dissector_console::control::stepped::{SteppedControl, tick_until_homed};
use dissector_console::ui::app::ConsoleApp;
use dissector_console::unit::open::demo_device;
use dissector_core::Robot;
use egui_kittest::Harness;
use egui_kittest::kittest::Queryable;

/// The demo unit, homed (every power-up is, demo mode by itself) before
/// the screen opens, stepped on 10 ms a frame.
fn homed_demo(robot: &Robot, cfg: ControlConfig) -> SteppedControl {
    let mut c = Controller::new(demo_device(robot.clone(), 3), cfg, true);
    let mut t = 0;
    assert!(tick_until_homed(&mut c, &mut t, 30_000_000), "the demo unit homes");
    SteppedControl::starting_at(c, t, 10_000)
}

fn harness() -> Harness<'static, ConsoleApp> {
    let robot = Robot::default();
    // no demo tour here: the test is the operator
    let cfg = ControlConfig {
        tour_after_idle_us: None,
        ..ControlConfig::default()
    };
    let control = homed_demo(&robot, cfg);
    let mut h = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .build_eframe(move |_cc| ConsoleApp::new(Box::new(control), robot, None));
    // 0.3 s of simulated time: link up, drives on
    h.run_steps(30);
    h
}

fn shows(h: &Harness<'_, ConsoleApp>, text: &str) -> bool {
    h.query_all_by_label(text).next().is_some()
}

#[test]
fn status_strip_shows_the_link_and_drives() {
    let h = harness();
    assert!(shows(&h, "CONNECTED"));
    assert!(shows(&h, "ON"), "drives on in demo mode");
    assert!(shows(&h, "SEGMENT") && shows(&h, "DISTAL"));
    assert!(shows(&h, "released"), "deadman released with no input");
}

#[test]
fn mode_switch_and_segment_selection() {
    let mut h = harness();
    h.get_by_label("Tip mode").click();
    h.run_steps(3);
    assert!(shows(&h, "TIP"), "status strip says TIP");
    h.get_by_label("Segment mode").click();
    h.run_steps(3);
    assert!(
        h.query_all_by_label("SEGMENT").count() == 2 && !shows(&h, "TIP"),
        "the MODE chip says SEGMENT"
    );
    h.get_by_label("Proximal").click();
    h.run_steps(3);
    assert!(shows(&h, "PROXIMAL"));
    h.get_by_label("Distal").click();
    h.run_steps(3);
    assert!(shows(&h, "DISTAL"));
}

#[test]
fn deadman_key_moves_only_while_held() {
    let mut h = harness();
    let d_d = |h: &Harness<'_, ConsoleApp>| h.state().snapshot().unwrap().device.commanded.unwrap().d_d_mm;
    // the stick alone does nothing
    h.key_down(egui::Key::ArrowRight);
    h.run_steps(20);
    assert!(d_d(&h).abs() < 1e-3, "no motion without the deadman");
    h.key_down(egui::Key::Space);
    h.run_steps(40);
    assert!(shows(&h, "HELD"), "deadman held");
    let bent = d_d(&h);
    assert!(bent > 0.5, "stick right bends the distal segment: d_d = {bent}");
    h.key_up(egui::Key::Space);
    // the key sample expires 100 ms after the last frame that sent it held
    h.run_steps(15);
    assert!(shows(&h, "released"));
    let held_at = d_d(&h);
    h.run_steps(30);
    assert_eq!(d_d(&h), held_at, "released: the segment holds");
    h.key_up(egui::Key::ArrowRight);
}

#[test]
fn estop_latches_and_reset_clears() {
    let mut h = harness();
    h.get_by_label("E-STOP  (Esc)").click();
    h.run_steps(5);
    assert!(shows(&h, "PRESSED"), "status strip shows the e-stop");
    assert!(shows(&h, "OFF"), "drives off");
    h.get_by_label("Enable drives").click();
    h.run_steps(5);
    assert!(shows(&h, "PRESSED") && shows(&h, "OFF"), "enable refused while e-stopped");
    h.get_by_label("Reset").click();
    h.run_steps(5);
    assert!(shows(&h, "clear"));
    h.get_by_label("Enable drives").click();
    h.run_steps(10);
    assert!(shows(&h, "ON"), "drives on again after reset and enable");
}

#[test]
fn escape_is_a_one_key_estop() {
    let mut h = harness();
    h.key_press(egui::Key::Escape);
    h.run_steps(5);
    assert!(shows(&h, "PRESSED"));
}

/// A camera that sends one frame, then hangs in its driver.
struct HangingCamera {
    sent: bool,
    release: std::sync::mpsc::Receiver<()>,
}

impl dissector_console::video::feed::FrameSource for HangingCamera {
    fn open(&mut self) -> Result<(String, Vec<dissector_console::video::feed::CameraMode>), dissector_console::video::feed::VideoError> {
        let mode = |fps| dissector_console::video::feed::CameraMode {
            width: 8,
            height: 8,
            fps,
            label: format!("8x8 {fps} fps"),
        };
        Ok(("8x8 30 fps".into(), vec![mode(30), mode(15)]))
    }
    fn next_frame(&mut self) -> Result<dissector_console::video::feed::RawFrame, dissector_console::video::feed::VideoError> {
        if !self.sent {
            self.sent = true;
            return Ok(dissector_console::video::feed::RawFrame {
                width: 8,
                height: 8,
                rgba: vec![90; 8 * 8 * 4],
                age_at_delivery_us: None,
            });
        }
        // blocks until the test ends
        let _ = self.release.recv();
        Err(dissector_console::video::feed::VideoError::Disconnected("test over".into()))
    }
}

#[test]
fn a_stalled_camera_is_reported_while_the_console_stays_responsive() {
    use std::sync::atomic::{AtomicU64, Ordering};
    let robot = Robot::default();
    let cfg = ControlConfig {
        tour_after_idle_us: None,
        ..ControlConfig::default()
    };
    let control = homed_demo(&robot, cfg);
    let now = std::sync::Arc::new(AtomicU64::new(0));
    let clock: dissector_console::video::feed::Clock = {
        let now = now.clone();
        std::sync::Arc::new(move || now.load(Ordering::SeqCst))
    };
    let (_release, rx) = std::sync::mpsc::channel::<()>();
    let rx = std::sync::Mutex::new(Some(rx));
    let mut h = Harness::builder().with_size(egui::vec2(1280.0, 800.0)).build_eframe(move |_cc| {
        let mut app = ConsoleApp::with_video(Box::new(control), robot, None, Default::default(), true, clock);
        let release = rx.lock().unwrap().take().unwrap();
        app.video_mut()
            .use_feed("Hanging camera", move || Box::new(HangingCamera { sent: false, release }));
        app
    });
    // the first frame arrives and is shown
    let until = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while h.state().video_shown_seq() == 0 {
        assert!(std::time::Instant::now() < until, "the first frame was never shown");
        h.run_steps(1);
    }
    assert_eq!(h.state().video_message(), None);
    assert!(shows(&h, "Camera format"), "the camera's formats can be chosen");
    // the camera hangs: two seconds later the screen says so ...
    now.fetch_add(2_000_000, Ordering::SeqCst);
    h.run_steps(3);
    let m = h.state().video_message().expect("a message over the video");
    assert!(m.contains("no new image for 2.0 s"), "{m}");
    // ... and every control still answers
    h.get_by_label("E-STOP  (Esc)").click();
    h.run_steps(5);
    assert!(shows(&h, "PRESSED"), "the e-stop works while the camera hangs");
    h.get_by_label("Tip mode").click();
    h.run_steps(3);
    assert!(shows(&h, "TIP"));
}

/// A headless demo session of `seconds` recorded into a fresh directory:
/// (the directory, the recording).
fn recorded_demo(name: &str, seconds: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("dissector-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("s.mcap");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .args(["demo", "--headless", "--seconds", seconds, "--record"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    (dir, path)
}

#[test]
fn a_recorded_session_replays_with_play_and_pause_and_drives_nothing() {
    use dissector_console::session::replay::{Recording, ReplayControl};
    let (dir, path) = recorded_demo("replay", "2");
    let rec = Recording::load(&path).unwrap();
    let (a, b) = rec.span_us();
    assert!(b - a > 1_500_000, "{a} {b}");
    let at_start = rec.snapshot_at(a);
    let mut h = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .build_eframe(move |_cc| ConsoleApp::new(Box::new(ReplayControl::new(rec)), Robot::default(), None));
    h.run_steps(3);
    assert!(shows(&h, "REPLAY"), "the status strip says it is a replay");
    assert_eq!(h.state().snapshot().unwrap().t_us, a, "paused at the start");
    assert_eq!(h.state().snapshot().unwrap().device.commanded, at_start.device.commanded);
    h.get_by_label("Play").click();
    h.run_steps(2);
    std::thread::sleep(std::time::Duration::from_millis(300));
    h.run_steps(2);
    let t = h.state().snapshot().unwrap().t_us;
    assert!(t >= a + 250_000, "playing moves on: {} us", t - a);
    h.get_by_label("Pause").click();
    h.run_steps(2);
    let paused = h.state().snapshot().unwrap().t_us;
    std::thread::sleep(std::time::Duration::from_millis(100));
    h.run_steps(2);
    assert_eq!(h.state().snapshot().unwrap().t_us, paused, "paused stays");
    // nothing that would move a robot is offered, and keys reach nothing
    assert!(!shows(&h, "E-STOP  (Esc)") && !shows(&h, "Enable drives") && !shows(&h, "Tip mode"));
    h.key_press(egui::Key::Escape);
    h.run_steps(2);
    assert!(!shows(&h, "PRESSED"), "a replay has no unit to stop");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A damaged recording replays what could be read, under a banner that
/// says what was lost (and an intact one has none).
#[test]
fn a_damaged_recording_replays_under_a_banner_saying_what_was_lost() {
    use dissector_console::session::replay::{Recording, ReplayControl};
    let (dir, path) = recorded_demo("replay-damaged", "3");
    let intact = Recording::load(&path).unwrap();
    let mut h = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .build_eframe(move |_cc| ConsoleApp::new(Box::new(ReplayControl::new(intact)), Robot::default(), None));
    h.run_steps(3);
    assert!(!has_text(&h, "RECORDING DAMAGED"), "an intact file has no banner");
    // bytes flipped inside the middle chunk (records: opcode, u64 length)
    let mut bytes = std::fs::read(&path).unwrap();
    let chunks = mcap_bytes::chunks(&bytes);
    let (c, len) = chunks[chunks.len() / 2];
    let mid = c + 9 + len / 2;
    for b in &mut bytes[mid..mid + 32] {
        *b ^= 0xa5;
    }
    let bad = dir.join("bad.mcap");
    std::fs::write(&bad, &bytes).unwrap();
    let rec = Recording::load(&bad).unwrap();
    let mut h = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .build_eframe(move |_cc| ConsoleApp::new(Box::new(ReplayControl::new(rec)), Robot::default(), None));
    h.run_steps(3);
    assert!(shows(&h, "REPLAY"));
    assert!(has_text(&h, "RECORDING DAMAGED"), "the banner");
    assert!(has_text(&h, "messages lost"), "how many were lost");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_replay_is_validated_against_a_tracker_file_with_a_table_plot_and_export() {
    use dissector_console::session::replay::{Recording, ReplayControl};
    use dissector_core::validation::{sample, standard_normal};
    use egui::accesskit::Role;
    let (dir, path) = recorded_demo("replay-val", "4");
    let rec = Recording::load(&path).unwrap();
    // a tracker at 40 Hz in its own frame and clock, 0.2 mm noise per axis
    let track = rec.model_track(&Robot::default());
    let frame = nalgebra::Isometry3::new(nalgebra::Vector3::new(30.0, -20.0, 100.0), nalgebra::Vector3::new(0.2, 0.4, -0.9));
    let (t0, t1) = (track[0].t_s, track.last().unwrap().t_s);
    let mut rng = 11u64;
    let mut csv = String::from("Timestamp,Tx,Ty,Tz,Quality\n");
    let mut t = t0;
    while t < t1 {
        let p = sample(&track, t).unwrap();
        let noise = nalgebra::Vector3::new(standard_normal(&mut rng), standard_normal(&mut rng), standard_normal(&mut rng)) * 0.2;
        let q = frame.inverse() * (p + noise);
        csv.push_str(&format!("{:.4},{:.4},{:.4},{:.4},0.1\n", t + 1.5, q.x, q.y, q.z));
        t += 0.025;
    }
    let tracker = dir.join("aurora.csv");
    std::fs::write(&tracker, csv).unwrap();
    let mut h = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .build_eframe(move |_cc| ConsoleApp::new(Box::new(ReplayControl::new(rec)), Robot::default(), None));
    h.run_steps(3);
    h.get_by_role_and_label(Role::TextInput, "Tracker CSV").focus();
    h.run_steps(1);
    h.get_by_role_and_label(Role::TextInput, "Tracker CSV")
        .type_text(&tracker.display().to_string());
    h.run_steps(2);
    h.get_by_label("Validate").click();
    for _ in 0..100 {
        h.run_steps(1);
        if shows(&h, "Bending plane") {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(shows(&h, "Bending plane"), "the report's table is shown");
    // the window's first frame only sizes it
    h.run_steps(3);
    let rmse = h
        .query_all_by_label_contains("RMSE ")
        .find_map(|n| n.value().filter(|l| l.contains("maximum")))
        .expect("the RMSE line");
    eprintln!("{rmse}");

    let v: f64 = rmse.split_whitespace().nth(1).unwrap().parse().unwrap();
    let expected = 0.2 * 3f64.sqrt();
    assert!((v - expected).abs() < 0.15 * expected, "{rmse} vs {expected:.3}");
    assert!(
        shows(&h, "0°") || shows(&h, "45°") || shows(&h, "90°") || shows(&h, "135°"),
        "a row per bending plane"
    );
    h.get_by_label("Export CSV").click();
    h.run_steps(2);
    let pairs = std::fs::read_to_string(dir.join("aurora-pairs.csv")).expect("the pairs exported beside the tracker file");
    assert!(pairs.starts_with("t_s,model_x_mm") && pairs.lines().count() > 100);
    assert!(h.query_all_by_label_contains("Written to").next().is_some());
    // a file that is not there is said, and the replay goes on
    h.get_by_role_and_label(Role::TextInput, "Tracker CSV").focus();
    h.run_steps(1);
    h.get_by_role_and_label(Role::TextInput, "Tracker CSV").type_text("-missing");
    h.run_steps(1);
    h.get_by_label("Validate").click();
    for _ in 0..40 {
        h.run_steps(1);
        if h.query_all_by_label_contains("Validation failed").next().is_some() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(25));
    }
    assert!(h.query_all_by_label_contains("cannot read").next().is_some());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The console on an uncalibrated simulated unit (hidden offsets from
/// `seed`), calibrations in `dir`, 100 ms of simulated time a frame.
fn uncalibrated(seed: u64, dir: &std::path::Path, fault: Option<dissector_device::sim::UnitFault>) -> Harness<'static, ConsoleApp> {
    use dissector_device::link::{Link, LinkTiming, SimTransport, Transport};
    use dissector_device::sim::SimUnit;
    use dissector_device::supervisor::{Device, SupervisorConfig};
    let mut unit = SimUnit::numbered(seed);
    if let Some(f) = fault {
        unit.inject(f);
    }
    let t: Box<dyn Transport> = Box::new(SimTransport::new(unit));
    let dev = Device::new(Link::new(t, LinkTiming::default()), Robot::default(), SupervisorConfig::default());
    let cfg = ControlConfig {
        tour_after_idle_us: None,
        ..ControlConfig::default()
    };
    let mut c = Controller::new(dev, cfg, false);
    c.set_calibration_source(dissector_console::unit::calibrations::CalibrationSource::Dir(dir.to_owned()));
    let control = SteppedControl::new(c, 100_000);
    let mut h = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .build_eframe(move |_cc| ConsoleApp::new(Box::new(control), Robot::default(), None));
    h.state_mut().set_calibration_dir(dir.to_owned());
    h.run_steps(3);
    h
}

fn has_text(h: &Harness<'_, ConsoleApp>, text: &str) -> bool {
    h.query_all_by_label_contains(text).next().is_some()
}

/// Frames until `text` shows (at most `frames`).
fn until(h: &mut Harness<'_, ConsoleApp>, text: &str, frames: usize) -> bool {
    for _ in 0..frames {
        if has_text(h, text) {
            return true;
        }
        h.run_steps(1);
    }
    has_text(h, text)
}

/// Turns and bends the segment being aligned by about `turn_deg` and
/// `bend_mm`, with the window's coarse and fine buttons.
fn align(h: &mut Harness<'_, ConsoleApp>, turn_deg: f64, bend_mm: f64) {
    let mut left = turn_deg;
    for step in [10.0, 1.0, 0.1] {
        while left.abs() >= step * 0.5 {
            let d = step * left.signum();
            h.get_by_label(&format!("Turn {d:+}°")).click();
            h.run_steps(2);
            left -= d;
        }
    }
    let mut left = bend_mm;
    for step in [0.25, 0.05, 0.01] {
        while left.abs() >= step * 0.5 {
            let d = step * left.signum();
            h.get_by_label(&format!("Bend {d:+} mm")).click();
            h.run_steps(2);
            left -= d;
        }
    }
    h.run_steps(10);
}

#[test]
fn the_calibration_wizard_steps_through_its_screens_and_unlocks_teleoperation() {
    let dir = std::env::temp_dir().join(format!("dissector-ui-cal-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut h = uncalibrated(9, &dir, None);
    // no calibration: said, and the drives stay off
    assert!(shows(&h, "NONE"), "the status strip says no calibration");
    assert!(has_text(&h, "No usable calibration for unit SIM-0009"));
    h.get_by_label("Enable drives").click();
    h.run_steps(2);
    assert!(has_text(&h, "Drives not enabled: no calibration"));
    assert!(!h.state().snapshot().unwrap().device.enabled);
    // the wizard: preparation, then Start
    h.get_by_label("Calibration…").click();
    // the window's first frame only sizes it
    h.run_steps(4);
    assert!(shows(&h, "Ready") && has_text(&h, "Park the unit as shipped"));
    h.get_by_label("Start").click();
    assert!(until(&mut h, "Encoders: running", 50), "the encoder step runs");
    assert!(until(&mut h, "Hall origins: running", 400), "then the hall sweeps");
    assert!(
        until(&mut h, "Hall sensor of the proximal translation", 50),
        "with the sweep plotted live"
    );
    assert!(
        until(&mut h, "Bending and rotation zero: your turn", 800),
        "then the operator's turn"
    );
    assert!(has_text(&h, "Straighten the proximal segment"));
    // jogs, shown, then confirm each segment
    h.get_by_label("Turn +1°").click();
    h.run_steps(3);
    h.get_by_label("Bend +0.01 mm").click();
    h.run_steps(3);
    assert!(has_text(&h, "turned +1.00°, bent +0.010 mm"), "the jogs are counted");
    // the operator brings each segment onto the mark, watching it (the
    // test watches a twin of the simulated unit: the same seed, the same pose)
    let twin = dissector_device::sim::SimUnit::numbered(9).truth().power_on_joints;
    align(&mut h, -twin.phi_p_rad.to_degrees() - 1.0, -twin.d_p_mm - 0.01);
    h.get_by_label("Confirm: straight and on the mark").click();
    assert!(until(&mut h, "Straighten the distal segment", 20));
    align(&mut h, -(twin.phi_p_rad + twin.phi_d_rad).to_degrees(), -twin.d_d_mm);
    h.get_by_label("Confirm: straight and on the mark").click();
    assert!(until(&mut h, "Calibration complete", 200), "verification passes");
    assert!(has_text(&h, "Pose \"straight, at the origins\""));
    // save: the file, in force, teleoperation allowed
    h.get_by_label("Save calibration").click();
    h.run_steps(3);
    let path = dir.join("SIM-0009.toml");
    let text = std::fs::read_to_string(&path).expect("saved under the unit's serial");
    let cal = dissector_core::calibration::CalibrationFile::from_toml_str("saved", &text).unwrap();
    assert_eq!(cal.unit_serial, "SIM-0009");
    assert!(has_text(&h, "in force now"));
    assert!(shows(&h, "ok"), "the status strip says calibrated");
    h.get_by_label("Close").click();
    h.run_steps(2);
    assert!(h.state().snapshot().unwrap().wizard.is_none());
    h.get_by_label("Enable drives").click();
    h.run_steps(3);
    assert!(
        h.state().snapshot().unwrap().device.enabled,
        "teleoperation allowed now: {:#?}",
        h.state().snapshot().unwrap().log.iter().rev().take(8).collect::<Vec<_>>()
    );
    // a console started again finds the file
    drop(h);
    let h = uncalibrated(9, &dir, None);
    assert!(shows(&h, "ok") && has_text(&h, "Calibration of unit SIM-0009"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_failed_calibration_step_says_why_and_offers_retry_and_cancel() {
    let dir = std::env::temp_dir().join(format!("dissector-ui-calfail-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut h = uncalibrated(4, &dir, Some(dissector_device::sim::UnitFault::WeakMagnet(2)));
    h.get_by_label("Calibration…").click();
    // the window's first frame only sizes it
    h.run_steps(4);
    h.get_by_label("Start").click();
    assert!(until(&mut h, "Encoders: failed", 50));
    assert!(has_text(&h, "proximal lead magnetic encoder's field is too weak"));
    h.get_by_label("Retry").click();
    assert!(until(&mut h, "Encoders: failed", 50), "the fault is still there");
    h.get_by_label("Cancel").click();
    h.run_steps(2);
    assert!(shows(&h, "Cancelled"));
    assert!(!h.state().snapshot().unwrap().device.enabled, "drives off");
    assert!(!dir.join("SIM-0004.toml").exists(), "nothing saved");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The 3D view draws a new image only when what it shows changed: a still
/// tube (the encoders' noise included) is not drawn again; a display option
/// switched draws one image, then none again.
#[test]
fn the_3d_view_is_drawn_again_only_when_what_it_shows_changed() {
    let robot = Robot::default();
    let cfg = ControlConfig {
        tour_after_idle_us: None,
        ..ControlConfig::default()
    };
    let control = homed_demo(&robot, cfg);
    let rs = egui_kittest::wgpu::create_render_state(egui_kittest::wgpu::default_wgpu_setup(), Default::default());
    let mut h = Harness::builder()
        .with_size(egui::vec2(1280.0, 800.0))
        .renderer(egui_kittest::wgpu::WgpuTestRenderer::from_render_state(rs))
        .build_eframe(move |cc| ConsoleApp::new(Box::new(control), robot, cc.wgpu_render_state.as_ref()));
    // the frame budget held: on a loaded machine its wall-clock frame
    // intervals would change the view's resolution, and so draw it again
    h.state_mut().hold_resolution_rung(2);
    // drives on, the tube settled where homing left it
    h.run_steps(150);
    let before = h.state().view3d_images();
    assert!(before > 0, "the view drew its first image");
    h.run_steps(60);
    assert_eq!(h.state().view3d_images(), before, "a still tube: no new image in 60 frames (0.6 s)");
    h.get_by_label("Measured shape (ghost)").click();
    h.run_steps(30);
    assert_eq!(h.state().view3d_images(), before + 1, "the ghost hidden: one new image");
}

/// The joint plots drawn from histories that give egui_plot's own fit
/// bounds of no width (in a debug build its `debug_assert!` ended the
/// window): one sample, a constant, values 1e-17 apart, none at all.
#[test]
fn the_joint_plots_draw_one_sample_a_constant_and_values_a_rounding_error_apart() {
    use dissector_console::control::contract::HistorySample;
    use dissector_core::Joints;
    use std::sync::Arc;
    let c = Controller::new(demo_device(Robot::default(), 3), ControlConfig::default(), true);
    let base = c.snapshot(0);
    let at = |t: f64, v: f64| -> HistorySample {
        let j = Joints {
            q_p_mm: v,
            d_p_mm: v,
            phi_p_rad: v,
            q_d_mm: v,
            d_d_mm: v,
            phi_d_rad: v,
        };
        (t, j, Some(j))
    };
    let histories: Vec<Vec<HistorySample>> = vec![
        vec![],
        vec![at(7.483_179, -2.95e-17)],
        vec![at(7.483_179, -2.95e-17), at(7.483_179, 6.05e-18)],
        (0..100).map(|k| at(f64::from(k) * 0.1, 2.836)).collect(),
        (0..100).map(|k| at(f64::from(k) * 0.1, 1e-17 * f64::from(k % 2))).collect(),
    ];
    for history in histories {
        let mut s = base.clone();
        s.history = Arc::new(history.clone());
        let mut h = Harness::builder()
            .with_size(egui::vec2(400.0, 400.0))
            .build_ui(move |ui| dissector_console::ui::plots::plots(ui, &s));
        h.run_steps(3);
        assert!(
            h.query_all_by_label("Proximal joints").next().is_some(),
            "{} samples drawn",
            history.len()
        );
    }
}

//! Demo mode, and the headless run `dissector-console demo --headless`:
//! the control stack without a window, against demo mode's simulated unit
//! or, with `--config FILE`, the unit the configuration names (serial,
//! UDP, or a simulated one): a lab checks a unit's bring-up with it. Every
//! power-up is homed first (an in-process simulated unit's questions are
//! answered by a simulated operator; another unit's are asked on stderr and
//! answered on stdin); then a scripted stick drives it. The report is JSON.

use crate::config::{DeviceConfig, Transport};
use crate::control::contract::{CalibrationState, HomingState, InputPoller, InputSample, InputSource, Intent, Mode, SegmentSel, Severity};
use crate::control::controller::{ControlConfig, Controller};
use crate::control::realtime;
use crate::launch::window::{self, Options};
use crate::limits;
use crate::session::record::{RecordOptions, Recorder, recording_path};
use crate::signals::StopRequest;
use crate::unit::calibrations::CalibrationSource;
use crate::unit::open::open_device;
use clap::Args;
use dissector_core::Robot;
use dissector_device::homing::{Action, HomingStatus, HomingStep, Question};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Run the control stack without a window and print loop statistics.
    #[arg(long)]
    headless: bool,
    /// How long the session runs once the unit is homed, seconds (the
    /// scripted stick: the first half in segment mode, the second in tip mode).
    #[arg(long, allow_negative_numbers = true, default_value_t = 10.0, value_parser = crate::limits::finite_in(0.001, MAX_SECONDS, " s (a day)"))]
    seconds: f64,
    /// Control rate, Hz.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1000.0, value_parser = crate::limits::finite_in(10.0, 5000.0, " Hz"))]
    rate_hz: f64,
    /// Record the session in MCAP: a file, or a folder for a file named by
    /// date, time and unit serial.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Play the demo tour (as the window's demo mode does when nobody is at
    /// the stick) instead of the scripted stick.
    #[arg(long)]
    tour: bool,
    /// Write over an existing recording file.
    #[arg(long)]
    overwrite: bool,
    /// Make the recording's writes fail after this many bytes, as a disk
    /// filling up would (for the test of a full disk).
    #[arg(long, hide = true, value_name = "BYTES")]
    fail_record_after_bytes: Option<u64>,
    /// The unit to drive (device configuration: serial, UDP or a simulated
    /// unit); demo mode's simulated unit without it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

/// A scripted operator for the headless run: holds the deadman and circles
/// the stick, first bending the distal segment, then in tip mode.
struct ScriptedStick {
    start: Instant,
}

impl InputPoller for ScriptedStick {
    fn poll(&mut self, now_us: u64, _log: &mut dyn FnMut(Severity, String)) -> Option<InputSample> {
        let t = self.start.elapsed().as_secs_f64();
        let a = t * 0.8;
        Some(InputSample {
            t_us: now_us,
            source: InputSource::Joystick,
            x: 0.6 * a.cos(),
            y: 0.6 * a.sin(),
            advance: if (t % 4.0) < 2.0 { 0.3 } else { 0.0 },
            retract: if (t % 4.0) >= 2.0 { 0.3 } else { 0.0 },
            deadman: true,
            ..InputSample::idle(now_us, InputSource::Joystick)
        })
    }
}

/// The longest headless session, seconds (a day).
const MAX_SECONDS: f64 = 86_400.0;
/// How long homing may take before the headless demo gives up, seconds.
const HOMING_TIMEOUT_S: f64 = 300.0;

/// The homing's outcome for the JSON report.
fn homing_json(h: &HomingState, homed: bool, seconds: f64) -> serde_json::Value {
    let (state, detail) = match h {
        HomingState::Homed { boot_id } => ("homed", json!({ "boot_id": format!("{boot_id:08x}") })),
        HomingState::Homing(v) => (
            "homing",
            json!({ "step": v.step.title(), "status": format!("{:?}", v.status), "results": v.results }),
        ),
        HomingState::NotHomed(why) => ("not homed", json!({ "why": why })),
        HomingState::Unknown => ("unknown", json!({})),
    };
    json!({ "homed": homed, "state": state, "seconds": seconds, "detail": detail })
}

/// The operator's answer to `q`, read as one line of stdin: `straight`,
/// `towards`, `away` (the segment), `out`, `in` (the distal tube).
fn ask_stdin(q: Question) -> Option<Action> {
    let answers = match q {
        Question::Straight { .. } => ["straight", "towards", "away"].as_slice(),
        Question::DistalOut => ["out", "in"].as_slice(),
    };
    thread_local! {
        // a bounded line: an answer is a word
        static ANSWERS: std::cell::RefCell<limits::Lines<std::io::StdinLock<'static>>> =
            std::cell::RefCell::new(limits::lines_of_at_most(std::io::stdin().lock(), 256));
    }
    eprintln!("{}", json!({ "question": q.text(), "answers": answers }));
    loop {
        let line = match ANSWERS.with(|a| a.borrow_mut().next())? {
            Ok(line) => line,
            Err(e) => {
                eprintln!("{}", json!({ "not_an_answer": e.to_string(), "answers": answers }));
                if e.ends_input() {
                    return None; // no operator
                }
                continue;
            }
        };
        let a = match line.trim() {
            "straight" => Action::Straight,
            "towards" => Action::BentTowardsMark,
            "away" => Action::BentAwayFromMark,
            "out" => Action::DistalOut,
            "in" => Action::DistalIn,
            other => {
                eprintln!(
                    "{}",
                    json!({ "not_an_answer": limits::quote(other, limits::QUOTE_MAX_CHARS), "answers": answers })
                );
                continue;
            }
        };
        return Some(a);
    }
}

/// Waits until the unit is homed with its drives on, homing has failed or
/// was refused, or `stop` says so; asks the operator on stdin when homing
/// asks and nobody simulated answers. Returns (homed, seconds, stopped).
fn wait_for_homing(handle: &realtime::ControlHandle, stop: &StopRequest, ask: bool) -> (bool, f64, bool) {
    let began = Instant::now();
    let mut asked: Option<(HomingStep, Question, usize)> = None;
    let mut enable_sent = false;
    while began.elapsed().as_secs_f64() < HOMING_TIMEOUT_S {
        if stop.sleep(Duration::from_millis(20)) {
            return (false, began.elapsed().as_secs_f64(), true);
        }
        let Some(s) = handle.latest() else { continue };
        if s.homing.homed() && s.device.enabled {
            return (true, began.elapsed().as_secs_f64(), false);
        }
        if s.homing.homed() && !enable_sent {
            // demo mode enables its drives by itself; another unit is asked to
            enable_sent = true;
            handle.send(Intent::Enable);
        }
        let refused = matches!(s.calibration, CalibrationState::Missing(_));
        let failed = match &s.homing {
            HomingState::Homing(v) => matches!(v.status, HomingStatus::Failed(_) | HomingStatus::Cancelled),
            HomingState::NotHomed(why) => why.starts_with("homing failed") || why.starts_with("homing was cancelled"),
            _ => false,
        };
        if refused || failed || !s.device.faults.is_empty() {
            return (false, began.elapsed().as_secs_f64(), false);
        }
        if let HomingState::Homing(v) = &s.homing
            && let HomingStatus::Asking(q) = v.status
            && ask
        {
            // a question is asked once (the next snapshot may still show it)
            let this = (v.step, q, v.results.len());
            if asked != Some(this) {
                asked = Some(this);
                match ask_stdin(q) {
                    Some(a) => handle.send(Intent::Homing(a)),
                    None => {
                        eprintln!("dissector-console demo: homing asks the operator, and stdin is closed: homing cancelled");
                        handle.send(Intent::Homing(Action::Cancel))
                    }
                };
            }
        }
    }
    (false, began.elapsed().as_secs_f64(), false)
}

pub fn run(args: DemoArgs) -> ExitCode {
    if !args.headless {
        return window::run(Options {
            device: DeviceConfig::default(),
            frame_stats: false,
            record_dir: Some("recordings".into()),
        });
    }
    let valid = args.seconds.is_finite()
        && args.seconds > 0.0
        && args.seconds <= MAX_SECONDS
        && args.rate_hz.is_finite()
        && (10.0..=5000.0).contains(&args.rate_hz);
    if !valid {
        eprintln!(
            "dissector-console demo: --seconds {} and --rate-hz {}: the seconds must be within 0 … {MAX_SECONDS} (a day), the rate within 10 … 5000",
            args.seconds, args.rate_hz
        );
        return ExitCode::from(2);
    }
    let device_cfg = match &args.config {
        None => DeviceConfig::default(),
        Some(path) => match DeviceConfig::load(path) {
            Ok(c) => c,
            Err(e) => {
                eprintln!("dissector-console demo: {e}");
                return ExitCode::from(2);
            }
        },
    };
    let demo = device_cfg.transport.is_demo();
    let in_process = matches!(device_cfg.transport, Transport::Sim(_));
    let robot = Robot::default();
    let device = match open_device(&device_cfg, &robot) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("dissector-console demo: {e}");
            return ExitCode::from(2);
        }
    };
    let cfg = ControlConfig {
        rate_hz: args.rate_hz,
        tour_after_idle_us: args.tour.then_some(0),
        ..ControlConfig::default()
    };
    let mut controller = Controller::new(device, cfg, demo);
    controller.expect_unit(device_cfg.unit_serial.clone());
    controller.set_calibration_source(if demo {
        CalibrationSource::BuiltIn
    } else {
        CalibrationSource::Dir(device_cfg.calibration_dir.clone())
    });
    // headless, homing starts by itself: whoever runs it asked for it
    controller.set_auto_homing(true);
    // a simulated tube moves in the phantom; a real one in whatever it is in
    controller.set_phantom(in_process.then(|| device_cfg.video.phantom.clone()));
    let serial = device_cfg.unit_serial.clone().unwrap_or_else(|| match &device_cfg.transport {
        Transport::Sim(s) => s.serial.clone(),
        _ => "unit".into(),
    });
    // the console clock's zero (the recording's times count from it)
    let start = Instant::now();
    let recorder = match &args.record {
        None => None,
        Some(target) => {
            let path = recording_path(target, &serial);
            let meta = [
                ("unit_serial", serial.clone()),
                ("mode", "demo --headless".to_owned()),
                ("started_utc", jiff::Timestamp::now().to_string()),
                ("console", env!("CARGO_PKG_VERSION").to_owned()),
            ];
            let opts = RecordOptions {
                overwrite: args.overwrite,
                fail_after_bytes: args.fail_record_after_bytes,
                ..RecordOptions::new(start)
            };
            match Recorder::start(&path, &meta, opts) {
                Ok(r) => {
                    controller.set_recorder(Some(Box::new(r.sink())));
                    Some(r)
                }
                Err(e) => {
                    eprintln!("dissector-console demo: {e}");
                    return ExitCode::from(2);
                }
            }
        }
    };
    let stop = StopRequest::install();
    let operator: Vec<Box<dyn InputPoller>> = if args.tour {
        Vec::new()
    } else {
        vec![Box::new(ScriptedStick { start })]
    };
    let handle = realtime::spawn(controller, operator, start);
    if !args.tour {
        handle.send(Intent::SelectSegment(SegmentSel::Distal));
    }
    // every power-up is homed first: the session's seconds count from there
    let (homed, homing_s, mut stopped) = wait_for_homing(&handle, &stop, !in_process);
    // the session's page faults count from here: homing runs code only it runs
    let faults_homing = handle.page_faults_in_loop();
    let total = Duration::from_secs_f64(args.seconds);
    // SIGINT or SIGTERM ends the session early, its recording finished
    if homed && !stopped {
        stopped = stop.sleep(total / 2);
        if !stopped {
            // the scripted operator goes on in tip mode (the tour chooses its own)
            if !args.tour {
                handle.send(Intent::SetMode(Mode::Tip));
            }
            stopped = stop.sleep(total - total / 2);
        }
    }
    let ran_s = start.elapsed().as_secs_f64();
    let snap = handle.latest();
    let page_faults = handle
        .page_faults_in_loop()
        .zip(faults_homing)
        .map(|(end, homing)| end.saturating_sub(homing));
    drop(handle);
    let mut recording_failed = false;
    let recording = recorder.map(|r| {
        let path = r.path().display().to_string();
        let done = r.finish();
        if let Some(why) = &done.failure {
            recording_failed = true;
            eprintln!("dissector-console demo: the recording {path} failed: {why}");
        }
        json!({
            "path": path,
            "messages": done.messages,
            "dropped": done.dropped,
            "finished": done.finished,
            "error": done.failure,
        })
    });
    let Some(s) = snap else {
        eprintln!("dissector-console demo: the control loop produced no snapshot");
        return ExitCode::from(1);
    };
    let st = s.stats;
    let faults: Vec<String> = s.device.faults.iter().map(ToString::to_string).collect();
    let calibration = match &s.calibration {
        CalibrationState::Waiting => json!({ "state": "waiting for the unit" }),
        CalibrationState::Missing(why) => json!({ "state": "refused", "why": why }),
        CalibrationState::Loaded { serial, from, .. } => json!({ "state": "in force", "unit_serial": serial, "from": from }),
    };
    let doc = json!({
        "seconds": args.seconds,
        "ran_s": ran_s,
        "stopped_by_signal": stopped,
        "unit": s.device.unit.as_ref().map(|u| json!({
            "serial": u.serial,
            "firmware": u.firmware,
            "protocol_version": u.protocol_version,
            "boot_id": format!("{:08x}", u.boot_id),
            "simulated": u.simulated,
        })),
        "calibration": calibration,
        "homing": homing_json(&s.homing, homed, homing_s),
        "rate_hz_configured": args.rate_hz,
        "rate_hz": st.rate_hz,
        "ticks": st.ticks,
        "jitter_us": { "p50": st.jitter_p50_us, "p99": st.jitter_p99_us, "max": st.jitter_max_us },
        "overruns": st.overruns,
        "late_ticks": st.late_ticks,
        "control_thread_page_faults": page_faults,
        "control_thread_page_faults_while_homing": faults_homing,
        "work_us": { "p99": st.work_p99_us, "max": st.work_max_us },
        "input_to_command_us": { "p50": st.latency_p50_us, "p99": st.latency_p99_us, "max": st.latency_max_us },
        "drives_enabled": s.device.enabled,
        "sensor_check": s.device.sensors.map(|c| json!({
            "ranges_checked": c.ranges,
            "worst_encoder_disagreement_deg": c.worst_deg.map(|x| (x * 1000.0).round() / 1000.0),
        })),
        "faults": faults,
        "warnings": s.log.iter().filter(|l| l.severity != Severity::Info).map(|l| l.text.clone()).collect::<Vec<_>>(),
        "ik_status": s.tracking.map(|t| t.state.name()),
        "ik_solve_us": { "p50": st.ik_p50_us, "p99": st.ik_p99_us, "max": st.ik_max_us },
        "recording": recording,
    });
    println!("{doc}");
    // a session ended early by a signal is a normal end; homing that did not
    // finish otherwise is not
    if faults.is_empty() && (homed || stopped) && !recording_failed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}

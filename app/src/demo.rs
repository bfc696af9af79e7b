//! Demo mode: the in-process simulated unit, and the headless run
//! `dissector-console demo --headless --seconds N`.

use crate::control::{self, ControlConfig, Controller, InputPoller, InputSample, InputSource, Intent, Mode, SegmentSel, Severity};
use clap::Args;
use dissector_core::Robot;
use dissector_device::link::{Link, LinkTiming, SimTransport, Transport};
use dissector_device::sim::{SimConfig, SimUnit};
use dissector_device::supervisor::{Device, SupervisorConfig};
use serde_json::json;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// The device of demo mode: a simulated unit that ships its calibration.
#[must_use]
pub fn demo_device(robot: Robot, seed: u64) -> Device {
    let unit = SimUnit::calibrated(
        SimConfig {
            serial: "SIM-DEMO".into(),
            ..SimConfig::default()
        },
        seed,
    );
    let transport: Box<dyn Transport> = Box::new(SimTransport::new(unit));
    Device::new(Link::new(transport, LinkTiming::default()), robot, SupervisorConfig::default())
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Run the control stack without a window and print loop statistics.
    #[arg(long)]
    headless: bool,
    /// How long, seconds.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Record the session in MCAP: a file, or a folder for a file named by
    /// date, time and unit serial.
    #[arg(long, value_name = "FILE")]
    record: Option<std::path::PathBuf>,
}

/// The recording's path: `target` itself, or a new name in it when it is a folder.
#[must_use]
pub fn recording_path(target: &std::path::Path, unit_serial: &str) -> std::path::PathBuf {
    if target.is_dir() {
        target.join(crate::record::file_name(jiff::Timestamp::now(), unit_serial))
    } else {
        target.to_owned()
    }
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

pub fn run(args: DemoArgs) -> ExitCode {
    if !args.headless {
        return crate::gui::run(crate::gui::Options {
            device: crate::config::DeviceConfig::default(),
            frame_stats: false,
            record_dir: Some("recordings".into()),
        });
    }
    let valid = args.seconds.is_finite() && args.seconds > 0.0 && args.rate_hz.is_finite() && (10.0..=5000.0).contains(&args.rate_hz);
    if !valid {
        eprintln!("dissector-console demo: --seconds must be > 0 and --rate-hz within 10 ... 5000");
        return ExitCode::from(2);
    }
    let cfg = ControlConfig {
        rate_hz: args.rate_hz,
        tour_after_idle_us: None,
        ..ControlConfig::default()
    };
    let mut controller = Controller::new(demo_device(Robot::default(), 1), cfg, true);
    controller.set_phantom(Some(dissector_core::phantom::Phantom::default()));
    let recorder = match &args.record {
        None => None,
        Some(target) => {
            let path = recording_path(target, "SIM-DEMO");
            let meta = [
                ("unit_serial", "SIM-DEMO".to_owned()),
                ("mode", "demo --headless".to_owned()),
                ("started_utc", jiff::Timestamp::now().to_string()),
                ("console", env!("CARGO_PKG_VERSION").to_owned()),
            ];
            match crate::record::Recorder::start(&path, &meta) {
                Ok(r) => {
                    controller.set_recorder(Some(r.sink()));
                    Some(r)
                }
                Err(e) => {
                    eprintln!("dissector-console demo: {e}");
                    return ExitCode::from(2);
                }
            }
        }
    };
    let stop = crate::signals::StopRequest::install();
    let start = Instant::now();
    let handle = control::spawn(controller, vec![Box::new(ScriptedStick { start })], start);
    handle.send(Intent::SelectSegment(SegmentSel::Distal));
    let total = Duration::from_secs_f64(args.seconds);
    // SIGINT or SIGTERM ends the session early, its recording finished
    let mut stopped = stop.sleep(total / 2);
    if !stopped {
        handle.send(Intent::SetMode(Mode::Tip));
        stopped = stop.sleep(total - total / 2);
    }
    let ran_s = start.elapsed().as_secs_f64();
    let snap = handle.latest();
    let page_faults = handle.page_faults_in_loop();
    drop(handle);
    let recording = recorder.map(|r| {
        let path = r.path().display().to_string();
        match r.finish() {
            Ok(n) => json!({ "path": path, "messages": n }),
            Err(e) => json!({ "path": path, "error": e.to_string() }),
        }
    });
    let Some(s) = snap else {
        eprintln!("dissector-console demo: the control loop produced no snapshot");
        return ExitCode::from(1);
    };
    let st = s.stats;
    let faults: Vec<String> = s.device.faults.iter().map(ToString::to_string).collect();
    let doc = json!({
        "seconds": args.seconds,
        "ran_s": ran_s,
        "stopped_by_signal": stopped,
        "rate_hz_configured": args.rate_hz,
        "rate_hz": st.rate_hz,
        "ticks": st.ticks,
        "jitter_us": { "p50": st.jitter_p50_us, "p99": st.jitter_p99_us, "max": st.jitter_max_us },
        "overruns": st.overruns,
        "late_ticks": st.late_ticks,
        "control_thread_page_faults": page_faults,
        "work_us": { "p99": st.work_p99_us, "max": st.work_max_us },
        "input_to_command_us": { "p50": st.latency_p50_us, "p99": st.latency_p99_us, "max": st.latency_max_us },
        "drives_enabled": s.device.enabled,
        "faults": faults,
        "warnings": s.log.iter().filter(|l| l.severity != Severity::Info).map(|l| l.text.clone()).collect::<Vec<_>>(),
        "ik_status": s.ik_status.map(|x| format!("{x:?}")),
        "ik_solve_us": { "p50": st.ik_p50_us, "p99": st.ik_p99_us, "max": st.ik_max_us },
        "recording": recording,
    });
    println!("{doc}");
    if faults.is_empty() { ExitCode::SUCCESS } else { ExitCode::from(1) }
}

//! The console started: the control loop wired to its unit, its inputs and
//! the session's recording, then the window opened on it; or the window
//! opened on a recorded session. The window's event loop is guarded: a
//! display that goes away ends the session in order (the loop stopped, the
//! recording finished, one plain message).

use crate::config::DeviceConfig;
use crate::config::video::VideoConfig;
use crate::control::contract::InputPoller;
use crate::control::controller::{ControlConfig, Controller};
use crate::control::realtime;
use crate::input::gamepad::gamepad_poller;
use crate::input::joystick::joystick_poller;
use crate::launch::display_lost;
use crate::platform::keep_off_control_cpu;
use crate::session::record::{RecordOptions, Recorder, file_name};
use crate::session::replay::{Recording, ReplayControl};
use crate::signals::StopRequest;
use crate::ui::app::ConsoleApp;
use crate::unit::calibrations::CalibrationSource;
use crate::unit::open::{DEMO_SERIAL, open_device};
use crate::video::feed::Clock;
use dissector_core::Robot;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub struct Options {
    /// The device: demo mode (the simulated unit) when its transport is `Sim`.
    pub device: DeviceConfig,
    /// Print the screen's frame rate to stderr every 10 s.
    pub frame_stats: bool,
    /// Record the session into this folder.
    pub record_dir: Option<std::path::PathBuf>,
}

/// Opens the console window on a recorded session (`--replay FILE`).
pub fn run_replay(path: &std::path::Path) -> ExitCode {
    let rec = match Recording::load(path) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("dissector-console: {e}");
            return ExitCode::from(2);
        }
    };
    let control = ReplayControl::new(rec);
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title(format!("dissector-console — replay of {}", path.display()))
            .with_inner_size([1280.0, 800.0]),
        renderer: eframe::Renderer::Wgpu,
        dithering: false,
        ..eframe::NativeOptions::default()
    };
    display_lost::guard_xlib();
    let stop = StopRequest::install();
    let result = run_window(
        native,
        Box::new(move |cc| {
            let start = Instant::now();
            let clock: Clock = Arc::new(move || start.elapsed().as_micros() as u64);
            let mut app = ConsoleApp::with_video(
                Box::new(control),
                Robot::default(),
                cc.wgpu_render_state.as_ref(),
                VideoConfig::default(),
                true,
                clock,
            );
            app.set_stop(stop);
            Ok(Box::new(app))
        }),
    );
    window_exit(result)
}

/// How the window's event loop ended, when not by closing it.
pub enum WindowEnd {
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
pub fn run_window(native: eframe::NativeOptions, create: eframe::AppCreator<'_>) -> Result<(), WindowEnd> {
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

pub fn window_exit(result: Result<(), WindowEnd>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(WindowEnd::NotOpened(e)) => {
            eprintln!("dissector-console: cannot open the console window: {e}");
            ExitCode::from(1)
        }
        Err(WindowEnd::Failed(what)) => {
            eprintln!("{}", display_lost::lost_display_message(&what));
            ExitCode::from(1)
        }
    }
}

/// Opens the console window on the configured device (demo mode: the
/// simulated unit, drives enabled by themselves).
pub fn run(opts: Options) -> ExitCode {
    let frame_stats = opts.frame_stats;
    let robot = Robot::default();
    let demo = opts.device.transport.is_demo();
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
        CalibrationSource::BuiltIn
    } else {
        CalibrationSource::Dir(calibration_dir.clone())
    });
    // the simulated tube moves in the phantom; a real one in a patient
    controller.set_phantom(demo.then(|| opts.device.video.phantom.clone()));
    // Every session is recorded; a recording that cannot start is said, and
    // the console runs on.
    let serial = if demo {
        DEMO_SERIAL.to_owned()
    } else {
        opts.device.unit_serial.clone().unwrap_or_else(|| "unit".into())
    };
    let recorder = opts.record_dir.as_ref().and_then(|dir| {
        let started = std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))
            .and_then(|()| {
                let path = dir.join(file_name(jiff::Timestamp::now(), &serial));
                let meta = [
                    ("unit_serial", serial.clone()),
                    ("mode", if demo { "demo" } else { "teleoperation" }.to_owned()),
                    ("started_utc", jiff::Timestamp::now().to_string()),
                    ("console", env!("CARGO_PKG_VERSION").to_owned()),
                ];
                Recorder::start(&path, &meta, RecordOptions::new(start)).map_err(|e| e.to_string())
            });
        match started {
            Ok(r) => {
                controller.set_recorder(Some(Box::new(r.sink())));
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
    let clock: Clock = Arc::new(move || start.elapsed().as_micros() as u64);
    let gamepad_clock = clock.clone();
    let mut pollers: Vec<Box<dyn InputPoller>> = gamepad_poller(opts.device.gamepad.clone(), move || gamepad_clock())
        .into_iter()
        .collect();
    if let Some(j) = &opts.device.joystick {
        let joystick_clock = clock.clone();
        match joystick_poller(j, move || joystick_clock()) {
            Ok(p) => pollers.push(p),
            Err(e) => {
                eprintln!("dissector-console: {e}");
                return ExitCode::from(2);
            }
        }
    }
    let handle = realtime::spawn(controller, pollers, start);
    // the endoscope panel's images into the same recording
    let tap = recorder
        .as_ref()
        .and_then(|r| crate::session::video::VideoTap::start(Box::new(r.sink())).ok());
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
            wgpu_setup: timestamps_where_offered(),
            ..egui_wgpu::WgpuConfiguration::default()
        },
        ..eframe::NativeOptions::default()
    };
    // A display lost inside an Xlib call ends the session from Xlib's
    // handler (`display_lost`), which never returns to the window: it
    // stops the loop and finishes the recording itself.
    let recorder = Arc::new(Mutex::new(recorder));
    guard_session(handle.stopper(), recorder.clone());
    let stop = StopRequest::install();
    let result = run_window(
        native,
        Box::new(move |cc| {
            // the renderer's threads exist by now and keep every processor
            keep_off_control_cpu();
            let mut app = ConsoleApp::with_video(Box::new(handle), robot, cc.wgpu_render_state.as_ref(), video, demo, clock);
            app.set_stop(stop);
            app.set_calibration_dir(calibration_dir);
            if let Some(t) = tap {
                app.set_video_tap(t);
            }
            if frame_stats {
                app.log_frame_stats();
            }
            Ok(Box::new(app))
        }),
    );
    // ended here, not by the handler
    drop(display_lost::take_ending());
    finish_recording(&recorder);
    window_exit(result)
}

/// Guards a running session against a display lost inside an Xlib call:
/// the ending stops the loop (at most 2 s), then finishes the recording
/// and says so, as the window's normal end does.
pub fn guard_session(stopper: realtime::LoopStopper, recorder: Arc<Mutex<Option<Recorder>>>) {
    display_lost::on_display_lost(move || {
        let _ = stopper.stop_and_wait(Duration::from_secs(2));
        finish_recording(&recorder);
    });
    display_lost::guard_xlib();
}

/// Finishes the session's recording, once, and says how it went.
pub fn finish_recording(recorder: &Mutex<Option<Recorder>>) {
    let Some(r) = recorder.lock().ok().and_then(|mut r| r.take()) else {
        return;
    };
    let path = r.path().display().to_string();
    let done = r.finish();
    match done.failure {
        None => eprintln!("dissector-console: {} messages recorded in {path}", done.messages),
        Some(why) => eprintln!(
            "dissector-console: the recording {path} failed: {why}; {} messages were written before, {} records were not",
            done.messages, done.dropped
        ),
    }
}

/// egui's own device set-up, asking also for timestamp queries where the
/// adapter offers them: the frame statistics give each paint callback's GPU
/// time from them (`ui::gpu_timing`).
fn timestamps_where_offered() -> egui_wgpu::WgpuSetup {
    let egui_wgpu::WgpuSetup::CreateNew(mut new) = egui_wgpu::WgpuSetup::without_display_handle() else {
        return egui_wgpu::WgpuSetup::without_display_handle();
    };
    let egui_own = std::sync::Arc::clone(&new.device_descriptor);
    new.device_descriptor = std::sync::Arc::new(move |adapter| {
        let mut d = egui_own(adapter);
        d.required_features |= adapter.features() & wgpu::Features::TIMESTAMP_QUERY;
        d
    });
    egui_wgpu::WgpuSetup::CreateNew(new)
}

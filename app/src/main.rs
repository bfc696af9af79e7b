//! `dissector-console`: the surgeon console of the robotized steerable
//! dissector, and its headless command lines.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

use dissector_console::cli::{calibrate, demo, joystick, kin, sim, validate};
use dissector_console::config::DeviceConfig;
use dissector_console::launch::window;

/// mimalloc, not glibc's malloc: what the real-time control thread allocates
/// is freed by ordinary threads (the recorder, the screen), and glibc frees
/// into the owner's arena under that arena's lock; an ordinary thread
/// preempted while holding it stalled the control loop for milliseconds
/// (with a recording on, the loop ran at 914-985 Hz instead of 1000 under
/// Xvfb). mimalloc hands such frees back without a lock.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Debug, Parser)]
#[command(
    name = "dissector-console",
    version,
    about = "Surgeon console for the robotized steerable dissector"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// Run on the simulated actuation unit and endoscope (the default when no hardware is configured).
    #[arg(long)]
    demo: bool,
    /// Print the screen's frame rate and the loop figures to stderr every 10 s.
    #[arg(long)]
    frame_stats: bool,
    /// Device configuration (transport, unit, input mapping).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Folder the session is recorded into (MCAP, named by date, time and unit).
    #[arg(long, value_name = "DIR", default_value = "recordings")]
    record_dir: PathBuf,
    /// Do not record the session.
    #[arg(long)]
    no_record: bool,
    /// Replay a recorded session (MCAP) instead of running one.
    #[arg(long, value_name = "FILE")]
    replay: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The kinematics core, headless: JSON lines in, JSON lines out.
    Kin(kin::KinArgs),
    /// Demo mode (the simulated unit); `--headless` runs the control stack without a window.
    Demo(demo::DemoArgs),
    /// The simulated actuation unit, serving the real protocol on a serial port or UDP.
    Sim(sim::SimArgs),
    /// A wireless joystick emulated from the terminal or a script (JSON lines on stdin).
    JoystickSim(joystick::JoystickArgs),
    /// The model's tip against tracker data: time alignment, registration, error report (JSON).
    Validate(validate::ValidateArgs),
    /// The calibration wizard, headless against a simulated unit: recovered offsets beside the hidden true ones (JSON).
    Calibrate(calibrate::CalibrateArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // the screen and the headless demo run the real-time loop
    if matches!(cli.command, None | Some(Command::Demo(_))) {
        dissector_console::platform::restart_with_heaps_kept();
    }
    match cli.command {
        Some(Command::Kin(args)) => kin::run(args),
        Some(Command::Demo(args)) => demo::run(args),
        Some(Command::Sim(args)) => sim::run(args),
        Some(Command::JoystickSim(args)) => joystick::run(args),
        Some(Command::Validate(args)) => validate::run(args),
        Some(Command::Calibrate(args)) => calibrate::run(args),
        // Without a device configuration (or with --demo) the console runs
        // on the simulated unit.
        None if cli.replay.is_some() => window::run_replay(cli.replay.as_deref().unwrap_or(std::path::Path::new(""))),
        None => {
            let device = match (&cli.config, cli.demo) {
                (Some(path), false) => match DeviceConfig::load(path) {
                    Ok(c) => c,
                    Err(e) => {
                        eprintln!("dissector-console: {e}");
                        return ExitCode::from(2);
                    }
                },
                _ => DeviceConfig::default(),
            };
            window::run(window::Options {
                device,
                frame_stats: cli.frame_stats,
                record_dir: (!cli.no_record).then_some(cli.record_dir),
            })
        }
    }
}

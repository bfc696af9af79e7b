//! `dissector-console`: the surgeon console of the robotized steerable
//! dissector, and its headless command lines.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

use dissector_console::{demo, gui, joystick_cmd, kin, sim_cmd};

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
    Sim(sim_cmd::SimArgs),
    /// A wireless joystick emulated from the terminal or a script (JSON lines on stdin).
    JoystickSim(joystick_cmd::JoystickArgs),
    /// The model's tip against tracker data: time alignment, registration, error report (JSON).
    Validate(dissector_console::validate_cmd::ValidateArgs),
    /// The calibration wizard, headless against a simulated unit: recovered offsets beside the hidden true ones (JSON).
    Calibrate(dissector_console::calibration::CalibrateArgs),
}

/// Both allocators of the console are told to keep the memory they have
/// touched instead of handing it back to the system after each free:
///
/// - Mesa and the X libraries allocate with glibc's malloc, which by default
///   hands the top of its heap back after each large free and takes it again
///   the next frame: ~55 000 page faults a second with the screen on, each
///   with TLB flushes that reach the control thread's processor too (and on
///   a virtual machine, exits to the host). With heap trimming off the
///   console saw ~150 a second, the screen ran at 54 fps instead of 40-48
///   and the control loop's jitter p99 halved.
/// - Our own code allocates with mimalloc, which gives freed pages back
///   after 10 ms and backs its segments with transparent huge pages: the
///   control thread touching such memory takes a page fault, and in this
///   virtual machine a huge page's first touch was traced taking 6-8 ms
///   (the host backing 2 MiB on demand): an overrun. Purging off, huge
///   pages off (a 4 KiB page's fault took ~9 µs) and the loop's memory
///   touched before it starts (`control::warm_up_memory`): 90 headless runs
///   of 2 s had 2 overruns; before, 13 in 30.
///
/// Both read their settings only when a program starts, so the console
/// starts itself again, once, with them.
#[cfg(target_os = "linux")]
fn keep_heaps() {
    use std::os::unix::process::CommandExt;
    const TUNABLES: &str = "glibc.malloc.trim_threshold=268435456:glibc.malloc.mmap_threshold=33554432";
    const MIMALLOC: [(&str, &str); 2] = [("MIMALLOC_PURGE_DELAY", "-1"), ("MIMALLOC_ALLOW_THP", "0")];
    let current = std::env::var("GLIBC_TUNABLES").unwrap_or_default();
    let glibc_set = current.contains("glibc.malloc.trim_threshold");
    let mimalloc_unset: Vec<_> = MIMALLOC.iter().filter(|(k, _)| std::env::var_os(k).is_none()).collect();
    if glibc_set && mimalloc_unset.is_empty() {
        return; // set already (by us, or by whoever started us)
    }
    let Ok(exe) = std::env::current_exe() else { return };
    let tunables = match (glibc_set, current.is_empty()) {
        (true, _) => current,
        (false, true) => TUNABLES.to_owned(),
        (false, false) => format!("{current}:{TUNABLES}"),
    };
    let mut command = std::process::Command::new(&exe);
    let mut args = std::env::args_os();
    let arg0 = args.next().unwrap_or_else(|| exe.clone().into_os_string());
    command.arg0(arg0).args(args).env("GLIBC_TUNABLES", tunables);
    for (k, v) in mimalloc_unset {
        command.env(k, v);
    }
    // returns only if the new start failed: then run on as we are
    let err = command.exec();
    eprintln!("dissector-console: could not restart with the heaps kept ({err}); running on");
}

#[cfg(not(target_os = "linux"))]
fn keep_heaps() {}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // the screen and the headless demo run the real-time loop
    if matches!(cli.command, None | Some(Command::Demo(_))) {
        keep_heaps();
    }
    match cli.command {
        Some(Command::Kin(args)) => kin::run(args),
        Some(Command::Demo(args)) => demo::run(args),
        Some(Command::Sim(args)) => sim_cmd::run(args),
        Some(Command::JoystickSim(args)) => joystick_cmd::run(args),
        Some(Command::Validate(args)) => dissector_console::validate_cmd::run(args),
        Some(Command::Calibrate(args)) => dissector_console::calibration::run(args),
        // Without a device configuration (or with --demo) the console runs
        // on the simulated unit.
        None if cli.replay.is_some() => gui::run_replay(cli.replay.as_deref().unwrap_or(std::path::Path::new(""))),
        None => {
            let device = match (&cli.config, cli.demo) {
                (Some(path), false) => match dissector_console::config::DeviceConfig::load(path) {
                    Ok(c) => c,
                    Err(e) => {
                        eprintln!("dissector-console: {e}");
                        return ExitCode::from(2);
                    }
                },
                _ => dissector_console::config::DeviceConfig::default(),
            };
            gui::run(gui::Options {
                device,
                frame_stats: cli.frame_stats,
                record_dir: (!cli.no_record).then_some(cli.record_dir),
            })
        }
    }
}

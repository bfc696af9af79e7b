//! `dissector-console`: the surgeon console of the robotized steerable
//! dissector, and its headless command lines.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

mod joystick_cmd;
mod kin;
mod sim_cmd;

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
    /// Device configuration (transport, unit, input mapping).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The kinematics core, headless: JSON lines in, JSON lines out.
    Kin(kin::KinArgs),
    /// The simulated actuation unit, serving the real protocol on a serial port or UDP.
    Sim(sim_cmd::SimArgs),
    /// A wireless joystick emulated from the terminal or a script (JSON lines on stdin).
    JoystickSim(joystick_cmd::JoystickArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Kin(args)) => kin::run(args),
        Some(Command::Sim(args)) => sim_cmd::run(args),
        Some(Command::JoystickSim(args)) => joystick_cmd::run(args),
        None => {
            // The teleoperation screen (and with it demo mode and device
            // configs) is its own piece of work; until it lands, say so
            // plainly rather than pretend.
            let _ = (cli.demo, cli.config);
            println!(
                "dissector-console {}\n\n\
                 The teleoperation screen is not built yet. What runs today is the\n\
                 kinematics core, headless (JSON lines in, JSON lines out):\n\n  \
                 dissector-console kin fk         forward kinematics\n  \
                 dissector-console kin ik         inverse kinematics, warm-started line after line\n  \
                 dissector-console kin workspace  task-space volume and its convergence\n  \
                 dissector-console kin path spiral|circle   path-following report\n\n\
                 Example:\n  \
                 echo '{{\"p\":[10,0,45]}}' | dissector-console kin ik",
                env!("CARGO_PKG_VERSION")
            );
            ExitCode::SUCCESS
        }
    }
}

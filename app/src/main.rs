//! `dissector-console`: the surgeon console of the robotized steerable
//! dissector, and its headless command lines.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;

mod kin;

#[derive(Debug, Parser)]
#[command(name = "dissector-console", version, about = "Surgeon console for the robotized steerable dissector")]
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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Kin(args)) => kin::run(args),
        None => {
            let _ = (cli.demo, cli.config);
            eprintln!(
                "dissector-console: the teleoperation screen is not built yet; \
                 the kinematics core runs headless: `dissector-console kin --help`"
            );
            ExitCode::from(2)
        }
    }
}

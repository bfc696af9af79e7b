//! `dissector-console validate --recording FILE --tracker CSV`: the model's
//! tip (FK of the recorded measured joints) against an external tracker's
//! (NDI Aurora style CSV export), aligned in time, registered, reported as
//! JSON; optionally every paired sample as CSV.

use crate::session::validation::{model_track, pairs_csv, parse_tracker, report_json};
use clap::Args;
use dissector_core::Robot;
use dissector_core::validation::validate;
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct ValidateArgs {
    /// A session recording (MCAP) from the console.
    #[arg(long, value_name = "FILE")]
    recording: PathBuf,
    /// Tracker samples: CSV with a header naming timestamp (s), x, y, z (mm)
    /// and optionally quality columns (NDI Aurora export style).
    #[arg(long, value_name = "CSV")]
    tracker: PathBuf,
    /// Largest clock offset between tracker and console searched, seconds.
    #[arg(long, allow_negative_numbers = true, default_value_t = 5.0, value_parser = crate::limits::finite_in(0.0, 3600.0, " s"))]
    max_offset_s: f64,
    /// Also write every paired sample (time, model tip, tracker tip, error).
    #[arg(long, value_name = "CSV")]
    csv_out: Option<PathBuf>,
}

pub fn run(args: ValidateArgs) -> ExitCode {
    let robot = Robot::default();
    let model = match model_track(&args.recording, &robot) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("dissector-console validate: {e}");
            return ExitCode::from(2);
        }
    };
    let name = args.tracker.display().to_string();
    let parsed = crate::limits::read_text(&args.tracker, crate::limits::TRACKER)
        .map_err(|e| e.to_string())
        .and_then(|t| parse_tracker(&name, &t));
    let (tracker, skipped) = match parsed {
        Ok(t) => t,
        Err(e) => {
            eprintln!("dissector-console validate: {e}");
            return ExitCode::from(2);
        }
    };
    let v = match validate(&model, &tracker, args.max_offset_s.abs()) {
        Ok(v) => v,
        Err(e) => {
            eprintln!("dissector-console validate: {e}");
            return ExitCode::from(1);
        }
    };
    if let Some(out) = &args.csv_out
        && let Err(e) = crate::limits::writable_as_file(out, "--csv-out")
            .and_then(|()| std::fs::write(out, pairs_csv(&v)).map_err(|e| format!("cannot write {}: {e}", out.display())))
    {
        eprintln!("dissector-console validate: {e}");
        return ExitCode::from(2);
    }
    let mut report = report_json(&v);
    report["model_samples"] = json!(model.len());
    report["tracker_samples"] = json!(tracker.len());
    report["tracker_lines_skipped"] = json!(skipped);
    println!("{report}");
    ExitCode::SUCCESS
}

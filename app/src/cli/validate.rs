//! `dissector-console validate --recording FILE --tracker CSV`: the model's
//! tip (FK of the recorded measured joints) against an external tracker's
//! (NDI Aurora style CSV export), aligned in time, registered, reported as
//! JSON; optionally every paired sample as CSV.

use crate::session::validation::{model_track, pairs_csv, parse_tracker, report_json};
use clap::Args;
use dissector_core::Robot;
use dissector_core::validation::{ValidationOptions, validate_with};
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
    /// The tracker's timestamps: seconds of the session (the console clock,
    /// from 0 at its start) or Unix time (seconds since 1970-01-01 UTC,
    /// aligned through the recording's clock epoch).
    #[arg(long, value_enum, default_value = "session")]
    tracker_time: TrackerTime,
    /// Validate a damaged recording (what could be read); without it a
    /// damaged recording is refused, its damage reported.
    #[arg(long)]
    allow_damaged: bool,
    /// Keep outliers in the fit and the figures (they are reported either way).
    #[arg(long)]
    keep_outliers: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum TrackerTime {
    Session,
    Unix,
}

pub fn run(args: ValidateArgs) -> ExitCode {
    let robot = Robot::default();
    let track = match model_track(&args.recording, &robot) {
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
    let (mut tracker, skipped) = match parsed {
        Ok(t) => t,
        Err(e) => {
            eprintln!("dissector-console validate: {e}");
            return ExitCode::from(2);
        }
    };
    let damage = track.damage.json();
    if track.damage.any() {
        let t0 = (track.clock_epoch_unix_s * 1e9) as u64;
        let said = format!("{}: {}", args.recording.display(), track.damage.sentence(t0));
        if !args.allow_damaged {
            eprintln!("dissector-console validate: {said}; refused (--allow-damaged validates what could be read)");
            println!("{}", json!({ "error": "damaged recording", "recording": damage }));
            return ExitCode::from(1);
        }
        eprintln!("dissector-console validate: {said}; validating what could be read");
    }
    if args.tracker_time == TrackerTime::Unix {
        if track.clock_epoch_unix_s == 0.0 {
            eprintln!(
                "dissector-console validate: {} does not say when its clock started (recorded before times were UTC): use --tracker-time session",
                args.recording.display()
            );
            return ExitCode::from(2);
        }
        for t in &mut tracker {
            t.t_s -= track.clock_epoch_unix_s;
        }
    }
    let model = track.points;
    let opts = ValidationOptions {
        max_offset_s: args.max_offset_s.abs(),
        keep_outliers: args.keep_outliers,
    };
    let v = match validate_with(&model, &tracker, &opts) {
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
    report["tracker_time"] = json!(if args.tracker_time == TrackerTime::Unix {
        "unix"
    } else {
        "session"
    });
    report["recording"] = damage;
    println!("{report}");
    ExitCode::SUCCESS
}

//! Calibration files on disk, and `dissector-console calibrate`.
//!
//! A unit's calibration lives in `<calibration_dir>/<serial>.toml`. It is
//! written atomically: the whole text into a temporary file beside it,
//! flushed to the disk, then renamed over the old one (a rename within a
//! directory is atomic on POSIX file systems), so a crash or a kill at any
//! moment leaves either the old calibration or the new one, never half of
//! one.

use clap::Args;
use dissector_core::Robot;
use dissector_core::calibration::CalibrationFile;
use dissector_device::calibration::{Action, Status, Wizard, WizardConfig, simulated_operator};
use dissector_device::link::{Link, LinkTiming, SimTransport};
use dissector_device::sim::{SimUnit, UnitFault};
use dissector_device::supervisor::{Device, SupervisorConfig};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

/// Where the console takes a unit's calibration from.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationSource {
    /// The simulated unit of demo mode ships its own (zero offsets).
    BuiltIn,
    /// `<dir>/<serial>.toml`.
    Dir(PathBuf),
}

/// The calibration in force, as the screen shows it.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationState {
    /// No unit has answered yet.
    Waiting,
    Loaded {
        serial: String,
        created_utc: String,
        simulated: bool,
        /// The file it came from.
        from: String,
    },
    /// None usable: why, in words.
    Missing(String),
}

/// The file of unit `serial` in `dir`.
#[must_use]
pub fn path_for(dir: &Path, serial: &str) -> PathBuf {
    let safe: String = serial
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    dir.join(format!("{safe}.toml"))
}

/// Reads and checks the calibration of unit `serial` from `path`.
///
/// # Errors
/// Missing, unreadable, malformed, or another unit's; in words.
pub fn load(path: &Path, serial: &str) -> Result<CalibrationFile, String> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            format!("{name} does not exist")
        } else {
            format!("cannot read {name}: {e}")
        }
    })?;
    let c = CalibrationFile::from_toml_str(&name, &text).map_err(|e| e.to_string())?;
    c.check_unit(&name, serial).map_err(|e| e.to_string())?;
    Ok(c)
}

/// Writes `text` to `path` atomically (temporary file, flush to disk,
/// rename, flush the folder). `stall` pauses halfway through the temporary
/// file: only for the test that kills a save.
///
/// # Errors
/// The folder or the file cannot be written; nothing at `path` has changed.
pub fn save_atomic(path: &Path, text: &str, stall: Option<Duration>) -> std::io::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir)?;
    let name = path
        .file_name()
        .map_or_else(|| "calibration".into(), |n| n.to_string_lossy().to_string());
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        let bytes = text.as_bytes();
        let half = bytes.len() / 2;
        f.write_all(&bytes[..half])?;
        if let Some(d) = stall {
            f.flush()?;
            std::thread::sleep(d);
        }
        f.write_all(&bytes[half..])?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)?;
        // the rename itself reaches the disk with the folder
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Calibrate a simulated unit with hidden offsets drawn from --seed (the
    /// only headless target: on hardware the alignment step needs the
    /// operator at the endoscope view, in the console's Calibration window).
    #[arg(long)]
    sim: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Where to save the calibration (TOML, written atomically).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// The simulated operator's misjudgement of the handle mark, degrees.
    #[arg(long, default_value_t = 0.02)]
    eye_error_deg: f64,
    /// A unit fault to inject: hall-missing:AXIS, reversed-encoder:MOTOR,
    /// slip:MOTOR, weak-magnet:MOTOR (axis 0-1, motor 0-5).
    #[arg(long, value_name = "FAULT")]
    fault: Option<String>,
    /// Pause halfway through writing the file (for the test that kills a
    /// save).
    #[arg(long, hide = true)]
    stall_save_ms: Option<u64>,
}

fn parse_fault(s: &str) -> Result<UnitFault, String> {
    let (kind, n) = s.split_once(':').ok_or_else(|| format!("--fault {s:?}: expected KIND:NUMBER"))?;
    let n: usize = n.parse().map_err(|_| format!("--fault {s:?}: {n:?} is not a number"))?;
    let motor = |n: usize| {
        if n < 6 {
            Ok(n)
        } else {
            Err(format!("--fault {s:?}: motor {n} (0 ... 5)"))
        }
    };
    match kind {
        "hall-missing" if n < 2 => Ok(UnitFault::HallMissing(n)),
        "hall-missing" => Err(format!("--fault {s:?}: axis {n} (0 or 1)")),
        "reversed-encoder" => Ok(UnitFault::ReversedEncoder(motor(n)?)),
        "slip" => Ok(UnitFault::Slip(motor(n)?)),
        "weak-magnet" => Ok(UnitFault::WeakMagnet(motor(n)?)),
        _ => Err(format!(
            "--fault {s:?}: unknown kind {kind:?} (hall-missing, reversed-encoder, slip, weak-magnet)"
        )),
    }
}

pub fn run(args: CalibrateArgs) -> ExitCode {
    if !args.sim {
        eprintln!(
            "dissector-console calibrate: only --sim runs headless. A real unit is calibrated in the console's Calibration window: its alignment step needs the operator at the endoscope view."
        );
        return ExitCode::from(2);
    }
    let fault = match args.fault.as_deref().map(parse_fault).transpose() {
        Ok(f) => f,
        Err(e) => {
            eprintln!("dissector-console calibrate: {e}");
            return ExitCode::from(2);
        }
    };
    let robot = Robot::default();
    let mut unit = SimUnit::numbered(args.seed);
    let serial = unit.config().serial.clone();
    if let Some(f) = fault {
        unit.inject(f);
    }
    let mut dev = Device::new(
        Link::new(SimTransport::new(unit), LinkTiming::default()),
        robot.clone(),
        SupervisorConfig::default(),
    );
    let mut w = Wizard::new(WizardConfig::default(), robot.clone(), jiff::Timestamp::now().to_string());
    w.act(Action::Start);
    // the eye errs the same way on both segments, by the amount asked
    let eye = [args.eye_error_deg, -args.eye_error_deg];
    let mut now_us = 0u64;
    // 10 minutes of simulated time at most
    while now_us < 600_000_000 {
        now_us += 1000;
        w.tick(now_us, &mut dev);
        if let Some(a) = simulated_operator(&w, &dev.link().transport().unit, eye) {
            w.act(a);
        }
        if matches!(w.status(), Status::Done | Status::Failed { .. }) {
            break;
        }
    }
    let view = w.view();
    let unit = &dev.link().transport().unit;
    let truth = unit.truth();
    let mut doc = json!({
        "unit_serial": serial,
        "seed": args.seed,
        "simulated_seconds": now_us as f64 * 1e-6,
        "steps_passed": view.passed.iter().map(|s| s.title()).collect::<Vec<_>>(),
        "results": *view.results,
    });
    let code = match w.status().clone() {
        Status::Failed { step, reason } => {
            doc["failed"] = json!({ "step": step.title(), "reason": reason });
            ExitCode::from(1)
        }
        Status::Done => {
            let Some(cal) = w.calibration() else {
                return ExitCode::from(1);
            };
            let g: Vec<f64> = robot.drives().iter().map(|d| d.gear_ratio).collect();
            let out = |m: usize, counts: f64| counts / g[m] / f64::from(robot.transmission.magnetic_counts_per_turn);
            let motors: Vec<_> = cal
                .motors
                .iter()
                .enumerate()
                .map(|(m, c)| {
                    let err_turns = out(m, c.zero_offset_counts - truth.zero_counts[m]);
                    let (error, unit_name) = match m {
                        2 => (err_turns * robot.transmission.proximal.lead_pitch_mm, "mm"),
                        5 => (err_turns * robot.transmission.distal.lead_pitch_mm, "mm"),
                        _ => (err_turns * 360.0, "deg at the output"),
                    };
                    json!({
                        "motor": c.motor,
                        "zero_from": c.zero_from,
                        "recovered_zero_counts": c.zero_offset_counts,
                        "true_zero_counts": truth.zero_counts[m],
                        "error": error,
                        "error_unit": unit_name,
                        "sign": c.sign,
                        "gear_ratio_measured": c.gear_ratio_measured,
                        "backlash_deg": c.backlash_deg,
                        "magnet_magnitude": c.magnet_magnitude,
                    })
                })
                .collect();
            let origin_mm = [motors[2]["error"].clone(), motors[5]["error"].clone()];
            let rotation_deg = [motors[0]["error"].clone(), motors[3]["error"].clone()];
            doc["motors"] = json!(motors);
            doc["translation_origin_error_mm"] = json!(origin_mm);
            doc["rotation_zero_error_deg"] = json!(rotation_deg);
            doc["hall"] = json!(
                cal.hall
                    .iter()
                    .map(|h| json!({
                        "axis": h.axis,
                        "peaks_mm": h.peaks_mm,
                        "hysteresis_mm": h.hysteresis_mm,
                        "repeatability_mm": h.repeatability_mm,
                        "amplitude": h.amplitude,
                    }))
                    .collect::<Vec<_>>()
            );
            if let Some(path) = &args.out {
                let stall = args.stall_save_ms.map(Duration::from_millis);
                match save_atomic(path, &cal.to_toml(), stall) {
                    Ok(()) => doc["file"] = json!(path.display().to_string()),
                    Err(e) => {
                        eprintln!("dissector-console calibrate: cannot save {}: {e}", path.display());
                        return ExitCode::from(2);
                    }
                }
            }
            ExitCode::SUCCESS
        }
        other => {
            doc["failed"] = json!({ "step": view.step.title(), "reason": format!("did not finish ({other:?})") });
            ExitCode::from(1)
        }
    };
    println!("{doc}");
    code
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_saved_file_loads_for_its_unit_only() {
        let dir = std::env::temp_dir().join(format!("dissector-cal-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let c = CalibrationFile::identity(&Robot::default(), "DSX-0002", "1.0.0", 1);
        let path = path_for(&dir, "DSX-0002");
        save_atomic(&path, &c.to_toml(), None).unwrap();
        assert_eq!(load(&path, "DSX-0002").unwrap(), c);
        assert!(load(&path, "DSX-0003").unwrap_err().contains("is the calibration of unit DSX-0002"));
        assert!(load(&dir.join("none.toml"), "X").unwrap_err().contains("does not exist"));
        std::fs::write(&path, "garbage = [").unwrap();
        assert!(load(&path, "DSX-0002").unwrap_err().contains("not a calibration file"));
        // no temporary file is left behind by a save
        save_atomic(&path, &c.to_toml(), None).unwrap();
        let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 1, "{names:?}");
        assert_eq!(path_for(&dir, "a/b"), dir.join("a_b.toml"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn faults_parse_or_are_refused_in_words() {
        assert_eq!(parse_fault("slip:1").unwrap(), UnitFault::Slip(1));
        assert_eq!(parse_fault("hall-missing:1").unwrap(), UnitFault::HallMissing(1));
        assert!(parse_fault("hall-missing:2").unwrap_err().contains("axis 2"));
        assert!(parse_fault("slip:9").unwrap_err().contains("motor 9"));
        assert!(parse_fault("melt:1").unwrap_err().contains("unknown kind"));
    }
}

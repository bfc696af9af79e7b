//! `dissector-console calibrate --sim`: the calibration wizard, headless,
//! against a simulated unit with hidden offsets, its operator simulated;
//! the recovered offsets beside the hidden true ones, as JSON.

use crate::unit::calibrations::save_atomic;
use clap::Args;
use dissector_core::Robot;
use dissector_core::calibration::{MAGNET_CPT, angle_between};
use dissector_device::calibration::{Action, OperatorEye, Status, Wizard, WizardConfig, simulated_operator};
use dissector_device::link::{Link, LinkTiming, SimTransport};
use dissector_device::sim::{SimUnit, UnitFault};
use dissector_device::supervisor::{Device, SupervisorConfig};
use serde_json::json;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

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
    /// The simulated operator's misjudgement of the handle mark, degrees,
    /// the same each way on the two segments, which it sees straight
    /// (finite, within ±45; the verification refuses more than 3°). Without
    /// it the operator is a person's eye drawn from --seed: the mark off by
    /// about 1° and a bend of about 0.5° left (one standard deviation each).
    #[arg(long, allow_negative_numbers = true,
          value_parser = crate::limits::finite_in(-MAX_EYE_ERROR_DEG, MAX_EYE_ERROR_DEG, "°"))]
    eye_error_deg: Option<f64>,
    /// A unit fault to inject: hall-missing:AXIS, noisy-hall:AXIS,
    /// reversed-encoder:MOTOR, slip:MOTOR, silent-slip:MOTOR, stall:MOTOR,
    /// strong-magnet:MOTOR, weak-magnet:MOTOR (axis 0-1, motor 0-5).
    #[arg(long, value_name = "FAULT")]
    fault: Option<String>,
    /// Pause halfway through writing the file (for the test that kills a
    /// save).
    #[arg(long, hide = true, value_parser = crate::limits::whole_in(0, 60_000))]
    stall_save_ms: Option<u64>,
}

/// The largest misjudgement of the mark the simulated operator may be given.
const MAX_EYE_ERROR_DEG: f64 = 45.0;
/// How many times its designed noise a `noisy-hall` fault gives a hall input.
const NOISY_HALL_GAIN: f64 = 100.0;

pub fn parse_fault(s: &str) -> Result<UnitFault, String> {
    let s = &crate::limits::quote(s, crate::limits::QUOTE_MAX_CHARS);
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
        "silent-slip" => Ok(UnitFault::SilentSlip(motor(n)?)),
        "weak-magnet" => Ok(UnitFault::WeakMagnet(motor(n)?)),
        "strong-magnet" => Ok(UnitFault::StrongMagnet(motor(n)?)),
        "stall" => Ok(UnitFault::Stall(motor(n)?)),
        // a hundred times the designed noise: the sweeps do not repeat
        "noisy-hall" if n < 2 => Ok(UnitFault::NoisyHall(n, NOISY_HALL_GAIN)),
        "noisy-hall" => Err(format!("--fault {s:?}: axis {n} (0 or 1)")),
        _ => Err(format!(
            "--fault {s:?}: unknown kind {kind:?} (hall-missing, noisy-hall, reversed-encoder, slip, silent-slip, stall, strong-magnet, weak-magnet)"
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
    if let Some(e) = args.eye_error_deg
        && !(e.is_finite() && e.abs() <= MAX_EYE_ERROR_DEG)
    {
        eprintln!(
            "dissector-console calibrate: --eye-error-deg {e} is not a misjudgement of the handle mark: give a finite number of degrees within ±{MAX_EYE_ERROR_DEG}"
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
    // the amount asked, each way on the two segments; or a person's eye
    let eye = args
        .eye_error_deg
        .map_or_else(|| OperatorEye::seeded(args.seed), |e| OperatorEye::turned([e, -e]));
    let mut now_us = 0u64;
    // 10 minutes of simulated time at most
    while now_us < 600_000_000 {
        now_us += 1000;
        w.tick(now_us, &mut dev);
        if let Some(a) = simulated_operator(&w, &dev.link().transport().unit, &eye) {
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
        "operator_eye": {
            "from": if args.eye_error_deg.is_some() { "--eye-error-deg" } else { "seeded" },
            "turn_deg": eye.turn_deg,
            "bend_deg": eye.bend_deg,
        },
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
            // each zero's error against the hidden truth, output turns
            let err_turns: [f64; 6] =
                std::array::from_fn(|m| angle_between(cal.motors[m].zero_angle_counts, truth.magnet_zero_angle[m]) / MAGNET_CPT);
            let motors: Vec<_> = cal
                .motors
                .iter()
                .enumerate()
                .map(|(m, c)| {
                    let err_turns = err_turns[m];
                    let (error, unit_name) = match m {
                        2 => (err_turns * robot.transmission.proximal.lead_pitch_mm, "mm"),
                        5 => (err_turns * robot.transmission.distal.lead_pitch_mm, "mm"),
                        _ => (err_turns * 360.0, "deg at the output"),
                    };
                    json!({
                        "motor": c.motor,
                        "zero_from": c.zero_from,
                        "recovered_zero_angle_counts": c.zero_angle_counts,
                        "true_zero_angle_counts": truth.magnet_zero_angle[m],
                        "error": error,
                        "error_unit": unit_name,
                        "sign": c.sign,
                        "true_direction": truth.direction[m],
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
            // the bend left in each segment at its pull zero, degrees: the
            // thread's zero error against the spline's, through the pitch
            let bend_deg: Vec<f64> = [
                (0usize, &robot.proximal, &robot.transmission.proximal),
                (1, &robot.distal, &robot.transmission.distal),
            ]
            .iter()
            .map(|&(s, seg, tr)| {
                let pull_mm = (err_turns[3 * s + 1] - err_turns[3 * s]) * tr.thread_pitch_mm;
                seg.theta_from_pull(pull_mm).to_degrees()
            })
            .collect();
            doc["bend_zero_error_deg"] = json!(bend_deg);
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
                        // the results are printed all the same: nothing measured is lost
                        eprintln!("dissector-console calibrate: cannot save {}: {e}", path.display());
                        doc["save_error"] = json!(e.to_string());
                        println!("{doc}");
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
    fn faults_parse_or_are_refused_in_words() {
        assert_eq!(parse_fault("slip:1").unwrap(), UnitFault::Slip(1));
        assert_eq!(parse_fault("hall-missing:1").unwrap(), UnitFault::HallMissing(1));
        assert!(parse_fault("hall-missing:2").unwrap_err().contains("axis 2"));
        assert!(parse_fault("slip:9").unwrap_err().contains("motor 9"));
        assert!(parse_fault("melt:1").unwrap_err().contains("unknown kind"));
    }
}

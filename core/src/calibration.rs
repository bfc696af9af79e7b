//! Calibration of one actuation unit: the per-device calibration file
//! (versioned TOML) and the maths of the wizard (the hall peak fit). No IO:
//! the app reads and writes the file (atomically), `device` runs the wizard.
//!
//! What a calibration fixes is the spec's transmission:
//! `motor = sign · (G · output + zero_offset)`: per motor its direction sign
//! and the motor position at the joint's zero. Translation zeros come from
//! the hall sensors' peaks, rotation and bending zeros from the operator
//! straightening each segment and aligning its bending plane with the
//! handle mark. Positions are motor counts at the magnetic encoders'
//! resolution (16384 a motor turn), counted from the unit's power-up.

use crate::Robot;
use crate::kinematics::Joints;
use crate::transmission::Motor;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// The calibration file format this console writes and reads.
pub const FILE_VERSION: u32 = 1;

/// The two translation axes with a hall sensor: their lead motors.
pub const HALL_AXES: [Motor; 2] = [Motor::ProximalLead, Motor::DistalLead];

/// A calibration, as saved per unit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    pub version: u32,
    pub unit_serial: String,
    pub firmware: String,
    pub protocol_version: u8,
    /// When the wizard finished, UTC (RFC 3339).
    pub created_utc: String,
    /// The built-in calibration a simulated unit ships with.
    #[serde(default)]
    pub simulated: bool,
    /// Six, in motor order (proximal spline, thread, lead, distal spline,
    /// thread, lead).
    pub motors: Vec<MotorCalibration>,
    /// Two: proximal and distal translation.
    pub hall: Vec<HallCalibration>,
    /// The poses of the verification step.
    #[serde(default)]
    pub verification: Vec<VerificationPose>,
}

/// One motor's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorCalibration {
    /// As [`Motor::name`]: "proximal spline" …
    pub motor: String,
    /// +1 or -1.
    pub sign: i32,
    /// Motor position at the joint's zero, motor counts (16384 a turn) from
    /// the unit's power-up.
    pub zero_offset_counts: f64,
    /// "hall" or "operator".
    pub zero_from: String,
    /// AS5048B field magnitude when checked (CORDIC magnitude).
    pub magnet_magnitude: u16,
    /// Motor turns per output turn, measured (motor encoder against the
    /// magnetic encoder).
    pub gear_ratio_measured: f64,
    /// Lost motion on a reversal, degrees at the gear output.
    pub backlash_deg: f64,
}

/// One translation axis's hall sweeps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HallCalibration {
    /// "proximal translation" or "distal translation".
    pub axis: String,
    /// Fitted peak of each sweep (forward, backward, forward, backward), mm
    /// of module travel from where the axis stood when the sweeps began.
    pub peaks_mm: Vec<f64>,
    /// Forward peaks minus backward peaks, mean, mm.
    pub hysteresis_mm: f64,
    /// Largest spread of the peaks swept in one direction, mm.
    pub repeatability_mm: f64,
    /// Peak height over the background, ADC counts.
    pub amplitude: f64,
}

/// One verification pose: where it was sent, what the encoders said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerificationPose {
    pub name: String,
    pub commanded: Joints,
    pub measured: Joints,
}

/// Why a calibration file is not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("{file}: not a calibration file: {why}")]
    Parse { file: String, why: String },
    #[error("{file}: calibration format version {found}; this console reads version {FILE_VERSION}")]
    Version { file: String, found: u32 },
    #[error("{file}: {field} = {value} is not valid (allowed: {allowed})")]
    Invalid {
        file: String,
        field: String,
        value: String,
        allowed: String,
    },
    #[error("{file} is the calibration of unit {file_serial}, but unit {connected} is connected")]
    OtherUnit {
        file: String,
        file_serial: String,
        connected: String,
    },
}

impl CalibrationFile {
    /// The calibration of a unit whose motors power up at the joints' zero
    /// (the simulated unit of demo mode): zero offsets 0, the description's
    /// signs and gear ratios.
    #[must_use]
    pub fn identity(robot: &Robot, unit_serial: &str, firmware: &str, protocol_version: u8) -> Self {
        let drives = robot.drives();
        Self {
            version: FILE_VERSION,
            unit_serial: unit_serial.to_owned(),
            firmware: firmware.to_owned(),
            protocol_version,
            created_utc: "built in".to_owned(),
            simulated: true,
            motors: Motor::ALL
                .iter()
                .zip(drives)
                .map(|(m, d)| MotorCalibration {
                    motor: m.name().to_owned(),
                    sign: if d.sign < 0.0 { -1 } else { 1 },
                    zero_offset_counts: 0.0,
                    zero_from: "built in".to_owned(),
                    magnet_magnitude: 0,
                    gear_ratio_measured: d.gear_ratio.abs(),
                    backlash_deg: 0.0,
                })
                .collect(),
            hall: HALL_AXES
                .iter()
                .map(|m| HallCalibration {
                    axis: axis_name(*m).to_owned(),
                    peaks_mm: Vec::new(),
                    hysteresis_mm: 0.0,
                    repeatability_mm: 0.0,
                    amplitude: 0.0,
                })
                .collect(),
            verification: Vec::new(),
        }
    }

    /// Parses and validates a calibration file's text; `file` names it in
    /// errors.
    ///
    /// # Errors
    /// Not TOML of this shape, another format version, or a value out of
    /// its range; each error names the field and the value.
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, CalibrationError> {
        let c: Self = toml::from_str(text).map_err(|e| CalibrationError::Parse {
            file: file.to_owned(),
            why: e.message().to_owned(),
        })?;
        c.validate(file)?;
        Ok(c)
    }

    /// The file's text (TOML).
    #[must_use]
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(self).expect("a calibration serialises");
        format!(
            "# dissector-console calibration of unit {}: written by the calibration wizard; do not edit by hand.\n{body}",
            self.unit_serial
        )
    }

    /// Every field within its range.
    ///
    /// # Errors
    /// The first field that is not.
    pub fn validate(&self, file: &str) -> Result<(), CalibrationError> {
        let bad = |field: String, value: String, allowed: &str| CalibrationError::Invalid {
            file: file.to_owned(),
            field,
            value,
            allowed: allowed.to_owned(),
        };
        if self.version != FILE_VERSION {
            return Err(CalibrationError::Version {
                file: file.to_owned(),
                found: self.version,
            });
        }
        if self.unit_serial.trim().is_empty() {
            return Err(bad("unit_serial".into(), "\"\"".into(), "the unit's serial number"));
        }
        if self.motors.len() != 6 {
            return Err(bad("motors".into(), format!("{} entries", self.motors.len()), "6, one per motor"));
        }
        for (k, (m, want)) in self.motors.iter().zip(Motor::ALL).enumerate() {
            let f = |name: &str| format!("motors[{k}].{name}");
            if m.motor != want.name() {
                return Err(bad(
                    f("motor"),
                    format!("{:?}", m.motor),
                    &format!("\"{}\" (motors in order)", want.name()),
                ));
            }
            if m.sign != 1 && m.sign != -1 {
                return Err(bad(f("sign"), m.sign.to_string(), "1 or -1"));
            }
            if !m.zero_offset_counts.is_finite() || m.zero_offset_counts.abs() > 1e9 {
                return Err(bad(
                    f("zero_offset_counts"),
                    m.zero_offset_counts.to_string(),
                    "a finite count within ±1e9",
                ));
            }
            if !(m.gear_ratio_measured.is_finite() && m.gear_ratio_measured > 0.0) {
                return Err(bad(f("gear_ratio_measured"), m.gear_ratio_measured.to_string(), "> 0"));
            }
            if !(m.backlash_deg.is_finite() && m.backlash_deg >= 0.0) {
                return Err(bad(f("backlash_deg"), m.backlash_deg.to_string(), ">= 0"));
            }
        }
        if self.hall.len() != 2 {
            return Err(bad(
                "hall".into(),
                format!("{} entries", self.hall.len()),
                "2, one per translation axis",
            ));
        }
        for (k, h) in self.hall.iter().enumerate() {
            let nums = h.peaks_mm.iter().chain([&h.hysteresis_mm, &h.repeatability_mm, &h.amplitude]);
            if let Some(v) = nums.into_iter().find(|v| !v.is_finite()) {
                return Err(bad(format!("hall[{k}]"), v.to_string(), "finite numbers"));
            }
        }
        Ok(())
    }

    /// Refuses the calibration of another unit.
    ///
    /// # Errors
    /// The serials differ.
    pub fn check_unit(&self, file: &str, connected_serial: &str) -> Result<(), CalibrationError> {
        if self.unit_serial == connected_serial {
            Ok(())
        } else {
            Err(CalibrationError::OtherUnit {
                file: file.to_owned(),
                file_serial: self.unit_serial.clone(),
                connected: connected_serial.to_owned(),
            })
        }
    }

    /// `robot` with this calibration's signs and zero offsets in its
    /// transmission: `motor = sign · (G · output + zero)`, so that at the
    /// joint's zero (output 0) the motor stands at `zero_offset_counts`.
    #[must_use]
    pub fn apply(&self, robot: &Robot) -> Robot {
        let mut r = robot.clone();
        let k = TAU / f64::from(r.transmission.magnetic_counts_per_turn);
        for (d, m) in r.drives_mut().into_iter().zip(&self.motors) {
            d.sign = f64::from(m.sign);
            d.zero_offset_rad = d.sign * m.zero_offset_counts * k;
        }
        r
    }
}

/// "proximal translation" / "distal translation" for a lead motor.
#[must_use]
pub fn axis_name(lead: Motor) -> &'static str {
    if lead == Motor::ProximalLead {
        "proximal translation"
    } else {
        "distal translation"
    }
}

/// A fitted peak of a sweep.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Where the fitted parabola peaks (the samples' position unit).
    pub position: f64,
    /// Peak height over the background (the median of the sweep).
    pub amplitude: f64,
    /// Samples the parabola was fitted through.
    pub samples_used: usize,
}

/// Why a sweep gives no peak.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PeakError {
    #[error("too few samples ({0})")]
    TooFew(usize),
    #[error("the signal is flat: {peak_to_peak:.0} counts from lowest to highest, {needed:.0} needed")]
    Flat { peak_to_peak: f64, needed: f64 },
    #[error("the highest reading is at the end of the sweep: the peak lies outside it")]
    AtEdge,
    #[error("the readings around the highest one do not form a peak")]
    NotAPeak,
}

/// The peak of a sweep `(position, value)`: a least-squares parabola
/// through the samples in the top 30 % of the bump (sub-sample: the vertex,
/// not the highest sample). `min_amplitude` is the least bump height over
/// the background (the median) that counts as a signal.
///
/// # Errors
/// Too few samples, a flat signal, a peak at the sweep's end, or no peak
/// shape.
pub fn fit_peak(samples: &[(f64, f64)], min_amplitude: f64) -> Result<Peak, PeakError> {
    if samples.len() < 20 {
        return Err(PeakError::TooFew(samples.len()));
    }
    let mut values: Vec<f64> = samples.iter().map(|s| s.1).collect();
    values.sort_by(f64::total_cmp);
    let background = values[values.len() / 2];
    let (lo, hi) = (values[0], values[values.len() - 1]);
    let amplitude = hi - background;
    if amplitude < min_amplitude {
        return Err(PeakError::Flat {
            peak_to_peak: hi - lo,
            needed: min_amplitude,
        });
    }
    let cut = background + 0.7 * amplitude;
    let top: Vec<(f64, f64)> = samples.iter().copied().filter(|s| s.1 >= cut).collect();
    let (xmin, xmax) = samples
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| (a.min(s.0), b.max(s.0)));
    let span = xmax - xmin;
    let (tmin, tmax) = top
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| (a.min(s.0), b.max(s.0)));
    if tmin - xmin < 0.02 * span || xmax - tmax < 0.02 * span {
        return Err(PeakError::AtEdge);
    }
    if top.len() < 5 {
        return Err(PeakError::NotAPeak);
    }
    // y = a u^2 + b u + c with u = (x - centre) / scale, for conditioning
    let centre = top.iter().map(|s| s.0).sum::<f64>() / top.len() as f64;
    let scale = ((tmax - tmin) * 0.5).max(f64::MIN_POSITIVE);
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut aty = nalgebra::Vector3::<f64>::zeros();
    for (x, y) in &top {
        let u = (x - centre) / scale;
        let row = nalgebra::Vector3::new(u * u, u, 1.0);
        ata += row * row.transpose();
        aty += row * *y;
    }
    let abc = ata.lu().solve(&aty).ok_or(PeakError::NotAPeak)?;
    if abc[0] >= 0.0 {
        return Err(PeakError::NotAPeak);
    }
    let u = -abc[1] / (2.0 * abc[0]);
    if u.abs() > 1.5 {
        return Err(PeakError::NotAPeak);
    }
    Ok(Peak {
        position: centre + u * scale,
        amplitude,
        samples_used: top.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bump(centre: f64, noise: f64, seed: u64) -> Vec<(f64, f64)> {
        let mut s = seed;
        (0..3000)
            .map(|k| {
                let x = -1.5 + 3.0 * f64::from(k) / 2999.0;
                let n = crate::validation::standard_normal(&mut s) * noise;
                let d = (x - centre) / 0.25;
                (x, 2048.0 + 900.0 * (-d * d).exp() + n)
            })
            .collect()
    }

    #[test]
    fn the_peak_is_found_between_samples() {
        for (c, seed) in [(0.0, 1), (0.3172, 2), (-0.7011, 3), (1.0203, 4)] {
            let p = fit_peak(&bump(c, 1.5, seed), 200.0).unwrap();
            assert!((p.position - c).abs() < 5e-4, "{c}: {p:?}");
            assert!((p.amplitude - 900.0).abs() < 10.0);
        }
    }

    #[test]
    fn flat_and_cut_off_signals_are_refused_with_their_reason() {
        let flat: Vec<(f64, f64)> = bump(0.0, 1.5, 5).iter().map(|s| (s.0, 2048.0 + (s.1 - 2048.0) * 0.01)).collect();
        assert!(matches!(fit_peak(&flat, 200.0), Err(PeakError::Flat { .. })));
        assert_eq!(fit_peak(&bump(1.6, 1.5, 6), 200.0), Err(PeakError::AtEdge));
        assert_eq!(fit_peak(&bump(0.0, 1.5, 6)[..10], 200.0), Err(PeakError::TooFew(10)));
    }

    #[test]
    fn the_file_round_trips_and_is_validated() {
        let r = Robot::default();
        let mut c = CalibrationFile::identity(&r, "DSX-0007", "1.2.3", 1);
        c.simulated = false;
        c.created_utc = "2026-12-13T04:00:00Z".into();
        c.motors[2].zero_offset_counts = -12345.678;
        c.motors[4].sign = -1;
        c.hall[0].peaks_mm = vec![0.1, 0.11, 0.1, 0.12];
        let text = c.to_toml();
        assert_eq!(CalibrationFile::from_toml_str("c.toml", &text).unwrap(), c);
        let e = CalibrationFile::from_toml_str("c.toml", &text.replace("sign = -1", "sign = 2")).unwrap_err();
        assert!(e.to_string().contains("motors[4].sign = 2"), "{e}");
        let e = CalibrationFile::from_toml_str("c.toml", &text.replace("version = 1", "version = 9")).unwrap_err();
        assert!(e.to_string().contains("version 9"), "{e}");
        let e = CalibrationFile::from_toml_str("c.toml", "version = 1\nunit_serial = \"x\"").unwrap_err();
        assert!(matches!(e, CalibrationError::Parse { .. }), "{e}");
        assert!(c.check_unit("c.toml", "DSX-0007").is_ok());
        let e = c.check_unit("c.toml", "DSX-0008").unwrap_err();
        assert_eq!(
            e.to_string(),
            "c.toml is the calibration of unit DSX-0007, but unit DSX-0008 is connected"
        );
    }

    #[test]
    fn applied_the_zero_is_where_the_motor_stands_at_joint_zero() {
        let r = Robot::default();
        let mut c = CalibrationFile::identity(&r, "U", "0", 1);
        let zeros = [1000.0, -2000.0, 30000.5, -4.25, 5.0, -60000.0];
        for (m, z) in c.motors.iter_mut().zip(zeros) {
            m.zero_offset_counts = z;
        }
        c.motors[1].sign = -1;
        let cal = c.apply(&r);
        let at_zero = cal.motor_angles(&Joints::default());
        let k = f64::from(r.transmission.magnetic_counts_per_turn) / TAU;
        for i in 0..6 {
            assert!((at_zero[i] * k - zeros[i]).abs() < 1e-9, "{i}: {}", at_zero[i] * k);
        }
        // and measured joints through it are exact at the zero
        let counts = cal.magnetic_counts(&Joints::default());
        let back = cal.joints_from_magnetic_counts(&counts);
        assert!(back.to_vector().amax() < 1e-3, "{back:?}");
    }
}

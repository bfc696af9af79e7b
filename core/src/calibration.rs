//! Calibration of one actuation unit: the per-device calibration file
//! (versioned TOML) and the maths of the wizard (the hall peak fit). No IO:
//! the app reads and writes the file (atomically), `device` runs the wizard.
//!
//! What a calibration fixes is the spec's transmission
//! `motor = sign · (G · output + zero_offset)` for every power-up of the
//! unit: per motor the direction of its gear train (`sign`, measured), and
//! what lets homing find the zero offset anew after each power-up, since
//! the unit's counts restart at zero wherever it wakes: the raw angle its
//! magnet (AS5048B, absolute within an output turn) reads at the joint's
//! zero. Translation zeros are the hall sensors' peaks; rotation and
//! bending zeros the operator straightening each segment and aligning its
//! bending plane with the handle mark.
//!
//! A file is sealed: every motor's values carry a check, and the file a
//! checksum (SHA-256, of the values as written), so that a value edited by
//! hand or damaged on disk is refused, named, before it moves anything.

use crate::Robot;
use crate::kinematics::Joints;
use crate::transmission::Motor;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// The calibration file format this console writes and reads.
pub const FILE_VERSION: u32 = 2;
/// AS5048B counts per output turn.
pub const MAGNET_CPT: f64 = 16384.0;
/// A measured gear ratio further than this fraction from the description's
/// is not this unit's gear (or a slipping one).
pub const RATIO_TOLERANCE: f64 = 0.03;
/// More lost motion than this at an output, degrees, is a worn or loose gear.
pub const MAX_BACKLASH_DEG: f64 = 2.0;

/// The raw angle (AS5048B counts) a spline magnet reads at its joint's
/// zero, by design: the magnet is keyed to the spline gear, whose bending
/// plane is keyed to the handle mark.
pub const NOMINAL_SPLINE_ZERO_ANGLE: u16 = 0;
/// How far assembly may put a spline magnet off its nominal angle, degrees
/// at the output. A rotation zero further off than this is not the mark
/// (an operator's misjudgement, or a magnet that turned on its shaft).
pub const SPLINE_KEY_TOLERANCE_DEG: f64 = 3.0;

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
    /// SHA-256 (hex) of the file's values but the motors' checks and this.
    pub checksum: String,
}

/// One motor's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorCalibration {
    /// As [`Motor::name`]: "proximal spline" …
    pub motor: String,
    /// +1 when the gear train turns the output with the motor, -1 against
    /// it: measured (the motor's encoder against the magnet's).
    pub sign: i32,
    /// The raw angle (AS5048B counts, 0 … 16384) the magnet reads when its
    /// output is at the joint's zero; for a lead, at the hall peak.
    pub zero_angle_counts: f64,
    /// "hall", "operator" or "built in".
    pub zero_from: String,
    /// AS5048B field magnitude when checked (CORDIC magnitude).
    pub magnet_magnitude: u16,
    /// Motor turns per output turn, measured (motor encoder against the
    /// magnetic encoder).
    pub gear_ratio_measured: f64,
    /// Lost motion on a reversal, degrees at the gear output.
    pub backlash_deg: f64,
    /// The first 16 hex digits of SHA-256 of the unit's serial and this
    /// motor's values.
    pub check: String,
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
    #[error("{file}: {field} = {value} was edited or damaged: it does not match {check}; run the calibration wizard again")]
    Tampered {
        file: String,
        field: String,
        value: String,
        /// The check's name, written and computed values.
        check: String,
    },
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
    #[error("{file}: {field} = {value}, but the connected unit {why}")]
    Mismatch {
        file: String,
        field: String,
        value: String,
        why: String,
    },
}

/// Where each motor stands at its joint's zero during one power-up of the
/// unit: what homing finds (the counts restart at zero at every power-up).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reference {
    /// The power-up it holds for.
    pub boot_id: u32,
    /// Motor counts (16384 a turn) from that power-up at each joint's zero:
    /// the transmission's `zero_offset`, `G` times the magnet's count there.
    pub zero_offset_counts: [f64; 6],
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn sha256_hex(text: &str) -> String {
    use sha2::Digest;
    hex(&sha2::Sha256::digest(text.as_bytes()))
}

impl MotorCalibration {
    /// What this motor's check is computed over: the unit and every value.
    fn sealed_text(&self, unit_serial: &str) -> String {
        format!(
            "{unit_serial}|{}|{}|{}|{}|{}|{}|{}",
            self.motor,
            self.sign,
            self.zero_angle_counts,
            self.zero_from,
            self.magnet_magnitude,
            self.gear_ratio_measured,
            self.backlash_deg
        )
    }

    fn computed_check(&self, unit_serial: &str) -> String {
        sha256_hex(&self.sealed_text(unit_serial))[..16].to_owned()
    }

    /// This motor's values, as the error of a failed check shows them.
    fn values(&self) -> String {
        format!(
            "sign {}, zero_angle_counts {}, gear_ratio_measured {}, backlash_deg {}",
            self.sign, self.zero_angle_counts, self.gear_ratio_measured, self.backlash_deg
        )
    }
}

impl CalibrationFile {
    /// The calibration of a unit whose magnets read 0 at the joints' zero
    /// and whose gears turn with their motors (the simulated unit of demo
    /// mode): the description's signs and gear ratios, sealed.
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
                    zero_angle_counts: 0.0,
                    zero_from: "built in".to_owned(),
                    magnet_magnitude: 0,
                    gear_ratio_measured: d.gear_ratio.abs(),
                    backlash_deg: 0.0,
                    check: String::new(),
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
            checksum: String::new(),
        }
        .sealed()
    }

    /// What the file's checksum is computed over: every value but the
    /// motors' checks and the checksum itself.
    fn sealed_text(&self) -> String {
        let mut c = self.clone();
        c.checksum.clear();
        for m in &mut c.motors {
            m.check.clear();
        }
        format!("{c:?}")
    }

    /// The file with its checks and checksum computed: what the wizard saves.
    #[must_use]
    pub fn sealed(mut self) -> Self {
        let serial = self.unit_serial.clone();
        for m in &mut self.motors {
            m.check = m.computed_check(&serial);
        }
        self.checksum = sha256_hex(&self.sealed_text());
        self
    }

    /// Every motor's check and the file's checksum hold.
    ///
    /// # Errors
    /// [`CalibrationError::Tampered`], naming the first value that does not.
    pub fn verify_seal(&self, file: &str) -> Result<(), CalibrationError> {
        for (k, m) in self.motors.iter().enumerate() {
            let computed = m.computed_check(&self.unit_serial);
            if m.check != computed {
                return Err(CalibrationError::Tampered {
                    file: file.to_owned(),
                    field: format!("motors[{k}] ({})", m.motor),
                    value: crate::config::clip(&m.values(), 300),
                    check: format!(
                        "motors[{k}].check (written {}, computed {computed})",
                        crate::config::clip(&m.check, 80)
                    ),
                });
            }
        }
        let computed = sha256_hex(&self.sealed_text());
        if self.checksum != computed {
            return Err(CalibrationError::Tampered {
                file: file.to_owned(),
                field: "the file's header, hall or verification values".into(),
                value: format!(
                    "unit_serial {:?}, firmware {:?}, protocol_version {}, simulated {}",
                    crate::config::clip(&self.unit_serial, 80),
                    crate::config::clip(&self.firmware, 80),
                    self.protocol_version,
                    self.simulated
                ),
                check: format!(
                    "checksum (written {}, computed {computed})",
                    crate::config::clip(&self.checksum, 80)
                ),
            });
        }
        Ok(())
    }

    /// Parses, validates and verifies a calibration file's text; `file`
    /// names it in errors.
    ///
    /// # Errors
    /// Not TOML of this shape (the error names the line, column and field),
    /// another format version, a value out of its range, or a value that
    /// does not match its check; each error names the field and the value.
    #[cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))] // outside input
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, CalibrationError> {
        let c: Self = toml::from_str(text).map_err(|e| CalibrationError::Parse {
            file: file.to_owned(),
            why: toml_error(text, &e),
        })?;
        c.validate(file)?;
        c.verify_seal(file)?;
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
    #[cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))] // outside input
    pub fn validate(&self, file: &str) -> Result<(), CalibrationError> {
        let bad = |field: String, value: String, allowed: &str| CalibrationError::Invalid {
            file: file.to_owned(),
            field,
            value: crate::config::shown(&value),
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
            if !(m.zero_angle_counts.is_finite() && (0.0..MAGNET_CPT).contains(&m.zero_angle_counts)) {
                return Err(bad(
                    f("zero_angle_counts"),
                    m.zero_angle_counts.to_string(),
                    "a raw magnet angle, 0 … 16384 (one output turn)",
                ));
            }
            if !(m.gear_ratio_measured.is_finite() && m.gear_ratio_measured > 0.0) {
                return Err(bad(f("gear_ratio_measured"), m.gear_ratio_measured.to_string(), "> 0"));
            }
            if !(m.backlash_deg.is_finite() && (0.0..=MAX_BACKLASH_DEG).contains(&m.backlash_deg)) {
                return Err(bad(
                    f("backlash_deg"),
                    m.backlash_deg.to_string(),
                    &format!("0 … {MAX_BACKLASH_DEG}"),
                ));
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
                file_serial: crate::config::shown(&self.unit_serial),
                connected: crate::config::shown(connected_serial),
            })
        }
    }

    /// Refuses the calibration of another unit, or one made with another
    /// protocol, another major firmware version, or for a simulated unit
    /// where hardware is connected (and the other way round).
    ///
    /// # Errors
    /// The first that does not match, naming the field and its value.
    pub fn check_identity(
        &self,
        file: &str,
        serial: &str,
        protocol_version: u8,
        firmware: [u8; 3],
        simulated: bool,
    ) -> Result<(), CalibrationError> {
        self.check_unit(file, serial)?;
        let mismatch = |field: &str, value: String, why: String| CalibrationError::Mismatch {
            file: file.to_owned(),
            field: field.to_owned(),
            value,
            why,
        };
        if self.protocol_version != protocol_version {
            return Err(mismatch(
                "protocol_version",
                self.protocol_version.to_string(),
                format!("speaks protocol {protocol_version}"),
            ));
        }
        let major = self.firmware.split('.').next().and_then(|m| m.trim().parse::<u8>().ok());
        if major != Some(firmware[0]) {
            return Err(mismatch(
                "firmware",
                format!("{:?}", self.firmware),
                format!(
                    "runs firmware {}.{}.{} (another major version)",
                    firmware[0], firmware[1], firmware[2]
                ),
            ));
        }
        if self.simulated != simulated {
            return Err(mismatch(
                "simulated",
                self.simulated.to_string(),
                if simulated {
                    "is a simulated unit".into()
                } else {
                    "is hardware, not a simulated unit".into()
                },
            ));
        }
        Ok(())
    }

    /// The values against the unit's description: each measured gear ratio
    /// within [`RATIO_TOLERANCE`] of the design's, each spline magnet within
    /// [`SPLINE_KEY_TOLERANCE_DEG`] of its keyed angle (a rotation zero off
    /// by more is not the handle mark).
    ///
    /// # Errors
    /// The first value that is not, with its field.
    pub fn check_plausible(&self, file: &str, robot: &Robot) -> Result<(), CalibrationError> {
        let bad = |field: String, value: String, allowed: String| CalibrationError::Invalid {
            file: file.to_owned(),
            field,
            value: crate::config::shown(&value),
            allowed,
        };
        for (k, (m, d)) in self.motors.iter().zip(robot.drives()).enumerate() {
            let g = d.gear_ratio.abs();
            if (m.gear_ratio_measured / g - 1.0).abs() > RATIO_TOLERANCE {
                return Err(bad(
                    format!("motors[{k}].gear_ratio_measured"),
                    m.gear_ratio_measured.to_string(),
                    format!("within {:.0} % of the design's {g}", RATIO_TOLERANCE * 100.0),
                ));
            }
        }
        for k in [0, 3] {
            let m = &self.motors[k];
            let off = angle_between(m.zero_angle_counts, f64::from(NOMINAL_SPLINE_ZERO_ANGLE)) / MAGNET_CPT * 360.0;
            if m.zero_from != "built in" && off.abs() > SPLINE_KEY_TOLERANCE_DEG {
                return Err(bad(
                    format!("motors[{k}].zero_angle_counts"),
                    m.zero_angle_counts.to_string(),
                    format!(
                        "within {SPLINE_KEY_TOLERANCE_DEG}° of the magnet's keyed angle {NOMINAL_SPLINE_ZERO_ANGLE} ({off:+.1}° off: the rotation zero is not on the handle mark)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// `robot` with this calibration's signs and the zero offsets of
    /// `reference` (this power-up's, from homing) in its transmission:
    /// `motor = sign · (G · output + zero)`.
    #[must_use]
    pub fn apply(&self, robot: &Robot, reference: &Reference) -> Robot {
        let mut r = robot.clone();
        let k = TAU / f64::from(r.transmission.magnetic_counts_per_turn);
        for ((d, m), z) in r.drives_mut().into_iter().zip(&self.motors).zip(reference.zero_offset_counts) {
            d.sign = f64::from(m.sign);
            d.zero_offset_rad = z * k;
        }
        r
    }

    /// `robot` with this calibration's signs, its zero offsets as they are:
    /// for motions before homing, which know only directions.
    #[must_use]
    pub fn apply_signs(&self, robot: &Robot) -> Robot {
        let mut r = robot.clone();
        for (d, m) in r.drives_mut().into_iter().zip(&self.motors) {
            d.sign = f64::from(m.sign);
        }
        r
    }
}

/// `a - b` of two raw magnet angles, the short way round: -8192 … 8192.
#[must_use]
pub fn angle_between(a: f64, b: f64) -> f64 {
    (a - b + MAGNET_CPT / 2.0).rem_euclid(MAGNET_CPT) - MAGNET_CPT / 2.0
}

/// A TOML error as a person reads it: where (line and column of the
/// parser's span) and what; the offending text is not repeated (a line may
/// be megabytes long).
#[must_use]
#[cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))] // outside input
pub fn toml_error(text: &str, e: &toml::de::Error) -> String {
    // the parser's message may quote a value of the file: at most 200 characters of it
    let message = e.message();
    let message = match message.char_indices().nth(200) {
        Some((at, _)) => format!("{}…", &message[..at]),
        None => message.to_owned(),
    };
    match e.span() {
        Some(span) => {
            let before = text.as_bytes().get(..span.start.min(text.len())).unwrap_or_default();
            let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
            // characters, not bytes, from the line's start
            let start = before.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
            let col = String::from_utf8_lossy(before.get(start..).unwrap_or_default()).chars().count() + 1;
            format!("line {line}, column {col}: {message}")
        }
        None => message,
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
#[cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))] // outside input
pub fn fit_peak(samples: &[(f64, f64)], min_amplitude: f64) -> Result<Peak, PeakError> {
    if samples.len() < 20 {
        return Err(PeakError::TooFew(samples.len()));
    }
    let mut values: Vec<f64> = samples.iter().map(|s| s.1).collect();
    values.sort_by(f64::total_cmp);
    let (Some(&background), Some(&lo), Some(&hi)) = (values.get(values.len() / 2), values.first(), values.last()) else {
        return Err(PeakError::TooFew(samples.len()));
    };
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
    if abc.x >= 0.0 {
        return Err(PeakError::NotAPeak);
    }
    let u = -abc.y / (2.0 * abc.x);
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
        let mut c = CalibrationFile::identity(&r, "DSX-0007", "1.2.3", 2);
        c.simulated = false;
        c.created_utc = "2026-12-13T04:00:00Z".into();
        c.motors[2].zero_angle_counts = 12345.678;
        c.motors[4].sign = -1;
        c.hall[0].peaks_mm = vec![0.1, 0.11, 0.1, 0.12];
        let c = c.sealed();
        let text = c.to_toml();
        assert_eq!(CalibrationFile::from_toml_str("c.toml", &text).unwrap(), c);
        let e = CalibrationFile::from_toml_str("c.toml", &text.replacen("sign = -1", "sign = 2", 1)).unwrap_err();
        assert!(e.to_string().contains("motors[4].sign = 2"), "{e}");
        let e = CalibrationFile::from_toml_str("c.toml", &text.replace("version = 2", "version = 9")).unwrap_err();
        assert!(e.to_string().contains("version 9"), "{e}");
        let e = CalibrationFile::from_toml_str("c.toml", "version = 2\nunit_serial = \"x\"").unwrap_err();
        assert!(matches!(e, CalibrationError::Parse { .. }), "{e}");
        assert!(c.check_unit("c.toml", "DSX-0007").is_ok());
        let e = c.check_unit("c.toml", "DSX-0008").unwrap_err();
        assert_eq!(
            e.to_string(),
            "c.toml is the calibration of unit DSX-0007, but unit DSX-0008 is connected"
        );
    }

    /// Each motor's measured values are checked for what they can be,
    /// each on its own, before any plausibility: a gear ratio of zero or
    /// below, a backlash beyond its limit or below zero, not a number.
    #[test]
    fn a_ratio_or_backlash_that_cannot_be_is_refused_naming_its_field() {
        let r = Robot::default();
        let good = CalibrationFile::identity(&r, "DSX-0007", "1.2.3", 2);
        good.validate("c.toml").unwrap();
        let with = |edit: &dyn Fn(&mut MotorCalibration)| {
            let mut c = good.clone();
            edit(&mut c.motors[3]);
            c.validate("c.toml").map_err(|e| e.to_string())
        };
        for ratio in [0.0, -15.0, f64::NAN, f64::INFINITY] {
            let e = with(&|m| m.gear_ratio_measured = ratio).unwrap_err();
            assert!(e.contains("motors[3].gear_ratio_measured"), "{ratio}: {e}");
        }
        for backlash in [MAX_BACKLASH_DEG + 0.5, -0.1, f64::NAN] {
            let e = with(&|m| m.backlash_deg = backlash).unwrap_err();
            assert!(e.contains("motors[3].backlash_deg"), "{backlash}: {e}");
        }
        assert!(with(&|m| m.backlash_deg = MAX_BACKLASH_DEG).is_ok(), "the limit itself is allowed");
    }

    /// The built-in calibration of a simulated unit takes each drive's sign
    /// from the description: a reversed gear is -1 there.
    #[test]
    fn the_built_in_calibration_keeps_a_reversed_drive_s_sign() {
        let mut r = Robot::default();
        r.drives_mut()[4].sign = -1.0;
        let c = CalibrationFile::identity(&r, "SIM-0001", "1.2.3", 2);
        let signs: Vec<i32> = c.motors.iter().map(|m| m.sign).collect();
        assert_eq!(signs, vec![1, 1, 1, 1, -1, 1]);
    }

    #[test]
    fn an_edited_value_is_refused_by_name_and_a_reversed_sign_too() {
        let r = Robot::default();
        let mut c = CalibrationFile::identity(&r, "DSX-0007", "1.2.3", 2);
        c.simulated = false;
        let c = c.sealed();
        let text = c.to_toml();
        // the text with motor 2's line `from` made `to`
        let in_motor_2 = |from: &str, to: &str| {
            let mut parts: Vec<String> = text.split("[[motors]]").map(str::to_owned).collect();
            assert!(parts[3].contains(from), "{from}");
            parts[3] = parts[3].replacen(from, to, 1);
            parts.join("[[motors]]")
        };
        // a small change of one zero, within its range: the check sees it
        let edited = in_motor_2("zero_angle_counts = 0.0", "zero_angle_counts = 200.0");
        let e = CalibrationFile::from_toml_str("c.toml", &edited).unwrap_err().to_string();
        assert!(
            e.contains("motors[2] (proximal lead)") && e.contains("zero_angle_counts 200") && e.contains("motors[2].check"),
            "{e}"
        );
        // a sign turned round
        let flipped = text.replacen("sign = 1", "sign = -1", 1);
        let e = CalibrationFile::from_toml_str("c.toml", &flipped).unwrap_err().to_string();
        assert!(e.contains("motors[0] (proximal spline)") && e.contains("sign -1"), "{e}");
        // the header: the checksum
        let header = text.replace("firmware = \"1.2.3\"", "firmware = \"1.2.4\"");
        let e = CalibrationFile::from_toml_str("c.toml", &header).unwrap_err().to_string();
        assert!(e.contains("checksum") && e.contains("1.2.4"), "{e}");
        // out of range comes first, with its field and value
        let huge = in_motor_2("zero_angle_counts = 0.0", "zero_angle_counts = 1000000.0");
        let e = CalibrationFile::from_toml_str("c.toml", &huge).unwrap_err().to_string();
        assert!(e.contains("motors[2].zero_angle_counts = 1000000"), "{e}");
        let nan = in_motor_2("gear_ratio_measured = 4.0", "gear_ratio_measured = nan");
        let e = CalibrationFile::from_toml_str("c.toml", &nan).unwrap_err().to_string();
        assert!(e.contains("motors[2].gear_ratio_measured = NaN"), "{e}");
        // a missing field: the parser's line and the field's name
        let missing: String = text
            .lines()
            .filter(|l| !l.starts_with("backlash_deg"))
            .map(|l| format!("{l}\n"))
            .collect();
        let e = CalibrationFile::from_toml_str("c.toml", &missing).unwrap_err().to_string();
        assert!(e.contains("line ") && e.contains("backlash_deg"), "{e}");
    }

    #[test]
    fn identity_protocol_firmware_and_simulation_are_checked() {
        let r = Robot::default();
        let c = CalibrationFile::identity(&r, "SIM-DEMO", "0.2.0", 2);
        assert!(c.check_identity("c", "SIM-DEMO", 2, [0, 2, 7], true).is_ok());
        let e = |s, p, f, sim| c.check_identity("c", s, p, f, sim).unwrap_err().to_string();
        assert!(e("SIM-OTHER", 2, [0, 2, 0], true).contains("unit SIM-OTHER is connected"));
        assert!(e("SIM-DEMO", 3, [0, 2, 0], true).contains("protocol_version = 2, but the connected unit speaks protocol 3"));
        assert!(e("SIM-DEMO", 2, [1, 0, 0], true).contains("firmware = \"0.2.0\""));
        assert!(e("SIM-DEMO", 2, [0, 2, 0], false).contains("simulated = true, but the connected unit is hardware"));
    }

    #[test]
    fn a_rotation_zero_off_its_keyed_magnet_angle_is_implausible() {
        let r = Robot::default();
        let mut c = CalibrationFile::identity(&r, "U", "0.2.0", 2);
        c.simulated = false;
        for m in &mut c.motors {
            m.zero_from = "operator".into();
        }
        let per_deg = MAGNET_CPT / 360.0;
        c.motors[3].zero_angle_counts = 2.0 * per_deg;
        assert!(c.check_plausible("c", &r).is_ok(), "2° of assembly scatter");
        c.motors[3].zero_angle_counts = MAGNET_CPT - 30.0 * per_deg;
        let e = c.check_plausible("c", &r).unwrap_err().to_string();
        assert!(e.contains("motors[3].zero_angle_counts") && e.contains("-30.0° off"), "{e}");
        c.motors[3].zero_angle_counts = 0.0;
        c.motors[1].gear_ratio_measured = 17.0;
        assert!(
            c.check_plausible("c", &r)
                .unwrap_err()
                .to_string()
                .contains("motors[1].gear_ratio_measured = 17")
        );
    }

    #[test]
    fn applied_the_zero_is_where_the_motor_stands_at_joint_zero() {
        let r = Robot::default();
        let mut c = CalibrationFile::identity(&r, "U", "0", 2);
        let zeros = [1000.0, -2000.0, 30000.5, -4.25, 5.0, -60000.0];
        c.motors[1].sign = -1;
        let reference = Reference {
            boot_id: 9,
            zero_offset_counts: zeros,
        };
        let cal = c.apply(&r, &reference);
        let at_zero = cal.motor_angles(&Joints::default());
        let k = f64::from(r.transmission.magnetic_counts_per_turn) / TAU;
        for i in 0..6 {
            let want = if i == 1 { -zeros[i] } else { zeros[i] };
            assert!((at_zero[i] * k - want).abs() < 1e-9, "{i}: {}", at_zero[i] * k);
        }
        // the magnets read G times less, with the output (not the motor)
        let counts = cal.magnetic_counts(&Joints::default());
        for i in 0..6 {
            let g = r.drives()[i].gear_ratio;
            assert!((counts[i] as f64 - zeros[i] / g).abs() <= 0.5, "{i}: {}", counts[i]);
        }
        // and measured joints through it are exact at the zero and elsewhere
        let back = cal.joints_from_magnetic_counts(&counts);
        assert!(back.to_vector().amax() < 1e-3, "{back:?}");
        let j = Joints {
            q_p_mm: 2.0,
            d_p_mm: 1.0,
            phi_p_rad: 0.5,
            ..Joints::default()
        };
        let back = cal.joints_from_magnetic_counts(&cal.magnetic_counts(&j));
        assert!((back.to_vector() - j.to_vector()).amax() < 1e-3, "{back:?}");
    }
}

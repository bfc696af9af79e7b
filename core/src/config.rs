//! The robot description (`assets/robot.toml`): tube geometry, joint ranges,
//! transmission and IK settings, parsed from text and validated.
//!
//! This module reads no files: the caller hands it the text and, on error,
//! adds the file's name. Every validation error names the field, the value
//! and the allowed range.

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

use serde::Deserialize;
use std::f64::consts::PI;
use std::fmt;

/// The description the project ships (`assets/robot.toml`), built in.
pub const DEFAULT_ROBOT_TOML: &str = include_str!("../../assets/robot.toml");

/// Why a robot description was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Not TOML, a missing or unknown key, a value of the wrong type.
    #[error("{0}")]
    Parse(String),
    /// A value outside what the model allows.
    #[error("`{field}` = {value} is out of range: allowed {allowed}")]
    Invalid { field: String, value: String, allowed: String },
}

fn invalid(field: &str, value: impl fmt::Display, allowed: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_owned(),
        value: shown(&value.to_string()),
        allowed: allowed.into(),
    }
}

/// A value as an error repeats it: a long number in exponent form, any
/// other long text cut to 80 characters.
pub(crate) fn shown(value: &str) -> String {
    if value.len() <= 40 {
        return value.to_owned();
    }
    if let Ok(v) = value.parse::<f64>() {
        return format!("{v:e}");
    }
    clip(value, 80)
}

/// At most `max` characters of `text`, cut on a character boundary.
pub(crate) fn clip(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        Some((at, _)) => format!("{}…", &text[..at]),
        None => text.to_owned(),
    }
}

/// A closed interval `[min, max]` in the joint's own unit (mm or rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    pub min: f64,
    pub max: f64,
}

impl Range {
    pub const fn new(min: f64, max: f64) -> Self {
        Self { min, max }
    }
    #[must_use]
    pub fn clamp(&self, value: f64) -> f64 {
        value.clamp(self.min, self.max)
    }
    #[must_use]
    pub fn contains(&self, value: f64) -> bool {
        value >= self.min && value <= self.max
    }
    #[must_use]
    pub fn width(&self) -> f64 {
        self.max - self.min
    }
    #[must_use]
    pub fn mid(&self) -> f64 {
        0.5 * (self.min + self.max)
    }
}

/// One laser-cut tube.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tube {
    pub od_mm: f64,
    pub id_mm: f64,
}

impl Tube {
    /// Distance from the backbone to the inextensible layer at the centre of
    /// the wall: `(OD + ID) / 4`.
    #[must_use]
    pub fn layer_offset_mm(&self) -> f64 {
        (self.od_mm + self.id_mm) / 4.0
    }
}

/// One concentric push/pull segment (an outer and an inner tube).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub outer: Tube,
    pub inner: Tube,
    /// Steerable (patterned) length `L` of the outer tube's layer.
    pub steerable_mm: f64,
    pub compliant_mm: f64,
    pub theta_max_rad: f64,
}

impl Segment {
    /// `d_o`.
    #[must_use]
    pub fn d_outer_mm(&self) -> f64 {
        self.outer.layer_offset_mm()
    }
    /// `d_i`.
    #[must_use]
    pub fn d_inner_mm(&self) -> f64 {
        self.inner.layer_offset_mm()
    }
    /// `d_o + d_i`: pull distance per radian of bending.
    #[must_use]
    pub fn pull_per_rad_mm(&self) -> f64 {
        self.d_outer_mm() + self.d_inner_mm()
    }
    /// `theta = D / (d_o + d_i)` (paper eq. 6-7).
    #[must_use]
    pub fn theta_from_pull(&self, pull_mm: f64) -> f64 {
        pull_mm / self.pull_per_rad_mm()
    }
    #[must_use]
    pub fn pull_from_theta(&self, theta_rad: f64) -> f64 {
        theta_rad * self.pull_per_rad_mm()
    }
    /// Backbone arc length `s = L - theta d_o`.
    #[must_use]
    pub fn backbone_length_mm(&self, theta_rad: f64) -> f64 {
        self.steerable_mm - theta_rad * self.d_outer_mm()
    }
    /// The outer diameter drawn for this segment.
    #[must_use]
    pub fn diameter_mm(&self) -> f64 {
        self.outer.od_mm
    }
}

/// Ranges of the six joints (spec section 3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointRanges {
    pub q_p_mm: Range,
    pub d_p_mm: Range,
    pub phi_p_rad: Range,
    pub q_d_mm: Range,
    pub d_d_mm: Range,
    pub phi_d_rad: Range,
}

impl JointRanges {
    /// In the order of [`crate::Joints::to_vector`].
    #[must_use]
    pub fn as_array(&self) -> [Range; 6] {
        [self.q_p_mm, self.d_p_mm, self.phi_p_rad, self.q_d_mm, self.d_d_mm, self.phi_d_rad]
    }
}

/// One motor's drive: `motor = sign * (gear_ratio * output + zero_offset)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorDrive {
    /// Motor turns per output turn.
    pub gear_ratio: f64,
    /// +1 or -1.
    pub sign: f64,
    pub zero_offset_rad: f64,
}

/// The three motors of one actuation module.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModuleTransmission {
    pub thread_pitch_mm: f64,
    pub lead_pitch_mm: f64,
    pub spline: MotorDrive,
    pub thread: MotorDrive,
    pub lead: MotorDrive,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransmissionConfig {
    /// `e_d = q_p + q_d - theta_p d_o,p` when on, `q_p + q_d` when off.
    pub compensate_distal_shortening: bool,
    pub magnetic_counts_per_turn: u32,
    pub motor_counts_per_turn: u32,
    pub proximal: ModuleTransmission,
    pub distal: ModuleTransmission,
}

/// Inverse-kinematics settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSettings {
    /// Weight of the direction error against the position error (mm).
    pub chi: f64,
    pub position_tolerance_mm: f64,
    pub direction_tolerance: f64,
    pub max_iterations: u32,
}

/// The whole robot description, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    pub proximal: Segment,
    pub distal: Segment,
    pub tip_offset_mm: f64,
    pub joints: JointRanges,
    pub transmission: TransmissionConfig,
    pub ik: IkSettings,
}

impl Default for Robot {
    /// The shipped description (Table 1 of the paper).
    fn default() -> Self {
        Self::from_toml_str(DEFAULT_ROBOT_TOML).expect("the shipped assets/robot.toml is valid")
    }
}

// ---------------------------------------------------------------------------
// The file's shape.

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    version: u32,
    #[serde(default)]
    tip_offset_mm: f64,
    proximal: RawSegment,
    distal: RawSegment,
    joints: RawJoints,
    transmission: RawTransmission,
    ik: RawIk,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTube {
    od_mm: f64,
    id_mm: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSegment {
    outer: RawTube,
    inner: RawTube,
    steerable_mm: f64,
    compliant_mm: f64,
    theta_max_deg: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoints {
    q_p_mm: [f64; 2],
    #[serde(default)]
    d_p_mm: Option<[f64; 2]>,
    phi_p_deg: [f64; 2],
    q_d_mm: [f64; 2],
    #[serde(default)]
    d_d_mm: Option<[f64; 2]>,
    phi_d_deg: [f64; 2],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDrive {
    gear_ratio: f64,
    sign: i32,
    zero_offset_rad: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModule {
    thread_pitch_mm: f64,
    lead_pitch_mm: f64,
    spline: RawDrive,
    thread: RawDrive,
    lead: RawDrive,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTransmission {
    compensate_distal_shortening: bool,
    magnetic_counts_per_turn: u32,
    motor_counts_per_turn: u32,
    proximal: RawModule,
    distal: RawModule,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawIk {
    chi: f64,
    position_tolerance_mm: f64,
    direction_tolerance: f64,
    max_iterations: u32,
}

// ---------------------------------------------------------------------------
// Validation.

fn finite(field: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(invalid(field, v, "a finite number"))
    }
}

fn within(field: &str, v: f64, lo: f64, hi: f64, allowed: &str) -> Result<f64, ConfigError> {
    finite(field, v)?;
    if v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(invalid(field, v, allowed))
    }
}

fn range(field: &str, r: [f64; 2], lo: f64, hi: f64, unit: &str) -> Result<Range, ConfigError> {
    let shown = format!("[{}, {}]", r[0], r[1]);
    if !(r[0].is_finite() && r[1].is_finite()) {
        return Err(invalid(field, shown, "two finite numbers [min, max]"));
    }
    if r[0] > r[1] {
        return Err(invalid(field, shown, "min <= max"));
    }
    if r[0] < lo || r[1] > hi {
        return Err(invalid(field, shown, format!("within [{lo:.6}, {hi:.6}] {unit}")));
    }
    Ok(Range::new(r[0], r[1]))
}

/// Upper bounds of a robot description's geometry: generous for any
/// concentric push/pull robot of this family (instruments of a few mm
/// across and a few hundred long), and what keeps every computation on it
/// (the workspace raster, the scene's meshes) bounded.
pub mod bounds {
    /// Outer diameter of any tube, mm.
    pub const TUBE_OD_MM: f64 = 30.0;
    /// Steerable section of a segment, mm.
    pub const STEERABLE_MM: f64 = 500.0;
    /// Compliant section of a segment, mm.
    pub const COMPLIANT_MM: f64 = 2000.0;
    /// Thread or lead pitch, mm per output turn.
    pub const PITCH_MM: f64 = 100.0;
    /// Magnitude of a gear ratio.
    pub const GEAR_RATIO: f64 = 10_000.0;
    /// Magnitude of a motor's zero offset, rad (a thousand turns).
    pub const ZERO_OFFSET_RAD: f64 = 2000.0 * std::f64::consts::PI;
    /// Counts per turn of any encoder.
    pub const COUNTS_PER_TURN: u32 = 1 << 24;
}

fn tube(field: &str, t: &RawTube) -> Result<Tube, ConfigError> {
    let od = within(
        &format!("{field}.od_mm"),
        t.od_mm,
        f64::MIN_POSITIVE,
        bounds::TUBE_OD_MM,
        "(0, 30] mm",
    )?;
    let id = finite(&format!("{field}.id_mm"), t.id_mm)?;
    if !(id > 0.0 && id < od) {
        return Err(invalid(&format!("{field}.id_mm"), id, format!("> 0 and < od_mm ({od})")));
    }
    Ok(Tube { od_mm: od, id_mm: id })
}

fn segment(name: &str, s: &RawSegment) -> Result<Segment, ConfigError> {
    let outer = tube(&format!("{name}.outer"), &s.outer)?;
    let inner = tube(&format!("{name}.inner"), &s.inner)?;
    if inner.od_mm > outer.id_mm {
        return Err(invalid(
            &format!("{name}.inner.od_mm"),
            inner.od_mm,
            format!("<= {name}.outer.id_mm ({})", outer.id_mm),
        ));
    }
    let seg = Segment {
        outer,
        inner,
        steerable_mm: within(
            &format!("{name}.steerable_mm"),
            s.steerable_mm,
            f64::MIN_POSITIVE,
            bounds::STEERABLE_MM,
            "(0, 500] mm",
        )?,
        compliant_mm: within(
            &format!("{name}.compliant_mm"),
            s.compliant_mm,
            0.0,
            bounds::COMPLIANT_MM,
            "[0, 2000] mm",
        )?,
        theta_max_rad: within(
            &format!("{name}.theta_max_deg"),
            s.theta_max_deg,
            f64::MIN_POSITIVE,
            179.0,
            "(0, 179] degrees",
        )?
        .to_radians(),
    };
    // The backbone must keep a positive length at full bend.
    if seg.backbone_length_mm(seg.theta_max_rad) <= 0.0 {
        return Err(invalid(
            &format!("{name}.theta_max_deg"),
            s.theta_max_deg,
            format!(
                "< {:.3} degrees (steerable_mm / d_o), or the backbone length vanishes",
                (seg.steerable_mm / seg.d_outer_mm()).to_degrees()
            ),
        ));
    }
    Ok(seg)
}

fn drive(field: &str, d: &RawDrive) -> Result<MotorDrive, ConfigError> {
    let gear_ratio = within(
        &format!("{field}.gear_ratio"),
        d.gear_ratio,
        -bounds::GEAR_RATIO,
        bounds::GEAR_RATIO,
        "within ±10000",
    )?;
    if gear_ratio.abs() < 1e-9 {
        return Err(invalid(&format!("{field}.gear_ratio"), gear_ratio, "non-zero"));
    }
    if d.sign != 1 && d.sign != -1 {
        return Err(invalid(&format!("{field}.sign"), d.sign, "1 or -1"));
    }
    Ok(MotorDrive {
        gear_ratio,
        sign: f64::from(d.sign),
        zero_offset_rad: within(
            &format!("{field}.zero_offset_rad"),
            d.zero_offset_rad,
            -bounds::ZERO_OFFSET_RAD,
            bounds::ZERO_OFFSET_RAD,
            "within ±2000π rad (a thousand turns)",
        )?,
    })
}

fn module(name: &str, m: &RawModule) -> Result<ModuleTransmission, ConfigError> {
    Ok(ModuleTransmission {
        thread_pitch_mm: within(
            &format!("{name}.thread_pitch_mm"),
            m.thread_pitch_mm,
            1e-6,
            bounds::PITCH_MM,
            "[1e-6, 100] mm",
        )?,
        lead_pitch_mm: within(
            &format!("{name}.lead_pitch_mm"),
            m.lead_pitch_mm,
            1e-6,
            bounds::PITCH_MM,
            "[1e-6, 100] mm",
        )?,
        spline: drive(&format!("{name}.spline"), &m.spline)?,
        thread: drive(&format!("{name}.thread"), &m.thread)?,
        lead: drive(&format!("{name}.lead"), &m.lead)?,
    })
}

fn pull_range(field: &str, given: Option<[f64; 2]>, seg: &Segment) -> Result<Range, ConfigError> {
    let full = seg.pull_from_theta(seg.theta_max_rad);
    match given {
        None => Ok(Range::new(0.0, full)),
        Some(r) => range(field, r, -full, full, "mm (+- theta_max * (d_o + d_i))"),
    }
}

impl Robot {
    /// Parses and validates a robot description.
    ///
    /// # Errors
    /// [`ConfigError::Parse`] for text that is not a robot description,
    /// [`ConfigError::Invalid`] naming the first field out of range.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let raw: RawRobot = toml::from_str(text).map_err(|e| ConfigError::Parse(crate::calibration::toml_error(text, &e)))?;
        if raw.version != 1 {
            return Err(invalid("version", raw.version, "1"));
        }
        let proximal = segment("proximal", &raw.proximal)?;
        let distal = segment("distal", &raw.distal)?;
        if distal.outer.od_mm > proximal.inner.id_mm {
            return Err(invalid(
                "distal.outer.od_mm",
                distal.outer.od_mm,
                format!("<= proximal.inner.id_mm ({})", proximal.inner.id_mm),
            ));
        }
        let tip_offset_mm = within("tip_offset_mm", raw.tip_offset_mm, 0.0, 1000.0, "[0, 1000] mm")?;

        let j = &raw.joints;
        let deg = PI / 180.0;
        let phi = |field: &str, r: [f64; 2]| -> Result<Range, ConfigError> {
            let r = range(field, r, -360.0, 360.0, "degrees")?;
            if r.width() > 360.0 {
                return Err(invalid(field, format!("[{}, {}]", r.min, r.max), "at most 360 degrees wide"));
            }
            Ok(Range::new(r.min * deg, r.max * deg))
        };
        // Nested distal: at most the shorter of the two backbones (at full
        // bend) may lie inside the proximal steerable section.
        let max_nested = proximal
            .backbone_length_mm(proximal.theta_max_rad)
            .min(distal.backbone_length_mm(distal.theta_max_rad));
        let joints = JointRanges {
            q_p_mm: range(
                "joints.q_p_mm",
                j.q_p_mm,
                0.0,
                1000.0,
                "mm (a negative q_p would put the steerable section inside the rigid shaft)",
            )?,
            d_p_mm: pull_range("joints.d_p_mm", j.d_p_mm, &proximal)?,
            phi_p_rad: phi("joints.phi_p_deg", j.phi_p_deg)?,
            q_d_mm: range(
                "joints.q_d_mm",
                j.q_d_mm,
                -max_nested,
                1000.0,
                "mm (the nested part must fit in both backbones)",
            )?,
            d_d_mm: pull_range("joints.d_d_mm", j.d_d_mm, &distal)?,
            phi_d_rad: phi("joints.phi_d_deg", j.phi_d_deg)?,
        };
        if !joints.phi_d_rad.contains(0.0) && joints.q_d_mm.min < 0.0 {
            return Err(invalid(
                "joints.phi_d_deg",
                format!("[{}, {}]", j.phi_d_deg[0], j.phi_d_deg[1]),
                "a range containing 0 when q_d may be negative (nested distal forces phi_d = 0)",
            ));
        }

        let t = &raw.transmission;
        for (name, n) in [
            ("transmission.magnetic_counts_per_turn", t.magnetic_counts_per_turn),
            ("transmission.motor_counts_per_turn", t.motor_counts_per_turn),
        ] {
            if !(1..=bounds::COUNTS_PER_TURN).contains(&n) {
                return Err(invalid(name, n, "1 ... 16777216"));
            }
        }
        let transmission = TransmissionConfig {
            compensate_distal_shortening: t.compensate_distal_shortening,
            magnetic_counts_per_turn: t.magnetic_counts_per_turn,
            motor_counts_per_turn: t.motor_counts_per_turn,
            proximal: module("transmission.proximal", &t.proximal)?,
            distal: module("transmission.distal", &t.distal)?,
        };

        let ik = IkSettings {
            chi: within("ik.chi", raw.ik.chi, 1e-6, 1.0, "(0, 1]")?,
            position_tolerance_mm: within("ik.position_tolerance_mm", raw.ik.position_tolerance_mm, 1e-9, 1.0, "[1e-9, 1] mm")?,
            direction_tolerance: within("ik.direction_tolerance", raw.ik.direction_tolerance, 1e-10, 0.1, "[1e-10, 0.1]")?,
            max_iterations: if (1..=1000).contains(&raw.ik.max_iterations) {
                raw.ik.max_iterations
            } else {
                return Err(invalid("ik.max_iterations", raw.ik.max_iterations, "1 ... 1000"));
            },
        };

        Ok(Self {
            proximal,
            distal,
            tip_offset_mm,
            joints,
            transmission,
            ik,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_description_loads() {
        let r = Robot::default();
        assert!((r.proximal.d_outer_mm() - 1.7).abs() < 1e-15);
        assert!((r.proximal.d_inner_mm() - 1.55).abs() < 1e-15);
        assert!((r.joints.d_p_mm.max - 50f64.to_radians() * 3.25).abs() < 1e-12);
        assert_eq!(r.joints.q_d_mm, Range::new(-5.0, 10.0));
    }

    fn with(replace: &str, by: &str) -> Result<Robot, ConfigError> {
        assert!(DEFAULT_ROBOT_TOML.contains(replace), "{replace}");
        Robot::from_toml_str(&DEFAULT_ROBOT_TOML.replacen(replace, by, 1))
    }

    #[test]
    fn errors_name_field_value_and_range() {
        let e = with("q_d_mm = [-5.0, 10.0]", "q_d_mm = [-50.0, 10.0]").unwrap_err();
        let ConfigError::Invalid { field, value, allowed } = e else {
            panic!("{e:?}")
        };
        assert_eq!(field, "joints.q_d_mm");
        assert_eq!(value, "[-50, 10]");
        assert!(allowed.contains("within"), "{allowed}");

        let e = with("theta_max_deg = 50.0", "theta_max_deg = -3.0").unwrap_err();
        assert!(e.to_string().contains("proximal.theta_max_deg"), "{e}");
        assert!(e.to_string().contains("-3"), "{e}");

        let e = with("sign = 1,", "sign = 2,").unwrap_err();
        assert!(e.to_string().contains("transmission.proximal.spline.sign"), "{e}");

        let e = with("chi = 0.5", "chi = 7").unwrap_err();
        assert!(e.to_string().contains("ik.chi"), "{e}");

        let e = with("od_mm = 2.9", "od_mm = 3.1").unwrap_err();
        assert!(e.to_string().contains("distal.outer"), "{e}");
    }

    #[test]
    fn parse_errors_are_reported_not_panicked() {
        assert!(matches!(Robot::from_toml_str("not = [toml"), Err(ConfigError::Parse(_))));
        assert!(matches!(with("version = 1", "version = 1\nbogus = 3"), Err(ConfigError::Parse(_))));
        let e = with("tip_offset_mm = 0.0", "tip_offset_mm = nan").unwrap_err();
        assert!(e.to_string().contains("tip_offset_mm"), "{e}");
    }

    #[test]
    fn explicit_pull_range_is_bounded_by_theta_max() {
        assert!(with("q_p_mm = [0.0, 10.0]", "q_p_mm = [0.0, 10.0]\nd_p_mm = [0.0, 2.0]").is_ok());
        let e = with("q_p_mm = [0.0, 10.0]", "q_p_mm = [0.0, 10.0]\nd_p_mm = [0.0, 5.0]").unwrap_err();
        assert!(e.to_string().contains("joints.d_p_mm"), "{e}");
    }
}

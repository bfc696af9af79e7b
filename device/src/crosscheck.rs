//! The unit's sensors cross-checked by the console, every telemetry frame,
//! independently of what the unit itself reports.
//!
//! - **Motor encoder against magnetic encoder**, each motor: the built-in
//!   encoder on the motor shaft, through the gear (`sign`, ratio), says
//!   where the output is; the magnetic encoder on the output says where it
//!   is. Their difference may move within the gear's backlash (measured by
//!   the calibration wizard) and no further: it is anchored when the check
//!   is armed, and a difference that leaves the backlash band by more than
//!   [`SensorCheck::tolerance_deg`] (plus the output's travel during
//!   [`SensorCheck::skew_us`], the two encoders being sampled at slightly
//!   different instants on real hardware) for longer than
//!   [`SensorCheck::persist_us`] is a fault naming the motor: the gear
//!   slips, the magnet is loose on its shaft, or an encoder miscounts.
//! - **Measured joints within their ranges**, once the unit is homed: each
//!   joint measured from the magnetic encoders inside its range plus a
//!   margin ([`SensorCheck::range_margin_mm`], `_deg`), else, after the same
//!   time, a fault naming the joint and its value.
//!
//! A check armed before homing (after homing's direction test proved the
//! signs) compares the encoders only; the ranges need the zeros.

use crate::protocol::Telemetry;
use dissector_core::calibration::CalibrationFile;
use dissector_core::transmission::Motor;
use dissector_core::{Joints, Robot};
use std::fmt;

/// Tolerances of the cross-check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorCheck {
    /// Each gear's backlash (lost motion on a reversal), degrees at its
    /// output, as the calibration measured it.
    pub backlash_deg: [f64; 6],
    /// How far beyond the backlash the encoders may disagree, degrees at
    /// the gear output (1° is 2.8 µm of lead travel, 1.4 µm of pull).
    pub tolerance_deg: f64,
    /// Sampling skew allowed between the two encoders, microseconds: the
    /// output's travel in this time adds to the tolerance.
    pub skew_us: f64,
    /// A disagreement or an out-of-range joint lasting this long is a fault.
    pub persist_us: u64,
    /// Check the measured joints against their ranges (needs the zeros).
    pub ranges: bool,
    pub range_margin_mm: f64,
    pub range_margin_deg: f64,
}

impl SensorCheck {
    /// The encoder comparison with `calibration`'s backlash; ranges off.
    #[must_use]
    pub fn encoders(calibration: &CalibrationFile) -> Self {
        Self {
            backlash_deg: std::array::from_fn(|i| calibration.motors.get(i).map_or(0.0, |m| m.backlash_deg)),
            tolerance_deg: 1.0,
            skew_us: 2000.0,
            persist_us: 100_000,
            ranges: false,
            range_margin_mm: 0.5,
            range_margin_deg: 5.0,
        }
    }

    /// Both checks, for a homed unit.
    #[must_use]
    pub fn homed(calibration: &CalibrationFile) -> Self {
        Self {
            ranges: true,
            ..Self::encoders(calibration)
        }
    }
}

/// What the cross-check found.
#[derive(Debug, Clone, PartialEq)]
pub enum SensorFault {
    /// The motor's two encoders disagree beyond backlash and tolerance.
    EncodersDisagree { motor: usize, off_deg: f64, allowed_deg: f64 },
    /// A measured joint outside its range plus the margin.
    OutOfRange(OutOfRange),
}

impl fmt::Display for SensorFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SensorFault::EncodersDisagree {
                motor,
                off_deg,
                allowed_deg,
            } => write!(
                f,
                "The {} motor's encoder and its magnetic encoder disagree by {off_deg:+.2}° at the gear output (at most {allowed_deg:.2}° allowed): the gear slips, the magnet is loose or an encoder miscounts. Drives stopped.",
                Motor::ALL.get(*motor).map_or("?", |m| m.name())
            ),
            SensorFault::OutOfRange(o) => write!(f, "The measured {o}: an encoder or the reference is wrong. Drives stopped."),
        }
    }
}

/// A joint outside its range plus a margin.
#[derive(Debug, Clone, PartialEq)]
pub struct OutOfRange {
    /// In [`Joints::to_vector`] order.
    pub joint: usize,
    /// mm, or rad for φ.
    pub value: f64,
    pub min: f64,
    pub max: f64,
}

impl fmt::Display for OutOfRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names = ["q_p", "d_p", "φ_p", "q_d", "d_d", "φ_d"];
        let name = names.get(self.joint).copied().unwrap_or("?");
        if is_angle(self.joint) {
            write!(
                f,
                "{name} = {:.2}° is outside its range {:.1} … {:.1}°",
                self.value.to_degrees(),
                self.min.to_degrees(),
                self.max.to_degrees()
            )
        } else {
            write!(
                f,
                "{name} = {:.2} mm is outside its range {:.1} … {:.1} mm",
                self.value, self.min, self.max
            )
        }
    }
}

fn is_angle(joint: usize) -> bool {
    joint == 2 || joint == 5
}

/// The first joint of `j` outside its range in `robot` by more than the
/// margins (mm for translations and pulls, degrees for rotations); a
/// non-finite joint is outside.
#[must_use]
pub fn outside_ranges(robot: &Robot, j: &Joints, margin_mm: f64, margin_deg: f64) -> Option<OutOfRange> {
    let v = j.to_vector();
    robot.joints.as_array().into_iter().enumerate().find_map(|(i, range)| {
        let margin = if is_angle(i) { margin_deg.to_radians() } else { margin_mm };
        (!(v[i] >= range.min - margin && v[i] <= range.max + margin)).then_some(OutOfRange {
            joint: i,
            value: v[i],
            min: range.min,
            max: range.max,
        })
    })
}

/// What the cross-check has seen since it was armed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFigures {
    /// The joints are checked against their ranges too.
    pub ranges: bool,
    /// Each motor's largest disagreement of its two encoders, degrees at
    /// the gear output (backlash included).
    pub worst_deg: [f64; 6],
}

/// The cross-check's memory between frames.
#[derive(Debug, Clone, Default)]
pub struct SensorWatch {
    check: Option<SensorCheck>,
    /// Magnetic minus motor-derived output counts when armed.
    anchor: Option<[f64; 6]>,
    /// The last frame's unit time and motor-derived outputs.
    last: Option<(u32, [f64; 6])>,
    disagree_since: [Option<u64>; 6],
    outside_since: Option<u64>,
    worst_deg: [f64; 6],
}

impl SensorWatch {
    /// Arms (or, with `None`, disarms) the check; the encoders' difference
    /// is anchored again at the next frame.
    pub fn arm(&mut self, check: Option<SensorCheck>) {
        *self = Self { check, ..Self::default() };
    }

    #[must_use]
    pub fn armed(&self) -> Option<&SensorCheck> {
        self.check.as_ref()
    }

    /// What it has seen since armed; `None` disarmed.
    #[must_use]
    pub fn figures(&self) -> Option<SensorFigures> {
        self.check.map(|c| SensorFigures {
            ranges: c.ranges,
            worst_deg: self.worst_deg,
        })
    }

    /// One telemetry frame, received at `now_us` (console clock), with the
    /// joints measured from it through `robot`. The first lasting fault.
    pub fn observe(&mut self, now_us: u64, t: &Telemetry, robot: &Robot, measured: &Joints) -> Option<SensorFault> {
        let c = self.check?;
        let tr = &robot.transmission;
        let mag_cpt = f64::from(tr.magnetic_counts_per_turn);
        let per_motor_count = mag_cpt / f64::from(tr.motor_counts_per_turn.max(1));
        let drives = robot.drives();
        let by_motor: [f64; 6] =
            std::array::from_fn(|i| drives[i].sign * f64::from(t.motors[i].motor_counts) * per_motor_count / drives[i].gear_ratio);
        let diff: [f64; 6] = std::array::from_fn(|i| f64::from(t.motors[i].magnetic_counts) - by_motor[i]);
        let anchor = *self.anchor.get_or_insert(diff);
        // the output's speed from the motor encoder, output counts per µs
        let speed = match self.last {
            Some((t0, prev)) if t.unit_time_us != t0 => {
                let dt = f64::from(t.unit_time_us.wrapping_sub(t0));
                std::array::from_fn(|i| (by_motor[i] - prev[i]).abs() / dt)
            }
            _ => [0.0; 6],
        };
        self.last = Some((t.unit_time_us, by_motor));
        let deg = 360.0 / mag_cpt;
        let mut found = None;
        for i in 0..6 {
            let off_deg = (diff[i] - anchor[i]) * deg;
            self.worst_deg[i] = self.worst_deg[i].max(off_deg.abs());
            let allowed_deg = c.backlash_deg[i] + c.tolerance_deg + speed[i] * c.skew_us * deg;
            if off_deg.abs() > allowed_deg {
                let since = *self.disagree_since[i].get_or_insert(now_us);
                if found.is_none() && now_us.saturating_sub(since) >= c.persist_us {
                    found = Some(SensorFault::EncodersDisagree {
                        motor: i,
                        off_deg,
                        allowed_deg,
                    });
                }
            } else {
                self.disagree_since[i] = None;
            }
        }
        if found.is_some() {
            return found;
        }
        if !c.ranges {
            return None;
        }
        match outside_ranges(robot, measured, c.range_margin_mm, c.range_margin_deg) {
            Some(o) => {
                let since = *self.outside_since.get_or_insert(now_us);
                (now_us.saturating_sub(since) >= c.persist_us).then_some(SensorFault::OutOfRange(o))
            }
            None => {
                self.outside_since = None;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::MotorTelemetry;

    fn robot() -> Robot {
        Robot::default()
    }

    fn frame(unit_time_us: u32, motor: [i32; 6], magnetic: [i32; 6]) -> Telemetry {
        Telemetry {
            unit_time_us,
            state: crate::protocol::UnitState::Enabled,
            fault_bits: 0,
            reason: 0,
            last_seq: 0,
            flags: 0,
            motors: std::array::from_fn(|i| MotorTelemetry {
                motor_counts: motor[i],
                magnetic_counts: magnetic[i],
                ..MotorTelemetry::default()
            }),
            hall: [2048; 2],
        }
    }

    fn check() -> SensorCheck {
        SensorCheck {
            backlash_deg: [0.2; 6],
            tolerance_deg: 1.0,
            skew_us: 0.0,
            persist_us: 100_000,
            ranges: false,
            range_margin_mm: 0.5,
            range_margin_deg: 5.0,
        }
    }

    #[test]
    fn encoders_that_agree_through_the_gear_pass_and_a_slip_is_named_after_its_time() {
        let r = robot();
        let mut w = SensorWatch::default();
        w.arm(Some(check()));
        let j = Joints::default();
        // gear 16 on the spline: 2048 motor counts a turn, 16384 output
        // counts a turn: one motor turn is 1024 output counts
        for k in 0..10u32 {
            let motor = [2048 * k as i32, 0, 0, 0, 0, 0];
            let mag = [1024 * k as i32 + 3, 0, 0, 0, 0, 0];
            assert_eq!(w.observe(u64::from(k) * 10_000, &frame(k * 10_000, motor, mag), &r, &j), None);
        }
        // the magnet falls 10° behind (455 counts): not yet a fault ...
        let motor = [2048 * 10, 0, 0, 0, 0, 0];
        let mag = [1024 * 10 + 3 - 455, 0, 0, 0, 0, 0];
        assert_eq!(w.observe(100_000, &frame(100_000, motor, mag), &r, &j), None);
        assert_eq!(w.observe(150_000, &frame(150_000, motor, mag), &r, &j), None);
        // ... until it lasted 100 ms
        let f = w.observe(200_000, &frame(200_000, motor, mag), &r, &j).expect("a fault");
        assert!(matches!(f, SensorFault::EncodersDisagree { motor: 0, .. }), "{f:?}");
        let text = f.to_string();
        assert!(text.contains("proximal spline") && text.contains("-10.00°"), "{text}");
    }

    #[test]
    fn the_backlash_band_is_free_and_a_reversed_gear_is_not() {
        let mut r = robot();
        r.drives_mut()[2].sign = -1.0;
        let mut w = SensorWatch::default();
        w.arm(Some(check()));
        let j = Joints::default();
        // lead, gear 4: one motor count is 2 output counts, reversed
        let band = (0.2 / 360.0 * 16384.0) as i32; // 9 counts
        assert_eq!(w.observe(0, &frame(0, [0; 6], [0; 6]), &r, &j), None);
        let t = frame(10_000, [0, 0, 1000, 0, 0, 0], [0, 0, -2000 + band, 0, 0, 0]);
        for k in 0..30 {
            assert_eq!(w.observe(10_000 + k * 10_000, &t, &r, &j), None);
        }
        // the same counts read through the wrong sign: 2 × 2000 counts off
        r.drives_mut()[2].sign = 1.0;
        w.arm(Some(check()));
        assert_eq!(w.observe(0, &frame(0, [0; 6], [0; 6]), &r, &j), None);
        let mut last = None;
        for k in 1..=12 {
            last = w.observe(k * 10_000, &t, &r, &j);
        }
        let text = last.expect("a fault").to_string();
        assert!(text.contains("proximal lead"), "{text}");
    }

    #[test]
    fn fast_motion_widens_the_tolerance_by_the_sampling_skew() {
        let r = robot();
        let mut c = check();
        c.skew_us = 2000.0;
        let mut w = SensorWatch::default();
        w.arm(Some(c));
        let j = Joints::default();
        // spline output at 10 turns/s (a lead at 10 mm/s): 2 ms is 7.2°;
        // the magnet is read 5° behind its motor while moving
        let lag = (5.0 / 360.0 * 16384.0) as i32;
        for k in 0..50u32 {
            let out = 16384.0 * f64::from(k) * 0.1;
            let motor = [(out * 2.0) as i32, 0, 0, 0, 0, 0];
            let mag = [out as i32 - if k > 0 { lag } else { 0 }, 0, 0, 0, 0, 0];
            assert_eq!(
                w.observe(u64::from(k) * 10_000, &frame(k * 10_000, motor, mag), &r, &j),
                None,
                "{k}"
            );
        }
        // standing still, the same 5° is a fault
        let motor = [(16384.0 * 4.9 * 2.0) as i32, 0, 0, 0, 0, 0];
        let mag = [(16384.0 * 4.9) as i32 - lag, 0, 0, 0, 0, 0];
        let mut last = None;
        for k in 50..=70u32 {
            last = w.observe(u64::from(k) * 10_000, &frame(k * 10_000, motor, mag), &r, &j);
        }
        assert!(last.is_some());
    }

    #[test]
    fn joints_outside_their_ranges_are_a_fault_only_when_ranges_are_checked() {
        let r = robot();
        let mut w = SensorWatch::default();
        w.arm(Some(check()));
        let mut j = Joints {
            q_p_mm: r.joints.q_p_mm.max + 1.0,
            ..Joints::default()
        };
        let t = frame(0, [0; 6], [0; 6]);
        for k in 0..20 {
            assert_eq!(w.observe(k * 10_000, &t, &r, &j), None);
        }
        w.arm(Some(SensorCheck { ranges: true, ..check() }));
        let mut last = None;
        for k in 0..=10 {
            last = w.observe(k * 10_000, &t, &r, &j);
        }
        let text = last.expect("a fault").to_string();
        assert!(text.contains("q_p = ") && text.contains("outside its range"), "{text}");
        // within the margin: nothing
        j.q_p_mm = r.joints.q_p_mm.max + 0.4;
        w.arm(Some(SensorCheck { ranges: true, ..check() }));
        for k in 0..20 {
            assert_eq!(w.observe(k * 10_000, &t, &r, &j), None);
        }
    }
}

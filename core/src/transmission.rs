//! From joints to motors and back (spec section 4).
//!
//! ```text
//! joints ──▶ tube rotations psi, pulls D, module insertions e
//!        ──▶ gear outputs (spline, thread, lead) per module
//!        ──▶ motor angles  = sign · (G · output + zero_offset)
//!        ──▶ encoder counts, tracked across turns: the built-in encoder on
//!            the motor shaft, the magnetic encoder (AS5048B) on the gear
//!            output it drives, reading `sign · motor angle / G` (the output
//!            itself, plus the zero: it turns with the output, against the
//!            motor when the gear train reverses it; backlash aside)
//! ```
//!
//! With the magnet behind the gear, the two encoders' ratio is the gear
//! ratio: a slipping or wrong gear shows (the calibration checks it).
//!
//! Every map has its exact inverse; the only loss is the rounding to whole
//! encoder counts.
//!
//! The transmission maps the joints it is given. In the nested region
//! (`q_d < 0`) only the joints in force may be sent to motors: take them from
//! [`Robot::in_force`] (or [`crate::Forward::joints`]).

use crate::config::{ModuleTransmission, MotorDrive, Robot};
use crate::kinematics::Joints;
use std::f64::consts::TAU;

/// The six motors, in the order of every `[_; 6]` here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motor {
    ProximalSpline,
    ProximalThread,
    ProximalLead,
    DistalSpline,
    DistalThread,
    DistalLead,
}

impl Motor {
    pub const ALL: [Motor; 6] = [
        Motor::ProximalSpline,
        Motor::ProximalThread,
        Motor::ProximalLead,
        Motor::DistalSpline,
        Motor::DistalThread,
        Motor::DistalLead,
    ];
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Motor::ProximalSpline => "proximal spline",
            Motor::ProximalThread => "proximal thread",
            Motor::ProximalLead => "proximal lead",
            Motor::DistalSpline => "distal spline",
            Motor::DistalThread => "distal thread",
            Motor::DistalLead => "distal lead",
        }
    }
}

/// What each actuation module does to its tubes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModuleMotion {
    /// Absolute rotation of the segment's tubes.
    pub psi_rad: f64,
    /// Pull of the inner tube.
    pub pull_mm: f64,
    /// Axial insertion of the whole module.
    pub insertion_mm: f64,
}

/// Gear output angles `[spline, thread, lead]` of each module, in
/// [`Motor::ALL`] order.
pub type GearOutputs = [f64; 6];
/// Motor shaft angles in [`Motor::ALL`] order.
pub type MotorAngles = [f64; 6];
/// Encoder counts in [`Motor::ALL`] order.
pub type EncoderCounts = [i64; 6];

fn drive_forward(d: &MotorDrive, output_rad: f64) -> f64 {
    d.sign * (d.gear_ratio * output_rad + d.zero_offset_rad)
}

fn drive_inverse(d: &MotorDrive, motor_rad: f64) -> f64 {
    (d.sign * motor_rad - d.zero_offset_rad) / d.gear_ratio
}

fn module_outputs(m: &ModuleTransmission, motion: &ModuleMotion) -> [f64; 3] {
    [
        motion.psi_rad,
        motion.psi_rad + TAU * motion.pull_mm / m.thread_pitch_mm,
        TAU * motion.insertion_mm / m.lead_pitch_mm,
    ]
}

fn module_motion(m: &ModuleTransmission, out: &[f64]) -> ModuleMotion {
    ModuleMotion {
        psi_rad: out[0],
        pull_mm: (out[1] - out[0]) * m.thread_pitch_mm / TAU,
        insertion_mm: out[2] * m.lead_pitch_mm / TAU,
    }
}

impl Robot {
    /// The joints that may be sent to motors: as given, except that a nested
    /// distal segment takes the `d_d` and `phi_d` the constraint forces.
    #[must_use]
    pub fn in_force(&self, joints: &Joints) -> Joints {
        if !joints.is_nested() {
            return *joints;
        }
        let theta_p = self.proximal.theta_from_pull(joints.d_p_mm);
        let n = crate::kinematics::Nested::new(&self.proximal, &self.distal, theta_p, joints.q_d_mm);
        Joints {
            d_d_mm: self.distal.pull_from_theta(n.theta_d),
            phi_d_rad: 0.0,
            ..*joints
        }
    }

    /// Tube rotations, pulls and module insertions `[proximal, distal]`.
    #[must_use]
    pub fn module_motions(&self, j: &Joints) -> [ModuleMotion; 2] {
        let shortening = if self.transmission.compensate_distal_shortening {
            self.proximal.theta_from_pull(j.d_p_mm) * self.proximal.d_outer_mm()
        } else {
            0.0
        };
        [
            ModuleMotion {
                psi_rad: j.phi_p_rad,
                pull_mm: j.d_p_mm,
                insertion_mm: j.q_p_mm,
            },
            ModuleMotion {
                psi_rad: j.phi_p_rad + j.phi_d_rad,
                pull_mm: j.d_d_mm,
                insertion_mm: j.q_p_mm + j.q_d_mm - shortening,
            },
        ]
    }

    /// The inverse of [`Robot::module_motions`].
    #[must_use]
    pub fn joints_from_module_motions(&self, m: &[ModuleMotion; 2]) -> Joints {
        let q_p = m[0].insertion_mm;
        let d_p = m[0].pull_mm;
        let shortening = if self.transmission.compensate_distal_shortening {
            self.proximal.theta_from_pull(d_p) * self.proximal.d_outer_mm()
        } else {
            0.0
        };
        Joints {
            q_p_mm: q_p,
            d_p_mm: d_p,
            phi_p_rad: m[0].psi_rad,
            q_d_mm: m[1].insertion_mm + shortening - q_p,
            d_d_mm: m[1].pull_mm,
            phi_d_rad: m[1].psi_rad - m[0].psi_rad,
        }
    }

    #[must_use]
    pub fn gear_outputs(&self, j: &Joints) -> GearOutputs {
        let [mp, md] = self.module_motions(j);
        let p = module_outputs(&self.transmission.proximal, &mp);
        let d = module_outputs(&self.transmission.distal, &md);
        [p[0], p[1], p[2], d[0], d[1], d[2]]
    }

    #[must_use]
    pub fn joints_from_gear_outputs(&self, o: &GearOutputs) -> Joints {
        self.joints_from_module_motions(&[
            module_motion(&self.transmission.proximal, &o[0..3]),
            module_motion(&self.transmission.distal, &o[3..6]),
        ])
    }

    /// The six drives in [`Motor::ALL`] order.
    #[must_use]
    pub fn drives(&self) -> [&MotorDrive; 6] {
        let (p, d) = (&self.transmission.proximal, &self.transmission.distal);
        [&p.spline, &p.thread, &p.lead, &d.spline, &d.thread, &d.lead]
    }

    /// The six drives in [`Motor::ALL`] order, to change (calibration).
    pub fn drives_mut(&mut self) -> [&mut MotorDrive; 6] {
        let (p, d) = (&mut self.transmission.proximal, &mut self.transmission.distal);
        [&mut p.spline, &mut p.thread, &mut p.lead, &mut d.spline, &mut d.thread, &mut d.lead]
    }

    #[must_use]
    pub fn motor_angles_from_gear_outputs(&self, o: &GearOutputs) -> MotorAngles {
        let drives = self.drives();
        std::array::from_fn(|i| drive_forward(drives[i], o[i]))
    }

    #[must_use]
    pub fn gear_outputs_from_motor_angles(&self, m: &MotorAngles) -> GearOutputs {
        let drives = self.drives();
        std::array::from_fn(|i| drive_inverse(drives[i], m[i]))
    }

    /// Joints to motor angles (rad at each motor shaft).
    #[must_use]
    pub fn motor_angles(&self, j: &Joints) -> MotorAngles {
        self.motor_angles_from_gear_outputs(&self.gear_outputs(j))
    }

    /// Motor angles to joints: how encoder readings become the measured shape.
    #[must_use]
    pub fn joints_from_motor_angles(&self, m: &MotorAngles) -> Joints {
        self.joints_from_gear_outputs(&self.gear_outputs_from_motor_angles(m))
    }

    /// Motor angles to counts of an encoder with `counts_per_turn`, rounded to
    /// the nearest count, tracked across turns.
    #[must_use]
    pub fn counts_from_motor_angles(m: &MotorAngles, counts_per_turn: u32) -> EncoderCounts {
        let k = f64::from(counts_per_turn) / TAU;
        std::array::from_fn(|i| (m[i] * k).round() as i64)
    }

    #[must_use]
    pub fn motor_angles_from_counts(c: &EncoderCounts, counts_per_turn: u32) -> MotorAngles {
        let k = TAU / f64::from(counts_per_turn);
        std::array::from_fn(|i| c[i] as f64 * k)
    }

    /// Motor angles to the angles the magnetic encoders read (each on the
    /// gear output of its motor: `sign · motor / G`, the output plus its
    /// zero, whichever way the gear train turns it).
    #[must_use]
    pub fn magnetic_angles_from_motor_angles(&self, m: &MotorAngles) -> MotorAngles {
        let drives = self.drives();
        std::array::from_fn(|i| drives[i].sign * m[i] / drives[i].gear_ratio)
    }

    /// Joints to magnetic-encoder (AS5048B) counts.
    #[must_use]
    pub fn magnetic_counts(&self, j: &Joints) -> EncoderCounts {
        Self::counts_from_motor_angles(
            &self.magnetic_angles_from_motor_angles(&self.motor_angles(j)),
            self.transmission.magnetic_counts_per_turn,
        )
    }

    /// Magnetic-encoder counts to motor angles.
    #[must_use]
    pub fn motor_angles_from_magnetic_counts(&self, c: &EncoderCounts) -> MotorAngles {
        let drives = self.drives();
        let out = Self::motor_angles_from_counts(c, self.transmission.magnetic_counts_per_turn);
        std::array::from_fn(|i| drives[i].sign * out[i] * drives[i].gear_ratio)
    }

    /// Magnetic-encoder counts to joints.
    #[must_use]
    pub fn joints_from_magnetic_counts(&self, c: &EncoderCounts) -> Joints {
        self.joints_from_motor_angles(&self.motor_angles_from_magnetic_counts(c))
    }

    /// Joints to motor-target counts: motor-shaft angles at the magnetic
    /// encoders' resolution (16384 a motor turn), what `MotorTargets` carry.
    #[must_use]
    pub fn motor_target_counts(&self, j: &Joints) -> EncoderCounts {
        Self::counts_from_motor_angles(&self.motor_angles(j), self.transmission.magnetic_counts_per_turn)
    }

    /// The joints a unit's magnetic encoders report: [`Self::joints_from_magnetic_counts`]
    /// with a reading less than [`NESTED_DEADBAND_MM`] below the nested
    /// boundary put on it (`q_d = 0`). The model is discontinuous there (a
    /// nested distal segment is forced to the proximal's plane and
    /// curvature), and a distal segment held at the boundary reads a few
    /// micrometres either side of it from the motors' following error alone:
    /// without this the measured shape would flick between bent and forced.
    #[must_use]
    pub fn measured_joints(&self, c: &EncoderCounts) -> Joints {
        let mut j = self.joints_from_magnetic_counts(c);
        if j.q_d_mm < 0.0 && j.q_d_mm > -NESTED_DEADBAND_MM {
            j.q_d_mm = 0.0;
        }
        j
    }

    /// The largest joint error one count of quantisation can cause, per joint
    /// (mm or rad), for an encoder of `counts_per_turn` on each motor shaft,
    /// for bounding encoder round trips.
    #[must_use]
    pub fn count_resolution(&self, counts_per_turn: u32) -> [f64; 6] {
        let step = TAU / f64::from(counts_per_turn);
        let drives = self.drives();
        self.resolution_from_output_steps(std::array::from_fn(|i| step / drives[i].gear_ratio.abs()))
    }

    /// [`Self::count_resolution`] of the magnetic encoders (on the gear
    /// outputs).
    #[must_use]
    pub fn magnetic_resolution(&self) -> [f64; 6] {
        let step = TAU / f64::from(self.transmission.magnetic_counts_per_turn);
        self.resolution_from_output_steps([step; 6])
    }

    fn resolution_from_output_steps(&self, out: [f64; 6]) -> [f64; 6] {
        let (p, d) = (&self.transmission.proximal, &self.transmission.distal);
        let pull_p = (out[0] + out[1]) * p.thread_pitch_mm / TAU;
        let ins_p = out[2] * p.lead_pitch_mm / TAU;
        let pull_d = (out[3] + out[4]) * d.thread_pitch_mm / TAU;
        let ins_d = out[5] * d.lead_pitch_mm / TAU;
        let shortening = pull_p / self.proximal.pull_per_rad_mm() * self.proximal.d_outer_mm();
        [ins_p, pull_p, out[0], ins_d + ins_p + shortening, pull_d, out[0] + out[3]]
    }
}

/// How far below `q_d = 0` a measured distal translation is still taken as
/// on the boundary, mm: well under the 0.05 mm gap between the tubes, well
/// over the following error of a held axis.
pub const NESTED_DEADBAND_MM: f64 = 0.01;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reading_just_below_the_nested_boundary_is_on_it() {
        let r = Robot::default();
        let bent = Joints {
            d_d_mm: 1.5,
            phi_d_rad: 0.8,
            ..Joints::default()
        };
        let tip = r.forward(&bent).tip_in_base();
        for (q_d, on_boundary) in [(-0.004, true), (-0.009, true), (-0.03, false), (0.004, false)] {
            let j = Joints { q_d_mm: q_d, ..bent };
            let m = r.measured_joints(&r.magnetic_counts(&j));
            if on_boundary {
                assert_eq!(m.q_d_mm, 0.0);
                // the bent distal segment stays bent: no jump of the tip
                assert!((r.forward(&m).tip_in_base() - tip).norm() < 0.01, "{q_d}");
            } else {
                assert!((m.q_d_mm - q_d).abs() < 1e-3, "{q_d}: {}", m.q_d_mm);
            }
        }
        // the model's jump the deadband avoids
        let nested = Joints { q_d_mm: -0.004, ..bent };
        assert!((r.forward(&nested).tip_in_base() - tip).norm() > 1.0);
    }

    #[test]
    fn pull_turns_thread_against_spline() {
        let r = Robot::default();
        let j = Joints {
            d_p_mm: 0.5,
            ..Joints::default()
        };
        let o = r.gear_outputs(&j);
        // spline still, thread one turn per pitch (0.5 mm)
        assert_eq!(o[0], 0.0);
        assert!((o[1] - TAU).abs() < 1e-12);
        // the distal module backs off by theta_p d_o,p
        let m = r.module_motions(&j);
        assert!((m[1].insertion_mm + 0.5 / 3.25 * 1.7).abs() < 1e-12);
    }

    #[test]
    fn rotation_turns_both_gears_together() {
        let r = Robot::default();
        let j = Joints {
            phi_p_rad: 0.7,
            phi_d_rad: 0.2,
            ..Joints::default()
        };
        let o = r.gear_outputs(&j);
        assert_eq!((o[0], o[1]), (0.7, 0.7));
        assert!((o[3] - 0.9).abs() < 1e-15 && (o[4] - 0.9).abs() < 1e-15);
    }

    #[test]
    fn in_force_applies_the_nested_rule() {
        let r = Robot::default();
        let j = Joints {
            d_p_mm: 2.0,
            q_d_mm: -2.0,
            d_d_mm: 0.1,
            phi_d_rad: 1.0,
            ..Joints::default()
        };
        let f = r.in_force(&j);
        assert_eq!(f, r.forward(&j).joints);
        let free = Joints { q_d_mm: 0.0, ..j };
        assert_eq!(r.in_force(&free), free);
    }
}

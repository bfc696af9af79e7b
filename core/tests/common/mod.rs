//! Shared helpers of the core's integration tests.
#![allow(dead_code)]

use dissector_core::{Joints, Robot};

/// SplitMix64: a fixed, seedable generator so that the large random sweeps
/// are the same on every run (proptest covers the shrinking cases).
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn in_range(&mut self, r: dissector_core::Range) -> f64 {
        r.min + self.unit() * r.width()
    }
}

/// Uniform random joints within the robot's ranges, the nested rule applied.
pub fn random_joints(robot: &Robot, rng: &mut SplitMix) -> Joints {
    let r = &robot.joints;
    robot.in_force(&Joints {
        q_p_mm: rng.in_range(r.q_p_mm),
        d_p_mm: rng.in_range(r.d_p_mm),
        phi_p_rad: rng.in_range(r.phi_p_rad),
        q_d_mm: rng.in_range(r.q_d_mm),
        d_d_mm: rng.in_range(r.d_d_mm),
        phi_d_rad: rng.in_range(r.phi_d_rad),
    })
}

/// Every joint within its range and, when nested, the forced values.
pub fn check_in_range(robot: &Robot, j: &Joints) -> Result<(), String> {
    let v = j.to_vector();
    for (i, r) in robot.joints.as_array().iter().enumerate() {
        if !(v[i] >= r.min - 1e-12 && v[i] <= r.max + 1e-12) {
            return Err(format!(
                "{} = {} outside [{}, {}]",
                dissector_core::kinematics::joint::NAMES[i],
                v[i],
                r.min,
                r.max
            ));
        }
    }
    if j.is_nested() && robot.in_force(j) != *j {
        return Err(format!("nested rule broken: {j:?}"));
    }
    Ok(())
}

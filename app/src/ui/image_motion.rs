//! Where the stick would move the tip in the endoscope's image: the
//! compass the video panel draws over it.

use crate::control::contract::{Mode, SegmentSel, Snapshot};
use dissector_core::Robot;
use nalgebra::Vector3;

/// The unit direction (right, up) in which a stick deflection `stick`
/// would move the tip in the tip camera's image, from the commanded pose;
/// `None` when it would not move it sideways.
#[must_use]
pub fn image_motion(s: &Snapshot, robot: &Robot, stick: [f64; 2]) -> Option<[f64; 2]> {
    let j = s.device.commanded.or(s.device.measured)?;
    let d = match s.mode {
        // the loop moves the target by right * x + up * y
        Mode::Tip => [stick[0], stick[1]],
        Mode::Segment => {
            // the selected segment bent to this deflection's plane and angle
            let defl = stick[0].hypot(stick[1]).min(1.0);
            if defl < 1e-9 {
                return None;
            }
            let phi = stick[1].atan2(stick[0]);
            let mut g = j;
            match s.segment {
                SegmentSel::Proximal => {
                    g.d_p_mm = robot
                        .joints
                        .d_p_mm
                        .clamp(robot.proximal.pull_from_theta(defl * robot.proximal.theta_max_rad));
                    g.phi_p_rad = phi;
                }
                SegmentSel::Distal => {
                    g.d_d_mm = robot
                        .joints
                        .d_d_mm
                        .clamp(robot.distal.pull_from_theta(defl * robot.distal.theta_max_rad));
                    g.phi_d_rad = phi;
                }
            }
            let f0 = robot.forward(&j);
            let f1 = robot.forward(&g);
            let delta: Vector3<f64> = f0.base_from_tip.rotation.inverse() * (f1.tip_in_base() - f0.tip_in_base());
            // camera frame: x up, y right
            [delta.y, delta.x]
        }
    };
    let n = d[0].hypot(d[1]);
    (n > 1e-6).then(|| [d[0] / n, d[1] / n])
}

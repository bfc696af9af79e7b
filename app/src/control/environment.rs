//! What the tube meets (demo mode): the measured tube's clearance to the
//! vessel phantom's wall and the tip's distance to the clot, every 20 ms;
//! contact said once when it starts and once when it ends.

use crate::control::contract::Severity;
use dissector_core::phantom::{Clearance, Phantom};
use dissector_core::{Joints, Robot, Section};

/// How often the tube's clearance to the phantom is measured.
const PERIOD_US: u64 = 20_000;

pub struct Environment {
    phantom: Phantom,
    clearance: Option<Clearance>,
    clot_distance_mm: Option<f64>,
    last_us: u64,
}

fn section_name(s: Section) -> &'static str {
    match s {
        Section::Proximal => "proximal",
        Section::Distal => "distal",
        Section::Tool => "tool",
    }
}

/// The tube's closest approach to `phantom`'s wall at `joints` (the
/// backbone every millimetre, each section with its own radius).
#[must_use]
pub fn tube_clearance(phantom: &Phantom, robot: &Robot, joints: &Joints) -> Option<Clearance> {
    let (rp, rd) = (robot.proximal.diameter_mm() / 2.0, robot.distal.diameter_mm() / 2.0);
    let backbone = robot.backbone(joints, 1.0);
    phantom.clearance(&backbone, |s| match s {
        Section::Proximal => rp,
        Section::Distal => rd,
        Section::Tool => 0.2,
    })
}

impl Environment {
    #[must_use]
    pub fn new(phantom: Phantom) -> Self {
        Self {
            phantom,
            clearance: None,
            clot_distance_mm: None,
            last_us: 0,
        }
    }

    /// The tube's closest approach to the wall at the last measurement.
    #[must_use]
    pub fn clearance(&self) -> Option<Clearance> {
        self.clearance
    }

    #[must_use]
    pub fn clot_distance_mm(&self) -> Option<f64> {
        self.clot_distance_mm
    }

    /// Measures the tube at `joints` when 20 ms have passed since the last
    /// measurement; a sentence when contact starts or ends.
    pub fn observe(&mut self, now_us: u64, robot: &Robot, joints: Option<Joints>) -> Option<(Severity, String)> {
        let j = joints?;
        if now_us.saturating_sub(self.last_us) < PERIOD_US {
            return None;
        }
        self.last_us = now_us;
        self.measure(robot, &j)
    }

    fn measure(&mut self, robot: &Robot, joints: &Joints) -> Option<(Severity, String)> {
        let c = tube_clearance(&self.phantom, robot, joints);
        let tip = robot.forward(joints).tip_in_base();
        self.clot_distance_mm = self.phantom.clot.map(|_| self.phantom.clot_distance_mm(&tip));
        let was = self.clearance.is_some_and(|c| c.contact());
        let now = c.is_some_and(|c| c.contact());
        self.clearance = c;
        match c {
            Some(c) if now && !was => Some((
                Severity::Warning,
                format!(
                    "Contact: the {} tube touches the vessel wall {:.0} mm along the backbone.",
                    section_name(c.section),
                    c.arc_mm
                ),
            )),
            _ if was && !now => Some((Severity::Info, "Contact cleared.".into())),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contact_is_said_once_when_it_starts_and_once_when_it_ends() {
        let robot = Robot::default();
        let mut env = Environment::new(Phantom::default());
        let straight = Joints::default();
        assert_eq!(env.observe(20_000, &robot, Some(straight)), None);
        let c = env.clearance().expect("measured");
        assert!(c.gap_mm > 10.0 && !c.contact(), "straight on the axis: {c:?}");
        assert!(env.clot_distance_mm().is_some_and(|d| d > 10.0));
        // proximal fully bent towards -y: the main branch's wall
        let bent = Joints {
            d_p_mm: robot.joints.d_p_mm.max,
            phi_p_rad: -std::f64::consts::FRAC_PI_2,
            ..Joints::default()
        };
        assert_eq!(env.observe(30_000, &robot, Some(bent)), None, "not 20 ms yet: not measured");
        let (sev, text) = env.observe(40_000, &robot, Some(bent)).expect("contact starts");
        assert_eq!(sev, Severity::Warning);
        assert!(text.starts_with("Contact: the "), "{text}");
        assert_eq!(env.observe(60_000, &robot, Some(bent)), None, "said once");
        assert_eq!(env.observe(80_000, &robot, None), None, "nothing measured: nothing said");
        assert_eq!(
            env.observe(100_000, &robot, Some(straight)),
            Some((Severity::Info, "Contact cleared.".into()))
        );
    }
}

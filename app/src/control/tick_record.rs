//! The recording's record of one tick, from the loop's state (the
//! controller's `record` step).

use crate::control::contract::Mode;
use crate::control::modes::Teleop;
use crate::control::records::TickRecord;
use dissector_core::Robot;
use dissector_core::phantom::Clearance;
use dissector_device::supervisor::DeviceSnapshot;

/// What else a tick's record carries.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickContext {
    pub deadman: bool,
    /// Work of the previous iteration, microseconds.
    pub work_us: f64,
    pub clearance: Option<Clearance>,
    pub clot_distance_mm: Option<f64>,
    pub tour_chapter: Option<&'static str>,
}

/// The recording's record of one tick.
pub fn tick_record(now_us: u64, robot: &Robot, teleop: &Teleop, d: &DeviceSnapshot, at: &TickContext) -> TickRecord {
    let cpt = robot.transmission.magnetic_counts_per_turn;
    let motor_targets = d.commanded.map(|c| {
        let counts = Robot::counts_from_motor_angles(&robot.motor_angles(&robot.in_force(&c)), cpt);
        counts.map(|x| x as i32)
    });
    let tip = teleop.mode == Mode::Tip;
    let tracking = teleop.tip.tracking.filter(|_| tip);
    TickRecord {
        t_us: now_us,
        mode: teleop.mode.name(),
        segment: teleop.segment.name(),
        deadman: at.deadman,
        enabled: d.enabled,
        estop: d.estop,
        commanded: d.commanded,
        measured: d.measured,
        motor_targets,
        magnetic_counts: d.telemetry.as_ref().map(|t| t.motors.map(|m| m.magnetic_counts)),
        ik_status: tracking.map(|t| t.state.name()),
        tracking_lag_mm: tracking.map(|t| t.lag_mm),
        ik_us: tip.then_some(teleop.tip.solve_us),
        ik_iterations: tip.then_some(teleop.tip.iterations),
        out_of_reach: tip && teleop.tip.out_of_reach(),
        wall_clearance_mm: at.clearance.map(|c| c.gap_mm),
        clot_distance_mm: at.clot_distance_mm,
        tour_chapter: at.tour_chapter,
        work_us: at.work_us,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::contract::{TrackState, Tracking};
    use crate::control::modes::{Speeds, TipFollower};
    use dissector_core::Joints;
    use dissector_device::link::LinkState;

    fn device_at(commanded: Option<Joints>) -> DeviceSnapshot {
        DeviceSnapshot {
            link: LinkState::Connected,
            unit: None,
            unit_state: None,
            enabled: true,
            estop: false,
            faults: Vec::new(),
            commanded,
            measured: commanded,
            limited: [false; 6],
            telemetry: None,
            sensors: None,
        }
    }

    #[test]
    fn a_tick_record_names_the_mode_and_carries_ik_figures_only_in_tip_mode() {
        let robot = Robot::default();
        let speeds = Speeds {
            tip_mm_s: 6.0,
            insert_mm_s: 4.0,
        };
        let mut teleop = Teleop::new(speeds, TipFollower::new(&robot, 1000.0, [1.0; 6]));
        teleop.tip.tracking = Some(Tracking {
            state: TrackState::CatchingUp,
            lag_mm: 0.25,
        });
        teleop.tip.solve_us = 3.5;
        teleop.tip.iterations = 7;
        let j = Joints {
            q_p_mm: 2.0,
            ..Joints::default()
        };
        let seg = tick_record(
            5,
            &robot,
            &teleop,
            &device_at(Some(j)),
            &TickContext {
                deadman: true,
                work_us: 12.0,
                ..TickContext::default()
            },
        );
        assert_eq!(
            (seg.t_us, seg.mode, seg.segment, seg.deadman, seg.work_us),
            (5, "segment", "distal", true, 12.0)
        );
        assert_eq!(
            (seg.ik_status, seg.tracking_lag_mm, seg.ik_us, seg.ik_iterations, seg.out_of_reach),
            (None, None, None, None, false),
            "no IK in segment mode"
        );
        // the motor targets are the transmission's for the commanded joints:
        // 2 mm of proximal translation turns the two lead motors (the
        // distal module rides on the proximal one), no rotation or pull
        let straight = tick_record(5, &robot, &teleop, &device_at(Some(Joints::default())), &TickContext::default());
        let (a, b) = (seg.motor_targets.unwrap(), straight.motor_targets.unwrap());
        let moved: Vec<usize> = (0..6).filter(|&m| a[m] != b[m]).collect();
        assert_eq!(moved, [2, 5], "{a:?} vs {b:?}");
        let turns = 2.0 / robot.transmission.proximal.lead_pitch_mm * robot.drives()[2].gear_ratio;
        let counts = turns * f64::from(robot.transmission.magnetic_counts_per_turn);
        assert!((f64::from(a[2]) - counts).abs() <= 1.0, "{} counts for {turns} motor turns", a[2]);
        teleop.set_mode(Mode::Tip);
        let tip = tick_record(6, &robot, &teleop, &device_at(None), &TickContext::default());
        assert_eq!(tip.mode, "tip");
        assert_eq!(
            (tip.ik_status, tip.tracking_lag_mm, tip.ik_us, tip.ik_iterations),
            (Some("CatchingUp"), Some(0.25), Some(3.5), Some(7))
        );
        assert!(!tip.out_of_reach, "catching up is not out of reach");
        teleop.tip.tracking = Some(Tracking {
            state: TrackState::OutOfReach,
            lag_mm: 4.0,
        });
        let out = tick_record(7, &robot, &teleop, &device_at(None), &TickContext::default());
        assert_eq!((out.ik_status, out.out_of_reach), (Some("Unreachable"), true));
        assert_eq!(tip.motor_targets, None, "nothing commanded, no targets");
    }
}

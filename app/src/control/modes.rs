//! The second stage of a tick: an input sample becomes a joint target, by
//! the mode in force.
//!
//! - Segment mode: stick angle → bending plane φ, deflection → bending
//!   angle θ of the selected segment (through its pull), triggers translate
//!   it; the clutch holds.
//! - Tip mode: the stick moves the tip target in the camera image (up = tip
//!   x, the handle mark; right = tip y; the triggers along the tip's z), and
//!   inverse kinematics, warm-started from the measured joints with a
//!   per-tick step limit, follows it. When it does not meet the target, the
//!   same solve without the step limit says why: reachable (the tip is
//!   catching up, held back by the joints' velocity limits) or out of the
//!   workspace (out of reach: the target is clamped to the closest
//!   reachable tip).

use crate::control::contract::{InputSample, Mode, SegmentSel, TrackState, Tracking};
use dissector_core::ik::IkOptions;
use dissector_core::{IkSolver, IkStatus, IkTarget, Joints, Robot};
use nalgebra::{Point3, Vector3};
use std::time::Instant;

/// A reconfiguration goes on while the target stays within this of the one
/// it was planned for, mm.
const RECONFIGURE_KEEP_MM: f64 = 0.5;

/// A nested depth below this counts as "at the boundary" for bending.
const NESTED_SNAP_MM: f64 = 0.05;

/// The motion speeds at full stick and full trigger.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Speeds {
    /// Tip speed at full stick, mm/s.
    pub tip_mm_s: f64,
    /// Translation speed at full trigger, mm/s.
    pub insert_mm_s: f64,
}

/// The segment-mode goal: the selected segment bent and translated from
/// `from` by `inp`, over `dt_s` at `speeds` × `scale`.
#[must_use]
pub fn segment_goal(robot: &Robot, segment: SegmentSel, inp: &InputSample, from: Joints, speeds: Speeds, scale: f64, dt_s: f64) -> Joints {
    let mut j = from;
    if inp.clutch {
        return j;
    }
    // stick angle -> bending plane, deflection -> bending angle
    let defl = inp.x.hypot(inp.y).min(1.0);
    let insert = (inp.advance - inp.retract) * speeds.insert_mm_s * scale * dt_s;
    let (seg, range) = match segment {
        SegmentSel::Proximal => (&robot.proximal, robot.joints.d_p_mm),
        SegmentSel::Distal => (&robot.distal, robot.joints.d_d_mm),
    };
    let pull = range.clamp(seg.pull_from_theta(defl * seg.theta_max_rad));
    let phi = if defl > 0.05 { inp.y.atan2(inp.x) } else { f64::NAN };
    match segment {
        SegmentSel::Proximal => {
            j.d_p_mm = pull;
            if phi.is_finite() {
                j.phi_p_rad = phi;
            }
            j.q_p_mm = robot.joints.q_p_mm.clamp(j.q_p_mm + insert);
        }
        SegmentSel::Distal => {
            // A distal tube nested by no more than encoder noise is at the
            // boundary: take it as free so that it can bend. Deeper nested,
            // it bends with the proximal (nested rule) until it is advanced.
            if j.q_d_mm < 0.0 && j.q_d_mm > -NESTED_SNAP_MM {
                j.q_d_mm = 0.0;
            }
            j.d_d_mm = pull;
            if phi.is_finite() {
                j.phi_d_rad = phi;
            }
            j.q_d_mm = robot.joints.q_d_mm.clamp(j.q_d_mm + insert);
        }
    }
    j
}

/// The tip target moved by `inp` in the camera image of the tip at
/// `base`, over `dt_s` at `speeds` × `scale` (the clutch holds it).
#[must_use]
pub fn steer_tip(
    robot: &Robot,
    target: Option<Point3<f64>>,
    inp: &InputSample,
    base: &Joints,
    speeds: Speeds,
    scale: f64,
    dt_s: f64,
) -> Point3<f64> {
    let f = robot.forward(base);
    let mut target = target.unwrap_or_else(|| f.tip_in_base());
    if !inp.clutch {
        // camera image: up = tip x (the handle mark), right = tip y
        let r = f.base_from_tip.rotation;
        let up = r * Vector3::x();
        let right = r * Vector3::y();
        let fwd = r * Vector3::z();
        let v = (right * inp.x + up * inp.y) * speeds.tip_mm_s + fwd * ((inp.advance - inp.retract) * speeds.insert_mm_s);
        target += v * scale * dt_s;
    }
    target
}

/// Tip mode's inverse kinematics and its last outcome.
pub struct TipFollower {
    /// With the per-tick step limit: what the joints are asked this tick.
    ik: IkSolver,
    /// Without it: whether a target the limited solve does not meet is
    /// reachable at all (and its closest reachable tip when not).
    reach: IkSolver,
    /// The per-tick step limit of each joint (mm or rad).
    step: [f64; 6],
    /// A reconfiguration under way: the target it is for and the joints
    /// the unlimited solve found for it.
    toward: Option<(Point3<f64>, Joints)>,
    /// The tip target (clamped to the reachable tip when out of reach).
    pub target: Option<Point3<f64>>,
    pub tracking: Option<Tracking>,
    /// The last solve: wall time (a diagnostic, never a control input) and
    /// FK + Jacobian evaluations.
    pub solve_us: f64,
    pub iterations: u32,
}

impl TipFollower {
    /// For `robot` in a loop at `rate_hz`: a tick may move each joint by no
    /// more than the supervisor would let it (`max_velocity`, per second),
    /// so the IK never plans a jump it cannot make.
    #[must_use]
    pub fn new(robot: &Robot, rate_hz: f64, max_velocity: [f64; 6]) -> Self {
        let rate = rate_hz.max(1.0);
        let step: [f64; 6] = std::array::from_fn(|i| max_velocity[i] / rate * 4.0);
        let ik = IkSolver::with_options(
            robot,
            IkOptions {
                max_step: Some(step),
                ..IkOptions::from(robot.ik)
            },
        );
        Self {
            ik,
            reach: IkSolver::new(robot),
            step,
            toward: None,
            target: None,
            tracking: None,
            solve_us: 0.0,
            iterations: 0,
        }
    }

    /// IK towards `target`, warm from `base`, one tick's step at most; the
    /// target is clamped to what is reachable.
    pub fn solve(&mut self, robot: &Robot, target: Point3<f64>, base: &Joints) -> Joints {
        let began = Instant::now();
        let (joints, state, lag_mm, clamp) = self.follow(robot, target, base);
        self.solve_us = began.elapsed().as_secs_f64() * 1e6;
        self.tracking = Some(Tracking { state, lag_mm });
        self.target = Some(clamp.unwrap_or(target));
        joints
    }

    /// This tick's joints, the tracking state, the lag (see
    /// [`Tracking::lag_mm`]) and (out of reach) the clamp point.
    fn follow(&mut self, robot: &Robot, target: Point3<f64>, base: &Joints) -> (Joints, TrackState, f64, Option<Point3<f64>>) {
        // the tip of joints the solver did not give (a reconfiguration step)
        let lag = |j: &Joints| (robot.forward(j).tip_in_base() - target).norm();
        // a reconfiguration under way goes on while the target stays put
        if let Some((for_target, goal)) = self.toward {
            if (for_target - target).norm() <= RECONFIGURE_KEEP_MM {
                let (joints, arrived) = self.step_towards(robot, base, &goal);
                if arrived {
                    self.toward = None;
                }
                self.iterations = 0;
                return (joints, TrackState::CatchingUp, lag(&joints), None);
            }
            self.toward = None;
        }
        let goal = IkTarget {
            tip_in_base: target,
            z_in_base: None,
        };
        let s = self.ik.solve(&goal, Some(base));
        self.iterations = s.iterations;
        match s.status {
            IkStatus::Converged => (s.joints, TrackState::Following, s.p_err_mm, None),
            IkStatus::PositionOnly => (s.joints, TrackState::DirectionNotHeld, s.p_err_mm, None),
            IkStatus::Unreachable => {
                // Not met this tick: held back by the step limit, or out of
                // the workspace? The unlimited solve from the same joints
                // (with its restarts) decides.
                let r = self.reach.solve(&goal, Some(base));
                self.iterations += r.iterations;
                if r.status == IkStatus::Unreachable {
                    // the lag: how far outside the workspace the target is
                    return (
                        s.joints,
                        TrackState::OutOfReach,
                        r.p_err_mm,
                        Some(robot.forward(&r.joints).tip_in_base()),
                    );
                }
                if s.step_limited {
                    return (s.joints, TrackState::CatchingUp, s.p_err_mm, None);
                }
                // Reachable, but not by the local solve from here (a target
                // that jumped across the workspace): the joints move to the
                // unlimited solve's, one tick's step at a time.
                self.toward = Some((target, r.joints));
                let (joints, _) = self.step_towards(robot, base, &r.joints);
                (joints, TrackState::CatchingUp, lag(&joints), None)
            }
        }
    }

    /// One tick's step from `base` towards `goal`; whether it got there.
    fn step_towards(&self, robot: &Robot, base: &Joints, goal: &Joints) -> (Joints, bool) {
        let (from, to) = (robot.in_force(base).to_vector(), goal.to_vector());
        let d = to - from;
        let stepped = nalgebra::Vector6::from_fn(|i, _| from[i] + d[i].clamp(-self.step[i], self.step[i]));
        let arrived = (0..6).all(|i| d[i].abs() <= self.step[i]);
        (robot.in_force(&Joints::from_vector(&stepped)), arrived)
    }

    /// Whether the last solve found the target out of the workspace.
    #[must_use]
    pub fn out_of_reach(&self) -> bool {
        self.tracking.is_some_and(|t| t.state == TrackState::OutOfReach)
    }
}

/// The operator's choices and the mapping in force.
pub struct Teleop {
    pub mode: Mode,
    pub segment: SegmentSel,
    /// Live motion scale, 0.1 … 2.
    pub scale: f64,
    speeds: Speeds,
    /// Segment mode's goal, held between ticks (the stick sets a pose, it
    /// does not move a velocity).
    joint_goal: Option<Joints>,
    pub tip: TipFollower,
}

impl Teleop {
    #[must_use]
    pub fn new(speeds: Speeds, tip: TipFollower) -> Self {
        Self {
            mode: Mode::Segment,
            segment: SegmentSel::Distal,
            scale: 1.0,
            speeds,
            joint_goal: None,
            tip,
        }
    }

    /// Another mode: the goals of the old one are forgotten. Returns
    /// whether it changed.
    pub fn set_mode(&mut self, m: Mode) -> bool {
        if m == self.mode {
            return false;
        }
        self.mode = m;
        self.tip.target = None;
        self.joint_goal = None;
        true
    }

    /// The demo tour drives, in `mode` on `segment` (what the screen
    /// shows): the operator's segment goal is forgotten, and in segment
    /// mode the tip target too, so that input takes over from where the
    /// tube is, never from a goal held before the tour.
    pub fn follow_tour(&mut self, mode: Mode, segment: SegmentSel) {
        self.mode = mode;
        self.segment = segment;
        self.joint_goal = None;
        if mode == Mode::Segment {
            self.tip.target = None;
        }
    }

    /// Another segment: segment mode starts again from where the tube is.
    pub fn select(&mut self, s: SegmentSel) {
        self.segment = s;
        self.joint_goal = None;
    }

    pub fn set_scale(&mut self, s: f64) {
        self.scale = s.clamp(0.1, 2.0);
    }

    /// The joint goal for one input sample, from the measured joints `base`.
    pub fn goal(&mut self, robot: &Robot, inp: &InputSample, base: &Joints, dt_s: f64) -> Joints {
        match self.mode {
            Mode::Segment => {
                let from = self.joint_goal.unwrap_or(*base);
                let j = segment_goal(robot, self.segment, inp, from, self.speeds, self.scale, dt_s);
                self.joint_goal = Some(j);
                j
            }
            Mode::Tip => {
                let target = steer_tip(robot, self.tip.target, inp, base, self.speeds, self.scale, dt_s);
                self.tip.solve(robot, target, base)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::contract::InputSource;

    const SPEEDS: Speeds = Speeds {
        tip_mm_s: 6.0,
        insert_mm_s: 4.0,
    };

    fn stick(x: f64, y: f64) -> InputSample {
        InputSample {
            x,
            y,
            deadman: true,
            ..InputSample::idle(0, InputSource::Gamepad)
        }
    }

    #[test]
    fn segment_mode_bends_the_selected_segment_in_the_sticks_plane() {
        let robot = Robot::default();
        let j = segment_goal(
            &robot,
            SegmentSel::Proximal,
            &stick(0.0, -1.0),
            Joints::default(),
            SPEEDS,
            1.0,
            1e-3,
        );
        assert!(
            (j.phi_p_rad + std::f64::consts::FRAC_PI_2).abs() < 1e-12,
            "stick down: phi = -90 deg"
        );
        assert!(
            (j.d_p_mm - robot.joints.d_p_mm.max).abs() < 1e-6,
            "full deflection: the largest pull"
        );
        assert_eq!((j.d_d_mm, j.phi_d_rad), (0.0, 0.0), "the other segment holds");
        // half deflection, half the bending angle
        let half = segment_goal(&robot, SegmentSel::Distal, &stick(0.5, 0.0), Joints::default(), SPEEDS, 1.0, 1e-3);
        let theta = robot.distal.theta_from_pull(half.d_d_mm);
        assert!((theta - 0.5 * robot.distal.theta_max_rad).abs() < 1e-9, "{theta}");
        // the clutch holds everything
        let held = InputSample {
            clutch: true,
            advance: 1.0,
            ..stick(1.0, 0.0)
        };
        let from = Joints {
            q_p_mm: 3.0,
            ..Joints::default()
        };
        assert_eq!(segment_goal(&robot, SegmentSel::Proximal, &held, from, SPEEDS, 1.0, 1.0), from);
    }

    #[test]
    fn triggers_translate_at_the_scaled_speed_within_the_range() {
        let robot = Robot::default();
        let push = InputSample {
            advance: 1.0,
            ..stick(0.0, 0.0)
        };
        let j = segment_goal(&robot, SegmentSel::Proximal, &push, Joints::default(), SPEEDS, 0.5, 0.1);
        assert!((j.q_p_mm - 4.0 * 0.5 * 0.1).abs() < 1e-12, "{}", j.q_p_mm);
        let far = segment_goal(&robot, SegmentSel::Proximal, &push, Joints::default(), SPEEDS, 2.0, 1e3);
        assert_eq!(far.q_p_mm, robot.joints.q_p_mm.max, "clamped to the range");
        // a distal tube nested by encoder noise is taken as free, to bend
        let nested = Joints {
            q_d_mm: -0.01,
            ..Joints::default()
        };
        let j = segment_goal(&robot, SegmentSel::Distal, &stick(1.0, 0.0), nested, SPEEDS, 1.0, 1e-3);
        assert_eq!(j.q_d_mm, 0.0);
    }

    #[test]
    fn tip_mode_steers_the_target_along_the_images_axes() {
        let robot = Robot::default();
        let base = Joints {
            d_d_mm: 0.4,
            ..Joints::default()
        };
        let f = robot.forward(&base);
        let up = f.base_from_tip.rotation * Vector3::x();
        let t = steer_tip(&robot, None, &stick(0.0, 1.0), &base, SPEEDS, 1.0, 0.5);
        let d = t - f.tip_in_base();
        assert!(
            (d - up * 3.0).norm() < 1e-9,
            "stick up for 0.5 s at 6 mm/s: 3 mm along the image's up, {d}"
        );
        let held = InputSample {
            clutch: true,
            ..stick(1.0, 1.0)
        };
        assert_eq!(
            steer_tip(&robot, Some(t), &held, &base, SPEEDS, 1.0, 0.5),
            t,
            "the clutch holds the target"
        );
    }

    #[test]
    fn a_target_out_of_reach_is_clamped_to_the_reachable_tip() {
        let robot = Robot::default();
        let mut tip = TipFollower::new(&robot, 1000.0, [1e9; 6]);
        let far = Point3::new(0.0, 0.0, 500.0);
        let mut j = Joints::default();
        for _ in 0..50 {
            j = tip.solve(&robot, far, &j);
        }
        assert!(tip.out_of_reach());
        let clamped = tip.target.unwrap();
        assert!(
            (clamped - robot.forward(&j).tip_in_base()).norm() < 1e-6,
            "the target is the reachable tip"
        );
        // a reachable one is kept as given
        let near = robot.forward(&Joints {
            q_p_mm: 2.0,
            ..Joints::default()
        });
        tip.solve(&robot, near.tip_in_base(), &Joints::default());
        assert!(!tip.out_of_reach());
        assert_eq!(tip.target, Some(near.tip_in_base()));
    }

    /// The follower as the console builds it: 1 kHz, the supervisor's
    /// velocity limits.
    fn console_follower(robot: &Robot) -> TipFollower {
        TipFollower::new(
            robot,
            1000.0,
            dissector_device::supervisor::SupervisorConfig::default().max_velocity,
        )
    }

    #[test]
    fn a_target_outside_the_workspace_is_out_of_reach_from_the_first_tick_and_clamped() {
        let robot = Robot::default();
        let mut tip = console_follower(&robot);
        // beyond the tube's length ahead, and far to the side of the base
        for far in [Point3::new(0.0, 0.0, 120.0), Point3::new(60.0, 0.0, 10.0)] {
            let mut j = Joints::default();
            for tick in 0..2000 {
                j = tip.solve(&robot, far, &j);
                let t = tip.tracking.expect("a tip-mode outcome");
                assert_eq!(t.state, TrackState::OutOfReach, "tick {tick}, {far}");
                let clamp = tip.target.expect("a clamp point");
                assert!((t.lag_mm - (clamp - far).norm()).abs() < 1e-9, "the lag says how far out it is");
                assert!(t.lag_mm > 5.0, "{far}: {t:?}");
            }
            // the tube settles on the clamp point
            let clamp = tip.target.unwrap();
            assert!((robot.forward(&j).tip_in_base() - clamp).norm() < 0.05, "{far}");
        }
    }

    #[test]
    fn a_target_that_jumps_is_caught_up_with_never_out_of_reach() {
        let robot = Robot::default();
        let mut tip = console_follower(&robot);
        // poses across the workspace, each the target for two seconds: every
        // one reachable by construction (FK of joints in range)
        let poses = [
            (8.0, 1.2, 0.5, 0.0, 0.0, 0.0),
            (2.0, 0.3, -2.0, 6.0, 1.5, 1.0),
            (9.0, 2.0, 2.5, 8.0, 2.0, -2.5),
            (0.5, 0.0, 0.0, 0.0, 0.0, 0.0),
            (5.0, 1.8, -1.0, 3.0, 1.0, 2.0),
        ];
        let mut j = Joints::default();
        let (mut caught_up, mut largest_lag) = (0, 0.0f64);
        for (k, &(q_p_mm, d_p_mm, phi_p_rad, q_d_mm, d_d_mm, phi_d_rad)) in poses.iter().enumerate() {
            let goal = Joints {
                q_p_mm,
                d_p_mm,
                phi_p_rad,
                q_d_mm,
                d_d_mm,
                phi_d_rad,
            };
            let target = robot.forward(&goal).tip_in_base();
            let jump = (target - robot.forward(&j).tip_in_base()).norm();
            assert!(jump > 3.0, "pose {k}: a jump of {jump:.1} mm");
            for tick in 0..2000 {
                j = tip.solve(&robot, target, &j);
                let t = tip.tracking.expect("an outcome");
                assert_ne!(t.state, TrackState::OutOfReach, "pose {k}, tick {tick}: {t:?}");
                assert_eq!(tip.target, Some(target), "a reachable target is never clamped");
                if t.state == TrackState::CatchingUp {
                    caught_up += 1;
                    largest_lag = largest_lag.max(t.lag_mm);
                }
                if tick == 0 {
                    assert_eq!(t.state, TrackState::CatchingUp, "pose {k}: just after the jump");
                }
            }
            let t = tip.tracking.unwrap();
            assert_eq!(t.state, TrackState::Following, "pose {k}: there after two seconds: {t:?}");
        }
        assert!(caught_up > 100 && largest_lag > 3.0, "{caught_up} ticks, {largest_lag} mm");
    }

    #[test]
    fn a_new_mode_or_segment_forgets_the_old_goals() {
        let robot = Robot::default();
        let mut t = Teleop::new(SPEEDS, TipFollower::new(&robot, 1000.0, [1.0; 6]));
        let base = Joints::default();
        let bent = t.goal(&robot, &stick(1.0, 0.0), &base, 1e-3);
        assert!(bent.d_d_mm > 0.0);
        // the goal is held: the next tick starts from it, not from `base`
        let push = InputSample {
            advance: 1.0,
            ..stick(1.0, 0.0)
        };
        assert!(t.goal(&robot, &push, &base, 0.1).d_d_mm > 0.0);
        t.select(SegmentSel::Proximal);
        let j = t.goal(&robot, &stick(0.0, 0.0), &base, 1e-3);
        assert_eq!(j.d_d_mm, 0.0, "a new segment starts from the measured joints");
        assert!(!t.set_mode(Mode::Segment), "no change");
        assert!(t.set_mode(Mode::Tip));
        assert_eq!(t.tip.target, None);
        t.set_scale(9.0);
        assert_eq!(t.scale, 2.0);
    }
}

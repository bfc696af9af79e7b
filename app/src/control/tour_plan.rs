//! The demo tour's plan: what a newcomer sees the dissector do, chapter by
//! chapter. Each bending segment on its own (segment mode), then in tip
//! mode along the main vessel, into the branch that holds the clot, up to
//! the clot, back out, and the paper's spiral and circle where they fit.
//!
//! Planned once, when the phantom is known (never on the control thread's
//! tick): every chapter is sampled densely (every 0.5 mm of tip path, every
//! few percent of a joint move), solved with the inverse kinematics chained
//! from the chapter before, and the tube's backbone checked against the
//! phantom's wall with the core's clearance (`Phantom::clearance`). A
//! chapter that comes closer to the wall than [`CLEARANCE_MARGIN_MM`], or
//! asks for a tip the IK cannot meet, is made smaller (the segment bends,
//! the advance, the spiral's and the circle's radii) until it fits, or left
//! out; the plan says which in words.

use crate::control::contract::SegmentSel;
use crate::control::environment::tube_clearance;
use crate::control::tour_branch::{branch_entries, clot_branch};
use dissector_core::phantom::Phantom;
use dissector_core::{IkSolver, IkStatus, IkTarget, Joints, Robot, paths};
use nalgebra::{Point3, Vector3};
use std::f64::consts::{FRAC_PI_2, PI};

/// The least gap the plan keeps between the tube and the phantom's wall
/// (its true distance, [`Phantom::wall_distance_mm`]): half a millimetre.
pub const CLEARANCE_MARGIN_MM: f64 = 0.5;
/// The tip's peak speed along tip-mode paths.
pub const TIP_SPEED_MM_S: f64 = 4.0;
/// Peak joint speeds of joint moves (q, pull, phi per segment): about a
/// third of the supervisor's limits, so that the unit follows closely.
pub const JOINT_SPEED: [f64; 6] = [3.0, 1.0, 1.0, 3.0, 1.0, 1.0];
/// Tip path sampling for the checks, mm.
const SAMPLE_MM: f64 = 0.5;
/// How long the tip waits at the clot.
const HOLD_AT_CLOT_S: f64 = 2.5;
/// The gaps the tip may stop at short of the clot's surface, closest first
/// (the first whose pose keeps the margin from the wall).
const CLOT_GAPS_MM: [f64; 6] = [1.5, 2.0, 2.5, 3.0, 3.5, 4.5];
/// Where the way into the branch may end, short of the clot's surface, mm
/// (the furthest whose pose keeps the margin): from there tip mode goes on
/// along the branch's axis.
const ENTRY_GAPS_MM: [f64; 9] = [10.0, 8.0, 6.0, 4.5, 3.5, 3.0, 2.5, 2.0, 1.5];

/// What a chapter moves.
#[derive(Debug, Clone, PartialEq)]
pub enum Motion {
    /// Joint space, from pose to pose (each move eased, a stop at each
    /// pose): segment mode, with the segment that bends named.
    Joints(Vec<(Joints, SegmentSel)>),
    /// The tip target along a polyline, eased at its ends, at
    /// [`TIP_SPEED_MM_S`] at most: tip mode.
    Tip(Vec<Point3<f64>>),
}

/// One goal of the tour at an instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    Tip(Point3<f64>),
    Joints(Joints, SegmentSel),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Chapter {
    /// Shown on screen and recorded.
    pub name: &'static str,
    pub motion: Motion,
    /// When each pose or polyline vertex is reached, from the chapter's
    /// start, s; the last is the chapter's length.
    times_s: Vec<f64>,
    /// Arc length at each polyline vertex (tip chapters).
    arc_mm: Vec<f64>,
    /// The planned joints at its start (where the tour's approach leads).
    pub start: Joints,
    /// Its smallest planned clearance to the wall, mm (none without a phantom).
    pub min_clearance_mm: Option<f64>,
}

/// The eased fraction of a move at fraction `u` of its time: cosine, no
/// jump of speed at either end.
#[must_use]
pub fn ease(u: f64) -> f64 {
    (1.0 - (PI * u.clamp(0.0, 1.0)).cos()) / 2.0
}

/// The time of a joint move at [`JOINT_SPEED`] peak (the cosine ease's
/// peak speed is π/2 times its mean).
#[must_use]
pub fn joint_move_s(from: &Joints, to: &Joints) -> f64 {
    let d = to.to_vector() - from.to_vector();
    let t = (0..6).map(|i| d[i].abs() / JOINT_SPEED[i]).fold(0.0, f64::max);
    (t * FRAC_PI_2).max(0.4)
}

/// Joints between `a` and `b` at eased fraction `f`.
#[must_use]
pub fn blend(a: &Joints, b: &Joints, f: f64) -> Joints {
    let (x, y) = (a.to_vector(), b.to_vector());
    Joints::from_vector(&(x + (y - x) * f))
}

impl Chapter {
    fn joints(name: &'static str, poses: Vec<(Joints, SegmentSel)>) -> Self {
        let mut times_s = vec![0.0];
        for w in poses.windows(2) {
            let t = times_s.last().copied().unwrap_or(0.0) + joint_move_s(&w[0].0, &w[1].0);
            times_s.push(t);
        }
        let start = poses.first().map_or_else(Joints::default, |p| p.0);
        Self {
            name,
            motion: Motion::Joints(poses),
            times_s,
            arc_mm: Vec::new(),
            start,
            min_clearance_mm: None,
        }
    }

    /// A tip path, eased over its whole length (or a hold of `hold_s` when
    /// it is a single point). Its start pose is the planner's to set.
    fn tip(name: &'static str, points: Vec<Point3<f64>>, hold_s: f64) -> Self {
        let mut arc_mm = vec![0.0];
        for w in points.windows(2) {
            arc_mm.push(arc_mm.last().copied().unwrap_or(0.0) + (w[1] - w[0]).norm());
        }
        let length = arc_mm.last().copied().unwrap_or(0.0);
        let duration = (length * FRAC_PI_2 / TIP_SPEED_MM_S).max(hold_s).max(0.4);
        Self {
            name,
            motion: Motion::Tip(points),
            times_s: vec![0.0, duration],
            arc_mm,
            start: Joints::default(),
            min_clearance_mm: None,
        }
    }

    #[must_use]
    pub fn duration_s(&self) -> f64 {
        self.times_s.last().copied().unwrap_or(0.0)
    }

    /// The goal `t_s` into the chapter.
    #[must_use]
    pub fn goal_at(&self, t_s: f64) -> Goal {
        match &self.motion {
            Motion::Joints(poses) => {
                let k = self.times_s.partition_point(|&t| t <= t_s).clamp(1, poses.len().max(2) - 1);
                let (Some(a), Some(b)) = (poses.get(k - 1), poses.get(k)) else {
                    return Goal::Joints(self.start, SegmentSel::Proximal);
                };
                let (t0, t1) = (self.times_s[k - 1], self.times_s[k]);
                let f = ease((t_s - t0) / (t1 - t0).max(1e-9));
                // the segment that moves in this leg
                Goal::Joints(blend(&a.0, &b.0, f), b.1)
            }
            Motion::Tip(points) => {
                let length = self.arc_mm.last().copied().unwrap_or(0.0);
                let s = length * ease(t_s / self.duration_s().max(1e-9));
                Goal::Tip(point_at(points, &self.arc_mm, s))
            }
        }
    }

    /// The tip path's last point, or the last pose.
    fn end_goal(&self) -> Goal {
        self.goal_at(self.duration_s())
    }
}

/// The point at arc length `s` of a polyline.
fn point_at(points: &[Point3<f64>], arc_mm: &[f64], s: f64) -> Point3<f64> {
    let k = arc_mm.partition_point(|&a| a <= s).clamp(1, points.len().max(2) - 1);
    match (points.get(k - 1), points.get(k)) {
        (Some(a), Some(b)) => {
            let f = ((s - arc_mm[k - 1]) / (arc_mm[k] - arc_mm[k - 1]).max(1e-12)).clamp(0.0, 1.0);
            a + (b - a) * f
        }
        _ => points.first().copied().unwrap_or_else(Point3::origin),
    }
}

/// The whole tour.
#[derive(Debug, Clone, PartialEq)]
pub struct TourPlan {
    pub chapters: Vec<Chapter>,
    /// What the planner made smaller or left out, in words.
    pub notes: Vec<String>,
}

impl TourPlan {
    /// The smallest planned clearance of all chapters, mm.
    #[must_use]
    pub fn min_clearance_mm(&self) -> Option<f64> {
        self.chapters.iter().filter_map(|c| c.min_clearance_mm).reduce(f64::min)
    }

    #[must_use]
    pub fn duration_s(&self) -> f64 {
        self.chapters.iter().map(Chapter::duration_s).sum()
    }
}

/// The IK the check follows tip paths with: warm from the sample before and
/// bounded, per joint, by what the supervisor's velocity limits allow over
/// the time the tip takes from one sample to the next at
/// [`TIP_SPEED_MM_S`]. Bounded, it never restarts elsewhere in the joint
/// space: a path it follows is one the console's tip mode follows without
/// a jump of the joints (an unbounded solve would accept a path that only a
/// reconfiguration across the workspace reaches).
fn following_solver(robot: &Robot) -> IkSolver {
    let per_sample_s = SAMPLE_MM / TIP_SPEED_MM_S;
    let v = dissector_device::supervisor::SupervisorConfig::default().max_velocity;
    IkSolver::with_options(
        robot,
        dissector_core::ik::IkOptions {
            max_step: Some(v.map(|x| x * per_sample_s)),
            ..dissector_core::ik::IkOptions::from(robot.ik)
        },
    )
}

/// Checks a chapter against the wall and the IK, chained from `from`:
/// its smallest clearance and the joints at its end, or why it fails.
struct Checker<'a> {
    robot: &'a Robot,
    phantom: Option<&'a Phantom>,
    ik: IkSolver,
}

impl Checker<'_> {
    fn clearance(&self, j: &Joints) -> Option<f64> {
        self.phantom.and_then(|p| tube_clearance(p, self.robot, j)).map(|c| c.gap_mm)
    }

    /// `Ok((min clearance, end joints))`, or `Err(why)`.
    fn check(&self, chapter: &Chapter, from: &Joints) -> Result<(Option<f64>, Joints), String> {
        let mut min: Option<f64> = None;
        let mut keep = |c: Option<f64>| -> Result<(), String> {
            if let Some(c) = c {
                min = Some(min.map_or(c, |m: f64| m.min(c)));
                if c < CLEARANCE_MARGIN_MM {
                    return Err(format!("the tube would come within {c:.2} mm of the wall"));
                }
            }
            Ok(())
        };
        let mut j = *from;
        match &chapter.motion {
            Motion::Joints(poses) => {
                for w in poses.windows(2) {
                    for k in 0..=40 {
                        j = blend(&w[0].0, &w[1].0, f64::from(k) / 40.0);
                        keep(self.clearance(&j))?;
                    }
                }
            }
            Motion::Tip(points) => {
                let length = chapter.arc_mm.last().copied().unwrap_or(0.0);
                let n = (length / SAMPLE_MM).ceil().max(1.0) as usize;
                for k in 0..=n {
                    let p = point_at(points, &chapter.arc_mm, length * k as f64 / n as f64);
                    let s = self.ik.solve(
                        &IkTarget {
                            tip_in_base: p,
                            z_in_base: None,
                        },
                        Some(&j),
                    );
                    if s.status != IkStatus::Converged {
                        return Err(format!(
                            "the tip cannot reach ({:.1}, {:.1}, {:.1}) mm from the pose before",
                            p.x, p.y, p.z
                        ));
                    }
                    j = s.joints;
                    keep(self.clearance(&j))?;
                }
            }
        }
        Ok((min, j))
    }
}

/// The joints of segment mode's chapter at bend fraction `a` of each
/// segment's largest bend.
fn segment_poses(robot: &Robot, a: f64) -> Vec<(Joints, SegmentSel)> {
    use SegmentSel::{Distal, Proximal};
    let straight = Joints::default();
    let dp = robot
        .joints
        .d_p_mm
        .clamp(robot.proximal.pull_from_theta(a * robot.proximal.theta_max_rad));
    let dd = robot
        .joints
        .d_d_mm
        .clamp(robot.distal.pull_from_theta(a * robot.distal.theta_max_rad));
    // each segment is translated too (segment mode's triggers): every
    // motor moves in the first chapter
    let qp = robot.joints.q_p_mm.clamp(4.0);
    let qd = robot.joints.q_d_mm.clamp(5.0);
    let p = |d_p_mm, phi_p_rad| Joints {
        q_p_mm: qp,
        d_p_mm,
        phi_p_rad,
        ..straight
    };
    let d = |d_d_mm, phi_d_rad| Joints {
        q_d_mm: qd,
        d_d_mm,
        phi_d_rad,
        ..straight
    };
    vec![
        (straight, Proximal),
        (p(0.0, 0.0), Proximal),
        (p(dp, 0.0), Proximal),
        (p(dp, FRAC_PI_2), Proximal),
        (p(dp, PI), Proximal),
        (p(0.0, PI), Proximal),
        (straight, Proximal),
        (d(0.0, 0.0), Distal),
        (d(dd, 0.0), Distal),
        (d(dd, FRAC_PI_2), Distal),
        (d(dd, -FRAC_PI_2), Distal),
        (d(0.0, -FRAC_PI_2), Distal),
        (straight, Distal),
    ]
}

impl TourPlan {
    /// The plan of a console whose tour starts after `after_idle_us` (none:
    /// it never starts, nothing is planned).
    #[must_use]
    pub fn for_tour(after_idle_us: Option<u64>, robot: &Robot, phantom: Option<&Phantom>) -> std::sync::Arc<Self> {
        std::sync::Arc::new(if after_idle_us.is_some() {
            Self::new(robot, phantom)
        } else {
            Self {
                chapters: Vec::new(),
                notes: Vec::new(),
            }
        })
    }

    /// Plans the tour for `robot` in `phantom` (without one, no wall and no
    /// clot: segment mode, the advance, the spiral and the circle).
    #[must_use]
    pub fn new(robot: &Robot, phantom: Option<&Phantom>) -> Self {
        let checker = Checker {
            robot,
            phantom,
            ik: following_solver(robot),
        };
        let mut plan = TourPlan {
            chapters: Vec::new(),
            notes: Vec::new(),
        };
        let straight = Joints::default();
        let home = robot.forward(&straight).tip_in_base();
        let mut at = straight;
        // Tries each candidate in turn: the first that passes is kept.
        let add = |plan: &mut TourPlan, at: &mut Joints, title: &str, candidates: Vec<(Chapter, Option<String>)>| {
            let mut why = String::new();
            for (index, (mut c, smaller)) in candidates.into_iter().enumerate() {
                c.start = *at;
                match checker.check(&c, at) {
                    Ok((min, end)) => {
                        c.min_clearance_mm = min;
                        if let Some(s) = smaller {
                            plan.notes
                                .push(format!("{title}: {s}, to keep {CLEARANCE_MARGIN_MM} mm from the wall."));
                        }
                        *at = end;
                        plan.chapters.push(c);
                        return Some(index);
                    }
                    Err(e) => why = e,
                }
            }
            plan.notes.push(format!("{title}: left out ({why})."));
            None
        };

        // 1. Segment mode: each segment bends, its bending plane turns.
        let scales = [1.0, 0.8, 0.6, 0.5, 0.4, 0.35, 0.3, 0.25, 0.2];
        let segment = scales
            .iter()
            .map(|&a| {
                let note = (a < 1.0).then(|| format!("each segment bent to {:.0} % of its largest bend", a * 100.0));
                (Chapter::joints("Segment mode: each segment bends", segment_poses(robot, a)), note)
            })
            .collect();
        add(&mut plan, &mut at, "Segment mode", segment);

        // 2. Tip mode along the main vessel: the tube advances and comes back.
        let advance = [8.0, 6.0, 4.0, 2.0]
            .iter()
            .map(|&mm| {
                let ahead = home + Vector3::z() * mm;
                let note = (mm < 8.0).then(|| format!("an advance of {mm} mm"));
                (Chapter::tip("Tip mode: along the main vessel", vec![home, ahead, home], 0.0), note)
            })
            .collect();
        add(&mut plan, &mut at, "Along the main vessel", advance);

        // 3. Into the branch that holds the clot (joint moves: the proximal
        //    aimed, the distal advanced), up to the clot along the branch's
        //    axis in tip mode, a wait there, back, and out again.
        // the way in ends as far from the clot as a pose clear of the wall allows
        let ways: Vec<(f64, Vec<Joints>)> = phantom.map_or_else(Vec::new, |p| {
            ENTRY_GAPS_MM
                .iter()
                .filter_map(|&gap| clot_branch(p, gap).map(|(k, goal)| (gap, k, goal)))
                .flat_map(|(gap, k, goal)| {
                    branch_entries(robot, p, k, goal, CLEARANCE_MARGIN_MM)
                        .into_iter()
                        .map(move |w| (gap, w))
                })
                .collect()
        });
        if let Some(p) = phantom.filter(|_| !ways.is_empty()) {
            let entries = ways
                .iter()
                .map(|(_, w)| {
                    let poses = w.iter().map(|j| (*j, SegmentSel::Distal)).collect();
                    (Chapter::joints("Into the branch", poses), None)
                })
                .collect();
            if let Some(used) = add(&mut plan, &mut at, "Into the branch", entries) {
                let entry_gap = ways[used].0;
                let way_in = match plan.chapters.last().map(|c| &c.motion) {
                    Some(Motion::Joints(poses)) => poses.clone(),
                    _ => Vec::new(),
                };
                let entry_tip = robot.forward(&at).tip_in_base();
                let to_clot: Vec<_> = CLOT_GAPS_MM
                    .iter()
                    .filter(|&&gap| gap < entry_gap)
                    .filter_map(|&gap| clot_branch(p, gap))
                    .map(|(_, close)| (Chapter::tip("Tip mode: to the clot", vec![entry_tip, close], 0.0), None))
                    .collect();
                // closer in tip mode when a pose nearer the clot keeps the margin
                let closer = !to_clot.is_empty() && add(&mut plan, &mut at, "To the clot", to_clot).is_some();
                let close = robot.forward(&at).tip_in_base();
                let hold = Chapter::tip("At the clot", vec![close], HOLD_AT_CLOT_S);
                add(&mut plan, &mut at, "At the clot", vec![(hold, None)]);
                if closer {
                    let back = Chapter::tip("Tip mode: back from the clot", vec![close, entry_tip], 0.0);
                    add(&mut plan, &mut at, "Back from the clot", vec![(back, None)]);
                }
                // out the way it came, from where the tip is now
                let mut out: Vec<(Joints, SegmentSel)> = way_in.into_iter().rev().collect();
                if let Some(first) = out.first_mut() {
                    first.0 = at;
                }
                add(
                    &mut plan,
                    &mut at,
                    "Out of the branch",
                    vec![(Chapter::joints("Out of the branch", out), None)],
                );
            }
        } else if let Some(p) = phantom {
            let why = if clot_branch(p, CLOT_GAPS_MM[0]).is_some() {
                "no pose near the clot keeps the tube clear of the wall"
            } else {
                "the phantom has no clot in a branch"
            };
            plan.notes.push(format!("Into the branch: left out ({why})."));
        }

        // 4. The paper's spiral, then its circle, scaled to fit.
        let from = plan.chapters.last().map_or(Goal::Tip(home), Chapter::end_goal);
        let from_tip = match from {
            Goal::Tip(p) => p,
            Goal::Joints(j, _) => robot.forward(&j).tip_in_base(),
        };
        // scaled radii, and raised along the vessel (the tube advanced) where
        // the smaller radii need it to be reachable
        // and, where the tube cannot turn a turn and a half without a jump
        // (each rotation has ±180°), its first turn and a quarter, or turn
        let mut spirals = Vec::new();
        for (turns, n) in [(1.5, 120), (1.25, 100), (1.0, 80)] {
            for s in [1.0, 0.9, 0.8, 0.7, 0.6, 0.5] {
                for dz in [0.0, 2.0, 4.0, 6.0, 8.0] {
                    let mut pts = vec![from_tip];
                    pts.extend(paths::spiral_points(120, s).into_iter().take(n).map(|p| p + Vector3::z() * dz));
                    let note = (turns < 1.5 || s < 1.0 || dz > 0.0).then(|| {
                        format!(
                            "{turns} turn(s) of the spiral (the paper's: 1.5) at {:.0} % of its radii ({:.1} to {:.1} mm), {dz} mm further along the vessel",
                            s * 100.0,
                            6.0 * s,
                            16.0 * s
                        )
                    });
                    spirals.push((Chapter::tip("The paper's spiral", pts, 0.0), note));
                }
            }
        }
        if add(&mut plan, &mut at, "The paper's spiral", spirals).is_some() {
            // the rotations back to their middle before the circle's turn
            let unwind = Chapter::joints(
                "Back to straight",
                vec![(at, SegmentSel::Proximal), (straight, SegmentSel::Proximal)],
            );
            add(&mut plan, &mut at, "Back to straight", vec![(unwind, None)]);
        }
        let last = match plan.chapters.last().map(Chapter::end_goal) {
            Some(Goal::Tip(p)) => p,
            Some(Goal::Joints(j, _)) => robot.forward(&j).tip_in_base(),
            None => home,
        };
        let mut circles = Vec::new();
        for r in [12.0, 11.0, 10.0, 9.0, 8.0, 7.0] {
            for dz in [0.0, 3.0, 6.0] {
                let ring: Vec<Point3<f64>> = paths::circle_points(200, r).into_iter().map(|p| p + Vector3::z() * dz).collect();
                let mut pts = vec![last];
                pts.extend(ring.iter().copied());
                pts.extend(ring.first().copied());
                pts.push(home);
                let note = (r < 12.0 || dz > 0.0)
                    .then(|| format!("the circle of {r} mm radius (the paper's: 12 mm), {dz} mm further along the vessel"));
                circles.push((Chapter::tip("The paper's circle", pts, 0.0), note));
            }
        }
        add(&mut plan, &mut at, "The paper's circle", circles);

        // back to the straight pose for the next round, in joint space
        let end = at;
        if plan.chapters.is_empty() || (end.to_vector() - straight.to_vector()).amax() > 1e-3 {
            let mut c = Chapter::joints(
                "Back to straight",
                vec![(end, SegmentSel::Proximal), (straight, SegmentSel::Proximal)],
            );
            c.start = end;
            c.min_clearance_mm = checker.check(&c, &end).ok().and_then(|(m, _)| m);
            plan.chapters.push(c);
        }
        plan
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_phantom_gets_every_chapter_clear_of_the_wall() {
        let robot = Robot::default();
        let phantom = Phantom::default();
        let plan = TourPlan::new(&robot, Some(&phantom));
        let names: Vec<&str> = plan.chapters.iter().map(|c| c.name).collect();
        for n in [
            "Segment mode: each segment bends",
            "Tip mode: along the main vessel",
            "The paper's spiral",
            "The paper's circle",
        ] {
            assert!(names.contains(&n), "{n} missing: {names:?}, notes {:?}", plan.notes);
        }
        // into the branch, up to the clot in tip mode, and out again
        for n in [
            "Into the branch",
            "Tip mode: to the clot",
            "At the clot",
            "Tip mode: back from the clot",
            "Out of the branch",
        ] {
            assert!(names.contains(&n), "{n} missing: {names:?}, notes {:?}", plan.notes);
        }
        // the distance to the clot shrinks on the way to it, to a few mm
        let to_clot = plan.chapters.iter().find(|c| c.name == "Tip mode: to the clot").expect("checked");
        let distance = |t: f64| match to_clot.goal_at(t) {
            Goal::Tip(p) => phantom.clot_distance_mm(&p),
            Goal::Joints(..) => f64::NAN,
        };
        let (first, last) = (distance(0.0), distance(to_clot.duration_s()));
        assert!(first > last + 3.0 && last < 5.0, "from {first} to {last} mm");
        let mut before = first;
        for k in 1..=50 {
            let d = distance(to_clot.duration_s() * f64::from(k) / 50.0);
            assert!(d <= before + 1e-9, "the distance grows: {before} -> {d}");
            before = d;
        }
        let min = plan.min_clearance_mm().expect("measured");
        assert!(min >= CLEARANCE_MARGIN_MM, "{min}");
        println!(
            "chapters {names:?}\nnotes {:?}\nmin clearance {min:.2} mm, {:.1} s a round",
            plan.notes,
            plan.duration_s()
        );
    }

    #[test]
    fn chapters_join_without_a_jump_of_the_goal() {
        let robot = Robot::default();
        let plan = TourPlan::new(&robot, Some(&Phantom::default()));
        let tip = |g: Goal| match g {
            Goal::Tip(p) => p,
            Goal::Joints(j, _) => robot.forward(&j).tip_in_base(),
        };
        for w in plan.chapters.windows(2) {
            let (a, b) = (tip(w[0].end_goal()), tip(w[1].goal_at(0.0)));
            assert!((a - b).norm() < 0.05, "{} ends at {a}, {} starts at {b}", w[0].name, w[1].name);
        }
        // and within a chapter the goal moves at most at the tip speed
        for c in &plan.chapters {
            if let Motion::Tip(_) = c.motion {
                let mut last = tip(c.goal_at(0.0));
                let mut t = 0.0;
                while t < c.duration_s() {
                    t += 0.001;
                    let p = tip(c.goal_at(t));
                    assert!((p - last).norm() <= TIP_SPEED_MM_S * 0.001 * 1.01, "{} at {t} s", c.name);
                    last = p;
                }
            }
        }
    }
}

//! The tour's way into the branch that holds the clot: the point short of
//! the clot where the way in ends, the poses there that keep the margin
//! from the wall, and a way to each from the straight pose.

use crate::control::environment::tube_clearance;
use crate::control::joint_paths;
use dissector_core::phantom::Phantom;
use dissector_core::{IkSolver, IkStatus, IkTarget, Joints, Robot};
use nalgebra::Point3;

/// The vessel that holds the clot (not the first, the main one), and the
/// point on its axis `gap_mm` short of the clot's surface.
pub fn clot_branch(phantom: &Phantom, gap_mm: f64) -> Option<(usize, Point3<f64>)> {
    let clot = phantom.clot?;
    let k = (1..phantom.vessels.len()).min_by(|&a, &b| {
        phantom.vessels[a]
            .axis_distance_mm(&clot.center_in_base)
            .total_cmp(&phantom.vessels[b].axis_distance_mm(&clot.center_in_base))
    })?;
    let v = &phantom.vessels[k];
    let u = v.direction();
    // walk along the axis to where the gap to the clot's surface is the one wanted
    let length = (v.to_in_base - v.from_in_base).norm();
    let mut best = None;
    let mut s = 0.0;
    while s <= length {
        let p = v.from_in_base + u * s;
        if phantom.clot_distance_mm(&p) <= gap_mm {
            break;
        }
        best = Some(p);
        s += 0.1;
    }
    best.map(|p| (k, p))
}

/// Ways from the straight pose into branch `k` up to `goal`, best first:
/// joint moves through poses that keep `margin_mm` from the wall. The pose at
/// the goal is the one of several IK solutions (from a grid of seeds bent
/// towards the branch) that keeps the tube furthest from the wall; the way
/// there is searched for in the plane of that pose (its rotations held, the
/// distal tube not nested: [`joint_paths`]), as a surgeon would find it: a
/// straight blend of the joints would sweep the tip across the wall above
/// the branch's opening. The plan's check then follows it.
pub fn branch_entries(robot: &Robot, phantom: &Phantom, k: usize, goal: Point3<f64>, margin_mm: f64) -> Vec<Vec<Joints>> {
    let u = phantom.vessels[k].direction();
    let ik = IkSolver::new(robot);
    let azimuth = u.y.atan2(u.x);
    let target = IkTarget {
        tip_in_base: goal,
        z_in_base: None,
    };
    let frac = |r: dissector_core::config::Range, f: f64| r.min + (r.max - r.min) * f;
    let mut poses: Vec<(f64, Joints)> = Vec::new();
    for q_p in [0.0, 0.2, 0.4, 0.6] {
        for d_p in [0.3, 0.45, 0.6] {
            for q_d in [0.35, 0.45, 0.55] {
                for d_d in [0.5, 0.7, 0.9] {
                    let seed = Joints {
                        q_p_mm: frac(robot.joints.q_p_mm, q_p),
                        d_p_mm: frac(robot.joints.d_p_mm, d_p),
                        phi_p_rad: azimuth,
                        q_d_mm: frac(robot.joints.q_d_mm, q_d),
                        d_d_mm: frac(robot.joints.d_d_mm, d_d),
                        phi_d_rad: 0.0,
                    };
                    let s = ik.solve(&target, Some(&seed));
                    if s.status == IkStatus::Converged
                        && s.joints.q_d_mm >= 0.0
                        && let Some(c) = tube_clearance(phantom, robot, &s.joints)
                        && c.gap_mm >= margin_mm + 0.1
                        && poses.iter().all(|(_, p)| (p.to_vector() - s.joints.to_vector()).amax() > 0.05)
                    {
                        poses.push((c.gap_mm, s.joints));
                    }
                }
            }
        }
    }
    poses.sort_by(|a, b| b.0.total_cmp(&a.0));
    poses
        .iter()
        .take(3)
        .filter_map(|(_, at_goal)| way_in(robot, phantom, at_goal, margin_mm))
        .collect()
}

/// A way from the straight pose to `at_goal` whose every pose keeps the
/// margin (and 0.1 mm more, for the poses between the checked ones), in
/// `at_goal`'s bending planes: the straight tube turned to them first.
fn way_in(robot: &Robot, phantom: &Phantom, at_goal: &Joints, margin_mm: f64) -> Option<Vec<Joints>> {
    let r = &robot.joints;
    let span = |x: dissector_core::config::Range| (x.max - x.min).max(1e-9);
    let q_d_max = r.q_d_mm.max.max(1e-9);
    let pose = |x: &joint_paths::Point<4>| Joints {
        q_p_mm: r.q_p_mm.min + span(r.q_p_mm) * x[0],
        d_p_mm: r.d_p_mm.min + span(r.d_p_mm) * x[1],
        phi_p_rad: at_goal.phi_p_rad,
        q_d_mm: q_d_max * x[2],
        d_d_mm: r.d_d_mm.min + span(r.d_d_mm) * x[3],
        phi_d_rad: at_goal.phi_d_rad,
    };
    let point = |j: &Joints| -> joint_paths::Point<4> {
        [
            (j.q_p_mm - r.q_p_mm.min) / span(r.q_p_mm),
            (j.d_p_mm - r.d_p_mm.min) / span(r.d_p_mm),
            j.q_d_mm / q_d_max,
            (j.d_d_mm - r.d_d_mm.min) / span(r.d_d_mm),
        ]
    };
    let free = |x: &joint_paths::Point<4>| tube_clearance(phantom, robot, &pose(x)).is_some_and(|c| c.gap_mm >= margin_mm + 0.1);
    let search = joint_paths::Search {
        free: &free,
        step: 0.05,
        resolution: 0.01,
        max_samples: 2000,
        shortcuts: 80,
        seed: 0x7075_7200,
    };
    let straight = Joints::default();
    let turned = Joints {
        phi_p_rad: at_goal.phi_p_rad,
        phi_d_rad: at_goal.phi_d_rad,
        ..straight
    };
    let way = search.connect(&point(&turned), &point(at_goal))?;
    let mut poses = vec![straight];
    poses.extend(way.iter().map(pose));
    // the search's last corner is the goal pose itself, exactly
    if let Some(last) = poses.last_mut() {
        *last = *at_goal;
    }
    Some(poses)
}

//! The demo tour's plan played as the console plays it, and planned for a
//! phantom narrower than the demo's.

use crate::control::environment::tube_clearance;
use crate::control::tour_plan::{CLEARANCE_MARGIN_MM, Goal, TourPlan};
use dissector_core::phantom::Phantom;
use dissector_core::{Joints, Robot};

#[test]
fn the_console_s_tip_follower_plays_the_tour_never_out_of_reach_and_clear_of_the_wall() {
    use crate::control::contract::TrackState;
    use crate::control::modes::TipFollower;
    let robot = Robot::default();
    let phantom = Phantom::default();
    let plan = TourPlan::new(&robot, Some(&phantom));
    // 1 kHz, the supervisor's velocity limits, the tube where it is asked
    let v = dissector_device::supervisor::SupervisorConfig::default().max_velocity;
    let mut tip = TipFollower::new(&robot, 1000.0, v);
    let mut j = Joints::default();
    let (mut ticks, mut catching_up, mut largest_lag, mut least_gap) = (0, 0, 0.0f64, f64::INFINITY);
    for c in &plan.chapters {
        for k in 0..(c.duration_s() * 1000.0) as usize {
            match c.goal_at(k as f64 * 1e-3) {
                Goal::Tip(p) => {
                    j = tip.solve(&robot, p, &j);
                    let t = tip.tracking.expect("an outcome");
                    assert_ne!(t.state, TrackState::OutOfReach, "{} at {k} ms", c.name);
                    if t.state == TrackState::CatchingUp {
                        catching_up += 1;
                    }
                    largest_lag = largest_lag.max(t.lag_mm);
                }
                Goal::Joints(g, _) => j = g,
            }
            ticks += 1;
            if k % 20 == 0 {
                least_gap = least_gap.min(tube_clearance(&phantom, &robot, &j).expect("measured").gap_mm);
            }
        }
    }
    println!("{ticks} ticks: {catching_up} catching up, largest lag {largest_lag:.3} mm, least gap {least_gap:.2} mm");
    assert!(least_gap >= CLEARANCE_MARGIN_MM, "{least_gap}");
    assert!(largest_lag < 0.1, "the planned paths are followed closely: {largest_lag} mm");
}

#[test]
fn a_wall_too_close_makes_a_chapter_smaller_or_leaves_it_out() {
    let robot = Robot::default();
    // a main vessel of 20 mm: the larger bends and the paper's radii touch it
    let narrow = Phantom::from_toml_str(
        "version = 1\n[[vessel]]\nname = \"narrow\"\nfrom_mm = [0.0, 0.0, -30.0]\nto_mm = [0.0, 0.0, 95.0]\ndiameter_mm = 20.0\n",
    )
    .expect("a phantom");
    let plan = TourPlan::new(&robot, Some(&narrow));
    println!("{:?}", plan.notes);
    assert!(
        plan.min_clearance_mm().is_some_and(|m| m >= CLEARANCE_MARGIN_MM),
        "{:?}",
        plan.notes
    );
    assert!(
        plan.notes.iter().any(|n| n.starts_with("Segment mode: each segment bent to")),
        "{:?}",
        plan.notes
    );
    assert!(plan.notes.iter().any(|n| n.contains("no clot")), "{:?}", plan.notes);
}

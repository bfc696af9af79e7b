//! IK on 10 000 random reachable targets (position + direction, made by FK of
//! random in-range joints), each solved from one fixed seed.

use crate::common::{SplitMix, check_in_range, random_joints};
use dissector_core::{IkSolver, IkStatus, IkTarget, Joints, Robot};

#[test]
fn ten_thousand_random_targets() {
    let robot = Robot::default();
    let ik = IkSolver::new(&robot);
    let seed = Joints {
        q_p_mm: 5.0,
        d_p_mm: 1.4,
        phi_p_rad: 0.0,
        q_d_mm: 2.0,
        d_d_mm: 1.1,
        phi_d_rad: 0.0,
    };
    let mut rng = SplitMix(20261212);
    let n = 10_000;
    let mut ok = 0;
    let mut statuses = [0usize; 3];
    let mut worst_p: f64 = 0.0;
    let mut iters = Vec::with_capacity(n);
    let mut failures = Vec::new();
    for _ in 0..n {
        let j = random_joints(&robot, &mut rng);
        let f = robot.forward(&j);
        let t = IkTarget::from_forward(&f, true);
        let s = ik.solve(&t, Some(&seed));
        check_in_range(&robot, &s.joints).unwrap();
        assert!(s.p_err_mm.is_finite() && s.z_err.unwrap().is_finite());
        statuses[s.status as usize] += 1;
        iters.push(s.iterations);
        worst_p = worst_p.max(s.p_err_mm);
        if s.p_err_mm < 1e-3 && s.z_err.unwrap() < 1e-4 {
            ok += 1;
        } else if failures.len() < 10 {
            failures.push((j, s));
        }
    }
    iters.sort_unstable();
    let share = ok as f64 / n as f64;
    println!(
        "reached {ok}/{n} ({:.3} %); converged {}, position_only {}, unreachable {}; iterations median {} p99 {} max {}",
        100.0 * share,
        statuses[IkStatus::Converged as usize],
        statuses[IkStatus::PositionOnly as usize],
        statuses[IkStatus::Unreachable as usize],
        iters[n / 2],
        iters[n * 99 / 100],
        iters[n - 1]
    );
    for (j, s) in &failures {
        println!("  missed {j:?}\n     -> {s:?}");
    }
    assert!(share >= 0.999, "only {:.3} % reached", 100.0 * share);
}

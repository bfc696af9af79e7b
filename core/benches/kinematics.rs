//! Speed of the kinematics core: FK, Jacobian, IK cold start, IK warm start
//! along paths.
//!
//! `cargo bench -p dissector-core --bench kinematics` runs the criterion
//! groups, then prints per-solve percentiles (criterion reports batch
//! statistics; a control loop cares about the tail of single solves).

// The tests' seeded generator and joint sampler.
#[path = "../tests/common/mod.rs"]
mod common;

use criterion::Criterion;
use dissector_core::paths::circle;
use dissector_core::{IkSolver, IkTarget, Joints, Robot};
use std::hint::black_box;
use std::time::Instant;

/// A pose path as a control loop sees it: 2 000 ticks of a smooth joint
/// trajectory (tip speed of a few mm/s at 1 kHz), position and direction.
fn tick_path(robot: &Robot) -> Vec<IkTarget> {
    (0..2000)
        .map(|k| {
            let t = k as f64 / 2000.0 * std::f64::consts::TAU;
            let j = robot.in_force(&Joints {
                q_p_mm: 5.0 + 2.0 * t.sin(),
                d_p_mm: 1.4 + 0.6 * (2.0 * t).sin(),
                phi_p_rad: 0.8 * t.sin(),
                q_d_mm: 3.0 + 1.5 * t.cos(),
                d_d_mm: 1.2 + 0.5 * t.cos(),
                phi_d_rad: 0.6 * (3.0 * t).sin(),
            });
            let f = robot.forward(&j);
            IkTarget::from_forward(&f, true)
        })
        .collect()
}

/// Random reachable poses (FK of random in-range joints), fixed generator.
fn random_targets(robot: &Robot, n: usize) -> Vec<IkTarget> {
    let mut rng = common::SplitMix(0x5EED);
    (0..n)
        .map(|_| IkTarget::from_forward(&robot.forward(&common::random_joints(robot, &mut rng)), true))
        .collect()
}

fn criterion_groups(c: &mut Criterion, robot: &Robot) {
    let ik = IkSolver::new(robot);
    let j = Joints {
        q_p_mm: 4.0,
        d_p_mm: 1.5,
        phi_p_rad: 0.4,
        q_d_mm: 3.0,
        d_d_mm: 1.2,
        phi_d_rad: -1.0,
    };
    c.bench_function("fk", |b| b.iter(|| robot.forward(black_box(&j))));
    c.bench_function("fk_with_jacobian", |b| b.iter(|| robot.forward_with_jacobian(black_box(&j))));
    let targets = random_targets(robot, 256);
    c.bench_function("ik_cold_pose", |b| {
        let mut k = 0;
        b.iter(|| {
            k = (k + 1) % targets.len();
            ik.solve(black_box(&targets[k]), None)
        })
    });
    let path = tick_path(robot);
    c.bench_function("ik_warm_tick_path_pose", |b| {
        let mut k = 0;
        let mut prev = ik.solve(&path[0], None).joints;
        b.iter(|| {
            k = (k + 1) % path.len();
            let s = ik.solve(black_box(&path[k]), Some(&prev));
            prev = s.joints;
            s
        })
    });
}

struct Percentiles {
    median_us: f64,
    p99_us: f64,
    max_us: f64,
    n: usize,
}

fn percentiles(mut v: Vec<f64>) -> Percentiles {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Percentiles {
        median_us: v[n / 2],
        p99_us: v[(n * 99) / 100],
        max_us: v[n - 1],
        n,
    }
}

/// Times each solve on its own, several rounds over each path.
fn per_solve(robot: &Robot) {
    let ik = IkSolver::new(robot);
    let report = |name: &str, times: Vec<f64>| {
        let p = percentiles(times);
        println!(
            "{name:<28} solves {:>6}  median {:>7.2} us  p99 {:>7.2} us  max {:>8.2} us   (paper: 0.4 s = 400000 us)",
            p.n, p.median_us, p.p99_us, p.max_us
        );
    };
    let rounds = 5;

    let path = tick_path(robot);
    let mut times = Vec::new();
    for _ in 0..rounds {
        let mut prev = ik.solve(&path[0], None).joints;
        for t in &path[1..] {
            let start = Instant::now();
            let s = ik.solve(black_box(t), Some(&prev));
            times.push(start.elapsed().as_secs_f64() * 1e6);
            prev = s.joints;
        }
    }
    report("warm, tick path (pose)", times);
    {
        let mut prev = ik.solve(&path[0], None).joints;
        let mut hist = std::collections::BTreeMap::new();
        for t in &path[1..] {
            let s = ik.solve(t, Some(&prev));
            *hist.entry(s.iterations).or_insert(0) += 1;
            prev = s.joints;
        }
        println!("{:<28} evaluations per solve: {hist:?}", "");
    }

    let circ = circle();
    let mut times = Vec::new();
    for _ in 0..rounds {
        let mut prev = ik.solve(&circ[0], None).joints;
        for t in &circ[1..] {
            let start = Instant::now();
            let s = ik.solve(black_box(t), Some(&prev));
            times.push(start.elapsed().as_secs_f64() * 1e6);
            prev = s.joints;
        }
    }
    report("warm, 200-point circle", times);

    let targets = random_targets(robot, 2000);
    let mut times = Vec::new();
    for _ in 0..rounds {
        for t in &targets {
            let start = Instant::now();
            black_box(ik.solve(black_box(t), None));
            times.push(start.elapsed().as_secs_f64() * 1e6);
        }
    }
    report("cold, random poses", times);
}

fn main() {
    let robot = Robot::default();
    let mut c = Criterion::default().configure_from_args();
    criterion_groups(&mut c, &robot);
    c.final_summary();
    // `cargo test --benches` runs each benchmark once as a smoke test; the
    // percentiles are for `cargo bench` only.
    if std::env::args().any(|a| a == "--bench") {
        per_solve(&robot);
    }
}

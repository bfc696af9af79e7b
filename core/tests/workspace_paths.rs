//! Workspace volume convergence and the paper's path-following checks.

use dissector_core::paths::{circle, follow, spiral};
use dissector_core::workspace::{WorkspaceOptions, workspace_report};
use dissector_core::{IkSolver, Robot};

#[test]
fn workspace_volume_converges() {
    let r = Robot::default();
    let rep = workspace_report(&r, &WorkspaceOptions::default()).unwrap();
    println!("{rep:?}");
    assert!(rep.relative_change < 0.01, "{rep:?}");
    // Doubling the samples alone, and halving the cell alone, also move it < 1 %.
    let o = WorkspaceOptions::default();
    let more = dissector_core::workspace::workspace_volume(
        &r,
        &WorkspaceOptions {
            samples_per_axis: o.samples_per_axis * 2,
            ..o
        },
    )
    .unwrap();
    let finer = dissector_core::workspace::workspace_volume(
        &r,
        &WorkspaceOptions {
            cell_mm: o.cell_mm / 2.0,
            ..o
        },
    )
    .unwrap();
    for v in [more, finer] {
        assert!(
            (v.volume_cm3 - rep.volume.volume_cm3).abs() / v.volume_cm3 < 0.01,
            "{v:?} vs {:?}",
            rep.volume
        );
    }
}

#[test]
fn spiral_and_circle_are_followed_exactly() {
    let r = Robot::default();
    let ik = IkSolver::new(&r);
    for (name, path) in [("spiral", spiral()), ("circle", circle())] {
        let rep = follow(&ik, &path);
        println!(
            "{name}: rmse {:.3e} mm, max {:.3e} mm, converged {}/{}",
            rep.rmse_mm,
            rep.max_err_mm,
            rep.converged,
            rep.steps.len()
        );
        assert!(rep.max_err_mm <= 1e-3, "{name}: {rep:?}");
        assert_eq!(rep.converged, path.len(), "{name}");
    }
}

/// The volume's value, by a method that shares nothing with the raster's
/// but the model: random configurations (every joint uniform over its
/// range, `phi_p` included, seeded), each tip's (r, z) marked on a grid of
/// 0.5 mm, the marked cells revolved about base z (`2π r` each; the
/// workspace is a solid of revolution: `phi_p` turns a full circle). Random
/// points underfill where tips are sparse and overfill a boundary cell,
/// so the two estimates agree only to a few per cent, not exactly (here
/// -0.9 % with 3 million tips, +0.5 % with 10 million): a volume off by a
/// factor (a cell counted twice, a wrong `2π`, a lost region) would not.
#[test]
fn the_workspace_volume_agrees_with_a_count_of_random_tips() {
    let r = Robot::default();
    let raster = dissector_core::workspace::workspace_volume(&r, &WorkspaceOptions::default()).unwrap();
    let j = r.joints;
    let cell = 0.5;
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut uniform = |lo: f64, hi: f64| {
        // splitmix64: a test's own seeded draws
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        lo + (hi - lo) * ((z >> 11) as f64 / (1u64 << 53) as f64)
    };
    let mut marked = std::collections::HashSet::new();
    const SAMPLES: usize = 3_000_000;
    for _ in 0..SAMPLES {
        let q = dissector_core::Joints {
            q_p_mm: uniform(j.q_p_mm.min, j.q_p_mm.max),
            d_p_mm: uniform(j.d_p_mm.min, j.d_p_mm.max),
            phi_p_rad: uniform(j.phi_p_rad.min, j.phi_p_rad.max),
            q_d_mm: uniform(j.q_d_mm.min, j.q_d_mm.max),
            d_d_mm: uniform(j.d_d_mm.min, j.d_d_mm.max),
            phi_d_rad: uniform(j.phi_d_rad.min, j.phi_d_rad.max),
        };
        let p = r.forward(&r.in_force(&q)).tip_in_base();
        let radius = p.x.hypot(p.y);
        marked.insert(((radius / cell).floor() as i64, (p.z / cell).floor() as i64));
    }
    let volume_cm3: f64 = marked
        .iter()
        .map(|&(i, _)| 2.0 * std::f64::consts::PI * (i as f64 + 0.5) * cell * cell * cell)
        .sum::<f64>()
        / 1000.0;
    let off = volume_cm3 / raster.volume_cm3 - 1.0;
    println!(
        "random tips: {volume_cm3:.1} cm³ from {} cells of {cell} mm; the raster: {:.1} cm³ ({:+.1} %)",
        marked.len(),
        raster.volume_cm3,
        off * 100.0
    );
    assert!(off.abs() < 0.03, "{volume_cm3} cm³ against {raster:?}");
    // and the value the README and `kin workspace` state
    assert!((raster.volume_cm3 - 110.7).abs() < 0.1, "{raster:?}");
}

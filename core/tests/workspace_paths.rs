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

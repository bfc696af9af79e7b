//! Path generators and the path-following report (the paper's Fig.
//! ikvalidation): targets solved one after another, each warm-started from
//! the previous solution.

use crate::ik::{IkSolution, IkSolver, IkStatus, IkTarget};
use nalgebra::Point3;
use std::f64::consts::TAU;

/// A 12-point conical spiral about base z inside the default workspace:
/// radius 6 -> 16 mm, z 47 -> 40 mm, one and a half turns.
#[must_use]
pub fn spiral() -> Vec<IkTarget> {
    spiral_points(12, 1.0).into_iter().map(|p| position(p.x, p.y, p.z)).collect()
}

/// [`spiral`] with `n` points (at least 2), its radii scaled by `scale`.
#[must_use]
pub fn spiral_points(n: usize, scale: f64) -> Vec<Point3<f64>> {
    let n = n.max(2);
    (0..n)
        .map(|k| {
            let f = k as f64 / (n - 1) as f64;
            let angle = 1.5 * TAU * f;
            let radius = (6.0 + 10.0 * f) * scale;
            Point3::new(radius * angle.cos(), radius * angle.sin(), 47.0 - 7.0 * f)
        })
        .collect()
}

/// A 200-point circle of radius 12 mm about base z at z = 44 mm.
#[must_use]
pub fn circle() -> Vec<IkTarget> {
    circle_points(200, 12.0).into_iter().map(|p| position(p.x, p.y, p.z)).collect()
}

/// [`circle`] with `n` points of radius `radius_mm` (the first is not
/// repeated at the end).
#[must_use]
pub fn circle_points(n: usize, radius_mm: f64) -> Vec<Point3<f64>> {
    (0..n)
        .map(|k| {
            let angle = TAU * k as f64 / n as f64;
            Point3::new(radius_mm * angle.cos(), radius_mm * angle.sin(), 44.0)
        })
        .collect()
}

fn position(x: f64, y: f64, z: f64) -> IkTarget {
    IkTarget {
        tip_in_base: Point3::new(x, y, z),
        z_in_base: None,
    }
}

/// One target of a followed path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathStep {
    pub target: IkTarget,
    pub solution: IkSolution,
}

/// Errors over a followed path.
#[derive(Debug, Clone, PartialEq)]
pub struct PathReport {
    pub steps: Vec<PathStep>,
    pub rmse_mm: f64,
    pub max_err_mm: f64,
    pub converged: usize,
    pub position_only: usize,
    pub unreachable: usize,
}

impl PathReport {
    #[must_use]
    pub fn from_steps(steps: Vec<PathStep>) -> Self {
        let n = steps.len().max(1) as f64;
        let rmse_mm = (steps.iter().map(|s| s.solution.p_err_mm.powi(2)).sum::<f64>() / n).sqrt();
        let max_err_mm = steps.iter().map(|s| s.solution.p_err_mm).fold(0.0, f64::max);
        let count = |st| steps.iter().filter(|s| s.solution.status == st).count();
        Self {
            rmse_mm,
            max_err_mm,
            converged: count(IkStatus::Converged),
            position_only: count(IkStatus::PositionOnly),
            unreachable: count(IkStatus::Unreachable),
            steps,
        }
    }
}

/// Solves the targets in order, the first cold, each next one warm-started
/// from the previous solution.
#[must_use]
pub fn follow(solver: &IkSolver, targets: &[IkTarget]) -> PathReport {
    follow_with(solver, targets, |solve| solve())
}

/// [`follow`], with each solve run through `around` (a caller that times
/// the solves wraps them there; this crate keeps no clock).
pub fn follow_with(
    solver: &IkSolver,
    targets: &[IkTarget],
    mut around: impl FnMut(&mut dyn FnMut() -> IkSolution) -> IkSolution,
) -> PathReport {
    let mut prev: Option<crate::Joints> = None;
    let steps = targets
        .iter()
        .map(|t| {
            let solution = around(&mut || solver.solve(t, prev.as_ref()));
            prev = Some(solution.joints);
            PathStep { target: *t, solution }
        })
        .collect();
    PathReport::from_steps(steps)
}

//! Inverse kinematics (spec section 5).
//!
//! The paper minimised `|f(Q) - P~| + chi |g(Q) - z~|` by Newton–Raphson
//! with penalties, 0.4 s per solve in MATLAB. Here the same objective, in its
//! least-squares form `|f(Q) - P~|^2 + chi^2 |g(Q) - z~|^2`, is solved by a
//! bound-constrained Levenberg–Marquardt iteration on the analytic Jacobian:
//!
//! - joint ranges are a box; a joint at a bound whose gradient points out of
//!   the box is frozen for that step, every step is clamped into the box;
//! - the nested rule splits the joint space in two regions: *free*
//!   (`q_d >= 0`, six joints) and *nested* (`q_d <= 0`, four joints, `d_d`
//!   and `phi_d` forced). Each region is a box; they meet at `q_d = 0`, where
//!   the nested shape equals the free one with the forced `d_d`, `phi_d`, so
//!   a solution can cross from one to the other without a jump;
//! - a straight segment leaves its `phi` column zero; Marquardt damping with
//!   a floor keeps the step there finite (no jump), and [`IkOptions::max_step`]
//!   bounds the joint change per solve for a control loop;
//! - warm start: the seed's own region first, then the other one from the
//!   seed's projection. When the target is close to the seed's pose (a
//!   control tick), the position-only fallback near the seed comes before
//!   any restart, so the solution never leaves the seed's branch; a far
//!   target (or a cold start) may try a fixed set of restarts;
//! - when the direction cannot be met, the position alone is solved
//!   (status [`IkStatus::PositionOnly`]); when the position cannot be met
//!   either, the closest configuration found is returned
//!   ([`IkStatus::Unreachable`]).
//!
//! Every solve is bounded: at most `(2 + restarts) * 2` attempts of at most
//! `max_iterations` evaluations each. No NaN comes out for finite input.

use crate::config::{IkSettings, Range, Robot};
use crate::kinematics::{Joints, joint};
use nalgebra::{Matrix3, Matrix6, Point3, Unit, Vector3, Vector6};
use serde::Serialize;
use std::f64::consts::{FRAC_PI_2, PI};

/// What the tip should do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkTarget {
    pub tip_in_base: Point3<f64>,
    /// The wanted tip direction, if any.
    pub z_in_base: Option<Unit<Vector3<f64>>>,
}

impl IkTarget {
    /// The pose forward kinematics gives, with or without its direction: a
    /// target known to be reachable.
    #[must_use]
    pub fn from_forward(f: &crate::Forward, with_direction: bool) -> Self {
        Self {
            tip_in_base: f.tip_in_base(),
            z_in_base: with_direction.then(|| Unit::new_normalize(f.tip_z_in_base())),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum IkStatus {
    /// Position (and direction, if asked) met within tolerance.
    Converged,
    /// The position is met, the direction could not be.
    PositionOnly,
    /// The position is out of reach: the closest configuration found.
    Unreachable,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    /// Joints in force (nested rule applied), always within their ranges.
    pub joints: Joints,
    pub status: IkStatus,
    /// `|f(joints) - P~|`.
    pub p_err_mm: f64,
    /// `|g(joints) - z~|`, when a direction was asked.
    pub z_err: Option<f64>,
    /// Evaluations of FK + Jacobian, over all attempts.
    pub iterations: u32,
    /// True when [`IkOptions::max_step`] held a joint back.
    pub step_limited: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    pub chi: f64,
    pub position_tolerance_mm: f64,
    pub direction_tolerance: f64,
    /// Evaluations per attempt.
    pub max_iterations: u32,
    /// Largest change of each joint from the seed in one solve (mm or rad),
    /// for a control loop: the joint velocity limit times the tick.
    pub max_step: Option<[f64; 6]>,
}

impl From<IkSettings> for IkOptions {
    fn from(s: IkSettings) -> Self {
        Self {
            chi: s.chi,
            position_tolerance_mm: s.position_tolerance_mm,
            direction_tolerance: s.direction_tolerance,
            max_iterations: s.max_iterations,
            max_step: None,
        }
    }
}

/// A target closer than this to the seed's pose is a "small step": the
/// solution stays on the seed's branch.
const CONTINUITY_MM: f64 = 1.0;
const CONTINUITY_Z: f64 = 0.05;
/// Joint-space distance at which a variable counts as sitting on a bound.
const ON_BOUND: f64 = 1e-12;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Region {
    Free,
    Nested,
}

#[derive(Debug, Clone, Copy)]
struct Attempt {
    region: Region,
    x: Vector6<f64>,
    p_err: f64,
    z_err: f64,
    cost: f64,
    /// Errors at the start point.
    start_p_err: f64,
    start_z_err: f64,
}

/// Inverse kinematics for one robot.
#[derive(Debug, Clone)]
pub struct IkSolver {
    robot: Robot,
    options: IkOptions,
    free: Option<[Range; 6]>,
    nested: Option<[Range; 6]>,
}

impl IkSolver {
    #[must_use]
    pub fn new(robot: &Robot) -> Self {
        Self::with_options(robot, IkOptions::from(robot.ik))
    }

    #[must_use]
    pub fn with_options(robot: &Robot, options: IkOptions) -> Self {
        let r = robot.joints.as_array();
        let free = (r[joint::Q_D].max >= 0.0).then(|| {
            let mut b = r;
            b[joint::Q_D].min = b[joint::Q_D].min.max(0.0);
            b
        });
        // Nested: q_d <= 0, and d_p such that the forced d_d is in range.
        let nested = (r[joint::Q_D].min < 0.0).then(|| {
            let (p, d) = (&robot.proximal, &robot.distal);
            let k = d.d_outer_mm() - p.d_outer_mm();
            // theta_d = L_d u / (L_p + k u)  <=>  u = theta_d L_p / (L_d - k theta_d)
            let u_of = |theta_d: f64| theta_d * p.steerable_mm / (d.steerable_mm - k * theta_d);
            let mut b = r;
            b[joint::Q_D].max = b[joint::Q_D].max.min(0.0);
            let lo = p.pull_from_theta(u_of(d.theta_from_pull(r[joint::D_D].min)));
            let hi = p.pull_from_theta(u_of(d.theta_from_pull(r[joint::D_D].max)));
            b[joint::D_P].min = b[joint::D_P].min.max(lo);
            b[joint::D_P].max = b[joint::D_P].max.min(hi);
            b[joint::D_D] = Range::new(0.0, 0.0); // not free; held
            b[joint::PHI_D] = Range::new(0.0, 0.0);
            b
        });
        let nested = nested.filter(|b| b[joint::D_P].min <= b[joint::D_P].max);
        Self {
            robot: robot.clone(),
            options,
            free,
            nested,
        }
    }

    #[must_use]
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    #[must_use]
    pub fn options(&self) -> &IkOptions {
        &self.options
    }

    pub fn set_options(&mut self, options: IkOptions) {
        self.options = options;
    }

    fn bounds(&self, region: Region) -> Option<&[Range; 6]> {
        match region {
            Region::Free => self.free.as_ref(),
            Region::Nested => self.nested.as_ref(),
        }
    }

    /// Solves for `target`. With a `seed` (the current configuration) the
    /// solution is the one nearest to it; without, a fixed set of starts.
    /// Non-finite target numbers give an `Unreachable` solution at the seed
    /// (or the range centre): callers should refuse them first.
    #[must_use]
    pub fn solve(&self, target: &IkTarget, seed: Option<&Joints>) -> IkSolution {
        let mut evals = 0u32;
        let target_ok = target
            .tip_in_base
            .coords
            .iter()
            .all(|v| v.is_finite() && v.abs() <= crate::INPUT_LIMIT)
            && target.z_in_base.is_none_or(|z| z.iter().all(|v| v.is_finite()));
        let seed_x = seed.map(|s| self.robot.in_force(s).to_vector());
        let seed_x = seed_x.filter(|x| x.iter().all(|v| v.is_finite() && v.abs() <= crate::INPUT_LIMIT));

        // Optional trust box around the seed.
        let step_box = |b: &[Range; 6]| -> [Range; 6] {
            match (self.options.max_step, seed_x) {
                (Some(step), Some(s)) => std::array::from_fn(|i| {
                    let lo = b[i].min.max(s[i] - step[i].abs());
                    let hi = b[i].max.min(s[i] + step[i].abs());
                    if lo <= hi {
                        Range::new(lo, hi)
                    } else {
                        Range::new(b[i].clamp(s[i]), b[i].clamp(s[i]))
                    }
                }),
                _ => *b,
            }
        };

        if !target_ok {
            let region = match seed_x {
                Some(s) if s[joint::Q_D] < 0.0 && self.nested.is_some() => Region::Nested,
                _ if self.free.is_some() => Region::Free,
                _ => Region::Nested,
            };
            let b = self.bounds(region).copied().unwrap_or(self.robot.joints.as_array());
            let x = clamp(&seed_x.unwrap_or_else(|| mid(&b)), &b);
            return self.finish(region, &x, target, IkStatus::Unreachable, 0, None);
        }

        let want_dir = target.z_in_base.is_some();
        let mut best: Option<Attempt> = None;
        let keep = |a: Attempt, best: &mut Option<Attempt>| {
            if best.is_none_or(|b| a.cost < b.cost) {
                *best = Some(a);
            }
        };

        // 1. The seed's region, then the other one (warm); or the first fixed
        //    start (cold). A warm attempt never wraps an angle by a turn.
        let limited = self.options.max_step.is_some() && seed_x.is_some();
        let held = seed_x.filter(|_| limited);
        let mut primary: [Option<(Region, Vector6<f64>)>; 2] = [None, None];
        let mut restarts = Vec::new();
        if let Some(s) = seed_x {
            let own = if s[joint::Q_D] < 0.0 { Region::Nested } else { Region::Free };
            for (k, region) in [own, other(own)].into_iter().enumerate() {
                if let Some(b) = self.bounds(region) {
                    primary[k] = Some((region, self.project(region, &s, &step_box(b))));
                }
            }
        } else {
            restarts = self.restarts(target);
            primary[0] = restarts.first().copied();
        }

        let mut small_step = limited;
        for (k, &(region, x0)) in primary.iter().flatten().enumerate() {
            let b = step_box(self.bounds(region).expect("region has bounds"));
            let a = self.lm(region, &x0, target, want_dir, &b, seed_x.is_none(), &mut evals);
            if self.meets(&a, want_dir) {
                return self.finish(region, &a.x, target, IkStatus::Converged, evals, held.as_ref());
            }
            if k == 0 && seed_x.is_some() {
                small_step |= a.start_p_err < CONTINUITY_MM && a.start_z_err < CONTINUITY_Z;
            }
            keep(a, &mut best);
        }

        // 2. Small step with a direction: hold the position near the seed.
        if want_dir
            && small_step
            && let Some(b0) = best
        {
            let b = step_box(self.bounds(b0.region).expect("region has bounds"));
            let a = self.lm(b0.region, &b0.x, target, false, &b, false, &mut evals);
            if a.p_err <= self.options.position_tolerance_mm {
                return self.finish(b0.region, &a.x, target, IkStatus::PositionOnly, evals, held.as_ref());
            }
        }
        if seed_x.is_some() && !limited {
            restarts = self.restarts(target);
        }

        // 3. Restarts on the whole pose.
        let skip = usize::from(seed_x.is_none());
        let mut tried: Vec<Attempt> = best.into_iter().collect();
        for &(region, x0) in restarts.iter().skip(skip) {
            let b = self.bounds(region).expect("region has bounds");
            let a = self.lm(region, &x0, target, want_dir, b, true, &mut evals);
            if self.meets(&a, want_dir) {
                return self.finish(region, &a.x, target, IkStatus::Converged, evals, held.as_ref());
            }
            keep(a, &mut best);
            tried.push(a);
        }

        // 4. Position only, from the best attempts.
        if want_dir {
            tried.sort_by(|a, b| a.cost.total_cmp(&b.cost));
            let mut best_pos: Option<Attempt> = None;
            for t in tried.iter().take(3) {
                let b = step_box(self.bounds(t.region).expect("region has bounds"));
                let a = self.lm(t.region, &t.x, target, false, &b, !small_step, &mut evals);
                if a.p_err <= self.options.position_tolerance_mm {
                    return self.finish(t.region, &a.x, target, IkStatus::PositionOnly, evals, held.as_ref());
                }
                if best_pos.is_none_or(|b| a.p_err < b.p_err) {
                    best_pos = Some(a);
                }
            }
            if let Some(a) = best_pos {
                return self.finish(a.region, &a.x, target, IkStatus::Unreachable, evals, held.as_ref());
            }
        }
        let a = best.expect("at least one attempt ran");
        self.finish(a.region, &a.x, target, IkStatus::Unreachable, evals, held.as_ref())
    }

    fn meets(&self, a: &Attempt, want_dir: bool) -> bool {
        a.p_err <= self.options.position_tolerance_mm && (!want_dir || a.z_err <= self.options.direction_tolerance)
    }

    /// The solution of a solver vector; `held` is the seed when a step limit
    /// applied.
    fn finish(
        &self,
        region: Region,
        x: &Vector6<f64>,
        target: &IkTarget,
        status: IkStatus,
        evals: u32,
        held: Option<&Vector6<f64>>,
    ) -> IkSolution {
        let joints = self.joints_of(region, x);
        let f = self.robot.forward(&joints);
        let p_err_mm = (f.tip_in_base() - target.tip_in_base).norm();
        let z_err = target.z_in_base.map(|z| (f.tip_z_in_base() - z.into_inner()).norm());
        // Held back: not converged, and some joint sits on its trust box where
        // the range itself would have let it go further.
        let ranges = self.robot.joints.as_array();
        let step_limited = status != IkStatus::Converged
            && match (held, self.options.max_step) {
                (Some(seed), Some(step)) => (0..6).any(|i| {
                    let d = x[i] - seed[i];
                    let on_box = d.abs() >= step[i].abs() - 1e-12;
                    let room = if d > 0.0 { x[i] < ranges[i].max } else { x[i] > ranges[i].min };
                    on_box && room
                }),
                _ => false,
            };
        IkSolution {
            joints: f.joints,
            status,
            p_err_mm,
            z_err,
            iterations: evals,
            step_limited,
        }
    }

    /// Joints of a solver vector: in the nested region the forced `d_d`,
    /// `phi_d` (also at `q_d = 0`, where both regions give the same shape).
    fn joints_of(&self, region: Region, x: &Vector6<f64>) -> Joints {
        let j = Joints::from_vector(x);
        match region {
            Region::Free => j,
            Region::Nested => {
                let forced = self.robot.in_force(&Joints { q_d_mm: -1.0, ..j });
                Joints {
                    d_d_mm: forced.d_d_mm,
                    phi_d_rad: 0.0,
                    ..j
                }
            }
        }
    }

    /// Moves a configuration into a region's box, keeping its pose where the
    /// regions meet (nested -> free keeps the forced `d_d`, `phi_d`).
    fn project(&self, region: Region, x: &Vector6<f64>, b: &[Range; 6]) -> Vector6<f64> {
        let mut y = *x;
        if region == Region::Nested {
            y[joint::D_D] = 0.0;
            y[joint::PHI_D] = 0.0;
        }
        clamp(&y, b)
    }

    fn eval(&self, region: Region, x: &Vector6<f64>) -> (Vector3<f64>, Vector3<f64>, Matrix6<f64>) {
        let j = Joints::from_vector(x);
        self.robot.forward_with_jacobian_in(&j, region == Region::Nested)
    }

    /// The fixed restarts: bending planes placed about the target's azimuth
    /// `a` (the tip lies between the proximal plane and the distal one) and,
    /// with a direction, about its azimuth `b`.
    fn restarts(&self, target: &IkTarget) -> Vec<(Region, Vector6<f64>)> {
        let t = target.tip_in_base;
        let a = if t.x.hypot(t.y) > 1e-9 { t.y.atan2(t.x) } else { 0.0 };
        let b_dir = target.z_in_base.filter(|z| z.x.hypot(z.y) > 1e-6).map_or(a, |z| z.y.atan2(z.x));
        let turn = wrap(b_dir - a);
        let mut out = Vec::with_capacity(12);
        if let Some(b) = self.free {
            let frac = |i: usize, f: f64| b[i].min + f * b[i].width();
            let phi_p = |x: f64| b[joint::PHI_P].clamp(wrap(x));
            let phi_d = |x: f64| b[joint::PHI_D].clamp(wrap(x));
            // (q_p, d_p, phi_p, q_d, d_d, phi_d), fractions of each range
            let starts = [
                (0.5, 0.5, a - 0.5 * turn, 0.25, 0.5, 2.0 * turn),
                (0.5, 0.5, a, 0.25, 0.5, 0.0),
                (0.5, 0.5, a - 0.25 * FRAC_PI_2, 0.25, 0.5, FRAC_PI_2),
                (0.5, 0.5, a + 0.25 * FRAC_PI_2, 0.25, 0.5, -FRAC_PI_2),
                (0.5, 0.7, a, 0.25, 0.8, PI),
                (0.5, 0.5, a + PI, 0.25, 0.9, PI),
                (0.3, 0.15, a - turn, 0.5, 0.6, 2.0 * turn),
                (0.7, 0.9, a, 0.1, 0.2, turn),
                (0.2, 0.3, a + 0.5 * PI, 0.6, 0.9, -0.75 * PI),
                (0.2, 0.3, a - 0.5 * PI, 0.6, 0.9, 0.75 * PI),
            ];
            for (qp, dp, pp, qd, dd, pd) in starts {
                out.push((
                    Region::Free,
                    Vector6::new(frac(0, qp), frac(1, dp), phi_p(pp), frac(3, qd), frac(4, dd), phi_d(pd)),
                ));
            }
        }
        if let Some(b) = self.nested {
            let frac = |i: usize, f: f64| b[i].min + f * b[i].width();
            let phi_p = b[joint::PHI_P].clamp(wrap(a));
            out.push((
                Region::Nested,
                Vector6::new(frac(0, 0.5), frac(1, 0.6), phi_p, frac(3, 0.5), 0.0, 0.0),
            ));
        }
        out
    }

    /// One bound-constrained Levenberg–Marquardt run.
    #[allow(clippy::too_many_arguments)]
    fn lm(
        &self,
        region: Region,
        x0: &Vector6<f64>,
        target: &IkTarget,
        want_dir: bool,
        b: &[Range; 6],
        allow_wrap: bool,
        evals: &mut u32,
    ) -> Attempt {
        let chi = self.options.chi;
        let goal_p = target.tip_in_base.coords;
        let goal_z = target.z_in_base.map(Unit::into_inner).filter(|_| want_dir);
        let tight_p = 0.01 * self.options.position_tolerance_mm;
        let tight_z = 0.01 * self.options.direction_tolerance;
        let free_mask: [bool; 6] =
            std::array::from_fn(|i| !(region == Region::Nested && (i == joint::D_D || i == joint::PHI_D)) && b[i].width() > 0.0);

        let residual = |p: &Vector3<f64>, z: &Vector3<f64>| -> (Vector6<f64>, f64, f64) {
            let rp = p - goal_p;
            let (rz, z_err) = match goal_z {
                Some(g) => {
                    let d = z - g;
                    (d * chi, d.norm())
                }
                None => (Vector3::zeros(), 0.0),
            };
            (Vector6::new(rp.x, rp.y, rp.z, rz.x, rz.y, rz.z), rp.norm(), z_err)
        };
        let weight_jac = |mut jac: Matrix6<f64>| {
            if goal_z.is_some() {
                for r in 3..6 {
                    for c in 0..6 {
                        jac[(r, c)] *= chi;
                    }
                }
            } else {
                jac.fixed_rows_mut::<3>(3).fill(0.0);
            }
            jac
        };

        // residual, errors, cost and weighted Jacobian at a point
        let at = |x: &Vector6<f64>| {
            let (p, z, jac) = self.eval(region, x);
            let (r, pe, ze) = residual(&p, &z);
            (r, pe, ze, r.norm_squared(), weight_jac(jac))
        };
        let mut x = clamp(x0, b);
        *evals += 1;
        let (mut r, mut p_err, mut z_err, mut cost, mut jac) = at(&x);
        let (start_p_err, start_z_err) = (p_err, z_err);
        let mut lambda = 1e-5;
        let mut used = 1u32;
        let mut wraps = 0;
        let mut kicks = 0;

        while used < self.options.max_iterations {
            if p_err <= tight_p && (goal_z.is_none() || z_err <= tight_z) {
                break;
            }
            let jt = jac.transpose();
            let h = jt * jac;
            let g = jt * r;
            let hmax = (0..6).map(|i| h[(i, i)]).fold(0.0, f64::max);
            let floor = 1e-9 * hmax.max(1e-12);
            let mut active = free_mask;
            let mut wrapped = false;
            for i in 0..6 {
                let at_lo = x[i] <= b[i].min + ON_BOUND && g[i] > 0.0;
                let at_hi = x[i] >= b[i].max - ON_BOUND && g[i] < 0.0;
                if active[i] && (at_lo || at_hi) {
                    // A full-circle angle pushing against one end goes on from
                    // the other: the same pose (a cold search only).
                    if allow_wrap && wraps < 4 && (i == joint::PHI_P || i == joint::PHI_D) && b[i].width() >= 2.0 * PI - 1e-9 {
                        x[i] = if at_lo { b[i].max } else { b[i].min };
                        wraps += 1;
                        wrapped = true;
                    } else {
                        active[i] = false;
                    }
                }
            }
            if wrapped {
                used += 1;
                (r, p_err, z_err, cost, jac) = at(&x);
                continue;
            }
            let mut accepted = false;
            if !active.iter().any(|&a| a) {
                active = [false; 6]; // falls through to the straight-segment turn below
            }
            while active.iter().any(|&a| a) && used < self.options.max_iterations {
                let mut a = h;
                let mut rhs = -g;
                for i in 0..6 {
                    if active[i] {
                        a[(i, i)] += lambda * (h[(i, i)] + floor);
                    } else {
                        for k in 0..6 {
                            a[(i, k)] = 0.0;
                            a[(k, i)] = 0.0;
                        }
                        a[(i, i)] = 1.0;
                        rhs[i] = 0.0;
                    }
                }
                let Some(chol) = a.cholesky() else {
                    lambda *= 10.0;
                    if lambda > 1e12 {
                        break;
                    }
                    continue;
                };
                let step = chol.solve(&rhs);
                let x_new = clamp(&(x + step), b);
                if (x_new - x).amax() < 1e-15 {
                    break;
                }
                used += 1;
                let trial = at(&x_new);
                if trial.3.is_finite() && trial.3 < cost {
                    x = x_new;
                    (r, p_err, z_err, cost, jac) = trial;
                    lambda = (lambda * 0.2).max(1e-12);
                    accepted = true;
                    break;
                }
                lambda *= 8.0;
                if lambda > 1e12 {
                    break;
                }
            }
            if !accepted {
                // Stuck with the position off: a straight segment cannot bend
                // towards a target off its plane (its phi column is zero, a
                // saddle). Turn that plane towards the target, within the box,
                // and go on; a step limit makes the turn gradual.
                if kicks < 2
                    && p_err > tight_p
                    && let Some(x_new) = self.turn_straight_segment(region, &x, &goal_p, b)
                {
                    kicks += 1;
                    x = x_new;
                    used += 1;
                    (r, p_err, z_err, cost, jac) = at(&x);
                    lambda = 1e-3;
                    continue;
                }
                break;
            }
        }
        *evals += used - 1;
        Attempt {
            region,
            x,
            p_err,
            z_err,
            cost,
            start_p_err,
            start_z_err,
        }
    }
}

impl IkSolver {
    /// For a (nearly) straight segment, its `phi` turned so that the bending
    /// plane points at the position error, clamped into the box; `None` when
    /// no segment is straight or the turn would be nil.
    fn turn_straight_segment(&self, region: Region, x: &Vector6<f64>, goal_p: &Vector3<f64>, b: &[Range; 6]) -> Option<Vector6<f64>> {
        const STRAIGHT_RAD: f64 = 1e-3;
        let j = Joints::from_vector(x);
        let f = self.robot.forward(&self.joints_of(region, x));
        let err = goal_p - f.tip_in_base().coords;
        let theta_p = self.robot.proximal.theta_from_pull(j.d_p_mm);
        let mut candidates: Vec<(usize, Matrix3<f64>)> = Vec::with_capacity(2);
        if theta_p.abs() < STRAIGHT_RAD {
            candidates.push((joint::PHI_P, Matrix3::identity()));
        }
        if region == Region::Free && self.robot.distal.theta_from_pull(j.d_d_mm).abs() < STRAIGHT_RAD {
            let rz = *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), j.phi_p_rad).matrix();
            let ry = crate::arc::ArcShape::new(theta_p).rotation();
            candidates.push((joint::PHI_D, rz * ry));
        }
        for (i, base) in candidates {
            let local = base.transpose() * err;
            if local.x.hypot(local.y) < 1e-12 {
                continue;
            }
            // The bending direction of a positive pull; a negative pull range
            // would bend the other way.
            let sign = if b[i - 1].max > 0.0 { 1.0 } else { -1.0 };
            let want = (sign * local.y).atan2(sign * local.x);
            // nearest equivalent angle to the current one (no loop: a huge
            // current angle would make one endless)
            let want = x[i] + (want - x[i] + PI).rem_euclid(2.0 * PI) - PI;
            if !want.is_finite() {
                continue;
            }
            let mut y = *x;
            y[i] = b[i].clamp(want);
            if (y[i] - x[i]).abs() > 1e-9 {
                return Some(y);
            }
        }
        None
    }
}

fn other(r: Region) -> Region {
    match r {
        Region::Free => Region::Nested,
        Region::Nested => Region::Free,
    }
}

fn clamp(x: &Vector6<f64>, b: &[Range; 6]) -> Vector6<f64> {
    Vector6::from_fn(|i, _| if x[i].is_finite() { b[i].clamp(x[i]) } else { b[i].mid() })
}

fn mid(b: &[Range; 6]) -> Vector6<f64> {
    Vector6::from_fn(|i, _| b[i].mid())
}

/// Wraps an angle into `(-pi, pi]`.
fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI { w - 2.0 * PI } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn target_of(robot: &Robot, j: &Joints, with_dir: bool) -> IkTarget {
        IkTarget::from_forward(&robot.forward(j), with_dir)
    }

    #[test]
    fn reaches_a_free_pose() {
        let r = Robot::default();
        let ik = IkSolver::new(&r);
        let j = Joints {
            q_p_mm: 4.0,
            d_p_mm: 1.5,
            phi_p_rad: 0.4,
            q_d_mm: 3.0,
            d_d_mm: 1.2,
            phi_d_rad: -1.0,
        };
        let s = ik.solve(&target_of(&r, &j, true), None);
        assert_eq!(s.status, IkStatus::Converged, "{s:?}");
        assert!(s.p_err_mm < 1e-4 && s.z_err.unwrap() < 1e-5);
    }

    #[test]
    fn reaches_a_nested_pose_and_keeps_the_rule() {
        let r = Robot::default();
        let ik = IkSolver::new(&r);
        // a tip only a nested tube reaches: nearly straight, 4 mm short of
        // the 50 mm the free tube is long at least (no curl of a longer
        // tube puts its tip there with that direction)
        for (q_d_mm, d_p_mm, phi_p_rad) in [(-4.0, 0.3, 0.0), (-3.0, 0.5, -2.0), (-4.5, 0.2, 1.0)] {
            let j = r.in_force(&Joints {
                q_p_mm: 0.0,
                d_p_mm,
                phi_p_rad,
                q_d_mm,
                ..Joints::default()
            });
            let t = target_of(&r, &j, true);
            for seed in [
                None,
                Some(Joints::default()),
                Some(Joints {
                    q_d_mm: 5.0,
                    ..Joints::default()
                }),
            ] {
                let s = ik.solve(&t, seed.as_ref());
                assert_eq!(s.status, IkStatus::Converged, "{j:?} from {seed:?}: {s:?}");
                assert!(s.joints.q_d_mm < 0.0, "a nested solution: {s:?}");
                // the rule holds: the bend and plane the nesting forces
                assert_eq!(r.in_force(&s.joints), s.joints, "{s:?}");
            }
        }
    }

    #[test]
    fn out_of_reach_gives_the_closest_and_says_so() {
        let r = Robot::default();
        let ik = IkSolver::new(&r);
        let t = IkTarget {
            tip_in_base: Point3::new(0.0, 0.0, 80.0),
            z_in_base: None,
        };
        let s = ik.solve(&t, None);
        assert_eq!(s.status, IkStatus::Unreachable);
        // the farthest straight reach is q_p max + q_d max + L_p + L_d = 70
        assert!((s.p_err_mm - 10.0).abs() < 1e-6, "{s:?}");
    }

    #[test]
    fn impossible_direction_falls_back_to_position() {
        let r = Robot::default();
        let ik = IkSolver::new(&r);
        let t = IkTarget {
            tip_in_base: Point3::new(0.0, 0.0, 60.0),
            z_in_base: Some(Unit::new_normalize(Vector3::new(0.0, 0.0, -1.0))),
        };
        let s = ik.solve(&t, None);
        assert_eq!(s.status, IkStatus::PositionOnly, "{s:?}");
        assert!(s.p_err_mm < 1e-4);
    }

    #[test]
    fn non_finite_target_is_not_a_panic() {
        let r = Robot::default();
        let ik = IkSolver::new(&r);
        let t = IkTarget {
            tip_in_base: Point3::new(f64::NAN, 0.0, 40.0),
            z_in_base: None,
        };
        let s = ik.solve(&t, None);
        assert_eq!(s.status, IkStatus::Unreachable);
        assert!(s.joints.first_non_finite().is_none());
    }

    #[test]
    fn a_straight_segment_does_not_make_phi_jump_under_a_step_limit() {
        // Straight proximal, tip pushed sideways at 90 degrees to phi_p: the
        // exact answer turns phi_p by a quarter turn; one control tick may
        // turn it by its step only, and says it was held back.
        let r = Robot::default();
        let step = [0.01, 0.01, 0.005, 0.01, 0.01, 0.005];
        let ik = IkSolver::with_options(
            &r,
            IkOptions {
                max_step: Some(step),
                ..IkOptions::from(r.ik)
            },
        );
        let seed = Joints {
            q_p_mm: 5.0,
            d_p_mm: 0.0,
            phi_p_rad: 0.0,
            q_d_mm: 2.0,
            d_d_mm: 0.0,
            phi_d_rad: 0.0,
        };
        let p = r.forward(&seed).tip_in_base() + Vector3::new(0.0, 0.05, 0.0);
        let s = ik.solve(
            &IkTarget {
                tip_in_base: p,
                z_in_base: None,
            },
            Some(&seed),
        );
        let d = s.joints.to_vector() - seed.to_vector();
        for i in 0..6 {
            assert!(d[i].abs() <= step[i] + 1e-12, "joint {i} moved {}", d[i]);
        }
        assert!(s.step_limited, "{s:?}");
        // Ticks later it gets there, phi turning gradually.
        let mut j = seed;
        let mut ticks = 0;
        loop {
            let s = ik.solve(
                &IkTarget {
                    tip_in_base: p,
                    z_in_base: None,
                },
                Some(&j),
            );
            assert!((s.joints.phi_p_rad - j.phi_p_rad).abs() <= 0.005 + 1e-12);
            j = s.joints;
            ticks += 1;
            if s.status == IkStatus::Converged || ticks > 2000 {
                break;
            }
        }
        assert!(ticks < 2000, "never converged");
        assert!((r.forward(&j).tip_in_base() - p).norm() < 1e-4);
        // Without a step limit one solve from the straight seed gets there.
        let free = IkSolver::new(&r).solve(
            &IkTarget {
                tip_in_base: p,
                z_in_base: None,
            },
            Some(&seed),
        );
        assert_eq!(free.status, IkStatus::Converged, "{free:?}");
    }

    #[test]
    fn wrap_is_into_minus_pi_pi() {
        assert!((wrap(3.5) - (3.5 - 2.0 * PI)).abs() < 1e-15);
        assert_eq!(wrap(PI), PI);
        assert!((wrap(-PI - 0.1) - (PI - 0.1)).abs() < 1e-12);
    }
}

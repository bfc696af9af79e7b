//! Property tests of the kinematic model (proptest).

use crate::common::check_in_range;
use dissector_core::kinematics::joint;
use dissector_core::{IkSolver, IkStatus, IkTarget, Joints, Robot};
use nalgebra::Vector6;
use proptest::prelude::*;

fn robot() -> Robot {
    Robot::default()
}

/// Joints from six values in joint order, the nested rule applied.
fn in_force((q_p_mm, d_p_mm, phi_p_rad, q_d_mm, d_d_mm, phi_d_rad): (f64, f64, f64, f64, f64, f64)) -> Joints {
    robot().in_force(&Joints {
        q_p_mm,
        d_p_mm,
        phi_p_rad,
        q_d_mm,
        d_d_mm,
        phi_d_rad,
    })
}

/// In-range joints, the nested rule applied.
fn joints() -> impl Strategy<Value = Joints> {
    let r = robot().joints;
    (
        r.q_p_mm.min..=r.q_p_mm.max,
        r.d_p_mm.min..=r.d_p_mm.max,
        r.phi_p_rad.min..=r.phi_p_rad.max,
        r.q_d_mm.min..=r.q_d_mm.max,
        r.d_d_mm.min..=r.d_d_mm.max,
        r.phi_d_rad.min..=r.phi_d_rad.max,
    )
        .prop_map(in_force)
}

/// In-range joints with both segments bent by at least 0.1 rad, every joint
/// a tenth of its range from its ends and `q_d` 0.5 mm from the nested
/// boundary: where a small target step has one small joint step.
fn bent_joints() -> impl Strategy<Value = Joints> {
    let r = robot();
    let inner = |lo: f64, hi: f64| {
        let m = 0.1 * (hi - lo);
        (lo + m)..=(hi - m)
    };
    let rj = r.joints;
    let pull =
        |seg: &dissector_core::config::Segment, range: dissector_core::Range| seg.pull_from_theta(0.1).max(range.min)..=(0.9 * range.max);
    (
        inner(rj.q_p_mm.min, rj.q_p_mm.max),
        pull(&r.proximal, rj.d_p_mm),
        inner(rj.phi_p_rad.min, rj.phi_p_rad.max),
        prop_oneof![rj.q_d_mm.min * 0.9..=-0.5, 0.5..=rj.q_d_mm.max * 0.9],
        pull(&r.distal, rj.d_d_mm),
        inner(rj.phi_d_rad.min, rj.phi_d_rad.max),
    )
        .prop_map(in_force)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn fk_of_ik_returns_the_target(j in joints(), with_dir in any::<bool>()) {
        let r = robot();
        let ik = IkSolver::new(&r);
        let f = r.forward(&j);
        let t = IkTarget::from_forward(&f, with_dir);
        let s = ik.solve(&t, None);
        prop_assert_eq!(s.status, IkStatus::Converged, "{:?}", s);
        check_in_range(&r, &s.joints).map_err(TestCaseError::fail)?;
        let back = r.forward(&s.joints);
        prop_assert!((back.tip_in_base() - t.tip_in_base).norm() < 1e-4);
        if let Some(z) = t.z_in_base {
            prop_assert!((back.tip_z_in_base() - z.into_inner()).norm() < 1e-5);
        }
    }

    #[test]
    fn analytic_jacobian_matches_finite_differences(j in joints()) {
        let r = robot();
        let (_, _, jac) = r.forward_with_jacobian(&j);
        let x = j.to_vector();
        let free: &[usize] = if j.is_nested() { &[0, 1, 2, 3] } else { &[0, 1, 2, 3, 4, 5] };
        for &c in free {
            let h = 1e-6;
            let mut lo = x;
            let mut hi = x;
            lo[c] -= h;
            hi[c] += h;
            // stay on the same side of the nested boundary
            if c == joint::Q_D && j.is_nested() { hi[c] = hi[c].min(-1e-12); lo[c] = hi[c] - 2.0 * h; }
            if c == joint::Q_D && !j.is_nested() { lo[c] = lo[c].max(0.0); hi[c] = lo[c] + 2.0 * h; }
            let span = hi[c] - lo[c];
            let fa = r.forward(&Joints::from_vector(&lo));
            let fb = r.forward(&Joints::from_vector(&hi));
            let dp = (fb.tip_in_base() - fa.tip_in_base()) / span;
            let dz = (fb.tip_z_in_base() - fa.tip_z_in_base()) / span;
            for k in 0..3 {
                prop_assert!((jac[(k, c)] - dp[k]).abs() < 1e-5, "dP{}/d{} {} vs {}", k, joint::NAMES[c], jac[(k, c)], dp[k]);
                prop_assert!((jac[(k + 3, c)] - dz[k]).abs() < 1e-6, "dz{}/d{} {} vs {}", k, joint::NAMES[c], jac[(k + 3, c)], dz[k]);
            }
        }
        if j.is_nested() {
            for c in [joint::D_D, joint::PHI_D] {
                prop_assert!(jac.column(c).norm() == 0.0);
            }
        }
    }

    #[test]
    fn tip_offset_extends_along_the_tip_axis_and_the_jacobian_follows(j in joints(), offset in 0.0..20.0f64) {
        let base = robot();
        let text = dissector_core::config::DEFAULT_ROBOT_TOML.replace("tip_offset_mm = 0.0", &format!("tip_offset_mm = {offset}"));
        let r = Robot::from_toml_str(&text).unwrap();
        let (f0, f1) = (base.forward(&j), r.forward(&j));
        let expected = f0.tip_in_base() + f0.tip_z_in_base() * offset;
        prop_assert!((f1.tip_in_base() - expected).norm() < 1e-12);
        let (_, _, jac) = r.forward_with_jacobian(&j);
        let (_, _, jac0) = base.forward_with_jacobian(&j);
        // d(P + offset z)/dQ = dP/dQ + offset dz/dQ
        let expect = jac0.fixed_rows::<3>(0) + jac0.fixed_rows::<3>(3) * offset;
        prop_assert!((jac.fixed_rows::<3>(0) - expect).amax() < 1e-9);
    }

    #[test]
    fn transmission_round_trips(j in joints()) {
        let r = robot();
        let back = r.joints_from_motor_angles(&r.motor_angles(&j));
        prop_assert!((back.to_vector() - j.to_vector()).amax() < 1e-12, "{:?} vs {:?}", back, j);
        let via_outputs = r.joints_from_gear_outputs(&r.gear_outputs(&j));
        prop_assert!((via_outputs.to_vector() - j.to_vector()).amax() < 1e-12);
        // counts -> joints -> counts is the identity; joints -> counts -> joints
        // is within one count's resolution
        let counts = r.magnetic_counts(&j);
        prop_assert_eq!(r.magnetic_counts(&r.joints_from_magnetic_counts(&counts)), counts);
        let res = r.magnetic_resolution();
        let q = r.joints_from_magnetic_counts(&counts).to_vector() - j.to_vector();
        for i in 0..6 {
            prop_assert!(q[i].abs() <= res[i] + 1e-12, "{} off by {} > {}", joint::NAMES[i], q[i], res[i]);
        }
    }

    #[test]
    fn transmission_round_trips_with_calibration(j in joints(), off in prop::array::uniform6(-10.0..10.0f64), signs in prop::array::uniform6(any::<bool>()), comp in any::<bool>()) {
        let mut r = robot();
        let t = &mut r.transmission;
        t.compensate_distal_shortening = comp;
        let drives = [&mut t.proximal.spline, &mut t.proximal.thread, &mut t.proximal.lead, &mut t.distal.spline, &mut t.distal.thread, &mut t.distal.lead];
        for (k, d) in drives.into_iter().enumerate() {
            d.zero_offset_rad = off[k];
            d.sign = if signs[k] { 1.0 } else { -1.0 };
        }
        let m = r.motor_angles(&j);
        let back = r.joints_from_motor_angles(&m);
        prop_assert!((back.to_vector() - j.to_vector()).amax() < 1e-11);
    }

    #[test]
    fn continuous_through_straight_segments(j in joints(), eps in 1e-9..1e-6f64) {
        // d_p and d_d through 0 (theta = 0) from both sides: the tip moves by
        // no more than the Jacobian says.
        let r = robot();
        for c in [joint::D_P, joint::D_D] {
            if c == joint::D_D && j.is_nested() { continue; }
            let mut a = j.to_vector();
            let mut b = a;
            a[c] = -eps;
            b[c] = eps;
            let fa = r.forward(&Joints::from_vector(&a));
            let fb = r.forward(&Joints::from_vector(&b));
            prop_assert!((fb.tip_in_base() - fa.tip_in_base()).norm() <= 2.0 * eps * 20.0);
            let mut z = a;
            z[c] = 0.0;
            let f0 = r.forward(&Joints::from_vector(&z));
            prop_assert!((f0.tip_in_base() - fa.tip_in_base()).norm() <= eps * 20.0);
        }
    }

    #[test]
    fn continuous_across_the_nested_boundary(j in joints(), eps in 1e-12..1e-6f64) {
        // With d_d, phi_d at the values the nested rule forces, q_d = -eps and
        // q_d = +eps give tips eps-close.
        let r = robot();
        let nested = r.in_force(&Joints { q_d_mm: -eps, ..j });
        let free = Joints { q_d_mm: eps, ..nested };
        let a = r.forward(&nested);
        let b = r.forward(&free);
        prop_assert!(a.nested && !b.nested);
        prop_assert!((a.tip_in_base() - b.tip_in_base()).norm() <= 4.0 * eps + 1e-12);
        prop_assert!((a.tip_z_in_base() - b.tip_z_in_base()).norm() <= 1.0 * eps + 1e-12);
    }

    #[test]
    fn warm_small_steps_give_small_joint_steps(j in bent_joints(), d in prop::array::uniform3(-0.01..0.01f64)) {
        // A target moved by at most 0.017 mm, solved from the configuration
        // that reached the first one (a control tick): the joints move by
        // about the least step that moves the tip so, not to another branch.
        // "Least" in the solver's own scaling (Marquardt's: each joint by the
        // tip motion per unit of it), where the linearised problem's
        // minimum-norm step is the one Gauss-Newton tends to.
        let r = robot();
        let ik = IkSolver::new(&r);
        let theta_p = r.proximal.theta_from_pull(j.d_p_mm);
        let theta_d = if j.is_nested() { theta_p } else { r.distal.theta_from_pull(j.d_d_mm) };
        prop_assert!(theta_p.min(theta_d) >= 0.1, "bent, as generated: {j:?}");
        let f = r.forward(&j);
        let step_mm = nalgebra::Vector3::from(d);
        let t1 = IkTarget { tip_in_base: f.tip_in_base() + step_mm, z_in_base: None };
        let s1 = ik.solve(&t1, Some(&j));
        prop_assert_eq!(s1.status, IkStatus::Converged, "{:?}", s1);
        prop_assert_eq!(s1.joints.is_nested(), j.is_nested(), "the same branch");
        let (_, _, jac) = r.forward_with_jacobian(&j);
        let jp = jac.fixed_rows::<3>(0).into_owned();
        let scale = Vector6::from_fn(|i, _| jp.column(i).norm());
        let scaled = nalgebra::Matrix3x6::from_fn(|row, c| if scale[c] > 1e-12 { jp[(row, c)] / scale[c] } else { 0.0 });
        let least = scaled.pseudo_inverse(1e-12).expect("an SVD") * step_mm;
        let taken = (s1.joints.to_vector() - j.to_vector()).component_mul(&scale);
        // the solve stops within its tolerance of the target: the step may
        // differ by what moves the tip that much
        let slack = 3.0 * r.ik.position_tolerance_mm;
        prop_assert!(
            taken.norm() <= 1.1 * least.norm() + slack,
            "a step of {:.4} (least {:.4}) for a target step of {:?}: {:?} -> {:?}", taken.norm(), least.norm(), d, j, s1.joints
        );
    }
}

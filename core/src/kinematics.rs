//! Forward kinematics, the analytic Jacobian and the backbone polyline
//! (spec sections 1-3).
//!
//! The chain is a product of one-joint factors,
//!
//! ```text
//! free   (q_d >= 0): Tz(q_p) Rz(phi_p) A_p(d_p) Tz(q_d) Rz(phi_d) A_d(d_d) Tz(tip_offset)
//! nested (q_d <  0): Tz(q_p) Rz(phi_p) A_p(d_p) E(d_p, q_d)                 Tz(tip_offset)
//! ```
//!
//! where `A` is a segment's arc and `E` the exposed part of the nested distal
//! segment, continuing the proximal circle. `Rz(phi) A` is the spec's
//! `T_seg(phi, theta, s)`. The Jacobian is assembled from the same factors
//! (prefix rotations times each factor's derivative times the suffix), so FK
//! and Jacobian cannot disagree.

use crate::arc::ArcShape;
use crate::config::{Robot, Segment};
use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// The six actuation inputs `Q` (spec section 3), millimetres and radians.
/// On the wire (the `kin` command line) the fields are named `q_p`, `d_p`, ….
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Joints {
    /// Axial translation of the proximal segment.
    #[serde(rename = "q_p")]
    pub q_p_mm: f64,
    /// Pull distance of the proximal inner tube.
    #[serde(rename = "d_p")]
    pub d_p_mm: f64,
    /// Bending-plane angle of the proximal segment about base z.
    #[serde(rename = "phi_p")]
    pub phi_p_rad: f64,
    /// Translation of the distal steerable section beyond the proximal tip;
    /// negative: nested inside the proximal segment.
    #[serde(rename = "q_d")]
    pub q_d_mm: f64,
    /// Pull distance of the distal inner tube.
    #[serde(rename = "d_d")]
    pub d_d_mm: f64,
    /// Bending-plane angle of the distal segment from the proximal plane.
    #[serde(rename = "phi_d")]
    pub phi_d_rad: f64,
}

/// Index of each joint in [`Joints::to_vector`].
pub mod joint {
    pub const Q_P: usize = 0;
    pub const D_P: usize = 1;
    pub const PHI_P: usize = 2;
    pub const Q_D: usize = 3;
    pub const D_D: usize = 4;
    pub const PHI_D: usize = 5;
    /// Names on the wire, in vector order.
    pub const NAMES: [&str; 6] = ["q_p", "d_p", "phi_p", "q_d", "d_d", "phi_d"];
}

impl Joints {
    #[must_use]
    pub fn to_vector(&self) -> Vector6<f64> {
        Vector6::new(self.q_p_mm, self.d_p_mm, self.phi_p_rad, self.q_d_mm, self.d_d_mm, self.phi_d_rad)
    }
    #[must_use]
    pub fn from_vector(v: &Vector6<f64>) -> Self {
        Self {
            q_p_mm: v[0],
            d_p_mm: v[1],
            phi_p_rad: v[2],
            q_d_mm: v[3],
            d_d_mm: v[4],
            phi_d_rad: v[5],
        }
    }
    /// The name of the first joint that is NaN or infinite.
    #[must_use]
    pub fn first_non_finite(&self) -> Option<&'static str> {
        let v = self.to_vector();
        (0..6).find(|&i| !v[i].is_finite()).map(|i| joint::NAMES[i])
    }
    /// The first joint, by name with its value, that is not a finite number
    /// within [`INPUT_LIMIT`] (mm or rad): beyond it no robot of this family
    /// has a meaning, and the model's sums lose every digit.
    #[must_use]
    pub fn first_outside_input_limit(&self) -> Option<(&'static str, f64)> {
        let v = self.to_vector();
        (0..6)
            .find(|&i| !(v[i].is_finite() && v[i].abs() <= INPUT_LIMIT))
            .map(|i| (joint::NAMES[i], v[i]))
    }
    /// Nested distal segment (`q_d < 0`).
    #[must_use]
    pub fn is_nested(&self) -> bool {
        self.q_d_mm < 0.0
    }
}

/// The largest magnitude of a joint (mm or rad) or a task-space coordinate
/// (mm) taken from outside: ten metres, or about 1600 turns. Every range
/// a robot description may give lies well inside it.
pub const INPUT_LIMIT: f64 = 1.0e4;

/// A direction from outside as a unit vector: finite, not zero, and scaled
/// before it is normalised (so `[1e200, 1e200, 0]` is a direction, not an
/// overflow to zero).
#[must_use]
pub fn unit_direction(v: [f64; 3]) -> Option<nalgebra::Unit<Vector3<f64>>> {
    let largest = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if !largest.is_finite() || largest == 0.0 {
        return None;
    }
    nalgebra::Unit::try_new(Vector3::from(v) / largest, 1e-12)
}

/// What forward kinematics gives for one joint vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Forward {
    /// Tip frame {4} in the base frame {0}.
    pub base_from_tip: Isometry3<f64>,
    pub theta_p_rad: f64,
    pub theta_d_rad: f64,
    /// The joints in force: as given, except `d_d` and `phi_d`, which the
    /// nested constraint imposes when `q_d < 0`.
    pub joints: Joints,
    pub nested: bool,
}

impl Forward {
    /// Tip position `P`.
    #[must_use]
    pub fn tip_in_base(&self) -> Point3<f64> {
        Point3::from(self.base_from_tip.translation.vector)
    }
    /// Tip direction `z` (the camera's optical axis), a unit vector.
    #[must_use]
    pub fn tip_z_in_base(&self) -> Vector3<f64> {
        self.base_from_tip.rotation * Vector3::z()
    }
}

/// The nested distal segment's shape (spec section 3), with its derivatives
/// with respect to `u = theta_p` and `q_d`. Smooth through `theta_p = 0`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Nested {
    pub theta_d: f64,
    /// Backbone length of the exposed part, `s_d + q_d`.
    pub s_exposed: f64,
    /// Bending angle of the exposed part, `kappa_p (s_d + q_d)`.
    pub theta_exposed: f64,
    pub dtheta_exposed_du: f64,
    pub dtheta_exposed_dq: f64,
    pub ds_exposed_du: f64,
}

impl Nested {
    pub(crate) fn new(prox: &Segment, dist: &Segment, theta_p: f64, q_d_mm: f64) -> Self {
        let (lp, ld) = (prox.steerable_mm, dist.steerable_mm);
        let (dop, dod) = (prox.d_outer_mm(), dist.d_outer_mm());
        // R_p = L_p/theta_p - d_o,p; theta_d = L_d/(R_p + d_o,d), written
        // without the division by theta_p.
        let den = lp + (dod - dop) * theta_p;
        let theta_d = ld * theta_p / den;
        let dtheta_d_du = ld * lp / (den * den);
        let s_d = ld - dod * theta_d;
        let ds_d_du = -dod * dtheta_d_du;
        let sp = lp - dop * theta_p;
        let kappa = theta_p / sp;
        let dkappa_du = lp / (sp * sp);
        let s_exposed = s_d + q_d_mm;
        Self {
            theta_d,
            s_exposed,
            theta_exposed: kappa * s_exposed,
            dtheta_exposed_du: dkappa_du * s_exposed + kappa * ds_d_du,
            dtheta_exposed_dq: kappa,
            ds_exposed_du: ds_d_du,
        }
    }
}

/// One factor of the chain and its partial derivatives.
#[derive(Clone, Copy)]
struct Factor {
    rot: Matrix3<f64>,
    trans: Vector3<f64>,
    /// (joint index, d rot / d q, d trans / d q)
    partials: [(usize, Matrix3<f64>, Vector3<f64>); 2],
    n_partials: usize,
    /// `rot` is the identity (a `Tz`): products with it are skipped.
    translation_only: bool,
}

const NO_PARTIAL: (usize, Matrix3<f64>, Vector3<f64>) = (0, Matrix3::new(0., 0., 0., 0., 0., 0., 0., 0., 0.), Vector3::new(0., 0., 0.));

impl Factor {
    fn tz(len_mm: f64, joint: Option<usize>) -> Self {
        let mut f = Self {
            rot: Matrix3::identity(),
            trans: Vector3::new(0.0, 0.0, len_mm),
            partials: [NO_PARTIAL; 2],
            n_partials: 0,
            translation_only: true,
        };
        if let Some(j) = joint {
            f.partials[0] = (j, Matrix3::zeros(), Vector3::z());
            f.n_partials = 1;
        }
        f
    }

    fn rz(angle_rad: f64, joint: usize) -> Self {
        let (s, c) = angle_rad.sin_cos();
        Self {
            rot: Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
            trans: Vector3::zeros(),
            partials: [
                (joint, Matrix3::new(-s, -c, 0.0, c, -s, 0.0, 0.0, 0.0, 0.0), Vector3::zeros()),
                NO_PARTIAL,
            ],
            n_partials: 1,
            translation_only: false,
        }
    }

    /// An arc of angle `theta` and backbone length `s`; `dep` lists, per joint,
    /// `(joint, d theta / d q, d s / d q)`.
    fn arc(theta: f64, s: f64, dep: &[(usize, f64, f64)]) -> Self {
        let a = ArcShape::new(theta);
        let drot = a.rotation_derivative();
        let dtrans_dtheta = Vector3::new(s * a.df1, 0.0, s * a.df2);
        let dtrans_ds = Vector3::new(a.f1, 0.0, a.f2);
        let mut f = Self {
            rot: a.rotation(),
            trans: a.end_in_base(s),
            partials: [NO_PARTIAL; 2],
            n_partials: dep.len(),
            translation_only: false,
        };
        for (k, &(j, dth, ds)) in dep.iter().enumerate() {
            f.partials[k] = (j, drot * dth, dtrans_dtheta * dth + dtrans_ds * ds);
        }
        f
    }
}

/// The chain for one joint vector.
struct Chain {
    factors: [Factor; 7],
    len: usize,
    theta_p: f64,
    theta_d: f64,
    in_force: Joints,
    nested: bool,
}

impl Robot {
    fn chain(&self, j: &Joints) -> Chain {
        self.chain_in(j, j.is_nested())
    }

    /// The chain with the region chosen by the caller: the IK evaluates the
    /// nested branch up to and including `q_d = 0`, where it meets the free one.
    fn chain_in(&self, j: &Joints, nested: bool) -> Chain {
        use joint::*;
        let prox = &self.proximal;
        let dist = &self.distal;
        let theta_p = prox.theta_from_pull(j.d_p_mm);
        let cp = prox.pull_per_rad_mm();
        let s_p = prox.backbone_length_mm(theta_p);
        let filler = Factor::tz(0.0, None);
        let mut factors = [filler; 7];
        factors[0] = Factor::tz(j.q_p_mm, Some(Q_P));
        factors[1] = Factor::rz(j.phi_p_rad, PHI_P);
        factors[2] = Factor::arc(theta_p, s_p, &[(D_P, 1.0 / cp, -prox.d_outer_mm() / cp)]);
        let mut in_force = *j;
        let (len, theta_d, nested) = if nested {
            let n = Nested::new(prox, dist, theta_p, j.q_d_mm);
            factors[3] = Factor::arc(
                n.theta_exposed,
                n.s_exposed,
                &[
                    (D_P, n.dtheta_exposed_du / cp, n.ds_exposed_du / cp),
                    (Q_D, n.dtheta_exposed_dq, 1.0),
                ],
            );
            factors[4] = Factor::tz(self.tip_offset_mm, None);
            in_force.d_d_mm = dist.pull_from_theta(n.theta_d);
            in_force.phi_d_rad = 0.0;
            (5, n.theta_d, true)
        } else {
            let theta_d = dist.theta_from_pull(j.d_d_mm);
            let cd = dist.pull_per_rad_mm();
            factors[3] = Factor::tz(j.q_d_mm, Some(Q_D));
            factors[4] = Factor::rz(j.phi_d_rad, PHI_D);
            factors[5] = Factor::arc(
                theta_d,
                dist.backbone_length_mm(theta_d),
                &[(D_D, 1.0 / cd, -dist.d_outer_mm() / cd)],
            );
            factors[6] = Factor::tz(self.tip_offset_mm, None);
            (7, theta_d, false)
        };
        Chain {
            factors,
            len,
            theta_p,
            theta_d,
            in_force,
            nested,
        }
    }

    /// Forward kinematics. Joints outside their ranges are evaluated as given
    /// (the model is defined there); range checks belong to the caller.
    #[must_use]
    pub fn forward(&self, joints: &Joints) -> Forward {
        let chain = self.chain(joints);
        let mut rot = Matrix3::identity();
        let mut pos = Vector3::zeros();
        for f in &chain.factors[..chain.len] {
            pos += rot * f.trans;
            if !f.translation_only {
                rot *= f.rot;
            }
        }
        Forward {
            base_from_tip: isometry(rot, pos),
            theta_p_rad: chain.theta_p,
            theta_d_rad: chain.theta_d,
            joints: chain.in_force,
            nested: chain.nested,
        }
    }

    /// Tip position, tip direction and the 6x6 Jacobian `d(P, z)/dQ` in one
    /// pass. In the nested region the columns of `d_d` and `phi_d` are zero:
    /// those joints are not free there.
    #[must_use]
    pub fn forward_with_jacobian(&self, joints: &Joints) -> (Vector3<f64>, Vector3<f64>, Matrix6<f64>) {
        self.forward_with_jacobian_in(joints, joints.is_nested())
    }

    pub(crate) fn forward_with_jacobian_in(&self, joints: &Joints, nested: bool) -> (Vector3<f64>, Vector3<f64>, Matrix6<f64>) {
        let chain = self.chain_in(joints, nested);
        let n = chain.len;
        // Suffix: position and z axis of factors k.. expressed in the frame
        // before factor k.
        let mut suffix_p = [Vector3::zeros(); 8];
        let mut suffix_z = [Vector3::z(); 8];
        for k in (0..n).rev() {
            let f = &chain.factors[k];
            if f.translation_only {
                suffix_p[k] = suffix_p[k + 1] + f.trans;
                suffix_z[k] = suffix_z[k + 1];
            } else {
                suffix_p[k] = f.rot * suffix_p[k + 1] + f.trans;
                suffix_z[k] = f.rot * suffix_z[k + 1];
            }
        }
        let mut jac = Matrix6::zeros();
        let mut prefix = Matrix3::identity();
        for k in 0..n {
            let f = &chain.factors[k];
            for &(j, drot, dtrans) in &f.partials[..f.n_partials] {
                let (dp, dz) = if f.translation_only {
                    (prefix * dtrans, Vector3::zeros())
                } else {
                    (prefix * (drot * suffix_p[k + 1] + dtrans), prefix * (drot * suffix_z[k + 1]))
                };
                for r in 0..3 {
                    jac[(r, j)] += dp[r];
                    jac[(r + 3, j)] += dz[r];
                }
            }
            if !f.translation_only {
                prefix *= f.rot;
            }
        }
        (suffix_p[0], suffix_z[0], jac)
    }

    /// The task Jacobian and what it says about singularity.
    #[must_use]
    pub fn jacobian(&self, joints: &Joints) -> TaskJacobian {
        let (_, _, jac) = self.forward_with_jacobian(joints);
        TaskJacobian::new(jac, joints.is_nested())
    }

    /// The backbone from the base-frame origin to the tip, sampled at most
    /// `max_spacing_mm` apart, with the frame at each sample (z along the
    /// tangent), for drawing a swept tube and for collision checks.
    #[must_use]
    pub fn backbone(&self, joints: &Joints, max_spacing_mm: f64) -> Vec<BackbonePoint> {
        let spacing = if max_spacing_mm.is_finite() && max_spacing_mm > 1e-3 {
            max_spacing_mm
        } else {
            1e-3
        };
        let chain = self.chain(joints);
        let mut out = Vec::with_capacity(64);
        let mut rot = Matrix3::identity();
        let mut pos = Vector3::zeros();
        let mut arc_mm = 0.0;
        let push = |out: &mut Vec<BackbonePoint>, rot: &Matrix3<f64>, pos: &Vector3<f64>, arc_mm: f64, section| {
            out.push(BackbonePoint {
                section,
                arc_mm,
                base_from_point: isometry(*rot, *pos),
            });
        };
        push(&mut out, &rot, &pos, 0.0, Section::Proximal);
        // Straight pieces and arcs, with their section; the arc parameters
        // come from the chain so the polyline ends exactly at the FK tip.
        let prox = &self.proximal;
        let dist = &self.distal;
        let theta_p = chain.theta_p;
        let s_p = prox.backbone_length_mm(theta_p);
        let mut pieces: [(Piece, Section); 5] = [(Piece::Straight(0.0), Section::Tool); 5];
        // shaft exit and proximal arc, then the distal part of each region
        pieces[0] = (Piece::Straight(joints.q_p_mm), Section::Proximal);
        pieces[1] = (
            Piece::Arc {
                phi: joints.phi_p_rad,
                theta: theta_p,
                s: s_p,
            },
            Section::Proximal,
        );
        let np;
        if chain.nested {
            let n = Nested::new(prox, dist, theta_p, joints.q_d_mm);
            pieces[2] = (
                Piece::Arc {
                    phi: 0.0,
                    theta: n.theta_exposed,
                    s: n.s_exposed,
                },
                Section::Distal,
            );
            pieces[3] = (Piece::Straight(self.tip_offset_mm), Section::Tool);
            np = 4;
        } else {
            let theta_d = chain.theta_d;
            pieces[2] = (Piece::Straight(joints.q_d_mm), Section::Distal);
            pieces[3] = (
                Piece::Arc {
                    phi: joints.phi_d_rad,
                    theta: theta_d,
                    s: dist.backbone_length_mm(theta_d),
                },
                Section::Distal,
            );
            pieces[4] = (Piece::Straight(self.tip_offset_mm), Section::Tool);
            np = 5;
        }
        for &(piece, section) in &pieces[..np] {
            match piece {
                Piece::Straight(len) => {
                    if len.abs() < 1e-12 {
                        continue;
                    }
                    let steps = (len.abs() / spacing).ceil().max(1.0) as usize;
                    let axis = rot * Vector3::z();
                    let start = pos;
                    for i in 1..=steps {
                        let f = i as f64 / steps as f64;
                        push(&mut out, &rot, &(start + axis * (len * f)), arc_mm + len.abs() * f, section);
                    }
                    pos = start + axis * len;
                    arc_mm += len.abs();
                }
                Piece::Arc { phi, theta, s } => {
                    let rz = *Rotation3::from_axis_angle(&Vector3::z_axis(), phi).matrix();
                    let base_rot = rot * rz;
                    let steps = (s.abs() / spacing).ceil().max(1.0) as usize;
                    for i in 1..=steps {
                        let f = i as f64 / steps as f64;
                        let a = ArcShape::new(theta * f);
                        let p = pos + base_rot * a.end_in_base(s * f);
                        let r = base_rot * a.rotation();
                        push(&mut out, &r, &p, arc_mm + s.abs() * f, section);
                    }
                    let a = ArcShape::new(theta);
                    pos += base_rot * a.end_in_base(s);
                    rot = base_rot * a.rotation();
                    arc_mm += s.abs();
                }
            }
        }
        out
    }
}

#[derive(Clone, Copy)]
enum Piece {
    Straight(f64),
    Arc { phi: f64, theta: f64, s: f64 },
}

/// Which tube a backbone sample belongs to (for colour and diameter).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Section {
    Proximal,
    Distal,
    /// The optional tool beyond the tip disk.
    Tool,
}

/// One sample of the backbone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackbonePoint {
    pub section: Section,
    /// Arc length from the base-frame origin.
    pub arc_mm: f64,
    /// The frame at the sample, z along the backbone's tangent.
    pub base_from_point: Isometry3<f64>,
}

fn isometry(rot: Matrix3<f64>, pos: Vector3<f64>) -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(rot);
    Isometry3::from_parts(Translation3::from(pos), UnitQuaternion::from_rotation_matrix(&r))
}

/// Condition number above which a configuration is flagged singular.
pub const SINGULAR_CONDITION: f64 = 1e6;

/// The task Jacobian `d(P, z)/dQ` (rows: P in mm, then z; columns: joints in
/// [`Joints::to_vector`] order) and its singularity figures.
///
/// The direction `z` is a unit vector, so the task has five dimensions
/// (3 position + 2 direction); in the nested region four joints are free.
/// The rank counts singular values above `1e-9` of the largest; the condition
/// number is the largest over the smallest of the `expected_rank` leading
/// ones (infinite at a rank loss). Mixed units (mm, rad) enter as they are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskJacobian {
    pub matrix: Matrix6<f64>,
    pub singular_values: Vector6<f64>,
    pub rank: usize,
    pub expected_rank: usize,
    pub condition: f64,
    pub singular: bool,
}

impl TaskJacobian {
    #[must_use]
    pub fn new(matrix: Matrix6<f64>, nested: bool) -> Self {
        // nalgebra's SVD iterates until convergence when not bounded, and a
        // non-finite matrix never converges: bounded, and a failure is a
        // rank of zero (singular).
        let mut sv = if matrix.iter().all(|x| x.is_finite()) {
            nalgebra::linalg::SVD::try_new(matrix, false, false, f64::EPSILON, 1000).map_or_else(Vector6::zeros, |svd| svd.singular_values)
        } else {
            Vector6::zeros()
        };
        sv.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
        let expected_rank = if nested { 4 } else { 5 };
        let top = sv[0];
        let rank = sv.iter().filter(|&&s| s > 1e-9 * top && s > 0.0).count();
        let low = sv[expected_rank - 1];
        let condition = if low > 1e-9 * top && low > 0.0 { top / low } else { f64::INFINITY };
        Self {
            matrix,
            singular_values: sv,
            rank,
            expected_rank,
            condition,
            singular: rank < expected_rank || condition > SINGULAR_CONDITION,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> Robot {
        Robot::default()
    }

    #[test]
    fn spec_check_values() {
        let r = robot();
        let f = r.forward(&Joints::default());
        assert!((f.tip_in_base() - Point3::new(0.0, 0.0, 50.0)).norm() < 1e-12);
        assert!((f.tip_z_in_base() - Vector3::z()).norm() < 1e-15);

        let j = Joints {
            d_p_mm: r.joints.d_p_mm.max,
            ..Joints::default()
        };
        let f = r.forward(&j);
        let p = f.tip_in_base();
        assert!((p - Point3::new(26.99368, 0.0, 37.88814)).norm() < 1e-5, "{p}");
        let z = f.tip_z_in_base();
        assert!((z - Vector3::new(0.76604, 0.0, 0.64279)).norm() < 1e-5, "{z}");
        assert!((f.theta_p_rad - 50f64.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn bending_direction_follows_phi() {
        let r = robot();
        for phi in [0.3, 1.2, -2.0, 3.0] {
            let j = Joints {
                d_p_mm: 1.0,
                phi_p_rad: phi,
                ..Joints::default()
            };
            let p = r.forward(&j).tip_in_base();
            let az = p.y.atan2(p.x);
            assert!((az - phi).abs() < 1e-12, "{az} vs {phi}");
        }
    }

    #[test]
    fn nested_reports_forced_joints_and_shares_the_circle() {
        let r = robot();
        let j = Joints {
            d_p_mm: 2.0,
            q_d_mm: -3.0,
            d_d_mm: 0.7,
            phi_d_rad: 1.0,
            ..Joints::default()
        };
        let f = r.forward(&j);
        assert!(f.nested);
        assert_eq!(f.joints.phi_d_rad, 0.0);
        // Same backbone radius for both segments.
        let tp = r.proximal.theta_from_pull(2.0);
        let rp = r.proximal.backbone_length_mm(tp) / tp;
        let td = f.theta_d_rad;
        let rd = r.distal.backbone_length_mm(td) / td;
        assert!((rp - rd).abs() < 1e-12);
        assert!((r.distal.pull_from_theta(td) - f.joints.d_d_mm).abs() < 1e-15);
        // The tip lies on the proximal circle: distance to its centre is R_p.
        let centre = Vector3::new(rp, 0.0, 0.0);
        assert!(((f.tip_in_base().coords - centre).norm() - rp).abs() < 1e-9);
    }

    #[test]
    fn backbone_ends_at_the_tip_with_the_tip_frame() {
        let r = robot();
        for j in [
            Joints::default(),
            Joints {
                q_p_mm: 4.0,
                d_p_mm: 1.5,
                phi_p_rad: 0.4,
                q_d_mm: 3.0,
                d_d_mm: 1.0,
                phi_d_rad: -1.0,
            },
            Joints {
                q_p_mm: 2.0,
                d_p_mm: 2.5,
                phi_p_rad: -2.4,
                q_d_mm: -4.0,
                d_d_mm: 0.0,
                phi_d_rad: 0.0,
            },
        ] {
            let bb = r.backbone(&j, 0.5);
            let last = bb.last().unwrap();
            let f = r.forward(&j);
            assert!((last.base_from_point.translation.vector - f.base_from_tip.translation.vector).norm() < 1e-12);
            assert!(last.base_from_point.rotation.angle_to(&f.base_from_tip.rotation) < 1e-12);
            for w in bb.windows(2) {
                let d = (w[1].base_from_point.translation.vector - w[0].base_from_point.translation.vector).norm();
                assert!(d <= 0.5 + 1e-9);
                assert!(w[1].arc_mm >= w[0].arc_mm);
            }
        }
    }

    #[test]
    fn straight_segment_is_singular() {
        let r = robot();
        let jac = r.jacobian(&Joints::default());
        assert!(jac.singular);
        assert!(jac.rank < 5);
        let bent = r.jacobian(&Joints {
            q_p_mm: 5.0,
            d_p_mm: 1.0,
            phi_p_rad: 0.3,
            q_d_mm: 2.0,
            d_d_mm: 1.2,
            phi_d_rad: 0.8,
        });
        assert!(!bent.singular, "{bent:?}");
        assert_eq!(bent.rank, 5);
        assert!(bent.condition.is_finite());
    }
}

//! The vessel phantom of demo mode (`assets/phantom.toml`): a lumen made of
//! straight round-ended tubes, and a clot in it.
//!
//! Two distances to the wall. The *clearance bound* is what the simulated
//! endoscope's shader computes too (`shaders/endoscope.wgsl` marches the
//! same function): `max_i (r_i - d_i)`, with `d_i` a point's distance to
//! vessel `i`'s axis segment. Inside the lumen it is positive, and it never
//! exceeds the true distance to the wall (a ball of that radius lies inside
//! one vessel), which suits a ray march; it equals it wherever one vessel
//! alone is nearest, and underestimates near the rim of a branch opening,
//! where the walls of two vessels meet at an edge standing into the lumen
//! (by 0.5 mm for a tube passing the rim of the demo phantom's 9 mm branch).
//! The *wall distance* ([`Phantom::wall_distance_mm`]) is the true one,
//! within 0.05 mm: the nearest point of the wall lies either at the foot of
//! one vessel's wall where no other vessel covers it, or on a rim, and the
//! rims are traced once when the phantom is built. The tube's clearance
//! ([`Phantom::clearance`], contact warnings, the tour's plan) uses it.

use crate::config::ConfigError;
use crate::kinematics::{BackbonePoint, Section};
use nalgebra::{Point3, Vector3};
use serde::Deserialize;

/// The phantom the project ships (`assets/phantom.toml`), built in.
pub const DEFAULT_PHANTOM_TOML: &str = include_str!("../../assets/phantom.toml");

/// One vessel: the points within `radius_mm` of the segment `from`–`to`.
#[derive(Debug, Clone, PartialEq)]
pub struct Vessel {
    pub name: String,
    pub from_in_base: Point3<f64>,
    pub to_in_base: Point3<f64>,
    pub radius_mm: f64,
}

/// The distance from `p` to the segment from `a` to `b` (a point when they
/// coincide), mm.
#[must_use]
pub fn point_to_segment_mm(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + ab * t)).norm()
}

impl Vessel {
    /// Distance from `p` to the axis segment.
    #[must_use]
    pub fn axis_distance_mm(&self, p: &Point3<f64>) -> f64 {
        point_to_segment_mm(p, &self.from_in_base, &self.to_in_base)
    }

    /// Unit direction of the axis.
    #[must_use]
    pub fn direction(&self) -> Vector3<f64> {
        (self.to_in_base - self.from_in_base).normalize()
    }
}

/// A spherical clot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clot {
    pub center_in_base: Point3<f64>,
    pub radius_mm: f64,
}

/// What a ray from the tip camera meets first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    Wall,
    Clot,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub distance_mm: f64,
    pub surface: Surface,
}

/// The smallest gap between the tube's surface and the wall along a
/// backbone, and where it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    /// Wall clearance minus the tube's radius at the closest point; below
    /// zero the tube touches (or would pass through) the wall.
    pub gap_mm: f64,
    pub arc_mm: f64,
    pub section: Section,
    pub point_in_base: Point3<f64>,
}

impl Clearance {
    #[must_use]
    pub fn contact(&self) -> bool {
        self.gap_mm < 0.0
    }
}

/// The phantom.
#[derive(Debug, Clone, PartialEq)]
pub struct Phantom {
    /// Read-only after construction: the rims are traced from them.
    pub vessels: Vec<Vessel>,
    pub clot: Option<Clot>,
    rims: Vec<Rim>,
}

/// Where the walls of two vessels meet, outside every other vessel: points
/// at most [`RIM_STEP_MM`] apart along it, and a sphere holding them all.
#[derive(Debug, Clone, PartialEq)]
struct Rim {
    points: Vec<Point3<f64>>,
    centre: Point3<f64>,
    radius_mm: f64,
}

/// The rims' sampling, mm: a point of a rim lies within this of a sample,
/// so a distance to the samples overestimates the one to the rim by at
/// most this much, and [`Phantom::wall_distance_mm`] takes it off.
const RIM_STEP_MM: f64 = 0.05;

/// A vessel's wall as a surface: `s` along a meridian (the start cap from
/// `-pi r / 2`, the cylinder from 0 to the length `L`, the end cap up to
/// `L + pi r / 2`), `theta` around the axis.
struct WallChart {
    from: Point3<f64>,
    axis: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    length_mm: f64,
    radius_mm: f64,
}

impl WallChart {
    fn new(v: &Vessel) -> Self {
        let axis = v.direction();
        let helper = if axis.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let e1 = axis.cross(&helper).normalize();
        let e2 = axis.cross(&e1);
        Self {
            from: v.from_in_base,
            axis,
            e1,
            e2,
            length_mm: (v.to_in_base - v.from_in_base).norm(),
            radius_mm: v.radius_mm,
        }
    }

    fn s_range(&self) -> (f64, f64) {
        let cap = std::f64::consts::FRAC_PI_2 * self.radius_mm;
        (-cap, self.length_mm + cap)
    }

    fn point(&self, s: f64, theta: f64) -> Point3<f64> {
        let r = self.radius_mm;
        let radial = self.e1 * theta.cos() + self.e2 * theta.sin();
        let (centre, along) = if s < 0.0 {
            (0.0, s / r)
        } else if s > self.length_mm {
            (self.length_mm, (s - self.length_mm) / r)
        } else {
            return self.from + self.axis * s + radial * r;
        };
        self.from + self.axis * (centre + r * along.sin()) + radial * (r * along.cos())
    }
}

/// The rim of vessels `i` and `j` (traced on the narrower one's wall), or
/// none when their walls do not meet outside the other vessels.
fn trace_rim(vessels: &[Vessel], i: usize, j: usize) -> Option<Rim> {
    let (a, b) = (vessels.get(i)?, vessels.get(j)?);
    let (on, other) = if a.radius_mm <= b.radius_mm { (a, b) } else { (b, a) };
    // walls that cannot meet: axes further apart than the radii together
    let gap = segment_distance(&on.from_in_base, &on.to_in_base, &other.from_in_base, &other.to_in_base);
    if gap > on.radius_mm + other.radius_mm {
        return None;
    }
    let chart = WallChart::new(on);
    let g = |s: f64, t: f64| other.axis_distance_mm(&chart.point(s, t)) - other.radius_mm;
    let root = |mut lo: f64, mut hi: f64, f: &dyn Fn(f64) -> f64| {
        let below = f(lo) < 0.0;
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if (f(mid) < 0.0) == below {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    };
    let (s0, s1) = chart.s_range();
    let n_theta = ((std::f64::consts::TAU * on.radius_mm / RIM_STEP_MM).ceil() as usize).max(8);
    let n_s = (((s1 - s0) / RIM_STEP_MM).ceil() as usize).max(8);
    let mut points = Vec::new();
    // along each meridian (a coarse scan, then bisection at each crossing)
    let coarse_s = (((s1 - s0) / 0.25).ceil() as usize).max(8);
    for k in 0..n_theta {
        let t = std::f64::consts::TAU * k as f64 / n_theta as f64;
        let f = |s: f64| g(s, t);
        for m in 0..coarse_s {
            let (lo, hi) = (
                s0 + (s1 - s0) * m as f64 / coarse_s as f64,
                s0 + (s1 - s0) * (m + 1) as f64 / coarse_s as f64,
            );
            if (f(lo) < 0.0) != (f(hi) < 0.0) {
                points.push(chart.point(root(lo, hi, &f), t));
            }
        }
    }
    // and around each parallel, where a rim runs along the meridians
    let coarse_t = ((std::f64::consts::TAU * on.radius_mm / 0.25).ceil() as usize).max(8);
    for m in 0..=n_s {
        let s = s0 + (s1 - s0) * m as f64 / n_s as f64;
        let f = |t: f64| g(s, t);
        for k in 0..coarse_t {
            let (lo, hi) = (
                std::f64::consts::TAU * k as f64 / coarse_t as f64,
                std::f64::consts::TAU * (k + 1) as f64 / coarse_t as f64,
            );
            if (f(lo) < 0.0) != (f(hi) < 0.0) {
                points.push(chart.point(s, root(lo, hi, &f)));
            }
        }
    }
    // only where no third vessel covers it is it wall
    points.retain(|q| {
        vessels
            .iter()
            .enumerate()
            .all(|(k, v)| k == i || k == j || v.axis_distance_mm(q) >= v.radius_mm - 1e-9)
    });
    if points.is_empty() {
        return None;
    }
    let centre = Point3::from(points.iter().map(|q| q.coords).sum::<Vector3<f64>>() / points.len() as f64);
    let radius_mm = points.iter().map(|q| (q - centre).norm()).fold(0.0, f64::max);
    Some(Rim { points, centre, radius_mm })
}

/// The shortest distance between segments `p0 p1` and `q0 q1` (sampled
/// finely enough to tell whether two vessels may meet: within 0.1 mm).
fn segment_distance(p0: &Point3<f64>, p1: &Point3<f64>, q0: &Point3<f64>, q1: &Point3<f64>) -> f64 {
    let q = Vessel {
        name: String::new(),
        from_in_base: *q0,
        to_in_base: *q1,
        radius_mm: 0.0,
    };
    let n = (((p1 - p0).norm() / 0.1).ceil() as usize).max(1);
    (0..=n)
        .map(|k| q.axis_distance_mm(&(p0 + (p1 - p0) * (k as f64 / n as f64))))
        .fold(f64::INFINITY, f64::min)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPhantom {
    version: u32,
    vessel: Vec<RawVessel>,
    clot: Option<RawClot>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVessel {
    name: String,
    from_mm: [f64; 3],
    to_mm: [f64; 3],
    diameter_mm: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClot {
    center_mm: [f64; 3],
    diameter_mm: f64,
}

fn invalid(field: String, value: impl std::fmt::Display, allowed: &str) -> ConfigError {
    ConfigError::Invalid {
        field,
        value: crate::config::shown(&value.to_string()),
        allowed: allowed.to_owned(),
    }
}

fn point(field: String, p: [f64; 3]) -> Result<Point3<f64>, ConfigError> {
    if p.iter().all(|c| c.is_finite() && c.abs() <= 1000.0) {
        Ok(Point3::from(p))
    } else {
        Err(invalid(field, format!("{p:?}"), "finite coordinates within +-1000 mm"))
    }
}

fn diameter(field: String, d: f64) -> Result<f64, ConfigError> {
    if d.is_finite() && d > 0.5 && d <= 100.0 {
        Ok(d / 2.0)
    } else {
        Err(invalid(field, d, "(0.5, 100] mm"))
    }
}

/// Most vessels a phantom may have (the shader's fixed array).
pub const MAX_VESSELS: usize = 8;

impl Default for Phantom {
    /// The shipped phantom (parsed and its rims traced once a process).
    fn default() -> Self {
        static SHIPPED: std::sync::LazyLock<Phantom> =
            std::sync::LazyLock::new(|| Phantom::from_toml_str(DEFAULT_PHANTOM_TOML).expect("the shipped assets/phantom.toml is valid"));
        SHIPPED.clone()
    }
}

impl Phantom {
    /// A phantom of these vessels (at most [`MAX_VESSELS`]) and clot, its
    /// rims traced (a few milliseconds a pair of vessels that meet).
    #[must_use]
    pub fn new(vessels: Vec<Vessel>, clot: Option<Clot>) -> Self {
        let mut rims = Vec::new();
        for i in 0..vessels.len() {
            for j in i + 1..vessels.len() {
                rims.extend(trace_rim(&vessels, i, j));
            }
        }
        Self { vessels, clot, rims }
    }

    /// The true distance from `p` to the wall inside the lumen (within
    /// 0.05 mm, never more than it), where [`Self::wall_clearance_mm`] may
    /// say less near a rim; outside the lumen the same as that, negative.
    #[must_use]
    pub fn wall_distance_mm(&self, p: &Point3<f64>) -> f64 {
        let bound = self.wall_clearance_mm(p);
        if bound <= 0.0 {
            return bound;
        }
        let mut best = f64::INFINITY;
        // the foot of each vessel's wall, where no other vessel covers it
        for (i, v) in self.vessels.iter().enumerate() {
            let ab = v.to_in_base - v.from_in_base;
            let t = ((p - v.from_in_base).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
            let on_axis = v.from_in_base + ab * t;
            let d = (p - on_axis).norm();
            let gap = (v.radius_mm - d).abs();
            if gap >= best {
                continue;
            }
            // on the axis every point of a circle is a foot: taken as is
            // (less than the truth at worst)
            let covered = d > 1e-9 && {
                let foot = on_axis + (p - on_axis) * (v.radius_mm / d);
                self.vessels
                    .iter()
                    .enumerate()
                    .any(|(k, w)| k != i && w.axis_distance_mm(&foot) < w.radius_mm - 1e-9)
            };
            if !covered {
                best = gap;
            }
        }
        // the rims
        for rim in &self.rims {
            if (p - rim.centre).norm() - rim.radius_mm - RIM_STEP_MM >= best {
                continue;
            }
            for q in &rim.points {
                best = best.min((p - q).norm() - RIM_STEP_MM);
            }
        }
        best.max(bound)
    }
    /// Parses and validates a phantom description.
    ///
    /// # Errors
    /// [`ConfigError::Parse`] for text that is not a phantom, or
    /// [`ConfigError::Invalid`] naming the first bad field: a coordinate or
    /// diameter out of range, a vessel of zero length, more than
    /// [`MAX_VESSELS`] vessels, a robot base (the origin) outside the lumen,
    /// a clot outside it.
    #[cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))] // outside input
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let raw: RawPhantom = toml::from_str(text).map_err(|e| ConfigError::Parse(crate::calibration::toml_error(text, &e)))?;
        if raw.version != 1 {
            return Err(invalid("version".into(), raw.version, "1"));
        }
        if raw.vessel.is_empty() || raw.vessel.len() > MAX_VESSELS {
            return Err(invalid("vessel".into(), format!("{} vessels", raw.vessel.len()), "1 to 8 vessels"));
        }
        let mut vessels = Vec::new();
        for (k, v) in raw.vessel.iter().enumerate() {
            let from = point(format!("vessel[{k}].from_mm"), v.from_mm)?;
            let to = point(format!("vessel[{k}].to_mm"), v.to_mm)?;
            if (to - from).norm() < 1.0 {
                return Err(invalid(
                    format!("vessel[{k}].to_mm"),
                    format!("{:?}", v.to_mm),
                    "at least 1 mm from from_mm",
                ));
            }
            if v.name.chars().count() > 64 {
                return Err(invalid(
                    format!("vessel[{k}].name"),
                    format!("{} characters", v.name.chars().count()),
                    "at most 64 characters",
                ));
            }
            vessels.push(Vessel {
                name: v.name.clone(),
                from_in_base: from,
                to_in_base: to,
                radius_mm: diameter(format!("vessel[{k}].diameter_mm"), v.diameter_mm)?,
            });
        }
        let clot = match &raw.clot {
            None => None,
            Some(c) => Some(Clot {
                center_in_base: point("clot.center_mm".into(), c.center_mm)?,
                radius_mm: diameter("clot.diameter_mm".into(), c.diameter_mm)?,
            }),
        };
        let phantom = Self::new(vessels, clot);
        if phantom.wall_clearance_mm(&Point3::origin()) <= 0.0 {
            return Err(invalid("vessel".into(), "the robot base (0, 0, 0)", "inside a vessel"));
        }
        if let Some(c) = &phantom.clot
            && phantom.wall_clearance_mm(&c.center_in_base) <= 0.0
        {
            return Err(invalid(
                "clot.center_mm".into(),
                format!("{:?}", c.center_in_base.coords.as_slice()),
                "inside a vessel",
            ));
        }
        Ok(phantom)
    }

    /// Lower bound of the distance from `p` to the wall: positive inside the
    /// lumen, negative outside (see the module documentation).
    #[must_use]
    pub fn wall_clearance_mm(&self, p: &Point3<f64>) -> f64 {
        self.vessels
            .iter()
            .map(|v| v.radius_mm - v.axis_distance_mm(p))
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// Distance from `p` to the clot's surface (negative inside it); infinite
    /// with no clot.
    #[must_use]
    pub fn clot_distance_mm(&self, p: &Point3<f64>) -> f64 {
        self.clot.map_or(f64::INFINITY, |c| (p - c.center_in_base).norm() - c.radius_mm)
    }

    /// Free space around `p`: the smaller of wall clearance and clot distance.
    #[must_use]
    pub fn free_mm(&self, p: &Point3<f64>) -> f64 {
        self.wall_clearance_mm(p).min(self.clot_distance_mm(p))
    }

    /// The first surface along a ray from `origin` (inside the lumen) in the
    /// unit direction `dir`, within `max_mm`: sphere tracing on
    /// [`Self::free_mm`], the same march as the endoscope shader. `None` when
    /// nothing is met, or when `origin` is not in free space.
    #[must_use]
    pub fn ray_cast(&self, origin: &Point3<f64>, dir: &Vector3<f64>, max_mm: f64) -> Option<Hit> {
        const EPS_MM: f64 = 0.01;
        if self.free_mm(origin) <= 0.0 {
            return None;
        }
        let mut t = 0.0;
        for _ in 0..512 {
            let p = origin + dir * t;
            let s = self.free_mm(&p);
            if s < EPS_MM {
                let surface = if self.clot_distance_mm(&p) < self.wall_clearance_mm(&p) {
                    Surface::Clot
                } else {
                    Surface::Wall
                };
                return Some(Hit { distance_mm: t, surface });
            }
            t += s;
            if t > max_mm {
                return None;
            }
        }
        None
    }

    /// The backbone point whose tube surface comes closest to the wall
    /// (its [`Self::wall_distance_mm`]). `radius_mm` gives the tube's outer
    /// radius per section.
    #[must_use]
    pub fn clearance(&self, backbone: &[BackbonePoint], radius_mm: impl Fn(Section) -> f64) -> Option<Clearance> {
        backbone
            .iter()
            .map(|b| {
                let p = Point3::from(b.base_from_point.translation.vector);
                Clearance {
                    gap_mm: self.wall_distance_mm(&p) - radius_mm(b.section),
                    arc_mm: b.arc_mm,
                    section: b.section,
                    point_in_base: p,
                }
            })
            .min_by(|a, b| a.gap_mm.total_cmp(&b.gap_mm))
    }

    /// Angle between a vessel and the first vessel (the main branch), degrees.
    #[must_use]
    pub fn branch_angle_deg(&self, k: usize) -> f64 {
        self.vessels[k].direction().angle(&self.vessels[0].direction()).to_degrees()
    }

    /// Where vessel `k`'s axis leaves the main branch's wall (the centre of
    /// its opening as seen from the main lumen), if it does.
    #[must_use]
    pub fn opening_in_base(&self, k: usize) -> Option<Point3<f64>> {
        let (main, v) = (&self.vessels[0], &self.vessels[k]);
        let d = v.direction();
        let len = (v.to_in_base - v.from_in_base).norm();
        // bisection on the main branch's clearance along the branch axis
        let outside = |t: f64| main.axis_distance_mm(&(v.from_in_base + d * t)) > main.radius_mm;
        if outside(0.0) || !outside(len) {
            return None;
        }
        let (mut lo, mut hi) = (0.0, len);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if outside(mid) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(v.from_in_base + d * lo)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_phantom_is_the_papers_model() {
        let p = Phantom::default();
        assert_eq!(p.vessels.len(), 4);
        assert!((p.vessels[0].radius_mm * 2.0 - 25.0).abs() < 1e-12);
        let diameters: Vec<f64> = p.vessels[1..].iter().map(|v| v.radius_mm * 2.0).collect();
        assert!(diameters.contains(&9.0) && diameters.contains(&6.0), "{diameters:?}");
        for k in 1..p.vessels.len() {
            let a = p.branch_angle_deg(k);
            assert!((70.0 - 1e-3..=80.0 + 1e-3).contains(&a), "branch {k}: {a} deg");
            assert!(p.opening_in_base(k).is_some(), "branch {k} opens into the main branch");
        }
        let clot = p.clot.expect("a clot to reach");
        assert!(p.wall_clearance_mm(&clot.center_in_base) > 0.0);
    }

    #[test]
    fn clearance_is_exact_on_one_vessel_and_a_lower_bound_everywhere() {
        let p = Phantom::default();
        // on the main axis, away from every branch: the wall is 12.5 mm away
        assert!((p.wall_clearance_mm(&Point3::new(0.0, 0.0, 10.0)) - 12.5).abs() < 1e-12);
        // 2 mm off axis towards -x at z = 10
        assert!((p.wall_clearance_mm(&Point3::new(-2.0, 0.0, 10.0)) - 10.5).abs() < 1e-12);
        // a lower bound: no wall point lies within the clearance, checked by
        // rays in many directions from points inside the lumen
        let mut rng = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut checked = 0;
        while checked < 200 {
            let q = Point3::new(next() * 50.0 - 25.0, next() * 50.0 - 25.0, next() * 100.0 - 10.0);
            let c = p.wall_clearance_mm(&q);
            if c <= 0.0 {
                continue;
            }
            checked += 1;
            for _ in 0..20 {
                let d = Vector3::new(next() - 0.5, next() - 0.5, next() - 0.5).normalize();
                // the point at distance c along d is still inside the lumen
                assert!(p.wall_clearance_mm(&(q + d * c * 0.999)) > 0.0, "{q:?} {d:?} {c}");
            }
        }
    }

    #[test]
    fn a_ray_up_the_main_axis_meets_the_far_end_and_one_sideways_meets_the_wall() {
        let p = Phantom {
            clot: None,
            ..Phantom::default()
        };
        let o = Point3::new(0.0, 0.0, 10.0);
        let up = p.ray_cast(&o, &Vector3::z(), 500.0).expect("the closed end");
        assert!((up.distance_mm - (95.0 + 12.5 - 10.0)).abs() < 0.05, "{up:?}");
        let side = p.ray_cast(&o, &-Vector3::x(), 500.0).expect("the wall");
        assert!((side.distance_mm - 12.5).abs() < 0.02, "{side:?}");
        assert_eq!(side.surface, Surface::Wall);
        // towards branch A's opening the ray goes deep into the branch
        let a = p.opening_in_base(1).unwrap();
        let into = p.ray_cast(&o, &(a - o).normalize(), 500.0).unwrap();
        assert!(into.distance_mm > (a - o).norm() + 5.0, "{into:?}");
    }

    /// The wall as a cloud: every vessel's wall sampled every 0.1 mm where
    /// no other vessel covers it (slow, independent of the feet and rims).
    fn wall_cloud(p: &Phantom, near: &Point3<f64>, within_mm: f64) -> Vec<Point3<f64>> {
        let mut cloud = Vec::new();
        for (i, v) in p.vessels.iter().enumerate() {
            let chart = WallChart::new(v);
            let (s0, s1) = chart.s_range();
            let n_s = ((s1 - s0) / 0.1).ceil() as usize;
            let n_t = (std::f64::consts::TAU * v.radius_mm / 0.1).ceil() as usize;
            for a in 0..=n_s {
                let s = s0 + (s1 - s0) * a as f64 / n_s as f64;
                // a whole parallel far away: skipped
                if (chart.point(s, 0.0) - near).norm() > within_mm + 2.0 * v.radius_mm {
                    continue;
                }
                for b in 0..n_t {
                    let q = chart.point(s, std::f64::consts::TAU * b as f64 / n_t as f64);
                    if (q - near).norm() <= within_mm
                        && p.vessels
                            .iter()
                            .enumerate()
                            .all(|(k, w)| k == i || w.axis_distance_mm(&q) >= w.radius_mm)
                    {
                        cloud.push(q);
                    }
                }
            }
        }
        cloud
    }

    #[test]
    fn the_wall_distance_is_the_true_one_near_every_branch_opening() {
        let p = Phantom::default();
        assert!(p.rims.len() >= 3, "each branch's opening into the main vessel: {}", p.rims.len());
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        let mut next = move || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 11) as f64 / (1u64 << 53) as f64
        };
        let (mut tested, mut under_bound, mut worst) = (0, 0, 0.0f64);
        for k in 1..p.vessels.len() {
            let rim_centre = p.opening_in_base(k).unwrap();
            for _ in 0..40 {
                // within 6 mm of the opening, inside the lumen
                let q = rim_centre + Vector3::new(next() - 0.5, next() - 0.5, next() - 0.5) * 12.0;
                let bound = p.wall_clearance_mm(&q);
                if bound <= 0.2 {
                    continue;
                }
                let exact = p.wall_distance_mm(&q);
                let cloud = wall_cloud(&p, &q, exact + 1.0);
                let truth = cloud.iter().map(|c| (c - q).norm()).fold(f64::INFINITY, f64::min);
                // the cloud's 0.1 mm spacing overestimates by 0.07 at most
                assert!(exact <= truth + 1e-9, "{q:?}: {exact} over the wall's {truth}");
                assert!(exact >= truth - 0.07 - RIM_STEP_MM, "{q:?}: {exact} under the wall's {truth}");
                assert!(exact >= bound - 1e-12);
                worst = worst.max(truth - exact);
                under_bound += usize::from(exact > bound + 0.05);
                tested += 1;
            }
        }
        assert!(tested >= 30, "{tested} points tested");
        assert!(under_bound >= 8, "the bound says less near a rim: {under_bound} points");
        eprintln!("{tested} points near the openings: within {worst:.3} mm of the sampled wall; the bound low at {under_bound}");
    }

    #[test]
    fn the_clot_is_seen_from_the_branch() {
        let p = Phantom::default();
        let c = p.clot.unwrap();
        let v = &p.vessels[3];
        let o = v.from_in_base + v.direction() * 5.0;
        let hit = p.ray_cast(&o, &(c.center_in_base - o).normalize(), 100.0).unwrap();
        assert_eq!(hit.surface, Surface::Clot);
        assert!((hit.distance_mm - ((c.center_in_base - o).norm() - c.radius_mm)).abs() < 0.02);
    }

    #[test]
    fn a_straight_tube_clears_the_wall_and_a_full_bend_touches_it() {
        use crate::kinematics::Joints;
        let robot = crate::Robot::default();
        let p = Phantom::default();
        let radius = |s: Section| match s {
            Section::Proximal => robot.proximal.diameter_mm() / 2.0,
            _ => robot.distal.diameter_mm() / 2.0,
        };
        let straight = p.clearance(&robot.backbone(&Joints::default(), 0.5), radius).unwrap();
        assert!((straight.gap_mm - (12.5 - 1.75)).abs() < 1e-9, "{straight:?}");
        assert!(!straight.contact());
        // both segments fully bent in the same plane, towards -y (no branch there)
        let bent = Joints {
            d_p_mm: robot.joints.d_p_mm.max,
            phi_p_rad: -std::f64::consts::FRAC_PI_2,
            d_d_mm: robot.joints.d_d_mm.max,
            phi_d_rad: -std::f64::consts::FRAC_PI_2,
            q_d_mm: 5.0,
            ..Joints::default()
        };
        let c = p.clearance(&robot.backbone(&bent, 0.5), radius).unwrap();
        assert!(c.contact(), "{c:?}");
    }

    #[test]
    fn the_clot_is_reachable_down_branch_c_without_touching_the_wall() {
        use crate::kinematics::Joints;
        let robot = crate::Robot::default();
        let p = Phantom::default();
        // the tour's pose at the clot (app/src/control/tour_plan.rs)
        let j = Joints {
            q_p_mm: 10.0,
            d_p_mm: 0.653,
            phi_p_rad: 1.745,
            q_d_mm: 9.828,
            d_d_mm: 1.305,
            phi_d_rad: 0.0,
        };
        let radius = |s: Section| if s == Section::Proximal { 1.75 } else { 1.45 };
        let c = p.clearance(&robot.backbone(&j, 0.5), radius).unwrap();
        assert!(c.gap_mm > 0.5, "{c:?}");
        let tip = robot.forward(&j).tip_in_base();
        let d = p.clot_distance_mm(&tip);
        assert!((3.0..4.0).contains(&d), "tip {tip:?} is {d} mm from the clot");
        assert!(p.vessels[3].axis_distance_mm(&tip) < p.vessels[3].radius_mm, "in branch C");
    }

    #[test]
    fn bad_phantoms_are_refused_with_the_field() {
        let bad = |from: &str, to: &str| {
            let text = DEFAULT_PHANTOM_TOML.replacen(from, to, 1);
            assert_ne!(text, DEFAULT_PHANTOM_TOML, "{from}");
            Phantom::from_toml_str(&text).unwrap_err().to_string()
        };
        assert!(bad("diameter_mm = 25.0", "diameter_mm = -1.0").contains("vessel[0].diameter_mm"));
        assert!(bad("from_mm = [0.0, 0.0, -30.0]", "from_mm = [0.0, 0.0, 20.0]").contains("robot base"));
        assert!(bad("center_mm = [-3.420, 19.397, 65.973]", "center_mm = [80.0, 0.0, 36.0]").contains("clot.center_mm"));
        assert!(bad("version = 1", "version = 2").contains("version"));
        assert!(bad("diameter_mm = 25.0", "diameter = 25.0").contains("unknown field"));
        assert!(Phantom::from_toml_str("not toml [").is_err());
    }
}

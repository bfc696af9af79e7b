//! The 3D view's geometry, built on the CPU from the kinematic model:
//! swept tubes at the real diameters, the measured ghost, grid, tip frame,
//! camera frustum, target and phantom, as vertices; the orbit camera and
//! the projection of a base-frame point. Knows neither egui nor wgpu: the
//! renderer is `scene_renderer`.

use bytemuck::{Pod, Zeroable};
use dissector_core::kinematics::{BackbonePoint, Section};
use dissector_core::phantom::point_to_segment_mm;
use nalgebra::{Isometry3, Matrix4, Perspective3, Point3, Vector3};

/// The view's background (linear RGBA).
pub const BACKGROUND: [f64; 4] = [0.07, 0.08, 0.10, 1.0];

#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable, PartialEq)]
pub struct Vertex {
    pub position: [f32; 3],
    pub normal: [f32; 3],
    pub color: [f32; 4],
}

/// An orbiting camera around a target point, in base-frame millimetres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbitCamera {
    pub target: Point3<f64>,
    /// Azimuth about base x (the handle mark, drawn up), radians.
    pub yaw: f64,
    pub pitch: f64,
    pub distance_mm: f64,
    pub fov_y_rad: f64,
}

impl Default for OrbitCamera {
    fn default() -> Self {
        Self {
            target: Point3::new(0.0, 0.0, 28.0),
            yaw: 0.35,
            pitch: 0.35,
            distance_mm: 150.0,
            fov_y_rad: 40f64.to_radians(),
        }
    }
}

impl OrbitCamera {
    /// Base x is "up" on screen (the handle's top mark).
    #[must_use]
    pub fn eye(&self) -> Point3<f64> {
        // spherical about the target, up = +x
        let dir = Vector3::new(
            self.pitch.sin(),
            self.yaw.cos() * self.pitch.cos(),
            self.yaw.sin() * self.pitch.cos(),
        );
        self.target + dir * self.distance_mm
    }

    /// Clip-from-base matrix for a viewport of `aspect` (w/h), wgpu depth 0..1.
    #[must_use]
    pub fn clip_from_base(&self, aspect: f64) -> Matrix4<f64> {
        let view = Isometry3::look_at_rh(&self.eye(), &self.target, &Vector3::x()).to_homogeneous();
        let proj = Perspective3::new(aspect.max(1e-3), self.fov_y_rad, 1.0, 2000.0).to_homogeneous();
        // OpenGL's z in -1..1 to wgpu's 0..1
        let gl_to_wgpu = Matrix4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 1.0);
        gl_to_wgpu * proj * view
    }

    pub fn orbit(&mut self, dx_px: f64, dy_px: f64) {
        self.yaw += dx_px * 0.01;
        self.pitch = (self.pitch + dy_px * 0.01).clamp(-1.5, 1.5);
    }

    pub fn zoom(&mut self, factor: f64) {
        self.distance_mm = (self.distance_mm * factor).clamp(20.0, 800.0);
    }

    /// Moves the target in the view plane.
    pub fn pan(&mut self, dx_px: f64, dy_px: f64) {
        let eye = self.eye();
        let fwd = (self.target - eye).normalize();
        let right = fwd.cross(&Vector3::x()).normalize();
        let up = right.cross(&fwd);
        let k = self.distance_mm * 0.0015;
        self.target += (-right * dx_px + up * dy_px) * k;
    }
}

/// What one frame draws.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scene {
    /// Opaque triangles.
    pub opaque: Vec<Vertex>,
    /// Translucent triangles (the measured ghost, the workspace), drawn after,
    /// without writing depth.
    pub translucent: Vec<Vertex>,
    /// Line segments, pairs of vertices.
    pub lines: Vec<Vertex>,
    /// Translucent closed surfaces seen through (the vessel phantom): only
    /// their far side is drawn, one layer, so that they cost a software
    /// rasteriser half as much.
    pub backdrop: Vec<Vertex>,
}

fn v3(p: &Vector3<f64>) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

pub const PROXIMAL_COLOR: [f32; 4] = [0.80, 0.82, 0.86, 1.0];
pub const DISTAL_COLOR: [f32; 4] = [0.95, 0.70, 0.25, 1.0];
pub const TOOL_COLOR: [f32; 4] = [0.6, 0.9, 0.6, 1.0];
pub const GHOST_COLOR: [f32; 4] = [0.35, 0.75, 1.0, 0.35];

/// The most a tube's frame turns between two of its rings, radians (3°).
const RING_TURN_RAD: f64 = 0.052;
/// The farthest a backbone point left out may lie from the chord between
/// the rings around it, mm: a twentieth of a pixel of the 3D view at its
/// full size, and a third of the error of the tube's own sixteen facets.
const RING_CHORD_MM: f64 = 0.01;

/// The backbone points a tube needs rings at, by index: the ends, both
/// sides of a change of section (its colour and radius), and wherever the
/// next point would turn the frame by more than [`RING_TURN_RAD`] since the
/// last ring or leave a point between them more than [`RING_CHORD_MM`] off
/// the chord. A straight run needs only its ends: a triangle costs a
/// software rasteriser about a microsecond whatever its size, and the
/// straight lengths held most of them.
fn rings_of(backbone: &[BackbonePoint]) -> Vec<usize> {
    let at = |k: usize| Point3::from(backbone[k].base_from_point.translation.vector);
    // the chord from point i to point j leaves every point between within the bound
    let chord_holds = |i: usize, j: usize| (i + 1..j).all(|k| point_to_segment_mm(&at(k), &at(i), &at(j)) <= RING_CHORD_MM);
    let mut rings: Vec<usize> = Vec::with_capacity(backbone.len());
    for i in 0..backbone.len() {
        let section_change = |j: usize| backbone.get(j).is_some_and(|q| q.section != backbone[i].section);
        let keep = match rings.last() {
            None => true,
            Some(&last) => {
                i + 1 == backbone.len()
                    || section_change(i + 1)
                    || (i > 0 && section_change(i - 1))
                    || backbone[last]
                        .base_from_point
                        .rotation
                        .angle_to(&backbone[i + 1].base_from_point.rotation)
                        > RING_TURN_RAD
                    || !chord_holds(last, i + 1)
            }
        };
        if keep {
            rings.push(i);
        }
    }
    rings
}

impl Scene {
    /// A tube swept along a backbone, at each section's outer radius.
    pub fn tube(
        &mut self,
        backbone: &[BackbonePoint],
        radius_mm: impl Fn(Section) -> f64,
        color: impl Fn(Section) -> [f32; 4],
        translucent: bool,
    ) {
        const SIDES: usize = 16;
        let out = if translucent { &mut self.translucent } else { &mut self.opaque };
        let rings = rings_of(backbone);
        for w in rings.windows(2) {
            let (a, b) = (&backbone[w[0]], &backbone[w[1]]);
            let section = b.section;
            let r = radius_mm(section);
            let c = color(section);
            let ring = |p: &BackbonePoint, k: usize| {
                let ang = k as f64 / SIDES as f64 * std::f64::consts::TAU;
                let local = Vector3::new(ang.cos(), ang.sin(), 0.0);
                let n = p.base_from_point.rotation * local;
                (p.base_from_point.translation.vector + n * r, n)
            };
            for k in 0..SIDES {
                let (pa0, na0) = ring(a, k);
                let (pa1, na1) = ring(a, k + 1);
                let (pb0, nb0) = ring(b, k);
                let (pb1, nb1) = ring(b, k + 1);
                for (p, n) in [(pa0, na0), (pb0, nb0), (pb1, nb1), (pa0, na0), (pb1, nb1), (pa1, na1)] {
                    out.push(Vertex {
                        position: v3(&p),
                        normal: v3(&n),
                        color: c,
                    });
                }
            }
        }
    }

    pub fn line(&mut self, a: Point3<f64>, b: Point3<f64>, color: [f32; 4]) {
        self.lines.push(Vertex {
            position: v3(&a.coords),
            normal: [0.0; 3],
            color,
        });
        self.lines.push(Vertex {
            position: v3(&b.coords),
            normal: [0.0; 3],
            color,
        });
    }

    /// A millimetre grid in the plane x = `x_mm` (below the tube), 5 mm apart.
    pub fn grid(&mut self, x_mm: f64) {
        let c = [0.25, 0.27, 0.30, 1.0];
        let c10 = [0.38, 0.40, 0.44, 1.0];
        for k in -8..=8 {
            let y = f64::from(k) * 5.0;
            self.line(
                Point3::new(x_mm, y, -20.0),
                Point3::new(x_mm, y, 80.0),
                if k % 2 == 0 { c10 } else { c },
            );
        }
        for k in -4..=16 {
            let z = f64::from(k) * 5.0;
            self.line(
                Point3::new(x_mm, -40.0, z),
                Point3::new(x_mm, 40.0, z),
                if k % 2 == 0 { c10 } else { c },
            );
        }
    }

    /// A frame's axes: x red, y green, z blue.
    pub fn axes(&mut self, frame: &Isometry3<f64>, len_mm: f64) {
        let o = Point3::from(frame.translation.vector);
        for (axis, color) in [
            (Vector3::x(), [1.0, 0.3, 0.3, 1.0]),
            (Vector3::y(), [0.3, 1.0, 0.3, 1.0]),
            (Vector3::z(), [0.4, 0.6, 1.0, 1.0]),
        ] {
            self.line(o, o + frame.rotation * axis * len_mm, color);
        }
    }

    /// The tip camera's view cone (`fov_rad` wide, `depth_mm` deep).
    pub fn frustum(&mut self, frame: &Isometry3<f64>, fov_rad: f64, depth_mm: f64) {
        let o = Point3::from(frame.translation.vector);
        let h = (fov_rad / 2.0).tan() * depth_mm;
        let c = [0.9, 0.9, 0.5, 1.0];
        let corners: Vec<Point3<f64>> = [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)]
            .iter()
            .map(|&(a, b)| o + frame.rotation * Vector3::new(a * h, b * h, depth_mm))
            .collect();
        for k in 0..4 {
            self.line(o, corners[k], c);
            self.line(corners[k], corners[(k + 1) % 4], c);
        }
    }

    /// The vessel phantom: each vessel a translucent tube, the clot a sphere
    /// (into [`Scene::backdrop`]).
    pub fn phantom(&mut self, phantom: &dissector_core::phantom::Phantom) {
        const SIDES: usize = 24;
        let wall = [0.95, 0.45, 0.45, 0.12];
        for v in &phantom.vessels {
            let axis = v.direction();
            let helper = if axis.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
            let u = axis.cross(&helper).normalize();
            let w = axis.cross(&u);
            let len = (v.to_in_base - v.from_in_base).norm();
            // straight: one ring of quads end to end (a software rasteriser
            // pays per triangle)
            let rings = 1;
            for i in 0..rings {
                let (t0, t1) = (i as f64 / rings as f64 * len, (i + 1) as f64 / rings as f64 * len);
                for k in 0..SIDES {
                    let a0 = k as f64 / SIDES as f64 * std::f64::consts::TAU;
                    let a1 = (k + 1) as f64 / SIDES as f64 * std::f64::consts::TAU;
                    let n0 = u * a0.cos() + w * a0.sin();
                    let n1 = u * a1.cos() + w * a1.sin();
                    let p = |t: f64, n: &Vector3<f64>| v.from_in_base.coords + axis * t + n * v.radius_mm;
                    // wound so that the geometric normal points inwards: the
                    // far wall is the front face
                    for (pt, n) in [
                        (p(t0, &n0), n0),
                        (p(t1, &n0), n0),
                        (p(t1, &n1), n1),
                        (p(t0, &n0), n0),
                        (p(t1, &n1), n1),
                        (p(t0, &n1), n1),
                    ] {
                        self.backdrop.push(Vertex {
                            position: v3(&pt),
                            normal: v3(&n),
                            color: wall,
                        });
                    }
                }
            }
        }
        if let Some(c) = phantom.clot {
            let (st, sl) = (12usize, 24usize);
            let pt = |i: usize, k: usize| {
                let th = i as f64 / st as f64 * std::f64::consts::PI;
                let ph = k as f64 / sl as f64 * std::f64::consts::TAU;
                Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos())
            };
            for i in 0..st {
                for k in 0..sl {
                    for n in [pt(i, k), pt(i + 1, k + 1), pt(i + 1, k), pt(i, k), pt(i, k + 1), pt(i + 1, k + 1)] {
                        self.backdrop.push(Vertex {
                            position: v3(&(c.center_in_base.coords + n * c.radius_mm)),
                            normal: v3(&n),
                            color: [0.9, 0.82, 0.55, 0.8],
                        });
                    }
                }
            }
        }
    }

    /// A small cross at a target.
    pub fn marker(&mut self, p: Point3<f64>, size_mm: f64, color: [f32; 4]) {
        for axis in [Vector3::x(), Vector3::y(), Vector3::z()] {
            self.line(p - axis * size_mm, p + axis * size_mm, color);
        }
    }
}

/// Projects a base-frame point to pixel coordinates of a `size` view.
#[must_use]
pub fn project(camera: &OrbitCamera, size: (u32, u32), p: &Point3<f64>) -> Option<(f64, f64)> {
    let m = camera.clip_from_base(f64::from(size.0) / f64::from(size.1));
    let c = m * p.to_homogeneous();
    if c.w <= 0.0 {
        return None;
    }
    let (x, y) = (c.x / c.w, c.y / c.w);
    Some(((x + 1.0) * 0.5 * f64::from(size.0), (1.0 - y) * 0.5 * f64::from(size.1)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dissector_core::{Joints, Robot};

    /// Every backbone point left out lies within 0.01 mm of the chord
    /// between the rings around it; the ends and each change of section
    /// are rings; a bent tube keeps rings on its bends, a straight one
    /// only a few.
    #[test]
    fn the_rings_follow_the_backbone_within_a_hundredth_of_a_millimetre() {
        let robot = Robot::default();
        let bent = Joints {
            q_p_mm: 20.0,
            d_p_mm: 1.4,
            phi_p_rad: 0.7,
            q_d_mm: 12.0,
            d_d_mm: 2.0,
            phi_d_rad: -1.1,
        };
        for (joints, most_rings) in [(bent, usize::MAX), (Joints::default(), 8)] {
            let backbone = robot.backbone(&joints, 0.8);
            let rings = rings_of(&backbone);
            assert!(rings.len() <= most_rings, "{} rings of {} points", rings.len(), backbone.len());
            assert!(rings[0] == 0 && *rings.last().unwrap() == backbone.len() - 1);
            let at = |k: usize| Point3::from(backbone[k].base_from_point.translation.vector);
            for w in rings.windows(2) {
                let (i, j) = (w[0], w[1]);
                for k in i + 1..j {
                    let off = point_to_segment_mm(&at(k), &at(i), &at(j));
                    assert!(off < 0.01, "point {k} is {off} mm off the chord");
                    assert_eq!(backbone[k].section, backbone[j].section, "a change of section inside a segment");
                }
            }
            for k in 1..backbone.len() {
                if backbone[k].section != backbone[k - 1].section {
                    assert!(rings.contains(&(k - 1)) && rings.contains(&k));
                }
            }
            if joints == bent {
                assert!(
                    rings.len() > 10 && rings.len() < backbone.len(),
                    "{} of {}",
                    rings.len(),
                    backbone.len()
                );
            }
            println!("{} rings of {} backbone points", rings.len(), backbone.len());
        }
    }
}

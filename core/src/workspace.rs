//! Task-space volume (spec section 6).
//!
//! With a full `phi_p` range the workspace is a solid of revolution about
//! base z, so its volume is `∫∫ 2π r dr dz` over the reachable region of the
//! half-plane `(r, z)`. The region is rasterised on a grid of `cell_mm`:
//!
//! - `q_p` only shifts the tip along base z, so it is not sampled: each
//!   filled shape is swept along z over the `q_p` range exactly;
//! - free distal: the tips of a `(d_p, q_d, d_d, phi_d)` grid; the mesh of
//!   every coordinate plane through it (all six pairs of joints) is cut in
//!   triangles, each filled (cell centres inside) after the `q_p` sweep;
//! - nested distal: the `(d_p, q_d)` grid, filled the same way.
//!
//! Filling triangles rather than marking sample points means the estimate
//! does not depend on samples outnumbering cells; refining either converges.

use crate::config::Robot;
use crate::kinematics::Joints;
use std::f64::consts::PI;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceOptions {
    /// Samples along each sampled joint.
    pub samples_per_axis: usize,
    pub cell_mm: f64,
}

impl Default for WorkspaceOptions {
    fn default() -> Self {
        Self {
            samples_per_axis: 16,
            cell_mm: 0.2,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceVolume {
    pub volume_cm3: f64,
    /// Forward-kinematics evaluations.
    pub samples: u64,
    pub cell_mm: f64,
    pub samples_per_axis: usize,
    /// Cells of the `(r, z)` half-plane reached.
    pub cells: u64,
}

/// A volume, and how much it moves when the sampling is refined.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceReport {
    pub volume: WorkspaceVolume,
    /// Twice the samples per axis and half the cell.
    pub refined: WorkspaceVolume,
    /// `|refined - volume| / refined`.
    pub relative_change: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorkspaceError {
    #[error("the workspace is a solid of revolution only with a full phi_p range; this one is {width_deg:.1} degrees wide")]
    PartialRotation { width_deg: f64 },
    #[error("samples_per_axis = {given} is out of range: allowed 2 ... {largest}{why}")]
    Samples { given: usize, largest: usize, why: &'static str },
    #[error("cell_mm = {given} is out of range: allowed {smallest:.3} ... 5 mm{why}")]
    Cell { given: f64, smallest: f64, why: String },
}

/// The most samples per axis of one pass: the free-distal grid keeps
/// `samples^4` tips (16 bytes each: 41 MB at 40) and fills about 12
/// triangles per tip (about 40 s on one core of this machine at 40). A
/// report refines to twice its samples, so it takes at most 20.
pub const MAX_PASS_SAMPLES: usize = 40;
/// The most cells of one pass's `(r, z)` raster (a byte each).
pub const MAX_CELLS: u64 = 32 << 20;

/// The `(r, z)` raster's half-extent for `robot`, mm.
fn reach_mm(robot: &Robot) -> f64 {
    let jr = &robot.joints;
    jr.q_p_mm.max.abs().max(jr.q_p_mm.min.abs())
        + jr.q_d_mm.max.max(0.0)
        + robot.proximal.steerable_mm
        + robot.distal.steerable_mm
        + robot.tip_offset_mm
        + 1.0
}

/// The cells of a raster of `cell` mm for `robot`.
fn cells(robot: &Robot, cell: f64) -> f64 {
    let reach = reach_mm(robot);
    (reach / cell).ceil() * (2.0 * reach / cell).ceil()
}

/// Whether `opts` (and, with `refined`, the pass at twice the samples and
/// half the cell) fit the budget; the error names the value given and the
/// largest (smallest) allowed.
///
/// # Errors
/// [`WorkspaceError::Samples`] or [`WorkspaceError::Cell`].
pub fn check_options(robot: &Robot, opts: &WorkspaceOptions, refined: bool) -> Result<(), WorkspaceError> {
    let factor = if refined { 2 } else { 1 };
    let largest = MAX_PASS_SAMPLES / factor;
    let n = opts.samples_per_axis;
    if !(2..=largest).contains(&n) {
        return Err(WorkspaceError::Samples {
            given: n,
            largest,
            why: if refined {
                " (the refined pass doubles them; 40 a pass is the budget)"
            } else {
                " (40 a pass is the budget)"
            },
        });
    }
    let cell = opts.cell_mm;
    let finest = cell / factor as f64;
    // the smallest cell whose (refined) raster fits MAX_CELLS
    let reach = reach_mm(robot);
    let smallest = (reach * (2.0 / MAX_CELLS as f64).sqrt() * factor as f64 * 1.001).max(0.01);
    if !(cell.is_finite() && (smallest..=5.0).contains(&cell)) {
        let why = if cell.is_finite() && cell < smallest && cell >= 0.01 {
            format!(
                " for this robot (a raster of {:.0} M cells{}; {} M is the budget)",
                cells(robot, finest) / 1e6,
                if refined {
                    format!(" at the refined {finest} mm")
                } else {
                    String::new()
                },
                MAX_CELLS >> 20
            )
        } else {
            String::new()
        };
        return Err(WorkspaceError::Cell {
            given: cell,
            smallest,
            why,
        });
    }
    Ok(())
}

struct Raster {
    cell: f64,
    nr: usize,
    nz: usize,
    z0: f64,
    hit: Vec<bool>,
    q_lo: f64,
    q_hi: f64,
}

impl Raster {
    /// Fills the triangle `(r, z)` swept along z by the `q_p` range.
    fn fill(&mut self, t: [(f64, f64); 3]) {
        let rmin = t.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
        let rmax = t.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
        // cell centres r_c = (i + 0.5) cell
        let i0 = ((rmin / self.cell) - 0.5).ceil().max(0.0) as usize;
        let i1 = ((rmax / self.cell) - 0.5).floor();
        if i1 < 0.0 {
            return;
        }
        let i1 = (i1 as usize).min(self.nr - 1);
        for i in i0..=i1 {
            let rc = (i as f64 + 0.5) * self.cell;
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let (ra, rb) = if a.0 <= b.0 { (a, b) } else { (b, a) };
                if rc < ra.0 || rc > rb.0 {
                    continue;
                }
                let z = if rb.0 - ra.0 > 1e-15 {
                    ra.1 + (rc - ra.0) / (rb.0 - ra.0) * (rb.1 - ra.1)
                } else {
                    ra.1.min(rb.1)
                };
                let z2 = if rb.0 - ra.0 > 1e-15 { z } else { ra.1.max(rb.1) };
                lo = lo.min(z.min(z2));
                hi = hi.max(z.max(z2));
            }
            if lo > hi {
                continue;
            }
            let (zl, zh) = (lo + self.q_lo, hi + self.q_hi);
            let j0 = (((zl - self.z0) / self.cell) - 0.5).ceil().max(0.0) as usize;
            let j1 = (((zh - self.z0) / self.cell) - 0.5).floor();
            if j1 < 0.0 {
                continue;
            }
            let j1 = (j1 as usize).min(self.nz - 1);
            for j in j0..=j1 {
                self.hit[i * self.nz + j] = true;
            }
        }
    }
}

fn lin(r: crate::config::Range, n: usize, k: usize) -> f64 {
    if n < 2 {
        r.mid()
    } else {
        r.min + r.width() * k as f64 / (n - 1) as f64
    }
}

/// The reached cells of the `(r, z)` half-plane, and the FK evaluations it took.
fn rasterize(robot: &Robot, opts: &WorkspaceOptions) -> Result<(Raster, u64), WorkspaceError> {
    let jr = &robot.joints;
    let width = jr.phi_p_rad.width();
    if width < 2.0 * PI - 1e-9 {
        return Err(WorkspaceError::PartialRotation {
            width_deg: width.to_degrees(),
        });
    }
    check_options(robot, opts, false)?;
    let n = opts.samples_per_axis;
    let cell = opts.cell_mm;
    let reach = reach_mm(robot);
    let nr = (reach / cell).ceil() as usize;
    let nz = (2.0 * reach / cell).ceil() as usize;
    let mut raster = Raster {
        cell,
        nr,
        nz,
        z0: -reach,
        hit: vec![false; nr * nz],
        q_lo: jr.q_p_mm.min,
        q_hi: jr.q_p_mm.max,
    };
    let mut samples = 0u64;
    let tip_rz = |j: &Joints, samples: &mut u64| {
        *samples += 1;
        let p = robot.forward(j).tip_in_base();
        (p.x.hypot(p.y), p.z)
    };
    let mut grid = vec![(0.0, 0.0); n * n];
    let fill_grid = |raster: &mut Raster, grid: &[(f64, f64)]| {
        for a in 0..n - 1 {
            for b in 0..n - 1 {
                let (p00, p01, p10, p11) = (
                    grid[a * n + b],
                    grid[a * n + b + 1],
                    grid[(a + 1) * n + b],
                    grid[(a + 1) * n + b + 1],
                );
                raster.fill([p00, p01, p11]);
                raster.fill([p00, p11, p10]);
            }
        }
    };

    // Free distal: the tips of the whole (d_p, q_d, d_d, phi_d) grid, then
    // the meshes of all six coordinate planes through it, so that the fold
    // of every pair of joints is filled, not only of the innermost two.
    if jr.q_d_mm.max >= 0.0 {
        let q_d = crate::config::Range::new(jr.q_d_mm.min.max(0.0), jr.q_d_mm.max);
        let axes = [jr.d_p_mm, q_d, jr.d_d_mm, jr.phi_d_rad];
        let mut tips = vec![(0.0, 0.0); n * n * n * n];
        let index = |k: [usize; 4]| ((k[0] * n + k[1]) * n + k[2]) * n + k[3];
        for (flat, tip) in tips.iter_mut().enumerate() {
            let k = [flat / (n * n * n), (flat / (n * n)) % n, (flat / n) % n, flat % n];
            let j = Joints {
                q_p_mm: 0.0,
                d_p_mm: lin(axes[0], n, k[0]),
                phi_p_rad: 0.0,
                q_d_mm: lin(axes[1], n, k[1]),
                d_d_mm: lin(axes[2], n, k[2]),
                phi_d_rad: lin(axes[3], n, k[3]),
            };
            *tip = tip_rz(&j, &mut samples);
        }
        for u in 0..4 {
            for v in u + 1..4 {
                let rest: Vec<usize> = (0..4).filter(|&w| w != u && w != v).collect();
                for a in 0..n {
                    for b in 0..n {
                        for (i, g) in grid.iter_mut().enumerate() {
                            let mut k = [0usize; 4];
                            k[u] = i / n;
                            k[v] = i % n;
                            k[rest[0]] = a;
                            k[rest[1]] = b;
                            *g = tips[index(k)];
                        }
                        fill_grid(&mut raster, &grid);
                    }
                }
            }
        }
    }
    // Nested distal (phi_d = 0 and d_d forced).
    if jr.q_d_mm.min < 0.0 {
        let q_d = crate::config::Range::new(jr.q_d_mm.min, jr.q_d_mm.max.min(0.0));
        let m = 4 * n;
        let mut g = vec![(0.0, 0.0); m * m];
        for a in 0..m {
            for b in 0..m {
                let j = robot.in_force(&Joints {
                    d_p_mm: lin(jr.d_p_mm, m, a),
                    q_d_mm: lin(q_d, m, b).min(-1e-12),
                    ..Joints::default()
                });
                let dd_ok = jr.d_d_mm.contains(j.d_d_mm);
                let p = if dd_ok { tip_rz(&j, &mut samples) } else { (f64::NAN, f64::NAN) };
                g[a * m + b] = p;
            }
        }
        for a in 0..m - 1 {
            for b in 0..m - 1 {
                let (p00, p01, p10, p11) = (g[a * m + b], g[a * m + b + 1], g[(a + 1) * m + b], g[(a + 1) * m + b + 1]);
                if [p00, p01, p10, p11].iter().any(|p| p.0.is_nan()) {
                    continue;
                }
                raster.fill([p00, p01, p11]);
                raster.fill([p00, p11, p10]);
            }
        }
    }

    Ok((raster, samples))
}

/// The volume for one sampling.
///
/// # Errors
/// [`WorkspaceError`] for a partial `phi_p` range or options out of range.
pub fn workspace_volume(robot: &Robot, opts: &WorkspaceOptions) -> Result<WorkspaceVolume, WorkspaceError> {
    let (raster, samples) = rasterize(robot, opts)?;
    let (nr, nz, cell, n) = (raster.nr, raster.nz, raster.cell, opts.samples_per_axis);
    let mut volume_mm3 = 0.0;
    let mut cells = 0u64;
    for i in 0..nr {
        let rc = (i as f64 + 0.5) * cell;
        let count = raster.hit[i * nz..(i + 1) * nz].iter().filter(|&&h| h).count();
        cells += count as u64;
        volume_mm3 += 2.0 * PI * rc * cell * cell * count as f64;
    }
    Ok(WorkspaceVolume {
        volume_cm3: volume_mm3 / 1000.0,
        samples,
        cell_mm: cell,
        samples_per_axis: n,
        cells,
    })
}

/// One edge of the workspace outline: two `(r, z)` points, mm.
pub type OutlineSegment = [(f64, f64); 2];

/// The boundary of the reachable `(r, z)` region, as cell-edge segments
/// `[(r, z), (r, z)]` in mm: revolved about base z, it is the workspace's
/// surface (for drawing).
///
/// # Errors
/// As [`workspace_volume`].
pub fn workspace_outline(robot: &Robot, opts: &WorkspaceOptions) -> Result<Vec<OutlineSegment>, WorkspaceError> {
    let (r, _) = rasterize(robot, opts)?;
    let filled = fill_holes(&r);
    Ok(marching_squares(&filled, r.nr, r.nz, r.cell, r.z0))
}

/// The raster with its interior holes (empty cells that the outside cannot
/// reach, gaps between sampled triangles) filled: the surface drawn is the
/// outer one. Flood fill from the far-r and the two z borders; the axis
/// (r = 0) is not outside.
fn fill_holes(r: &Raster) -> Vec<bool> {
    let (nr, nz) = (r.nr, r.nz);
    let mut outside = vec![false; nr * nz];
    let mut stack: Vec<(usize, usize)> = Vec::new();
    let seed = |i: usize, j: usize, outside: &mut Vec<bool>, stack: &mut Vec<(usize, usize)>| {
        let k = i * nz + j;
        if !r.hit[k] && !outside[k] {
            outside[k] = true;
            stack.push((i, j));
        }
    };
    for j in 0..nz {
        seed(nr - 1, j, &mut outside, &mut stack);
    }
    for i in 0..nr {
        seed(i, 0, &mut outside, &mut stack);
        seed(i, nz - 1, &mut outside, &mut stack);
    }
    while let Some((i, j)) = stack.pop() {
        if i > 0 {
            seed(i - 1, j, &mut outside, &mut stack);
        }
        if i + 1 < nr {
            seed(i + 1, j, &mut outside, &mut stack);
        }
        if j > 0 {
            seed(i, j - 1, &mut outside, &mut stack);
        }
        if j + 1 < nz {
            seed(i, j + 1, &mut outside, &mut stack);
        }
    }
    outside.iter().map(|o| !o).collect()
}

/// Marching squares on the cell centres: the boundary as segments between
/// edge midpoints (diagonal where the raster steps), not the cells' staircase.
/// Across the axis the raster is mirrored, so that r = 0 is never a boundary.
fn marching_squares(filled: &[bool], nr: usize, nz: usize, cell: f64, z0: f64) -> Vec<OutlineSegment> {
    let at = |i: isize, j: isize| -> bool {
        let i = if i < 0 { -i - 1 } else { i };
        i >= 0 && j >= 0 && (i as usize) < nr && (j as usize) < nz && filled[i as usize * nz + j as usize]
    };
    // centre of cell (i, j)
    let c = |i: f64, j: f64| ((i + 0.5) * cell, z0 + (j + 0.5) * cell);
    let mut out = Vec::new();
    for i in -1..nr as isize {
        for j in -1..nz as isize {
            let (a, b, d, e) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
            let case = u8::from(a) | u8::from(b) << 1 | u8::from(d) << 2 | u8::from(e) << 3;
            if case == 0 || case == 15 {
                continue;
            }
            let (fi, fj) = (i as f64, j as f64);
            // edge midpoints: bottom (a-b), right (b-d), top (e-d), left (a-e)
            let bottom = c(fi + 0.5, fj);
            let right = c(fi + 1.0, fj + 0.5);
            let top = c(fi + 0.5, fj + 1.0);
            let left = c(fi, fj + 0.5);
            let segs: &[(_, _)] = match case {
                1 | 14 => &[(left, bottom)],
                2 | 13 => &[(bottom, right)],
                3 | 12 => &[(left, right)],
                4 | 11 => &[(right, top)],
                6 | 9 => &[(bottom, top)],
                7 | 8 => &[(left, top)],
                5 => &[(left, top), (bottom, right)],
                10 => &[(left, bottom), (right, top)],
                _ => &[],
            };
            for &(p, q) in segs {
                // nothing on the mirrored side of the axis
                if p.0 >= 0.0 && q.0 >= 0.0 {
                    out.push([p, q]);
                }
            }
        }
    }
    out
}

/// The volume at `opts` and at twice the samples per axis and half the cell.
///
/// # Errors
/// As [`workspace_volume`].
pub fn workspace_report(robot: &Robot, opts: &WorkspaceOptions) -> Result<WorkspaceReport, WorkspaceError> {
    // the person's values are checked, not the refined pass's
    check_options(robot, opts, true)?;
    let volume = workspace_volume(robot, opts)?;
    let refined = workspace_volume(
        robot,
        &WorkspaceOptions {
            samples_per_axis: opts.samples_per_axis * 2,
            cell_mm: opts.cell_mm / 2.0,
        },
    )?;
    Ok(WorkspaceReport {
        volume,
        refined,
        relative_change: (refined.volume_cm3 - volume.volume_cm3).abs() / refined.volume_cm3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raster_fills_triangles_and_sweeps_them_along_z() {
        // Sanity of the raster: a filled triangle's area times 2 pi r.
        let mut r = Raster {
            cell: 0.1,
            nr: 200,
            nz: 400,
            z0: -20.0,
            hit: vec![false; 80000],
            q_lo: 0.0,
            q_hi: 0.0,
        };
        r.fill([(5.0, 0.0), (15.0, 0.0), (5.0, 10.0)]);
        let area: f64 = r.hit.iter().filter(|&&h| h).count() as f64 * 0.01;
        assert!((area - 50.0).abs() < 1.5, "{area}");
        // swept by q_p: a 10 x 10 triangle swept 5 mm adds a 10 x 5 strip
        let mut s = Raster {
            q_hi: 5.0,
            hit: vec![false; 80000],
            ..r
        };
        s.fill([(5.0, 0.0), (15.0, 0.0), (5.0, 10.0)]);
        let area: f64 = s.hit.iter().filter(|&&h| h).count() as f64 * 0.01;
        assert!((area - 100.0).abs() < 2.0, "{area}");
    }

    #[test]
    fn the_outline_closes_around_the_straight_reach() {
        let r = Robot::default();
        let o = workspace_outline(
            &r,
            &WorkspaceOptions {
                samples_per_axis: 6,
                cell_mm: 0.5,
            },
        )
        .unwrap();
        assert!(!o.is_empty());
        // the farthest point along the axis: q_p max + q_d max + L_p + L_d = 70 mm
        let top = o.iter().flat_map(|s| [s[0].1, s[1].1]).fold(f64::MIN, f64::max);
        assert!((top - 70.0).abs() <= 0.5, "{top}");
        // a closed curve: every end point is shared by exactly two segments,
        // except where the curve meets the axis
        let key = |p: (f64, f64)| ((p.0 * 1e6).round() as i64, (p.1 * 1e6).round() as i64);
        let mut ends = std::collections::HashMap::new();
        for s in &o {
            for p in s {
                *ends.entry(key(*p)).or_insert(0) += 1;
            }
        }
        let open: Vec<_> = ends.iter().filter(|(k, n)| **n != 2 && k.0 > (0.25e6 as i64 + 1)).collect();
        assert!(open.is_empty(), "{} open ends, e.g. {:?}", open.len(), open.first());
        // no staircase: some segments are diagonal
        assert!(o.iter().any(|s| s[0].0 != s[1].0 && s[0].1 != s[1].1));
    }

    #[test]
    fn holes_inside_the_raster_are_filled_for_drawing() {
        // a ring of cells with an empty centre and an empty notch to the outside
        let (nr, nz) = (7, 7);
        let mut hit = vec![false; nr * nz];
        for i in 1..6 {
            for j in 1..6 {
                hit[i * nz + j] = true;
            }
        }
        hit[3 * nz + 3] = false; // a hole
        hit[5 * nz + 3] = false; // a notch open to r = max
        hit[6 * nz + 3] = false;
        let r = Raster {
            cell: 1.0,
            nr,
            nz,
            z0: 0.0,
            hit,
            q_lo: 0.0,
            q_hi: 0.0,
        };
        let f = fill_holes(&r);
        assert!(f[3 * nz + 3], "the hole is filled");
        assert!(!f[5 * nz + 3], "the notch stays open");
    }

    #[test]
    fn partial_rotation_is_refused() {
        let text = crate::config::DEFAULT_ROBOT_TOML.replace("phi_p_deg = [-180.0, 180.0]", "phi_p_deg = [-90.0, 90.0]");
        let r = Robot::from_toml_str(&text).unwrap();
        assert!(matches!(
            workspace_volume(&r, &WorkspaceOptions::default()),
            Err(WorkspaceError::PartialRotation { .. })
        ));
    }

    #[test]
    fn settings_beyond_the_budget_are_refused_naming_the_value_given() {
        let r = Robot::default();
        let opts = |n, cell_mm| WorkspaceOptions {
            samples_per_axis: n,
            cell_mm,
        };
        let e = workspace_report(&r, &opts(512, 0.2)).unwrap_err().to_string();
        assert!(e.starts_with("samples_per_axis = 512 is out of range: allowed 2 ... 20"), "{e}");
        assert!(check_options(&r, &opts(20, 0.2), true).is_ok());
        assert!(check_options(&r, &opts(21, 0.2), true).is_err());
        assert!(check_options(&r, &opts(40, 0.2), false).is_ok());
        // the person's cell is named, not the refined pass's half of it
        let e = workspace_report(&r, &opts(16, 0.01)).unwrap_err().to_string();
        assert!(e.starts_with("cell_mm = 0.01 is out of range: allowed 0.0"), "{e}");
        assert!(e.contains("at the refined 0.005 mm"), "{e}");
        assert!(!e.contains("cell_mm = 0.005"), "{e}");
        let WorkspaceError::Cell { smallest, .. } = workspace_report(&r, &opts(16, 0.01)).unwrap_err() else {
            panic!()
        };
        assert!(check_options(&r, &opts(16, smallest), true).is_ok());
        assert!(cells(&r, smallest / 2.0) <= MAX_CELLS as f64);
        for bad in [f64::NAN, f64::INFINITY, -1.0, 0.0, 6.0] {
            assert!(check_options(&r, &opts(16, bad), true).is_err(), "{bad}");
        }
    }
}

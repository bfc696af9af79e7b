//! Model validation against an external tracker (the paper's experiment: an
//! electromagnetic tracker measuring the tip against the model's FK).
//!
//! Pure maths: time alignment of two sampled trajectories, rigid
//! registration of the tracker frame to the base frame (least squares,
//! Kabsch with the SVD), and the tip-error report. Reading files is the
//! app's job.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// One timed position, seconds and millimetres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedPoint {
    pub t_s: f64,
    pub p: Point3<f64>,
}

/// Why a validation cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValidationError {
    #[error("too few paired samples ({0}); at least 10 that overlap in time are needed")]
    TooFew(usize),
    #[error("the paired points do not span three dimensions (the motion is too small or on a line)")]
    Degenerate,
    #[error(
        "the tracker and the session overlap too little to find the clock offset: at best {tracker_pct:.0} % of the tracker's samples and {model_pct:.0} % of the session; at least {MIN_TRACKER_SHARE_PCT:.0} % and {MIN_MODEL_SHARE_PCT:.0} % are needed"
    )]
    Overlap { tracker_pct: f64, model_pct: f64 },
    #[error(
        "the clock offset is ambiguous: the residual is as low at {second_s:+.3} s ({second_mm:.3} mm) as at {best_s:+.3} s ({best_mm:.3} mm); give a smaller --max-offset-s around the right one"
    )]
    Ambiguous {
        best_s: f64,
        best_mm: f64,
        second_s: f64,
        second_mm: f64,
    },
    #[error("the times do not increase at tracker sample {0}")]
    Unordered(usize),
}

/// The least share of the tracker's samples, percent, that the chosen
/// offset must pair with the session.
pub const MIN_TRACKER_SHARE_PCT: f64 = 50.0;
/// The least share of the session's span, percent, that those pairs must
/// cover: a tracker over a small part of a session can fit it at many
/// offsets.
pub const MIN_MODEL_SHARE_PCT: f64 = 20.0;
/// A second minimum of the residual (beyond [`MINIMUM_WIDTH_S`] of the
/// best) within this factor of the best makes the offset ambiguous.
pub const AMBIGUITY_RATIO: f64 = 1.5;
/// The coarse scan's largest step, s.
pub const SCAN_STEP_S: f64 = 0.05;
/// How far from the best offset another minimum counts as a second one, s.
pub const MINIMUM_WIDTH_S: f64 = 0.25;
/// Outliers: residuals beyond the median plus this many robust standard
/// deviations (1.4826 MAD), and beyond [`OUTLIER_FLOOR_MM`].
pub const OUTLIER_SIGMAS: f64 = 6.0;
pub const OUTLIER_FLOOR_MM: f64 = 1.0;

/// How a validation is made.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationOptions {
    /// The offsets searched: within plus or minus this, seconds.
    pub max_offset_s: f64,
    /// Keep outliers in the fit and the figures (they are reported either way).
    pub keep_outliers: bool,
}

/// Registration with outliers left out: register all, drop residuals beyond
/// the robust threshold, register again. (transform, rms of those kept,
/// which were kept).
fn robust_register(model: &[Point3<f64>], tracker: &[Point3<f64>]) -> Result<(Isometry3<f64>, f64, Vec<bool>), ValidationError> {
    let (iso, _) = register(model, tracker)?;
    let e: Vec<f64> = model.iter().zip(tracker).map(|(m, t)| (m - iso * t).norm()).collect();
    let keep = inliers(&e);
    let (a, b): (Vec<_>, Vec<_>) = model
        .iter()
        .zip(tracker)
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|((m, t), _)| (*m, *t))
        .unzip();
    let (iso, rms) = register(&a, &b)?;
    Ok((iso, rms, keep))
}

/// Which of `errors` are within the outlier threshold.
fn inliers(errors: &[f64]) -> Vec<bool> {
    let mut sorted: Vec<f64> = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let median = sorted.get(sorted.len() / 2).copied().unwrap_or(0.0);
    let mut dev: Vec<f64> = errors.iter().map(|e| (e - median).abs()).collect();
    dev.sort_by(f64::total_cmp);
    let mad = dev.get(dev.len() / 2).copied().unwrap_or(0.0);
    let limit = (median + OUTLIER_SIGMAS * 1.4826 * mad).max(median + OUTLIER_FLOOR_MM);
    errors.iter().map(|&e| e.is_finite() && e <= limit).collect()
}

/// The rigid transform `base_from_tracker` that best maps `tracker` points
/// onto `model` points (least squares), with the residual RMS.
///
/// # Errors
/// Fewer than 3 pairs, or points on a line.
pub fn register(model: &[Point3<f64>], tracker: &[Point3<f64>]) -> Result<(Isometry3<f64>, f64), ValidationError> {
    let n = model.len().min(tracker.len());
    if n < 3 {
        return Err(ValidationError::TooFew(n));
    }
    let mean = |v: &[Point3<f64>]| v.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n as f64;
    let (cm, ct) = (mean(&model[..n]), mean(&tracker[..n]));
    let mut h = Matrix3::zeros();
    for (m, t) in model.iter().zip(tracker).take(n) {
        h += (t.coords - ct) * (m.coords - cm).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (
        svd.u.ok_or(ValidationError::Degenerate)?,
        svd.v_t.ok_or(ValidationError::Degenerate)?,
    );
    let sv = svd.singular_values;
    if sv[1] < 1e-9 * sv[0].max(1e-300) {
        return Err(ValidationError::Degenerate);
    }
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let tr = cm - rot * ct;
    let iso = Isometry3::from_parts(Translation3::from(tr), rot);
    let rms = (model
        .iter()
        .zip(tracker)
        .take(n)
        .map(|(m, t)| (m - iso * t).norm_squared())
        .sum::<f64>()
        / n as f64)
        .sqrt();
    Ok((iso, rms))
}

/// `track` at time `t_s` by linear interpolation (sorted by time), or
/// `None` outside it.
#[must_use]
pub fn sample(track: &[TimedPoint], t_s: f64) -> Option<Point3<f64>> {
    let k = track.partition_point(|p| p.t_s < t_s);
    if k == 0 {
        return (track.first()?.t_s == t_s).then(|| track[0].p);
    }
    let b = track.get(k)?;
    let a = &track[k - 1];
    let f = if b.t_s > a.t_s { (t_s - a.t_s) / (b.t_s - a.t_s) } else { 0.0 };
    Some(a.p + (b.p - a.p) * f)
}

/// Pairs each tracker sample with the model at the same moment (tracker
/// time = model time + `offset_s`). The model (every control tick) is the
/// dense one and is interpolated; the tracker's measurements are used as
/// they are, so that their noise is not averaged away.
fn pairs(model: &[TimedPoint], tracker: &[TimedPoint], offset_s: f64) -> (Vec<Point3<f64>>, Vec<Point3<f64>>) {
    let mut a = Vec::new();
    let mut b = Vec::new();
    for t in tracker {
        if let Some(m) = sample(model, t.t_s - offset_s) {
            a.push(m);
            b.push(t.p);
        }
    }
    (a, b)
}

/// A standard normal draw from a seeded generator (PCG-style LCG and
/// Box-Muller): noise for synthetic tracker data, reproducible by seed.
pub fn standard_normal(state: &mut u64) -> f64 {
    let mut u = || {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((*state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let (u1, u2) = (u(), u());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The report of one validation.
#[derive(Debug, Clone, PartialEq)]
pub struct Validation {
    /// Tracker time = model time + this, seconds.
    pub offset_s: f64,
    pub base_from_tracker: Isometry3<f64>,
    pub pairs: usize,
    pub rmse_mm: f64,
    pub max_mm: f64,
    /// Per sample: (model time s, model tip, tracker tip in base, error mm).
    pub samples: Vec<(f64, Point3<f64>, Point3<f64>, f64)>,
    /// The error in each bending plane visited (paper Fig. fkval c, d).
    pub by_plane: Vec<PlaneError>,
    /// Tracker samples given, and paired with the session at the offset.
    pub tracker_samples: usize,
    pub paired: usize,
    /// Share of the tracker's samples paired, and of the session's span
    /// they cover, percent.
    pub tracker_share_pct: f64,
    pub model_share_pct: f64,
    /// Paired samples beyond the outlier threshold: how many, the worst
    /// error, and whether they were kept in the figures.
    pub outliers: usize,
    pub worst_outlier_mm: Option<f64>,
    pub outliers_kept: bool,
    /// The residual's next lowest minimum away from the best, if any: (offset s, rms mm).
    pub runner_up: Option<(f64, f64)>,
}

/// Below this distance from the base axis the model tip is "straight": its
/// bending plane is undefined.
pub const STRAIGHT_WITHIN_MM: f64 = 1.0;

/// The bending plane of a model tip, degrees in {0, 45, 90, 135}: the plane
/// through the base axis and the tip, folded to [0, 180) (a plane bent to
/// phi and to phi + 180 deg is one plane), to the nearest 45 deg as in the
/// paper's experiment; `None` for a tip within [`STRAIGHT_WITHIN_MM`] of the
/// axis.
#[must_use]
pub fn bending_plane_deg(tip_in_base: &Point3<f64>) -> Option<u32> {
    let lateral = tip_in_base.x.hypot(tip_in_base.y);
    if lateral < STRAIGHT_WITHIN_MM {
        return None;
    }
    let phi = tip_in_base.y.atan2(tip_in_base.x).to_degrees().rem_euclid(180.0);
    Some(((phi / 45.0).round() as u32 % 4) * 45)
}

/// Tip error of the samples in one bending plane.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneError {
    /// `None`: the straight tube.
    pub plane_deg: Option<u32>,
    pub pairs: usize,
    pub rmse_mm: f64,
    pub max_mm: f64,
}

/// The samples grouped by [`bending_plane_deg`] of their model tip: the
/// straight ones first, then 0, 45, 90, 135 deg; planes with no sample are
/// left out.
#[must_use]
pub fn by_bending_plane(samples: &[(f64, Point3<f64>, Point3<f64>, f64)]) -> Vec<PlaneError> {
    let planes = [None, Some(0), Some(45), Some(90), Some(135)];
    planes
        .iter()
        .filter_map(|&plane| {
            let e: Vec<f64> = samples.iter().filter(|s| bending_plane_deg(&s.1) == plane).map(|s| s.3).collect();
            (!e.is_empty()).then(|| PlaneError {
                plane_deg: plane,
                pairs: e.len(),
                rmse_mm: (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt(),
                max_mm: e.iter().copied().fold(0.0, f64::max),
            })
        })
        .collect()
}

/// Aligns the tracker in time with the model (the offset within
/// `max_offset_s` whose registration, outliers left out, leaves the smallest
/// residual: a coarse scan, then a golden-section refinement), registers
/// it, and reports the tip error. The offset is taken only where the pairs
/// cover [`MIN_TRACKER_SHARE_PCT`] of the tracker's samples and
/// [`MIN_MODEL_SHARE_PCT`] of the session, and where the residual has one
/// clear minimum (no other within [`AMBIGUITY_RATIO`] of it).
///
/// # Errors
/// Times not increasing, too little overlap, an ambiguous offset, too few
/// overlapping samples, or a degenerate motion.
pub fn validate(model: &[TimedPoint], tracker: &[TimedPoint], max_offset_s: f64) -> Result<Validation, ValidationError> {
    validate_with(
        model,
        tracker,
        &ValidationOptions {
            max_offset_s,
            keep_outliers: false,
        },
    )
}

/// [`validate`] with its options.
///
/// # Errors
/// As [`validate`].
#[allow(clippy::too_many_lines)] // one procedure, in the order a reader checks it
pub fn validate_with(model: &[TimedPoint], tracker: &[TimedPoint], opts: &ValidationOptions) -> Result<Validation, ValidationError> {
    // the tracker's times must increase (the file reader refuses others;
    // here for every caller); the model's are the console's ticks
    if let Some(k) = tracker.windows(2).position(|w| w[1].t_s <= w[0].t_s || !w[1].t_s.is_finite()) {
        return Err(ValidationError::Unordered(k + 1));
    }
    let max_offset_s = if opts.max_offset_s.is_finite() {
        opts.max_offset_s.abs()
    } else {
        0.0
    };
    let model_span = match (model.first(), model.last()) {
        (Some(a), Some(b)) if b.t_s > a.t_s => b.t_s - a.t_s,
        _ => return Err(ValidationError::TooFew(model.len().min(tracker.len()))),
    };
    // shares of the overlap at one offset, percent
    // (the tracker samples that pair are those whose time, less the
    // offset, lies within the model's span: two binary searches, as the
    // tracker's times increase)
    let (m0, m1) = (model.first().map_or(0.0, |p| p.t_s), model.last().map_or(0.0, |p| p.t_s));
    let shares = |off: f64| -> (f64, f64) {
        let lo = tracker.partition_point(|t| t.t_s - off < m0);
        let hi = tracker.partition_point(|t| t.t_s - off <= m1);
        let n = hi.saturating_sub(lo);
        let tracker_pct = 100.0 * n as f64 / tracker.len().max(1) as f64;
        let model_pct = match (tracker.get(lo), hi.checked_sub(1).and_then(|h| tracker.get(h))) {
            (Some(a), Some(b)) if n > 0 => 100.0 * (b.t_s - a.t_s) / model_span,
            _ => 0.0,
        };
        (tracker_pct, model_pct)
    };
    let enough = |sh: (f64, f64)| sh.0 >= MIN_TRACKER_SHARE_PCT && sh.1 >= MIN_MODEL_SHARE_PCT;
    // residual at one offset (infinite where the overlap is too small)
    let cost = |off: f64| -> f64 {
        if !enough(shares(off)) {
            return f64::INFINITY;
        }
        let (a, b) = pairs(model, tracker, off);
        if a.len() < 10 {
            return f64::INFINITY;
        }
        robust_register(&a, &b).map_or(f64::INFINITY, |(_, rms, _)| rms)
    };
    // a scan at most SCAN_STEP_S apart (only offsets with enough overlap
    // cost a registration), then a golden-section refinement
    let steps = ((2.0 * max_offset_s / SCAN_STEP_S).ceil() as u32).clamp(200, 200_000);
    let scan: Vec<(f64, f64)> = (0..=steps)
        .map(|k| {
            let off = -max_offset_s + 2.0 * max_offset_s * f64::from(k) / f64::from(steps);
            (off, cost(off))
        })
        .collect();
    let Some(&(best, best_c)) = scan.iter().filter(|s| s.1.is_finite()).min_by(|a, b| a.1.total_cmp(&b.1)) else {
        // nowhere enough overlap: say how much there was at best
        let (tracker_pct, model_pct) = scan
            .iter()
            .map(|s| shares(s.0))
            .max_by(|a, b| (a.0.min(a.1 * 2.5)).total_cmp(&(b.0.min(b.1 * 2.5))))
            .unwrap_or((0.0, 0.0));
        if tracker_pct >= MIN_TRACKER_SHARE_PCT && model_pct >= MIN_MODEL_SHARE_PCT {
            return Err(ValidationError::TooFew(0));
        }
        return Err(ValidationError::Overlap { tracker_pct, model_pct });
    };
    // the lowest local minimum away from the best one
    let runner_up = scan
        .iter()
        .enumerate()
        .filter(|(k, s)| {
            s.1.is_finite()
                && (s.0 - best).abs() > MINIMUM_WIDTH_S
                && scan.get(k.wrapping_sub(1)).is_none_or(|p| p.1 >= s.1)
                && scan.get(k + 1).is_none_or(|n| n.1 >= s.1)
        })
        .map(|(_, s)| *s)
        .min_by(|a, b| a.1.total_cmp(&b.1));
    if let Some((second_s, second_mm)) = runner_up
        && second_mm < AMBIGUITY_RATIO * best_c
    {
        return Err(ValidationError::Ambiguous {
            best_s: best,
            best_mm: best_c,
            second_s,
            second_mm,
        });
    }
    let h = 2.0 * max_offset_s / f64::from(steps);
    let (mut lo, mut hi) = (best - h, best + h);
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..40 {
        let (x1, x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
        if cost(x1) < cost(x2) {
            hi = x2;
        } else {
            lo = x1;
        }
    }
    let mut offset_s = 0.5 * (lo + hi);
    if !cost(offset_s).is_finite() {
        offset_s = best;
    }
    let (a, b) = pairs(model, tracker, offset_s);
    if a.len() < 10 {
        return Err(ValidationError::TooFew(a.len()));
    }
    let (iso, _, keep) = robust_register(&a, &b)?;
    let all: Vec<_> = tracker
        .iter()
        .filter_map(|t| {
            let tm = t.t_s - offset_s;
            sample(model, tm).map(|m| {
                let tb = iso * t.p;
                (tm, m, tb, (m - tb).norm())
            })
        })
        .collect();
    let outliers = keep.iter().filter(|k| !**k).count();
    let worst_outlier_mm = all
        .iter()
        .zip(&keep)
        .filter(|(_, k)| !**k)
        .map(|(s, _)| s.3)
        .fold(None, |m: Option<f64>, e| Some(m.map_or(e, |m| m.max(e))));
    let samples: Vec<_> = if opts.keep_outliers {
        all.clone()
    } else {
        all.iter().zip(&keep).filter(|(_, k)| **k).map(|(s, _)| *s).collect()
    };
    let n = samples.len();
    if n < 10 {
        return Err(ValidationError::TooFew(n));
    }
    let rmse_mm = (samples.iter().map(|s| s.3 * s.3).sum::<f64>() / n as f64).sqrt();
    let max_mm = samples.iter().map(|s| s.3).fold(0.0, f64::max);
    let (tracker_share_pct, model_share_pct) = shares(offset_s);
    Ok(Validation {
        offset_s,
        base_from_tracker: iso,
        pairs: n,
        rmse_mm,
        max_mm,
        by_plane: by_bending_plane(&samples),
        samples,
        tracker_samples: tracker.len(),
        paired: all.len(),
        tracker_share_pct,
        model_share_pct,
        outliers,
        worst_outlier_mm,
        outliers_kept: opts.keep_outliers,
        runner_up,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A tip moving on a wobbly spiral, 100 Hz for 20 s.
    fn model() -> Vec<TimedPoint> {
        (0..2000)
            .map(|k| {
                let t = f64::from(k) * 0.01;
                TimedPoint {
                    t_s: t,
                    p: Point3::new(8.0 * (0.7 * t).cos(), 8.0 * (0.7 * t).sin(), 45.0 + 3.0 * (0.23 * t).sin()),
                }
            })
            .collect()
    }

    #[test]
    fn registration_recovers_a_known_frame_exactly() {
        let m: Vec<_> = model().iter().map(|p| p.p).collect();
        let truth = Isometry3::new(Vector3::new(120.0, -40.0, 15.0), Vector3::new(0.3, -1.1, 0.7));
        let t: Vec<_> = m.iter().map(|p| truth.inverse() * p).collect();
        let (iso, rms) = register(&m, &t).unwrap();
        assert!(rms < 1e-9, "{rms}");
        assert!((iso.translation.vector - truth.translation.vector).norm() < 1e-9);
        assert!(iso.rotation.angle_to(&truth.rotation) < 1e-12);
        let line: Vec<_> = (0..20).map(|k| Point3::new(f64::from(k), 0.0, 0.0)).collect();
        assert_eq!(register(&line, &line).unwrap_err(), ValidationError::Degenerate);
    }

    #[test]
    fn validation_recovers_the_offset_and_reports_the_injected_noise() {
        let m = model();
        let truth = Isometry3::new(Vector3::new(-60.0, 210.0, 35.0), Vector3::new(-0.4, 0.2, 2.0));
        let offset = 1.37;
        let sigma = 0.25; // mm per axis
        let mut rng = 7u64;
        // the tracker at 40 Hz, starting later, in its own frame and clock
        let tracker: Vec<TimedPoint> = (0..700)
            .filter_map(|k| {
                let tm = 0.5 + f64::from(k) * 0.025;
                let p = sample(&m, tm)?;
                let noisy = p + Vector3::new(standard_normal(&mut rng), standard_normal(&mut rng), standard_normal(&mut rng)) * sigma;
                Some(TimedPoint {
                    t_s: tm + offset,
                    p: truth.inverse() * noisy,
                })
            })
            .collect();
        let v = validate(&m, &tracker, 3.0).unwrap();
        // 30 ms at this tip speed (5.6 mm/s) is 0.17 mm, under the noise
        assert!((v.offset_s - offset).abs() < 0.03, "offset {}", v.offset_s);
        // the frame: where it puts the tracked points (the translation alone
        // is far from them, where a small turn moves it much)
        let centre = tracker.iter().fold(Vector3::zeros(), |a, p| a + p.p.coords) / tracker.len() as f64;
        let c = Point3::from(centre);
        let moved = (v.base_from_tracker * c - truth * c).norm();
        let turn = v.base_from_tracker.rotation.angle_to(&truth.rotation);
        // the path spans 16 x 16 x 6 mm: with 0.25 mm noise, about a degree of turn
        assert!(moved < 0.05 && turn < 0.02, "frame off by {moved} mm, {turn} rad");
        // the 3D error of isotropic noise: sigma * sqrt(3), within 10 %
        let expected = sigma * 3f64.sqrt();
        assert!((v.rmse_mm - expected).abs() < 0.1 * expected, "rmse {} vs {expected}", v.rmse_mm);
        assert!(v.max_mm > v.rmse_mm);
        // the spiral (radius 8 mm) sweeps every plane; the planes hold every pair
        let planes: Vec<_> = v.by_plane.iter().map(|p| p.plane_deg).collect();
        assert_eq!(planes, [Some(0), Some(45), Some(90), Some(135)]);
        assert_eq!(v.by_plane.iter().map(|p| p.pairs).sum::<usize>(), v.pairs);
        for p in &v.by_plane {
            assert!((p.rmse_mm - expected).abs() < 0.2 * expected, "{p:?}");
        }
    }

    #[test]
    fn bending_planes_fold_and_bin() {
        let at = |deg: f64, r: f64| {
            let a = deg.to_radians();
            bending_plane_deg(&Point3::new(r * a.cos(), r * a.sin(), 40.0))
        };
        assert_eq!(at(0.0, 5.0), Some(0));
        assert_eq!(at(180.0, 5.0), Some(0), "phi and phi + 180 are one plane");
        assert_eq!(at(-45.0, 5.0), Some(135));
        assert_eq!(at(100.0, 5.0), Some(90));
        assert_eq!(at(170.0, 5.0), Some(0), "nearest 45 deg, wrapping at 180");
        assert_eq!(at(60.0, 0.5), None, "straight");
        // a sample with a known error lands in its plane, alone
        let s = [
            (0.0, Point3::new(0.0, 6.0, 40.0), Point3::new(0.0, 6.0, 41.0), 1.0),
            (0.1, Point3::new(0.0, 6.0, 40.0), Point3::new(0.0, 6.0, 43.0), 3.0),
            (0.2, Point3::new(0.2, 0.1, 45.0), Point3::new(0.2, 0.1, 45.5), 0.5),
        ];
        let p = by_bending_plane(&s);
        assert_eq!(p.len(), 2);
        assert_eq!((p[0].plane_deg, p[0].pairs), (None, 1));
        assert_eq!((p[1].plane_deg, p[1].pairs, p[1].max_mm), (Some(90), 2, 3.0));
        assert!((p[1].rmse_mm - 5f64.sqrt()).abs() < 1e-12);
    }
}

//! Where a hall bump peaks, from the samples of a Home sweep, in fixed
//! memory: a 4096-bin histogram of the hall readings gives the background
//! (their median) and the height, and a least-squares parabola through the
//! samples in the top 30 % of the bump gives the peak's place. The same rule
//! as the console's `dissector_core::calibration::fit_peak` (which works on
//! the telemetry's samples), in `f32` for the microcontroller's FPU, with
//! positions taken relative to the samples' centre so that `f32` keeps them
//! to a fraction of a count.

/// Samples a sweep keeps; past this every other one is dropped (the
/// sweep's resolution halves, its span is kept).
pub const SAMPLES_MAX: usize = 2048;

/// How a fit ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fit {
    Found { position: f32, amplitude: u16 },
    Flat,
    AtEdge,
    NotAPeak,
}

/// A sweep's samples.
pub struct Sweep {
    x: heapless::Vec<i32, SAMPLES_MAX>,
    y: heapless::Vec<u16, SAMPLES_MAX>,
    /// Every `stride`-th offered sample is kept.
    stride: u32,
    offered: u32,
    /// Samples seen in all (what the HomeResult reports).
    pub seen: u32,
}

impl Default for Sweep {
    fn default() -> Self {
        Self::new()
    }
}

impl Sweep {
    #[must_use]
    pub const fn new() -> Self {
        Self {
            x: heapless::Vec::new(),
            y: heapless::Vec::new(),
            stride: 1,
            offered: 0,
            seen: 0,
        }
    }

    pub fn clear(&mut self) {
        *self = Self::new();
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.x.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// One sample: the lead's magnetic count and the hall reading.
    pub fn push(&mut self, x: i32, y: u16) {
        self.seen = self.seen.saturating_add(1);
        self.offered += 1;
        if self.offered < self.stride {
            return;
        }
        self.offered = 0;
        if self.x.is_full() {
            // keep every other sample, and from now on every other offered
            let n = self.x.len();
            for k in 0..n / 2 {
                if let (Some(&a), Some(&b)) = (self.x.get(2 * k + 1), self.y.get(2 * k + 1))
                    && let (Some(x), Some(y)) = (self.x.get_mut(k), self.y.get_mut(k))
                {
                    (*x, *y) = (a, b);
                }
            }
            self.x.truncate(n / 2);
            self.y.truncate(n / 2);
            self.stride = self.stride.saturating_mul(2);
        }
        let _ = self.x.push(x);
        let _ = self.y.push(y);
    }

    /// The peak, if the samples show one at least `min_amplitude` over the
    /// background.
    #[must_use]
    pub fn fit(&self, min_amplitude: f32) -> Fit {
        let n = self.x.len();
        if n < 20 {
            return Fit::NotAPeak;
        }
        let mut hist = [0u16; 4096]; // 12-bit ADC readings; a larger one is not a reading: left out
        for &y in &self.y {
            if let Some(h) = hist.get_mut(usize::from(y)) {
                *h += 1;
            }
        }
        let (mut below, mut background) = (0usize, 0u16);
        for (v, &c) in hist.iter().enumerate() {
            below += usize::from(c);
            if below > n / 2 {
                background = v as u16;
                break;
            }
        }
        let (lo, hi) = self.y.iter().fold((u16::MAX, 0), |(a, b), &y| (a.min(y), b.max(y)));
        let _ = lo;
        let amplitude = f32::from(hi) - f32::from(background);
        if amplitude < min_amplitude {
            return Fit::Flat;
        }
        let cut = f32::from(background) + 0.7 * amplitude;
        let (xmin, xmax) = self.x.iter().fold((i32::MAX, i32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        let (mut tmin, mut tmax, mut count, mut sum) = (i32::MAX, i32::MIN, 0u32, 0i64);
        for (&x, &y) in self.x.iter().zip(&self.y) {
            if f32::from(y) >= cut {
                tmin = tmin.min(x);
                tmax = tmax.max(x);
                count += 1;
                sum += i64::from(x);
            }
        }
        let span = (i64::from(xmax) - i64::from(xmin)) as f32;
        if ((i64::from(tmin) - i64::from(xmin)) as f32) < 0.02 * span || ((i64::from(xmax) - i64::from(tmax)) as f32) < 0.02 * span {
            return Fit::AtEdge;
        }
        if count < 5 || i64::from(xmax) - i64::from(xmin) > i64::from(i32::MAX / 2) {
            return Fit::NotAPeak;
        }
        // within [xmin, xmax], and every x - centre fits an i32: the
        // differences convert to f32 in one instruction on the M4
        let centre = sum.div_euclid(i64::from(count)) as i32;
        let scale = ((i64::from(tmax) - i64::from(tmin)) as f32 * 0.5).max(1.0);
        let inv_scale = 1.0 / scale;
        // normal equations of y = a u^2 + b u + c, u = (x - centre) / scale
        let mut s = [0f32; 5]; // sums of u^0 … u^4
        let mut t = [0f32; 3]; // sums of y, u y, u^2 y
        for (&x, &y) in self.x.iter().zip(&self.y) {
            let y = f32::from(y);
            if y < cut {
                continue;
            }
            let u = x.wrapping_sub(centre) as f32 * inv_scale;
            let u2 = u * u;
            s[0] += 1.0;
            s[1] += u;
            s[2] += u2;
            s[3] += u2 * u;
            s[4] += u2 * u2;
            t[0] += y;
            t[1] += u * y;
            t[2] += u2 * y;
        }
        // [s4 s3 s2; s3 s2 s1; s2 s1 s0] [a b c]' = [t2 t1 t0]', by Cramer
        let m = [[s[4], s[3], s[2]], [s[3], s[2], s[1]], [s[2], s[1], s[0]]];
        let r = [t[2], t[1], t[0]];
        let det = det3(m);
        if det.is_nan() || det.abs() <= f32::MIN_POSITIVE {
            return Fit::NotAPeak;
        }
        let with = |col: usize| {
            let mut k = m;
            for (row, v) in k.iter_mut().zip(r) {
                if let Some(c) = row.get_mut(col) {
                    *c = v;
                }
            }
            det3(k) / det
        };
        let (a, b) = (with(0), with(1));
        if a.is_nan() || a >= 0.0 {
            return Fit::NotAPeak;
        }
        let u = -b / (2.0 * a);
        if u.is_nan() || u.abs() > 1.5 {
            return Fit::NotAPeak;
        }
        Fit::Found {
            position: centre as f32 + u * scale,
            amplitude: amplitude.clamp(0.0, 65535.0) as u16,
        }
    }
}

fn det3(m: [[f32; 3]; 3]) -> f32 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bump(centre: f32, from: i32, to: i32, n: i32, seed: u64) -> Sweep {
        let mut rng = fastrand::Rng::with_seed(seed);
        let mut s = Sweep::new();
        for k in 0..n {
            let x = from + ((to - from) as i64 * i64::from(k) / i64::from(n - 1)) as i32;
            let d = (x as f32 - centre) / 4096.0;
            let y = 2048.0 + 900.0 * libm::expf(-d * d) + (rng.f32() - 0.5) * 4.0;
            s.push(x, y.round() as u16);
        }
        s
    }

    #[test]
    fn the_peak_is_found_between_samples_to_a_count() {
        for (c, seed) in [(0.0, 1), (1234.5, 2), (-2500.25, 3), (30_000.7, 4)] {
            let s = bump(c, c as i32 - 30_000, c as i32 + 30_000, 3000, seed);
            let Fit::Found { position, amplitude } = s.fit(225.0) else {
                panic!("{c}: {:?}", s.fit(225.0))
            };
            assert!((position - c).abs() < 3.0, "{c}: {position}");
            assert!((850..=905).contains(&amplitude), "{amplitude}");
            assert!(s.len() <= SAMPLES_MAX && s.seen == 3000);
        }
    }

    #[test]
    fn a_sweep_past_the_peak_or_beside_it_is_not_a_peak() {
        assert_eq!(
            bump(0.0, 2000, 20_000, 1000, 5).fit(225.0),
            Fit::AtEdge,
            "starts on the bump's flank at its top"
        );
        assert_eq!(bump(0.0, 40_000, 60_000, 1000, 6).fit(225.0), Fit::Flat);
        assert_eq!(Sweep::new().fit(225.0), Fit::NotAPeak);
    }
}

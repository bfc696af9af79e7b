//! One constant-curvature arc in its own bending plane (spec section 2).
//!
//! With `c = cos theta`, `n = sin theta`, an arc of backbone length `s` ends at
//! `p = (s (1 - c)/theta, 0, s n/theta)` with rotation `Ry(theta)`. The two
//! shape functions `f1 = (1 - c)/theta`, `f2 = n/theta` and their derivatives
//! are evaluated without cancellation: `f1 = sin(theta/2) sinc(theta/2)`, and
//! series where a closed form would divide by a tiny number. They are smooth
//! and exact to rounding through `theta = 0`.

use nalgebra::{Matrix3, Vector3};

/// `sin x / x`.
#[must_use]
pub fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-3 {
        let x2 = x * x;
        1.0 - x2 / 6.0 * (1.0 - x2 / 20.0)
    } else {
        x.sin() / x
    }
}

/// Values of the arc's shape functions at one angle.
#[derive(Debug, Clone, Copy)]
pub struct ArcShape {
    pub cos: f64,
    pub sin: f64,
    /// `(1 - cos theta) / theta`
    pub f1: f64,
    /// `sin theta / theta`
    pub f2: f64,
    /// `d f1 / d theta`
    pub df1: f64,
    /// `d f2 / d theta`
    pub df2: f64,
}

impl ArcShape {
    #[must_use]
    pub fn new(theta: f64) -> Self {
        let (sin, cos) = theta.sin_cos();
        let half = 0.5 * theta;
        let half_sin = half.sin();
        // sinc from the sines already at hand (one trig call fewer each)
        let sinc_of = |x: f64, sin_x: f64| if x.abs() < 1e-3 { sinc(x) } else { sin_x / x };
        let f1 = half_sin * sinc_of(half, half_sin);
        let f2 = sinc_of(theta, sin);
        let t2 = theta * theta;
        // f1' = (sin - f1)/theta has no cancellation, only 0/0 at 0.
        let df1 = if theta.abs() < 1e-3 {
            0.5 - t2 / 8.0 + t2 * t2 / 144.0
        } else {
            (sin - f1) / theta
        };
        // f2' = (cos - f2)/theta cancels to -theta/3: use the series below 0.1
        // (truncation < 1e-19 there).
        let df2 = if theta.abs() < 0.1 {
            theta
                * (-1.0 / 3.0 + t2 * (1.0 / 30.0 + t2 * (-1.0 / 840.0 + t2 * (1.0 / 45360.0 + t2 * (-1.0 / 3991680.0 + t2 / 518918400.0)))))
        } else {
            (cos - f2) / theta
        };
        Self {
            cos,
            sin,
            f1,
            f2,
            df1,
            df2,
        }
    }

    /// `Ry(theta)`.
    #[must_use]
    pub fn rotation(&self) -> Matrix3<f64> {
        Matrix3::new(self.cos, 0.0, self.sin, 0.0, 1.0, 0.0, -self.sin, 0.0, self.cos)
    }

    /// `d Ry / d theta`.
    #[must_use]
    pub fn rotation_derivative(&self) -> Matrix3<f64> {
        Matrix3::new(-self.sin, 0.0, self.cos, 0.0, 0.0, 0.0, -self.cos, 0.0, -self.sin)
    }

    /// End point of an arc of backbone length `s_mm`.
    #[must_use]
    pub fn end_in_base(&self, s_mm: f64) -> Vector3<f64> {
        Vector3::new(s_mm * self.f1, 0.0, s_mm * self.f2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shape_functions_match_closed_forms_away_from_zero() {
        for &t in &[0.2, 0.5, 1.0, -0.7, 2.5] {
            let a = ArcShape::new(t);
            let f1 = (1.0 - f64::cos(t)) / t;
            let f2 = f64::sin(t) / t;
            assert!((a.f1 - f1).abs() < 1e-15);
            assert!((a.f2 - f2).abs() < 1e-15);
            assert!((a.df1 - (t * t.sin() - (1.0 - t.cos())) / (t * t)).abs() < 1e-14);
            assert!((a.df2 - (t * t.cos() - t.sin()) / (t * t)).abs() < 1e-14);
        }
    }

    #[test]
    fn shape_functions_are_smooth_through_zero() {
        // Both sides of each switch between series and closed form agree,
        // and derivatives match central differences of the values.
        for &t in &[1e-3, 0.1, -1e-3, -0.1] {
            let lo = ArcShape::new(t * (1.0 - 1e-12));
            let hi = ArcShape::new(t * (1.0 + 1e-12));
            // the two arguments are 2e-12 |t| apart; any jump would be larger
            let tol = 1e-15 + 3e-12 * t.abs();
            assert!((lo.f1 - hi.f1).abs() < tol);
            assert!((lo.f2 - hi.f2).abs() < tol);
            assert!((lo.df1 - hi.df1).abs() < tol);
            assert!((lo.df2 - hi.df2).abs() < tol);
        }
        let z = ArcShape::new(0.0);
        assert_eq!((z.f1, z.f2, z.df1, z.df2), (0.0, 1.0, 0.5, 0.0));
        for &t in &[0.0, 1e-6, 5e-4, 2e-3, 0.05, 0.3] {
            let h = 1e-6;
            let (a, b) = (ArcShape::new(t - h), ArcShape::new(t + h));
            let s = ArcShape::new(t);
            assert!(((b.f1 - a.f1) / (2.0 * h) - s.df1).abs() < 1e-8, "df1 at {t}");
            assert!(((b.f2 - a.f2) / (2.0 * h) - s.df2).abs() < 1e-8, "df2 at {t}");
        }
    }
}

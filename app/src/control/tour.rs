//! Demo mode's tour: with no input for a while (and the drives on), the
//! loop follows the paper's spiral and then its circle in tip mode, over
//! and over; any input takes over at once.

use dissector_core::paths;
use nalgebra::Point3;

/// The scripted path: the spiral, then the circle, then again.
pub struct Tour {
    targets: Vec<Point3<f64>>,
    /// Seconds per target.
    dwell_s: f64,
    start_us: u64,
}

impl Tour {
    #[must_use]
    pub fn new(start_us: u64) -> Self {
        let mut targets: Vec<Point3<f64>> = paths::spiral().iter().map(|t| t.tip_in_base).collect();
        targets.extend(paths::circle().iter().step_by(4).map(|t| t.tip_in_base));
        Self {
            targets,
            dwell_s: 0.35,
            start_us,
        }
    }

    /// The target at `t_us`, interpolated between path points.
    #[must_use]
    pub fn target(&self, t_us: u64) -> Point3<f64> {
        let s = t_us.saturating_sub(self.start_us) as f64 * 1e-6 / self.dwell_s;
        let n = self.targets.len();
        let k = s.floor() as usize;
        let f = s - s.floor();
        let a = self.targets[k % n];
        let b = self.targets[(k + 1) % n];
        a + (b - a) * f
    }
}

/// When the tour runs.
pub struct TourState {
    tour: Option<Tour>,
    /// The operator's switch (on by default in demo mode).
    enabled: bool,
    /// Idle time before it starts by itself; `None`: never.
    after_idle_us: Option<u64>,
    last_input_us: u64,
}

impl TourState {
    #[must_use]
    pub fn new(after_idle_us: Option<u64>) -> Self {
        Self {
            tour: None,
            enabled: after_idle_us.is_some(),
            after_idle_us,
            last_input_us: 0,
        }
    }

    /// One tick: an input stops the tour; idle long enough with `may_start`
    /// (drives on, no wizard) starts it. Returns whether it started now.
    pub fn update(&mut self, now_us: u64, input: bool, may_start: bool) -> bool {
        if input {
            self.last_input_us = now_us;
            self.tour = None;
            return false;
        }
        let idle_enough = self
            .after_idle_us
            .is_some_and(|idle| now_us.saturating_sub(self.last_input_us) >= idle);
        if self.enabled && self.tour.is_none() && idle_enough && may_start {
            self.tour = Some(Tour::new(now_us));
            return true;
        }
        false
    }

    /// The operator's switch; off also stops a running tour.
    pub fn set_enabled(&mut self, on: bool) {
        self.enabled = on;
        if !on {
            self.tour = None;
        }
    }

    /// Stops a running tour (it may start again after the idle time).
    pub fn stop(&mut self) {
        self.tour = None;
    }

    #[must_use]
    pub fn running(&self) -> Option<&Tour> {
        self.tour.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_path_is_followed_point_by_point_and_wraps() {
        let tour = Tour::new(1_000_000);
        let n = tour.targets.len();
        assert_eq!(tour.target(1_000_000), tour.targets[0]);
        let mid = tour.target(1_000_000 + 175_000);
        assert!((mid - (tour.targets[0] + (tour.targets[1] - tour.targets[0]) * 0.5)).norm() < 1e-9);
        let wrapped = tour.target(1_000_000 + (n as u64) * 350_000);
        assert!((wrapped - tour.targets[0]).norm() < 1e-9, "after the last point: the first again");
    }

    #[test]
    fn it_starts_after_the_idle_time_only_when_allowed_and_input_takes_over() {
        let mut t = TourState::new(Some(3_000_000));
        assert!(!t.update(1_000_000, false, true), "not idle long enough");
        assert!(!t.update(3_000_000, false, false), "idle, but not allowed (drives off)");
        assert!(t.update(3_000_000, false, true), "idle and allowed: starts");
        assert!(!t.update(3_001_000, false, true), "already running");
        assert!(t.running().is_some());
        assert!(!t.update(4_000_000, true, true), "input takes over");
        assert!(t.running().is_none());
        assert!(!t.update(6_999_000, false, true), "idle counts from the last input");
        assert!(t.update(7_000_000, false, true));
        t.set_enabled(false);
        assert!(t.running().is_none());
        assert!(!t.update(20_000_000, false, true), "switched off");
        assert!(!TourState::new(None).update(u64::MAX, false, true), "never without an idle time");
    }
}

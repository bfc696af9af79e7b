//! The frame budget: the screen keeps its frame interval near a target by
//! choosing the render resolution of its two costly views (the 3D view and
//! the simulated endoscope) on the fly, as games' dynamic resolution does.
//!
//! Fed each frame's interval (the time from one frame to the next: on a
//! software rasteriser that is where the views' cost shows) and, where the
//! adapter writes timestamps, what the views' passes cost the GPU that
//! frame, it steps down a fixed ladder of resolutions when the smoothed
//! interval is over the target, and up again when there is room: with the
//! views' cost known, when the finer rung's cost (the present one's scaled
//! by its pixels, an upper bound: part of a view's cost is not per pixel)
//! still fits the target; without, when the interval has stayed well under
//! it. A step waits for the last one to show (hysteresis), so it does not
//! hunt. Pure logic: the tests feed it a cost model.

/// One rung: the 3D view's pixels per screen pixel (linear), and the
/// simulated endoscope's (linear, of its configured size).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Resolution {
    pub view3d: f32,
    pub endoscope: f32,
}

impl Resolution {
    /// The views' pixels, in shares of their full-resolution pixels (each
    /// view weighed alike).
    #[must_use]
    pub fn pixels(self) -> f64 {
        f64::from(self.view3d * self.view3d + self.endoscope * self.endoscope) / 2.0
    }
}

/// From full resolution down to the coarsest the screen accepts. The
/// simulated endoscope goes first: its cost is per pixel, where the 3D
/// view's is mostly its triangles and clears (`tests/frame_cost.rs`,
/// `milliseconds_per_view_and_resolution`, lavapipe on 2 cores of an AMD
/// EPYC: the endoscope 5.1 ms at 320×320 px, 2.8 ms at 240×240, 1.4 ms at
/// 160×160, 0.9 ms at 112×112; the 3D view 3.4 ms at full size, 2.2 ms at a
/// third), so the 3D view keeps its sharpness longest; at worst the
/// endoscope at about a third of its size and the 3D view at a third.
pub const LADDER: [Resolution; 7] = [
    Resolution {
        view3d: 1.0,
        endoscope: 1.0,
    },
    Resolution {
        view3d: 1.0,
        endoscope: 0.75,
    },
    Resolution {
        view3d: 1.0,
        endoscope: 0.5,
    },
    Resolution {
        view3d: 0.75,
        endoscope: 0.5,
    },
    Resolution {
        view3d: 0.5,
        endoscope: 0.5,
    },
    Resolution {
        view3d: 0.5,
        endoscope: 0.35,
    },
    Resolution {
        view3d: 0.35,
        endoscope: 0.35,
    },
];

#[derive(Debug, Clone)]
pub struct FrameBudget {
    /// The interval to hold, ms (33 ms is 30 frames a second).
    pub target_ms: f64,
    /// Under this share of the target for long enough, a finer rung.
    pub up_share: f64,
    rung: usize,
    smoothed_ms: Option<f64>,
    /// Frames since the last step.
    since_step: u32,
    /// Frames in a row over the target.
    over: u32,
    /// The views' GPU time a frame, smoothed (where the adapter writes
    /// timestamps), ms.
    views_ms: Option<f64>,
    /// Frames seen.
    frames: u64,
    /// The rung last left for being over budget, and when: not tried again
    /// for [`RETRY_AFTER`] frames, so the budget does not hunt.
    too_costly: Option<(usize, u64)>,
}

/// Frames in a row over budget before a step down (one slow frame, a
/// stall or a log line's layout, is not the views' cost).
const DOWN_AFTER: u32 = 8;
/// Frames a step up waits for: longer, so that the finer rung is tried
/// only when the coarser has held for a while.
const UP_AFTER: u32 = 90;
/// With the views' cost known, a finer rung is taken when its predicted
/// interval is within this share of the target.
const FIT_SHARE: f64 = 0.9;
/// Frames before a rung found too costly is tried again (the scene may
/// have become cheaper): about half a minute at 50 frames a second.
pub const RETRY_AFTER: u64 = 1500;

impl FrameBudget {
    /// A budget of `target_ms` a frame, starting on `rung` of [`LADDER`].
    #[must_use]
    pub fn new(target_ms: f64, rung: usize) -> Self {
        Self {
            target_ms,
            up_share: 0.75,
            rung: rung.min(LADDER.len() - 1),
            smoothed_ms: None,
            since_step: 0,
            over: 0,
            views_ms: None,
            frames: 0,
            too_costly: None,
        }
    }

    #[must_use]
    pub fn resolution(&self) -> Resolution {
        LADDER[self.rung]
    }

    #[must_use]
    pub fn rung(&self) -> usize {
        self.rung
    }

    /// The smoothed frame interval, ms.
    #[must_use]
    pub fn smoothed_ms(&self) -> Option<f64> {
        self.smoothed_ms
    }

    /// The views' GPU time a frame, smoothed, ms (none without timestamps).
    #[must_use]
    pub fn views_ms(&self) -> Option<f64> {
        self.views_ms
    }

    /// One frame's interval, and what the views' passes read back this
    /// frame cost the GPU (`None`: the adapter has no timestamps), ms; true
    /// when the resolution changed.
    pub fn frame(&mut self, interval_ms: f64, views_gpu_ms: Option<f64>) -> bool {
        if !interval_ms.is_finite() || interval_ms <= 0.0 {
            return false;
        }
        if let Some(v) = views_gpu_ms.filter(|v| v.is_finite() && *v >= 0.0) {
            self.views_ms = Some(self.views_ms.map_or(v, |s| 0.9 * s + 0.1 * v));
        }
        self.frames += 1;
        // a frame after a pause (the window hidden, a stall) says little
        // about the views' cost: it counts as two budgets at most
        let ms = interval_ms.min(2.0 * self.target_ms);
        let s = self.smoothed_ms.map_or(ms, |s| 0.8 * s + 0.2 * ms);
        self.smoothed_ms = Some(s);
        self.since_step = self.since_step.saturating_add(1);
        // over budget: the average, and this frame itself (a few stalled
        // frames lift the average for a while, the frames after them are
        // within budget again)
        self.over = if s > self.target_ms && ms > self.target_ms {
            self.over.saturating_add(1)
        } else {
            0
        };
        if self.over >= DOWN_AFTER && self.since_step >= DOWN_AFTER && self.rung + 1 < LADDER.len() {
            self.too_costly = Some((self.rung, self.frames));
            self.rung += 1;
            self.since_step = 0;
            self.over = 0;
            return true;
        }
        let blocked = self
            .too_costly
            .is_some_and(|(k, at)| self.rung > 0 && k == self.rung - 1 && self.frames - at < RETRY_AFTER);
        let room = match self.views_ms {
            // the finer rung's views cost at most their pixels' share more
            Some(v) if self.rung > 0 => {
                let grow = LADDER[self.rung - 1].pixels() / LADDER[self.rung].pixels();
                s + v * (grow - 1.0) < FIT_SHARE * self.target_ms
            }
            _ => s < self.up_share * self.target_ms,
        };
        if room && self.since_step >= UP_AFTER && self.rung > 0 && !blocked {
            self.rung -= 1;
            self.since_step = 0;
            // the next rung's cost is not known yet: start its averages afresh
            self.smoothed_ms = None;
            self.views_ms = None;
            return true;
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame's cost on a slow machine: egui's own part plus the views'
    /// pixels (what `frame_cost` measured on lavapipe before issue 18 made
    /// the endoscope cheaper: the 3D view 2.9 ms at full resolution, the
    /// endoscope 32 ms).
    fn cost(r: Resolution) -> f64 {
        12.0 + 2.9 * f64::from(r.view3d * r.view3d) + 32.0 * f64::from(r.endoscope * r.endoscope)
    }

    #[test]
    fn a_slow_machine_settles_on_the_finest_rung_within_budget() {
        let mut b = FrameBudget::new(33.0, 0);
        for _ in 0..600 {
            let c = cost(b.resolution());
            b.frame(c, None);
        }
        let r = b.resolution();
        assert!(cost(r) <= 33.0, "{r:?}: {} ms", cost(r));
        // and not coarser than it needs: the next finer rung is over budget
        assert!(b.rung() > 0 && cost(LADDER[b.rung() - 1]) > 33.0 * b.up_share, "{r:?}");
    }

    #[test]
    fn it_does_not_hunt_between_two_rungs() {
        let mut b = FrameBudget::new(33.0, 0);
        let mut steps = Vec::new();
        for k in 0..6000u64 {
            let c = cost(b.resolution());
            if b.frame(c, None) && k > 300 {
                steps.push(k);
            }
        }
        // once settled, only a retry of the finer rung now and then (a step
        // up and straight back down), at most one a RETRY_AFTER
        assert!(steps.len() <= 2 * (6000 / RETRY_AFTER as usize), "{steps:?}");
        for pair in steps.chunks(2) {
            if let [up, down] = pair {
                assert!(down - up <= 20, "a failed retry comes straight back: {steps:?}");
            }
        }
    }

    #[test]
    fn one_slow_frame_is_not_a_step_down() {
        // 24 ms: within budget, not far enough under it to step up
        let mut b = FrameBudget::new(28.0, 2);
        for _ in 0..100 {
            b.frame(24.0, None);
        }
        for _ in 0..3 {
            b.frame(200.0, None);
        }
        for _ in 0..20 {
            b.frame(24.0, None);
        }
        assert_eq!(b.rung(), 2, "three stalled frames are no cost of the views");
    }

    /// Today's software rasteriser: egui and the present cost most of the
    /// frame, the views a little (3D view 3.4 ms at full size, the
    /// endoscope 5.1 ms, drawn every other frame).
    fn today(r: Resolution) -> (f64, f64) {
        let views = 3.4 * f64::from(r.view3d * r.view3d) + 0.5 * 5.1 * f64::from(r.endoscope * r.endoscope);
        (17.0 + views, views)
    }

    #[test]
    fn with_the_views_cost_known_it_climbs_where_the_interval_alone_would_not() {
        // 17 ms of egui and present, the views 1 to 6 ms: every rung within
        // 28 ms; on the interval alone it climbs only while under
        // 0.75 x 28 = 21 ms, to rung 2
        for (known, rung) in [(true, 0), (false, 2)] {
            let mut b = FrameBudget::new(28.0, 4);
            for _ in 0..2000 {
                let (interval, views) = today(b.resolution());
                b.frame(interval, known.then_some(views));
            }
            assert_eq!(b.rung(), rung, "views' cost known: {known}");
        }
        // and a machine where the finer rung would not fit stays coarse
        let mut b = FrameBudget::new(28.0, 4);
        for _ in 0..2000 {
            let (interval, views) = today(b.resolution());
            b.frame(interval + 6.0, Some(views));
        }
        let (interval, _) = today(b.resolution());
        assert!(interval + 6.0 <= 28.0, "within budget on rung {}", b.rung());
        assert!(b.rung() > 0, "full resolution would be {} ms", today(LADDER[0]).0 + 6.0);
    }

    #[test]
    fn a_fast_machine_climbs_to_full_resolution_and_a_stall_is_not_a_cost() {
        let mut b = FrameBudget::new(33.0, 3);
        for _ in 0..1000 {
            b.frame(8.0, None);
        }
        assert_eq!(b.rung(), 0);
        // a frame of a second (a stall): no step down
        assert!(!b.frame(1000.0, None));
        for _ in 0..3 {
            b.frame(8.0, None);
        }
        assert_eq!(b.rung(), 0);
        // nonsense is ignored
        assert!(!b.frame(f64::NAN, None) && !b.frame(-1.0, None));
    }
}

//! The loop's own figures: rate, jitter, late wake-ups, overruns, work per
//! iteration, input-to-command latency and inverse-solve times, over a
//! window of the last 5 000 samples each. Percentiles are taken by
//! selection (linear time), on the control thread, at most every 200 ms.

use crate::control::contract::LoopStats;
use std::cell::Cell;
use std::collections::VecDeque;

/// Samples kept per figure.
const STATS_WINDOW: usize = 5000;
/// Percentiles are recomputed at most this often (a snapshot every 10 ms
/// must not select through five windows each time).
const STATS_EVERY_US: u64 = 200_000;

pub struct LoopFigures {
    period_us: f64,
    ticks: u64,
    first_tick_us: Option<u64>,
    last_tick_us: Option<u64>,
    jitter: VecDeque<f64>,
    latency: VecDeque<f64>,
    work: VecDeque<f64>,
    ik: VecDeque<f64>,
    overruns: u64,
    late_ticks: u64,
    cache: Cell<(u64, LoopStats)>,
}

/// The `p`-quantiles (each in 0 ... 1) of a window, by selection (linear
/// time, no full sort): the control thread computes these while it runs.
fn percentiles<const N: usize>(v: &VecDeque<f64>, ps: [f64; N]) -> [f64; N] {
    if v.is_empty() {
        return [0.0; N];
    }
    let mut s: Vec<f64> = v.iter().copied().collect();
    let last = s.len() - 1;
    ps.map(|p| {
        let k = ((last as f64 * p).round() as usize).min(last);
        *s.select_nth_unstable_by(k, f64::total_cmp).1
    })
}

fn push(v: &mut VecDeque<f64>, x: f64) {
    if v.len() >= STATS_WINDOW {
        v.pop_front();
    }
    v.push_back(x);
}

impl LoopFigures {
    /// Figures of a loop meant to run at `rate_hz`.
    #[must_use]
    pub fn new(rate_hz: f64) -> Self {
        Self {
            period_us: 1e6 / rate_hz,
            ticks: 0,
            first_tick_us: None,
            last_tick_us: None,
            jitter: VecDeque::new(),
            latency: VecDeque::new(),
            work: VecDeque::new(),
            ik: VecDeque::new(),
            overruns: 0,
            late_ticks: 0,
            cache: Cell::new((0, LoopStats::default())),
        }
    }

    /// A tick starts at `now_us`: its distance from the period after the
    /// last one is jitter, more than half a period late is a late tick.
    /// Returns the time since the last tick, seconds (0 for the first).
    pub fn tick(&mut self, now_us: u64) -> f64 {
        if let Some(last) = self.last_tick_us {
            let dt = now_us.saturating_sub(last) as f64;
            push(&mut self.jitter, (dt - self.period_us).abs());
            if dt > 1.5 * self.period_us {
                self.late_ticks += 1;
            }
        }
        self.first_tick_us.get_or_insert(now_us);
        let dt_s = self.last_tick_us.map_or(0.0, |t| now_us.saturating_sub(t) as f64 * 1e-6);
        self.last_tick_us = Some(now_us);
        self.ticks += 1;
        dt_s
    }

    /// Work time of one iteration; longer than the period is an overrun.
    pub fn work(&mut self, us: f64) {
        if us > self.period_us {
            self.overruns += 1;
        }
        push(&mut self.work, us);
    }

    /// The last iteration's work, µs (0 before the first).
    #[must_use]
    pub fn last_work_us(&self) -> f64 {
        self.work.back().copied().unwrap_or(0.0)
    }

    /// Input-to-command latency of one sample.
    pub fn latency(&mut self, us: f64) {
        push(&mut self.latency, us);
    }

    /// Wall time of one inverse solve.
    pub fn ik(&mut self, us: f64) {
        push(&mut self.ik, us);
    }

    /// The figures, recomputed at most every 200 ms.
    #[must_use]
    pub fn stats(&self, now_us: u64) -> LoopStats {
        let (at, cached) = self.cache.get();
        if self.ticks > 0 && now_us.saturating_sub(at) < STATS_EVERY_US && cached.ticks > 0 {
            return cached;
        }
        let fresh = self.compute(now_us);
        self.cache.set((now_us, fresh));
        fresh
    }

    /// The figures over the whole window, now.
    #[must_use]
    pub fn compute(&self, now_us: u64) -> LoopStats {
        let span = self.first_tick_us.map_or(0.0, |t| now_us.saturating_sub(t) as f64 * 1e-6);
        let jitter = percentiles(&self.jitter, [0.5, 0.99, 1.0]);
        let latency = percentiles(&self.latency, [0.5, 0.99, 1.0]);
        let work = percentiles(&self.work, [0.99, 1.0]);
        let ik = percentiles(&self.ik, [0.5, 0.99, 1.0]);
        LoopStats {
            ticks: self.ticks,
            rate_hz: if span > 0.0 { (self.ticks - 1) as f64 / span } else { 0.0 },
            period_us: self.period_us,
            jitter_p50_us: jitter[0],
            jitter_p99_us: jitter[1],
            jitter_max_us: jitter[2],
            overruns: self.overruns,
            late_ticks: self.late_ticks,
            latency_p50_us: latency[0],
            latency_p99_us: latency[1],
            latency_max_us: latency[2],
            work_p99_us: work[0],
            work_max_us: work[1],
            ik_p50_us: ik[0],
            ik_p99_us: ik[1],
            ik_max_us: ik[2],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_by_selection_equal_those_of_the_sorted_window() {
        let v: VecDeque<f64> = (0..1001).map(|i| f64::from((i * 7919) % 1001)).collect();
        let mut sorted: Vec<f64> = v.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        assert_eq!(
            percentiles(&v, [0.0, 0.5, 0.99, 1.0]),
            [sorted[0], sorted[500], sorted[990], sorted[1000]]
        );
        assert_eq!(percentiles(&VecDeque::new(), [0.5]), [0.0]);
    }

    #[test]
    fn rate_jitter_late_ticks_and_overruns_follow_the_ticks_given() {
        let mut f = LoopFigures::new(1000.0);
        assert_eq!(f.tick(1_000), 0.0, "the first tick has no predecessor");
        // 999 ticks on time, then one 3 ms late
        for k in 2..=1000 {
            assert!((f.tick(k * 1000) - 1e-3).abs() < 1e-12);
        }
        assert!((f.tick(1_003_000) - 3e-3).abs() < 1e-12);
        f.work(400.0);
        f.work(1200.0); // longer than the period
        let s = f.compute(1_003_000);
        assert_eq!((s.ticks, s.late_ticks, s.overruns), (1001, 1, 1));
        assert!((s.rate_hz - 1000.0 / 1.002).abs() < 1e-9, "{}", s.rate_hz);
        assert_eq!((s.jitter_p50_us, s.jitter_max_us), (0.0, 2000.0));
        assert_eq!((s.work_max_us, f.last_work_us()), (1200.0, 1200.0));
        // cached for 200 ms, then fresh
        f.work(5000.0);
        assert_eq!(f.stats(1_003_000).work_max_us, 5000.0, "first call computes");
        f.work(7000.0);
        assert_eq!(f.stats(1_100_000).work_max_us, 5000.0, "within 200 ms: the cached figures");
        assert_eq!(f.stats(1_203_000).work_max_us, 7000.0, "after 200 ms: recomputed");
    }
}

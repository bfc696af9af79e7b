//! Demo mode's tour: with no input for a while (and the drives on), the
//! loop plays the planned chapters ([`TourPlan`]) over and over; any input
//! takes over at once. A tour begins with an approach in joint space from
//! wherever the tube is to the start of its chapter (no jump of the
//! target), and a tour stopped by the operator resumes, after the idle
//! time, at the chapter it was in, approached from where the tube is then.

use crate::control::contract::SegmentSel;
use crate::control::tour_plan::{Goal, TourPlan, blend, ease, joint_move_s};
use dissector_core::Joints;
use std::sync::Arc;

/// The approach's name on screen.
pub const APPROACH: &str = "Approach: to the tour's start";

/// A running tour.
pub struct Tour {
    plan: Arc<TourPlan>,
    start_us: u64,
    /// The approach: from the joints at the start, for its duration.
    from: Joints,
    approach_s: f64,
    /// The chapter the approach leads to, where the tour goes on.
    first: usize,
    /// Where that chapter starts in a round, s.
    first_at_s: f64,
}

impl Tour {
    /// A tour at `start_us` from the tube at `from`, going to chapter `first`.
    #[must_use]
    pub fn new(plan: Arc<TourPlan>, start_us: u64, from: Joints, first: usize) -> Self {
        let first = if plan.chapters.is_empty() { 0 } else { first % plan.chapters.len() };
        let approach_s = plan.chapters.get(first).map_or(0.0, |c| joint_move_s(&from, &c.start));
        let first_at_s = plan.chapters[..first].iter().map(|c| c.duration_s()).sum();
        Self {
            plan,
            start_us,
            from,
            approach_s,
            first,
            first_at_s,
        }
    }

    /// The chapter (its index, `None` in the approach) and the time into
    /// it at `t_us`.
    fn locate(&self, t_us: u64) -> (Option<usize>, f64) {
        let mut t = t_us.saturating_sub(self.start_us) as f64 * 1e-6 - self.approach_s;
        if t < 0.0 || self.plan.chapters.is_empty() {
            return (None, t + self.approach_s);
        }
        let round = self.plan.duration_s();
        // from the first chapter on, round after round
        if round > 0.0 {
            t = (t + self.first_at_s) % round;
        }
        for (k, c) in self.plan.chapters.iter().enumerate() {
            if t < c.duration_s() {
                return (Some(k), t);
            }
            t -= c.duration_s();
        }
        (
            Some(self.plan.chapters.len() - 1),
            self.plan.chapters.last().map_or(0.0, |c| c.duration_s()),
        )
    }

    /// The goal at `t_us`.
    #[must_use]
    pub fn goal(&self, t_us: u64) -> Goal {
        match self.locate(t_us) {
            (Some(k), t) => self.plan.chapters[k].goal_at(t),
            (None, t) => {
                let to = self.plan.chapters.get(self.first).map_or(self.from, |c| c.start);
                Goal::Joints(blend(&self.from, &to, ease(t / self.approach_s.max(1e-9))), SegmentSel::Proximal)
            }
        }
    }

    /// The chapter's name at `t_us`.
    #[must_use]
    pub fn chapter_name(&self, t_us: u64) -> &'static str {
        match self.locate(t_us) {
            (Some(k), _) => self.plan.chapters[k].name,
            (None, _) => APPROACH,
        }
    }

    /// The chapter at `t_us` (the one the approach leads to, during it).
    #[must_use]
    pub fn chapter_index(&self, t_us: u64) -> usize {
        self.locate(t_us).0.unwrap_or(self.first)
    }
}

/// When the tour runs.
pub struct TourState {
    tour: Option<Tour>,
    plan: Arc<TourPlan>,
    /// The operator's switch (on by default in demo mode).
    enabled: bool,
    /// Idle time before it starts by itself; `None`: never.
    after_idle_us: Option<u64>,
    last_input_us: u64,
    /// Where a stopped tour goes on.
    resume_at: usize,
}

impl TourState {
    #[must_use]
    pub fn new(after_idle_us: Option<u64>, plan: Arc<TourPlan>) -> Self {
        Self {
            tour: None,
            plan,
            enabled: after_idle_us.is_some(),
            after_idle_us,
            last_input_us: 0,
            resume_at: 0,
        }
    }

    /// Another plan (another phantom): a running tour stops, the next
    /// starts at the first chapter.
    pub fn set_plan(&mut self, plan: Arc<TourPlan>) {
        self.plan = plan;
        self.tour = None;
        self.resume_at = 0;
    }

    #[must_use]
    pub fn plan(&self) -> &TourPlan {
        &self.plan
    }

    /// One tick: an input stops the tour; idle long enough with `may_start`
    /// (drives on, no wizard) and the tube at `from`, it starts. Returns
    /// whether it started now.
    pub fn update(&mut self, now_us: u64, input: bool, may_start: bool, from: Option<Joints>) -> bool {
        if input {
            self.last_input_us = now_us;
            self.stop_at(now_us);
            return false;
        }
        let idle_enough = self
            .after_idle_us
            .is_some_and(|idle| now_us.saturating_sub(self.last_input_us) >= idle);
        if let Some(from) = from
            && self.enabled
            && self.tour.is_none()
            && idle_enough
            && may_start
        {
            self.tour = Some(Tour::new(self.plan.clone(), now_us, from, self.resume_at));
            return true;
        }
        false
    }

    fn stop_at(&mut self, now_us: u64) {
        if let Some(t) = self.tour.take() {
            self.resume_at = t.chapter_index(now_us);
        }
    }

    /// The operator's switch; off also stops a running tour.
    pub fn set_enabled(&mut self, on: bool, now_us: u64) {
        self.enabled = on;
        if !on {
            self.stop_at(now_us);
        }
    }

    /// Stops a running tour (it may start again after the idle time).
    pub fn stop(&mut self, now_us: u64) {
        self.stop_at(now_us);
    }

    #[must_use]
    pub fn running(&self) -> Option<&Tour> {
        self.tour.as_ref()
    }

    /// The running tour's chapter at `now_us`.
    #[must_use]
    pub fn chapter(&self, now_us: u64) -> Option<&'static str> {
        self.tour.as_ref().map(|t| t.chapter_name(now_us))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dissector_core::Robot;
    use dissector_core::phantom::Phantom;

    fn plan() -> Arc<TourPlan> {
        Arc::new(TourPlan::new(&Robot::default(), Some(&Phantom::default())))
    }

    #[test]
    fn a_tour_approaches_from_where_the_tube_is_then_plays_the_chapters_and_wraps() {
        let plan = plan();
        let bent = Joints {
            q_p_mm: 3.0,
            d_p_mm: 1.0,
            phi_p_rad: 0.5,
            ..Joints::default()
        };
        let tour = Tour::new(plan.clone(), 1_000_000, bent, 0);
        assert_eq!(
            tour.goal(1_000_000),
            Goal::Joints(bent, SegmentSel::Proximal),
            "starts where the tube is"
        );
        assert_eq!(tour.chapter_name(1_000_000), APPROACH);
        let approach_us = (tour.approach_s * 1e6) as u64;
        let after = 1_000_000 + approach_us + 10;
        assert_eq!(tour.chapter_name(after), plan.chapters[0].name);
        let round_us = (plan.duration_s() * 1e6) as u64;
        assert_eq!(tour.chapter_name(after + round_us), plan.chapters[0].name, "round after round");
        assert_eq!(tour.chapter_name(after + round_us - 20), plan.chapters.last().unwrap().name);
    }

    #[test]
    fn it_starts_after_the_idle_time_only_when_allowed_and_input_takes_over() {
        let at = Some(Joints::default());
        let mut t = TourState::new(Some(3_000_000), plan());
        assert!(!t.update(1_000_000, false, true, at), "not idle long enough");
        assert!(!t.update(3_000_000, false, false, at), "idle, but not allowed (drives off)");
        assert!(!t.update(3_000_000, false, true, None), "idle, but no joints measured");
        assert!(t.update(3_000_000, false, true, at), "idle and allowed: starts");
        assert!(!t.update(3_001_000, false, true, at), "already running");
        assert!(t.running().is_some());
        assert!(!t.update(4_000_000, true, true, at), "input takes over");
        assert!(t.running().is_none());
        assert!(!t.update(6_999_000, false, true, at), "idle counts from the last input");
        assert!(t.update(7_000_000, false, true, at));
        t.set_enabled(false, 7_500_000);
        assert!(t.running().is_none());
        assert!(!t.update(20_000_000, false, true, at), "switched off");
        assert!(
            !TourState::new(None, plan()).update(u64::MAX, false, true, at),
            "never without an idle time"
        );
    }

    #[test]
    fn a_tour_stopped_by_input_resumes_at_its_chapter_from_where_the_tube_is() {
        let plan = plan();
        let mut t = TourState::new(Some(1_000_000), plan.clone());
        assert!(t.update(1_000_000, false, true, Some(Joints::default())));
        // well into the third chapter
        let tour = t.running().unwrap();
        let into: f64 = tour.approach_s + plan.chapters[..2].iter().map(|c| c.duration_s()).sum::<f64>() + 0.5;
        let now = 1_000_000 + (into * 1e6) as u64;
        assert_eq!(t.chapter(now), Some(plan.chapters[2].name));
        assert!(!t.update(now, true, true, None), "the operator takes over");
        let moved = Joints {
            q_p_mm: 4.0,
            ..Joints::default()
        };
        assert!(t.update(now + 1_000_000, false, true, Some(moved)));
        let again = t.running().unwrap();
        assert_eq!(
            again.goal(now + 1_000_000),
            Goal::Joints(moved, SegmentSel::Proximal),
            "from where the tube is"
        );
        assert_eq!(again.chapter_index(now + 1_000_000), 2, "towards the chapter it was in");
        let after = now + 1_000_000 + (again.approach_s * 1e6) as u64 + 1;
        assert_eq!(t.chapter(after), Some(plan.chapters[2].name));
    }
}

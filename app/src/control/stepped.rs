//! The control loop stepped by its reader on a simulated clock: each
//! [`ControlPort::latest`] moves time on by `frame_us` in ticks of the
//! loop's period. Deterministic: for UI tests and benchmarks, which drive
//! the real screen over the real controller without a thread.

use crate::control::contract::{ControlPort, Intent, Snapshot};
use crate::control::controller::Controller;
use std::cell::RefCell;
use std::sync::Arc;

pub struct SteppedControl {
    inner: RefCell<(Controller, u64)>,
    frame_us: u64,
}

impl SteppedControl {
    #[must_use]
    pub fn new(controller: Controller, frame_us: u64) -> Self {
        Self::starting_at(controller, 0, frame_us)
    }

    /// A controller already ticked up to `now_us` (a test that homed the
    /// unit before the screen opens), stepped on from there.
    #[must_use]
    pub fn starting_at(controller: Controller, now_us: u64, frame_us: u64) -> Self {
        Self {
            inner: RefCell::new((controller, now_us)),
            frame_us,
        }
    }
}

/// Ticks `c` from `*t_us` at its rate until its unit is homed with the
/// drives on (demo mode homes by itself), at most `limit_us`; whether it got there.
pub fn tick_until_homed(c: &mut Controller, t_us: &mut u64, limit_us: u64) -> bool {
    let period = (1e6 / c.rate_hz()).round().max(1.0) as u64;
    let end = *t_us + limit_us;
    while *t_us < end {
        *t_us += period;
        c.tick(*t_us);
        let s = c.snapshot(*t_us);
        if s.homing.homed() && s.device.enabled {
            // and a few ticks for the first command
            for _ in 0..20 {
                *t_us += period;
                c.tick(*t_us);
            }
            return true;
        }
    }
    false
}

impl ControlPort for SteppedControl {
    fn send(&self, intent: Intent) -> bool {
        let mut g = self.inner.borrow_mut();
        let now = g.1;
        g.0.handle(now, intent);
        true
    }
    fn latest(&self) -> Option<Arc<Snapshot>> {
        let mut g = self.inner.borrow_mut();
        let period = (1e6 / g.0.rate_hz()).round().max(1.0) as u64;
        let end = g.1 + self.frame_us;
        while g.1 < end {
            g.1 += period;
            let now = g.1;
            g.0.tick(now);
        }
        let now = g.1;
        Some(Arc::new(g.0.snapshot(now)))
    }
    fn now_us(&self) -> u64 {
        self.inner.borrow().1
    }
}

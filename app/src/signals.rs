//! SIGINT (Ctrl-C) and SIGTERM end a session the way closing the window
//! does: the control loop stops and the recording is finished (summary and
//! footer written), not cut off at its last flush. A second signal, when the
//! first could not be acted on, ends the process at once.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A flag set by the first SIGINT or SIGTERM.
#[derive(Clone, Debug)]
pub struct StopRequest(Arc<AtomicBool>);

impl StopRequest {
    /// Registers the handlers. If they cannot be installed the session runs
    /// on and a signal ends it the default way (said once, on stderr).
    #[must_use]
    pub fn install() -> Self {
        let flag = Arc::new(AtomicBool::new(false));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            // the conditional exit first: it sees the flag before this signal sets it
            let r = signal_hook::flag::register_conditional_shutdown(sig, 130, flag.clone())
                .and_then(|_| signal_hook::flag::register(sig, flag.clone()));
            if let Err(e) = r {
                eprintln!("dissector-console: cannot catch signal {sig} ({e}); a signal would cut the recording short");
            }
        }
        Self(flag)
    }

    /// Whether a signal asked the session to end.
    #[must_use]
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    /// Sleeps `d`, or less if a stop is requested meanwhile; true if it was.
    pub fn sleep(&self, d: std::time::Duration) -> bool {
        let until = std::time::Instant::now() + d;
        while !self.requested() {
            let now = std::time::Instant::now();
            if now >= until {
                return false;
            }
            std::thread::sleep((until - now).min(std::time::Duration::from_millis(20)));
        }
        true
    }
}

//! A device read on its own thread: whatever it does there (system calls,
//! a hot-plugged device opened and queried) never runs on the control
//! thread, which takes the latest state without waiting.

use crate::control::contract::{InputPoller, InputSample, Severity};
use std::sync::mpsc::{Receiver, TryRecvError};
use std::time::Duration;

/// A device read on its own thread ([`spawn_input_thread`]): it may block,
/// and whatever it does there (system calls, a hot-plugged device being
/// opened and queried) never runs on the control thread.
pub trait BlockingInput: Send + 'static {
    /// Waits up to `timeout` for the device's events, then says its state
    /// now (`t_us` is stamped by the caller); `None`: no device in use.
    fn wait(&mut self, timeout: Duration, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample>;
}

/// How long the input thread waits for events before it looks again.
const INPUT_WAIT: Duration = Duration::from_millis(5);
/// A held state is sent again this often, so the control loop can tell a
/// device held still (fresh samples) from a reader that stopped (samples
/// ageing past the input timeout, 100 ms: motion stops).
const HEARTBEAT_US: u64 = 10_000;

enum InputMsg {
    Log(Severity, String),
    State(Option<InputSample>),
}

/// The control thread's side of an input thread: each poll takes what the
/// thread sent, never waiting.
pub struct ThreadedPoller {
    name: &'static str,
    rx: Receiver<InputMsg>,
    latest: Option<InputSample>,
    ended: bool,
}

/// Runs `device` on a thread named `name`, its samples stamped by `clock`
/// (the control loop's clock, µs). The thread ends by itself once its
/// poller is dropped.
///
/// # Errors
/// The thread could not be started.
pub fn spawn_input_thread<D: BlockingInput>(
    name: &'static str,
    mut device: D,
    clock: impl Fn() -> u64 + Send + 'static,
) -> std::io::Result<ThreadedPoller> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<InputMsg>(256);
    std::thread::Builder::new().name(name.into()).spawn(move || {
        // off the control thread's processor, as the screen's thread is
        crate::platform::keep_off_control_cpu();
        let mut sent: Option<Option<InputSample>> = None;
        let mut sent_us = 0u64;
        loop {
            let mut lines = Vec::new();
            let state = device.wait(INPUT_WAIT, &mut |sev, text| lines.push((sev, text)));
            for (sev, text) in lines {
                if tx.send(InputMsg::Log(sev, text)).is_err() {
                    return;
                }
            }
            let now = clock();
            let changed = sent.is_none_or(|s| !same_state(s.as_ref(), state.as_ref()));
            let held = state.is_some() && now.saturating_sub(sent_us) >= HEARTBEAT_US;
            if changed || held {
                let stamped = state.map(|s| InputSample { t_us: now, ..s });
                if tx.send(InputMsg::State(stamped)).is_err() {
                    return; // the poller is gone
                }
                sent = Some(stamped);
                sent_us = now;
            }
        }
    })?;
    Ok(ThreadedPoller {
        name,
        rx,
        latest: None,
        ended: false,
    })
}

/// The same state, whenever it was taken.
fn same_state(a: Option<&InputSample>, b: Option<&InputSample>) -> bool {
    match (a, b) {
        (None, None) => true,
        (Some(a), Some(b)) => InputSample { t_us: 0, ..*a } == InputSample { t_us: 0, ..*b },
        _ => false,
    }
}

impl InputPoller for ThreadedPoller {
    fn poll(&mut self, _now_us: u64, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample> {
        // a toggle press taken in this poll is kept even if a later state
        // of the same poll came without it (the loop acts on it once: by its time)
        let mut toggle = false;
        loop {
            match self.rx.try_recv() {
                Ok(InputMsg::Log(sev, text)) => log(sev, text),
                Ok(InputMsg::State(s)) => {
                    toggle |= s.is_some_and(|s| s.toggle_segment);
                    self.latest = s;
                }
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    if !self.ended {
                        self.ended = true;
                        log(
                            Severity::Warning,
                            format!("The {} reader stopped: motion stopped (deadman released).", self.name),
                        );
                    }
                    self.latest = None;
                    break;
                }
            }
        }
        if toggle && let Some(s) = &mut self.latest {
            s.toggle_segment = true;
        }
        self.latest
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::contract::InputSource;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

    /// A device that plays `script` (one state per wait; its last one held),
    /// moving the shared test clock on 5 ms per wait; once `unplugged` it
    /// gives no state; after `panic_after` calls it fails as a crashed
    /// driver would.
    struct Scripted {
        script: Vec<Option<InputSample>>,
        calls: usize,
        clock: Arc<AtomicU64>,
        unplugged: Arc<AtomicBool>,
        panic_after: Option<usize>,
    }

    impl BlockingInput for Scripted {
        fn wait(&mut self, timeout: Duration, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample> {
            assert!(self.panic_after != Some(self.calls), "the driver crashed");
            if self.calls == 0 {
                log(Severity::Info, "Test pad connected.".into());
            }
            std::thread::sleep(Duration::from_micros(200));
            self.clock.fetch_add(timeout.as_micros() as u64, Ordering::SeqCst);
            let s = self.script[self.calls.min(self.script.len() - 1)];
            self.calls += 1;
            if self.unplugged.load(Ordering::SeqCst) { None } else { s }
        }
    }

    fn held(x: f64) -> InputSample {
        InputSample {
            x,
            deadman: true,
            ..InputSample::idle(0, InputSource::Gamepad)
        }
    }

    fn start(script: Vec<Option<InputSample>>, panic_after: Option<usize>) -> (ThreadedPoller, Arc<AtomicBool>) {
        let clock = Arc::new(AtomicU64::new(0));
        let unplugged = Arc::new(AtomicBool::new(false));
        let device = Scripted {
            script,
            calls: 0,
            clock: clock.clone(),
            unplugged: unplugged.clone(),
            panic_after,
        };
        let poller = spawn_input_thread("test pad", device, move || clock.load(Ordering::SeqCst)).unwrap();
        (poller, unplugged)
    }

    /// Polls until `done` holds of the latest sample (or 5 s), with the log.
    fn poll_until(p: &mut ThreadedPoller, done: impl Fn(Option<InputSample>) -> bool) -> (Option<InputSample>, Vec<String>) {
        let mut lines = Vec::new();
        let t0 = std::time::Instant::now();
        loop {
            let s = p.poll(0, &mut |_, text| lines.push(text));
            if done(s) || t0.elapsed() > Duration::from_secs(5) {
                return (s, lines);
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    #[test]
    fn a_state_held_still_keeps_arriving_fresh_and_its_log_reaches_the_loop() {
        let (mut p, _) = start(vec![Some(held(0.5))], None);
        let (s, lines) = poll_until(&mut p, |s| s.is_some_and(|s| s.t_us >= 100_000));
        let s = s.expect("a sample");
        assert!(s.t_us >= 100_000, "the held state was sent again with fresh stamps: {s:?}");
        assert!(s.deadman && (s.x - 0.5).abs() < 1e-12);
        assert_eq!(lines, vec!["Test pad connected.".to_owned()]);
    }

    #[test]
    fn a_device_gone_gives_no_sample() {
        let (mut p, unplug) = start(vec![Some(held(0.5))], None);
        let (s, _) = poll_until(&mut p, |s| s.is_some());
        assert!(s.is_some());
        unplug.store(true, Ordering::SeqCst);
        let (s, _) = poll_until(&mut p, |s| s.is_none());
        assert_eq!(s, None, "no device in use: no sample, so no motion");
    }

    #[test]
    fn a_reader_that_dies_stops_motion_and_says_so_once() {
        // it dies after 200 waits (at least a second): the first state is seen first
        let (mut p, _) = start(vec![Some(held(0.5))], Some(200));
        let (s, _) = poll_until(&mut p, |s| s.is_some());
        assert!(s.is_some());
        let (s, lines) = poll_until(&mut p, |s| s.is_none());
        assert_eq!(s, None);
        assert!(
            lines.iter().any(|l| l.contains("test pad reader stopped: motion stopped")),
            "{lines:?}"
        );
        let mut more = Vec::new();
        for _ in 0..3 {
            assert_eq!(p.poll(0, &mut |_, text| more.push(text)), None);
        }
        assert!(more.is_empty(), "said once: {more:?}");
    }

    #[test]
    fn a_toggle_press_is_not_lost_when_a_later_state_arrives_in_the_same_poll() {
        let press = InputSample {
            toggle_segment: true,
            ..held(0.1)
        };
        let (mut p, _) = start(vec![Some(press), Some(held(0.2))], None);
        // let both states arrive before the first poll
        std::thread::sleep(Duration::from_millis(100));
        let s = p.poll(0, &mut |_, _| {}).expect("a sample");
        assert!(s.toggle_segment, "the press was kept: {s:?}");
        assert!((s.x - 0.2).abs() < 1e-12, "the latest state: {s:?}");
    }
}

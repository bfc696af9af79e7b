//! Input devices for the control thread: a gamepad through gilrs, read on
//! its own thread; the wireless joystick (`device`), polled by the control
//! thread (one non-blocking read of its socket). The keyboard comes from the UI.

use crate::control::{InputPoller, InputSample, InputSource, SegmentSel, Severity};
use dissector_device::joystick::{JoystickLink, JoystickReceiver, SegmentSwitch, button};
use gilrs::{Axis, Button, EventType, Gilrs};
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
        crate::control::keep_off_control_cpu();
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

/// A gamepad: left stick = stick; the buttons as the configuration maps
/// them ([`crate::config::GamepadMapping`]). A gamepad unplugged mid-move
/// releases the deadman at once. Read on its own thread: gilrs reads every
/// device and the hot-plug monitor in each call, and opens and queries a
/// device plugged in: milliseconds the control thread must not spend.
pub struct GamepadInput {
    gilrs: Gilrs,
    active: Option<gilrs::GamepadId>,
    map: crate::config::GamepadMapping,
    toggle_pending: bool,
}

impl GamepadInput {
    fn handle(&mut self, ev: gilrs::Event, log: &mut dyn FnMut(Severity, String)) {
        match ev.event {
            EventType::Connected => {
                let name = self.gilrs.gamepad(ev.id).name().to_owned();
                log(Severity::Info, format!("Gamepad connected: {name}."));
                self.active.get_or_insert(ev.id);
            }
            EventType::Disconnected => {
                if self.active == Some(ev.id) {
                    self.active = None;
                    log(Severity::Warning, "Gamepad disconnected: motion stopped (deadman released).".into());
                }
            }
            EventType::ButtonPressed(b, _) if Some(ev.id) == self.active && b == self.map.toggle_segment => self.toggle_pending = true,
            _ => {
                self.active.get_or_insert(ev.id);
            }
        }
    }
}

impl BlockingInput for GamepadInput {
    fn wait(&mut self, timeout: Duration, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample> {
        let mut ev = self.gilrs.next_event_blocking(Some(timeout));
        while let Some(e) = ev {
            self.handle(e, log);
            ev = self.gilrs.next_event();
        }
        let id = self.active?;
        let pad = self.gilrs.connected_gamepad(id)?;
        let value = |b: Button| {
            pad.button_data(b)
                .map_or(if pad.is_pressed(b) { 1.0 } else { 0.0 }, |d| f64::from(d.value()))
        };
        Some(InputSample {
            t_us: 0,
            source: InputSource::Gamepad,
            x: f64::from(pad.value(Axis::LeftStickX)),
            y: f64::from(pad.value(Axis::LeftStickY)),
            advance: value(self.map.advance),
            retract: value(self.map.retract),
            deadman: self.map.deadman.iter().any(|&b| pad.is_pressed(b)),
            clutch: pad.is_pressed(self.map.clutch),
            segment: None,
            toggle_segment: std::mem::take(&mut self.toggle_pending),
            estop: pad.is_pressed(self.map.estop),
        })
    }
}

/// The gamepad, read on its own thread, its samples stamped by `clock`.
pub fn gamepad_poller(map: crate::config::GamepadMapping, clock: impl Fn() -> u64 + Send + 'static) -> Option<Box<dyn InputPoller>> {
    let gilrs = match Gilrs::new() {
        Ok(g) => g,
        Err(e) => {
            eprintln!("dissector-console: no gamepad support: {e}");
            return None;
        }
    };
    let input = GamepadInput {
        gilrs,
        active: None,
        map,
        toggle_pending: false,
    };
    match spawn_input_thread("gamepad", input, clock) {
        Ok(p) => Some(Box::new(p)),
        Err(e) => {
            eprintln!("dissector-console: no gamepad: its thread did not start ({e})");
            None
        }
    }
}

pub struct JoystickPoller {
    link: JoystickLink,
    /// Counter the clock started at: the receiver keeps its own times.
    was_live: bool,
}

impl JoystickPoller {
    /// Listens on `cfg.listen` for the paired joystick.
    ///
    /// # Errors
    /// The socket's error, in words.
    pub fn bind(cfg: &crate::config::JoystickConfig) -> Result<Self, String> {
        let receiver = JoystickReceiver::new(cfg.pairing_key.clone(), cfg.device_id, None);
        let link = JoystickLink::bind(cfg.listen, receiver)
            .map_err(|e| format!("cannot listen for the wireless joystick on {}: {e}", cfg.listen))?;
        Ok(Self { link, was_live: false })
    }
}

impl InputPoller for JoystickPoller {
    fn poll(&mut self, now_us: u64, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample> {
        let state = self.link.poll(now_us);
        match (&state, self.was_live) {
            (Some(_), false) => log(Severity::Info, "Wireless joystick connected.".into()),
            (None, true) => log(
                Severity::Warning,
                "Wireless joystick silent: motion stopped (deadman released).".into(),
            ),
            _ => {}
        }
        self.was_live = state.is_some();
        let s = state?;
        Some(InputSample {
            t_us: now_us,
            source: InputSource::Joystick,
            x: s.x,
            y: s.y,
            advance: if s.pressed(button::ADVANCE) { 1.0 } else { 0.0 },
            retract: if s.pressed(button::RETRACT) { 1.0 } else { 0.0 },
            deadman: s.pressed(button::DEADMAN),
            clutch: s.pressed(button::CLUTCH),
            segment: Some(match s.segment {
                SegmentSwitch::Proximal => SegmentSel::Proximal,
                SegmentSwitch::Distal => SegmentSel::Distal,
            }),
            toggle_segment: false,
            estop: s.pressed(button::ESTOP),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
        let (mut p, _) = start(vec![Some(held(0.5))], Some(3));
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

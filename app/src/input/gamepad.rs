//! The gamepad, through gilrs, read on its own `gamepad` thread.

use crate::config::GamepadMapping;
use crate::control::contract::{InputPoller, InputSample, InputSource, Severity};
use crate::input::thread::{BlockingInput, spawn_input_thread};
use gilrs::{Axis, Button, EventType, Gilrs};
use std::time::Duration;

/// A gamepad: left stick = stick; the buttons as the configuration maps
/// them ([`GamepadMapping`]). A gamepad unplugged mid-move
/// releases the deadman at once. Read on its own thread: gilrs reads every
/// device and the hot-plug monitor in each call, and opens and queries a
/// device plugged in: milliseconds the control thread must not spend.
pub struct GamepadInput {
    gilrs: Gilrs,
    active: Option<gilrs::GamepadId>,
    map: GamepadMapping,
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
pub fn gamepad_poller(map: GamepadMapping, clock: impl Fn() -> u64 + Send + 'static) -> Option<Box<dyn InputPoller>> {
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

//! Input devices polled by the control thread: a gamepad through gilrs.
//! (The keyboard comes from the UI; the wireless joystick from `device`.)

use crate::control::{InputPoller, InputSample, InputSource, Severity};
use gilrs::{Axis, Button, EventType, Gilrs};

/// A gamepad: left stick = stick, right/left trigger = advance/retract,
/// L1 (or A) held = deadman, R1 = clutch. A gamepad unplugged mid-move
/// releases the deadman at once.
pub struct GamepadPoller {
    gilrs: Gilrs,
    active: Option<gilrs::GamepadId>,
}

impl InputPoller for GamepadPoller {
    fn poll(&mut self, now_us: u64, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample> {
        while let Some(ev) = self.gilrs.next_event() {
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
                _ => {
                    self.active.get_or_insert(ev.id);
                }
            }
        }
        let id = self.active?;
        let pad = self.gilrs.connected_gamepad(id)?;
        let deadman = pad.is_pressed(Button::LeftTrigger) || pad.is_pressed(Button::South);
        Some(InputSample {
            t_us: now_us,
            source: InputSource::Gamepad,
            x: f64::from(pad.value(Axis::LeftStickX)),
            y: f64::from(pad.value(Axis::LeftStickY)),
            advance: pad.button_data(Button::RightTrigger2).map_or(0.0, |b| f64::from(b.value())),
            retract: pad.button_data(Button::LeftTrigger2).map_or(0.0, |b| f64::from(b.value())),
            deadman,
            clutch: pad.is_pressed(Button::RightTrigger),
        })
    }
}

/// The gamepad poller, when the gamepad library starts (it does with no
/// gamepad plugged in; it fails without the input subsystem).
pub fn gamepad_poller() -> Option<Box<dyn InputPoller>> {
    match Gilrs::new() {
        Ok(gilrs) => Some(Box::new(GamepadPoller { gilrs, active: None })),
        Err(e) => {
            eprintln!("dissector-console: no gamepad support: {e}");
            None
        }
    }
}

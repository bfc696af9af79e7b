//! Input devices polled by the control thread: a gamepad through gilrs.
//! (The keyboard comes from the UI; the wireless joystick from `device`.)

use crate::control::{InputPoller, InputSample, InputSource, SegmentSel, Severity};
use dissector_device::joystick::{JoystickLink, JoystickReceiver, SegmentSwitch, button};
use gilrs::{Axis, Button, EventType, Gilrs};

/// A gamepad: left stick = stick; the buttons as the configuration maps
/// them ([`crate::config::GamepadMapping`]). A gamepad unplugged mid-move
/// releases the deadman at once.
pub struct GamepadPoller {
    gilrs: Gilrs,
    active: Option<gilrs::GamepadId>,
    map: crate::config::GamepadMapping,
    toggle_pending: bool,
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
                EventType::ButtonPressed(b, _) if Some(ev.id) == self.active && b == self.map.toggle_segment => self.toggle_pending = true,
                _ => {
                    self.active.get_or_insert(ev.id);
                }
            }
        }
        let id = self.active?;
        let pad = self.gilrs.connected_gamepad(id)?;
        let value = |b: Button| {
            pad.button_data(b)
                .map_or(if pad.is_pressed(b) { 1.0 } else { 0.0 }, |d| f64::from(d.value()))
        };
        let sample = InputSample {
            t_us: now_us,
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
        };
        Some(sample)
    }
}

/// The gamepad poller, when the gamepad library starts (it does with no
/// gamepad plugged in; it fails without the input subsystem).
pub fn gamepad_poller(map: crate::config::GamepadMapping) -> Option<Box<dyn InputPoller>> {
    match Gilrs::new() {
        Ok(gilrs) => Some(Box::new(GamepadPoller {
            gilrs,
            active: None,
            map,
            toggle_pending: false,
        })),
        Err(e) => {
            eprintln!("dissector-console: no gamepad support: {e}");
            None
        }
    }
}

/// The wireless joystick (the paper's control unit) on UDP: stick, segment
/// switch, deadman, advance/retract, clutch and e-stop buttons. 100 ms
/// without a valid packet is no input.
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

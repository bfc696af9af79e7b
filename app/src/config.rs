//! The device configuration (`--config FILE`): which transport reaches the
//! actuation unit, which unit is expected, the control rate, the wireless
//! joystick's pairing. Validated on load; an error names the file, the
//! field, the value and what is allowed.
//!
//! ```toml
//! [device]
//! transport = "serial"        # "serial", "udp" or "sim"
//! serial = "/dev/ttyACM0"
//! baud = 1000000
//! # udp = "192.168.4.1:5005"
//! unit_serial = "DSX-0001"    # refuse any other unit
//!
//! [control]
//! rate_hz = 1000
//!
//! [gamepad]                   # optional; these are the defaults
//! deadman = ["LeftTrigger", "South"]   # any of them held
//! clutch = "RightTrigger"
//! advance = "RightTrigger2"
//! retract = "LeftTrigger2"
//! toggle_segment = "North"
//! estop = "Select"
//!
//! [joystick]                  # optional: the wireless control unit
//! listen = "0.0.0.0:5006"
//! device_id = 1
//! pairing_key = "<64 hex digits>"
//! ```

use serde::Deserialize;
use std::net::SocketAddr;
use std::path::Path;

#[derive(Debug, Clone, PartialEq)]
pub enum Transport {
    Serial {
        path: String,
        baud: u32,
    },
    Udp {
        unit: SocketAddr,
        local: SocketAddr,
    },
    /// The simulated unit, in-process (demo mode).
    Sim,
}

#[derive(Debug, Clone, PartialEq)]
pub struct JoystickConfig {
    pub listen: SocketAddr,
    pub device_id: u32,
    pub pairing_key: dissector_device::joystick::PairingKey,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DeviceConfig {
    pub transport: Transport,
    pub unit_serial: Option<String>,
    pub rate_hz: f64,
    pub joystick: Option<JoystickConfig>,
    pub gamepad: GamepadMapping,
}

impl Default for DeviceConfig {
    /// Demo mode.
    fn default() -> Self {
        Self {
            transport: Transport::Sim,
            unit_serial: None,
            rate_hz: 1000.0,
            joystick: None,
            gamepad: GamepadMapping::default(),
        }
    }
}

/// Gamepad buttons (gilrs names: South, East, North, West, LeftTrigger,
/// LeftTrigger2, RightTrigger, RightTrigger2, Select, Start, Mode,
/// LeftThumb, RightThumb, DPadUp, DPadDown, DPadLeft, DPadRight).
#[derive(Debug, Clone, PartialEq)]
pub struct GamepadMapping {
    pub deadman: Vec<gilrs::Button>,
    pub clutch: gilrs::Button,
    pub advance: gilrs::Button,
    pub retract: gilrs::Button,
    pub toggle_segment: gilrs::Button,
    pub estop: gilrs::Button,
}

impl Default for GamepadMapping {
    fn default() -> Self {
        use gilrs::Button as B;
        Self {
            deadman: vec![B::LeftTrigger, B::South],
            clutch: B::RightTrigger,
            advance: B::RightTrigger2,
            retract: B::LeftTrigger2,
            toggle_segment: B::North,
            estop: B::Select,
        }
    }
}

fn button(file: &str, name: &str, text: &str) -> Result<gilrs::Button, String> {
    use gilrs::Button as B;
    Ok(match text {
        "South" => B::South,
        "East" => B::East,
        "North" => B::North,
        "West" => B::West,
        "LeftTrigger" => B::LeftTrigger,
        "LeftTrigger2" => B::LeftTrigger2,
        "RightTrigger" => B::RightTrigger,
        "RightTrigger2" => B::RightTrigger2,
        "Select" => B::Select,
        "Start" => B::Start,
        "Mode" => B::Mode,
        "LeftThumb" => B::LeftThumb,
        "RightThumb" => B::RightThumb,
        "DPadUp" => B::DPadUp,
        "DPadDown" => B::DPadDown,
        "DPadLeft" => B::DPadLeft,
        "DPadRight" => B::DPadRight,
        other => {
            return Err(field(
                file,
                name,
                format!("{other:?}"),
                "a gilrs button name: South, East, North, West, LeftTrigger, LeftTrigger2, RightTrigger, RightTrigger2, Select, Start, Mode, LeftThumb, RightThumb, DPadUp, DPadDown, DPadLeft, DPadRight",
            ));
        }
    })
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    device: RawDevice,
    #[serde(default)]
    control: Option<RawControl>,
    #[serde(default)]
    joystick: Option<RawJoystick>,
    #[serde(default)]
    gamepad: Option<RawGamepad>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGamepad {
    #[serde(default)]
    deadman: Option<Vec<String>>,
    #[serde(default)]
    clutch: Option<String>,
    #[serde(default)]
    advance: Option<String>,
    #[serde(default)]
    retract: Option<String>,
    #[serde(default)]
    toggle_segment: Option<String>,
    #[serde(default)]
    estop: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDevice {
    transport: String,
    #[serde(default)]
    serial: Option<String>,
    #[serde(default)]
    baud: Option<u32>,
    #[serde(default)]
    udp: Option<String>,
    #[serde(default)]
    udp_local: Option<String>,
    #[serde(default)]
    unit_serial: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawControl {
    rate_hz: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoystick {
    listen: String,
    device_id: u32,
    pairing_key: String,
}

fn field(file: &str, name: &str, value: impl std::fmt::Display, allowed: &str) -> String {
    format!("{file}: `{name}` = {value} is not valid: {allowed}")
}

fn addr(file: &str, name: &str, text: &str) -> Result<SocketAddr, String> {
    text.parse()
        .map_err(|_| field(file, name, format!("{text:?}"), "an address with a port, such as 192.168.4.1:5005"))
}

impl DeviceConfig {
    /// Parses a device configuration; `file` names it in errors.
    ///
    /// # Errors
    /// A sentence naming the file, the field, the value and what is allowed.
    pub fn from_toml_str(file: &str, text: &str) -> Result<Self, String> {
        let raw: Raw = toml::from_str(text).map_err(|e| format!("{file}: {e}"))?;
        let d = &raw.device;
        let transport = match d.transport.as_str() {
            "sim" => Transport::Sim,
            "serial" => {
                let path = d.serial.clone().ok_or_else(|| {
                    field(
                        file,
                        "device.serial",
                        "(missing)",
                        "the serial device's path, with transport = \"serial\"",
                    )
                })?;
                let baud = d.baud.unwrap_or(1_000_000);
                if !(9600..=12_000_000).contains(&baud) {
                    return Err(field(file, "device.baud", baud, "9600 ... 12000000"));
                }
                Transport::Serial { path, baud }
            }
            "udp" => {
                let unit = addr(
                    file,
                    "device.udp",
                    d.udp
                        .as_deref()
                        .ok_or_else(|| field(file, "device.udp", "(missing)", "the unit's address, with transport = \"udp\""))?,
                )?;
                let local = addr(file, "device.udp_local", d.udp_local.as_deref().unwrap_or("0.0.0.0:0"))?;
                Transport::Udp { unit, local }
            }
            other => {
                return Err(field(
                    file,
                    "device.transport",
                    format!("{other:?}"),
                    "\"serial\", \"udp\" or \"sim\"",
                ));
            }
        };
        let rate_hz = raw.control.map_or(1000.0, |c| c.rate_hz);
        if !(rate_hz.is_finite() && (100.0..=5000.0).contains(&rate_hz)) {
            return Err(field(
                file,
                "control.rate_hz",
                rate_hz,
                "100 ... 5000 (the issue asks for at least 500)",
            ));
        }
        let joystick = match raw.joystick {
            None => None,
            Some(j) => Some(JoystickConfig {
                listen: addr(file, "joystick.listen", &j.listen)?,
                device_id: j.device_id,
                pairing_key: dissector_device::joystick::PairingKey::from_hex(&j.pairing_key)
                    .map_err(|e| field(file, "joystick.pairing_key", "(hidden)", &e))?,
            }),
        };
        let mut gamepad = GamepadMapping::default();
        if let Some(g) = raw.gamepad {
            if let Some(list) = g.deadman {
                if list.is_empty() {
                    return Err(field(file, "gamepad.deadman", "[]", "at least one button"));
                }
                gamepad.deadman = list.iter().map(|b| button(file, "gamepad.deadman", b)).collect::<Result<_, _>>()?;
            }
            for (slot, value, name) in [
                (&mut gamepad.clutch, g.clutch, "gamepad.clutch"),
                (&mut gamepad.advance, g.advance, "gamepad.advance"),
                (&mut gamepad.retract, g.retract, "gamepad.retract"),
                (&mut gamepad.toggle_segment, g.toggle_segment, "gamepad.toggle_segment"),
                (&mut gamepad.estop, g.estop, "gamepad.estop"),
            ] {
                if let Some(v) = value {
                    *slot = button(file, name, &v)?;
                }
            }
        }
        Ok(Self {
            transport,
            unit_serial: d.unit_serial.clone(),
            rate_hz,
            joystick,
            gamepad,
        })
    }

    /// Reads and parses a file.
    ///
    /// # Errors
    /// The file cannot be read, or [`DeviceConfig::from_toml_str`]'s errors.
    pub fn load(path: &Path) -> Result<Self, String> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read device configuration {name}: {e}"))?;
        Self::from_toml_str(&name, &text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serial_udp_and_sim() {
        let c = DeviceConfig::from_toml_str(
            "a.toml",
            "[device]\ntransport = \"serial\"\nserial = \"/dev/ttyACM0\"\nunit_serial = \"DSX-1\"\n",
        )
        .unwrap();
        assert_eq!(
            c.transport,
            Transport::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 1_000_000
            }
        );
        assert_eq!(c.unit_serial.as_deref(), Some("DSX-1"));
        let c = DeviceConfig::from_toml_str(
            "a.toml",
            "[device]\ntransport = \"udp\"\nudp = \"127.0.0.1:5005\"\n[control]\nrate_hz = 500\n",
        )
        .unwrap();
        assert!(matches!(c.transport, Transport::Udp { .. }));
        assert_eq!(c.rate_hz, 500.0);
        let key = "ab".repeat(32);
        let c = DeviceConfig::from_toml_str(
            "a.toml",
            &format!("[device]\ntransport = \"sim\"\n[joystick]\nlisten = \"0.0.0.0:5006\"\ndevice_id = 3\npairing_key = \"{key}\"\n"),
        )
        .unwrap();
        assert_eq!(c.joystick.unwrap().device_id, 3);
    }

    #[test]
    fn gamepad_mapping() {
        let c = DeviceConfig::from_toml_str(
            "a.toml",
            "[device]\ntransport = \"sim\"\n[gamepad]\ndeadman = [\"East\"]\nestop = \"Start\"\n",
        )
        .unwrap();
        assert_eq!(c.gamepad.deadman, vec![gilrs::Button::East]);
        assert_eq!(c.gamepad.estop, gilrs::Button::Start);
        assert_eq!(c.gamepad.clutch, GamepadMapping::default().clutch);
        let e = DeviceConfig::from_toml_str("a.toml", "[device]\ntransport = \"sim\"\n[gamepad]\nclutch = \"Trigger\"\n").unwrap_err();
        assert!(e.contains("gamepad.clutch") && e.contains("Trigger"), "{e}");
    }

    #[test]
    fn errors_name_file_field_and_value() {
        let e = DeviceConfig::from_toml_str("dev.toml", "[device]\ntransport = \"can\"\n").unwrap_err();
        assert!(
            e.contains("dev.toml") && e.contains("device.transport") && e.contains("\"can\""),
            "{e}"
        );
        let e = DeviceConfig::from_toml_str("dev.toml", "[device]\ntransport = \"serial\"\n").unwrap_err();
        assert!(e.contains("device.serial"), "{e}");
        let e = DeviceConfig::from_toml_str("dev.toml", "[device]\ntransport = \"udp\"\nudp = \"nowhere\"\n").unwrap_err();
        assert!(e.contains("device.udp") && e.contains("nowhere"), "{e}");
        let e = DeviceConfig::from_toml_str("dev.toml", "[device]\ntransport = \"sim\"\n[control]\nrate_hz = 20\n").unwrap_err();
        assert!(e.contains("control.rate_hz") && e.contains("20"), "{e}");
        let e = DeviceConfig::from_toml_str(
            "dev.toml",
            "[device]\ntransport = \"sim\"\n[joystick]\nlisten = \"0.0.0.0:5006\"\ndevice_id = 1\npairing_key = \"12\"\n",
        )
        .unwrap_err();
        assert!(
            e.contains("joystick.pairing_key") && !e.contains("\"12\""),
            "the key is not echoed: {e}"
        );
        let e = DeviceConfig::from_toml_str("dev.toml", "not toml").unwrap_err();
        assert!(e.starts_with("dev.toml"), "{e}");
    }
}

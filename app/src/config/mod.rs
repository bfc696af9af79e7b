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
//! calibration_dir = "calibration"   # <dir>/<unit serial>.toml, from the wizard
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
//! # counter_file = "joystick-1.counter"   # its last counter, beside this file
//!
//! [video]                     # optional; these are the defaults
//! source = "simulated"        # "simulated" (demo default) or "camera"
//! camera = 0                  # /dev/video<N>
//! # width = 1280; height = 720; fps = 30   # asked of the camera
//! rotation_deg = 0            # turns the image to match the handle mark
//! zoom = 1.0                  # digital zoom, 1 ... 4
//! snapshot_dir = "snapshots"
//! phantom = "assets/phantom.toml"   # the simulated endoscope's vessels
//! [video.simulated]
//! width_px = 320
//! height_px = 320
//! fov_deg = 90
//! light_falloff_mm = 12
//! ```

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

pub mod fields;
pub mod video;

use crate::config::fields::field;
use crate::config::video::{RawVideo, VideoConfig, video};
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
    /// The simulated unit, in-process: demo mode's, or one set up by a
    /// `[sim]` section (to try a bring-up without hardware).
    Sim(SimSettings),
}

/// Where a simulated unit wakes (`[sim] power_on`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimPowerOn {
    /// At the joints' zero.
    Zero,
    /// Within a few motor turns of it.
    Near,
    /// Anywhere within the joint ranges.
    Random,
}

/// The in-process simulated unit (`[sim]`; the defaults are demo mode's).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimSettings {
    pub serial: String,
    pub seed: u64,
    pub power_on: SimPowerOn,
    /// Demo mode's unit, whose built-in calibration is used (else it is a
    /// unit of its own identity, calibrated by the wizard, its file in
    /// `calibration_dir`).
    pub demo: bool,
    /// Claims to be hardware in its HelloReply (to try a simulated
    /// calibration on "hardware").
    pub as_hardware: bool,
}

impl Default for SimSettings {
    fn default() -> Self {
        Self {
            serial: "SIM-DEMO".into(),
            seed: 1,
            power_on: SimPowerOn::Zero,
            demo: true,
            as_hardware: false,
        }
    }
}

impl Transport {
    /// Demo mode: the in-process simulated unit with its built-in calibration.
    #[must_use]
    pub fn is_demo(&self) -> bool {
        matches!(self, Transport::Sim(s) if s.demo)
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct JoystickConfig {
    pub listen: SocketAddr,
    pub device_id: u32,
    pub pairing_key: dissector_device::joystick::PairingKey,
    /// Where the highest counter accepted is kept across the console's
    /// restarts (beside the configuration by default, `joystick-<id>.counter`).
    pub counter_file: std::path::PathBuf,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DeviceConfig {
    pub transport: Transport,
    pub unit_serial: Option<String>,
    /// Where the calibration wizard saves, and the console loads, each
    /// unit's calibration (`<dir>/<serial>.toml`).
    pub calibration_dir: std::path::PathBuf,
    pub rate_hz: f64,
    pub joystick: Option<JoystickConfig>,
    pub gamepad: GamepadMapping,
    pub video: VideoConfig,
}

impl Default for DeviceConfig {
    /// Demo mode.
    fn default() -> Self {
        Self {
            transport: Transport::Sim(SimSettings::default()),
            unit_serial: None,
            calibration_dir: "calibration".into(),
            rate_hz: 1000.0,
            joystick: None,
            gamepad: GamepadMapping::default(),
            video: VideoConfig::default(),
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
    #[serde(default)]
    video: Option<RawVideo>,
    #[serde(default)]
    sim: Option<RawSim>,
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
    #[serde(default)]
    calibration_dir: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSim {
    #[serde(default)]
    serial: Option<String>,
    #[serde(default)]
    seed: Option<u64>,
    #[serde(default)]
    power_on: Option<String>,
    #[serde(default)]
    as_hardware: Option<bool>,
}

/// The simulated unit a `[sim]` section sets up (none: demo mode's).
fn sim_settings(file: &str, raw: Option<&RawSim>) -> Result<SimSettings, String> {
    let Some(r) = raw else { return Ok(SimSettings::default()) };
    let serial = r.serial.clone().unwrap_or_else(|| "SIM-0001".into());
    if serial.is_empty() || serial.len() > 32 || !serial.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(field(
            file,
            "sim.serial",
            format!("{serial:?}"),
            "1 to 32 letters, digits, '-' or '_'",
        ));
    }
    let power_on = match r.power_on.as_deref().unwrap_or("near") {
        "zero" => SimPowerOn::Zero,
        "near" => SimPowerOn::Near,
        "random" => SimPowerOn::Random,
        other => {
            return Err(field(
                file,
                "sim.power_on",
                format!("{other:?}"),
                "\"zero\", \"near\" or \"random\"",
            ));
        }
    };
    Ok(SimSettings {
        serial,
        seed: r.seed.unwrap_or(1),
        power_on,
        demo: false,
        as_hardware: r.as_hardware.unwrap_or(false),
    })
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
    #[serde(default)]
    counter_file: Option<String>,
}

/// `text` with every run of 16 or more hex digits hidden: a parser's
/// message may quote part of a garbled line, and the only such run a
/// configuration holds is the joystick's pairing key (a secret).
fn hide_hex(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut run = String::new();
    let flush = |run: &mut String, out: &mut String| {
        if run.chars().count() >= 16 {
            out.push_str("(hex digits hidden)");
        } else {
            out.push_str(run);
        }
        run.clear();
    };
    for c in text.chars() {
        if c.is_ascii_hexdigit() {
            run.push(c);
        } else {
            flush(&mut run, &mut out);
            out.push(c);
        }
    }
    flush(&mut run, &mut out);
    out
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
        let raw: Raw =
            toml::from_str(text).map_err(|e| format!("{file}: {}", hide_hex(&dissector_core::calibration::toml_error(text, &e))))?;
        let d = &raw.device;
        let transport = match d.transport.as_str() {
            "sim" => Transport::Sim(sim_settings(file, raw.sim.as_ref())?),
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
                counter_file: j.counter_file.map_or_else(
                    || {
                        Path::new(file)
                            .parent()
                            .unwrap_or(Path::new("."))
                            .join(format!("joystick-{}.counter", j.device_id))
                    },
                    std::path::PathBuf::from,
                ),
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
            calibration_dir: match &d.calibration_dir {
                Some(dir) if dir.trim().is_empty() => {
                    return Err(field(file, "device.calibration_dir", "\"\"", "a folder"));
                }
                Some(dir) => dir.into(),
                None => "calibration".into(),
            },
            rate_hz,
            joystick,
            gamepad,
            video: video(file, raw.video)?,
        })
    }

    /// Reads and parses a file.
    ///
    /// # Errors
    /// The file cannot be read, or [`DeviceConfig::from_toml_str`]'s errors.
    pub fn load(path: &Path) -> Result<Self, String> {
        let name = path.display().to_string();
        let text = crate::limits::read_text(path, crate::limits::CONFIG).map_err(|e| e.to_string())?;
        Self::from_toml_str(&name, &text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::video::VideoSourceKind;

    #[test]
    fn a_parse_error_never_shows_a_run_of_hex_digits() {
        let key = "0a".repeat(32);
        let text = format!(
            "[device]\ntransport = \"sim\"\n[joystick]\nlisten = \"127.0.0.1:5006\"\ndevice_id = 3\npair{}ing = 1\n",
            &key[..40]
        );
        let e = DeviceConfig::from_toml_str("c.toml", &text).unwrap_err();
        assert!(!e.contains("0a0a0a0a0a0a0a0a"), "{e}");
        assert_eq!(
            hide_hex("line 3: `ab12` and deadbeefdeadbeef00 x"),
            "line 3: `ab12` and (hex digits hidden) x"
        );
    }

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
        let e = DeviceConfig::from_toml_str("dev.toml", "[device]\ntransport = \"sim\"\n[video]\nsource = \"webcam\"\n").unwrap_err();
        assert!(e.contains("video.source") && e.contains("webcam"), "{e}");
        let e = DeviceConfig::from_toml_str("dev.toml", "[device]\ntransport = \"sim\"\n[video]\nzoom = 9\n").unwrap_err();
        assert!(e.contains("video.zoom"), "{e}");
        let e = DeviceConfig::from_toml_str("dev.toml", "[device]\ntransport = \"sim\"\n[video.simulated]\nfov_deg = 200\n").unwrap_err();
        assert!(e.contains("video.simulated.fov_deg") && e.contains("200"), "{e}");
        let e = DeviceConfig::from_toml_str(
            "dev.toml",
            "[device]\ntransport = \"sim\"\n[video]\nphantom = \"/nonexistent.toml\"\n",
        )
        .unwrap_err();
        assert!(e.contains("video.phantom") && e.contains("/nonexistent.toml"), "{e}");
        let c = DeviceConfig::from_toml_str(
            "dev.toml",
            "[device]\ntransport = \"sim\"\n[video]\nsource = \"camera\"\ncamera = 2\nwidth = 640\nheight = 480\nrotation_deg = 90\n[video.simulated]\nfov_deg = 70\n",
        )
        .unwrap();
        assert_eq!(c.video.source, Some(VideoSourceKind::Camera));
        assert_eq!((c.video.camera, c.video.request.width, c.video.rotation_deg), (2, Some(640), 90.0));
        assert_eq!(c.video.simulated.fov_deg, 70.0);
        let e = DeviceConfig::from_toml_str("dev.toml", "not toml").unwrap_err();
        assert!(e.starts_with("dev.toml"), "{e}");
    }
}

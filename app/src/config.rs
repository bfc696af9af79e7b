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
    /// Where the calibration wizard saves, and the console loads, each
    /// unit's calibration (`<dir>/<serial>.toml`).
    pub calibration_dir: std::path::PathBuf,
    pub rate_hz: f64,
    pub joystick: Option<JoystickConfig>,
    pub gamepad: GamepadMapping,
    pub video: VideoConfig,
}

/// Where the endoscope image comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoSourceKind {
    /// The simulated endoscope inside the phantom.
    Simulated,
    /// A camera through nokhwa.
    Camera,
}

#[derive(Debug, Clone, PartialEq)]
pub struct VideoConfig {
    /// `None`: the simulated endoscope in demo mode, the camera otherwise.
    pub source: Option<VideoSourceKind>,
    pub camera: u32,
    pub request: crate::video::FormatRequest,
    pub rotation_deg: f64,
    pub zoom: f64,
    pub snapshot_dir: std::path::PathBuf,
    pub phantom: dissector_core::phantom::Phantom,
    pub simulated: crate::endoscope::EndoscopeSettings,
}

impl Default for VideoConfig {
    fn default() -> Self {
        Self {
            source: None,
            camera: 0,
            request: crate::video::FormatRequest::default(),
            rotation_deg: 0.0,
            zoom: 1.0,
            snapshot_dir: "snapshots".into(),
            phantom: dissector_core::phantom::Phantom::default(),
            simulated: crate::endoscope::EndoscopeSettings::default(),
        }
    }
}

impl Default for DeviceConfig {
    /// Demo mode.
    fn default() -> Self {
        Self {
            transport: Transport::Sim,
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
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVideo {
    #[serde(default)]
    source: Option<String>,
    #[serde(default)]
    camera: Option<u32>,
    #[serde(default)]
    width: Option<u32>,
    #[serde(default)]
    height: Option<u32>,
    #[serde(default)]
    fps: Option<u32>,
    #[serde(default)]
    rotation_deg: Option<f64>,
    #[serde(default)]
    zoom: Option<f64>,
    #[serde(default)]
    snapshot_dir: Option<String>,
    #[serde(default)]
    phantom: Option<String>,
    #[serde(default)]
    simulated: Option<RawSimulated>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimulated {
    #[serde(default)]
    width_px: Option<u32>,
    #[serde(default)]
    height_px: Option<u32>,
    #[serde(default)]
    fov_deg: Option<f64>,
    #[serde(default)]
    light_falloff_mm: Option<f64>,
}

fn video(file: &str, raw: Option<RawVideo>) -> Result<VideoConfig, String> {
    let mut v = VideoConfig::default();
    let Some(r) = raw else { return Ok(v) };
    v.source = match r.source.as_deref() {
        None => None,
        Some("simulated") => Some(VideoSourceKind::Simulated),
        Some("camera") => Some(VideoSourceKind::Camera),
        Some(other) => return Err(field(file, "video.source", format!("{other:?}"), "\"simulated\" or \"camera\"")),
    };
    v.camera = r.camera.unwrap_or(0);
    for (name, value) in [("video.width", r.width), ("video.height", r.height)] {
        if let Some(x) = value
            && !(16..=8192).contains(&x)
        {
            return Err(field(file, name, x, "16 ... 8192 pixels"));
        }
    }
    if r.width.is_some() != r.height.is_some() {
        return Err(field(
            file,
            "video.width",
            "(one of width, height)",
            "both video.width and video.height, or neither",
        ));
    }
    if let Some(f) = r.fps
        && !(1..=240).contains(&f)
    {
        return Err(field(file, "video.fps", f, "1 ... 240"));
    }
    v.request = crate::video::FormatRequest {
        width: r.width,
        height: r.height,
        fps: r.fps,
    };
    v.rotation_deg = r.rotation_deg.unwrap_or(0.0);
    if !(v.rotation_deg.is_finite() && (-360.0..=360.0).contains(&v.rotation_deg)) {
        return Err(field(file, "video.rotation_deg", v.rotation_deg, "-360 ... 360 degrees"));
    }
    v.zoom = r.zoom.unwrap_or(1.0);
    if !(v.zoom.is_finite() && (1.0..=4.0).contains(&v.zoom)) {
        return Err(field(file, "video.zoom", v.zoom, "1 ... 4"));
    }
    if let Some(d) = r.snapshot_dir {
        v.snapshot_dir = d.into();
    }
    if let Some(p) = r.phantom {
        let text = std::fs::read_to_string(&p).map_err(|e| format!("{file}: `video.phantom`: cannot read {p}: {e}"))?;
        v.phantom = dissector_core::phantom::Phantom::from_toml_str(&text).map_err(|e| format!("{p}: {e}"))?;
    }
    if let Some(s) = r.simulated {
        let d = crate::endoscope::EndoscopeSettings::default();
        let w = s.width_px.unwrap_or(d.width_px);
        let h = s.height_px.unwrap_or(d.height_px);
        for (name, x) in [("video.simulated.width_px", w), ("video.simulated.height_px", h)] {
            if !(32..=2048).contains(&x) {
                return Err(field(file, name, x, "32 ... 2048 pixels"));
            }
        }
        let fov = s.fov_deg.unwrap_or(d.fov_deg);
        if !(fov.is_finite() && (20.0..=170.0).contains(&fov)) {
            return Err(field(file, "video.simulated.fov_deg", fov, "20 ... 170 degrees"));
        }
        let fall = s.light_falloff_mm.unwrap_or(d.light_falloff_mm);
        if !(fall.is_finite() && (0.5..=500.0).contains(&fall)) {
            return Err(field(file, "video.simulated.light_falloff_mm", fall, "0.5 ... 500 mm"));
        }
        v.simulated = crate::endoscope::EndoscopeSettings {
            width_px: w,
            height_px: h,
            fov_deg: fov,
            light_falloff_mm: fall,
        };
    }
    Ok(v)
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

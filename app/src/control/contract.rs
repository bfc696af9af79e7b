//! The control loop's contract with whoever watches or steers it: what the
//! operator asks ([`Intent`]), what an input device says ([`InputSample`]),
//! what the screen shows ([`Snapshot`]), and the port it all goes through
//! ([`ControlPort`]). The screen, the replay and the input pollers see the
//! loop only through this file. Imports nothing of the crate.

use dissector_core::Joints;
use dissector_device::supervisor::DeviceSnapshot;
use nalgebra::Point3;
use std::sync::Arc;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// The stick bends the selected segment (paper Fig. design g).
    Segment,
    /// The stick moves the tip in the camera image; IK every tick.
    Tip,
}

impl Mode {
    /// As the recording and the log name it.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Mode::Segment => "segment",
            Mode::Tip => "tip",
        }
    }
}

/// How tip mode's tip follows its target, said as it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackState {
    /// On the target, within the solver's tolerance.
    Following,
    /// The target is reachable but the per-tick step limit (the joints'
    /// velocity limits) holds the tip back: it gets there.
    CatchingUp,
    /// The position is met, the asked direction is not.
    DirectionNotHeld,
    /// The target is outside the workspace: the tip holds at the closest
    /// reachable point (the clamp point).
    OutOfReach,
}

impl TrackState {
    /// What the recording's `/control/tick` `ik_status` says. The names
    /// are those of `dissector_core::IkStatus`, meaning what they say:
    /// "Unreachable" only when the target is out of the workspace, a
    /// reachable target the step limit holds back is "CatchingUp".
    pub const NAMES: [(TrackState, &'static str); 4] = [
        (TrackState::Following, "Converged"),
        (TrackState::CatchingUp, "CatchingUp"),
        (TrackState::DirectionNotHeld, "PositionOnly"),
        (TrackState::OutOfReach, "Unreachable"),
    ];

    #[must_use]
    pub fn name(self) -> &'static str {
        Self::NAMES.iter().find(|(s, _)| *s == self).map_or("", |(_, n)| n)
    }

    #[must_use]
    pub fn from_name(name: &str) -> Option<Self> {
        Self::NAMES.iter().find(|(_, n)| *n == name).map(|(s, _)| *s)
    }

    /// As the screen says it, at a glance.
    #[must_use]
    pub fn words(self) -> &'static str {
        match self {
            TrackState::Following => "on target",
            TrackState::CatchingUp => "catching up",
            TrackState::DirectionNotHeld => "direction not held",
            TrackState::OutOfReach => "OUT OF REACH",
        }
    }
}

/// Tip mode's outcome this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracking {
    pub state: TrackState,
    /// How far the tip the commanded joints give is from the target asked
    /// (before any clamp), mm: the lag when catching up, how far outside
    /// the workspace the target is when out of reach.
    pub lag_mm: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SegmentSel {
    Proximal,
    Distal,
}

impl SegmentSel {
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            SegmentSel::Proximal => "proximal",
            SegmentSel::Distal => "distal",
        }
    }

    /// The other segment.
    #[must_use]
    pub fn other(self) -> Self {
        match self {
            SegmentSel::Proximal => SegmentSel::Distal,
            SegmentSel::Distal => SegmentSel::Proximal,
        }
    }
}

/// Where the current input comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum InputSource {
    None,
    Keyboard,
    Gamepad,
    Joystick,
    Tour,
}

/// One sample of an input device, stamped with the time it was taken.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct InputSample {
    pub t_us: u64,
    pub source: InputSource,
    /// Stick, each in [-1, 1]; y up.
    pub x: f64,
    pub y: f64,
    /// Triggers or keys, each in [0, 1].
    pub advance: f64,
    pub retract: f64,
    pub deadman: bool,
    pub clutch: bool,
    /// A segment selection switch's position, where the device has one.
    pub segment: Option<SegmentSel>,
    /// A segment toggle button was pressed (once per press).
    pub toggle_segment: bool,
    /// The device's e-stop button.
    pub estop: bool,
}

impl InputSample {
    #[must_use]
    pub fn idle(t_us: u64, source: InputSource) -> Self {
        Self {
            t_us,
            source,
            x: 0.0,
            y: 0.0,
            advance: 0.0,
            retract: 0.0,
            deadman: false,
            clutch: false,
            segment: None,
            toggle_segment: false,
            estop: false,
        }
    }
}

/// What the operator asks of the controller.
#[derive(Debug, Clone, PartialEq)]
pub enum Intent {
    SetMode(Mode),
    SelectSegment(SegmentSel),
    ToggleSegment,
    /// Live motion scale, 0.1 … 2.
    Scale(f64),
    EStop,
    Reset,
    Enable,
    Disable,
    /// The keyboard's state (the UI sends it every frame).
    Keys(InputSample),
    /// The scripted demo tour on or off.
    Tour(bool),
    /// The calibration wizard.
    Calibration(CalibrationIntent),
    /// Homing: Start, Retry, Cancel, or an answer to its question.
    Homing(dissector_device::homing::Action),
}

/// What the screen asks of the calibration wizard.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationIntent {
    /// Open the wizard (drives off, teleoperation paused); the time stamps
    /// the calibration it makes (UTC, RFC 3339).
    Open { created_utc: String },
    /// An operator action inside it.
    Act(dissector_device::calibration::Action),
    /// Close it (a running step is cancelled first).
    Close,
    /// Use this calibration from now on (saved by the screen); `from` says
    /// where it was saved.
    Use {
        calibration: Box<dissector_core::calibration::CalibrationFile>,
        from: String,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    Info,
    Warning,
    Error,
}

#[derive(Debug, Clone, PartialEq)]
pub struct LogLine {
    pub t_us: u64,
    pub severity: Severity,
    pub text: String,
}

/// Loop timing and latency figures.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopStats {
    pub ticks: u64,
    pub rate_hz: f64,
    pub period_us: f64,
    pub jitter_p50_us: f64,
    pub jitter_p99_us: f64,
    pub jitter_max_us: f64,
    /// Iterations whose work took longer than the period.
    pub overruns: u64,
    /// Ticks that started more than half a period late (the OS woke the
    /// thread late).
    pub late_ticks: u64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    /// Work time of one iteration (inputs, IK, supervisor, link).
    pub work_p99_us: f64,
    pub work_max_us: f64,
    /// Inverse solves in tip mode: wall time, microseconds (0 when none).
    pub ik_p50_us: f64,
    pub ik_p99_us: f64,
    pub ik_max_us: f64,
}

/// One plot sample: (time s, commanded, measured).
pub type HistorySample = (f64, Joints, Option<Joints>);

/// The calibration in force, as the screen shows it.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationState {
    /// No unit has answered yet.
    Waiting,
    Loaded {
        serial: String,
        created_utc: String,
        simulated: bool,
        /// The file it came from.
        from: String,
    },
    /// None usable: why, in words.
    Missing(String),
}

/// Whether the unit's zeros are known in its present power-up.
#[derive(Debug, Clone, PartialEq)]
pub enum HomingState {
    /// No unit, or no calibration in force yet.
    Unknown,
    /// Not homed since the unit's power-up: why, in words.
    NotHomed(String),
    /// Homing runs (or asks, or failed: its view says).
    Homing(Arc<dissector_device::homing::HomingView>),
    /// Homed for this power-up of the unit.
    Homed { boot_id: u32 },
}

impl HomingState {
    #[must_use]
    pub fn homed(&self) -> bool {
        matches!(self, HomingState::Homed { .. })
    }
}

/// Everything the screen shows, as one value.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub t_us: u64,
    pub mode: Mode,
    pub segment: SegmentSel,
    pub deadman: bool,
    pub clutch: bool,
    pub scale: f64,
    pub source: InputSource,
    /// The demo tour's chapter, while the tour runs.
    pub tour: Option<&'static str>,
    pub device: DeviceSnapshot,
    /// Tip mode's tracking (none in segment mode, nor while the calibration
    /// wizard has the unit).
    pub tracking: Option<Tracking>,
    pub singular: bool,
    /// The tip target in tip mode.
    pub target_in_base: Option<Point3<f64>>,
    pub log: Arc<Vec<LogLine>>,
    pub stats: LoopStats,
    /// History for the plots, the last 10 s at 10 Hz.
    pub history: Arc<Vec<HistorySample>>,
    /// The stick (or keys) as the loop took them: x right, y up, -1 ... 1.
    pub stick: [f64; 2],
    /// With a phantom (demo mode): the measured tube's closest approach to
    /// the vessel wall, and the tip's distance to the clot's surface.
    pub clearance: Option<dissector_core::phantom::Clearance>,
    pub clot_distance_mm: Option<f64>,
    /// A recorded session replayed: nothing reaches a unit.
    pub replay: bool,
    /// The calibration in force.
    pub calibration: CalibrationState,
    /// Homing of the unit's present power-up.
    pub homing: HomingState,
    /// The calibration wizard, while it is open.
    pub wizard: Option<Arc<dissector_device::calibration::WizardView>>,
}

/// What the screen needs of the control loop: send intents, read the latest
/// snapshot, stamp key samples with the loop's clock.
pub trait ControlPort {
    fn send(&self, intent: Intent) -> bool;
    fn latest(&self) -> Option<Arc<Snapshot>>;
    fn now_us(&self) -> u64;
    /// Play, pause and scrub when this is a replay of a recording.
    fn replay(&self) -> Option<&dyn Playback> {
        None
    }
}

/// Play, pause and scrub a recorded session, for the screen.
pub trait Playback {
    /// (first, last) recorded time, microseconds.
    fn span_us(&self) -> (u64, u64);
    fn position_us(&self) -> u64;
    fn seek(&self, t_us: u64);
    fn playing(&self) -> bool;
    fn set_playing(&self, on: bool);
    /// The model's tip over the session (FK of the measured joints, the
    /// commanded ones where nothing was measured), for validation.
    fn model_track(&self) -> Vec<dissector_core::validation::TimedPoint>;
    /// What of the recording was lost, in words, when it is damaged.
    fn damage(&self) -> Option<String>;
    /// The endoscope image recorded last at or before `t_us`: (its index, JPEG).
    fn image_at(&self, t_us: u64) -> Option<(u64, std::sync::Arc<Vec<u8>>)>;
}

/// Something polled each tick for input (gamepad, wireless joystick).
pub trait InputPoller: Send {
    fn poll(&mut self, now_us: u64, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample>;
}

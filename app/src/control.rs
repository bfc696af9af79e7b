//! The control loop: inputs → intent (segment or tip mode) → joint target →
//! the device's supervisor → motors; telemetry → measured shape → snapshot.
//!
//! [`Controller::tick`] is one pass, a pure function of its inputs and the
//! time it is given, so tests and the headless demo drive it exactly.
//! [`spawn`] runs it on its own named thread at a fixed rate, independent of
//! the frame rate; the UI only reads snapshots and sends [`Intent`]s on a
//! bounded channel.

use dissector_core::ik::IkOptions;
use dissector_core::paths;
use dissector_core::{IkSolver, IkStatus, IkTarget, Joints, Robot};
use dissector_device::supervisor::{Device, DeviceSnapshot};
use nalgebra::{Point3, Vector3};
use std::collections::VecDeque;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// The stick bends the selected segment (paper Fig. design g).
    Segment,
    /// The stick moves the tip in the camera image; IK every tick.
    Tip,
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
    pub tour: bool,
    pub device: DeviceSnapshot,
    pub ik_status: Option<IkStatus>,
    pub out_of_reach: bool,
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
    pub calibration: crate::calibration::CalibrationState,
    /// The calibration wizard, while it is open.
    pub wizard: Option<Arc<dissector_device::calibration::WizardView>>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    pub rate_hz: f64,
    /// Tip speed at full stick, mm/s.
    pub tip_speed_mm_s: f64,
    /// Translation speed at full trigger, mm/s.
    pub insert_speed_mm_s: f64,
    /// An input sample older than this counts as no input.
    pub input_timeout_us: u64,
    /// Idle time before the demo tour starts by itself (demo mode).
    pub tour_after_idle_us: Option<u64>,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            rate_hz: 1000.0,
            tip_speed_mm_s: 6.0,
            insert_speed_mm_s: 4.0,
            input_timeout_us: 100_000,
            tour_after_idle_us: Some(3_000_000),
        }
    }
}

/// The scripted demo tour: the spiral, then the circle, then again.
struct Tour {
    targets: Vec<Point3<f64>>,
    /// Seconds per target.
    dwell_s: f64,
    start_us: u64,
}

impl Tour {
    fn new(start_us: u64) -> Self {
        let mut targets: Vec<Point3<f64>> = paths::spiral().iter().map(|t| t.tip_in_base).collect();
        targets.extend(paths::circle().iter().step_by(4).map(|t| t.tip_in_base));
        Self {
            targets,
            dwell_s: 0.35,
            start_us,
        }
    }
    /// The target at `t_us`, interpolated between path points.
    fn target(&self, t_us: u64) -> Point3<f64> {
        let s = t_us.saturating_sub(self.start_us) as f64 * 1e-6 / self.dwell_s;
        let n = self.targets.len();
        let k = s.floor() as usize;
        let f = s - s.floor();
        let a = self.targets[k % n];
        let b = self.targets[(k + 1) % n];
        a + (b - a) * f
    }
}

/// The controller state and one tick of the loop.
pub struct Controller {
    cfg: ControlConfig,
    device: Device,
    robot: Robot,
    ik: IkSolver,
    mode: Mode,
    segment: SegmentSel,
    scale: f64,
    keys: Option<InputSample>,
    external: Option<InputSample>,
    target: Option<Point3<f64>>,
    joint_goal: Option<Joints>,
    ik_status: Option<IkStatus>,
    /// The last solve: wall time (a diagnostic, never a control input) and
    /// FK + Jacobian evaluations.
    ik_us: f64,
    ik_iterations: u32,
    ik_times: VecDeque<f64>,
    out_of_reach: bool,
    tour: Option<Tour>,
    tour_enabled: bool,
    last_input_us: u64,
    log: VecDeque<LogLine>,
    /// The log as the last snapshot shared it; rebuilt when a line is added.
    log_shared: std::cell::RefCell<Option<Arc<Vec<LogLine>>>>,
    history: VecDeque<HistorySample>,
    history_shared: std::cell::RefCell<Option<Arc<Vec<HistorySample>>>>,
    last_history_us: u64,
    seen_faults: usize,
    auto_enable: bool,
    // stats
    last_tick_us: Option<u64>,
    jitter: VecDeque<f64>,
    latency: VecDeque<f64>,
    work: VecDeque<f64>,
    overruns: u64,
    late_ticks: u64,
    ticks: u64,
    first_tick_us: Option<u64>,
    last_input: Option<InputSample>,
    last_device: Option<DeviceSnapshot>,
    stats_cache: std::cell::Cell<(u64, LoopStats)>,
    latency_counted_us: Option<u64>,
    /// The unit serial number the configuration expects.
    expected_serial: Option<String>,
    /// Wall time of the last device tick (diagnostics only; nothing is
    /// decided on it).
    last_device_us: f64,
    /// The sample whose segment toggle was taken.
    last_toggle_us: Option<u64>,
    wrong_unit: bool,
    /// The vessel phantom the simulated tube moves in (demo mode).
    phantom: Option<dissector_core::phantom::Phantom>,
    clearance: Option<dissector_core::phantom::Clearance>,
    clot_distance_mm: Option<f64>,
    last_env_us: u64,
    /// Where the session is recorded, if it is.
    recorder: Option<crate::record::RecordSink>,
    /// The robot as described, before any calibration.
    base_robot: Robot,
    calibration_source: crate::calibration::CalibrationSource,
    calibration: crate::calibration::CalibrationState,
    wizard: Option<dissector_device::calibration::Wizard>,
    /// Before the wizard opens on a calibrated unit with drives on: the
    /// tube is straightened and brought to its origins first (the wizard
    /// starts from the parked pose); the stamp for the wizard.
    parking: Option<String>,
    last_recorded_input_us: Option<u64>,
    last_stats_record_us: u64,
}

/// How often the tube's clearance to the phantom is measured.
const ENV_PERIOD_US: u64 = 20_000;

const STATS_WINDOW: usize = 5000;

/// How far (in periods) the control loop catches up after a late wake-up
/// before it gives the missed ticks up.
const CATCH_UP_PERIODS: u32 = 10;
/// A nested depth below this counts as "at the boundary" for bending.
const NESTED_SNAP_MM: f64 = 0.05;

/// The `p`-quantiles (each in 0 ... 1) of a window, by selection (linear
/// time, no full sort): the control thread computes these while it runs.
fn percentiles<const N: usize>(v: &VecDeque<f64>, ps: [f64; N]) -> [f64; N] {
    if v.is_empty() {
        return [0.0; N];
    }
    let mut s: Vec<f64> = v.iter().copied().collect();
    let last = s.len() - 1;
    ps.map(|p| {
        let k = ((last as f64 * p).round() as usize).min(last);
        *s.select_nth_unstable_by(k, f64::total_cmp).1
    })
}

impl Controller {
    /// `auto_enable`: enable the drives as soon as the unit is connected (demo
    /// mode, the simulated unit).
    #[must_use]
    pub fn new(device: Device, cfg: ControlConfig, auto_enable: bool) -> Self {
        let robot = device.robot().clone();
        let rate = cfg.rate_hz.max(1.0);
        // A tick may move each joint by no more than the supervisor would let
        // it: the IK never plans a jump it cannot make.
        let sup = dissector_device::supervisor::SupervisorConfig::default();
        let step: [f64; 6] = std::array::from_fn(|i| sup.max_velocity[i] / rate * 4.0);
        let ik = IkSolver::with_options(
            &robot,
            IkOptions {
                max_step: Some(step),
                ..IkOptions::from(robot.ik)
            },
        );
        let base = robot.clone();
        let mut c = Self {
            cfg,
            device,
            robot,
            ik,
            mode: Mode::Segment,
            segment: SegmentSel::Distal,
            scale: 1.0,
            keys: None,
            external: None,
            target: None,
            joint_goal: None,
            ik_status: None,
            ik_us: 0.0,
            ik_iterations: 0,
            ik_times: VecDeque::new(),
            out_of_reach: false,
            tour: None,
            tour_enabled: cfg.tour_after_idle_us.is_some(),
            last_input_us: 0,
            log: VecDeque::new(),
            log_shared: std::cell::RefCell::new(None),
            history: VecDeque::new(),
            history_shared: std::cell::RefCell::new(None),
            last_history_us: 0,
            seen_faults: 0,
            auto_enable,
            last_tick_us: None,
            jitter: VecDeque::new(),
            latency: VecDeque::new(),
            work: VecDeque::new(),
            overruns: 0,
            late_ticks: 0,
            ticks: 0,
            first_tick_us: None,
            last_input: None,
            last_device: None,
            stats_cache: std::cell::Cell::new((0, LoopStats::default())),
            latency_counted_us: None,
            expected_serial: None,
            last_toggle_us: None,
            last_device_us: 0.0,
            wrong_unit: false,
            phantom: None,
            clearance: None,
            clot_distance_mm: None,
            last_env_us: 0,
            recorder: None,
            base_robot: Robot::default(),
            calibration_source: if auto_enable {
                crate::calibration::CalibrationSource::BuiltIn
            } else {
                crate::calibration::CalibrationSource::Dir("calibration".into())
            },
            calibration: crate::calibration::CalibrationState::Waiting,
            wizard: None,
            parking: None,
            last_recorded_input_us: None,
            last_stats_record_us: 0,
        };
        c.base_robot = base;
        c.say(0, Severity::Info, format!("Console started on {}.", c.device.link().describe()));
        c
    }

    /// Where the unit's calibration comes from (by default: built in for
    /// demo mode, else `calibration/<serial>.toml`). Taken when the unit
    /// first answers; until a valid one for it is in force the drives stay
    /// off.
    pub fn set_calibration_source(&mut self, source: crate::calibration::CalibrationSource) {
        self.calibration_source = source;
    }

    fn calibrated(&self) -> bool {
        matches!(self.calibration, crate::calibration::CalibrationState::Loaded { .. })
    }

    /// Takes the unit's calibration the first time it answers.
    fn load_calibration(&mut self, now_us: u64, unit: &dissector_device::link::UnitInfo) {
        use crate::calibration::{CalibrationSource, CalibrationState};
        let fw = format!("{}.{}.{}", unit.firmware[0], unit.firmware[1], unit.firmware[2]);
        let got = match &self.calibration_source {
            CalibrationSource::BuiltIn => Ok((
                dissector_core::calibration::CalibrationFile::identity(&self.base_robot, &unit.serial, &fw, unit.protocol_version),
                "built in (simulated unit)".to_owned(),
            )),
            CalibrationSource::Dir(dir) => {
                let path = crate::calibration::path_for(dir, &unit.serial);
                crate::calibration::load(&path, &unit.serial).map(|c| (c, path.display().to_string()))
            }
        };
        match got {
            Ok((c, from)) => self.use_calibration(now_us, c, from),
            Err(why) => {
                self.say(
                    now_us,
                    Severity::Warning,
                    format!(
                        "No usable calibration for unit {}: {why}. Drives stay off: run the calibration wizard (Calibration…).",
                        unit.serial
                    ),
                );
                self.calibration = CalibrationState::Missing(why);
            }
        }
    }

    fn use_calibration(&mut self, now_us: u64, c: dissector_core::calibration::CalibrationFile, from: String) {
        if let Some(u) = self.device.link().unit()
            && let Err(e) = c.check_unit(&from, &u.serial)
        {
            self.say(now_us, Severity::Error, format!("Calibration refused: {e}."));
            return;
        }
        let robot = c.apply(&self.base_robot);
        self.device.set_robot(robot.clone());
        self.robot = robot;
        let text = if c.simulated {
            format!("Unit {}: the simulated unit's built-in calibration is in force.", c.unit_serial)
        } else {
            format!(
                "Calibration of unit {} made {} in force, from {from}.",
                c.unit_serial, c.created_utc
            )
        };
        self.say(now_us, Severity::Info, text);
        self.calibration = crate::calibration::CalibrationState::Loaded {
            serial: c.unit_serial.clone(),
            created_utc: c.created_utc.clone(),
            simulated: c.simulated,
            from,
        };
    }

    fn open_wizard(&mut self, now_us: u64, created_utc: String) {
        use dissector_device::calibration::{Wizard, WizardConfig};
        self.parking = None;
        self.device.disable();
        self.wizard = Some(Wizard::new(WizardConfig::default(), self.base_robot.clone(), created_utc));
        self.say(now_us, Severity::Info, "Calibration wizard opened: teleoperation paused.".into());
    }

    fn calibration_intent(&mut self, now_us: u64, i: CalibrationIntent) {
        use dissector_device::calibration::Action;
        match i {
            CalibrationIntent::Open { created_utc } => {
                self.tour = None;
                self.tour_enabled = false;
                let opening = self.wizard.is_some() || self.parking.is_some();
                if !opening && self.calibrated() && self.device.is_enabled() {
                    self.parking = Some(created_utc);
                    self.say(
                        now_us,
                        Severity::Info,
                        "Calibration: straightening the tube and bringing it to its origins first.".into(),
                    );
                } else if !opening {
                    self.open_wizard(now_us, created_utc);
                }
            }
            CalibrationIntent::Act(a) => {
                if let Some(w) = &mut self.wizard {
                    w.act(a);
                }
            }
            CalibrationIntent::Close => {
                self.parking = None;
                if let Some(mut w) = self.wizard.take() {
                    if w.active() {
                        w.act(Action::Cancel);
                    }
                    self.device.disable();
                    self.say(now_us, Severity::Info, "Calibration wizard closed.".into());
                }
            }
            CalibrationIntent::Use { calibration, from } => self.use_calibration(now_us, *calibration, from),
        }
    }

    fn say(&mut self, t_us: u64, severity: Severity, text: String) {
        if let Some(r) = &self.recorder {
            r.emit(crate::record::Record::Log(crate::record::LogRecord {
                t_us,
                severity: format!("{severity:?}"),
                text: text.clone(),
            }));
        }
        if self.log.len() >= 200 {
            self.log.pop_front();
        }
        self.log.push_back(LogLine { t_us, severity, text });
        self.log_shared.replace(None);
    }

    /// A line for the log, from outside the loop (before it runs).
    pub fn inform(&mut self, t_us: u64, text: String) {
        self.say(t_us, Severity::Info, text);
    }

    /// A warning for the log, from outside the loop (before it runs).
    pub fn warn(&mut self, t_us: u64, text: String) {
        self.say(t_us, Severity::Warning, text);
    }

    /// Records the session: every tick, input, log line, fault and the loop
    /// figures go to `sink` (never waiting for it).
    pub fn set_recorder(&mut self, sink: Option<crate::record::RecordSink>) {
        self.recorder = sink;
    }

    fn record_tick(&mut self, now_us: u64, d: &DeviceSnapshot, input: Option<&InputSample>) {
        use crate::record::{Record, StatsRecord, TickRecord};
        let Some(r) = &self.recorder else { return };
        if let Some(i) = input
            && self.last_recorded_input_us != Some(i.t_us)
        {
            self.last_recorded_input_us = Some(i.t_us);
            r.emit(Record::Input(*i));
        }
        let cpt = self.robot.transmission.magnetic_counts_per_turn;
        let motor_targets = d.commanded.map(|c| {
            let counts = Robot::counts_from_motor_angles(&self.robot.motor_angles(&self.robot.in_force(&c)), cpt);
            counts.map(|x| x as i32)
        });
        r.emit(Record::Tick(TickRecord {
            t_us: now_us,
            mode: if self.mode == Mode::Tip { "tip" } else { "segment" },
            segment: self.segment.name(),
            deadman: input.is_some(),
            enabled: d.enabled,
            estop: d.estop,
            commanded: d.commanded,
            measured: d.measured,
            motor_targets,
            magnetic_counts: d.telemetry.as_ref().map(|t| t.motors.map(|m| m.magnetic_counts)),
            ik_status: (self.mode == Mode::Tip)
                .then_some(self.ik_status)
                .flatten()
                .map(crate::record::ik_status_name),
            ik_us: (self.mode == Mode::Tip).then_some(self.ik_us),
            ik_iterations: (self.mode == Mode::Tip).then_some(self.ik_iterations),
            out_of_reach: self.out_of_reach,
            work_us: self.work.back().copied().unwrap_or(0.0),
        }));
        if now_us.saturating_sub(self.last_stats_record_us) >= 1_000_000 {
            self.last_stats_record_us = now_us;
            // the recorder's sentences (disk space), once a second
            if let Some(text) = r.take_notice() {
                self.say(now_us, Severity::Warning, text);
            }
            let Some(r) = &self.recorder else { return };
            let st = self.stats(now_us);
            r.emit(Record::Stats(StatsRecord {
                t_us: now_us,
                rate_hz: st.rate_hz,
                jitter_p99_us: st.jitter_p99_us,
                overruns: st.overruns,
                late_ticks: st.late_ticks,
                latency_p99_us: st.latency_p99_us,
                work_p99_us: st.work_p99_us,
            }));
        }
    }

    /// The vessel phantom around the tube (demo mode): the loop measures the
    /// tube's clearance to its wall and warns of contact.
    pub fn set_phantom(&mut self, phantom: Option<dissector_core::phantom::Phantom>) {
        self.phantom = phantom;
        self.clearance = None;
        self.clot_distance_mm = None;
    }

    fn measure_environment(&mut self, now_us: u64, joints: &Joints) {
        let Some(ph) = &self.phantom else { return };
        let (rp, rd) = (self.robot.proximal.diameter_mm() / 2.0, self.robot.distal.diameter_mm() / 2.0);
        let backbone = self.robot.backbone(joints, 1.0);
        let c = ph.clearance(&backbone, |s| match s {
            dissector_core::Section::Proximal => rp,
            dissector_core::Section::Distal => rd,
            dissector_core::Section::Tool => 0.2,
        });
        let tip = self.robot.forward(joints).tip_in_base();
        self.clot_distance_mm = ph.clot.map(|_| ph.clot_distance_mm(&tip));
        let was = self.clearance.is_some_and(|c| c.contact());
        let now = c.is_some_and(|c| c.contact());
        if now
            && !was
            && let Some(c) = c
        {
            self.say(
                now_us,
                Severity::Warning,
                format!(
                    "Contact: the {} tube touches the vessel wall {:.0} mm along the backbone.",
                    match c.section {
                        dissector_core::Section::Proximal => "proximal",
                        dissector_core::Section::Distal => "distal",
                        dissector_core::Section::Tool => "tool",
                    },
                    c.arc_mm
                ),
            );
        } else if was && !now {
            self.say(now_us, Severity::Info, "Contact cleared.".into());
        }
        self.clearance = c;
    }

    /// Refuse teleoperation unless the connected unit reports this serial.
    pub fn expect_unit(&mut self, serial: Option<String>) {
        self.expected_serial = serial;
    }

    /// The input sample the last tick acted on, the first time it did: the
    /// caller, which holds the clock, records the latency from the sample to
    /// the command handed to the device.
    pub fn take_new_input(&mut self) -> Option<InputSample> {
        let s = self.last_input?;
        if self.latency_counted_us == Some(s.t_us) {
            return None;
        }
        self.latency_counted_us = Some(s.t_us);
        Some(s)
    }

    /// Work time of one loop iteration.
    pub fn record_work(&mut self, us: f64) {
        if us > 1e6 / self.cfg.rate_hz {
            self.overruns += 1;
        }
        push(&mut self.work, us);
    }

    /// Input-to-command latency of one sample.
    pub fn record_latency(&mut self, us: f64) {
        push(&mut self.latency, us);
    }

    /// An input sample from a device polled outside (gamepad, joystick).
    pub fn set_external_input(&mut self, s: Option<InputSample>) {
        self.external = s;
    }

    pub fn handle(&mut self, now_us: u64, intent: Intent) {
        match intent {
            Intent::SetMode(m) => {
                if m != self.mode {
                    self.mode = m;
                    self.target = None;
                    self.joint_goal = None;
                    self.say(
                        now_us,
                        Severity::Info,
                        format!("{} mode.", if m == Mode::Tip { "Tip" } else { "Segment" }),
                    );
                }
            }
            Intent::SelectSegment(s) => {
                self.segment = s;
                self.joint_goal = None;
            }
            Intent::ToggleSegment => {
                self.segment = if self.segment == SegmentSel::Proximal {
                    SegmentSel::Distal
                } else {
                    SegmentSel::Proximal
                };
                self.joint_goal = None;
            }
            Intent::Scale(s) => self.scale = s.clamp(0.1, 2.0),
            Intent::EStop => {
                self.device.estop();
                self.tour = None;
                self.say(now_us, Severity::Error, "E-stop pressed: drives off until reset.".into());
            }
            Intent::Reset => {
                self.device.reset();
                self.seen_faults = 0;
                self.say(now_us, Severity::Info, "Reset: faults cleared, drives off.".into());
            }
            Intent::Calibration(c) => self.calibration_intent(now_us, c),
            Intent::Enable => {
                if self.wizard.is_some() {
                    self.say(
                        now_us,
                        Severity::Warning,
                        "Drives not enabled for teleoperation while the calibration wizard is open.".into(),
                    );
                } else if !self.calibrated() {
                    let why = match &self.calibration {
                        crate::calibration::CalibrationState::Missing(why) => why.clone(),
                        _ => "the unit has not answered yet".into(),
                    };
                    self.say(
                        now_us,
                        Severity::Warning,
                        format!("Drives not enabled: no calibration for this unit is in force ({why}). Run the calibration wizard."),
                    );
                } else if self.wrong_unit {
                    self.say(
                        now_us,
                        Severity::Error,
                        "Drives not enabled: this is not the configured unit.".into(),
                    );
                } else if !self.device.enable() {
                    self.say(
                        now_us,
                        Severity::Warning,
                        "Drives not enabled: clear the faults first (Reset).".into(),
                    );
                }
            }
            Intent::Disable => self.device.disable(),
            Intent::Keys(s) => self.keys = Some(s),
            Intent::Tour(on) => {
                self.tour_enabled = on;
                if !on {
                    self.tour = None;
                }
            }
        }
    }

    /// The input in force: the freshest of keyboard and external devices.
    fn input(&self, now_us: u64) -> Option<InputSample> {
        [self.keys, self.external]
            .into_iter()
            .flatten()
            .filter(|s| now_us.saturating_sub(s.t_us) <= self.cfg.input_timeout_us)
            .filter(|s| s.deadman)
            .max_by_key(|s| s.t_us)
    }

    /// One tick at `now_us`.
    pub fn tick(&mut self, now_us: u64) {
        // timing
        let period_us = 1e6 / self.cfg.rate_hz;
        if let Some(last) = self.last_tick_us {
            let dt = now_us.saturating_sub(last) as f64;
            push(&mut self.jitter, (dt - period_us).abs());
            if dt > 1.5 * period_us {
                self.late_ticks += 1;
            }
        }
        self.first_tick_us.get_or_insert(now_us);
        let dt_s = self.last_tick_us.map_or(0.0, |t| now_us.saturating_sub(t) as f64 * 1e-6);
        self.last_tick_us = Some(now_us);
        self.ticks += 1;

        // A device's e-stop acts with or without the deadman; its segment
        // switch selects the segment.
        for s in [self.keys, self.external].into_iter().flatten() {
            if now_us.saturating_sub(s.t_us) > self.cfg.input_timeout_us {
                continue;
            }
            if s.estop && !self.device.is_estopped() {
                self.handle(now_us, Intent::EStop);
            }
            if s.toggle_segment && self.last_toggle_us != Some(s.t_us) {
                self.last_toggle_us = Some(s.t_us);
                self.handle(now_us, Intent::ToggleSegment);
            }
            if let Some(seg) = s.segment
                && seg != self.segment
            {
                self.segment = seg;
                self.joint_goal = None;
            }
        }
        let input = self.input(now_us);
        if input.is_some() {
            self.last_input_us = now_us;
            self.tour = None;
        } else if self.tour_enabled
            && self.tour.is_none()
            && let Some(idle) = self.cfg.tour_after_idle_us
            && now_us.saturating_sub(self.last_input_us) >= idle
            && self.device.is_enabled()
            && self.wizard.is_none()
        {
            self.tour = Some(Tour::new(now_us));
            self.mode = Mode::Tip;
            self.target = None;
            self.say(
                now_us,
                Severity::Info,
                "Demo tour: following the spiral and the circle (any input takes over).".into(),
            );
        }

        let base = self.device.joints();
        let goal = match (base, input, &self.tour) {
            _ if self.parking.is_some() => Some(Joints::default()),
            (Some(base), Some(inp), _) => Some(self.map_input(&inp, &base, dt_s)),
            (Some(base), None, Some(tour)) => {
                let p = tour.target(now_us);
                Some(self.solve_tip(p, &base))
            }
            _ => None,
        };
        let device_began = std::time::Instant::now();
        // the wizard drives the unit while it is open; teleoperation waits
        let d = if let Some(w) = &mut self.wizard {
            w.tick(now_us, &mut self.device);
            self.device.snapshot()
        } else {
            self.device.tick(now_us, goal.as_ref())
        };
        self.last_device_us = device_began.elapsed().as_secs_f64() * 1e6;
        if self.parking.is_some() {
            let parked = d.measured.is_some_and(|m| m.to_vector().amax() < 0.02);
            if parked || !d.enabled {
                let stamp = self.parking.take().unwrap_or_default();
                self.open_wizard(now_us, stamp);
            }
        }
        if self.calibration == crate::calibration::CalibrationState::Waiting
            && let Some(unit) = &d.unit
        {
            let unit = unit.clone();
            self.load_calibration(now_us, &unit);
        }
        // the unit must be the configured one
        if let (Some(want), Some(unit)) = (&self.expected_serial, &d.unit)
            && &unit.serial != want
            && !self.wrong_unit
        {
            self.wrong_unit = true;
            self.device.disable();
            self.say(
                now_us,
                Severity::Error,
                format!(
                    "Connected unit {} is not the configured {want}: teleoperation refused.",
                    unit.serial
                ),
            );
        }
        // auto-enable (demo), and every new fault said once
        if self.wrong_unit && d.enabled {
            self.device.disable();
        }
        if self.auto_enable
            && self.wizard.is_none()
            && self.calibrated()
            && !self.wrong_unit
            && !d.enabled
            && d.faults.is_empty()
            && d.measured.is_some()
            && !d.estop
            && self.device.enable()
        {
            self.say(now_us, Severity::Info, "Drives enabled.".into());
        }
        if d.faults.len() > self.seen_faults {
            let new: Vec<String> = d.faults[self.seen_faults..].iter().map(ToString::to_string).collect();
            for text in new {
                if let Some(r) = &self.recorder {
                    r.emit(crate::record::Record::Fault(crate::record::LogRecord {
                        t_us: now_us,
                        severity: "Error".into(),
                        text: text.clone(),
                    }));
                }
                self.say(now_us, Severity::Error, text);
            }
        }
        self.seen_faults = d.faults.len();

        if now_us.saturating_sub(self.last_history_us) >= 100_000 {
            self.last_history_us = now_us;
            if let Some(c) = d.commanded.or(d.measured) {
                if self.history.len() >= 100 {
                    self.history.pop_front();
                }
                self.history.push_back((now_us as f64 * 1e-6, c, d.measured));
                self.history_shared.replace(None);
            }
        }
        if self.phantom.is_some()
            && now_us.saturating_sub(self.last_env_us) >= ENV_PERIOD_US
            && let Some(j) = d.measured.or(d.commanded)
        {
            self.last_env_us = now_us;
            self.measure_environment(now_us, &j);
        }
        self.record_tick(now_us, &d, input.as_ref());
        self.last_input = input;
        self.last_device = Some(d);
    }

    /// What the screen shows (built on demand, not every tick).
    #[must_use]
    pub fn snapshot(&self, now_us: u64) -> Snapshot {
        let d = self.last_device.clone().unwrap_or_else(|| self.device.snapshot());
        let input = self.last_input;
        let singular = d.commanded.is_some_and(|c| self.robot.jacobian(&c).singular);
        Snapshot {
            t_us: now_us,
            mode: self.mode,
            segment: self.segment,
            deadman: input.is_some(),
            clutch: input.is_some_and(|i| i.clutch),
            scale: self.scale,
            source: input.map_or(
                if self.tour.is_some() {
                    InputSource::Tour
                } else {
                    InputSource::None
                },
                |i| i.source,
            ),
            tour: self.tour.is_some(),
            device: d,
            ik_status: if self.mode == Mode::Tip && self.wizard.is_none() {
                self.ik_status
            } else {
                None
            },
            out_of_reach: self.out_of_reach,
            singular,
            target_in_base: if self.mode == Mode::Tip { self.target } else { None },
            log: self
                .log_shared
                .borrow_mut()
                .get_or_insert_with(|| Arc::new(self.log.iter().cloned().collect()))
                .clone(),
            stats: self.stats(now_us),
            history: self
                .history_shared
                .borrow_mut()
                .get_or_insert_with(|| Arc::new(self.history.iter().copied().collect()))
                .clone(),
            stick: input.map_or([0.0; 2], |i| [i.x, i.y]),
            clearance: self.clearance,
            clot_distance_mm: self.clot_distance_mm,
            replay: false,
            calibration: self.calibration.clone(),
            wizard: self.wizard.as_ref().map(|w| Arc::new(w.view())),
        }
    }

    /// Loop figures; the percentiles are recomputed at most every 200 ms
    /// (sorting the window each snapshot would load the control thread).
    #[must_use]
    pub fn stats(&self, now_us: u64) -> LoopStats {
        let (at, cached) = self.stats_cache.get();
        if self.ticks > 0 && now_us.saturating_sub(at) < 200_000 && cached.ticks > 0 {
            return cached;
        }
        let fresh = self.compute_stats(now_us);
        self.stats_cache.set((now_us, fresh));
        fresh
    }

    /// Loop figures over the whole window, now.
    #[must_use]
    pub fn compute_stats(&self, now_us: u64) -> LoopStats {
        let span = self.first_tick_us.map_or(0.0, |t| now_us.saturating_sub(t) as f64 * 1e-6);
        let jitter = percentiles(&self.jitter, [0.5, 0.99, 1.0]);
        let latency = percentiles(&self.latency, [0.5, 0.99, 1.0]);
        let work = percentiles(&self.work, [0.99, 1.0]);
        let ik = percentiles(&self.ik_times, [0.5, 0.99, 1.0]);
        LoopStats {
            ticks: self.ticks,
            rate_hz: if span > 0.0 { (self.ticks - 1) as f64 / span } else { 0.0 },
            period_us: 1e6 / self.cfg.rate_hz,
            jitter_p50_us: jitter[0],
            jitter_p99_us: jitter[1],
            jitter_max_us: jitter[2],
            overruns: self.overruns,
            late_ticks: self.late_ticks,
            latency_p50_us: latency[0],
            latency_p99_us: latency[1],
            latency_max_us: latency[2],
            work_p99_us: work[0],
            work_max_us: work[1],
            ik_p50_us: ik[0],
            ik_p99_us: ik[1],
            ik_max_us: ik[2],
        }
    }

    /// The joint goal for one input sample.
    fn map_input(&mut self, inp: &InputSample, base: &Joints, dt_s: f64) -> Joints {
        match self.mode {
            Mode::Segment => {
                // stick angle -> bending plane, deflection -> bending angle
                let defl = inp.x.hypot(inp.y).min(1.0);
                let mut j = self.joint_goal.unwrap_or(*base);
                let insert = (inp.advance - inp.retract) * self.cfg.insert_speed_mm_s * self.scale * dt_s;
                if !inp.clutch {
                    let (seg, range) = match self.segment {
                        SegmentSel::Proximal => (&self.robot.proximal, self.robot.joints.d_p_mm),
                        SegmentSel::Distal => (&self.robot.distal, self.robot.joints.d_d_mm),
                    };
                    let pull = range.clamp(seg.pull_from_theta(defl * seg.theta_max_rad));
                    let phi = if defl > 0.05 { inp.y.atan2(inp.x) } else { f64::NAN };
                    match self.segment {
                        SegmentSel::Proximal => {
                            j.d_p_mm = pull;
                            if phi.is_finite() {
                                j.phi_p_rad = phi;
                            }
                            j.q_p_mm = self.robot.joints.q_p_mm.clamp(j.q_p_mm + insert);
                        }
                        SegmentSel::Distal => {
                            // A distal tube nested by no more than encoder noise is
                            // at the boundary: take it as free so that it can bend.
                            // Deeper nested, it bends with the proximal (nested
                            // rule) until it is advanced.
                            if j.q_d_mm < 0.0 && j.q_d_mm > -NESTED_SNAP_MM {
                                j.q_d_mm = 0.0;
                            }
                            j.d_d_mm = pull;
                            if phi.is_finite() {
                                j.phi_d_rad = phi;
                            }
                            j.q_d_mm = self.robot.joints.q_d_mm.clamp(j.q_d_mm + insert);
                        }
                    }
                }
                self.joint_goal = Some(j);
                j
            }
            Mode::Tip => {
                let f = self.robot.forward(base);
                let tip = f.tip_in_base();
                let mut target = self.target.unwrap_or(tip);
                if !inp.clutch {
                    // camera image: up = tip x (the handle mark), right = tip y
                    let r = f.base_from_tip.rotation;
                    let up = r * Vector3::x();
                    let right = r * Vector3::y();
                    let fwd = r * Vector3::z();
                    let v = (right * inp.x + up * inp.y) * self.cfg.tip_speed_mm_s
                        + fwd * ((inp.advance - inp.retract) * self.cfg.insert_speed_mm_s);
                    target += v * self.scale * dt_s;
                }
                self.solve_tip(target, base)
            }
        }
    }

    /// IK towards `target`, warm from `base`; the target is clamped to what
    /// is reachable.
    fn solve_tip(&mut self, target: Point3<f64>, base: &Joints) -> Joints {
        let began = Instant::now();
        let s = self.ik.solve(
            &IkTarget {
                tip_in_base: target,
                z_in_base: None,
            },
            Some(base),
        );
        self.ik_us = began.elapsed().as_secs_f64() * 1e6;
        self.ik_iterations = s.iterations;
        push(&mut self.ik_times, self.ik_us);
        self.ik_status = Some(s.status);
        self.out_of_reach = s.status == IkStatus::Unreachable && !s.step_limited;
        self.target = Some(if self.out_of_reach {
            self.robot.forward(&s.joints).tip_in_base()
        } else {
            target
        });
        s.joints
    }
}

fn push(v: &mut VecDeque<f64>, x: f64) {
    if v.len() >= STATS_WINDOW {
        v.pop_front();
    }
    v.push_back(x);
}

/// The shared latest snapshot: the control thread swaps it, readers clone it.
pub type SharedSnapshot = Arc<Mutex<Option<Arc<Snapshot>>>>;

/// Handle of the running control thread.
pub struct ControlHandle {
    pub intents: SyncSender<(u64, Intent)>,
    pub snapshot: SharedSnapshot,
    pub start: Instant,
    stop: Arc<std::sync::atomic::AtomicBool>,
    faults: Arc<LoopFaults>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// Where the control thread's page faults are counted: its thread id and
/// its count when the schedule started (0 until then).
#[derive(Default)]
struct LoopFaults {
    tid: std::sync::atomic::AtomicI32,
    at_start: std::sync::atomic::AtomicU64,
}

/// Page faults (minor and major) thread `tid` of this process has taken so
/// far, from `/proc`; `None` where that cannot be read.
fn thread_page_faults(tid: i32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/self/task/{tid}/stat")).ok()?;
    // after the command's name (in parentheses, may hold spaces): field 3
    // on; minflt is field 10, majflt field 12
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let minor: u64 = fields.get(7)?.parse().ok()?;
    let major: u64 = fields.get(9)?.parse().ok()?;
    Some(minor + major)
}

impl ControlHandle {
    #[must_use]
    pub fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }
    /// Sends an intent; never blocks (a full queue drops it and says so).
    pub fn send(&self, intent: Intent) -> bool {
        match self.intents.try_send((self.now_us(), intent)) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
        }
    }
    #[must_use]
    pub fn latest(&self) -> Option<Arc<Snapshot>> {
        self.snapshot.lock().ok().and_then(|s| s.clone())
    }
    /// Page faults the control thread has taken since its schedule started
    /// (after its memory was warmed up); read from `/proc` by the caller's
    /// thread, never by the loop. `None` before the loop runs or off Linux.
    #[must_use]
    pub fn page_faults_in_loop(&self) -> Option<u64> {
        use std::sync::atomic::Ordering;
        let tid = self.faults.tid.load(Ordering::Acquire);
        if tid == 0 {
            return None;
        }
        Some(thread_page_faults(tid)?.saturating_sub(self.faults.at_start.load(Ordering::Acquire)))
    }
}

impl Drop for ControlHandle {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// What the screen needs of the control loop: send intents, read the latest
/// snapshot, stamp key samples with the loop's clock.
pub trait ControlPort {
    fn send(&self, intent: Intent) -> bool;
    fn latest(&self) -> Option<Arc<Snapshot>>;
    fn now_us(&self) -> u64;
    /// Play, pause and scrub when this is a replay of a recording.
    fn replay(&self) -> Option<&dyn crate::replay::Replay> {
        None
    }
}

impl ControlPort for ControlHandle {
    fn send(&self, intent: Intent) -> bool {
        ControlHandle::send(self, intent)
    }
    fn latest(&self) -> Option<Arc<Snapshot>> {
        ControlHandle::latest(self)
    }
    fn now_us(&self) -> u64 {
        ControlHandle::now_us(self)
    }
}

/// The control loop stepped by its reader on a simulated clock: each
/// [`ControlPort::latest`] moves time on by `frame_us` in ticks of the
/// loop's period. Deterministic: for UI tests.
pub struct SteppedControl {
    inner: std::cell::RefCell<(Controller, u64)>,
    frame_us: u64,
}

impl SteppedControl {
    #[must_use]
    pub fn new(controller: Controller, frame_us: u64) -> Self {
        Self {
            inner: std::cell::RefCell::new((controller, 0)),
            frame_us,
        }
    }
}

impl ControlPort for SteppedControl {
    fn send(&self, intent: Intent) -> bool {
        let mut g = self.inner.borrow_mut();
        let now = g.1;
        g.0.handle(now, intent);
        true
    }
    fn latest(&self) -> Option<Arc<Snapshot>> {
        let mut g = self.inner.borrow_mut();
        let period = (1e6 / g.0.cfg.rate_hz).round().max(1.0) as u64;
        let end = g.1 + self.frame_us;
        while g.1 < end {
            g.1 += period;
            let now = g.1;
            g.0.tick(now);
        }
        let now = g.1;
        Some(Arc::new(g.0.snapshot(now)))
    }
    fn now_us(&self) -> u64 {
        self.inner.borrow().1
    }
}

/// Something polled each tick for input (gamepad, wireless joystick).
pub trait InputPoller: Send {
    fn poll(&mut self, now_us: u64, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample>;
}

fn raise_priority() -> Result<(), String> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
    };
    let prio = ThreadPriority::Crossplatform(50u8.try_into().map_err(|e| format!("{e:?}"))?);
    set_thread_priority_and_policy(
        thread_native_id(),
        prio,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| format!("{e:?}"))
}

/// The calling thread's processor time, µs.
fn thread_cpu_us() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 * 1e6 + t.tv_nsec as f64 * 1e-3
}

/// The processor kept for the control thread on a machine with two or
/// more: the last one. The screen's thread is kept off it
/// ([`keep_off_control_cpu`]).
fn control_cpu() -> Option<usize> {
    let n = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    (n >= 2).then(|| n - 1)
}

/// Lets the calling thread run on `cpus` only.
fn run_on(cpus: impl IntoIterator<Item = usize>) -> Result<(), String> {
    let mut set = rustix::thread::CpuSet::new();
    for c in cpus {
        set.set(c);
    }
    rustix::thread::sched_setaffinity(None, &set).map_err(|e| e.to_string())
}

/// Pins the calling thread to the control thread's processor.
fn pin_to_control_cpu() -> Result<(), String> {
    control_cpu().map_or(Ok(()), |cpu| run_on([cpu]))
}

/// Keeps the calling thread (the screen's) off the control thread's
/// processor. The kernel here may not preempt a thread inside a system call
/// (`CONFIG_PREEMPT_NONE`), and the screen's thread hands each frame to the X
/// server in one large socket write (Mesa's software present): up to ~18 ms
/// in which a real-time thread waiting for that processor cannot run.
/// Threads created before the call (the rasteriser's) keep every processor.
pub fn keep_off_control_cpu() {
    if let Some(cpu) = control_cpu() {
        let _ = run_on(0..cpu);
    }
}

/// Heap touched and given back to this thread's allocator before the loop
/// starts, more than the loop holds at once (its snapshots, log lines and
/// records: well under 1 MiB).
const WARM_HEAP_BYTES: usize = 8 << 20;
/// Stack touched before the loop starts (of the thread's 2 MiB).
const WARM_STACK_BYTES: usize = 256 << 10;

/// Touches heap and stack the control loop will use, so that its iterations
/// do not take first-touch page faults. The heap blocks are freed to the
/// allocator, which keeps them for this thread: the console asks mimalloc
/// never to give freed memory back to the system and to use no huge pages
/// (`MIMALLOC_PURGE_DELAY`, `MIMALLOC_ALLOW_THP`, set in `main`).
fn warm_up_memory() {
    let sizes = [64usize, 256, 1 << 10, 4 << 10, 16 << 10, 64 << 10, 256 << 10];
    let per_size = WARM_HEAP_BYTES / sizes.len();
    let mut blocks: Vec<Vec<u8>> = Vec::new();
    for size in sizes {
        // filled, not zeroed: zeroed memory may be handed out untouched
        blocks.extend((0..per_size / size).map(|_| vec![1u8; size]));
    }
    std::hint::black_box(&blocks);
    drop(blocks);
    touch_stack();
}

#[inline(never)]
fn touch_stack() {
    let mut stack = [0u8; WARM_STACK_BYTES];
    for i in (0..stack.len()).step_by(4096) {
        stack[i] = 1;
    }
    std::hint::black_box(&stack);
}

/// A word for the operator when this computer is a virtual machine (the
/// processor's `hypervisor` flag): its host can take a processor away for
/// milliseconds, and an iteration caught by that overruns.
fn virtual_machine_note() -> Option<String> {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let flags = cpuinfo.lines().find(|l| l.starts_with("flags"))?;
    flags.split_whitespace().any(|f| f == "hypervisor").then(|| {
        "This computer is a virtual machine: its host can take the processor away from the control loop for \
         milliseconds, and an iteration it catches overruns. `make rtcheck` measures how often; drive the robot \
         from dedicated cores or real hardware."
            .to_owned()
    })
}

/// The control loop's next deadline after the one at `due`, at `now`.
/// It keeps to the schedule (as ros2_control's loop does): after a late
/// wake-up the next ticks are due at once, back to back, until the loop is on
/// time again, so it runs at its configured rate. Only a stall of more than
/// [`CATCH_UP_PERIODS`] is given up: the schedule restarts from `now`.
fn next_deadline<T>(due: T, now: T, period: Duration) -> T
where
    T: Copy + PartialOrd + std::ops::Add<Duration, Output = T>,
{
    let next = due + period;
    if now > next + period * CATCH_UP_PERIODS { now } else { next }
}

/// Runs `controller` on a named thread at its rate; `start` is the clock's
/// origin (shared with the UI, which stamps its key samples with it).
pub fn spawn(mut controller: Controller, mut pollers: Vec<Box<dyn InputPoller>>, start: Instant) -> ControlHandle {
    let (tx, rx) = std::sync::mpsc::sync_channel::<(u64, Intent)>(64);
    let shared: SharedSnapshot = Arc::new(Mutex::new(None));
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let faults = Arc::new(LoopFaults::default());
    let (shared2, stop2, faults2) = (shared.clone(), stop.clone(), faults.clone());
    let period = Duration::from_secs_f64(1.0 / controller.cfg.rate_hz.max(1.0));
    let thread = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || {
            // its own processor, clear of the screen's thread
            if let Err(e) = pin_to_control_cpu() {
                controller.say(0, Severity::Info, format!("Control thread not kept on its own processor ({e})."));
            }
            // Real-time scheduling where the system allows it: on a loaded
            // machine a normal thread is woken late by milliseconds.
            if let Err(e) = raise_priority() {
                controller.say(
                    0,
                    Severity::Warning,
                    format!("Control thread runs without real-time priority ({e}); expect jitter."),
                );
            }

            if let Some(note) = virtual_machine_note() {
                controller.say(0, Severity::Info, note);
            }

            // Memory touched for the first time costs a page fault, and in a
            // virtual machine whose host hands out fresh memory on demand one
            // such fault took 6 ms (traced). Touch now what the loop will use.
            warm_up_memory();
            drop(controller.snapshot(0));
            let tid = rustix::thread::gettid().as_raw_pid();
            if let Some(n) = thread_page_faults(tid) {
                faults2.at_start.store(n, std::sync::atomic::Ordering::Release);
                faults2.tid.store(tid, std::sync::atomic::Ordering::Release);
            }
            let mut next = Instant::now();
            let mut last_publish_us = 0u64;
            while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
                let began = Instant::now();
                let began_cpu = thread_cpu_us();
                let now_us = start.elapsed().as_micros() as u64;
                while let Ok((_, intent)) = rx.try_recv() {
                    controller.handle(now_us, intent);
                }
                let mut sample = None;
                for p in &mut pollers {
                    let mut lines = Vec::new();
                    if let Some(s) = p.poll(now_us, &mut |sev, text| lines.push((sev, text))) {
                        sample = Some(s);
                    }
                    for (sev, text) in lines {
                        controller.say(now_us, sev, text);
                    }
                }
                controller.set_external_input(sample);
                let tick_began = Instant::now();
                controller.tick(now_us);
                let tick_us = tick_began.elapsed().as_secs_f64() * 1e6;
                if let Some(inp) = controller.take_new_input() {
                    let handed_us = start.elapsed().as_micros() as u64;
                    controller.record_latency(handed_us.saturating_sub(inp.t_us) as f64);
                }
                // The screen draws at most 60 frames a second: a snapshot
                // every 10 ms is plenty, and each one is work (and
                // allocation) on this thread. Never wait for the reader: if
                // it holds the slot (it may have been preempted meanwhile),
                // publish next tick.
                let publish_began = Instant::now();
                if now_us.saturating_sub(last_publish_us) >= 10_000 {
                    let snap = Arc::new(controller.snapshot(now_us));
                    if let Ok(mut slot) = shared2.try_lock() {
                        *slot = Some(snap);
                        last_publish_us = now_us;
                    }
                }
                let publish_us = publish_began.elapsed().as_secs_f64() * 1e6;
                let work_us = began.elapsed().as_secs_f64() * 1e6;
                if work_us > period.as_secs_f64() * 1e6 {
                    // on the processor for how much of it: the rest the thread
                    // was kept off it (by the system or the hypervisor)
                    let cpu_us = thread_cpu_us() - began_cpu;
                    controller.say(
                        now_us,
                        Severity::Warning,
                        format!(
                            "Control iteration took {work_us:.0} µs, {cpu_us:.0} µs of it on the processor (tick {tick_us:.0} of which device {:.0}, snapshot {publish_us:.0}, inputs and intents {:.0}).",
                            controller.last_device_us,
                            work_us - tick_us - publish_us
                        ),
                    );
                }
                controller.record_work(work_us);
                let now = Instant::now();
                next = next_deadline(next, now, period);
                if next > now {
                    std::thread::sleep(next - now);
                }
            }
        })
        .expect("spawn the control thread");
    ControlHandle {
        intents: tx,
        snapshot: shared,
        start,
        stop,
        faults,
        thread: Some(thread),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::demo::demo_device;

    #[cfg(target_os = "linux")]
    #[test]
    fn a_threads_page_faults_are_read_and_count_memory_touched_for_the_first_time() {
        let tid = rustix::thread::gettid().as_raw_pid();
        let before = thread_page_faults(tid).expect("read from /proc");
        // 4 MiB, filled: a fresh mapping (the test's allocator maps
        // allocations this large), 1024 pages of 4 KiB touched
        let block = vec![1u8; 4 << 20];
        std::hint::black_box(&block);
        let after = thread_page_faults(tid).unwrap();
        eprintln!("page faults {before} -> {after}");
        assert!(after >= before + 2, "{before} -> {after}");
        assert_eq!(thread_page_faults(0), None, "no thread 0");
    }

    #[test]
    fn the_loop_catches_up_after_a_late_wake_up_and_gives_up_a_long_stall() {
        let ms = Duration::from_millis;
        let period = ms(1);
        // on time: the next period
        assert_eq!(next_deadline(ms(100), ms(100), period), ms(101));
        // woken 3 ms late: the next three deadlines are already due (back to back)
        let (mut due, now) = (ms(100), ms(103));
        let mut at_once = 0;
        loop {
            due = next_deadline(due, now, period);
            if due > now {
                break;
            }
            at_once += 1;
        }
        assert_eq!((at_once, due), (3, ms(104)), "three ticks caught up, then on schedule");
        // a stall of more than CATCH_UP_PERIODS: the schedule restarts from now
        let late = ms(100) + period * (CATCH_UP_PERIODS + 2);
        assert_eq!(next_deadline(ms(100), late, period), late);
    }

    #[test]
    fn percentiles_by_selection_equal_those_of_the_sorted_window() {
        let v: VecDeque<f64> = (0..1001).map(|i| f64::from((i * 7919) % 1001)).collect();
        let mut sorted: Vec<f64> = v.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        assert_eq!(
            percentiles(&v, [0.0, 0.5, 0.99, 1.0]),
            [sorted[0], sorted[500], sorted[990], sorted[1000]]
        );
        assert_eq!(percentiles(&VecDeque::new(), [0.5]), [0.0]);
    }

    fn ready() -> (Controller, u64) {
        let cfg = ControlConfig {
            tour_after_idle_us: None,
            ..ControlConfig::default()
        };
        let mut c = Controller::new(demo_device(Robot::default(), 5), cfg, true);
        let mut t = 0;
        for _ in 0..300 {
            t += 1000;
            c.tick(t);
        }
        assert!(c.snapshot(t).device.enabled);
        (c, t)
    }

    fn stick(t_us: u64, x: f64, y: f64) -> InputSample {
        InputSample {
            x,
            y,
            deadman: true,
            ..InputSample::idle(t_us, InputSource::Gamepad)
        }
    }

    fn run(c: &mut Controller, t: &mut u64, ms: u64, x: f64, y: f64) {
        for _ in 0..ms {
            *t += 1000;
            c.set_external_input(Some(stick(*t, x, y)));
            c.tick(*t);
        }
    }

    #[test]
    fn the_wizard_opens_on_a_parked_tube_and_teleoperation_waits_for_it() {
        let (mut c, mut t) = ready();
        run(&mut c, &mut t, 1500, 0.8, 0.3); // bend the distal segment
        let bent = c.snapshot(t).device.measured.unwrap();
        assert!(bent.d_d_mm > 0.3, "{bent:?}");
        c.handle(
            t,
            Intent::Calibration(CalibrationIntent::Open {
                created_utc: "2026-12-13T00:00:00Z".into(),
            }),
        );
        // the stick is ignored meanwhile: the tube goes straight, to its origins
        run(&mut c, &mut t, 4000, 0.8, 0.3);
        let s = c.snapshot(t);
        assert!(s.wizard.is_some(), "the wizard is open");
        assert!(!s.device.enabled, "drives off until the wizard's Start");
        let m = s.device.measured.unwrap();
        assert!(m.to_vector().amax() < 0.03, "parked: {m:?}");
        // no teleoperation while it is open
        c.handle(t, Intent::Enable);
        assert!(!c.snapshot(t).device.enabled);
        assert!(
            c.snapshot(t)
                .log
                .iter()
                .any(|l| l.text.contains("while the calibration wizard is open"))
        );
        c.handle(t, Intent::Calibration(CalibrationIntent::Close));
        c.handle(t, Intent::Enable);
        run(&mut c, &mut t, 20, 0.0, 0.0);
        assert!(c.snapshot(t).device.enabled, "teleoperation again once it is closed");
    }

    #[test]
    fn a_unit_without_calibration_keeps_its_drives_off_and_another_units_file_is_refused() {
        let cfg = ControlConfig {
            tour_after_idle_us: None,
            ..ControlConfig::default()
        };
        let dir = std::env::temp_dir().join(format!("dissector-ctl-cal-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        // SIM-DEMO's folder holds only another unit's file, under its name
        let other = dissector_core::calibration::CalibrationFile::identity(&Robot::default(), "DSX-0001", "1.0.0", 1);
        std::fs::write(dir.join("SIM-DEMO.toml"), other.to_toml()).unwrap();
        let mut c = Controller::new(demo_device(Robot::default(), 5), cfg, true);
        c.set_calibration_source(crate::calibration::CalibrationSource::Dir(dir.clone()));
        let mut t = 0;
        for _ in 0..300 {
            t += 1000;
            c.tick(t);
        }
        let s = c.snapshot(t);
        assert!(!s.device.enabled, "no auto-enable without a calibration");
        assert!(
            matches!(&s.calibration, crate::calibration::CalibrationState::Missing(why) if why.contains("is the calibration of unit DSX-0001")),
            "{:?}",
            s.calibration
        );
        c.handle(t, Intent::Enable);
        assert!(!c.snapshot(t).device.enabled);
        // handed another unit's calibration: refused
        c.handle(
            t,
            Intent::Calibration(CalibrationIntent::Use {
                calibration: Box::new(other),
                from: "x.toml".into(),
            }),
        );
        assert!(c.snapshot(t).log.iter().any(|l| l.text.starts_with("Calibration refused")));
        // its own: in force, and the drives may come on
        let own = dissector_core::calibration::CalibrationFile::identity(&Robot::default(), "SIM-DEMO", "0.1.0", 1);
        c.handle(
            t,
            Intent::Calibration(CalibrationIntent::Use {
                calibration: Box::new(own),
                from: "y.toml".into(),
            }),
        );
        for _ in 0..20 {
            t += 1000;
            c.tick(t);
        }
        assert!(c.snapshot(t).device.enabled, "auto-enabled once calibrated");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bending_into_the_phantom_wall_warns_of_contact_and_straightening_clears_it() {
        let (mut c, mut t) = ready();
        c.set_phantom(Some(dissector_core::phantom::Phantom::default()));
        run(&mut c, &mut t, 100, 0.0, 0.0);
        let s = c.snapshot(t);
        let gap = s.clearance.expect("measured against the phantom").gap_mm;
        assert!(gap > 10.0 && !s.clearance.unwrap().contact(), "straight on the axis: {gap}");
        assert!(s.clot_distance_mm.is_some_and(|d| d > 10.0));
        // proximal fully bent towards -y: the tube reaches the main branch's wall
        c.handle(t, Intent::SelectSegment(SegmentSel::Proximal));
        run(&mut c, &mut t, 3000, 0.0, -1.0);
        let s = c.snapshot(t);
        assert!(s.clearance.unwrap().contact(), "{:?}", s.clearance);
        assert!(
            s.log
                .iter()
                .any(|l| l.severity == Severity::Warning && l.text.starts_with("Contact:"))
        );
        run(&mut c, &mut t, 3000, 0.0, 0.0);
        let s = c.snapshot(t);
        assert!(!s.clearance.unwrap().contact());
        assert!(s.log.iter().any(|l| l.text == "Contact cleared."));
    }

    #[test]
    fn segment_mode_maps_stick_angle_to_the_bending_plane() {
        let (mut c, mut t) = ready();
        c.handle(t, Intent::SelectSegment(SegmentSel::Distal));
        run(&mut c, &mut t, 3000, 0.0, 1.0);
        let j = c.snapshot(t).device.commanded.unwrap();
        assert!((j.phi_d_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-6, "{j:?}");
        let full = c.robot.joints.d_d_mm.max;
        assert!((j.d_d_mm - full).abs() < 1e-6, "full deflection is theta_max: {j:?}");
        assert!(j.d_p_mm.abs() < 1e-3, "the other segment holds");
    }

    #[test]
    fn tip_mode_moves_the_tip_up_in_the_image() {
        let (mut c, mut t) = ready();
        // bend a little first so the tip frame is well defined
        c.handle(t, Intent::SelectSegment(SegmentSel::Distal));
        run(&mut c, &mut t, 500, 0.5, 0.0);
        c.handle(t, Intent::SetMode(Mode::Tip));
        let j0 = c.snapshot(t).device.commanded.unwrap();
        let f0 = c.robot.forward(&j0);
        let up = f0.base_from_tip.rotation * Vector3::x();
        run(&mut c, &mut t, 400, 0.0, 1.0);
        let j1 = c.snapshot(t).device.commanded.unwrap();
        let d = c.robot.forward(&j1).tip_in_base() - f0.tip_in_base();
        assert!(d.norm() > 0.5, "the tip moved: {d}");
        assert!(d.normalize().dot(&up) > 0.9, "along the image's up: {d} vs {up}");
    }

    #[test]
    fn stale_input_does_not_move_the_robot() {
        let (mut c, mut t) = ready();
        let before = c.snapshot(t).device.commanded.unwrap();
        let old = stick(t, 1.0, 0.0);
        for _ in 0..500 {
            t += 1000;
            c.set_external_input(Some(old)); // the same sample, ageing
            c.tick(t);
        }
        let after = c.snapshot(t).device.commanded.unwrap();
        // at most the first 100 ms of motion
        assert!((after.d_d_mm - before.d_d_mm).abs() < 3.0 * 0.11, "{before:?} -> {after:?}");
        assert!(!c.snapshot(t).deadman);
    }

    #[test]
    fn a_device_estop_and_segment_switch_act() {
        let (mut c, mut t) = ready();
        t += 1000;
        let s = InputSample {
            segment: Some(SegmentSel::Proximal),
            ..InputSample::idle(t, InputSource::Joystick)
        };
        c.set_external_input(Some(s));
        c.tick(t);
        assert_eq!(c.snapshot(t).segment, SegmentSel::Proximal, "the switch selects, deadman or not");
        t += 1000;
        c.set_external_input(Some(InputSample {
            estop: true,
            ..InputSample::idle(t, InputSource::Joystick)
        }));
        c.tick(t);
        let snap = c.snapshot(t);
        assert!(snap.device.estop && !snap.device.enabled);
    }

    #[test]
    fn another_unit_than_the_configured_one_is_refused() {
        let cfg = ControlConfig {
            tour_after_idle_us: None,
            ..ControlConfig::default()
        };
        let mut c = Controller::new(demo_device(Robot::default(), 5), cfg, true);
        c.expect_unit(Some("DSX-0007".into()));
        let mut t = 0;
        for _ in 0..300 {
            t += 1000;
            c.tick(t);
        }
        let s = c.snapshot(t);
        assert!(!s.device.enabled, "not enabled on the wrong unit");
        assert!(s.log.iter().any(|l| l.text.contains("SIM-DEMO") && l.text.contains("DSX-0007")));
    }
}

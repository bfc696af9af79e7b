//! The controller: its state, and one tick of the loop as a pipeline of
//! the stages in this folder.
//!
//! ```text
//! inputs ─▶ intent ─▶ joint target ─▶ supervisor ─▶ motors        (inputs, modes, tour; the device)
//! telemetry ─▶ measured shape ─▶ snapshot ─▶ sinks                 (environment; journal, records)
//! ```
//!
//! [`Controller::tick`] is one pass, a pure function of its inputs and the
//! time it is given, so tests and the headless demo drive it exactly
//! (`realtime` runs it on its thread, `stepped` on a simulated clock).

use crate::control::calibration::CalibrationKeeper;
use crate::control::contract::{CalibrationIntent, HistorySample, InputSample, InputSource, Intent, LoopStats, Mode, Severity, Snapshot};
use crate::control::environment::Environment;
use crate::control::figures::LoopFigures;
use crate::control::homing::HomingKeeper;
use crate::control::inputs::{ButtonAction, Inputs};
use crate::control::journal::Journal;
use crate::control::modes::{Speeds, Teleop, TipFollower};
use crate::control::records::{LogRecord, Record, RecordSink, StatsRecord};
use crate::control::ring::SharedRing;
use crate::control::tick_record::{TickContext, tick_record};
use crate::control::tour::TourState;
use crate::control::tour_plan::{Goal, TourPlan};
use crate::unit::calibrations::CalibrationSource;
use dissector_core::{Joints, Robot};
use dissector_device::supervisor::{Device, DeviceSnapshot, SupervisorConfig};
use std::sync::Arc;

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

/// Plot samples kept: the last 10 s at 10 Hz.
const HISTORY_SAMPLES: usize = 100;
const HISTORY_EVERY_US: u64 = 100_000;
/// Loop figures and the recorder's notices go to the recording this often.
const STATS_RECORD_EVERY_US: u64 = 1_000_000;

/// The controller state and one tick of the loop.
pub struct Controller {
    cfg: ControlConfig,
    device: Device,
    inputs: Inputs,
    teleop: Teleop,
    tour: TourState,
    calibration: CalibrationKeeper,
    homing: HomingKeeper,
    /// The vessel phantom the simulated tube moves in (demo mode).
    environment: Option<Environment>,
    journal: Journal,
    figures: LoopFigures,
    history: SharedRing<HistorySample>,
    last_history_us: u64,
    /// Enable the drives as soon as the unit can take it (demo mode).
    auto_enable: bool,
    /// The automatic enable was refused and said so.
    auto_refused: bool,
    /// The unit serial number the configuration expects.
    expected_serial: Option<String>,
    wrong_unit: bool,
    /// Faults already said.
    seen_faults: usize,
    /// The sample the last tick acted on, and the one whose latency was counted.
    last_input: Option<InputSample>,
    latency_counted_us: Option<u64>,
    last_device: Option<DeviceSnapshot>,
    /// Wall time of the last device tick (diagnostics only; nothing is
    /// decided on it).
    last_device_us: f64,
    last_recorded_input_us: Option<u64>,
    last_stats_record_us: u64,
}

impl Controller {
    /// `auto_enable`: enable the drives as soon as the unit is connected (demo
    /// mode, the simulated unit).
    #[must_use]
    pub fn new(device: Device, cfg: ControlConfig, auto_enable: bool) -> Self {
        let robot = device.robot().clone();
        let tip = TipFollower::new(&robot, cfg.rate_hz, SupervisorConfig::default().max_velocity);
        let speeds = Speeds {
            tip_mm_s: cfg.tip_speed_mm_s,
            insert_mm_s: cfg.insert_speed_mm_s,
        };
        let source = if auto_enable {
            CalibrationSource::BuiltIn
        } else {
            CalibrationSource::Dir("calibration".into())
        };
        let mut c = Self {
            cfg,
            inputs: Inputs::new(cfg.input_timeout_us),
            teleop: Teleop::new(speeds, tip),
            tour: TourState::new(cfg.tour_after_idle_us, TourPlan::for_tour(cfg.tour_after_idle_us, &robot, None)),
            calibration: CalibrationKeeper::new(source, robot),
            homing: HomingKeeper::new(auto_enable),
            environment: None,
            journal: Journal::default(),
            figures: LoopFigures::new(cfg.rate_hz),
            history: SharedRing::new(HISTORY_SAMPLES),
            last_history_us: 0,
            auto_enable,
            auto_refused: false,
            expected_serial: None,
            wrong_unit: false,
            seen_faults: 0,
            last_input: None,
            latency_counted_us: None,
            last_device: None,
            last_device_us: 0.0,
            last_recorded_input_us: None,
            last_stats_record_us: 0,
            device,
        };
        let text = format!("Console started on {}.", c.device.link().describe());
        c.say(0, Severity::Info, text);
        c
    }

    // ----- set-up, before the loop runs -----

    /// Where the unit's calibration comes from (by default: built in for
    /// demo mode, else `calibration/<serial>.toml`). Taken when the unit
    /// first answers; until a valid one for it is in force the drives stay
    /// off.
    pub fn set_calibration_source(&mut self, source: CalibrationSource) {
        self.calibration.set_source(source);
    }

    /// Records the session: every tick, input, log line, fault and the loop
    /// figures go to `sink` (never waiting for it).
    pub fn set_recorder(&mut self, sink: Option<Box<dyn RecordSink>>) {
        self.journal.set_sink(sink);
    }

    /// The vessel phantom around the tube (demo mode): the loop measures the
    /// tube's clearance to its wall and warns of contact.
    /// The demo tour is planned again for it (here, not on a tick).
    pub fn set_phantom(&mut self, phantom: Option<dissector_core::phantom::Phantom>) {
        let plan = TourPlan::for_tour(self.cfg.tour_after_idle_us, self.device.robot(), phantom.as_ref());
        self.tour.set_plan(plan);
        self.environment = phantom.map(Environment::new);
    }

    /// Homing starts by itself after every power-up (demo mode, the
    /// headless demo); otherwise the operator starts it.
    pub fn set_auto_homing(&mut self, on: bool) {
        self.homing.set_auto(on);
    }

    /// Refuse teleoperation unless the connected unit reports this serial.
    pub fn expect_unit(&mut self, serial: Option<String>) {
        self.expected_serial = serial;
    }

    /// A line for the log (and the recording).
    pub fn say(&mut self, t_us: u64, severity: Severity, text: String) {
        self.journal.say(t_us, severity, text);
    }

    /// A line for the log, from outside the loop (before it runs).
    pub fn inform(&mut self, t_us: u64, text: String) {
        self.say(t_us, Severity::Info, text);
    }

    /// A warning for the log, from outside the loop (before it runs).
    pub fn warn(&mut self, t_us: u64, text: String) {
        self.say(t_us, Severity::Warning, text);
    }

    // ----- what the loop's thread tells it between ticks -----

    /// An input sample from a device polled outside (gamepad, joystick).
    pub fn set_external_input(&mut self, s: Option<InputSample>) {
        self.inputs.set_external(s);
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
        self.figures.work(us);
    }

    /// Input-to-command latency of one sample.
    pub fn record_latency(&mut self, us: f64) {
        self.figures.latency(us);
    }

    #[must_use]
    pub fn rate_hz(&self) -> f64 {
        self.cfg.rate_hz
    }

    /// Wall time of the last device tick, µs (diagnostics).
    #[must_use]
    pub fn last_device_us(&self) -> f64 {
        self.last_device_us
    }

    /// The robot in force (the described one with the calibration applied).
    #[must_use]
    pub fn robot(&self) -> &Robot {
        self.device.robot()
    }

    // ----- intents -----

    pub fn handle(&mut self, now_us: u64, intent: Intent) {
        match intent {
            Intent::SetMode(Mode::Tip) if !self.homing.homed() && self.teleop.mode != Mode::Tip => {
                let why = self.homing.refusal().unwrap_or_default();
                self.say(now_us, Severity::Warning, format!("Tip mode refused: {why}."));
            }
            Intent::SetMode(m) => {
                if self.teleop.set_mode(m) {
                    let name = if m == Mode::Tip { "Tip" } else { "Segment" };
                    self.say(now_us, Severity::Info, format!("{name} mode."));
                }
            }
            Intent::SelectSegment(s) => self.teleop.select(s),
            Intent::ToggleSegment => self.teleop.select(self.teleop.segment.other()),
            Intent::Scale(s) => self.teleop.set_scale(s),
            Intent::EStop => {
                self.device.estop();
                self.tour.stop(now_us);
                self.say(now_us, Severity::Error, "E-stop pressed: drives off until reset.".into());
            }
            Intent::Reset => {
                self.device.reset();
                self.seen_faults = 0;
                self.say(now_us, Severity::Info, "Reset: faults cleared, drives off.".into());
            }
            Intent::Calibration(c) => {
                if matches!(c, CalibrationIntent::Open { .. }) {
                    self.tour.set_enabled(false, now_us);
                }
                self.calibration.intent(now_us, c, &mut self.device, &mut self.journal);
            }
            Intent::Enable => self.enable_for_teleoperation(now_us),
            Intent::Disable => self.device.disable(),
            Intent::Keys(s) => self.inputs.set_keys(s),
            Intent::Tour(on) => {
                if on && !self.homing.homed() {
                    let why = self.homing.refusal().unwrap_or_default();
                    self.say(now_us, Severity::Warning, format!("The demo tour waits: {why}."));
                }
                self.tour.set_enabled(on, now_us);
            }
            Intent::Homing(a) => self
                .homing
                .intent(now_us, a, &self.calibration, &mut self.device, &mut self.journal),
        }
    }

    fn enable_for_teleoperation(&mut self, now_us: u64) {
        let refused = if self.calibration.wizard_open() {
            Some((
                Severity::Warning,
                "Drives not enabled for teleoperation while the calibration wizard is open.".to_owned(),
            ))
        } else if let Some(why) = self.calibration.refusal() {
            Some((
                Severity::Warning,
                format!("Drives not enabled: no calibration for this unit is in force ({why}). Run the calibration wizard."),
            ))
        } else if let Some(why) = self.homing.refusal() {
            Some((
                Severity::Warning,
                format!("Drives not enabled for teleoperation: {why}. Home it first."),
            ))
        } else if self.wrong_unit {
            Some((Severity::Error, "Drives not enabled: this is not the configured unit.".to_owned()))
        } else if let Err(why) = self.calibration.check_before_enable(&self.device) {
            Some((Severity::Error, format!("Drives not enabled: {why}.")))
        } else if !self.device.enable() {
            Some((Severity::Warning, "Drives not enabled: clear the faults first (Reset).".to_owned()))
        } else {
            None
        };
        if let Some((severity, text)) = refused {
            self.say(now_us, severity, text);
        }
    }

    /// The checks before Enable, for the demo's automatic enable: a
    /// refusal said once (until the checks pass again).
    fn auto_enable_checked(&mut self, now_us: u64) -> bool {
        match self.calibration.check_before_enable(&self.device) {
            Ok(()) => {
                self.auto_refused = false;
                true
            }
            Err(why) => {
                if !std::mem::replace(&mut self.auto_refused, true) {
                    self.say(now_us, Severity::Error, format!("Drives not enabled: {why}."));
                }
                false
            }
        }
    }

    // ----- one tick -----

    /// One tick at `now_us`.
    pub fn tick(&mut self, now_us: u64) {
        let dt_s = self.figures.tick(now_us);
        // inputs → intent
        self.act_on_buttons(now_us);
        let input = self.inputs.in_force(now_us);
        self.tour_or_operator(now_us, input.is_some());
        // intent → joint target
        let goal = self.joint_target(now_us, input.as_ref(), dt_s);
        // joint target → supervisor → motors
        let mut d = self.drive(now_us, goal.as_ref());
        self.keep_unit(now_us, &d);
        if !self.homing.homed() {
            // before the zeros are known a shape would be a wrong one
            d.commanded = None;
            d.measured = None;
        }
        // telemetry → measured shape
        self.observe(now_us, &d);
        // → sinks
        self.record(now_us, &d, input.as_ref());
        self.last_input = input;
        self.last_device = Some(d);
    }

    /// A device's e-stop acts with or without the deadman; its segment
    /// switch selects the segment.
    fn act_on_buttons(&mut self, now_us: u64) {
        for asked in self.inputs.buttons(now_us) {
            match asked {
                ButtonAction::EStop if !self.device.is_estopped() => self.handle(now_us, Intent::EStop),
                ButtonAction::ToggleSegment => self.handle(now_us, Intent::ToggleSegment),
                ButtonAction::Segment(seg) if seg != self.teleop.segment => self.teleop.select(seg),
                _ => {}
            }
        }
    }

    /// Any input takes over from the tour; idle long enough (drives on, no
    /// wizard), the tour starts, in tip mode.
    fn tour_or_operator(&mut self, now_us: u64, input: bool) {
        let may_start = self.device.is_enabled() && self.homing.homed() && !self.calibration.wizard_open();
        if self.tour.update(now_us, input, may_start, self.device.joints()) {
            let plan = self.tour.plan();
            let mut text = format!(
                "Demo tour: {} chapters, {:.0} s a round (any input takes over).",
                plan.chapters.len(),
                plan.duration_s()
            );
            for n in &plan.notes {
                text.push(' ');
                text.push_str(n);
            }
            self.say(now_us, Severity::Info, text);
        }
    }

    /// The joints asked of the unit this tick: parking for the wizard, the
    /// operator's input through the mode in force, or the tour's target.
    fn joint_target(&mut self, now_us: u64, input: Option<&InputSample>, dt_s: f64) -> Option<Joints> {
        if let Some(parked) = self.calibration.parking_goal() {
            return Some(parked);
        }
        if !self.homing.homed() {
            return None; // nothing moves but homing before the zeros are known
        }
        let base = self.device.joints()?;
        let robot = self.device.robot();
        if let Some(inp) = input {
            let j = self.teleop.goal(robot, inp, &base, dt_s);
            if self.teleop.mode == Mode::Tip {
                self.figures.ik(self.teleop.tip.solve_us);
            }
            return Some(j);
        }
        match self.tour.running()?.goal(now_us) {
            Goal::Tip(target) => {
                self.teleop.follow_tour(Mode::Tip, self.teleop.segment);
                let j = self.teleop.tip.solve(robot, target, &base);
                self.figures.ik(self.teleop.tip.solve_us);
                Some(j)
            }
            Goal::Joints(j, segment) => {
                self.teleop.follow_tour(Mode::Segment, segment);
                Some(j)
            }
        }
    }

    /// The supervisor sends `goal` to the motors; while the wizard is open
    /// it drives the unit instead.
    fn drive(&mut self, now_us: u64, goal: Option<&Joints>) -> DeviceSnapshot {
        let began = std::time::Instant::now();
        let d = if let Some(w) = self.calibration.wizard_mut() {
            w.tick(now_us, &mut self.device);
            self.device.snapshot()
        } else if !self.wrong_unit && self.homing.drive(now_us, &mut self.device) {
            self.device.snapshot()
        } else {
            self.device.tick(now_us, goal)
        };
        self.last_device_us = began.elapsed().as_secs_f64() * 1e6;
        d
    }

    /// The unit as it answered: the wizard waiting for a parked tube, its
    /// calibration on first answer, homing, its identity, drives on in demo
    /// mode, every new fault said once.
    fn keep_unit(&mut self, now_us: u64, d: &DeviceSnapshot) {
        self.calibration.after_drive(now_us, d, &mut self.device, &mut self.journal);
        if let Some(unit) = &d.unit {
            self.calibration.on_unit(now_us, unit, &mut self.device, &mut self.journal);
        }
        if let (Some(want), Some(unit)) = (&self.expected_serial, &d.unit)
            && &unit.serial != want
            && !self.wrong_unit
        {
            self.wrong_unit = true;
            self.device.disable();
            let text = format!(
                "Connected unit {} is not the configured {want}: teleoperation refused.",
                unit.serial
            );
            self.say(now_us, Severity::Error, text);
        }
        // another unit is not homed, nor moved at all
        if !self.calibration.wizard_open() && !self.wrong_unit {
            self.homing
                .after_drive(now_us, d, &mut self.calibration, &mut self.device, &mut self.journal);
        }
        if self.wrong_unit && d.enabled {
            self.device.disable();
        }
        if self.auto_enable
            && !self.calibration.wizard_open()
            && self.calibration.calibrated()
            && self.homing.homed()
            && !self.wrong_unit
            && !d.enabled
            && d.faults.is_empty()
            && d.measured.is_some()
            && !d.estop
            && self.auto_enable_checked(now_us)
            && self.device.enable()
        {
            self.say(now_us, Severity::Info, "Drives enabled.".into());
        }
        if d.faults.len() > self.seen_faults {
            for f in &d.faults[self.seen_faults..] {
                let text = f.to_string();
                self.journal.record(Record::Fault(LogRecord {
                    t_us: now_us,
                    severity: "Error".into(),
                    text: text.clone(),
                }));
                self.journal.say(now_us, Severity::Error, text);
            }
        }
        self.seen_faults = d.faults.len();
    }

    /// The measured shape: a plot sample every 100 ms, and (demo mode) the
    /// tube against the phantom.
    fn observe(&mut self, now_us: u64, d: &DeviceSnapshot) {
        if now_us.saturating_sub(self.last_history_us) >= HISTORY_EVERY_US {
            self.last_history_us = now_us;
            if let Some(c) = d.commanded.or(d.measured) {
                self.history.push((now_us as f64 * 1e-6, c, d.measured));
            }
        }
        let robot = self.device.robot();
        if let Some(env) = &mut self.environment
            && let Some((severity, text)) = env.observe(now_us, robot, d.measured.or(d.commanded))
        {
            self.journal.say(now_us, severity, text);
        }
    }

    /// The tick to the session's sink: a new input sample, the tick, and
    /// once a second the loop figures (and the recorder's notices, said).
    fn record(&mut self, now_us: u64, d: &DeviceSnapshot, input: Option<&InputSample>) {
        if !self.journal.recording() {
            return;
        }
        if let Some(i) = input
            && self.last_recorded_input_us != Some(i.t_us)
        {
            self.last_recorded_input_us = Some(i.t_us);
            self.journal.record(Record::Input(*i));
        }
        let env = self.environment.as_ref();
        let at = TickContext {
            deadman: input.is_some(),
            work_us: self.figures.last_work_us(),
            clearance: env.and_then(Environment::clearance),
            clot_distance_mm: env.and_then(Environment::clot_distance_mm),
            tour_chapter: self.tour.chapter(now_us),
        };
        let tick = tick_record(now_us, self.device.robot(), &self.teleop, d, &at);
        self.journal.record(Record::Tick(tick));
        if now_us.saturating_sub(self.last_stats_record_us) >= STATS_RECORD_EVERY_US {
            self.last_stats_record_us = now_us;
            if let Some(text) = self.journal.take_notice() {
                self.say(now_us, Severity::Warning, text);
            }
            let st = self.stats(now_us);
            self.journal.record(Record::Stats(StatsRecord {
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

    // ----- what the screen sees -----

    /// What the screen shows (built on demand, not every tick).
    #[must_use]
    pub fn snapshot(&self, now_us: u64) -> Snapshot {
        let d = self.last_device.clone().unwrap_or_else(|| self.device.snapshot());
        let input = self.last_input;
        let robot = self.device.robot();
        let singular = d.commanded.is_some_and(|c| robot.jacobian(&c).singular);
        let tip_mode = self.teleop.mode == Mode::Tip;
        let wizard = self.calibration.wizard_view().map(Arc::new);
        Snapshot {
            t_us: now_us,
            mode: self.teleop.mode,
            segment: self.teleop.segment,
            deadman: input.is_some(),
            clutch: input.is_some_and(|i| i.clutch),
            scale: self.teleop.scale,
            source: input.map_or(
                if self.tour.running().is_some() {
                    InputSource::Tour
                } else {
                    InputSource::None
                },
                |i| i.source,
            ),
            tour: self.tour.chapter(now_us),
            device: d,
            tracking: self.teleop.tip.tracking.filter(|_| tip_mode && wizard.is_none()),
            singular,
            target_in_base: if tip_mode { self.teleop.tip.target } else { None },
            log: self.journal.lines(),
            stats: self.stats(now_us),
            history: self.history.shared(),
            stick: input.map_or([0.0; 2], |i| [i.x, i.y]),
            clearance: self.environment.as_ref().and_then(Environment::clearance),
            clot_distance_mm: self.environment.as_ref().and_then(Environment::clot_distance_mm),
            replay: false,
            calibration: self.calibration.state().clone(),
            homing: self.homing.state(),
            wizard,
        }
    }

    /// Loop figures; the percentiles are recomputed at most every 200 ms
    /// (sorting the window each snapshot would load the control thread).
    #[must_use]
    pub fn stats(&self, now_us: u64) -> LoopStats {
        self.figures.stats(now_us)
    }

    /// Loop figures over the whole window, now.
    #[must_use]
    pub fn compute_stats(&self, now_us: u64) -> LoopStats {
        self.figures.compute(now_us)
    }
}

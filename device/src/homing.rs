//! Homing: after every power-up of a unit, where each joint's zero lies in
//! this power-up's counts (they restart at zero wherever the unit wakes).
//! A state machine over a [`Device`] in raw mode, like the calibration
//! wizard, stepped once a tick; it moves only what homing must move and says
//! at every step what it does and why.
//!
//! What is found how, per axis:
//! - **Rotation** (both spline gears): automatically. Each magnet reads its
//!   output's angle absolutely within a turn, and the calibration stores the
//!   angle it reads at the joint's zero; a tube turned by a whole turn is the
//!   same tube, so the angle is the rotation. Accuracy: the calibration's, a
//!   few hundredths of a degree (magnet noise and backlash).
//! - **Bend** (both thread gears): the magnet gives the pull within one
//!   thread pitch (0.5 mm of pull, about 9° of bend), not how many pitches.
//!   The console straightens the segment as far as the magnet tells, turned
//!   so that it bends in the plane of the handle mark, and the **operator**
//!   says whether it is straight or bent towards or away from the mark; each
//!   answer but "straight" takes one pitch off. Accuracy once straight: the
//!   magnet's, a few hundredths of a degree of bend.
//! - **Translation** (both lead screws): the hall sensor's peak, found by
//!   a search along the axis, then two slow Home sweeps across it (the
//!   unit's own fit, forward and back); the magnet's angle at the peak must
//!   agree with the calibration's within 0.05 mm (else the sensor moved).
//!   The proximal module's origin is the back end of its range, so its
//!   search only retracts (the distal module with it, so that the distal
//!   tube's depth does not change); for the distal module the **operator**
//!   says whether the distal tube shows beyond the proximal one, which tells
//!   the search its direction. Accuracy: the fit's, about a micrometre.
//!
//! Before anything else every motor makes a small move each way: the
//! direction its output turns must be the calibration's `sign`. After, the
//! joints the unit woke at and stands at, through the new reference, must
//! lie inside their ranges (plus a margin): else the result is refused.

use crate::crosscheck::{SensorCheck, outside_ranges};
use crate::protocol::{MotorTarget, Telemetry, home};
use crate::supervisor::{Device, HomeResult};
use dissector_core::calibration::{CalibrationFile, MAGNET_CPT, Reference, angle_between};
use dissector_core::transmission::Motor;
use dissector_core::{Joints, Robot};

/// Settings of homing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingConfig {
    /// The direction test's move of each output, degrees.
    pub direction_test_deg: f64,
    /// The search along a translation axis for its hall bump, mm/s.
    pub search_speed_mm_s: f64,
    /// The Home sweeps across the bump, mm/s and +- mm about it.
    pub sweep_speed_mm_s: f64,
    pub sweep_half_mm: f64,
    /// How far the proximal search retracts, and the distal one moves
    /// (retracting when the distal tube is out, advancing when it is in).
    pub proximal_search_mm: f64,
    pub distal_search_out_mm: f64,
    pub distal_search_in_mm: f64,
    /// Each search first moves this far the other way (a plain move): a
    /// Home sweep stopped half-way (a fault, the watchdog) leaves the axis
    /// up to `sweep_half_mm` past its bump, and a Retry searches from there.
    pub lead_in_mm: f64,
    /// The magnet's angle at the hall peak within this of the calibration's, mm.
    pub hall_drift_mm: f64,
    /// The joints through the new reference within their ranges plus these.
    pub range_margin_mm: f64,
    pub range_margin_deg: f64,
    /// A move not finished in this time fails, microseconds.
    pub move_timeout_us: u64,
}

impl Default for HomingConfig {
    fn default() -> Self {
        Self {
            direction_test_deg: 3.0,
            search_speed_mm_s: 4.0,
            sweep_speed_mm_s: 2.0,
            sweep_half_mm: 0.6,
            proximal_search_mm: 10.8,
            distal_search_out_mm: 10.8,
            // 5 mm of nesting, and up to 3 mm more once the proximal is
            // straightened (its backbone lengthens by θ_p · d_o)
            distal_search_in_mm: 9.0,
            lead_in_mm: 1.2,
            hall_drift_mm: 0.05,
            range_margin_mm: 0.5,
            range_margin_deg: 5.0,
            move_timeout_us: 20_000_000,
        }
    }
}

/// What homing asks of the operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Question {
    /// Is this segment (0 proximal, 1 distal) straight? It is turned so
    /// that it bends in the plane of the handle mark.
    Straight { segment: usize },
    /// Does the distal tube show beyond the end of the proximal one?
    DistalOut,
}

impl Question {
    /// The question, in words.
    #[must_use]
    pub fn text(self) -> String {
        match self {
            Question::Straight { segment } => format!(
                "Look at the {} segment: is it straight, or bent towards the handle mark or away from it?",
                segment_name(segment)
            ),
            Question::DistalOut => "Does the distal tube show beyond the end of the proximal tube (more than a hair)?".into(),
        }
    }
}

/// What the operator does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Begin (the tool out of the patient, the tip free).
    Start,
    /// Start again after a failure.
    Retry,
    Cancel,
    /// The segment asked about is straight.
    Straight,
    /// It bends towards the handle mark.
    BentTowardsMark,
    /// It bends away from the handle mark.
    BentAwayFromMark,
    /// The distal tube shows beyond the proximal one.
    DistalOut,
    /// It does not (inside, or flush).
    DistalIn,
}

/// Where homing is.
#[derive(Debug, Clone, PartialEq)]
pub enum HomingStatus {
    /// Waiting for the operator's Start.
    Ready,
    Running,
    /// Waiting for the operator's answer.
    Asking(Question),
    Failed(String),
    /// Done: this power-up's reference.
    Done(Reference),
    Cancelled,
}

/// The steps, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum HomingStep {
    Directions,
    Magnets,
    Straighten,
    ProximalTranslation,
    DistalTranslation,
    Check,
}

impl HomingStep {
    #[must_use]
    pub fn title(self) -> &'static str {
        match self {
            HomingStep::Directions => "Motor directions",
            HomingStep::Magnets => "Rotation from the magnets",
            HomingStep::Straighten => "Straighten the segments",
            HomingStep::ProximalTranslation => "Proximal translation origin",
            HomingStep::DistalTranslation => "Distal translation origin",
            HomingStep::Check => "Check",
        }
    }
}

/// What the screen shows of homing.
#[derive(Debug, Clone, PartialEq)]
pub struct HomingView {
    pub status: HomingStatus,
    pub step: HomingStep,
    /// What homing does now, and what it expects of the operator.
    pub doing: String,
    pub expect: String,
    /// A line per result so far.
    pub results: Vec<String>,
}

/// One telemetry frame, as homing uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reading {
    /// Motor encoders, motor counts at 16384 a turn.
    motor: [f64; 6],
    /// Magnetic encoders, output counts.
    magnetic: [f64; 6],
    /// Raw magnet angles.
    angle: [f64; 6],
    hall: [f64; 2],
}

impl Reading {
    fn of(t: &Telemetry, motor_cpt: u32) -> Self {
        let k = MAGNET_CPT / f64::from(motor_cpt);
        Self {
            motor: std::array::from_fn(|i| f64::from(t.motors[i].motor_counts) * k),
            magnetic: std::array::from_fn(|i| f64::from(t.motors[i].magnetic_counts)),
            angle: std::array::from_fn(|i| f64::from(t.motors[i].magnetic_angle)),
            hall: [f64::from(t.hall[0]), f64::from(t.hall[1])],
        }
    }
}

fn mean(v: &[Reading]) -> Option<Reading> {
    let first = *v.first()?;
    let n = v.len() as f64;
    let mut r = first;
    for i in 0..6 {
        r.motor[i] = v.iter().map(|x| x.motor[i]).sum::<f64>() / n;
        r.magnetic[i] = v.iter().map(|x| x.magnetic[i]).sum::<f64>() / n;
        r.angle[i] = (first.angle[i] + v.iter().map(|x| angle_between(x.angle[i], first.angle[i])).sum::<f64>() / n).rem_euclid(MAGNET_CPT);
    }
    for a in 0..2 {
        r.hall[a] = v.iter().map(|x| x.hall[a]).sum::<f64>() / n;
    }
    Some(r)
}

/// What runs inside a step.
#[derive(Debug, Clone)]
enum Motion {
    Idle,
    /// Towards the targets; done once every motor is within tolerance for 30 ms.
    Move {
        deadline_us: u64,
        settled_since: Option<u64>,
    },
    /// Averaging this many frames.
    Measure {
        need: usize,
        got: Vec<Reading>,
    },
    /// A search's lead-in: a plain move back over the stretch just behind
    /// where the search starts (an axis a stopped sweep left just past its
    /// bump would otherwise search away from it), then the search towards
    /// `search_to`.
    LeadIn {
        axis: usize,
        search_to: [f64; 6],
        deadline_us: u64,
        settled_since: Option<u64>,
    },
    /// Towards the targets, watching lead `axis`' hall for the bump.
    Search {
        axis: usize,
        deadline_us: u64,
        background: Vec<f64>,
    },
    /// A Home move of lead `axis` running on the unit.
    Home {
        axis: usize,
        deadline_us: u64,
    },
}

const LEAD: [usize; 2] = [2, 5];
const HOLD_TOL_COUNTS: f64 = 24.0;
/// A hall reading this far over the background is the bump's flank.
const BUMP_FRACTION: f64 = 0.5;

/// Homing of one unit after one power-up.
pub struct Homer {
    cfg: HomingConfig,
    /// The unit's description and its calibration.
    robot: Robot,
    calibration: CalibrationFile,
    /// Where the calibration came from, for the person.
    file: String,
    boot_id: u32,
    status: HomingStatus,
    step: HomingStep,
    phase: u32,
    motion: Motion,
    doing: String,
    expect: String,
    results: Vec<String>,
    /// Motor targets, motor counts (16384 a turn), and speeds.
    targets: [f64; 6],
    speed_cps: [f64; 6],
    drive: bool,
    last_unit_time: Option<u32>,
    last: Option<Reading>,
    baseline: Option<Reading>,
    /// The magnetic count of each output at its joint's zero, as found.
    zero: [Option<f64>; 6],
    /// Each thread's output, whole turns above what its magnet says (the
    /// operator's answers settle it).
    thread_turns: [i32; 2],
    first_turns: [i32; 2],
    /// Raw magnet angle minus count, per motor, this power-up.
    angle_offset: [f64; 6],
    /// The search's direction for the distal module: +1 advance, -1 retract.
    distal_way: f64,
    /// The Home sweeps' peaks of the axis being homed.
    peaks: Vec<f64>,
    /// The bump's centre as the search met it, magnetic counts.
    bump_at: f64,
    reset_pending: bool,
    /// A Home move to send at the next tick.
    pending_home: Option<(u8, MotorTarget)>,
    /// MarkReferenced to send at the next tick.
    mark_pending: bool,
    /// The signs are proven: the encoder cross-check may be armed.
    arm_pending: bool,
    /// The time of the last tick.
    now_us: u64,
}

fn segment_name(s: usize) -> &'static str {
    if s == 0 { "proximal" } else { "distal" }
}

impl Homer {
    /// Homing of the unit that woke with `boot_id`, through `calibration`
    /// (from `file`), for a unit described by `robot`.
    #[must_use]
    pub fn new(cfg: HomingConfig, robot: Robot, calibration: CalibrationFile, file: String, boot_id: u32) -> Self {
        Self {
            cfg,
            robot,
            calibration,
            file,
            boot_id,
            status: HomingStatus::Ready,
            step: HomingStep::Directions,
            phase: 0,
            motion: Motion::Idle,
            doing: "Waiting for Start.".into(),
            expect: "Homing moves every axis: take the tool out of the patient, the tip free in the air. Then press Start.".into(),
            results: Vec::new(),
            targets: [0.0; 6],
            speed_cps: [0.0; 6],
            drive: false,
            last_unit_time: None,
            last: None,
            baseline: None,
            zero: [None; 6],
            thread_turns: [0; 2],
            first_turns: [0; 2],
            angle_offset: [0.0; 6],
            distal_way: 1.0,
            peaks: Vec::new(),
            bump_at: 0.0,
            reset_pending: false,
            pending_home: None,
            mark_pending: false,
            arm_pending: false,
            now_us: 0,
        }
    }

    #[must_use]
    pub fn status(&self) -> &HomingStatus {
        &self.status
    }

    /// True while homing moves or may move motors.
    #[must_use]
    pub fn active(&self) -> bool {
        matches!(self.status, HomingStatus::Running | HomingStatus::Asking(_))
    }

    /// The reference found, when done.
    #[must_use]
    pub fn reference(&self) -> Option<Reference> {
        match self.status {
            HomingStatus::Done(r) => Some(r),
            _ => None,
        }
    }

    #[must_use]
    pub fn view(&self) -> HomingView {
        HomingView {
            status: self.status.clone(),
            step: self.step,
            doing: self.doing.clone(),
            expect: self.expect.clone(),
            results: self.results.clone(),
        }
    }

    /// The boot this homing is for.
    #[must_use]
    pub fn boot_id(&self) -> u32 {
        self.boot_id
    }

    fn g(&self, m: usize) -> f64 {
        self.robot.drives()[m].gear_ratio.abs()
    }

    fn sign(&self, m: usize) -> f64 {
        f64::from(self.calibration.motors[m].sign)
    }

    fn lead_pitch(&self, axis: usize) -> f64 {
        if axis == 0 {
            self.robot.transmission.proximal.lead_pitch_mm
        } else {
            self.robot.transmission.distal.lead_pitch_mm
        }
    }

    pub fn thread_pitch(&self, segment: usize) -> f64 {
        if segment == 0 {
            self.robot.transmission.proximal.thread_pitch_mm
        } else {
            self.robot.transmission.distal.thread_pitch_mm
        }
    }

    /// Output counts a lead moves per mm.
    fn lead_counts_per_mm(&self, axis: usize) -> f64 {
        MAGNET_CPT / self.lead_pitch(axis)
    }

    /// Motor target that moves motor `m`'s output by `d_out` counts from
    /// where it stood at `r`.
    fn motor_for(&self, m: usize, r: &Reading, d_out: f64) -> f64 {
        r.motor[m] + self.sign(m) * self.g(m) * d_out
    }

    /// Motor speed for an output speed of `out_cps` counts a second.
    fn speed_for(&self, m: usize, out_cps: f64) -> f64 {
        (out_cps * self.g(m)).abs().max(1.0)
    }

    /// What the operator asks.
    pub fn act(&mut self, a: Action) {
        match (a, self.status.clone()) {
            (Action::Start, HomingStatus::Ready | HomingStatus::Cancelled) | (Action::Retry, HomingStatus::Failed(_)) => {
                let (cfg, robot, cal, file, boot) = (
                    self.cfg,
                    self.robot.clone(),
                    self.calibration.clone(),
                    self.file.clone(),
                    self.boot_id,
                );
                *self = Self::new(cfg, robot, cal, file, boot);
                self.status = HomingStatus::Running;
                self.reset_pending = true;
                self.begin(HomingStep::Directions);
            }
            (Action::Cancel, _) => {
                self.status = HomingStatus::Cancelled;
                self.motion = Motion::Idle;
                self.drive = false;
                self.doing = "Homing cancelled: drives off. Teleoperation needs a homed unit.".into();
                self.expect = "Start homing again when ready.".into();
            }
            (answer, HomingStatus::Asking(q)) => self.answer(q, answer),
            _ => {}
        }
    }

    fn fail(&mut self, reason: String) {
        self.status = HomingStatus::Failed(reason);
        self.motion = Motion::Idle;
        self.drive = false;
        self.doing = format!("{} failed: drives off.", self.step.title());
        self.expect = "Read the reason, put it right, then Retry, or Cancel.".into();
    }

    fn ask(&mut self, q: Question) {
        self.status = HomingStatus::Asking(q);
        self.expect = q.text();
    }

    fn start_move(&mut self, now_us: u64) {
        self.motion = Motion::Move {
            deadline_us: now_us + self.cfg.move_timeout_us,
            settled_since: None,
        };
    }

    fn measure(&mut self) {
        self.motion = Motion::Measure { need: 25, got: Vec::new() };
    }

    fn begin(&mut self, step: HomingStep) {
        self.step = step;
        self.phase = 0;
        self.motion = Motion::Idle;
        match step {
            HomingStep::Directions => {
                self.doing =
                    "Reading the encoders, then moving each motor a little: its output must turn the way the calibration says.".into();
                self.expect = "Keep hands off the unit.".into();
                self.drive = true;
                self.measure();
            }
            HomingStep::Magnets => {
                self.doing = "Reading each magnet's absolute angle.".into();
                self.measure();
            }
            HomingStep::Straighten | HomingStep::ProximalTranslation | HomingStep::DistalTranslation | HomingStep::Check => {}
        }
    }

    /// One tick: the device, then the step.
    pub fn tick<T: crate::link::Transport>(&mut self, now_us: u64, dev: &mut Device<T>) {
        self.now_us = now_us;
        if std::mem::take(&mut self.mark_pending) {
            dev.mark_referenced();
        }
        if let Some((axis, target)) = self.pending_home.take()
            && !dev.home(axis, target)
        {
            self.fail("The unit's drives went off before a hall sweep could start.".into());
        }
        if std::mem::take(&mut self.arm_pending) {
            dev.set_sensor_check(Some(SensorCheck::encoders(&self.calibration)));
        }
        if std::mem::take(&mut self.reset_pending) {
            // until the signs are proven, a cross-check through them would
            // blame the encoders for a wrong calibration
            dev.set_sensor_check(None);
            if dev.is_estopped() {
                if self.active() {
                    self.fail("The e-stop is latched: press Reset when it is safe, then Retry.".into());
                }
            } else {
                dev.reset();
            }
        }
        let homing_move = matches!(self.motion, Motion::Home { .. });
        let want = self.drive && self.active();
        if want && !dev.is_enabled() && dev.snapshot().faults.is_empty() && self.last.is_some() {
            dev.enable();
        }
        if !want && dev.is_enabled() {
            dev.disable();
        }
        let targets: [MotorTarget; 6] = std::array::from_fn(|i| MotorTarget {
            position_counts: self.targets[i].round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32,
            max_velocity_cps: self.speed_cps[i].clamp(1.0, 2.0e9) as u32,
        });
        let send = want && dev.is_enabled() && !homing_move && self.last.is_some();
        let snap = dev.tick_raw(now_us, send.then_some(&targets));
        let result = dev.take_home_result();
        if !self.active() {
            return;
        }
        if let Some(f) = snap.faults.first() {
            self.fail(format!("The unit stopped: {f}"));
            return;
        }
        let fresh = snap
            .telemetry
            .as_ref()
            .filter(|t| Some(t.unit_time_us) != self.last_unit_time)
            .cloned();
        if let Some(t) = fresh {
            self.last_unit_time = Some(t.unit_time_us);
            let r = Reading::of(&t, self.robot.transmission.motor_counts_per_turn);
            if self.last.is_none() {
                self.targets = r.motor;
            }
            self.last = Some(r);
            self.progress(now_us, r, result);
        } else if let Some(res) = result
            && let Some(r) = self.last
        {
            self.progress(now_us, r, Some(res));
        }
    }

    fn progress(&mut self, now_us: u64, r: Reading, result: Option<HomeResult>) {
        let mut motion = std::mem::replace(&mut self.motion, Motion::Idle);
        let done = match &mut motion {
            Motion::Idle => false,
            Motion::Move {
                deadline_us,
                settled_since,
            } => match crate::calibration::settled(now_us, &r.motor, &self.targets, HOLD_TOL_COUNTS, *deadline_us, settled_since) {
                Ok(done) => done,
                Err(why) => return self.fail(why),
            },
            Motion::Measure { need, got } => {
                got.push(r);
                got.len() >= *need
            }
            Motion::LeadIn {
                axis,
                search_to,
                deadline_us,
                settled_since,
            } => match crate::calibration::settled(now_us, &r.motor, &self.targets, HOLD_TOL_COUNTS, *deadline_us, settled_since) {
                Ok(true) => {
                    self.targets = *search_to;
                    self.motion = Motion::Search {
                        axis: *axis,
                        deadline_us: now_us + self.cfg.move_timeout_us,
                        background: Vec::new(),
                    };
                    return;
                }
                Ok(false) => false,
                Err(why) => return self.fail(why),
            },
            Motion::Search {
                axis,
                deadline_us,
                background,
            } => {
                let a = *axis;
                let hall = r.hall[a];
                if background.len() < 10 {
                    background.push(hall);
                }
                let base = {
                    let mut b = background.clone();
                    b.sort_by(f64::total_cmp);
                    b[b.len() / 2]
                };
                let bump = self.calibration.hall.get(a).map_or(900.0, |h| h.amplitude).max(300.0);
                if hall > base + BUMP_FRACTION * bump || (background.len() >= 10 && hall > 2048.0 + BUMP_FRACTION * bump) {
                    // met the bump's flank: stop here
                    self.bump_at = r.magnetic[LEAD[a]];
                    for m in 0..6 {
                        self.targets[m] = r.motor[m];
                    }
                    true
                } else if (0..6).all(|i| (r.motor[i] - self.targets[i]).abs() <= HOLD_TOL_COUNTS) {
                    let name = if a == 0 { "proximal" } else { "distal" };
                    return self.fail(format!(
                        "No hall signal along the whole search of the {name} translation: the sensor is unplugged, its magnet is off the module, or the module did not move."
                    ));
                } else if now_us > *deadline_us {
                    return self.fail("The search for a hall origin did not finish in time: is the axis blocked?".into());
                } else {
                    false
                }
            }
            Motion::Home { axis, deadline_us } => match result {
                Some(res) if usize::from(res.axis) == *axis => {
                    if res.outcome == home::ABORTED {
                        // not a sensor's fault: the unit stopped its drives
                        return self.fail(format!(
                            "The unit stopped the {} translation's hall sweep before its end (its drives went off: a fault, an e-stop or its watchdog).",
                            segment_name(*axis)
                        ));
                    }
                    if res.outcome != home::FOUND {
                        let why = match res.outcome {
                            home::FLAT => "the hall signal stayed flat",
                            home::AT_EDGE => "the peak lies beyond the sweep",
                            _ => "the readings form no peak",
                        };
                        return self.fail(format!(
                            "The {} translation's hall sweep found no origin ({why}): a loose sensor or a magnetic disturbance?",
                            segment_name(*axis)
                        ));
                    }
                    self.peaks.push(f64::from(res.peak_counts));
                    true
                }
                _ if now_us > *deadline_us => return self.fail("A hall sweep did not finish in time: is the axis blocked?".into()),
                _ => false,
            },
        };
        if done {
            self.on_done(now_us, motion, r);
        } else {
            self.motion = motion;
        }
    }

    fn on_done(&mut self, now_us: u64, m: Motion, r: Reading) {
        let got = if let Motion::Measure { got, .. } = &m { mean(got) } else { None };
        match self.step {
            HomingStep::Directions => self.directions(now_us, got),
            HomingStep::Magnets => self.magnets(now_us, got),
            HomingStep::Straighten => self.straighten(),
            HomingStep::ProximalTranslation | HomingStep::DistalTranslation => self.translation(now_us, r),
            HomingStep::Check => {}
        }
    }

    // ---------- directions ----------

    fn directions(&mut self, now_us: u64, got: Option<Reading>) {
        match (self.phase, got) {
            (1, _) => {
                self.phase = 2;
                self.measure();
            }
            (3, _) => self.begin(HomingStep::Magnets),
            (0, Some(got)) => {
                self.baseline = Some(got);
                self.phase = 1;
                let d_out = self.cfg.direction_test_deg / 360.0 * MAGNET_CPT;
                for m in 0..6 {
                    // raw motor counts forward: which way the output goes is the question
                    self.targets[m] = got.motor[m] + self.g(m) * d_out;
                    self.speed_cps[m] = self.speed_for(m, d_out * 4.0);
                }
                self.start_move(now_us);
            }
            (2, Some(got)) => {
                let Some(base) = self.baseline else { return };
                for m in 0..6 {
                    let (dm, dg) = (got.motor[m] - base.motor[m], got.magnetic[m] - base.magnetic[m]);
                    let name = Motor::ALL[m].name();
                    if dg.abs() < 0.3 * (dm / self.g(m)).abs() {
                        return self.fail(format!(
                            "The {name} output did not follow its motor (motor {dm:+.0}, magnet {dg:+.0} output counts): the gear slips, or the magnet is loose."
                        ));
                    }
                    let measured = (dm / dg).signum();
                    if measured != self.sign(m) {
                        return self.fail(format!(
                            "{}: motors[{m}].sign = {}, but the {name} output turns {} its motor (measured {measured:+.0}): the gear train is not the one calibrated; run the calibration wizard again.",
                            self.file,
                            self.calibration.motors[m].sign,
                            if measured > 0.0 { "with" } else { "against" }
                        ));
                    }
                }
                self.results
                    .push("Every output turns the way the calibration says (signs measured).".into());
                self.arm_pending = true;
                // back where they stood
                self.phase = 3;
                self.targets = base.motor;
                self.start_move(now_us);
            }
            _ => {}
        }
    }

    // ---------- magnets: rotation, and the bend within a pitch ----------

    fn magnets(&mut self, now_us: u64, got: Option<Reading>) {
        let Some(r) = got else { return };
        for m in 0..6 {
            self.angle_offset[m] = (r.angle[m] - r.magnetic[m]).rem_euclid(MAGNET_CPT);
        }
        // the splines: the rotation, absolutely (a whole turn is the same tube)
        let mut outs = [0.0; 6];
        for s in 0..2 {
            let (spline, thread) = (3 * s, 3 * s + 1);
            let zs = self.calibration.motors[spline].zero_angle_counts;
            let zt = self.calibration.motors[thread].zero_angle_counts;
            let mut o_s = angle_between(r.angle[spline], zs);
            if s == 1 {
                // the distal rotation counts from the proximal one (φ_d =
                // ψ_d − φ_p): the whole turns that put φ_d in its range
                o_s = outs[0] + angle_between(o_s, outs[0]);
            }
            // the thread within a turn, its whole turns chosen for the pull
            // nearest straight
            let w = angle_between(r.angle[thread], zt);
            let k = ((o_s - w) / MAGNET_CPT).round();
            self.thread_turns[s] = k as i32;
            self.first_turns[s] = k as i32;
            outs[spline] = o_s;
            outs[thread] = w + k * MAGNET_CPT;
            self.zero[spline] = Some(r.magnetic[spline] - o_s);
            self.zero[thread] = Some(r.magnetic[thread] - outs[thread]);
            self.results.push(format!(
                "{} segment: rotation {:+.2}° from the magnet; pull {:+.3} mm within a pitch",
                capitalise(segment_name(s)),
                o_s / MAGNET_CPT * 360.0,
                (outs[thread] - o_s) / MAGNET_CPT * self.thread_pitch(s)
            ));
        }
        self.step = HomingStep::Straighten;
        self.phase = 0;
        self.doing = "Turning both segments onto the handle mark and straightening them as far as the magnets tell.".into();
        self.expect = "Keep hands off the unit.".into();
        self.straighten_move(now_us, &r);
    }

    /// Spline and thread outputs to zero, as the current zeros say.
    fn straighten_move(&mut self, now_us: u64, r: &Reading) {
        for s in 0..2 {
            for m in [3 * s, 3 * s + 1] {
                let out_now = r.magnetic[m] - self.zero[m].unwrap_or(r.magnetic[m]);
                self.targets[m] = self.motor_for(m, r, -out_now);
                // the tool is out of the patient: two turns a second of the output
                self.speed_cps[m] = self.speed_for(m, 720.0 / 360.0 * MAGNET_CPT);
            }
        }
        self.start_move(now_us);
    }

    /// A straightening move ended: ask about the segment not yet confirmed.
    fn straighten(&mut self) {
        let s = usize::from(self.phase >= 1);
        self.ask(Question::Straight { segment: s });
        self.doing = format!(
            "Holding the {} segment on the mark, as straight as its magnet tells.",
            segment_name(s)
        );
    }

    fn answer(&mut self, q: Question, a: Action) {
        let Some(r) = self.last else { return };
        let now = self.now_us;
        match (q, a) {
            (Question::Straight { segment }, Action::Straight) => {
                self.results.push(format!(
                    "{} segment: straight on the mark, the operator says ({:+} thread turns from the magnet's first guess).",
                    capitalise(segment_name(segment)),
                    self.thread_turns[segment] - self.first_turns[segment]
                ));
                self.status = HomingStatus::Running;
                if segment == 0 {
                    self.phase = 1;
                    self.ask(Question::Straight { segment: 1 });
                    self.doing = "Holding the distal segment on the mark, as straight as its magnet tells.".into();
                } else {
                    self.proximal_start(now, &r);
                }
            }
            (Question::Straight { segment }, Action::BentTowardsMark | Action::BentAwayFromMark) => {
                // bent towards the mark: the pull is a whole pitch more than
                // believed, so the thread's output is a turn further on
                let turn = if a == Action::BentTowardsMark { 1.0 } else { -1.0 };
                let max_turns =
                    (self.robot.joints.as_array()[if segment == 0 { 1 } else { 4 }].max / self.thread_pitch(segment)).ceil() as i32 + 1;
                let thread = 3 * segment + 1;
                self.thread_turns[segment] += turn as i32;
                if self.thread_turns[segment].abs() > max_turns + 8 {
                    return self.fail(format!(
                        "The {} segment cannot be straightened within its pull range: the answers do not agree with the magnets; check the segment by eye and Retry.",
                        segment_name(segment)
                    ));
                }
                if let Some(z) = &mut self.zero[thread] {
                    *z -= turn * MAGNET_CPT;
                }
                self.status = HomingStatus::Running;
                self.phase = segment as u32;
                self.doing = format!(
                    "Bending the {} segment one thread turn {} the mark.",
                    segment_name(segment),
                    if turn > 0.0 { "away from" } else { "towards" }
                );
                self.expect = "Keep hands off the unit.".into();
                self.straighten_move(now, &r);
            }
            (Question::DistalOut, Action::DistalOut | Action::DistalIn) => {
                self.distal_way = if a == Action::DistalOut { -1.0 } else { 1.0 };
                self.status = HomingStatus::Running;
                self.distal_search(now, &r);
            }
            _ => {}
        }
    }

    // ---------- translations ----------

    fn proximal_start(&mut self, now_us: u64, r: &Reading) {
        self.step = HomingStep::ProximalTranslation;
        self.phase = 0;
        self.peaks.clear();
        self.doing = format!(
            "Searching the proximal translation's origin: retracting both modules together (the distal tube's depth unchanged), up to {:.1} mm.",
            self.cfg.proximal_search_mm
        );
        self.expect = "Keep hands off the unit.".into();
        let mut search_to = self.targets;
        for (axis, m) in LEAD.into_iter().enumerate() {
            let per_mm = self.lead_counts_per_mm(axis);
            self.targets[m] = self.motor_for(m, r, self.cfg.lead_in_mm * per_mm);
            search_to[m] = self.motor_for(m, r, -self.cfg.proximal_search_mm * per_mm);
            self.speed_cps[m] = self.speed_for(m, self.cfg.search_speed_mm_s * per_mm);
        }
        self.lead_in(now_us, 0, search_to);
    }

    /// The lead-in to a search (the targets set to its end), then the
    /// search to `search_to`.
    fn lead_in(&mut self, now_us: u64, axis: usize, search_to: [f64; 6]) {
        self.motion = Motion::LeadIn {
            axis,
            search_to,
            deadline_us: now_us + self.cfg.move_timeout_us,
            settled_since: None,
        };
    }

    fn distal_search(&mut self, now_us: u64, r: &Reading) {
        self.step = HomingStep::DistalTranslation;
        self.phase = 0;
        self.peaks.clear();
        let mm = if self.distal_way < 0.0 {
            self.cfg.distal_search_out_mm
        } else {
            self.cfg.distal_search_in_mm
        };
        self.doing = format!(
            "Searching the distal translation's origin: {} the distal module, up to {mm:.1} mm.",
            if self.distal_way < 0.0 { "retracting" } else { "advancing" }
        );
        self.expect = "Keep hands off the unit.".into();
        let per_mm = self.lead_counts_per_mm(1);
        let mut search_to = self.targets;
        search_to[LEAD[1]] = self.motor_for(LEAD[1], r, self.distal_way * mm * per_mm);
        self.targets[LEAD[1]] = self.motor_for(LEAD[1], r, -self.distal_way * self.cfg.lead_in_mm * per_mm);
        self.speed_cps[LEAD[1]] = self.speed_for(LEAD[1], self.cfg.search_speed_mm_s * per_mm);
        self.lead_in(now_us, 1, search_to);
    }

    /// The translation steps' phases: 0 the search met the bump → to the
    /// sweeps' start; 1 → sweep across; 2 → sweep back; 3 → both peaks:
    /// check, then park at the origin; 4 → next.
    fn translation(&mut self, now_us: u64, r: Reading) {
        let axis = usize::from(self.step == HomingStep::DistalTranslation);
        let lead = LEAD[axis];
        let half = self.cfg.sweep_half_mm * self.lead_counts_per_mm(axis);
        let speed = self.cfg.sweep_speed_mm_s * self.lead_counts_per_mm(axis);
        // the peak lies a little further on than the flank the search met
        let way = if axis == 0 { -1.0 } else { self.distal_way };
        let centre = self.bump_at + way * 0.2 * self.lead_counts_per_mm(axis);
        let to_out = |h: &Self, out: f64| h.motor_for(lead, &r, out - r.magnetic[lead]);
        match self.phase {
            0 => {
                self.phase = 1;
                self.doing = format!("Sweeping the {} translation across its hall sensor, each way.", segment_name(axis));
                self.bump_at = centre;
                self.targets[lead] = to_out(self, centre - way * half);
                self.speed_cps[lead] = self.speed_for(lead, speed * 2.0);
                self.start_move(now_us);
            }
            1 | 2 => {
                let end = if self.phase == 1 {
                    self.bump_at + way * half
                } else {
                    self.bump_at - way * half
                };
                self.phase += 1;
                let target = MotorTarget {
                    position_counts: to_out(self, end).round() as i32,
                    max_velocity_cps: self.speed_for(lead, speed) as u32,
                };
                self.targets[lead] = f64::from(target.position_counts);
                self.pending_home = Some((axis as u8, target));
                self.motion = Motion::Home {
                    axis,
                    deadline_us: now_us + self.cfg.move_timeout_us,
                };
            }
            3 => {
                let peak = self.peaks.iter().sum::<f64>() / self.peaks.len().max(1) as f64;
                let per_mm = self.lead_counts_per_mm(axis);
                let spread = (self.peaks.first().copied().unwrap_or(peak) - self.peaks.last().copied().unwrap_or(peak)).abs() / per_mm;
                // the magnet's angle at the peak against the calibration's
                let at_peak = (peak + self.angle_offset[lead]).rem_euclid(MAGNET_CPT);
                let drift_mm = angle_between(at_peak, self.calibration.motors[lead].zero_angle_counts) / per_mm;
                let name = format!("{} translation", segment_name(axis));
                self.results.push(format!(
                    "{}: origin found (two sweeps {spread:.4} mm apart); the magnet puts it {drift_mm:+.4} mm from the calibrated place.",
                    capitalise(&name)
                ));
                if drift_mm.abs() > self.cfg.hall_drift_mm {
                    return self.fail(format!(
                        "{}: the {name}'s hall origin lies {drift_mm:+.3} mm from where motors[{lead}].zero_angle_counts = {} puts it (at most {} mm): the hall sensor or the lead's magnet has moved since calibration; run the calibration wizard again.",
                        self.file, self.calibration.motors[lead].zero_angle_counts, self.cfg.hall_drift_mm
                    ));
                }
                self.zero[lead] = Some(peak);
                // park at the origin (the proximal with the distal module)
                self.phase = 4;
                let d_mm = (peak - r.magnetic[lead]) / per_mm;
                for (a, m) in LEAD.into_iter().enumerate() {
                    if a == axis || axis == 0 {
                        let per = self.lead_counts_per_mm(a);
                        self.targets[m] = self.motor_for(m, &r, d_mm * per);
                        self.speed_cps[m] = self.speed_for(m, self.cfg.sweep_speed_mm_s * per * 2.0);
                    }
                }
                self.start_move(now_us);
            }
            _ => {
                if axis == 0 {
                    self.step = HomingStep::DistalTranslation;
                    self.ask(Question::DistalOut);
                    self.doing = "Holding, the proximal module at its origin.".into();
                } else {
                    self.check();
                }
            }
        }
    }

    // ---------- check ----------

    fn check(&mut self) {
        self.step = HomingStep::Check;
        let reference = Reference {
            boot_id: self.boot_id,
            zero_offset_counts: std::array::from_fn(|m| self.g(m) * self.zero[m].unwrap_or(0.0)),
        };
        let robot = self.calibration.apply(&self.robot, &reference);
        let Some(r) = self.last else { return };
        let counts = |c: &[f64; 6]| -> [i64; 6] { std::array::from_fn(|i| c[i].round() as i64) };
        let woke = robot.measured_joints(&[0; 6]);
        let now = robot.measured_joints(&counts(&r.magnetic));
        for (what, j) in [("woke", woke), ("stands", now)] {
            if let Some(why) = self.outside_ranges(&j) {
                return self.fail(format!(
                    "{}: through this homing, where the unit {what}, {why}: the result is not plausible (a wrong calibration, or a unit moved past its ranges while off); nothing is used.",
                    self.file
                ));
            }
        }
        self.results.push(format!(
            "Woke at q_p {:.2} mm, q_d {:.2} mm, φ_p {:.1}°, φ_d {:.1}°: inside the ranges.",
            woke.q_p_mm,
            woke.q_d_mm,
            woke.phi_p_rad.to_degrees(),
            woke.phi_d_rad.to_degrees()
        ));
        self.status = HomingStatus::Done(reference);
        self.motion = Motion::Idle;
        self.drive = false;
        self.mark_pending = true;
        self.doing = "Homed: every joint's zero is known for this power-up.".into();
        self.expect = "Enable the drives to teleoperate.".into();
    }

    /// The first joint of `j` outside its range plus the margin, in words.
    fn outside_ranges(&self, j: &Joints) -> Option<String> {
        outside_ranges(&self.robot, j, self.cfg.range_margin_mm, self.cfg.range_margin_deg).map(|o| o.to_string())
    }
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    c.next().map(|f| f.to_uppercase().chain(c).collect()).unwrap_or_default()
}

/// The operator of a simulated unit, for demo mode, headless runs and
/// tests: it looks at the tube (the simulator's true joints) to answer.
#[must_use]
pub fn simulated_answer(h: &Homer, unit: &crate::sim::SimUnit) -> Option<Action> {
    let HomingStatus::Asking(q) = h.status else { return None };
    if !matches!(h.motion, Motion::Idle) {
        return None;
    }
    let j = unit.true_joints();
    Some(answer_from_truth(q, &j, [h.thread_pitch(0), h.thread_pitch(1)]))
}

/// What an operator looking at a tube of joints `j` answers to `q` (its
/// thread pitches, mm, proximal and distal): a bend of more than a quarter
/// pitch of pull shows.
#[must_use]
pub fn answer_from_truth(q: Question, j: &Joints, thread_pitch_mm: [f64; 2]) -> Action {
    match q {
        Question::Straight { segment } => {
            let pull = if segment == 0 { j.d_p_mm } else { j.d_d_mm };
            let pitch = thread_pitch_mm[segment.min(1)];
            if pull > pitch / 4.0 {
                Action::BentTowardsMark
            } else if pull < -pitch / 4.0 {
                Action::BentAwayFromMark
            } else {
                Action::Straight
            }
        }
        Question::DistalOut => {
            if j.q_d_mm > 0.0 {
                Action::DistalOut
            } else {
                Action::DistalIn
            }
        }
    }
}

//! The calibration wizard: a state machine over a [`Device`] in raw mode
//! ([`Device::tick_raw`]), stepped by the control loop (or a test) once a
//! tick. It moves motors itself, always within a window around where each
//! axis stood when the wizard began (before calibration no joint range is
//! known), reads the unit's telemetry, and asks the operator only what a
//! machine cannot see.
//!
//! Steps, in order; each says what it does and what it expects, and can be
//! retried or cancelled:
//! 1. **Identify**: serial, firmware and protocol of the connected unit.
//! 2. **Encoders**, per motor: the AS5048B answers and its field is in range
//!    (drives off); a small move, then both encoders must follow the
//!    command; which way the magnet turned against the motor is the gear
//!    train's direction (the calibration's `sign`, measured, never taken
//!    from the description); their ratio must be the gear ratio (else the
//!    gear slips or is not the configured one); a reversal gives the
//!    backlash.
//! 3. **Hall origins**, per translation axis: two slow sweeps each way
//!    across the sensor, a parabola fitted through the top of each bump, the
//!    origin at their mean; hysteresis and repeatability reported.
//! 4. **Bending and rotation zero**, per segment: the operator straightens
//!    it and turns its bending plane onto the handle mark (Turn and Bend
//!    jogs), watching the endoscope view, and confirms.
//! 5. **Verification**, by what the calibration was not made from: the
//!    rotation zeros against the magnets' keyed angles (an operator's
//!    misjudgement of the mark shows there); a few poses through the new
//!    calibration, each magnet's absolute angle against the angle its
//!    motor's encoder implies; back at the zero, each hall origin found
//!    again by a new sweep.
//!
//! At the end the wizard holds a [`CalibrationFile`]; saving it is the
//! app's job (atomically).

use crate::link::Transport;
use crate::protocol::{MotorTarget, Telemetry, diag};
use crate::supervisor::Device;
use dissector_core::calibration::{
    CalibrationFile, FILE_VERSION, HallCalibration, MAGNET_CPT, MotorCalibration, Reference, VerificationPose, angle_between, axis_name,
    fit_peak,
};
use dissector_core::transmission::Motor;
use dissector_core::{Joints, Robot};
use std::sync::Arc;

/// The wizard's steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum StepId {
    Identify,
    Encoders,
    Hall,
    Zero,
    Verify,
}

impl StepId {
    pub const ALL: [StepId; 5] = [StepId::Identify, StepId::Encoders, StepId::Hall, StepId::Zero, StepId::Verify];
    #[must_use]
    pub fn title(self) -> &'static str {
        match self {
            StepId::Identify => "Identify the unit",
            StepId::Encoders => "Encoders",
            StepId::Hall => "Hall origins",
            StepId::Zero => "Bending and rotation zero",
            StepId::Verify => "Verification",
        }
    }
}

/// Where the wizard is.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// Not started: the operator reads the preparation and presses Start.
    Ready,
    /// A step runs by itself.
    Running,
    /// The operator must act (align a segment and confirm).
    Operator,
    /// A step failed; Retry or Cancel.
    Failed {
        step: StepId,
        reason: String,
    },
    /// Every step passed; the calibration awaits saving.
    Done,
    Cancelled,
}

/// What the operator does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    Start,
    Retry,
    Cancel,
    /// Turn the segment being aligned (its spline and thread gears
    /// together: rotation without bending), degrees.
    Turn(f64),
    /// Bend it (its thread gear alone: the pull), mm.
    Bend(f64),
    /// The segment is straight and on the mark.
    Confirm,
}

/// Settings of the wizard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WizardConfig {
    /// AS5048B magnitude accepted (CORDIC magnitude).
    pub magnitude_range: (u16, u16),
    /// The encoder step's move, magnetic (output) counts.
    pub test_move_counts: f64,
    /// Measured gear ratio within this fraction of the configured one.
    pub ratio_tolerance: f64,
    /// Hall sweeps span +- this about where the axis stood, mm.
    pub hall_window_mm: f64,
    pub hall_speed_mm_s: f64,
    /// Least hall bump over the background, ADC counts.
    pub hall_min_amplitude: f64,
    /// Peaks of one direction further apart than this fail, mm.
    pub hall_repeatability_limit_mm: f64,
    /// The alignment may turn a segment this far from where it began, deg,
    /// and bend it this far, mm.
    pub zero_turn_window_deg: f64,
    pub zero_bend_window_mm: f64,
    /// Verification passes when every joint is within these.
    pub verify_tolerance_mm: f64,
    pub verify_tolerance_deg: f64,
    /// A move not finished in this time fails, microseconds.
    pub move_timeout_us: u64,
}

impl Default for WizardConfig {
    fn default() -> Self {
        Self {
            magnitude_range: (1500, 12000),
            test_move_counts: 300.0,
            ratio_tolerance: 0.03,
            hall_window_mm: 1.5,
            hall_speed_mm_s: 2.0,
            hall_min_amplitude: 200.0,
            hall_repeatability_limit_mm: 0.02,
            zero_turn_window_deg: 200.0,
            zero_bend_window_mm: 1.5,
            verify_tolerance_mm: 0.05,
            verify_tolerance_deg: 0.5,
            move_timeout_us: 15_000_000,
        }
    }
}

/// One telemetry frame, as the wizard uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reading {
    /// Motor encoder, motor counts at 16384 a turn.
    motor: [f64; 6],
    /// Magnetic encoder, output counts.
    magnetic: [f64; 6],
    magnitude: [u16; 6],
    diag: [u8; 6],
    hall: [u16; 2],
    /// Raw magnet angle minus the magnetic count, mod one turn: constant
    /// through one power-up (what turns a count into an absolute angle).
    angle_offset: [f64; 6],
    /// Raw magnet angles, 0 … 16384.
    angle: [f64; 6],
}

fn mean(v: &[Reading]) -> Reading {
    let n = v.len().max(1) as f64;
    let mut r = v.first().copied().unwrap_or(Reading {
        motor: [0.0; 6],
        magnetic: [0.0; 6],
        magnitude: [0; 6],
        diag: [0; 6],
        hall: [0; 2],
        angle_offset: [0.0; 6],
        angle: [0.0; 6],
    });
    let first = r;
    // angles about the first one, the short way round (they may wrap)
    let circular = |a: f64, about: f64| about + angle_between(a, about);
    for i in 0..6 {
        r.motor[i] = v.iter().map(|x| x.motor[i]).sum::<f64>() / n;
        r.magnetic[i] = v.iter().map(|x| x.magnetic[i]).sum::<f64>() / n;
        r.magnitude[i] = (v.iter().map(|x| f64::from(x.magnitude[i])).sum::<f64>() / n).round() as u16;
        r.angle_offset[i] = (v.iter().map(|x| circular(x.angle_offset[i], first.angle_offset[i])).sum::<f64>() / n).rem_euclid(MAGNET_CPT);
        r.angle[i] = (v.iter().map(|x| circular(x.angle[i], first.angle[i])).sum::<f64>() / n).rem_euclid(MAGNET_CPT);
    }
    r
}

/// What runs now inside a step.
#[derive(Debug, Clone)]
enum Motion {
    Idle,
    /// Towards the targets; done once every motor is within tolerance for
    /// 30 ms.
    Move {
        deadline_us: u64,
        settled_since: Option<u64>,
    },
    /// Averaging this many frames.
    Measure {
        need: usize,
        got: Vec<Reading>,
    },
    /// A move of one lead motor while recording (magnetic, hall).
    Sweep {
        axis: usize,
        deadline_us: u64,
        samples: Vec<(f64, f64)>,
    },
}

/// What the screen shows of the wizard.
#[derive(Debug, Clone, PartialEq)]
pub struct WizardView {
    pub status: Status,
    /// The step shown (running, waiting, failed or last passed).
    pub step: StepId,
    /// Steps passed so far.
    pub passed: Vec<StepId>,
    /// What the wizard is doing, in a sentence.
    pub doing: String,
    /// What it expects of the operator, in a sentence.
    pub expect: String,
    /// Results so far, a line each.
    pub results: Arc<Vec<String>>,
    /// The hall sweep in progress or last done: (mm from where the axis
    /// stood, ADC value), and which axis.
    pub hall_trace: Arc<Vec<[f64; 2]>>,
    pub hall_axis: Option<usize>,
    /// In the zero step: the segment being aligned (0 proximal, 1 distal)
    /// and how far it has been turned (deg) and bent (mm) since the step
    /// began.
    pub aligning: Option<(usize, f64, f64)>,
    /// When done: the calibration to save.
    pub calibration: Option<Arc<CalibrationFile>>,
}

/// The wizard.
pub struct Wizard {
    cfg: WizardConfig,
    /// The unit's description: gear ratios, pitches, signs as designed.
    robot: Robot,
    status: Status,
    step: StepId,
    passed: Vec<StepId>,
    phase: u32,
    /// Motor index, axis or segment the phase works on.
    item: usize,
    motion: Motion,
    doing: String,
    expect: String,
    results: Arc<Vec<String>>,
    /// Motor targets, motor counts (16384 a turn).
    targets: [f64; 6],
    speed_cps: [f64; 6],
    drive: bool,
    /// Where each motor stood when the wizard began: the centre of its
    /// window.
    origin: Option<[f64; 6]>,
    last_unit_time: Option<u32>,
    last: Option<Reading>,
    // results
    unit: Option<(String, String, u8)>,
    /// The unit is a simulated one (its HelloReply says so).
    simulated_unit: bool,
    magnitude: [u16; 6],
    ratio: [f64; 6],
    backlash_deg: [f64; 6],
    /// Each gear train's direction, measured: +1 with its motor, -1 against.
    sign: [f64; 6],
    /// Each output's magnetic count at its joint's zero, this power-up.
    zero: [Option<f64>; 6],
    /// Each magnet's raw angle minus its count, this power-up.
    angle_offset: [f64; 6],
    hall: Vec<HallCalibration>,
    verification: Vec<VerificationPose>,
    measured: Vec<Reading>,
    sweeps: Vec<(f64, Vec<(f64, f64)>)>,
    hall_trace: Arc<Vec<[f64; 2]>>,
    hall_axis: Option<usize>,
    /// Zero step: turn (deg) and bend (mm) applied so far to this segment.
    aligned: (f64, f64),
    step_start_targets: [f64; 6],
    calibration: Option<Arc<CalibrationFile>>,
    created_utc: String,
    /// Clear the device's faults at the next tick (Start, Retry).
    reset_pending: bool,
    /// Where a Retry starts again, when not at the failed step.
    retry_from: Option<StepId>,
    /// The unit's boot identifier, when it answered.
    boot_id: u32,
}

const HOLD_TOL_COUNTS: f64 = 24.0;
const LEAD: [usize; 2] = [2, 5];

impl Wizard {
    /// A wizard for a unit described by `robot` (its shipped description,
    /// without calibration: the wizard finds signs and zeros anew).
    /// `created_utc` stamps the file it makes.
    #[must_use]
    pub fn new(cfg: WizardConfig, robot: Robot, created_utc: String) -> Self {
        Self {
            cfg,
            robot,
            status: Status::Ready,
            step: StepId::Identify,
            passed: Vec::new(),
            phase: 0,
            item: 0,
            motion: Motion::Idle,
            doing: "Waiting for Start.".into(),
            expect: "Park the unit as shipped: both segments straight, the distal segment out of the proximal, the tip free in the air. Then press Start.".into(),
            results: Arc::default(),
            targets: [0.0; 6],
            speed_cps: [0.0; 6],
            drive: false,
            origin: None,
            last_unit_time: None,
            last: None,
            unit: None,
            simulated_unit: false,
            magnitude: [0; 6],
            ratio: [0.0; 6],
            backlash_deg: [0.0; 6],
            sign: [1.0; 6],
            zero: [None; 6],
            angle_offset: [0.0; 6],
            hall: Vec::new(),
            verification: Vec::new(),
            measured: Vec::new(),
            sweeps: Vec::new(),
            hall_trace: Arc::default(),
            hall_axis: None,
            aligned: (0.0, 0.0),
            step_start_targets: [0.0; 6],
            calibration: None,
            created_utc,
            reset_pending: false,
            retry_from: None,
            boot_id: 0,
        }
    }

    #[must_use]
    pub fn status(&self) -> &Status {
        &self.status
    }

    #[must_use]
    pub fn calibration(&self) -> Option<&CalibrationFile> {
        self.calibration.as_deref()
    }

    /// True while the wizard moves or may move motors.
    #[must_use]
    pub fn active(&self) -> bool {
        matches!(self.status, Status::Running | Status::Operator)
    }

    /// True when nothing moves (the alignment jogs have settled).
    #[must_use]
    pub fn settled(&self) -> bool {
        matches!(self.motion, Motion::Idle)
    }

    #[must_use]
    pub fn view(&self) -> WizardView {
        WizardView {
            status: self.status.clone(),
            step: self.step,
            passed: self.passed.clone(),
            doing: self.doing.clone(),
            expect: self.expect.clone(),
            results: self.results.clone(),
            hall_trace: self.hall_trace.clone(),
            hall_axis: self.hall_axis,
            aligning: (self.status == Status::Operator).then_some((self.item, self.aligned.0, self.aligned.1)),
            calibration: self.calibration.clone(),
        }
    }

    fn g(&self, m: usize) -> f64 {
        self.robot.drives()[m].gear_ratio
    }

    fn counts_per_turn(&self) -> f64 {
        f64::from(self.robot.transmission.magnetic_counts_per_turn)
    }

    fn lead_pitch(&self, axis: usize) -> f64 {
        if axis == 0 {
            self.robot.transmission.proximal.lead_pitch_mm
        } else {
            self.robot.transmission.distal.lead_pitch_mm
        }
    }

    fn thread_pitch(&self, segment: usize) -> f64 {
        if segment == 0 {
            self.robot.transmission.proximal.thread_pitch_mm
        } else {
            self.robot.transmission.distal.thread_pitch_mm
        }
    }

    /// Output counts to mm of translation of a lead axis.
    fn lead_mm(&self, axis: usize, output_counts: f64) -> f64 {
        output_counts / self.counts_per_turn() * self.lead_pitch(axis)
    }

    /// What the operator asks.
    pub fn act(&mut self, a: Action) {
        match a {
            Action::Start if matches!(self.status, Status::Ready | Status::Cancelled | Status::Done) => {
                let cfg = self.cfg;
                let robot = self.robot.clone();
                let stamp = std::mem::take(&mut self.created_utc);
                *self = Self::new(cfg, robot, stamp);
                self.status = Status::Running;
                self.reset_pending = true;
                self.begin(StepId::Identify);
            }
            Action::Retry => {
                if let Status::Failed { step, .. } = self.status {
                    let step = self.retry_from.take().unwrap_or(step);
                    self.status = Status::Running;
                    self.reset_pending = true;
                    // back to where the step began, then run it again
                    if self.origin.is_some() {
                        self.targets = self.step_start_targets;
                    }
                    self.begin(step);
                }
            }
            Action::Cancel => {
                self.status = Status::Cancelled;
                self.motion = Motion::Idle;
                self.drive = false;
                self.doing = "Cancelled: drives off, nothing saved.".into();
                self.expect = "Start again when ready.".into();
            }
            Action::Turn(deg) if self.status == Status::Operator => self.jog(deg, 0.0),
            Action::Bend(mm) if self.status == Status::Operator => self.jog(0.0, mm),
            Action::Confirm if self.status == Status::Operator => {
                self.status = Status::Running;
                self.doing = format!("Reading the {} segment's zero.", segment_name(self.item));
                self.motion = Motion::Measure { need: 25, got: Vec::new() };
                self.phase = 1;
            }
            _ => {}
        }
    }

    fn jog(&mut self, turn_deg: f64, bend_mm: f64) {
        let (t, b) = (self.aligned.0 + turn_deg, self.aligned.1 + bend_mm);
        if t.abs() > self.cfg.zero_turn_window_deg || b.abs() > self.cfg.zero_bend_window_mm {
            self.doing = format!(
                "That would turn the segment {t:.1}° or bend it {b:.2} mm from where the step began: the alignment stays within ±{:.0}° and ±{:.1} mm.",
                self.cfg.zero_turn_window_deg, self.cfg.zero_bend_window_mm
            );
            return;
        }
        self.aligned = (t, b);
        let s = self.item;
        let (spline, thread) = (3 * s, 3 * s + 1);
        let cpt = self.counts_per_turn();
        // turn: both gears by the same output angle; bend: the thread gear
        let turn_out = turn_deg / 360.0 * cpt;
        let bend_out = bend_mm / self.thread_pitch(s) * cpt;
        self.targets[spline] += self.sign[spline] * turn_out * self.g(spline);
        self.targets[thread] += self.sign[thread] * (turn_out + bend_out) * self.g(thread);
        self.speed_cps[spline] = 30.0 / 360.0 * cpt * self.g(spline).abs();
        self.speed_cps[thread] = self.speed_cps[spline].max(0.5 / self.thread_pitch(s) * cpt * self.g(thread).abs());
        self.start_move(None);
    }

    fn fail(&mut self, reason: String) {
        self.retry_from = None;
        self.status = Status::Failed { step: self.step, reason };
        self.motion = Motion::Idle;
        self.drive = false;
        self.doing = format!("{} failed: drives off.", self.step.title());
        self.expect = "Read the reason, put it right, then Retry the step or Cancel.".into();
    }

    fn begin(&mut self, step: StepId) {
        self.step = step;
        self.phase = 0;
        self.item = 0;
        self.motion = Motion::Idle;
        self.step_start_targets = self.targets;
        match step {
            StepId::Identify => {
                self.doing = "Asking the unit who it is.".into();
                self.expect = "Nothing: wait.".into();
            }
            StepId::Encoders => {
                self.doing = "Reading the magnetic encoders with drives off.".into();
                self.expect = "Keep hands off the unit: each motor will make a small move.".into();
                self.drive = false;
                self.motion = Motion::Measure { need: 25, got: Vec::new() };
            }
            StepId::Hall => {
                self.hall.clear();
                self.hall_start(0);
            }
            StepId::Zero => {
                self.zero_start(0);
            }
            StepId::Verify => {
                self.verification.clear();
                self.verify_start();
            }
        }
    }

    fn pass(&mut self) {
        if !self.passed.contains(&self.step) {
            self.passed.push(self.step);
        }
        match StepId::ALL
            .iter()
            .position(|s| *s == self.step)
            .and_then(|k| StepId::ALL.get(k + 1))
        {
            Some(next) => self.begin(*next),
            None => {
                self.status = Status::Done;
                self.motion = Motion::Idle;
                self.drive = false;
                self.calibration = Some(Arc::new(self.file()));
                self.doing = "Every step passed: drives off.".into();
                self.expect = "Save the calibration to use it.".into();
            }
        }
    }

    fn start_move(&mut self, deadline_us: Option<u64>) {
        self.motion = Motion::Move {
            deadline_us: deadline_us.unwrap_or(u64::MAX),
            settled_since: None,
        };
    }

    /// One tick: the device, then the step.
    pub fn tick<T: Transport>(&mut self, now_us: u64, dev: &mut Device<T>) {
        let targets: [MotorTarget; 6] = std::array::from_fn(|i| MotorTarget {
            position_counts: self.targets[i].round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32,
            max_velocity_cps: self.speed_cps[i].clamp(1.0, 2.0e9) as u32,
        });
        if std::mem::take(&mut self.reset_pending) {
            // an e-stop is released by the operator's Reset, never by a Retry
            if dev.is_estopped() {
                if self.active() {
                    self.fail("The e-stop is latched: press Reset when it is safe, then Retry.".into());
                }
            } else {
                dev.reset();
            }
        }
        let want = self.drive && self.active();
        if want && !dev.is_enabled() && dev.snapshot().faults.is_empty() && self.origin.is_some() {
            dev.enable();
        }
        if !want && dev.is_enabled() {
            dev.disable();
        }
        let snap = dev.tick_raw(now_us, (want && dev.is_enabled()).then_some(&targets));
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
            let r = self.reading(&t);
            self.last = Some(r);
            if self.origin.is_none() {
                self.origin = Some(r.motor);
                self.targets = r.motor;
                self.step_start_targets = r.motor;
            }
            self.progress(now_us, r);
        }
        if self.step == StepId::Identify && self.active() {
            match snap.unit {
                Some(u) if self.origin.is_some() => {
                    let fw = format!("{}.{}.{}", u.firmware[0], u.firmware[1], u.firmware[2]);
                    Arc::make_mut(&mut self.results).push(format!("Unit {} · firmware {fw} · protocol {}", u.serial, u.protocol_version));
                    self.boot_id = u.boot_id;
                    self.simulated_unit = u.simulated;
                    self.unit = Some((u.serial, fw, u.protocol_version));
                    self.pass();
                }
                _ if now_us > 3_000_000 && self.last.is_none() => {
                    self.fail(format!(
                        "No unit answers on {}: check the cable and the unit's power.",
                        dev.link().describe()
                    ));
                }
                _ => {}
            }
        }
    }

    fn reading(&self, t: &Telemetry) -> Reading {
        let k = self.counts_per_turn() / f64::from(self.robot.transmission.motor_counts_per_turn);
        let angle = |i: usize| f64::from(t.motors[i].magnetic_angle);
        Reading {
            motor: std::array::from_fn(|i| f64::from(t.motors[i].motor_counts) * k),
            magnetic: std::array::from_fn(|i| f64::from(t.motors[i].magnetic_counts)),
            magnitude: std::array::from_fn(|i| t.motors[i].magnitude),
            diag: std::array::from_fn(|i| t.motors[i].diag),
            hall: t.hall,
            angle_offset: std::array::from_fn(|i| (angle(i) - f64::from(t.motors[i].magnetic_counts)).rem_euclid(MAGNET_CPT)),
            angle: std::array::from_fn(angle),
        }
    }

    fn progress(&mut self, now_us: u64, r: Reading) {
        let mut motion = std::mem::replace(&mut self.motion, Motion::Idle);
        let done = match &mut motion {
            Motion::Idle => false,
            Motion::Move {
                deadline_us,
                settled_since,
            } => match settled(now_us, &r.motor, &self.targets, HOLD_TOL_COUNTS, *deadline_us, settled_since) {
                Ok(done) => done,
                Err(why) => {
                    self.fail(why);
                    return;
                }
            },
            Motion::Measure { need, got } => {
                got.push(r);
                got.len() >= *need
            }
            Motion::Sweep {
                axis,
                deadline_us,
                samples,
            } => {
                let m = LEAD[*axis];
                samples.push((r.magnetic[m], f64::from(r.hall[*axis])));
                if samples.len() % 4 == 0 {
                    let start = self.sign[m] * self.step_start_targets[m] / self.g(m);
                    let a = *axis;
                    let trace: Vec<[f64; 2]> = samples
                        .iter()
                        .step_by(4)
                        .map(|s| [s.0 - start, s.1])
                        .map(|s| [s[0] / self.counts_per_turn() * self.lead_pitch(a), s[1]])
                        .collect();
                    self.hall_trace = Arc::new(trace);
                }
                if now_us > *deadline_us {
                    self.fail("A hall sweep did not finish in time: is the axis blocked?".into());
                    return;
                }
                (r.motor[m] - self.targets[m]).abs() <= HOLD_TOL_COUNTS
            }
        };
        if done {
            self.on_done(now_us, motion);
        } else {
            self.motion = motion;
        }
    }

    fn on_done(&mut self, now_us: u64, m: Motion) {
        match self.step {
            StepId::Identify => {}
            StepId::Encoders => self.encoders(now_us, m),
            StepId::Hall => self.hall_phase(now_us, m),
            StepId::Zero => self.zero_phase(m),
            StepId::Verify => self.verify_phase(now_us, m),
        }
    }

    fn measure(&mut self) {
        self.motion = Motion::Measure { need: 25, got: Vec::new() };
    }

    fn move_motor(&mut self, now_us: u64, motor: usize, to: f64, speed_cps: f64) {
        self.targets[motor] = to;
        self.speed_cps[motor] = speed_cps;
        self.start_move(Some(now_us + self.cfg.move_timeout_us));
    }

    // ---------- Encoders ----------

    fn encoders(&mut self, now_us: u64, m: Motion) {
        let k = self.item;
        let cpt = self.counts_per_turn();
        let got = if let Motion::Measure { got, .. } = &m {
            mean(got)
        } else {
            self.last.unwrap_or_else(|| mean(&[]))
        };
        let g = self.g(k);
        // the test move, at the motor; 60 deg/s at the output
        let speed = 60.0 / 360.0 * cpt * g.abs();
        let pre = 0.2 * self.cfg.test_move_counts * g;
        let main = self.cfg.test_move_counts * g;
        match self.phase {
            0 => {
                // drives off: every magnet present and its field in range
                let (lo, hi) = self.cfg.magnitude_range;
                let Motion::Measure { got: frames, .. } = &m else { return };
                for i in 0..6 {
                    let name = Motor::ALL[i].name();
                    let d = frames.iter().fold(0u8, |a, f| a | f.diag[i]);
                    let mag = got.magnitude[i];
                    if d & diag::COF != 0 || mag == 0 {
                        return self.fail(format!(
                            "The {name} magnetic encoder gives no valid angle (CORDIC overflow, magnitude {mag}): the magnet is missing or the sensor not connected."
                        ));
                    }
                    if mag < lo || d & diag::COMP_HIGH != 0 {
                        return self.fail(format!(
                            "The {name} magnetic encoder's field is too weak (magnitude {mag}, needs {lo} … {hi}{}): the magnet is too far from the sensor or demagnetised.",
                            if d & diag::COMP_HIGH != 0 { ", the sensor flags it" } else { "" }
                        ));
                    }
                    if mag > hi || d & diag::COMP_LOW != 0 {
                        return self.fail(format!(
                            "The {name} magnetic encoder's field is too strong (magnitude {mag}, needs {lo} … {hi}): the magnet is too close to the sensor."
                        ));
                    }
                    self.magnitude[i] = mag;
                }
                Arc::make_mut(&mut self.results).push(format!("Magnets: field magnitudes {:?}, all within {lo} … {hi}", self.magnitude));
                self.drive = true;
                self.doing = format!("Moving the {} motor a little each way.", Motor::ALL[0].name());
                self.phase = 1;
                self.targets = got.motor;
                self.step_start_targets = got.motor;
                self.move_motor(now_us, 0, self.targets[0] + pre, speed);
            }
            1 => {
                self.phase = 2;
                self.measure();
            }
            2 => {
                self.measured = vec![got];
                self.phase = 3;
                let base = self.step_start_targets[k];
                self.move_motor(now_us, k, base + pre + main, speed);
            }
            3 => {
                self.phase = 4;
                self.measure();
            }
            4 => {
                let a = self.measured[0];
                let (dm, dg) = (got.motor[k] - a.motor[k], got.magnetic[k] - a.magnetic[k]);
                let name = Motor::ALL[k].name();
                if dm * main.signum() < 0.5 * main.abs() {
                    return self.fail(format!(
                        "The {name} motor encoder did not follow the command ({main:+.0} counts asked, {dm:+.0} read): the motor or its encoder is wired reversed or not connected."
                    ));
                }
                if dg.abs() < 0.5 * (main / g).abs() {
                    return self.fail(format!(
                        "The {name} magnetic encoder did not follow its motor (motor {dm:+.0}, magnetic {dg:+.0} output counts): the gear slips, or the magnet is loose on its shaft."
                    ));
                }
                // which way the output turned: the gear train's direction, measured
                self.sign[k] = (dm / dg).signum();
                let ratio = (dm / dg).abs();
                let off = (ratio / g - 1.0).abs();
                if off > self.cfg.ratio_tolerance {
                    return self.fail(format!(
                        "The {name} encoders' ratio is {ratio:.2} where the gear is {g:.2} ({:.0} % off): the gear slips or is not the configured one.",
                        off * 100.0
                    ));
                }
                self.ratio[k] = ratio.abs();
                self.measured.push(got);
                self.phase = 5;
                let base = self.step_start_targets[k];
                self.move_motor(now_us, k, base + pre, speed);
            }
            5 => {
                self.phase = 6;
                self.measure();
            }
            6 => {
                let b = self.measured[1];
                let (dm, dg) = (got.motor[k] - b.motor[k], got.magnetic[k] - b.magnetic[k]);
                let lost = (dm / g).abs() - dg.abs();
                self.backlash_deg[k] = (lost.max(0.0)) / cpt * 360.0;
                Arc::make_mut(&mut self.results).push(format!(
                    "{}: both encoders follow, the output turns {} the motor (sign {:+.0}), ratio {:.3} (gear {g:.0}), backlash {:.3}° at the output",
                    Motor::ALL[k].name(),
                    if self.sign[k] > 0.0 { "with" } else { "against" },
                    self.sign[k],
                    self.ratio[k],
                    self.backlash_deg[k]
                ));
                self.angle_offset = got.angle_offset;
                self.phase = 7;
                let base = self.step_start_targets[k];
                self.move_motor(now_us, k, base, speed);
            }
            _ => {
                if k + 1 < 6 {
                    self.item = k + 1;
                    self.doing = format!("Moving the {} motor a little each way.", Motor::ALL[k + 1].name());
                    self.phase = 1;
                    let base = self.step_start_targets[k + 1];
                    let g1 = self.g(k + 1);
                    self.move_motor(
                        now_us,
                        k + 1,
                        base + 0.2 * self.cfg.test_move_counts * g1,
                        60.0 / 360.0 * cpt * g1.abs(),
                    );
                } else {
                    self.pass();
                }
            }
        }
    }

    // ---------- Hall ----------

    fn hall_start(&mut self, axis: usize) {
        self.item = axis;
        self.phase = 0;
        self.sweeps.clear();
        self.hall_axis = Some(axis);
        self.hall_trace = Arc::default();
        self.drive = true;
        let m = LEAD[axis];
        self.step_start_targets = self.targets;
        let w = self.window_counts(axis);
        self.doing = format!(
            "Sweeping the {} across its hall sensor, ±{:.1} mm, twice each way.",
            axis_name(Motor::ALL[m]),
            self.cfg.hall_window_mm
        );
        self.expect = "Keep hands off the unit.".into();
        self.targets[m] = self.step_start_targets[m] - w;
        self.speed_cps[m] = self.sweep_speed(axis) * 4.0;
        self.start_move(None);
    }

    /// The sweep half-width in motor counts.
    fn window_counts(&self, axis: usize) -> f64 {
        let m = LEAD[axis];
        self.cfg.hall_window_mm / self.lead_pitch(axis) * self.counts_per_turn() * self.g(m).abs()
    }

    fn sweep_speed(&self, axis: usize) -> f64 {
        self.cfg.hall_speed_mm_s / self.lead_pitch(axis) * self.counts_per_turn() * self.g(LEAD[axis]).abs()
    }

    fn hall_phase(&mut self, now_us: u64, m: Motion) {
        let axis = self.item;
        let lead = LEAD[axis];
        let w = self.window_counts(axis);
        let start = self.step_start_targets[lead];
        if let Motion::Sweep { samples, .. } = m {
            match fit_peak(&samples, self.cfg.hall_min_amplitude) {
                Ok(p) => self.sweeps.push((p.position, samples)),
                Err(e) => {
                    let name = axis_name(Motor::ALL[lead]);
                    return self.fail(match e {
                        dissector_core::calibration::PeakError::Flat { .. } => format!(
                            "The {name} hall sensor shows no field across ±{:.1} mm ({e}): the sensor is missing or unplugged, or its magnet is off the module.",
                            self.cfg.hall_window_mm
                        ),
                        dissector_core::calibration::PeakError::AtEdge => format!(
                            "The {name} hall peak lies outside the ±{:.1} mm swept: park the module nearer its origin mark and Retry.",
                            self.cfg.hall_window_mm
                        ),
                        _ => format!("The {name} hall signal has no clear peak ({e}): a loose sensor or a magnetic disturbance?"),
                    });
                }
            }
        }
        if self.phase < 4 {
            // sweeps 1..4: forward, backward, forward, backward
            let fwd = self.phase.is_multiple_of(2);
            self.phase += 1;
            self.targets[lead] = if fwd { start + w } else { start - w };
            self.speed_cps[lead] = self.sweep_speed(axis);
            self.motion = Motion::Sweep {
                axis,
                deadline_us: now_us + self.cfg.move_timeout_us,
                samples: Vec::new(),
            };
            return;
        }
        if self.phase == 4 {
            let peaks: Vec<f64> = self.sweeps.iter().map(|s| s.0).collect();
            let origin = peaks.iter().sum::<f64>() / peaks.len() as f64;
            let start_out = self.sign[lead] * start / self.g(lead);
            let scale = self.lead_mm(axis, 1.0);
            let mm = |c: f64| (c - start_out) * scale;
            let peaks_mm: Vec<f64> = peaks.iter().map(|p| mm(*p)).collect();
            let hysteresis = 0.5 * (peaks_mm[0] + peaks_mm[2]) - 0.5 * (peaks_mm[1] + peaks_mm[3]);
            let repeat = (peaks_mm[0] - peaks_mm[2]).abs().max((peaks_mm[1] - peaks_mm[3]).abs());
            let name = axis_name(Motor::ALL[lead]);
            if repeat > self.cfg.hall_repeatability_limit_mm {
                return self.fail(format!(
                    "The {name} hall peaks of one direction differ by {repeat:.3} mm (at most {:.3}): the sensor or the module is loose.",
                    self.cfg.hall_repeatability_limit_mm
                ));
            }
            let amplitude = self
                .sweeps
                .iter()
                .filter_map(|s| fit_peak(&s.1, 0.0).ok())
                .map(|p| p.amplitude)
                .sum::<f64>()
                / 4.0;
            self.zero[lead] = Some(origin);
            Arc::make_mut(&mut self.results).push(format!(
                "{name}: origin {:+.4} mm from where it stood, hysteresis {hysteresis:+.4} mm, repeatability {repeat:.4} mm, bump {amplitude:.0} counts",
                mm(origin)
            ));
            self.hall.push(HallCalibration {
                axis: name.to_owned(),
                peaks_mm,
                hysteresis_mm: hysteresis,
                repeatability_mm: repeat,
                amplitude,
            });
            // park at the origin
            self.phase = 5;
            self.move_motor(now_us, lead, self.sign[lead] * origin * self.g(lead), self.sweep_speed(axis) * 4.0);
            return;
        }
        if axis == 0 {
            self.hall_start(1);
        } else {
            self.pass();
        }
    }

    // ---------- Zero ----------

    fn zero_start(&mut self, segment: usize) {
        self.item = segment;
        self.phase = 0;
        self.aligned = (0.0, 0.0);
        self.status = Status::Operator;
        self.drive = true;
        self.step_start_targets = self.targets;
        self.doing = format!("Holding the {} segment for alignment.", segment_name(segment));
        self.expect = format!(
            "Straighten the {} segment (Bend) and turn its bending plane onto the handle mark (Turn), watching the endoscope view; then Confirm.",
            segment_name(segment)
        );
    }

    fn zero_phase(&mut self, m: Motion) {
        // (a jog that finished needs nothing: the operator goes on)
        if let (1, Motion::Measure { got, .. }) = (self.phase, m) {
            let r = mean(&got);
            let s = self.item;
            for motor in [3 * s, 3 * s + 1] {
                self.zero[motor] = Some(r.magnetic[motor]);
            }
            Arc::make_mut(&mut self.results).push(format!(
                "{} segment: zero taken after turning {:+.2}° and bending {:+.3} mm",
                capitalise(segment_name(s)),
                self.aligned.0,
                self.aligned.1
            ));
            if s == 0 {
                self.zero_start(1);
            } else {
                self.pass();
            }
        }
    }

    // ---------- Verify ----------

    fn poses() -> [(&'static str, Joints); 3] {
        [
            (
                "proximal bent, turned, advanced",
                Joints {
                    q_p_mm: 3.0,
                    d_p_mm: 1.2,
                    phi_p_rad: 0.6,
                    ..Joints::default()
                },
            ),
            (
                "distal out, bent, turned",
                Joints {
                    q_p_mm: 3.0,
                    q_d_mm: 4.0,
                    d_d_mm: 1.0,
                    phi_d_rad: -0.7,
                    ..Joints::default()
                },
            ),
            ("straight, at the origins", Joints::default()),
        ]
    }

    /// When done: the zeros found, for the power-up the wizard ran in (its
    /// boot identifier, when the unit answered).
    #[must_use]
    pub fn found_reference(&self) -> Option<Reference> {
        (self.status == Status::Done).then(|| Reference {
            boot_id: self.boot_id,
            ..self.reference()
        })
    }

    /// This power-up's zero offsets, as found so far.
    fn reference(&self) -> Reference {
        Reference {
            boot_id: 0,
            zero_offset_counts: std::array::from_fn(|i| self.g(i) * self.zero[i].unwrap_or(0.0)),
        }
    }

    fn calibrated_robot(&self) -> Robot {
        self.file().apply(&self.robot, &self.reference())
    }

    /// Verification's first check, before anything moves: the rotation
    /// zeros against the magnets' keyed angles, the ratios against the
    /// design's.
    fn verify_start(&mut self) {
        if let Err(e) = self.file().check_plausible("the new calibration", &self.robot) {
            self.fail(format!("{e}. Retry aligns the segments again."));
            self.retry_from = Some(StepId::Zero);
            return;
        }
        Arc::make_mut(&mut self.results).push("Rotation zeros within their magnets' keyed angles; gear ratios as designed".into());
        self.verify_pose(0);
    }

    fn verify_pose(&mut self, k: usize) {
        self.item = k;
        self.phase = 0;
        self.drive = true;
        self.status = Status::Running;
        let (name, j) = Self::poses()[k];
        self.doing = format!("Verification: moving to \"{name}\" through the new calibration.");
        self.expect = "Keep hands off the unit.".into();
        let r = self.calibrated_robot();
        let t = r.motor_target_counts(&r.in_force(&j));
        let cpt = self.counts_per_turn();
        for (i, &to) in t.iter().enumerate() {
            let d = (to as f64 - self.targets[i]).abs();
            self.targets[i] = to as f64;
            // every motor arrives in about 1.5 s, at least 10 deg/s at the output
            self.speed_cps[i] = (d / 1.5).max(10.0 / 360.0 * cpt * self.g(i).abs());
        }
        self.start_move(None);
    }

    /// Half the span of the sweep that finds a hall origin again, mm.
    const REFIND_MM: f64 = 0.4;
    /// The origin found again within this of the calibrated one, mm.
    const REFIND_TOLERANCE_MM: f64 = 0.005;

    /// Verification's last check, back at the zero: lead `axis` swept
    /// across its hall sensor again, from one side.
    fn refind_start(&mut self, now_us: u64, axis: usize) {
        self.item = Self::poses().len() + axis;
        self.phase = 0;
        let lead = LEAD[axis];
        let w = Self::REFIND_MM / self.lead_pitch(axis) * self.counts_per_turn() * self.g(lead).abs();
        let origin = self.targets[lead];
        self.doing = format!("Verification: finding the {} origin again.", axis_name(Motor::ALL[lead]));
        self.move_motor(now_us, lead, origin - w, self.sweep_speed(axis) * 4.0);
    }

    fn refind_phase(&mut self, now_us: u64, axis: usize, m: Motion) {
        let lead = LEAD[axis];
        let w = Self::REFIND_MM / self.lead_pitch(axis) * self.counts_per_turn() * self.g(lead).abs();
        if self.phase == 0 {
            self.phase = 1;
            self.targets[lead] += 2.0 * w;
            self.speed_cps[lead] = self.sweep_speed(axis);
            self.motion = Motion::Sweep {
                axis,
                deadline_us: now_us + self.cfg.move_timeout_us,
                samples: Vec::new(),
            };
            return;
        }
        if self.phase == 1 {
            let Motion::Sweep { samples, .. } = m else { return };
            let name = axis_name(Motor::ALL[lead]);
            let peak = match fit_peak(&samples, self.cfg.hall_min_amplitude) {
                Ok(p) => p.position,
                Err(e) => {
                    return self.fail(format!(
                        "The {name} hall origin was not found again ({e}): the sensor or the module has moved."
                    ));
                }
            };
            let calibrated = self.zero[lead].unwrap_or(0.0);
            let off_mm = self.lead_mm(axis, peak - calibrated);
            // one sweep, one direction: half the hysteresis measured
            let hysteresis = self.hall.get(axis).map_or(0.0, |h| h.hysteresis_mm.abs() / 2.0);
            Arc::make_mut(&mut self.results).push(format!("{name}: origin found again {off_mm:+.4} mm from the calibrated one"));
            if off_mm.abs() > Self::REFIND_TOLERANCE_MM + hysteresis {
                return self.fail(format!(
                    "The {name} hall origin was found again {off_mm:+.4} mm from the calibrated one (at most {:.3} mm): the sensor or the module is loose.",
                    Self::REFIND_TOLERANCE_MM + hysteresis
                ));
            }
            self.phase = 2;
            self.move_motor(now_us, lead, self.targets[lead] - w, self.sweep_speed(axis) * 4.0);
            return;
        }
        if axis == 0 {
            self.refind_start(now_us, 1);
        } else {
            self.pass();
        }
    }

    fn verify_phase(&mut self, now_us: u64, m: Motion) {
        let poses = Self::poses().len();
        if self.item >= poses {
            return self.refind_phase(now_us, self.item - poses, m);
        }
        if self.phase == 0 {
            self.phase = 1;
            self.measure();
            return;
        }
        let Motion::Measure { got, .. } = m else { return };
        let r = mean(&got);
        let cal = self.calibrated_robot();
        let counts: [i64; 6] = std::array::from_fn(|i| r.magnetic[i].round() as i64);
        let measured = cal.measured_joints(&counts);
        let (name, j) = Self::poses()[self.item];
        let commanded = cal.in_force(&j);
        let d = commanded.to_vector() - measured.to_vector();
        let mm = [0, 1, 3, 4].iter().map(|&i| d[i].abs()).fold(0.0, f64::max);
        let deg = [2, 5].iter().map(|&i| d[i].abs().to_degrees()).fold(0.0, f64::max);
        // each magnet's absolute angle against where its motor's encoder
        // says the output is (through the measured sign, ratio and zero)
        let file = self.file();
        let mut worst = 0.0f64;
        for i in 0..6 {
            let z = self.g(i) * self.zero[i].unwrap_or(0.0);
            let by_motor = (self.sign[i] * r.motor[i] - z) / self.g(i);
            let predicted = file.motors[i].zero_angle_counts + by_motor;
            let off_deg = angle_between(r.angle[i], predicted) / MAGNET_CPT * 360.0;
            let allowed = self.backlash_deg[i] + 0.2;
            worst = worst.max(off_deg.abs());
            if off_deg.abs() > allowed {
                return self.fail(format!(
                    "Pose \"{name}\": the {} magnet reads {off_deg:+.2}° from where its motor's encoder puts the output (at most {allowed:.2}°): the gear slips or the magnet is loose.",
                    Motor::ALL[i].name()
                ));
            }
        }
        Arc::make_mut(&mut self.results).push(format!(
            "Pose \"{name}\": encoders within {mm:.4} mm and {deg:.3}° of the command; magnets within {worst:.3}° of their motors"
        ));
        self.verification.push(VerificationPose {
            name: name.to_owned(),
            commanded,
            measured,
        });
        if mm > self.cfg.verify_tolerance_mm || deg > self.cfg.verify_tolerance_deg {
            return self.fail(format!(
                "Pose \"{name}\": the encoders read {mm:.3} mm and {deg:.2}° from the command (at most {} mm, {}°): the calibration does not hold; Retry from the encoders.",
                self.cfg.verify_tolerance_mm, self.cfg.verify_tolerance_deg
            ));
        }
        if self.item + 1 < poses {
            self.verify_pose(self.item + 1);
        } else {
            self.refind_start(now_us, 0);
        }
    }

    /// The calibration found so far (zeros not yet found read 0), sealed.
    fn file(&self) -> CalibrationFile {
        let (serial, fw, proto) = self.unit.clone().unwrap_or_default();
        let drives = self.robot.drives();
        CalibrationFile {
            version: FILE_VERSION,
            unit_serial: serial,
            firmware: fw,
            protocol_version: proto,
            created_utc: self.created_utc.clone(),
            simulated: self.simulated_unit,
            motors: (0..6)
                .map(|i| MotorCalibration {
                    motor: Motor::ALL[i].name().to_owned(),
                    sign: if self.sign[i] < 0.0 { -1 } else { 1 },
                    zero_angle_counts: self.zero[i].map_or(0.0, |z| (z + self.angle_offset[i]).rem_euclid(MAGNET_CPT)),
                    zero_from: if LEAD.contains(&i) { "hall" } else { "operator" }.to_owned(),
                    magnet_magnitude: self.magnitude[i],
                    gear_ratio_measured: if self.ratio[i] > 0.0 {
                        self.ratio[i]
                    } else {
                        drives[i].gear_ratio.abs()
                    },
                    backlash_deg: self.backlash_deg[i],
                    check: String::new(),
                })
                .collect(),
            hall: self.hall.clone(),
            verification: self.verification.clone(),
            checksum: String::new(),
        }
        .sealed()
    }
}

fn segment_name(s: usize) -> &'static str {
    if s == 0 { "proximal" } else { "distal" }
}

fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    c.next().map(|f| f.to_uppercase().chain(c).collect()).unwrap_or_default()
}

/// How a person at the handle misjudges the zero step's alignment: the
/// bending plane turned off the handle mark, and a bend left in a segment
/// they call straight, each per segment (proximal, distal), degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorEye {
    pub turn_deg: [f64; 2],
    pub bend_deg: [f64; 2],
}

impl OperatorEye {
    /// The spread of a person's turn onto the handle mark, one standard
    /// deviation: a line on the tube's handle against a printed mark, read
    /// by eye from about 30 cm, is off by about a degree.
    pub const TURN_SD_DEG: f64 = 1.0;
    /// The spread of the bend a person calls straight, looking along the
    /// segment in the endoscope view: about half a degree.
    pub const BEND_SD_DEG: f64 = 0.5;

    /// An operator who sees the mark and the straight tube exactly.
    pub const EXACT: Self = Self {
        turn_deg: [0.0; 2],
        bend_deg: [0.0; 2],
    };

    /// A person's misjudgement, drawn from `seed`: each value normal with
    /// the stated spread, at most three spreads (a person who misjudges more
    /// is not aligning at all).
    #[must_use]
    pub fn seeded(seed: u64) -> Self {
        let mut rng = fastrand::Rng::with_seed(seed ^ 0x0e7e_0000);
        let mut normal = |sd: f64| {
            // Box-Muller; u1 in (0, 1]
            let (u1, u2) = (1.0 - rng.f64(), rng.f64());
            let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            z.clamp(-3.0, 3.0) * sd
        };
        let turn_deg = [normal(Self::TURN_SD_DEG), normal(Self::TURN_SD_DEG)];
        let bend_deg = [normal(Self::BEND_SD_DEG), normal(Self::BEND_SD_DEG)];
        Self { turn_deg, bend_deg }
    }

    /// The mark misjudged by `turn_deg`, the segments seen straight.
    #[must_use]
    pub fn turned(turn_deg: [f64; 2]) -> Self {
        Self {
            turn_deg,
            bend_deg: [0.0; 2],
        }
    }
}

/// The operator of a simulated unit, for headless runs and tests: in the
/// zero step it looks at the tube (the simulator's true gear outputs),
/// bends it until it looks straight and turns it until it looks on the
/// mark, each to within its eye's misjudgement `eye`, then confirms.
/// Returns the next action, or `None` while a jog is still moving.
#[must_use]
pub fn simulated_operator(w: &Wizard, unit: &crate::sim::SimUnit, eye: &OperatorEye) -> Option<Action> {
    if *w.status() != Status::Operator || !w.settled() {
        return None;
    }
    let s = w.item;
    let (spline, thread) = (3 * s, 3 * s + 1);
    let truth = unit.truth();
    let cpt = w.counts_per_turn();
    // the output's place from its zero, as the eye sees the tube
    let out = |m: usize| truth.direction[m] * (unit.output_position_counts(m) - truth.zero_counts[m]) / w.g(m);
    let turn_deg = out(spline) / cpt * 360.0;
    let bend_mm = (out(thread) - out(spline)) / cpt * w.thread_pitch(s);
    let segment = if s == 0 { &w.robot.proximal } else { &w.robot.distal };
    let seen_straight_mm = segment.pull_from_theta(eye.bend_deg[s].to_radians());
    if (bend_mm - seen_straight_mm).abs() > 0.0005 {
        return Some(Action::Bend(seen_straight_mm - bend_mm));
    }
    let aim = eye.turn_deg[s];
    if (turn_deg - aim).abs() > 0.01 {
        return Some(Action::Turn(aim - turn_deg));
    }
    Some(Action::Confirm)
}

/// Whether a commanded move has settled: every motor within `tol` counts of
/// its target for 30 ms (`settled_since` keeps when they all arrived), or,
/// past `deadline_us` without arriving, the sentence naming the motor
/// furthest off. Shared by the wizard's and homing's moves.
pub(crate) fn settled(
    now_us: u64,
    motor: &[f64; 6],
    targets: &[f64; 6],
    tol: f64,
    deadline_us: u64,
    settled_since: &mut Option<u64>,
) -> Result<bool, String> {
    let off = |i: usize| (motor[i] - targets[i]).abs();
    if (0..6).all(|i| off(i) <= tol) {
        let since = *settled_since.get_or_insert(now_us);
        return Ok(now_us.saturating_sub(since) >= 30_000);
    }
    *settled_since = None;
    if now_us > deadline_us {
        let worst = (0..6).max_by(|&a, &b| off(a).total_cmp(&off(b))).unwrap_or(0);
        return Err(format!(
            "The {} motor did not reach its target ({:.0} counts short): blocked or not powered?",
            Motor::ALL[worst].name(),
            off(worst)
        ));
    }
    Ok(false)
}

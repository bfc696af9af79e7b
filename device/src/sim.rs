//! The simulated actuation unit: what the firmware does, on a simulated
//! clock, with seeded randomness, speaking the real protocol bytes.
//!
//! - six motors with first-order velocity dynamics, velocity and current
//!   limits, and gear backlash between motor and output;
//! - per motor a built-in encoder on the motor shaft (incremental, zero at
//!   power-up) and an AS5048B magnetic encoder on the gear output it drives
//!   (quantised, noisy, with field magnitude and diagnostics): its raw
//!   14-bit angle is absolute within an output turn, its count is tracked
//!   across turns from zero at power-up;
//! - a DRV5055 hall sensor on each translation (lead) axis, with a field
//!   bump whose peak is the axis' origin;
//! - what makes one unit itself, the same at every power-up: its serial,
//!   the raw angle of each magnet at the joint's zero, the direction of each
//!   gear train ([`HiddenTruth`]); and what each power-up changes: the pose
//!   it wakes in (counts at zero there), its boot identifier, its reference
//!   lost ([`SimUnit::power_cycle`]);
//! - the unit's session rules (protocol version 2): a Hello with a fresh
//!   nonce opens a session, commands are taken only in the current session
//!   and in sequence, a Hello nonce is never taken twice, and while a
//!   session is live no other peer may open one;
//! - the unit's own watchdog: drives off 100 ms after the last valid command;
//! - unit-side faults to inject: motor stall, encoder loss, hall missing,
//!   slipping gear (encoder/motor disagreement), weak magnet, a reversed gear
//!   train, a hall sensor moved off its calibrated place.
//!
//! Time never comes from a clock here: [`SimUnit::advance`] moves it.

use crate::protocol::{
    self, Command, Frame, MotorTarget, MotorTelemetry, Report, StreamDecoder, Telemetry, UnitState, diag, fault, flags, home, nack, reason,
};
use dissector_core::{Joints, Robot};
use std::collections::VecDeque;

/// Magnetic-encoder counts per turn (AS5048B).
pub const MAGNETIC_CPT: f64 = 16384.0;
/// Motors whose output is a translation (lead screws): proximal, distal.
pub const LEAD_MOTORS: [usize; 2] = [2, 5];
/// The peer of a serial line (there is only one).
pub const SERIAL_PEER: u64 = 0;
/// A session with a valid command this recently is live: no other peer may
/// open one.
pub const SESSION_HOLD_US: u64 = 1_000_000;
/// Hello nonces remembered (and refused if seen again) since power-up.
pub const NONCES_KEPT: usize = 256;
/// A hall input at a rail (0 or 4095) this long with drives on is a missing
/// sensor.
pub const HALL_RAIL_US: u64 = 100_000;

/// Where a unit wakes up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PowerOn {
    /// At the joints' zero (a unit parked there before it was switched off).
    AtZero,
    /// Within a few motor turns of the zero (parked by hand, roughly).
    NearZero,
    /// Anywhere within the joint ranges (moved while switched off).
    Random,
    /// Where it was when switched off (a power cycle without moving it).
    AsLeft,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub serial: String,
    pub firmware: [u8; 3],
    /// Telemetry period (2000 µs: 500 Hz).
    pub telemetry_period_us: u64,
    /// Physics step.
    pub physics_period_us: u64,
    pub watchdog_us: u64,
    /// Velocity time constant of each motor.
    pub motor_time_constant_s: f64,
    /// Position gain: commanded velocity per count of error, 1/s.
    pub position_gain: f64,
    /// Motor velocity limit, counts/s.
    pub max_velocity_cps: f64,
    pub current_limit_ma: f64,
    /// Backlash between motor and output, motor counts (16384 a turn).
    pub backlash_counts: f64,
    /// Motor turns per output turn, per motor (the robot description's).
    pub gear_ratio: [f64; 6],
    /// Built-in encoder counts per motor turn.
    pub motor_cpt: f64,
    /// Standard deviation of the magnetic-encoder noise, counts.
    pub magnetic_noise_counts: f64,
    /// Hall bump: height (ADC counts) and half-width (lead-motor counts).
    pub hall_amplitude: f64,
    pub hall_width_counts: f64,
    pub hall_noise: f64,
    /// The HelloReply says "simulated" (false: the unit poses as hardware,
    /// to try what the console does with a simulated calibration on it).
    pub reports_simulated: bool,
    /// [`PowerOn::NearZero`]: motors within +- this many counts of the
    /// joints' zero.
    pub hidden_offset_range_counts: f64,
    /// The raw angle of each spline magnet at its joint's zero is keyed by
    /// design at [`dissector_core::calibration::NOMINAL_SPLINE_ZERO_ANGLE`],
    /// within +- this many counts (assembly scatter).
    pub magnet_key_scatter_counts: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            serial: "SIM-0001".into(),
            firmware: [0, 2, 0],
            telemetry_period_us: 2000,
            physics_period_us: 250,
            watchdog_us: 100_000,
            motor_time_constant_s: 0.005,
            position_gain: 60.0,
            max_velocity_cps: 16384.0 * 150.0, // 150 turns/s (9000 rpm)
            current_limit_ma: 400.0,
            backlash_counts: 40.0,
            gear_ratio: [16.0, 16.0, 4.0, 16.0, 16.0, 4.0],
            motor_cpt: 2048.0,
            magnetic_noise_counts: 0.7,
            hall_amplitude: 900.0,
            hall_width_counts: 16384.0,
            hall_noise: 1.5,
            reports_simulated: true,
            hidden_offset_range_counts: 16384.0 * 3.0,
            magnet_key_scatter_counts: 16384.0 / 360.0,
        }
    }
}

/// What the console cannot see and calibration and homing must find.
#[derive(Debug, Clone, PartialEq)]
pub struct HiddenTruth {
    /// Motor position (motor counts from this power-up, 16384 a turn) at
    /// which the joint is at its zero.
    pub zero_counts: [f64; 6],
    /// Output position (lead-motor counts from this power-up, behind the
    /// backlash) of each hall peak: the translation origin, so the lead
    /// motors' zeros (unless a hall sensor was moved: [`UnitFault::HallMoved`]).
    pub hall_origin_counts: [f64; 2],
    /// The raw angle (AS5048B counts, 0 … 16384) each magnet reads when its
    /// output is at the joint's zero: the unit's own, at every power-up.
    pub magnet_zero_angle: [f64; 6],
    /// Direction of each gear train: +1 when the output turns with its
    /// motor, -1 when against it.
    pub direction: [f64; 6],
    /// The joints the unit woke up at.
    pub power_on_joints: Joints,
}

/// Unit-side faults the simulator can inject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UnitFault {
    /// The motor is blocked: it does not move, its current saturates.
    Stall(usize),
    /// The magnetic encoder stops answering (CORDIC overflow, no field).
    EncoderLoss(usize),
    /// The hall sensor of a lead axis is unplugged (its input reads 0).
    HallMissing(usize),
    /// The gear slips: the magnetic encoder follows only part of the motion.
    Slip(usize),
    /// The gear slips as [`UnitFault::Slip`], but the unit does not notice
    /// (a firmware without the check): only the console's cross-check can.
    SilentSlip(usize),
    /// The magnet is too weak (low magnitude, COMP high).
    WeakMagnet(usize),
    /// The gear train turns its output against the motor (a reversed
    /// motor direction): calibration must find it.
    ReversedEncoder(usize),
    /// The hall sensor of a lead axis sits this many mm off where it was
    /// when the unit was calibrated.
    HallMoved(usize, f64),
}

#[derive(Debug, Clone, Default)]
struct SimMotor {
    /// Motor shaft position, magnetic counts from power-up.
    pos: f64,
    vel: f64,
    /// Output position behind the backlash, motor counts from power-up.
    out: f64,
    target: f64,
    vel_limit: f64,
    current_ma: f64,
    /// Accumulated slip of the magnetic encoder against the motor.
    slip: f64,
    /// Last magnetic reading (frozen on encoder loss).
    mag_counts: i32,
    stalled_for_us: u64,
    stall: bool,
    encoder_loss: bool,
    slipping: bool,
    silent_slip: bool,
    weak_magnet: bool,
}

/// One homing sweep in progress: (magnetic count of the lead, hall) pairs.
#[derive(Debug, Clone)]
struct Homing {
    axis: usize,
    samples: Vec<(f64, f64)>,
}

/// The session the unit serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Session {
    id: u32,
    nonce: u64,
    peer: u64,
    last_seq: Option<u16>,
    last_valid_us: u64,
}

/// Samples a Home sweep keeps: past this every other one is dropped (the
/// sweep's resolution halves, its span is kept).
const HOME_SAMPLES_MAX: usize = 60_000;

/// The simulated unit.
#[derive(Debug)]
pub struct SimUnit {
    cfg: SimConfig,
    rng: fastrand::Rng,
    now_us: u64,
    next_physics_us: u64,
    next_telemetry_us: u64,
    state: UnitState,
    fault_bits: u32,
    reason: u16,
    boot_id: u32,
    referenced: bool,
    session: Option<Session>,
    seen_nonces: VecDeque<u64>,
    tx_seq: u16,
    motors: [SimMotor; 6],
    /// Output position of each motor at power-up, output counts from the
    /// joint's zero (the physical pose the unit woke in).
    abs0: [f64; 6],
    hall_missing: [bool; 2],
    hall_moved_mm: [f64; 2],
    hall_rail_us: [u64; 2],
    homing: Option<Homing>,
    truth: HiddenTruth,
    decoder: StreamDecoder,
    out: Vec<u8>,
    /// Frames dropped as invalid (bad CRC, COBS, …).
    pub rejected_frames: u64,
    /// Valid frames of no current session, of another session or peer, or
    /// out of sequence: dropped.
    pub foreign_frames: u64,
    /// Hellos whose nonce was taken before (replayed): refused.
    pub replayed_hellos: u64,
    /// Hellos from another peer while a session was live: refused.
    pub refused_hellos: u64,
}

/// A deterministic 64-bit mix (splitmix64), for seeds made of strings.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn identity_seed(serial: &str) -> u64 {
    serial.bytes().fold(0x5157_0001, |h, b| mix(h ^ u64::from(b)))
}

impl SimUnit {
    /// A unit to calibrate: its identity (magnet angles, gear directions)
    /// follows its serial, and it wakes near the joints' zero, its offsets
    /// and noise drawn from `seed`.
    #[must_use]
    pub fn new(cfg: SimConfig, seed: u64) -> Self {
        Self::build(cfg, seed, PowerOn::NearZero, false)
    }

    /// A unit with hidden offsets from `seed` and the serial `SIM-<seed>`
    /// (four digits): one of a numbered batch, each needing calibration.
    #[must_use]
    pub fn numbered(seed: u64) -> Self {
        Self::new(
            SimConfig {
                serial: format!("SIM-{:04}", seed % 10_000),
                ..SimConfig::default()
            },
            seed,
        )
    }

    /// The unit demo mode ships a calibration for: its magnets read 0 at
    /// the joints' zero, its gears turn with their motors, and it wakes at
    /// the zero.
    #[must_use]
    pub fn calibrated(cfg: SimConfig, seed: u64) -> Self {
        Self::build(cfg, seed, PowerOn::AtZero, true)
    }

    /// A unit of identity `serial` (as [`SimUnit::new`]) waking as `power_on` says.
    #[must_use]
    pub fn powered_on(cfg: SimConfig, seed: u64, power_on: PowerOn) -> Self {
        Self::build(cfg, seed, power_on, false)
    }

    fn build(cfg: SimConfig, seed: u64, power_on: PowerOn, ideal: bool) -> Self {
        let mut id = fastrand::Rng::with_seed(identity_seed(&cfg.serial));
        let nominal = f64::from(dissector_core::calibration::NOMINAL_SPLINE_ZERO_ANGLE);
        let scatter = cfg.magnet_key_scatter_counts;
        let magnet_zero_angle: [f64; 6] = std::array::from_fn(|m| {
            let r = id.f64();
            if ideal {
                0.0
            } else if m == 0 || m == 3 {
                (nominal + (2.0 * r - 1.0) * scatter).rem_euclid(MAGNETIC_CPT)
            } else {
                (r * MAGNETIC_CPT).floor()
            }
        });
        let mut unit = Self {
            next_physics_us: 0,
            next_telemetry_us: 0,
            rng: fastrand::Rng::with_seed(seed ^ 0x5157_0000),
            now_us: 0,
            state: UnitState::Idle,
            fault_bits: 0,
            reason: reason::NONE,
            boot_id: 0,
            referenced: false,
            session: None,
            seen_nonces: VecDeque::new(),
            tx_seq: 0,
            motors: Default::default(),
            abs0: [0.0; 6],
            hall_missing: [false; 2],
            hall_moved_mm: [0.0; 2],
            hall_rail_us: [0; 2],
            homing: None,
            truth: HiddenTruth {
                zero_counts: [0.0; 6],
                hall_origin_counts: [0.0; 2],
                magnet_zero_angle,
                direction: [1.0; 6],
                power_on_joints: Joints::default(),
            },
            decoder: StreamDecoder::new(),
            out: Vec::new(),
            rejected_frames: 0,
            foreign_frames: 0,
            replayed_hellos: 0,
            refused_hellos: 0,
            cfg,
        };
        unit.power_cycle(power_on, seed);
        unit
    }

    /// Switches the unit off and on again: it wakes as `power_on` says, its
    /// counts at zero there, with a new boot identifier (from `seed`), no
    /// session, drives off, its reference lost. What makes it this unit
    /// (magnets, gears) and its injected faults stay.
    pub fn power_cycle(&mut self, power_on: PowerOn, seed: u64) {
        let mut rng = fastrand::Rng::with_seed(mix(seed ^ 0xB007));
        let robot = Robot::default();
        let k = MAGNETIC_CPT / std::f64::consts::TAU;
        let joint_outputs = |j: &Joints| -> [f64; 6] { robot.gear_outputs(&robot.in_force(j)).map(|o| o * k) };
        let physical_now: [f64; 6] = std::array::from_fn(|m| self.abs0[m] + self.physical_moved(m));
        let abs0: [f64; 6] = match power_on {
            PowerOn::AtZero => [0.0; 6],
            PowerOn::NearZero => {
                let r = self.cfg.hidden_offset_range_counts;
                std::array::from_fn(|m| -(rng.f64() * 2.0 - 1.0) * r / self.cfg.gear_ratio[m] * self.truth.direction[m])
            }
            PowerOn::Random => {
                let ranges = robot.joints.as_array();
                let v: [f64; 6] = std::array::from_fn(|i| ranges[i].min + rng.f64() * (ranges[i].max - ranges[i].min));
                joint_outputs(&Joints::from_vector(&nalgebra::Vector6::from_row_slice(&v)))
            }
            PowerOn::AsLeft => physical_now,
        };
        self.abs0 = abs0;
        let out_rad: [f64; 6] = std::array::from_fn(|m| abs0[m] / k);
        self.truth.power_on_joints = robot.joints_from_gear_outputs(&out_rad);
        for (m, motor) in self.motors.iter_mut().enumerate() {
            *motor = SimMotor {
                vel_limit: self.cfg.max_velocity_cps,
                stall: motor.stall,
                encoder_loss: motor.encoder_loss,
                slipping: motor.slipping,
                silent_slip: motor.silent_slip,
                weak_magnet: motor.weak_magnet,
                ..SimMotor::default()
            };
            self.truth.zero_counts[m] = -self.truth.direction[m] * self.cfg.gear_ratio[m] * abs0[m];
        }
        self.place_hall_origins();
        self.state = UnitState::Idle;
        self.fault_bits = 0;
        self.reason = reason::NONE;
        self.referenced = false;
        self.session = None;
        self.seen_nonces.clear();
        self.homing = None;
        self.hall_rail_us = [0; 2];
        self.decoder = StreamDecoder::new();
        self.out.clear();
        self.boot_id = rng.u32(1..);
        self.next_physics_us = self.now_us;
        self.next_telemetry_us = self.now_us;
    }

    fn place_hall_origins(&mut self) {
        let t = Robot::default().transmission;
        for (a, &lead) in LEAD_MOTORS.iter().enumerate() {
            let pitch = if a == 0 { t.proximal.lead_pitch_mm } else { t.distal.lead_pitch_mm };
            let moved = self.hall_moved_mm[a] / pitch * MAGNETIC_CPT * self.cfg.gear_ratio[lead];
            self.truth.hall_origin_counts[a] = self.truth.zero_counts[lead] + self.truth.direction[lead] * moved;
        }
    }

    /// How far motor `m`'s output has physically moved since power-up,
    /// output counts.
    fn physical_moved(&self, m: usize) -> f64 {
        self.truth.direction[m] * self.motors[m].out / self.cfg.gear_ratio[m]
    }

    #[must_use]
    pub fn truth(&self) -> &HiddenTruth {
        &self.truth
    }
    #[must_use]
    pub fn now_us(&self) -> u64 {
        self.now_us
    }
    #[must_use]
    pub fn state(&self) -> UnitState {
        self.state
    }
    #[must_use]
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }
    #[must_use]
    pub fn boot_id(&self) -> u32 {
        self.boot_id
    }
    /// Sets this power-up's boot identifier (a unit run as a process draws
    /// it from the system's entropy, as hardware would: never twice the
    /// same, whatever its seed). 0 is not a boot identifier: ignored.
    pub fn set_boot_id(&mut self, id: u32) {
        if id != 0 {
            self.boot_id = id;
        }
    }
    #[must_use]
    pub fn referenced(&self) -> bool {
        self.referenced
    }
    /// The peer of the current session, if any (where replies and telemetry go).
    #[must_use]
    pub fn session_peer(&self) -> Option<u64> {
        self.session.map(|s| s.peer)
    }
    /// True motor position (counts from power-up), for tests.
    #[must_use]
    pub fn motor_position_counts(&self, motor: usize) -> f64 {
        self.motors[motor].pos
    }
    /// True gear-output position (motor counts from power-up, behind the
    /// backlash): where the tube really is, what an operator watching it
    /// sees.
    #[must_use]
    pub fn output_position_counts(&self, motor: usize) -> f64 {
        self.motors[motor].out
    }
    /// True motor velocity, for tests.
    #[must_use]
    pub fn motor_velocity_cps(&self, motor: usize) -> f64 {
        self.motors[motor].vel
    }
    /// The calibration a perfect wizard would write for this unit (its
    /// magnets' true angles at the joints' zeros, its gears' true
    /// directions), sealed: for tests about what comes after calibration.
    #[must_use]
    pub fn true_calibration(&self, robot: &Robot) -> dissector_core::calibration::CalibrationFile {
        let [a, b, f] = self.cfg.firmware;
        let firmware = format!("{a}.{b}.{f}");
        let mut c = dissector_core::calibration::CalibrationFile::identity(robot, &self.cfg.serial, &firmware, protocol::PROTOCOL_VERSION);
        c.created_utc = "2026-12-16T00:00:00Z".into();
        c.simulated = true;
        for (m, mc) in c.motors.iter_mut().enumerate() {
            mc.zero_angle_counts = self.truth.magnet_zero_angle[m];
            mc.sign = self.truth.direction[m] as i32;
            mc.zero_from = if m == 2 || m == 5 { "hall" } else { "operator" }.into();
        }
        for h in &mut c.hall {
            h.amplitude = self.cfg.hall_amplitude;
        }
        c.sealed()
    }

    /// The joints the tube is really at (from the true gear outputs): what
    /// homing must find.
    #[must_use]
    pub fn true_joints(&self) -> Joints {
        let k = std::f64::consts::TAU / MAGNETIC_CPT;
        let out: [f64; 6] = std::array::from_fn(|m| (self.abs0[m] + self.physical_moved(m)) * k);
        Robot::default().joints_from_gear_outputs(&out)
    }

    pub fn inject(&mut self, f: UnitFault) {
        match f {
            UnitFault::Stall(m) => self.motors[m % 6].stall = true,
            UnitFault::EncoderLoss(m) => self.motors[m % 6].encoder_loss = true,
            UnitFault::HallMissing(a) => self.hall_missing[a % 2] = true,
            UnitFault::Slip(m) => self.motors[m % 6].slipping = true,
            UnitFault::SilentSlip(m) => self.motors[m % 6].silent_slip = true,
            UnitFault::WeakMagnet(m) => self.motors[m % 6].weak_magnet = true,
            UnitFault::ReversedEncoder(m) => {
                // a different gear train: the zero moves with it
                let m = m % 6;
                self.truth.direction[m] = -self.truth.direction[m];
                self.truth.zero_counts[m] = -self.truth.zero_counts[m];
                self.place_hall_origins();
            }
            UnitFault::HallMoved(a, mm) => {
                self.hall_moved_mm[a % 2] = mm;
                self.place_hall_origins();
            }
        }
    }

    /// Bytes from the console on a serial line (a stream: frames end at
    /// 0x00), handled at the current time. Garbage is counted and dropped;
    /// it never stops the unit.
    pub fn receive(&mut self, bytes: &[u8]) {
        let mut frames = Vec::new();
        self.decoder.push(bytes, |f| frames.push(f.and_then(protocol::decode_command)));
        for f in frames {
            match f {
                Ok(frame) => self.handle(SERIAL_PEER, frame),
                Err(_) => self.rejected_frames += 1,
            }
        }
    }

    /// One UDP datagram from `peer` (a number the port gives each sender):
    /// exactly one frame, or it is dropped.
    pub fn receive_datagram(&mut self, peer: u64, datagram: &[u8]) {
        match protocol::datagram_frame(datagram).and_then(protocol::decode_command) {
            Ok(frame) => self.handle(peer, frame),
            Err(_) => self.rejected_frames += 1,
        }
    }

    /// Bytes for the console produced so far (replies and telemetry).
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    fn send(&mut self, r: &Report) {
        let Some(session) = self.session else { return };
        let bytes = protocol::encode_report(self.tx_seq, session.id, r);
        self.tx_seq = self.tx_seq.wrapping_add(1);
        self.out.extend_from_slice(&bytes);
    }

    fn drives_on(&self) -> bool {
        matches!(self.state, UnitState::Enabled | UnitState::Homing)
    }

    fn latch(&mut self, bit: u32, why: u16) {
        // an e-stop stays an e-stop: a fault found meanwhile only adds its bit
        self.state = if bit == fault::ESTOP || self.state == UnitState::EStopped {
            UnitState::EStopped
        } else {
            UnitState::Faulted
        };
        self.fault_bits |= bit;
        if self.reason == reason::NONE {
            self.reason = why;
        }
        if bit & (fault::ENCODER_LOSS | fault::ENCODER_MISMATCH) != 0 {
            // counts lost: what homing referenced is gone
            self.referenced = false;
        }
        self.end_homing(home::ABORTED);
    }

    fn hold_here(&mut self) {
        for m in &mut self.motors {
            m.target = m.pos;
            m.vel_limit = self.cfg.max_velocity_cps;
        }
    }

    /// Why a motion command is refused now, if it is.
    fn refusal(&self) -> Option<u16> {
        match self.state {
            UnitState::Enabled => None,
            UnitState::Idle => Some(nack::NOT_ENABLED),
            UnitState::Homing => Some(nack::HOMING),
            UnitState::EStopped => Some(nack::ESTOPPED),
            UnitState::Faulted => Some(nack::FAULTED),
        }
    }

    fn hello(&mut self, peer: u64, nonce: u64) {
        if let Some(s) = self.session
            && s.nonce == nonce
            && s.peer == peer
        {
            // the same Hello again (resent before the reply arrived): the same answer
            self.hello_reply(nonce);
            return;
        }
        if self.seen_nonces.contains(&nonce) {
            self.replayed_hellos += 1;
            return;
        }
        if let Some(s) = self.session
            && s.peer != peer
            && self.now_us.saturating_sub(s.last_valid_us) < SESSION_HOLD_US
        {
            self.refused_hellos += 1;
            return;
        }
        if self.seen_nonces.len() >= NONCES_KEPT {
            self.seen_nonces.pop_front();
        }
        self.seen_nonces.push_back(nonce);
        let old = self.session.map_or(0, |s| s.id);
        let mut id = self.rng.u32(1..);
        while id == old {
            id = self.rng.u32(1..);
        }
        // a new session starts with the drives off: nobody inherits motion
        if self.drives_on() {
            self.state = UnitState::Idle;
            self.end_homing(home::ABORTED);
        }
        self.session = Some(Session {
            id,
            nonce,
            peer,
            last_seq: None,
            last_valid_us: self.now_us,
        });
        self.hello_reply(nonce);
    }

    fn hello_reply(&mut self, nonce: u64) {
        let r = Report::HelloReply {
            protocol_version: protocol::PROTOCOL_VERSION,
            serial: self.cfg.serial.clone(),
            firmware: self.cfg.firmware,
            boot_id: self.boot_id,
            nonce,
            simulated: self.cfg.reports_simulated,
        };
        self.send(&r);
    }

    fn handle(&mut self, peer: u64, frame: Frame<Command>) {
        let Frame { seq, session, message } = frame;
        if let Command::Hello { nonce } = message {
            if session == 0 {
                self.hello(peer, nonce);
            } else {
                self.foreign_frames += 1;
            }
            return;
        }
        // only the current session's peer, in its session, in sequence
        let Some(s) = self.session.as_mut().filter(|s| s.id == session && s.peer == peer) else {
            self.foreign_frames += 1;
            return;
        };
        if let Some(last) = s.last_seq {
            let ahead = seq.wrapping_sub(last);
            if ahead == 0 || ahead > 32767 {
                self.foreign_frames += 1;
                return; // duplicate or stale
            }
        }
        s.last_seq = Some(seq);
        s.last_valid_us = self.now_us;
        match message {
            Command::Hello { .. } | Command::Heartbeat => {}
            Command::Enable => match self.state {
                UnitState::EStopped => self.send(&Report::Nack {
                    seq,
                    reason: nack::ESTOPPED,
                }),
                UnitState::Faulted => self.send(&Report::Nack {
                    seq,
                    reason: nack::FAULTED,
                }),
                UnitState::Idle => {
                    self.hold_here();
                    self.state = UnitState::Enabled;
                }
                UnitState::Enabled | UnitState::Homing => {}
            },
            Command::Disable => {
                if self.drives_on() {
                    self.state = UnitState::Idle;
                    self.end_homing(home::ABORTED);
                }
            }
            Command::EStop => self.latch(fault::ESTOP, reason::ESTOP_COMMANDED),
            Command::ResetEStop => {
                self.end_homing(home::ABORTED);
                self.state = UnitState::Idle;
                self.fault_bits = 0;
                self.reason = reason::NONE;
                for m in &mut self.motors {
                    m.stalled_for_us = 0;
                }
                self.hall_rail_us = [0; 2];
            }
            Command::MotorTargets(t) => match self.refusal() {
                None => {
                    for (m, t) in self.motors.iter_mut().zip(t) {
                        apply_target(m, &t, self.cfg.max_velocity_cps);
                    }
                }
                Some(why) => self.send(&Report::Nack { seq, reason: why }),
            },
            Command::Home { axis, target } => match self.refusal() {
                None => {
                    let a = usize::from(axis);
                    self.hold_here();
                    let m = &mut self.motors[LEAD_MOTORS[a]];
                    apply_target(m, &target, self.cfg.max_velocity_cps);
                    self.homing = Some(Homing {
                        axis: a,
                        samples: Vec::new(),
                    });
                    self.state = UnitState::Homing;
                }
                Some(why) => self.send(&Report::Nack { seq, reason: why }),
            },
            Command::MarkReferenced => match self.state {
                UnitState::EStopped => self.send(&Report::Nack {
                    seq,
                    reason: nack::ESTOPPED,
                }),
                UnitState::Faulted => self.send(&Report::Nack {
                    seq,
                    reason: nack::FAULTED,
                }),
                _ => self.referenced = true,
            },
        }
    }

    /// Ends a Home move with `outcome` (a fit of its samples when the move
    /// reached its target), and says so.
    fn end_homing(&mut self, outcome: u8) {
        let Some(h) = self.homing.take() else { return };
        if self.state == UnitState::Homing {
            self.state = UnitState::Enabled;
        }
        let (outcome, peak_counts, amplitude) = if outcome == home::FOUND {
            match dissector_core::calibration::fit_peak(&h.samples, 0.25 * self.cfg.hall_amplitude) {
                Ok(p) => (
                    home::FOUND,
                    p.position.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32,
                    p.amplitude.round().clamp(0.0, 65535.0) as u16,
                ),
                Err(dissector_core::calibration::PeakError::Flat { .. }) => (home::FLAT, 0, 0),
                Err(dissector_core::calibration::PeakError::AtEdge) => (home::AT_EDGE, 0, 0),
                Err(_) => (home::NOT_A_PEAK, 0, 0),
            }
        } else {
            (outcome, 0, 0)
        };
        self.send(&Report::HomeResult {
            axis: h.axis as u8,
            outcome,
            peak_counts,
            amplitude,
            samples: h.samples.len().min(usize::from(u16::MAX)) as u16,
        });
    }

    /// Moves time on by `dt_us`: physics, watchdog, telemetry.
    pub fn advance(&mut self, dt_us: u64) {
        let end = self.now_us + dt_us;
        while self.next_physics_us <= end || self.next_telemetry_us <= end {
            if self.next_physics_us <= self.next_telemetry_us {
                self.now_us = self.next_physics_us;
                self.physics_step();
                self.next_physics_us += self.cfg.physics_period_us;
            } else {
                self.now_us = self.next_telemetry_us;
                // telemetry belongs to a session: none before the first Hello
                if self.session.is_some() {
                    let t = self.telemetry();
                    self.send(&Report::Telemetry(Box::new(t)));
                }
                self.next_telemetry_us += self.cfg.telemetry_period_us;
            }
        }
        self.now_us = end;
    }

    fn physics_step(&mut self) {
        let dt = self.cfg.physics_period_us as f64 * 1e-6;
        // Watchdog: drives off when the console went silent.
        let last_valid = self.session.map_or(0, |s| s.last_valid_us);
        if self.drives_on() && self.now_us.saturating_sub(last_valid) > self.cfg.watchdog_us {
            self.latch(fault::WATCHDOG, reason::WATCHDOG_EXPIRED);
        }
        let on = self.drives_on();
        let alpha = (dt / self.cfg.motor_time_constant_s).min(1.0);
        for (i, m) in self.motors.iter_mut().enumerate() {
            let v_cmd = if on {
                (self.cfg.position_gain * (m.target - m.pos)).clamp(-m.vel_limit, m.vel_limit)
            } else {
                0.0
            };
            let prev = m.pos;
            if m.stall {
                m.vel = 0.0;
            } else {
                m.vel += (v_cmd - m.vel) * alpha;
                m.pos += m.vel * dt;
            }
            // Current: what accelerating takes (velocity error) plus friction,
            // saturating at the limit; a blocked motor asked to move sits there.
            let limit = self.cfg.current_limit_ma;
            let demand = 20.0 * limit * (v_cmd - m.vel) / self.cfg.max_velocity_cps
                + 0.05 * limit * m.vel.signum() * f64::from(u8::from(m.vel.abs() > 1.0));
            m.current_ma = if on { demand.clamp(-limit, limit) } else { 0.0 };
            // backlash between motor and output
            let half = 0.5 * self.cfg.backlash_counts;
            if m.pos - m.out > half {
                m.out = m.pos - half;
            } else if m.out - m.pos > half {
                m.out = m.pos + half;
            }
            if m.slipping || m.silent_slip {
                // the magnetic encoder (output counts) loses 30 % of the motion
                m.slip -= 0.3 * (m.pos - prev) / self.cfg.gear_ratio[i];
            }
            // stall detection: current at its limit while asked to move
            let asked = on && (m.target - m.pos).abs() > 50.0;
            if asked && m.current_ma.abs() >= self.cfg.current_limit_ma * 0.99 && m.vel.abs() < 1.0 {
                m.stalled_for_us += self.cfg.physics_period_us;
            } else {
                m.stalled_for_us = 0;
            }
        }
        // Unit-side fault detection, motor by motor.
        for i in 0..6 {
            let m = &self.motors[i];
            let (loss, weak, stalled) = (m.encoder_loss, m.weak_magnet, m.stalled_for_us > 50_000);
            let mismatch = m.slipping && m.slip.abs() > 200.0;
            if stalled {
                self.latch(fault::MOTOR_STALL, reason::STALL + i as u16);
            } else if loss && self.drives_on() {
                self.latch(fault::ENCODER_LOSS, reason::ENCODER_LOST + i as u16);
            } else if mismatch {
                self.latch(fault::ENCODER_MISMATCH, reason::ENCODER_MISMATCH + i as u16);
            } else if weak && self.drives_on() {
                self.latch(fault::WEAK_MAGNET, reason::WEAK_MAGNET + i as u16);
            }
        }
        // A hall input at a rail with drives on: the sensor is unplugged.
        for a in 0..2 {
            let raw = self.hall_raw(a);
            if self.drives_on() && (raw == 0 || raw == 4095) {
                self.hall_rail_us[a] += self.cfg.physics_period_us;
                if self.hall_rail_us[a] >= HALL_RAIL_US {
                    self.latch(fault::HALL_MISSING, reason::HALL_MISSING + a as u16);
                }
            } else {
                self.hall_rail_us[a] = 0;
            }
        }
        // Homing: record the hall against the lead's magnetic count; the
        // move ends when the lead stands at its target.
        if let Some(axis) = self.homing.as_ref().map(|h| h.axis) {
            let lead = LEAD_MOTORS[axis];
            let raw = f64::from(self.hall_raw(axis));
            let mag = self.physical_moved(lead) + self.motors[lead].slip;
            if let Some(h) = &mut self.homing {
                if h.samples.len() >= HOME_SAMPLES_MAX {
                    let mut k = 0;
                    h.samples.retain(|_| {
                        k += 1;
                        k % 2 == 0
                    });
                }
                h.samples.push((mag, raw));
            }
            let m = &self.motors[lead];
            if (m.target - m.pos).abs() < 2.0 && m.vel.abs() < 5.0 {
                self.end_homing(home::FOUND);
            }
        }
    }

    fn gauss(&mut self) -> f64 {
        // Box–Muller from the seeded generator
        let u1 = self.rng.f64().max(1e-300);
        let u2 = self.rng.f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    fn hall_raw(&mut self, axis: usize) -> u16 {
        let noise = self.gauss() * self.cfg.hall_noise;
        if self.hall_missing[axis] {
            return 0; // an unplugged input, pulled low
        }
        let base = 2048.0;
        let out = self.motors[LEAD_MOTORS[axis]].out;
        let x = (out - self.truth.hall_origin_counts[axis]) / self.cfg.hall_width_counts;
        let v = base + self.cfg.hall_amplitude * (-x * x).exp() + noise;
        v.round().clamp(1.0, 4094.0) as u16
    }

    fn telemetry(&mut self) -> Telemetry {
        let mut motors = [MotorTelemetry::default(); 6];
        let on = self.drives_on();
        for (i, slot) in motors.iter_mut().enumerate() {
            let noise = self.gauss() * self.cfg.magnetic_noise_counts;
            let moved = self.physical_moved(i);
            let m = &mut self.motors[i];
            let (magnitude, diag_bits) = if m.encoder_loss {
                (0, diag::COF)
            } else if m.weak_magnet {
                (700, diag::OCF | diag::COMP_HIGH)
            } else {
                (4000, diag::OCF)
            };
            if !m.encoder_loss {
                m.mag_counts = (moved + m.slip + noise).round() as i32;
            }
            let absolute = self.abs0[i] + f64::from(m.mag_counts) + self.truth.magnet_zero_angle[i];
            let angle = absolute.rem_euclid(MAGNETIC_CPT) as u16 & 0x3fff;
            *slot = MotorTelemetry {
                motor_counts: (m.pos * self.cfg.motor_cpt / MAGNETIC_CPT).round() as i32,
                magnetic_counts: m.mag_counts,
                magnetic_angle: angle,
                magnitude,
                diag: diag_bits,
                current_ma: m.current_ma.round() as i16,
                state: if !on {
                    0
                } else if m.stalled_for_us > 0 {
                    3
                } else if m.vel.abs() > 1.0 {
                    2
                } else {
                    1
                },
            };
        }
        let hall = [self.hall_raw(0), self.hall_raw(1)];
        Telemetry {
            unit_time_us: self.now_us as u32,
            state: self.state,
            fault_bits: self.fault_bits,
            reason: self.reason,
            last_seq: self.session.and_then(|s| s.last_seq).unwrap_or(0),
            flags: if self.referenced { flags::REFERENCED } else { 0 },
            motors,
            hall,
        }
    }
}

fn apply_target(m: &mut SimMotor, t: &MotorTarget, max: f64) {
    m.target = f64::from(t.position_counts);
    m.vel_limit = f64::from(t.max_velocity_cps).min(max);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{decode_report, encode_command};

    /// The console's side, by hand: a handshake, then commands in its session.
    struct Console {
        seq: u16,
        session: u32,
        rx: StreamDecoder,
    }
    impl Console {
        fn new() -> Self {
            Self {
                seq: 0,
                session: 0,
                rx: StreamDecoder::new(),
            }
        }
        /// Hello with `nonce`; the session the reply opened.
        fn connect(unit: &mut SimUnit, nonce: u64) -> Self {
            let mut c = Self::new();
            unit.receive(&encode_command(0, 0, &Command::Hello { nonce }));
            let r = c.frames(unit);
            let f = r
                .iter()
                .find(|f| matches!(f.message, Report::HelloReply { .. }))
                .expect("a HelloReply");
            c.session = f.session;
            c
        }
        fn send(&mut self, unit: &mut SimUnit, c: Command) {
            self.seq = self.seq.wrapping_add(1);
            unit.receive(&encode_command(self.seq, self.session, &c));
        }
        fn frames(&mut self, unit: &mut SimUnit) -> Vec<Frame<Report>> {
            let bytes = unit.take_output();
            let mut out = Vec::new();
            self.rx.push(&bytes, |f| out.push(decode_report(f.unwrap()).unwrap()));
            out
        }
        fn reports(&mut self, unit: &mut SimUnit) -> Vec<Report> {
            let bytes = unit.take_output();
            let mut out = Vec::new();
            self.rx.push(&bytes, |f| out.push(decode_report(f.unwrap()).unwrap().message));
            out
        }
        fn last_telemetry(&mut self, unit: &mut SimUnit) -> Telemetry {
            self.reports(unit)
                .into_iter()
                .rev()
                .find_map(|r| if let Report::Telemetry(t) = r { Some(*t) } else { None })
                .expect("telemetry")
        }
    }

    fn targets(pos: [i32; 6]) -> Command {
        Command::MotorTargets(pos.map(|p| MotorTarget {
            position_counts: p,
            max_velocity_cps: 2_000_000,
        }))
    }

    #[test]
    fn hello_enable_move() {
        let mut u = SimUnit::calibrated(SimConfig::default(), 1);
        u.receive(&encode_command(0, 0, &Command::Hello { nonce: 77 }));
        let r = Console::new().frames(&mut u);
        assert!(
            matches!(&r[0].message, Report::HelloReply { serial, nonce: 77, simulated: true, boot_id, .. } if serial == "SIM-0001" && *boot_id == u.boot_id())
        );
        assert_ne!(r[0].session, 0, "the reply opens a session");
        let mut c = Console {
            session: r[0].session,
            ..Console::new()
        };
        c.send(&mut u, Command::Enable);
        for _ in 0..200 {
            c.send(&mut u, targets([16384, -8192, 1000, 0, 0, 50_000]));
            u.advance(1000);
        }
        let t = c.last_telemetry(&mut u);
        assert_eq!(t.state, UnitState::Enabled);
        // the magnetic encoders on the gear outputs: motor / G, behind the backlash
        assert!((t.motors[0].magnetic_counts - 1024).abs() < 5, "{:?}", t.motors[0]);
        assert!((t.motors[5].magnetic_counts - 12_500).abs() < 10);
        assert_eq!(t.motors[0].motor_counts, 2048);
    }

    #[test]
    fn telemetry_comes_at_500_hz_once_a_session_is_open() {
        let mut u = SimUnit::new(SimConfig::default(), 2);
        u.advance(1_000_000);
        assert!(u.take_output().is_empty(), "no telemetry before a Hello");
        let mut c = Console::connect(&mut u, 1);
        u.advance(1_000_000);
        let n = c.reports(&mut u).iter().filter(|r| matches!(r, Report::Telemetry(_))).count();
        assert!((500..=502).contains(&n), "{n}");
    }

    #[test]
    fn watchdog_turns_drives_off_within_100_ms_of_silence() {
        let mut u = SimUnit::new(SimConfig::default(), 3);
        let mut c = Console::connect(&mut u, 3);
        c.send(&mut u, Command::Enable);
        c.send(&mut u, targets([100_000; 6]));
        u.advance(100_000);
        assert_eq!(u.state(), UnitState::Enabled, "not yet at 100 ms");
        u.advance(1_000);
        assert_eq!(u.state(), UnitState::Faulted, "off at 101 ms");
        u.advance(2_000); // the next telemetry frame
        let t = c.last_telemetry(&mut u);
        assert_ne!(t.fault_bits & fault::WATCHDOG, 0);
        assert_eq!(t.reason, reason::WATCHDOG_EXPIRED);
        // drives off: the motors stop
        u.advance(50_000);
        assert!(u.motor_velocity_cps(0).abs() < 1.0);
        // no enable until reset
        c.send(&mut u, Command::Enable);
        assert!(c.reports(&mut u).iter().any(|r| matches!(r, Report::Nack { .. })));
        c.send(&mut u, Command::ResetEStop);
        c.send(&mut u, Command::Enable);
        assert_eq!(u.state(), UnitState::Enabled);
    }

    #[test]
    fn estop_latches_until_reset() {
        let mut u = SimUnit::new(SimConfig::default(), 4);
        let mut c = Console::connect(&mut u, 4);
        c.send(&mut u, Command::Enable);
        c.send(&mut u, Command::EStop);
        assert_eq!(u.state(), UnitState::EStopped);
        c.send(&mut u, Command::Enable);
        assert_eq!(u.state(), UnitState::EStopped);
        c.send(&mut u, Command::ResetEStop);
        assert_eq!(u.state(), UnitState::Idle, "reset leaves drives off");
    }

    #[test]
    fn duplicate_and_stale_commands_are_ignored() {
        let mut u = SimUnit::new(SimConfig::default(), 5);
        let s = Console::connect(&mut u, 5).session;
        u.receive(&encode_command(10, s, &Command::Enable));
        u.receive(&encode_command(10, s, &Command::Disable)); // duplicate seq
        assert_eq!(u.state(), UnitState::Enabled);
        u.receive(&encode_command(9, s, &Command::Disable)); // stale
        assert_eq!(u.state(), UnitState::Enabled);
        u.receive(&encode_command(11, s, &Command::Disable));
        assert_eq!(u.state(), UnitState::Idle);
        assert_eq!(u.foreign_frames, 2);
    }

    #[test]
    fn a_late_hello_or_an_old_sessions_command_is_refused() {
        let mut u = SimUnit::new(SimConfig::default(), 6);
        let mut first = Console::connect(&mut u, 100);
        for _ in 0..20_000 {
            first.send(&mut u, Command::Heartbeat);
        }
        first.send(&mut u, Command::Enable);
        assert_eq!(u.state(), UnitState::Enabled);
        // the same Hello again: answered with the same session, nothing reset
        u.receive(&encode_command(0, 0, &Command::Hello { nonce: 100 }));
        let again = first.frames(&mut u);
        assert!(
            again
                .iter()
                .any(|f| f.session == first.session && matches!(f.message, Report::HelloReply { .. }))
        );
        assert_eq!(u.state(), UnitState::Enabled, "a duplicated Hello changes nothing");
        // a new console: a new session, drives off, the old one's commands refused
        let mut second = Console::connect(&mut u, 200);
        assert_ne!(second.session, first.session);
        assert_eq!(u.state(), UnitState::Idle, "nobody inherits motion");
        first.send(&mut u, Command::Enable);
        assert_eq!(u.state(), UnitState::Idle, "the old session's Enable is refused");
        // a Hello replayed from before (nonce 100): refused, the session stays
        u.receive(&encode_command(0, 0, &Command::Hello { nonce: 100 }));
        assert!(
            second
                .frames(&mut u)
                .iter()
                .all(|f| !matches!(f.message, Report::HelloReply { .. }))
        );
        assert_eq!(u.replayed_hellos, 1);
        // and a command of the current session at seq 1 (its window is its own)
        second.send(&mut u, Command::Enable);
        assert_eq!(u.state(), UnitState::Enabled);
        // a command with no session at all
        u.receive(&encode_command(50, 0, &Command::Disable));
        assert_eq!(u.state(), UnitState::Enabled);
    }

    #[test]
    fn while_a_session_is_live_no_other_peer_may_open_one() {
        let mut u = SimUnit::new(SimConfig::default(), 7);
        let hello = |n: u64| encode_command(0, 0, &Command::Hello { nonce: n });
        u.receive_datagram(1, &hello(1));
        let session = u.session.unwrap().id;
        u.take_output();
        u.receive_datagram(1, &encode_command(1, session, &Command::Enable));
        // another sender's Hello is ignored, its garbage too
        u.receive_datagram(2, &hello(2));
        u.receive_datagram(2, &[1, 2, 3, 0]);
        assert_eq!(u.session_peer(), Some(1));
        assert_eq!((u.refused_hellos, u.state()), (1, UnitState::Enabled));
        // an unterminated datagram does not swallow the next one
        u.receive_datagram(1, &hello(1)[..4]);
        u.receive_datagram(1, &encode_command(2, session, &Command::Disable));
        assert_eq!(u.state(), UnitState::Idle);
        // once the session has lapsed (1 s without a command), anyone may
        u.advance(SESSION_HOLD_US + 1000);
        u.receive_datagram(2, &hello(3));
        assert_eq!(u.session_peer(), Some(2));
    }

    #[test]
    fn garbage_never_stops_the_unit() {
        let mut u = SimUnit::new(SimConfig::default(), 6);
        let mut rng = fastrand::Rng::with_seed(9);
        for _ in 0..1000 {
            let junk: Vec<u8> = (0..rng.usize(0..200)).map(|_| rng.u8(..)).collect();
            u.receive(&junk);
        }
        u.receive(&[0]);
        assert!(u.rejected_frames > 0);
        u.receive(&encode_command(1, 0, &Command::Hello { nonce: 9 }));
        assert!(matches!(Console::new().reports(&mut u)[0], Report::HelloReply { .. }));
    }

    #[test]
    fn same_seed_same_run() {
        let run = |seed| {
            let mut u = SimUnit::new(SimConfig::default(), seed);
            let mut c = Console::connect(&mut u, 1);
            c.send(&mut u, Command::Enable);
            for k in 0..100 {
                c.send(&mut u, targets([k * 300; 6]));
                u.advance(1000);
            }
            u.take_output()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }

    /// Enabled unit, fed with targets `pos` for `ms`, fault injected first.
    fn run_with(f: Option<UnitFault>, pos: [i32; 6], ms: u32) -> (SimUnit, Telemetry) {
        let mut u = SimUnit::new(SimConfig::default(), 11);
        let mut c = Console::connect(&mut u, 11);
        c.send(&mut u, Command::Enable);
        if let Some(f) = f {
            u.inject(f);
        }
        for _ in 0..ms {
            c.send(&mut u, targets(pos));
            u.advance(1000);
        }
        let t = c.last_telemetry(&mut u);
        (u, t)
    }

    #[test]
    fn each_unit_fault_ends_drives_off_with_its_reason() {
        let cases = [
            (UnitFault::Stall(1), fault::MOTOR_STALL, reason::STALL + 1),
            (UnitFault::EncoderLoss(3), fault::ENCODER_LOSS, reason::ENCODER_LOST + 3),
            (UnitFault::Slip(4), fault::ENCODER_MISMATCH, reason::ENCODER_MISMATCH + 4),
            (UnitFault::WeakMagnet(0), fault::WEAK_MAGNET, reason::WEAK_MAGNET),
        ];
        for (f, bit, why) in cases {
            let (u, t) = run_with(Some(f), [20_000; 6], 200);
            assert_eq!(u.state(), UnitState::Faulted, "{f:?}");
            assert_ne!(t.fault_bits & bit, 0, "{f:?}: {:b}", t.fault_bits);
            assert_eq!(t.reason, why, "{f:?}");
            assert!(t.motors.iter().all(|m| m.state == 0), "{f:?}: drives off");
        }
        // and without a fault the same run is clean
        let (u, t) = run_with(None, [20_000; 6], 200);
        assert_eq!((u.state(), t.fault_bits), (UnitState::Enabled, 0));
    }

    #[test]
    fn encoder_faults_show_in_the_diagnostics() {
        let (_, t) = run_with(Some(UnitFault::WeakMagnet(2)), [0; 6], 5);
        assert_ne!(t.motors[2].diag & diag::COMP_HIGH, 0);
        assert!(t.motors[2].magnitude < 1000);
        let (_, t) = run_with(Some(UnitFault::EncoderLoss(2)), [0; 6], 5);
        assert_ne!(t.motors[2].diag & diag::COF, 0);
    }

    fn sweep(fault: Option<UnitFault>) -> (SimUnit, Vec<(i32, u16)>, Option<Report>) {
        let mut u = SimUnit::new(SimConfig::default(), 12);
        let origin = u.truth().hall_origin_counts[0];
        if let Some(f) = fault {
            u.inject(f);
        }
        let mut c = Console::connect(&mut u, 12);
        c.send(&mut u, Command::Enable);
        let span = 3.0 * u.config().hall_width_counts;
        let start = (origin - span) as i32;
        let end = (origin + span) as i32;
        // go to the start, then sweep slowly across the sensor
        for _ in 0..100 {
            c.send(&mut u, targets([0, 0, start, 0, 0, 0]));
            u.advance(1000);
        }
        c.send(
            &mut u,
            Command::Home {
                axis: 0,
                target: MotorTarget {
                    position_counts: end,
                    max_velocity_cps: 200_000,
                },
            },
        );
        let mut samples = Vec::new();
        let mut result = None;
        for _ in 0..2000 {
            c.send(&mut u, Command::Heartbeat);
            u.advance(1000);
            for r in c.reports(&mut u) {
                match r {
                    Report::Telemetry(t) => samples.push((t.motors[2].magnetic_counts, t.hall[0])),
                    r @ Report::HomeResult { .. } => result = Some(r),
                    _ => {}
                }
            }
            if u.state() != UnitState::Homing {
                break;
            }
        }
        (u, samples, result)
    }

    #[test]
    fn homing_sweep_sees_the_hall_bump_at_the_hidden_origin_and_reports_it() {
        let (u, samples, result) = sweep(None);
        assert_eq!(u.state(), UnitState::Enabled);
        let peak = samples.iter().max_by_key(|s| s.1).unwrap();
        let origin = u.truth().hall_origin_counts[0];
        assert_eq!(origin, u.truth().zero_counts[2], "the hall peak is the lead axis' origin");
        // within the backlash and the sample spacing (magnetic = output = motor / G)
        let g = u.config().gear_ratio[2];
        assert!(
            (f64::from(peak.0) * g - origin).abs() < 0.1 * u.config().hall_width_counts,
            "{peak:?} vs {origin}"
        );
        assert!(peak.1 > 2048 + 800);
        // the unit's own fit, in magnetic (output) counts
        let Some(Report::HomeResult {
            axis: 0,
            outcome: home::FOUND,
            peak_counts,
            amplitude,
            ..
        }) = result
        else {
            panic!("{result:?}")
        };
        assert!(
            (f64::from(peak_counts) * g - origin).abs() < 0.002 * u.config().hall_width_counts,
            "{peak_counts} vs {origin}"
        );
        // over the sweep's median, which the bump's flanks lift a little above the background
        assert!((800..=920).contains(&amplitude), "{amplitude}");
    }

    #[test]
    fn a_missing_hall_sensor_fails_the_sweep() {
        let (u, _, _) = sweep(Some(UnitFault::HallMissing(0)));
        assert_eq!(u.state(), UnitState::Faulted);
        let mut u = u;
        u.advance(2000);
        let t = Console::new().last_telemetry(&mut u);
        assert_eq!(t.reason, reason::HALL_MISSING);
        assert_ne!(t.fault_bits & fault::HALL_MISSING, 0);
    }

    #[test]
    fn a_power_cycle_wakes_the_same_unit_elsewhere_with_a_new_boot_and_no_reference() {
        let mut u = SimUnit::powered_on(SimConfig::default(), 21, PowerOn::Random);
        let identity = u.truth().magnet_zero_angle;
        let boot = u.boot_id();
        let j0 = u.true_joints();
        assert!((j0.to_vector() - u.truth().power_on_joints.to_vector()).amax() < 1e-9);
        let mut c = Console::connect(&mut u, 1);
        c.send(&mut u, Command::MarkReferenced);
        assert!(u.referenced());
        u.power_cycle(PowerOn::Random, 22);
        assert_eq!(u.truth().magnet_zero_angle, identity, "the same magnets");
        assert_ne!(u.boot_id(), boot);
        assert!(!u.referenced());
        assert_eq!(u.session_peer(), None, "no session survives");
        let j1 = u.true_joints();
        assert!((j1.to_vector() - j0.to_vector()).amax() > 0.1, "woken elsewhere");
        // the raw magnet angle tells each output's place within its turn
        let mut c = Console::connect(&mut u, 2);
        u.advance(4000);
        let t = c.last_telemetry(&mut u);
        let robot = Robot::default();
        let out = robot.gear_outputs(&robot.in_force(&j1));
        for m in 0..6 {
            let want = (out[m] / std::f64::consts::TAU * MAGNETIC_CPT + identity[m]).rem_euclid(MAGNETIC_CPT);
            let got = f64::from(t.motors[m].magnetic_angle);
            let d = (got - want + MAGNETIC_CPT / 2.0).rem_euclid(MAGNETIC_CPT) - MAGNETIC_CPT / 2.0;
            assert!(d.abs() < 4.0, "motor {m}: {got} vs {want}");
            assert!(t.motors[m].magnetic_counts.abs() < 4, "counts restart at zero");
        }
        assert_eq!(t.flags & flags::REFERENCED, 0);
    }

    #[test]
    fn a_reversed_gear_turns_the_output_against_its_motor() {
        let (_, t) = run_with(Some(UnitFault::ReversedEncoder(1)), [16384 * 16, 0, 0, 0, 0, 0], 200);
        assert!(t.motors[0].magnetic_counts > 16000, "spline: with its motor");
        let (_, t) = run_with(Some(UnitFault::ReversedEncoder(0)), [16384 * 16, 0, 0, 0, 0, 0], 200);
        assert!(t.motors[0].magnetic_counts < -16000, "reversed: against it");
    }
}

//! The simulated actuation unit: the unit's own logic (`dissector-unit`,
//! the same code the firmware runs) driving a simulated plant
//! (`dissector-plant`: motors, gears, encoders, hall sensors), on a
//! simulated clock, with seeded randomness, speaking the real protocol
//! bytes.
//!
//! What this file adds to the two is what only a simulation has:
//! - what makes one unit itself, the same at every power-up: its serial,
//!   the raw angle of each magnet at the joint's zero, the direction of each
//!   gear train ([`HiddenTruth`]); and what each power-up changes: the pose
//!   it wakes in (counts at zero there), its boot identifier, its reference
//!   lost ([`SimUnit::power_cycle`]); computed with the robot's description
//!   (`dissector_core`), which the firmware does not carry;
//! - faults to inject ([`UnitFault`]);
//! - the clock: time never comes from a clock here, [`SimUnit::advance`]
//!   moves it, one control step of the unit after one step of the plant.
//!
//! The unit's rules (sessions, watchdog, fault latches, homing, control,
//! telemetry) are `dissector_unit`'s; none of them is repeated here.

use crate::protocol::{self, UnitState};
use dissector_core::{Joints, Robot};
use dissector_plant::{Layout, Plant, PlantConfig, Simulation, mix, unit_seed};
use dissector_unit::{Counters, Unit, UnitConfig};

/// Magnetic-encoder counts per turn (AS5048B).
pub const MAGNETIC_CPT: f64 = 16384.0;
/// Motors whose output is a translation (lead screws): proximal, distal.
pub const LEAD_MOTORS: [usize; 2] = dissector_unit::LEAD_MOTORS;
/// The peer of a serial line (there is only one).
pub const SERIAL_PEER: u64 = dissector_unit::SERIAL_PEER;
/// A session with a valid command this recently is live: no other peer may
/// open one.
pub const SESSION_HOLD_US: u64 = 1_000_000;
/// Hello nonces remembered (and refused if seen again) since power-up.
pub const NONCES_KEPT: usize = dissector_unit::NONCES_KEPT;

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
    /// 1 to 32 bytes (longer is cut at a character boundary).
    pub serial: String,
    pub firmware: [u8; 3],
    /// Telemetry period (2000 µs: 500 Hz).
    pub telemetry_period_us: u64,
    /// The unit's control step, and the plant's.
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
        let p = PlantConfig::default();
        let u = UnitConfig::default();
        Self {
            serial: "SIM-0001".into(),
            firmware: u.firmware,
            telemetry_period_us: u64::from(u.telemetry_period_us),
            physics_period_us: u64::from(u.control_period_us),
            watchdog_us: u64::from(u.watchdog_us),
            motor_time_constant_s: p.motor_time_constant_s,
            position_gain: f64::from(u.position_gain),
            max_velocity_cps: p.max_velocity_cps,
            current_limit_ma: p.current_limit_ma,
            backlash_counts: p.backlash_counts,
            gear_ratio: p.gear_ratio,
            motor_cpt: p.motor_cpt,
            magnetic_noise_counts: p.magnetic_noise_counts,
            hall_amplitude: p.hall_amplitude,
            hall_width_counts: p.hall_width_counts,
            hall_noise: p.hall_noise,
            reports_simulated: true,
            hidden_offset_range_counts: 16384.0 * 3.0,
            magnet_key_scatter_counts: 16384.0 / 360.0,
        }
    }
}

impl SimConfig {
    /// The unit's side of this configuration: what its firmware would hold.
    #[must_use]
    pub fn unit_config(&self) -> UnitConfig {
        let mut end = self.serial.len().min(protocol::MAX_SERIAL_BYTES);
        while !self.serial.is_char_boundary(end) {
            end -= 1;
        }
        let d = UnitConfig::default();
        UnitConfig {
            serial: protocol::serial(&self.serial[..end]).unwrap_or(d.serial.clone()),
            firmware: self.firmware,
            simulated: self.reports_simulated,
            control_period_us: self.physics_period_us.clamp(50, 10_000) as u32,
            telemetry_period_us: self.telemetry_period_us.clamp(100, 1_000_000) as u32,
            watchdog_us: self.watchdog_us.min(u64::from(u32::MAX)) as u32,
            session_hold_us: SESSION_HOLD_US as u32,
            position_gain: self.position_gain as f32,
            max_velocity_cps: self.max_velocity_cps as f32,
            motor_cpt: self.motor_cpt as i32,
            gear_ratio: self.gear_ratio.map(|g| g as f32),
            current_limit_ma: self.current_limit_ma as f32,
            hall_min_amplitude: (0.25 * self.hall_amplitude) as f32,
            backlash_counts: (self.backlash_counts * 1.2) as f32,
            ..d
        }
    }

    /// The plant's side: the simulated hardware.
    #[must_use]
    pub fn plant_config(&self) -> PlantConfig {
        PlantConfig {
            motor_time_constant_s: self.motor_time_constant_s,
            max_velocity_cps: self.max_velocity_cps,
            current_limit_ma: self.current_limit_ma,
            backlash_counts: self.backlash_counts,
            gear_ratio: self.gear_ratio,
            motor_cpt: self.motor_cpt,
            magnetic_noise_counts: self.magnetic_noise_counts,
            hall_amplitude: self.hall_amplitude,
            hall_width_counts: self.hall_width_counts,
            hall_noise: self.hall_noise,
        }
    }
}

/// What the console cannot see and calibration and homing must find.
#[derive(Debug, Clone, PartialEq)]
pub struct HiddenTruth {
    /// Motor position (motor counts from this power-up, 16384 a turn) at
    /// which the joint is at its zero.
    pub zero_counts: [f64; 6],
    /// Output position (lead-motor counts from power-up, behind the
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
    /// The magnet is too close to its sensor (high magnitude, COMP low).
    StrongMagnet(usize),
    /// A lead axis' hall input is this many times noisier than designed (a
    /// loose connector, a motor's interference).
    NoisyHall(usize, f64),
    /// The gear train turns its output against the motor (a reversed
    /// motor direction): calibration must find it.
    ReversedEncoder(usize),
    /// The hall sensor of a lead axis sits this many mm off where it was
    /// when the unit was calibrated.
    HallMoved(usize, f64),
}

/// The simulated unit.
pub struct SimUnit {
    cfg: SimConfig,
    /// The unit's logic and the plant, in lock step.
    sim: Simulation,
    now_us: u64,
    /// Output position of each motor at power-up, output counts from the
    /// joint's zero (the physical pose the unit woke in).
    abs0: [f64; 6],
    hall_moved_mm: [f64; 2],
    silent_slip: [bool; 6],
    truth: HiddenTruth,
    out: Vec<u8>,
    /// The simulated time of the unit's power-up.
    unit_time_base_us: u64,
}

impl std::fmt::Debug for SimUnit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimUnit")
            .field("serial", &self.cfg.serial)
            .field("now_us", &self.now_us)
            .field("state", &self.sim.unit.state())
            .finish_non_exhaustive()
    }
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
        let truth = HiddenTruth {
            zero_counts: [0.0; 6],
            hall_origin_counts: [0.0; 2],
            magnet_zero_angle,
            direction: [1.0; 6],
            power_on_joints: Joints::default(),
        };
        let mut unit = Self {
            sim: Simulation::new(
                Unit::new(cfg.unit_config(), unit_seed(seed)),
                Plant::new(cfg.plant_config(), Layout::default(), seed),
            ),
            now_us: 0,
            abs0: [0.0; 6],
            hall_moved_mm: [0.0; 2],
            silent_slip: [false; 6],
            truth,
            out: Vec::new(),
            unit_time_base_us: 0,
            cfg,
        };
        unit.power_cycle(power_on, seed);
        unit
    }

    fn layout(&self) -> Layout {
        Layout {
            abs0: self.abs0,
            magnet_zero_angle: self.truth.magnet_zero_angle,
            direction: self.truth.direction,
            hall_origin_counts: self.truth.hall_origin_counts,
        }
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
        self.truth.zero_counts = std::array::from_fn(|m| -self.truth.direction[m] * self.cfg.gear_ratio[m] * abs0[m]);
        self.place_hall_origins();
        let mut plant = self.sim.plant.get_mut().clone();
        plant.power_up(self.layout(), seed);
        let mut unit = Unit::new(self.cfg.unit_config(), unit_seed(seed));
        for (m, &silent) in self.silent_slip.iter().enumerate() {
            unit.set_slip_check(m, !silent);
        }
        self.sim = Simulation::new(unit, plant);
        self.out.clear();
        // the unit's clock starts at its power-up
        self.unit_time_base_us = self.now_us;
    }

    fn place_hall_origins(&mut self) {
        let t = Robot::default().transmission;
        for (a, &lead) in LEAD_MOTORS.iter().enumerate() {
            let pitch = if a == 0 { t.proximal.lead_pitch_mm } else { t.distal.lead_pitch_mm };
            let moved = self.hall_moved_mm[a] / pitch * MAGNETIC_CPT * self.cfg.gear_ratio[lead];
            self.truth.hall_origin_counts[a] = self.truth.zero_counts[lead] + self.truth.direction[lead] * moved;
        }
        let layout = self.layout();
        self.sim.plant.get_mut().layout = layout;
    }

    /// How far motor `m`'s output has physically moved since power-up,
    /// output counts.
    fn physical_moved(&self, m: usize) -> f64 {
        self.sim.plant.borrow().output_moved(m)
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
        self.sim.unit.state()
    }
    #[must_use]
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }
    /// What the unit dropped or refused.
    #[must_use]
    pub fn counters(&self) -> Counters {
        self.sim.unit.counters
    }
    #[must_use]
    pub fn boot_id(&self) -> u32 {
        self.sim.unit.boot_id()
    }
    /// Sets this power-up's boot identifier (a unit run as a process draws
    /// it from the system's entropy, as hardware would: never twice the
    /// same, whatever its seed). 0 is not a boot identifier: ignored.
    pub fn set_boot_id(&mut self, id: u32) {
        self.sim.unit.set_boot_id(id);
    }
    #[must_use]
    pub fn referenced(&self) -> bool {
        self.sim.unit.referenced()
    }
    /// The peer of the current session, if any (where replies and telemetry go).
    #[must_use]
    pub fn session_peer(&self) -> Option<u64> {
        self.sim.unit.session_peer()
    }
    /// True motor position (counts from power-up), for tests.
    #[must_use]
    pub fn motor_position_counts(&self, motor: usize) -> f64 {
        self.sim.plant.borrow().motor_position_counts(motor)
    }
    /// True gear-output position (motor counts from power-up, behind the
    /// backlash): where the tube really is, what an operator watching it
    /// sees.
    #[must_use]
    pub fn output_position_counts(&self, motor: usize) -> f64 {
        self.sim.plant.borrow().output_position_counts(motor)
    }
    /// True motor velocity, for tests.
    #[must_use]
    pub fn motor_velocity_cps(&self, motor: usize) -> f64 {
        self.sim.plant.borrow().motor_velocity_cps(motor)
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
        let set = |s: &mut Self, m: usize, f: fn(&mut dissector_plant::MotorFaults)| {
            if let Some(faults) = s.sim.plant.get_mut().faults_mut(m % 6) {
                f(faults);
            }
        };
        match f {
            UnitFault::Stall(m) => set(self, m, |f| f.stall = true),
            UnitFault::EncoderLoss(m) => set(self, m, |f| f.encoder_loss = true),
            UnitFault::HallMissing(a) => self.sim.plant.get_mut().hall_missing[a % 2] = true,
            UnitFault::Slip(m) => set(self, m, |f| f.slipping = true),
            UnitFault::SilentSlip(m) => {
                set(self, m, |f| f.slipping = true);
                self.silent_slip[m % 6] = true;
                self.sim.unit.set_slip_check(m % 6, false);
            }
            UnitFault::WeakMagnet(m) => set(self, m, |f| f.weak_magnet = true),
            UnitFault::StrongMagnet(m) => set(self, m, |f| f.strong_magnet = true),
            UnitFault::NoisyHall(a, gain) => self.sim.plant.get_mut().hall_noise_gain[a % 2] = gain,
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

    /// The unit's clock: microseconds since its power-up.
    fn unit_time(&self, t: u64) -> u64 {
        t - self.unit_time_base_us
    }

    /// Bytes from the console on a serial line (a stream: frames end at
    /// 0x00), handled at the current time. Garbage is counted and dropped;
    /// it never stops the unit.
    pub fn receive(&mut self, bytes: &[u8]) {
        let now = self.unit_time(self.now_us);
        let out = &mut self.out;
        self.sim.receive(now, bytes, &mut |b| out.extend_from_slice(b));
    }

    /// One UDP datagram from `peer` (a number the port gives each sender):
    /// exactly one frame, or it is dropped.
    pub fn receive_datagram(&mut self, peer: u64, datagram: &[u8]) {
        let now = self.unit_time(self.now_us);
        let out = &mut self.out;
        self.sim
            .unit
            .receive_datagram(now, peer, datagram, &mut |b| out.extend_from_slice(b));
    }

    /// Bytes for the console produced so far (replies and telemetry).
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    /// Moves time on by `dt_us`: the plant and the unit's control steps
    /// (watchdog, faults, control, homing, telemetry).
    pub fn advance(&mut self, dt_us: u64) {
        self.now_us += dt_us;
        let now = self.unit_time(self.now_us);
        let out = &mut self.out;
        self.sim.advance_to(now, &mut |b| out.extend_from_slice(b));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{
        Command, Frame, MotorTarget, Report, StreamDecoder, Telemetry, decode_report, diag, encode_command, fault, flags, home, reason,
    };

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
                .find_map(|r| if let Report::Telemetry(t) = r { Some(t) } else { None })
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
        assert_eq!(u.counters().foreign_frames, 2);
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
        assert_eq!(u.counters().replayed_hellos, 1);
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
        let session = u.sim.unit.session_id().unwrap();
        u.take_output();
        u.receive_datagram(1, &encode_command(1, session, &Command::Enable));
        // another sender's Hello is ignored, its garbage too
        u.receive_datagram(2, &hello(2));
        u.receive_datagram(2, &[1, 2, 3, 0]);
        assert_eq!(u.session_peer(), Some(1));
        assert_eq!((u.counters().refused_hellos, u.state()), (1, UnitState::Enabled));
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
        assert!(u.counters().rejected_frames > 0);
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

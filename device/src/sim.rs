//! The simulated actuation unit: what the firmware does, on a simulated
//! clock, with seeded randomness, speaking the real protocol bytes.
//!
//! - six motors with first-order velocity dynamics, velocity and current
//!   limits, and gear backlash between motor and output;
//! - per motor a built-in encoder on the motor shaft (incremental, zero at
//!   power-up) and an AS5048B magnetic encoder on the gear output it drives
//!   (quantised, noisy, with field magnitude and diagnostics, reading
//!   `motor / G` behind the backlash), both tracked across turns;
//! - a DRV5055 hall sensor on each translation (lead) axis, with a field
//!   bump whose peak is the axis' origin, hidden from the console (seeded);
//! - hidden, seeded zero offsets of every motor, so that calibration has
//!   something real to find ([`SimUnit::truth`]);
//! - the unit's own watchdog: drives off 100 ms after the last valid command;
//! - unit-side faults to inject: motor stall, encoder loss, hall missing,
//!   slipping gear (encoder/motor disagreement), weak magnet, a magnetic
//!   encoder mounted reversed.
//!
//! Time never comes from a clock here: [`SimUnit::advance`] moves it.

use crate::protocol::{self, Command, MotorTarget, MotorTelemetry, Report, StreamDecoder, Telemetry, UnitState, diag, fault, reason};

/// Magnetic-encoder counts per motor turn (AS5048B).
pub const MAGNETIC_CPT: f64 = 16384.0;
/// Motors whose output is a translation (lead screws): proximal, distal.
pub const LEAD_MOTORS: [usize; 2] = [2, 5];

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
    /// Range of the hidden offsets: motor zeros within +- this (motor
    /// counts from power-up).
    pub hidden_offset_range_counts: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            serial: "SIM-0001".into(),
            firmware: [0, 1, 0],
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
            hidden_offset_range_counts: 16384.0 * 3.0,
        }
    }
}

/// What the console cannot see and calibration must find.
#[derive(Debug, Clone, PartialEq)]
pub struct HiddenTruth {
    /// Motor position (magnetic counts from power-up) at which the joint is
    /// at its true zero.
    pub zero_counts: [f64; 6],
    /// Output position (lead-motor counts, behind the backlash) of each hall
    /// peak: the translation origin, so the lead motors' zeros.
    pub hall_origin_counts: [f64; 2],
    /// Offset of each magnet's raw angle against the motor's zero.
    pub magnet_phase_counts: [f64; 6],
}

/// Unit-side faults the simulator can inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnitFault {
    /// The motor is blocked: it does not move, its current saturates.
    Stall(usize),
    /// The magnetic encoder stops answering (CORDIC overflow, no field).
    EncoderLoss(usize),
    /// The hall sensor of a lead axis reads flat.
    HallMissing(usize),
    /// The gear slips: the magnetic encoder follows only part of the motion.
    Slip(usize),
    /// The magnet is too weak (low magnitude, COMP high).
    WeakMagnet(usize),
    /// The magnetic encoder is mounted reversed: it counts against the
    /// motor.
    ReversedEncoder(usize),
}

#[derive(Debug, Clone, Default)]
struct SimMotor {
    /// Motor shaft position, magnetic counts from power-up.
    pos: f64,
    vel: f64,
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
    weak_magnet: bool,
    reversed: bool,
}

/// One homing sweep in progress.
#[derive(Debug, Clone, Copy)]
struct Homing {
    axis: usize,
    hall_min: u16,
    hall_max: u16,
}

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
    last_seq: Option<u16>,
    last_valid_us: u64,
    tx_seq: u16,
    motors: [SimMotor; 6],
    hall_missing: [bool; 2],
    homing: Option<Homing>,
    truth: HiddenTruth,
    decoder: StreamDecoder,
    out: Vec<u8>,
    /// Frames dropped as invalid (bad CRC, COBS, …).
    pub rejected_frames: u64,
}

impl SimUnit {
    /// A unit with hidden offsets drawn from `seed`.
    #[must_use]
    pub fn new(cfg: SimConfig, seed: u64) -> Self {
        let mut rng = fastrand::Rng::with_seed(seed);
        let r = cfg.hidden_offset_range_counts;
        let draw = |rng: &mut fastrand::Rng| (rng.f64() * 2.0 - 1.0) * r;
        let zero_counts: [f64; 6] = std::array::from_fn(|_| draw(&mut rng));
        let hall_origin_counts = [zero_counts[LEAD_MOTORS[0]], zero_counts[LEAD_MOTORS[1]]];
        let magnet_phase_counts = std::array::from_fn(|_| rng.f64() * MAGNETIC_CPT);
        Self::with_truth(
            cfg,
            seed,
            HiddenTruth {
                zero_counts,
                hall_origin_counts,
                magnet_phase_counts,
            },
        )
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

    /// A unit whose motors power up at the joints' true zero and whose hall
    /// origins sit there too: the unit demo mode ships a calibration for.
    #[must_use]
    pub fn calibrated(cfg: SimConfig, seed: u64) -> Self {
        Self::with_truth(
            cfg,
            seed,
            HiddenTruth {
                zero_counts: [0.0; 6],
                hall_origin_counts: [0.0; 2],
                magnet_phase_counts: [0.0; 6],
            },
        )
    }

    fn with_truth(cfg: SimConfig, seed: u64, truth: HiddenTruth) -> Self {
        let rng = fastrand::Rng::with_seed(seed ^ 0x5157_0000);
        let mut unit = Self {
            next_physics_us: 0,
            next_telemetry_us: 0,
            cfg,
            rng,
            now_us: 0,
            state: UnitState::Idle,
            fault_bits: 0,
            reason: reason::NONE,
            last_seq: None,
            last_valid_us: 0,
            tx_seq: 0,
            motors: Default::default(),
            hall_missing: [false; 2],
            homing: None,
            truth,
            decoder: StreamDecoder::new(),
            out: Vec::new(),
            rejected_frames: 0,
        };
        for m in &mut unit.motors {
            m.vel_limit = unit.cfg.max_velocity_cps;
        }
        unit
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
    /// True motor position (counts from power-up), for tests.
    #[must_use]
    pub fn motor_position_counts(&self, motor: usize) -> f64 {
        self.motors[motor].pos
    }
    /// True gear-output position (motor counts, behind the backlash): where
    /// the tube really is, what an operator watching it sees.
    #[must_use]
    pub fn output_position_counts(&self, motor: usize) -> f64 {
        self.motors[motor].out
    }
    /// True motor velocity, for tests.
    #[must_use]
    pub fn motor_velocity_cps(&self, motor: usize) -> f64 {
        self.motors[motor].vel
    }

    pub fn inject(&mut self, f: UnitFault) {
        match f {
            UnitFault::Stall(m) => self.motors[m % 6].stall = true,
            UnitFault::EncoderLoss(m) => self.motors[m % 6].encoder_loss = true,
            UnitFault::HallMissing(a) => self.hall_missing[a % 2] = true,
            UnitFault::Slip(m) => self.motors[m % 6].slipping = true,
            UnitFault::WeakMagnet(m) => self.motors[m % 6].weak_magnet = true,
            UnitFault::ReversedEncoder(m) => self.motors[m % 6].reversed = true,
        }
    }

    /// Bytes from the console, handled at the current time. Garbage is
    /// counted and dropped; it never stops the unit.
    pub fn receive(&mut self, bytes: &[u8]) {
        let mut frames = Vec::new();
        self.decoder.push(bytes, |f| frames.push(f.and_then(protocol::decode_command)));
        for f in frames {
            match f {
                Ok(frame) => self.handle(frame.seq, frame.message),
                Err(_) => self.rejected_frames += 1,
            }
        }
    }

    /// Bytes for the console produced so far (replies and telemetry).
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    fn send(&mut self, r: &Report) {
        let bytes = protocol::encode_report(self.tx_seq, r);
        self.tx_seq = self.tx_seq.wrapping_add(1);
        self.out.extend_from_slice(&bytes);
    }

    fn drives_on(&self) -> bool {
        matches!(self.state, UnitState::Enabled | UnitState::Homing)
    }

    fn latch(&mut self, bit: u32, why: u16) {
        self.state = if bit == fault::ESTOP {
            UnitState::EStopped
        } else {
            UnitState::Faulted
        };
        self.fault_bits |= bit;
        if self.reason == reason::NONE {
            self.reason = why;
        }
        self.homing = None;
    }

    fn hold_here(&mut self) {
        for m in &mut self.motors {
            m.target = m.pos;
            m.vel_limit = self.cfg.max_velocity_cps;
        }
    }

    fn handle(&mut self, seq: u16, cmd: Command) {
        // A Hello starts a session: any sequence number is taken.
        if cmd != Command::Hello
            && let Some(last) = self.last_seq
        {
            let ahead = seq.wrapping_sub(last);
            if ahead == 0 || ahead > 32767 {
                return; // duplicate or stale
            }
        }
        self.last_seq = Some(seq);
        self.last_valid_us = self.now_us;
        match cmd {
            Command::Hello => {
                let r = Report::HelloReply {
                    protocol_version: protocol::PROTOCOL_VERSION,
                    serial: self.cfg.serial.clone(),
                    firmware: self.cfg.firmware,
                };
                self.send(&r);
            }
            Command::Heartbeat => {}
            Command::Enable => match self.state {
                UnitState::EStopped | UnitState::Faulted => self.send(&Report::Nack { seq, reason: self.reason }),
                UnitState::Idle => {
                    self.hold_here();
                    self.state = UnitState::Enabled;
                }
                UnitState::Enabled | UnitState::Homing => {}
            },
            Command::Disable => {
                if self.drives_on() {
                    self.state = UnitState::Idle;
                    self.homing = None;
                }
            }
            Command::EStop => self.latch(fault::ESTOP, reason::ESTOP_COMMANDED),
            Command::ResetEStop => {
                self.state = UnitState::Idle;
                self.fault_bits = 0;
                self.reason = reason::NONE;
                self.homing = None;
                for m in &mut self.motors {
                    m.stalled_for_us = 0;
                }
            }
            Command::MotorTargets(t) => {
                if self.state == UnitState::Enabled {
                    for (m, t) in self.motors.iter_mut().zip(t) {
                        m.target = f64::from(t.position_counts);
                        m.vel_limit = f64::from(t.max_velocity_cps).min(self.cfg.max_velocity_cps);
                    }
                } else {
                    self.send(&Report::Nack { seq, reason: self.reason });
                }
            }
            Command::Home { axis, target } => {
                if self.state == UnitState::Enabled {
                    let a = usize::from(axis);
                    self.hold_here();
                    let m = &mut self.motors[LEAD_MOTORS[a]];
                    apply_target(m, &target, self.cfg.max_velocity_cps);
                    let h = self.hall_raw(a);
                    self.homing = Some(Homing {
                        axis: a,
                        hall_min: h,
                        hall_max: h,
                    });
                    self.state = UnitState::Homing;
                } else {
                    self.send(&Report::Nack { seq, reason: self.reason });
                }
            }
        }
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
                let t = self.telemetry();
                self.send(&Report::Telemetry(Box::new(t)));
                self.next_telemetry_us += self.cfg.telemetry_period_us;
            }
        }
        self.now_us = end;
    }

    fn physics_step(&mut self) {
        let dt = self.cfg.physics_period_us as f64 * 1e-6;
        // Watchdog: drives off when the console went silent.
        if self.drives_on() && self.now_us.saturating_sub(self.last_valid_us) > self.cfg.watchdog_us {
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
            if m.slipping {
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
            let mismatch = m.slip.abs() > 200.0;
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
        // Homing: track the hall signal; at the end of the sweep a flat
        // signal is a missing sensor.
        if let Some(mut h) = self.homing {
            let raw = self.hall_raw(h.axis);
            h.hall_min = h.hall_min.min(raw);
            h.hall_max = h.hall_max.max(raw);
            self.homing = Some(h);
            let m = &self.motors[LEAD_MOTORS[h.axis]];
            if (m.target - m.pos).abs() < 2.0 && m.vel.abs() < 5.0 {
                self.homing = None;
                if f64::from(h.hall_max - h.hall_min) < 0.25 * self.cfg.hall_amplitude {
                    self.latch(fault::HALL_MISSING, reason::HALL_MISSING + h.axis as u16);
                } else {
                    self.state = UnitState::Enabled;
                }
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
        let base = 2048.0;
        let v = if self.hall_missing[axis] {
            base + noise
        } else {
            let out = self.motors[LEAD_MOTORS[axis]].out;
            let x = (out - self.truth.hall_origin_counts[axis]) / self.cfg.hall_width_counts;
            base + self.cfg.hall_amplitude * (-x * x).exp() + noise
        };
        v.round().clamp(0.0, 4095.0) as u16
    }

    fn telemetry(&mut self) -> Telemetry {
        let mut motors = [MotorTelemetry::default(); 6];
        let on = self.drives_on();
        for (i, slot) in motors.iter_mut().enumerate() {
            let noise = self.gauss() * self.cfg.magnetic_noise_counts;
            let m = &mut self.motors[i];
            let (magnitude, diag_bits) = if m.encoder_loss {
                (0, diag::COF)
            } else if m.weak_magnet {
                (700, diag::OCF | diag::COMP_HIGH)
            } else {
                (4000, diag::OCF)
            };
            if !m.encoder_loss {
                let out = m.out / self.cfg.gear_ratio[i] + m.slip;
                let sign = if m.reversed { -1.0 } else { 1.0 };
                m.mag_counts = (sign * out + noise).round() as i32;
            }
            let angle = (f64::from(m.mag_counts) + self.truth.magnet_phase_counts[i]).rem_euclid(MAGNETIC_CPT) as u16 & 0x3fff;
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
            last_seq: self.last_seq.unwrap_or(0),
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

    struct Console {
        seq: u16,
        rx: StreamDecoder,
    }
    impl Console {
        fn new() -> Self {
            Self {
                seq: 0,
                rx: StreamDecoder::new(),
            }
        }
        fn send(&mut self, unit: &mut SimUnit, c: Command) {
            self.seq = self.seq.wrapping_add(1);
            unit.receive(&encode_command(self.seq, &c));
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
        let mut u = SimUnit::new(SimConfig::default(), 1);
        let mut c = Console::new();
        c.send(&mut u, Command::Hello);
        let r = c.reports(&mut u);
        assert!(matches!(&r[0], Report::HelloReply { serial, .. } if serial == "SIM-0001"));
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
    fn telemetry_comes_at_500_hz() {
        let mut u = SimUnit::new(SimConfig::default(), 2);
        let mut c = Console::new();
        u.advance(1_000_000);
        let n = c.reports(&mut u).iter().filter(|r| matches!(r, Report::Telemetry(_))).count();
        assert!((500..=502).contains(&n), "{n}");
    }

    #[test]
    fn watchdog_turns_drives_off_within_100_ms_of_silence() {
        let mut u = SimUnit::new(SimConfig::default(), 3);
        let mut c = Console::new();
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
        let mut c = Console::new();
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
        u.receive(&encode_command(10, &Command::Enable));
        u.receive(&encode_command(10, &Command::Disable)); // duplicate seq
        assert_eq!(u.state(), UnitState::Enabled);
        u.receive(&encode_command(9, &Command::Disable)); // stale
        assert_eq!(u.state(), UnitState::Enabled);
        u.receive(&encode_command(11, &Command::Disable));
        assert_eq!(u.state(), UnitState::Idle);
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
        u.receive(&encode_command(1, &Command::Hello));
        assert!(matches!(Console::new().reports(&mut u)[0], Report::HelloReply { .. }));
    }

    #[test]
    fn same_seed_same_run() {
        let run = |seed| {
            let mut u = SimUnit::new(SimConfig::default(), seed);
            u.receive(&encode_command(1, &Command::Enable));
            for k in 0..100u16 {
                u.receive(&encode_command(k + 2, &targets([i32::from(k) * 300; 6])));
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
        let mut c = Console::new();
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

    fn sweep(fault: Option<UnitFault>) -> (SimUnit, Vec<(i32, u16)>) {
        let mut u = SimUnit::new(SimConfig::default(), 12);
        let origin = u.truth().hall_origin_counts[0];
        if let Some(f) = fault {
            u.inject(f);
        }
        let mut c = Console::new();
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
        for _ in 0..2000 {
            c.send(&mut u, Command::Heartbeat);
            u.advance(1000);
            for r in c.reports(&mut u) {
                if let Report::Telemetry(t) = r {
                    samples.push((t.motors[2].magnetic_counts, t.hall[0]));
                }
            }
            if u.state() != UnitState::Homing {
                break;
            }
        }
        (u, samples)
    }

    #[test]
    fn homing_sweep_sees_the_hall_bump_at_the_hidden_origin() {
        let (u, samples) = sweep(None);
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
    }

    #[test]
    fn a_missing_hall_sensor_fails_the_sweep() {
        let (u, _) = sweep(Some(UnitFault::HallMissing(0)));
        assert_eq!(u.state(), UnitState::Faulted);
        let mut u = u;
        u.advance(2000);
        let t = Console::new().last_telemetry(&mut u);
        assert_eq!(t.reason, reason::HALL_MISSING);
        assert_ne!(t.fault_bits & fault::HALL_MISSING, 0);
    }
}

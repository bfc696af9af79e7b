//! The actuation unit's own logic, as the firmware and the simulator run it.
//!
//! One [`Unit`] serves one console over the protocol of
//! `docs/protocol.md` (the `dissector-protocol` crate) and drives six
//! motors through the traits of [`hal`]:
//!
//! - the state machine: idle, enabled, homing, e-stopped, faulted
//!   ([`UnitState`]); drives on only when enabled or homing;
//! - sessions (protocol version 2): a Hello with a fresh nonce opens a
//!   session whose number every later frame carries; commands are taken only
//!   in the current session, from its peer, in sequence; a nonce is never
//!   taken twice since power-up; while a session is live no other peer may
//!   open one;
//! - the watchdog: drives off ([`fault::WATCHDOG`]) when no valid command
//!   came for [`UnitConfig::watchdog_us`];
//! - fault latches and their reasons: motor stall (current at its limit,
//!   the motor not turning), encoder loss (an AS5048B that does not answer
//!   or flags an invalid angle), encoder mismatch (the magnetic encoder on
//!   the gear output not following the motor's own encoder: a slipping
//!   gear), weak magnet, a hall input at a rail (an unplugged sensor);
//! - homing: a slow move of one lead, the hall sensor sampled against the
//!   lead's magnetic count, the bump's peak fitted ([`peak`]);
//! - per-motor position control with velocity limits on the motor's own
//!   encoder, at [`UnitConfig::control_period_us`];
//! - telemetry every [`UnitConfig::telemetry_period_us`] (500 Hz).
//!
//! Nothing here reads a clock or draws randomness by itself: the time of
//! each step is given, and the session numbers come from a generator seeded
//! at power-up (on hardware from its entropy source), so that a run is
//! repeatable and the simulator and the firmware agree frame for frame.

#![no_std]
// Outside input (frames) reaches this code: no unwrap, no unchecked index.
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

pub mod as5048b;
pub mod hal;
pub mod peak;

pub use dissector_protocol::UnitState;
use dissector_protocol::{
    self as protocol, Command, Frame, MotorTarget, MotorTelemetry, Report, Serial, StreamDecoder, Telemetry, diag, fault, flags, home,
    nack, reason,
};
use embedded_hal::digital::OutputPin;
use embedded_hal::pwm::SetDutyCycle;
use hal::{AnalogInput, CurrentSense, Io, QuadratureCounter};

/// Magnetic-encoder counts per turn (AS5048B, 14 bit).
pub const MAGNETIC_CPT: i32 = 16384;
/// Motors whose output is a translation (lead screws): proximal, distal.
pub const LEAD_MOTORS: [usize; 2] = [2, 5];
/// The peer of a serial line (there is only one).
pub const SERIAL_PEER: u64 = 0;
/// Hello nonces remembered (and refused if seen again) since power-up.
pub const NONCES_KEPT: usize = 256;

/// What the unit is and how it behaves; the same for its whole life.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitConfig {
    pub serial: Serial,
    pub firmware: [u8; 3],
    /// The HelloReply says "simulated".
    pub simulated: bool,
    /// Control step (250 µs: 4 kHz).
    pub control_period_us: u32,
    /// Telemetry period (2000 µs: 500 Hz).
    pub telemetry_period_us: u32,
    /// Drives off this long after the last valid command.
    pub watchdog_us: u32,
    /// A session with a valid command this recently is live: no other peer
    /// may open one.
    pub session_hold_us: u32,
    /// Position gain: commanded velocity per count of error, 1/s.
    pub position_gain: f32,
    /// The motors' top speed at full duty, counts (16384 a motor turn) per
    /// second; no target asks for more.
    pub max_velocity_cps: f32,
    /// Built-in encoder counts per motor turn.
    pub motor_cpt: i32,
    /// Motor turns per output turn (the transmission's gear ratios).
    pub gear_ratio: [f32; 6],
    /// Current limit of the drivers, mA: a motor at 99 % of it, asked to
    /// move and not turning, for [`UnitConfig::stall_us`], is stalled.
    pub current_limit_ma: f32,
    pub stall_us: u32,
    /// A hall input at a rail (0 or 4095) this long with drives on is a
    /// missing sensor.
    pub hall_rail_us: u32,
    /// A Home fit must see a bump at least this high over the background.
    pub hall_min_amplitude: f32,
    /// Output counts the magnetic encoder may differ from the motor's over
    /// one check window, plus the backlash (motor counts) divided by the gear
    /// ratio, before the difference counts as slip.
    pub slip_tolerance_counts: f32,
    pub backlash_counts: f32,
    /// Slip, output counts, summed over windows, that latches
    /// [`fault::ENCODER_MISMATCH`].
    pub slip_fault_counts: f32,
    /// The unit compares its two encoders per motor (a unit without the
    /// check can be simulated: only the console's cross-check then sees a
    /// slipping gear).
    pub slip_check: [bool; 6],
}

impl Default for UnitConfig {
    fn default() -> Self {
        Self {
            serial: protocol::serial("SIM-0001").unwrap_or_default(),
            firmware: [0, 3, 0],
            simulated: true,
            control_period_us: 250,
            telemetry_period_us: 2000,
            watchdog_us: 100_000,
            session_hold_us: 1_000_000,
            position_gain: 60.0,
            max_velocity_cps: 16384.0 * 150.0,
            motor_cpt: 2048,
            gear_ratio: [16.0, 16.0, 4.0, 16.0, 16.0, 4.0],
            current_limit_ma: 400.0,
            stall_us: 50_000,
            hall_rail_us: 100_000,
            hall_min_amplitude: 225.0,
            slip_tolerance_counts: 4.0,
            backlash_counts: 48.0,
            slip_fault_counts: 200.0,
            slip_check: [true; 6],
        }
    }
}

/// Steps of one slip-check window (10 ms at 4 kHz).
const SLIP_WINDOW_STEPS: u32 = 40;
/// Steps a Home move's lead must stand still at its target to end the move.
const HOME_STILL_STEPS: u32 = 8;

#[derive(Debug, Clone, Copy, Default)]
struct Motor {
    /// Motor position, magnetic counts (16384 a motor turn), from power-up:
    /// the extended built-in encoder scaled.
    pos: i64,
    last_qei: u16,
    qei_counts: i64,
    target: i64,
    vel_limit: f32,
    /// Magnetic encoder: tracked counts, last raw angle, diagnostics.
    mag_counts: i32,
    last_angle: Option<u16>,
    magnitude: u16,
    diag: u8,
    encoder_ok: bool,
    current_ma: i16,
    stalled_for_us: u32,
    moved_this_period: bool,
    still_steps: u32,
    // slip check window
    window_motor_start: i64,
    window_mag_start: i32,
    slip_sum: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Session {
    id: u32,
    nonce: u64,
    peer: u64,
    last_seq: Option<u16>,
    last_valid_us: u64,
}

/// Counters of what the unit dropped, for its tests and its diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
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

/// The unit.
pub struct Unit {
    cfg: UnitConfig,
    rng: fastrand::Rng,
    now_us: u64,
    next_telemetry_us: u64,
    state: UnitState,
    fault_bits: u32,
    reason: u16,
    boot_id: u32,
    referenced: bool,
    session: Option<Session>,
    seen_nonces: heapless::Deque<u64, NONCES_KEPT>,
    tx_seq: u16,
    motors: [Motor; 6],
    hall: [u16; 2],
    hall_rail_us: [u32; 2],
    homing: Option<usize>,
    sweep: peak::Sweep,
    steps: u32,
    started: bool,
    decoder: StreamDecoder,
    pub counters: Counters,
}

impl Unit {
    /// A unit at power-up: drives off, no session, not referenced; its boot
    /// identifier and session numbers drawn from `seed` (the firmware's
    /// entropy at power-up).
    #[must_use]
    pub fn new(cfg: UnitConfig, seed: u64) -> Self {
        let mut rng = fastrand::Rng::with_seed(seed);
        let boot_id = rng.u32(1..);
        Self {
            motors: [Motor {
                vel_limit: cfg.max_velocity_cps,
                ..Motor::default()
            }; 6],
            cfg,
            rng,
            now_us: 0,
            next_telemetry_us: 0,
            state: UnitState::Idle,
            fault_bits: 0,
            reason: reason::NONE,
            boot_id,
            referenced: false,
            session: None,
            seen_nonces: heapless::Deque::new(),
            tx_seq: 0,
            hall: [0; 2],
            hall_rail_us: [0; 2],
            homing: None,
            sweep: peak::Sweep::new(),
            steps: 0,
            started: false,
            decoder: StreamDecoder::new(),
            counters: Counters::default(),
        }
    }

    #[must_use]
    pub fn state(&self) -> UnitState {
        self.state
    }
    #[must_use]
    pub fn config(&self) -> &UnitConfig {
        &self.cfg
    }
    #[must_use]
    pub fn boot_id(&self) -> u32 {
        self.boot_id
    }
    /// Sets this power-up's boot identifier (0 is none: ignored).
    pub fn set_boot_id(&mut self, id: u32) {
        if id != 0 {
            self.boot_id = id;
        }
    }
    #[must_use]
    pub fn referenced(&self) -> bool {
        self.referenced
    }
    /// The peer of the current session, if any (where replies go).
    #[must_use]
    pub fn session_peer(&self) -> Option<u64> {
        self.session.map(|s| s.peer)
    }
    /// The current session's number, if any.
    #[must_use]
    pub fn session_id(&self) -> Option<u32> {
        self.session.map(|s| s.id)
    }
    /// Turns the two-encoder check of motor `m` on or off.
    pub fn set_slip_check(&mut self, m: usize, on: bool) {
        if let Some(c) = self.cfg.slip_check.get_mut(m) {
            *c = on;
        }
    }

    /// Bytes from the console on a serial line (a stream: frames end at
    /// 0x00), handled at `now_us`; replies go to `out`. Garbage is counted
    /// and dropped; it never stops the unit.
    pub fn receive(&mut self, now_us: u64, bytes: &[u8], out: &mut impl FnMut(&[u8])) {
        self.now_us = self.now_us.max(now_us);
        let mut decoder = core::mem::take(&mut self.decoder);
        decoder.push(bytes, |f| match f.and_then(protocol::decode_command) {
            Ok(frame) => self.handle(SERIAL_PEER, frame, out),
            Err(_) => self.counters.rejected_frames += 1,
        });
        self.decoder = decoder;
    }

    /// One UDP datagram from `peer`: exactly one frame, or it is dropped.
    pub fn receive_datagram(&mut self, now_us: u64, peer: u64, datagram: &[u8], out: &mut impl FnMut(&[u8])) {
        self.now_us = self.now_us.max(now_us);
        match protocol::datagram_frame(datagram).and_then(protocol::decode_command) {
            Ok(frame) => self.handle(peer, frame, out),
            Err(_) => self.counters.rejected_frames += 1,
        }
    }

    fn send(&mut self, r: &Report, out: &mut impl FnMut(&[u8])) {
        let Some(session) = self.session else { return };
        let bytes = protocol::wire_report(self.tx_seq, session.id, r);
        self.tx_seq = self.tx_seq.wrapping_add(1);
        out(&bytes);
    }

    fn drives_on(&self) -> bool {
        matches!(self.state, UnitState::Enabled | UnitState::Homing)
    }

    fn latch(&mut self, bit: u32, why: u16, out: &mut impl FnMut(&[u8])) {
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
        self.end_homing(home::ABORTED, out);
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

    fn hello(&mut self, peer: u64, nonce: u64, out: &mut impl FnMut(&[u8])) {
        if let Some(s) = self.session
            && s.nonce == nonce
            && s.peer == peer
        {
            // the same Hello again (resent before the reply arrived): the same answer
            self.hello_reply(nonce, out);
            return;
        }
        if self.seen_nonces.iter().any(|&n| n == nonce) {
            self.counters.replayed_hellos += 1;
            return;
        }
        if let Some(s) = self.session
            && s.peer != peer
            && self.now_us.saturating_sub(s.last_valid_us) < u64::from(self.cfg.session_hold_us)
        {
            self.counters.refused_hellos += 1;
            return;
        }
        if self.seen_nonces.is_full() {
            self.seen_nonces.pop_front();
        }
        let _ = self.seen_nonces.push_back(nonce);
        let old = self.session.map_or(0, |s| s.id);
        let mut id = self.rng.u32(1..);
        while id == old {
            id = self.rng.u32(1..);
        }
        // a new session starts with the drives off: nobody inherits motion
        if self.drives_on() {
            self.state = UnitState::Idle;
            self.end_homing(home::ABORTED, out);
        }
        self.session = Some(Session {
            id,
            nonce,
            peer,
            last_seq: None,
            last_valid_us: self.now_us,
        });
        self.hello_reply(nonce, out);
    }

    fn hello_reply(&mut self, nonce: u64, out: &mut impl FnMut(&[u8])) {
        let r = Report::HelloReply {
            protocol_version: protocol::PROTOCOL_VERSION,
            serial: self.cfg.serial.clone(),
            firmware: self.cfg.firmware,
            boot_id: self.boot_id,
            nonce,
            simulated: self.cfg.simulated,
        };
        self.send(&r, out);
    }

    fn nack(&mut self, seq: u16, reason: u16, out: &mut impl FnMut(&[u8])) {
        self.send(&Report::Nack { seq, reason }, out);
    }

    fn handle(&mut self, peer: u64, frame: Frame<Command>, out: &mut impl FnMut(&[u8])) {
        let Frame { seq, session, message } = frame;
        if let Command::Hello { nonce } = message {
            if session == 0 {
                self.hello(peer, nonce, out);
            } else {
                self.counters.foreign_frames += 1;
            }
            return;
        }
        // only the current session's peer, in its session, in sequence
        let now = self.now_us;
        let Some(s) = self.session.as_mut().filter(|s| s.id == session && s.peer == peer) else {
            self.counters.foreign_frames += 1;
            return;
        };
        if let Some(last) = s.last_seq {
            let ahead = seq.wrapping_sub(last);
            if ahead == 0 || ahead > 32767 {
                self.counters.foreign_frames += 1;
                return; // duplicate or stale
            }
        }
        s.last_seq = Some(seq);
        s.last_valid_us = now;
        match message {
            Command::Hello { .. } | Command::Heartbeat => {}
            Command::Enable => match self.state {
                UnitState::EStopped => self.nack(seq, nack::ESTOPPED, out),
                UnitState::Faulted => self.nack(seq, nack::FAULTED, out),
                UnitState::Idle => {
                    self.hold_here();
                    self.state = UnitState::Enabled;
                }
                UnitState::Enabled | UnitState::Homing => {}
            },
            Command::Disable => {
                if self.drives_on() {
                    self.state = UnitState::Idle;
                    self.end_homing(home::ABORTED, out);
                }
            }
            Command::EStop => self.latch(fault::ESTOP, reason::ESTOP_COMMANDED, out),
            Command::ResetEStop => {
                self.end_homing(home::ABORTED, out);
                self.state = UnitState::Idle;
                self.fault_bits = 0;
                self.reason = reason::NONE;
                for m in &mut self.motors {
                    m.stalled_for_us = 0;
                    m.slip_sum = 0.0;
                }
                self.hall_rail_us = [0; 2];
            }
            Command::MotorTargets(t) => match self.refusal() {
                None => {
                    let max = self.cfg.max_velocity_cps;
                    for (m, t) in self.motors.iter_mut().zip(t) {
                        apply_target(m, &t, max);
                    }
                }
                Some(why) => self.nack(seq, why, out),
            },
            Command::Home { axis, target } => match self.refusal() {
                None => {
                    let a = usize::from(axis).min(1);
                    self.hold_here();
                    let max = self.cfg.max_velocity_cps;
                    if let Some(m) = LEAD_MOTORS.get(a).and_then(|&l| self.motors.get_mut(l)) {
                        apply_target(m, &target, max);
                        m.still_steps = 0;
                    }
                    self.homing = Some(a);
                    self.sweep.clear();
                    self.state = UnitState::Homing;
                }
                Some(why) => self.nack(seq, why, out),
            },
            Command::MarkReferenced => match self.state {
                UnitState::EStopped => self.nack(seq, nack::ESTOPPED, out),
                UnitState::Faulted => self.nack(seq, nack::FAULTED, out),
                _ => self.referenced = true,
            },
        }
    }

    /// Ends a Home move with `outcome` (a fit of its samples when the move
    /// reached its target), and says so.
    fn end_homing(&mut self, outcome: u8, out: &mut impl FnMut(&[u8])) {
        let Some(axis) = self.homing.take() else { return };
        if self.state == UnitState::Homing {
            self.state = UnitState::Enabled;
        }
        let (outcome, peak_counts, amplitude) = if outcome == home::FOUND {
            match self.sweep.fit(self.cfg.hall_min_amplitude) {
                peak::Fit::Found { position, amplitude } => (home::FOUND, libm::roundf(position) as i32, amplitude),
                peak::Fit::Flat => (home::FLAT, 0, 0),
                peak::Fit::AtEdge => (home::AT_EDGE, 0, 0),
                peak::Fit::NotAPeak => (home::NOT_A_PEAK, 0, 0),
            }
        } else {
            (outcome, 0, 0)
        };
        let samples = self.sweep.seen.min(u32::from(u16::MAX)) as u16;
        self.send(
            &Report::HomeResult {
                axis: axis as u8,
                outcome,
                peak_counts,
                amplitude,
                samples,
            },
            out,
        );
    }

    /// One control step at `now_us` (every [`UnitConfig::control_period_us`]):
    /// reads every sensor, runs the watchdog and the fault checks, drives
    /// the motors, samples a homing sweep, and sends telemetry when due.
    pub fn step<H: IoParts>(&mut self, now_us: u64, io: &mut H, out: &mut impl FnMut(&[u8])) {
        self.now_us = now_us;
        self.read_sensors(io);
        self.check_faults(out);
        self.drive(io);
        self.sample_homing(out);
        self.steps = self.steps.wrapping_add(1);
        if now_us >= self.next_telemetry_us {
            // telemetry belongs to a session: none before the first Hello
            if self.session.is_some() {
                let t = self.telemetry();
                self.send(&Report::Telemetry(t), out);
            }
            for m in &mut self.motors {
                m.moved_this_period = false;
            }
            self.next_telemetry_us = now_us + u64::from(self.cfg.telemetry_period_us);
        }
    }

    fn read_sensors<H: IoParts>(&mut self, io: &mut H) {
        let scale = i64::from(MAGNETIC_CPT / self.cfg.motor_cpt.max(1));
        let first = !self.started;
        self.started = true;
        for i in 0..6 {
            let (qei, reading, current) = io.motor_sensors(i);
            let Some(m) = self.motors.get_mut(i) else { continue };
            if first {
                m.last_qei = qei;
            }
            let d = i64::from(qei.wrapping_sub(m.last_qei) as i16);
            m.last_qei = qei;
            m.qei_counts += d;
            let prev = m.pos;
            m.pos = m.qei_counts * scale;
            if m.pos != prev {
                m.moved_this_period = true;
                m.still_steps = 0;
            } else {
                m.still_steps = m.still_steps.saturating_add(1);
            }
            m.current_ma = current;
            match reading {
                Some(r) if r.valid() => {
                    let angle = r.angle & 0x3fff;
                    if let Some(last) = m.last_angle {
                        // the shortest way round from the last reading
                        let d = (i32::from(angle) - i32::from(last) + MAGNETIC_CPT / 2).rem_euclid(MAGNETIC_CPT) - MAGNETIC_CPT / 2;
                        m.mag_counts = m.mag_counts.wrapping_add(d);
                    }
                    m.last_angle = Some(angle);
                    m.magnitude = r.magnitude;
                    m.diag = r.diagnostics;
                    m.encoder_ok = true;
                }
                Some(r) => {
                    // an invalid angle: the count holds, the flags show why
                    m.magnitude = r.magnitude;
                    m.diag = r.diagnostics;
                    m.encoder_ok = false;
                }
                None => {
                    m.magnitude = 0;
                    m.diag = diag::COF;
                    m.encoder_ok = false;
                }
            }
        }
        for a in 0..2 {
            if let Some(h) = self.hall.get_mut(a) {
                *h = io.hall(a);
            }
        }
    }

    fn check_faults(&mut self, out: &mut impl FnMut(&[u8])) {
        let period = self.cfg.control_period_us;
        // the watchdog: drives off when the console went silent
        let last_valid = self.session.map_or(0, |s| s.last_valid_us);
        if self.drives_on() && self.now_us.saturating_sub(last_valid) > u64::from(self.cfg.watchdog_us) {
            self.latch(fault::WATCHDOG, reason::WATCHDOG_EXPIRED, out);
        }
        let on = self.drives_on();
        let window_end = self.steps.is_multiple_of(SLIP_WINDOW_STEPS);
        for i in 0..6 {
            let gear = self.cfg.gear_ratio.get(i).copied().unwrap_or(1.0).max(1.0);
            let check = self.cfg.slip_check.get(i).copied().unwrap_or(true);
            let (tol, limit) = (
                self.cfg.slip_tolerance_counts + self.cfg.backlash_counts / gear,
                self.cfg.current_limit_ma,
            );
            let Some(m) = self.motors.get_mut(i) else { continue };
            // stall: current at its limit while asked to move, not turning
            let asked = on && (m.target - m.pos).abs() > 50;
            if asked && f32::from(m.current_ma).abs() >= limit * 0.99 && m.still_steps > 0 {
                m.stalled_for_us = m.stalled_for_us.saturating_add(period);
            } else {
                m.stalled_for_us = 0;
            }
            // slip: the output's encoder against the motor's, per window
            if window_end {
                if m.encoder_ok && check {
                    let motor = (m.pos - m.window_motor_start).abs() as f32 / gear;
                    let mag = (i64::from(m.mag_counts) - i64::from(m.window_mag_start)).abs() as f32;
                    let excess = (motor - mag).abs() - tol;
                    if excess > 0.0 {
                        m.slip_sum += excess;
                    }
                }
                m.window_motor_start = m.pos;
                m.window_mag_start = m.mag_counts;
            }
        }
        for i in 0..6u16 {
            let Some(m) = self.motors.get(usize::from(i)).copied() else {
                continue;
            };
            if m.stalled_for_us > self.cfg.stall_us {
                self.latch(fault::MOTOR_STALL, reason::STALL + i, out);
            } else if !m.encoder_ok && self.drives_on() {
                self.latch(fault::ENCODER_LOSS, reason::ENCODER_LOST + i, out);
            } else if m.slip_sum > self.cfg.slip_fault_counts {
                self.latch(fault::ENCODER_MISMATCH, reason::ENCODER_MISMATCH + i, out);
            } else if m.diag & diag::COMP_HIGH != 0 && self.drives_on() {
                self.latch(fault::WEAK_MAGNET, reason::WEAK_MAGNET + i, out);
            }
        }
        // a hall input at a rail with drives on: the sensor is unplugged
        for a in 0..2u16 {
            let raw = self.hall.get(usize::from(a)).copied().unwrap_or(0);
            let on = self.drives_on();
            let Some(rail) = self.hall_rail_us.get_mut(usize::from(a)) else {
                continue;
            };
            if on && (raw == 0 || raw == 4095) {
                *rail = rail.saturating_add(period);
                if *rail >= self.cfg.hall_rail_us {
                    self.latch(fault::HALL_MISSING, reason::HALL_MISSING + a, out);
                }
            } else {
                *rail = 0;
            }
        }
    }

    fn drive<H: IoParts>(&mut self, io: &mut H) {
        let on = self.drives_on();
        let (gain, max) = (self.cfg.position_gain, self.cfg.max_velocity_cps.max(1.0));
        for i in 0..6 {
            let Some(m) = self.motors.get(i) else { continue };
            let v_cmd = if on {
                (gain * (m.target - m.pos) as f32).clamp(-m.vel_limit, m.vel_limit)
            } else {
                0.0
            };
            io.drive(i, v_cmd / max);
        }
    }

    fn sample_homing(&mut self, out: &mut impl FnMut(&[u8])) {
        let Some(axis) = self.homing else { return };
        let Some(&lead) = LEAD_MOTORS.get(axis) else { return };
        let (Some(m), Some(&h)) = (self.motors.get(lead).copied(), self.hall.get(axis)) else {
            return;
        };
        self.sweep.push(m.mag_counts, h);
        let scale = i64::from(MAGNETIC_CPT / self.cfg.motor_cpt.max(1));
        if (m.target - m.pos).abs() <= scale && m.still_steps >= HOME_STILL_STEPS {
            self.end_homing(home::FOUND, out);
        }
    }

    fn telemetry(&self) -> Telemetry {
        let on = self.drives_on();
        let motors = self.motors.map(|m| MotorTelemetry {
            motor_counts: m.qei_counts as i32,
            magnetic_counts: m.mag_counts,
            magnetic_angle: m.last_angle.unwrap_or(0) & 0x3fff,
            magnitude: m.magnitude & 0x3fff,
            diag: m.diag,
            current_ma: m.current_ma,
            state: if !on {
                0
            } else if m.stalled_for_us > 0 {
                3
            } else if m.moved_this_period {
                2
            } else {
                1
            },
        });
        Telemetry {
            unit_time_us: self.now_us as u32,
            state: self.state,
            fault_bits: self.fault_bits,
            reason: self.reason,
            last_seq: self.session.and_then(|s| s.last_seq).unwrap_or(0),
            flags: if self.referenced { flags::REFERENCED } else { 0 },
            motors,
            hall: self.hall,
        }
    }
}

fn apply_target(m: &mut Motor, t: &MotorTarget, max: f32) {
    m.target = i64::from(t.position_counts);
    m.vel_limit = (t.max_velocity_cps as f32).min(max);
}

/// How a step reaches each part of [`Io`] (implemented for it; a test can
/// implement it by hand).
pub trait IoParts {
    /// Motor `i`'s built-in encoder count, its AS5048B's reading (`None`
    /// when the chip does not answer) and its current.
    fn motor_sensors(&mut self, i: usize) -> (u16, Option<as5048b::Reading>, i16);
    /// Lead axis `a`'s hall reading.
    fn hall(&mut self, a: usize) -> u16;
    /// Drives motor `i` at `fraction` of full speed (-1 … 1): the sign on
    /// the direction line, the magnitude as PWM duty.
    fn drive(&mut self, i: usize, fraction: f32);
}

impl<Pwm, Dir, Qei, Bus, Hall, Cur> IoParts for Io<Pwm, Dir, Qei, Bus, Hall, Cur>
where
    Pwm: SetDutyCycle,
    Dir: OutputPin,
    Qei: QuadratureCounter,
    Bus: embedded_hal::i2c::I2c,
    Hall: AnalogInput,
    Cur: CurrentSense,
{
    fn motor_sensors(&mut self, i: usize) -> (u16, Option<as5048b::Reading>, i16) {
        let qei = self.qei.get_mut(i).map_or(0, QuadratureCounter::count);
        let reading = match (self.encoders.get(i), self.bus.get_mut(i)) {
            (Some(chip), Some(bus)) => chip.read(bus).ok(),
            _ => None,
        };
        let current = self.current.get_mut(i).map_or(0, CurrentSense::current_ma);
        (qei, reading, current)
    }
    fn hall(&mut self, a: usize) -> u16 {
        self.hall.get_mut(a).map_or(0, AnalogInput::read_raw)
    }
    fn drive(&mut self, i: usize, fraction: f32) {
        let f = fraction.clamp(-1.0, 1.0);
        if let Some(d) = self.dir.get_mut(i) {
            // a line that cannot be set leaves the last direction: the duty still follows
            let _ = if f < 0.0 { d.set_low() } else { d.set_high() };
        }
        if let Some(p) = self.pwm.get_mut(i) {
            let max = p.max_duty_cycle();
            let duty = libm::roundf(f.abs() * f32::from(max)) as u16;
            let _ = p.set_duty_cycle(duty.min(max));
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn the_unit_fits_a_microcontrollers_ram() {
        let size = core::mem::size_of::<Unit>();
        std::eprintln!("Unit: {size} bytes");
        assert!(size < 24 * 1024, "{size} bytes");
    }
}

//! The console-side safety supervisor: the only path from a joint target to
//! the motors.
//!
//! Every tick it takes what the unit reported, then turns the wanted joints
//! into motor targets only through: the joint ranges and the nested rule,
//! a velocity and an acceleration limit per joint, a tracking-error check
//! against the joints measured from the encoders, the sensors cross-checked
//! ([`crate::crosscheck`], once armed), the link watchdog, the unit's own
//! faults and a latched e-stop. Anything wrong turns into a
//! [`Fault`] that says, in words, what happened; the drives are disabled and
//! stay so until [`Device::reset`] and [`Device::enable`].

use crate::crosscheck::{SensorCheck, SensorFault, SensorFigures, SensorWatch};
use crate::link::{Link, LinkError, LinkEvent, LinkState, Transport, UnitInfo};
use crate::protocol::{Command, MotorTarget, Telemetry, UnitState, fault};
use dissector_core::kinematics::joint;
use dissector_core::{Joints, Robot};
use nalgebra::Vector6;
use std::fmt;

/// Limits of the supervisor, per joint in [`Joints::to_vector`] order
/// (mm, rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorConfig {
    pub max_velocity: [f64; 6],
    pub max_acceleration: [f64; 6],
    /// Commanded minus measured beyond this ...
    pub tracking_limit: [f64; 6],
    /// ... for this long is a tracking fault.
    pub tracking_time_us: u64,
    /// Velocity limit handed to the unit with each motor target, counts/s.
    pub motor_velocity_cps: u32,
    /// Heartbeat period when nothing moves.
    pub heartbeat_us: u64,
}

/// How close d_d (mm) and phi_d (rad) must be to the nested rule's values
/// before the distal tube may enter the proximal.
pub const NESTED_ENTRY_TOL: (f64, f64) = (0.02, 0.01);

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            max_velocity: [10.0, 3.0, 3.0, 10.0, 3.0, 3.0],
            max_acceleration: [100.0, 30.0, 30.0, 100.0, 30.0, 30.0],
            tracking_limit: [0.5, 0.3, 0.2, 0.5, 0.3, 0.2],
            tracking_time_us: 200_000,
            motor_velocity_cps: 16384 * 150,
            heartbeat_us: 20_000,
        }
    }
}

/// Something that stopped the drives, in words a person can act on.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// No valid frame from the unit for longer than the link timeout.
    LinkLost,
    /// The unit answers with another protocol version.
    Incompatible { version: u8 },
    /// The transport failed.
    Transport(String),
    /// The unit reported a fault.
    Unit { bits: u32, reason: u16 },
    /// The operator pressed e-stop.
    EStop,
    /// A joint is not where it was commanded.
    Tracking { joint: usize, error: f64 },
    /// The console's cross-check of the unit's sensors failed.
    Sensors(SensorFault),
}

fn unit_reason(reason: u16) -> String {
    use crate::protocol::reason as r;
    let motor = |k: u16| {
        dissector_core::transmission::Motor::ALL
            .get(usize::from(k & 0xff))
            .map_or("?", |m| m.name())
    };
    match reason {
        r::NONE => "no reason given".into(),
        r::WATCHDOG_EXPIRED => "its watchdog expired (no valid command for 100 ms)".into(),
        r::ESTOP_COMMANDED => "e-stop".into(),
        x if x & 0xff00 == r::STALL => format!("the {} motor stalled", motor(x)),
        x if x & 0xff00 == r::ENCODER_LOST => format!("the {} magnetic encoder stopped answering", motor(x)),
        x if x & 0xff00 == r::ENCODER_MISMATCH => format!("the {} encoders disagree (slipping gear?)", motor(x)),
        x if x & 0xff00 == r::WEAK_MAGNET => format!("the {} encoder magnet is too weak", motor(x)),
        x if x & 0xff00 == r::HALL_MISSING => {
            format!(
                "no hall signal on the {} translation axis",
                if x & 0xff == 0 { "proximal" } else { "distal" }
            )
        }
        x => format!("reason code 0x{x:04x}"),
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::LinkLost => write!(f, "Link to the actuation unit lost: drives stopped. Reconnecting."),
            Fault::Incompatible { version } => {
                write!(
                    f,
                    "The actuation unit speaks protocol version {version}; this console speaks {}.",
                    crate::protocol::PROTOCOL_VERSION
                )
            }
            Fault::Transport(e) => write!(f, "Link error: {e}"),
            Fault::Unit { reason, .. } => write!(f, "The actuation unit stopped: {}.", unit_reason(*reason)),
            Fault::EStop => write!(f, "E-stop pressed: drives off until reset."),
            Fault::Tracking { joint, error } => {
                write!(f, "Joint {} is {error:.3} off its command: drives stopped.", joint::NAMES[*joint])
            }
            Fault::Sensors(s) => s.fmt(f),
        }
    }
}

/// How a Home move ended, as the unit reported it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HomeResult {
    /// 0 proximal, 1 distal translation.
    pub axis: u8,
    /// `protocol::home` outcome.
    pub outcome: u8,
    /// The lead's magnetic (output) count at the hall peak, when found.
    pub peak_counts: i32,
    pub amplitude: u16,
    pub samples: u16,
}

/// What the console shows of the device, as one value.
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceSnapshot {
    pub link: LinkState,
    pub unit: Option<UnitInfo>,
    pub unit_state: Option<UnitState>,
    pub enabled: bool,
    pub estop: bool,
    pub faults: Vec<Fault>,
    /// The joints last sent (rate-limited, in range, nested rule applied).
    pub commanded: Option<Joints>,
    /// The joints measured from the magnetic encoders.
    pub measured: Option<Joints>,
    /// A joint target was clamped to its range on the last tick.
    pub limited: [bool; 6],
    pub telemetry: Option<Telemetry>,
    /// The sensor cross-check's figures, when armed.
    pub sensors: Option<SensorFigures>,
}

/// The device: link plus supervisor.
pub struct Device<T = Box<dyn Transport>> {
    link: Link<T>,
    robot: Robot,
    cfg: SupervisorConfig,
    want_enabled: bool,
    estop: bool,
    faults: Vec<Fault>,
    commanded: Option<Vector6<f64>>,
    velocity: Vector6<f64>,
    measured: Option<Joints>,
    telemetry: Option<Telemetry>,
    limited: [bool; 6],
    last_tick_us: Option<u64>,
    last_send_us: u64,
    tracking_since: [Option<u64>; 6],
    pending: Vec<Command>,
    /// Sequence numbers of the last Enable and Disable sent: once the unit
    /// has taken a later command and still reports the other state, the
    /// frame was lost (or refused) and is sent again.
    enable_seq: Option<u16>,
    disable_seq: Option<u16>,
    /// Home moves ended and not yet taken ([`Device::take_home_result`]).
    home_results: Vec<HomeResult>,
    /// Sequence number of a reset the unit has not yet acknowledged (its
    /// telemetry's `last_seq` has not reached it): older fault reports are
    /// from before the reset.
    reset_seq: Option<u16>,
    sensors: SensorWatch,
    /// The unit's power-up that the sensor check's anchor and the unit's
    /// faults belong to.
    sensors_boot: Option<u32>,
}

impl<T: Transport> Device<T> {
    #[must_use]
    pub fn new(link: Link<T>, robot: Robot, cfg: SupervisorConfig) -> Self {
        Self {
            link,
            robot,
            cfg,
            want_enabled: false,
            estop: false,
            faults: Vec::new(),
            commanded: None,
            velocity: Vector6::zeros(),
            measured: None,
            telemetry: None,
            limited: [false; 6],
            last_tick_us: None,
            last_send_us: 0,
            tracking_since: [None; 6],
            pending: Vec::new(),
            home_results: Vec::new(),
            enable_seq: None,
            disable_seq: None,
            reset_seq: None,
            sensors: SensorWatch::default(),
            sensors_boot: None,
        }
    }

    #[must_use]
    pub fn link(&self) -> &Link<T> {
        &self.link
    }
    pub fn link_mut(&mut self) -> &mut Link<T> {
        &mut self.link
    }
    #[must_use]
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// Asks for drives on; refused (false, with the reason in the faults)
    /// while a fault or the e-stop is active, or before the encoders are read.
    pub fn enable(&mut self) -> bool {
        if self.estop || !self.faults.is_empty() || self.measured.is_none() || *self.link.state() != LinkState::Connected {
            return false;
        }
        self.want_enabled = true;
        self.commanded = None; // start from where the tube is
        self.pending.push(Command::Enable);
        true
    }

    pub fn disable(&mut self) {
        self.want_enabled = false;
        self.commanded = None;
        self.pending.push(Command::Disable);
    }

    /// Latched e-stop: drives off now, until [`Device::reset`].
    pub fn estop(&mut self) {
        self.estop = true;
        self.want_enabled = false;
        self.commanded = None;
        if !self.faults.contains(&Fault::EStop) {
            self.faults.push(Fault::EStop);
        }
        // straight to the wire, not at the next tick
        let _ = self.link.send(self.last_tick_us.unwrap_or(0), &Command::EStop);
    }

    /// Clears the e-stop and faults (console and unit); drives stay off
    /// (the unit's ResetEStop leaves them off in every state, so the
    /// console must not go on believing them on).
    pub fn reset(&mut self) {
        self.estop = false;
        self.want_enabled = false;
        self.commanded = None;
        self.faults.clear();
        self.tracking_since = [None; 6];
        self.pending.push(Command::ResetEStop);
    }

    /// Arms (or disarms) the console's cross-check of the unit's sensors
    /// ([`crate::crosscheck`]); armed, it anchors the encoders' difference
    /// at the next frame, and again after every power-up of the unit.
    pub fn set_sensor_check(&mut self, check: Option<SensorCheck>) {
        self.sensors.arm(check);
        self.sensors_boot = self.link.unit().map(|u| u.boot_id);
    }

    /// The sensor check in force.
    #[must_use]
    pub fn sensor_check(&self) -> Option<&SensorCheck> {
        self.sensors.armed()
    }

    fn fault(&mut self, f: Fault) {
        if !self.faults.contains(&f) {
            self.faults.push(f);
        }
        if self.want_enabled {
            self.want_enabled = false;
            self.commanded = None;
            self.pending.push(Command::Disable);
        }
    }

    /// Replaces the robot description (a calibration applied to its
    /// transmission). Drives go off: commands from the old transmission
    /// must not continue through the new one.
    pub fn set_robot(&mut self, robot: Robot) {
        if self.want_enabled {
            self.disable();
        }
        let gearing = |r: &Robot| r.drives().map(|d| (d.sign, d.gear_ratio));
        if gearing(&robot) != gearing(&self.robot) {
            // the encoders' difference is another one through another gear
            let check = self.sensors.armed().copied();
            self.sensors.arm(check);
        }
        self.robot = robot;
        self.measured = self.telemetry.as_ref().map(|t| {
            let counts: [i64; 6] = std::array::from_fn(|i| i64::from(t.motors[i].magnetic_counts));
            self.robot.measured_joints(&counts)
        });
    }

    /// One control tick: read the unit, then send motor targets towards
    /// `target` (or a heartbeat). `target = None` holds the last command.
    pub fn tick(&mut self, now_us: u64, target: Option<&Joints>) -> DeviceSnapshot {
        let dt = self.last_tick_us.map_or(0.0, |t| now_us.saturating_sub(t) as f64 * 1e-6);
        self.poll(now_us);
        let _ = self.send_tick(now_us, dt, target);
        self.snapshot()
    }

    /// One tick of calibration: read the unit, then send `targets` (motor
    /// counts, 16384 a motor turn) as they are, or a heartbeat. No joint
    /// ranges, rate limits or tracking check apply (the joints are not yet
    /// known): the caller (the calibration wizard) keeps every target within
    /// its window. Faults and the e-stop still stop everything.
    pub fn tick_raw(&mut self, now_us: u64, targets: Option<&[MotorTarget; 6]>) -> DeviceSnapshot {
        self.poll(now_us);
        let _ = self.send_raw(now_us, targets);
        self.snapshot()
    }

    fn send_raw(&mut self, now_us: u64, targets: Option<&[MotorTarget; 6]>) -> Result<(), LinkError> {
        self.send_pending(now_us)?;
        self.commanded = None;
        let moving = self.want_enabled && self.faults.is_empty() && !self.estop && *self.link.state() == LinkState::Connected;
        if moving && let Some(t) = targets {
            if self.link.send_paced(now_us, &Command::MotorTargets(*t))?.is_some() {
                self.last_send_us = now_us;
            }
        } else if now_us.saturating_sub(self.last_send_us) >= self.cfg.heartbeat_us
            && *self.link.state() == LinkState::Connected
            && self.link.send_paced(now_us, &Command::Heartbeat)?.is_some()
        {
            self.last_send_us = now_us;
        }
        Ok(())
    }

    fn poll(&mut self, now_us: u64) {
        self.last_tick_us = Some(now_us);
        match self.link.poll(now_us) {
            Ok(events) => {
                for e in events {
                    self.on_event(now_us, e);
                }
            }
            Err(e) => self.fault(Fault::Transport(e.to_string())),
        }
        if let LinkState::Incompatible { version } = *self.link.state() {
            self.fault(Fault::Incompatible { version });
        }
    }

    fn on_event(&mut self, now_us: u64, e: LinkEvent) {
        match e {
            LinkEvent::Connected(info) => {
                self.faults.retain(|f| *f != Fault::LinkLost);
                if self.sensors_boot != Some(info.boot_id) {
                    // another power-up: its counts restarted at zero (the
                    // sensor check anchors again), and what the unit or the
                    // checks found in the last one is gone with it (the
                    // operator's e-stop and link errors stay)
                    let check = self.sensors.armed().copied();
                    self.sensors.arm(check);
                    self.sensors_boot = Some(info.boot_id);
                    self.faults
                        .retain(|f| !matches!(f, Fault::Unit { .. } | Fault::Tracking { .. } | Fault::Sensors(_)));
                    self.tracking_since = [None; 6];
                }
            }
            LinkEvent::Lost => self.fault(Fault::LinkLost),
            LinkEvent::Telemetry(t) => {
                let counts: [i64; 6] = std::array::from_fn(|i| i64::from(t.motors[i].magnetic_counts));
                let measured = self.robot.measured_joints(&counts);
                self.measured = Some(measured);
                if let Some(rs) = self.reset_seq
                    && t.last_seq.wrapping_sub(rs) < 32768
                {
                    self.reset_seq = None;
                }
                // the unit has taken what was sent at `seq` or later
                let taken = |seq: Option<u16>| seq.is_some_and(|s| t.last_seq.wrapping_sub(s) < 32768);
                if self.want_enabled && t.state == UnitState::Idle && taken(self.enable_seq) && !self.pending.contains(&Command::Enable) {
                    self.enable_seq = None;
                    self.pending.push(Command::Enable);
                }
                let on = matches!(t.state, UnitState::Enabled | UnitState::Homing);
                if !self.want_enabled && on && taken(self.disable_seq) && !self.pending.contains(&Command::Disable) {
                    self.disable_seq = None;
                    self.pending.push(Command::Disable);
                }
                let stale = self.reset_seq.is_some() || self.pending.contains(&Command::ResetEStop);
                if t.fault_bits != 0 && !stale && !(t.fault_bits == fault::ESTOP && self.estop) {
                    self.fault(Fault::Unit {
                        bits: t.fault_bits,
                        reason: t.reason,
                    });
                }
                self.check_tracking(now_us, &measured);
                if !self.faults.iter().any(|f| matches!(f, Fault::Sensors(_)))
                    && let Some(s) = self.sensors.observe(now_us, &t, &self.robot, &measured)
                {
                    self.fault(Fault::Sensors(s));
                }
                self.telemetry = Some(*t);
            }
            LinkEvent::HomeResult {
                axis,
                outcome,
                peak_counts,
                amplitude,
                samples,
            } => self.home_results.push(HomeResult {
                axis,
                outcome,
                peak_counts,
                amplitude,
                samples,
            }),
            LinkEvent::Nack { .. } | LinkEvent::BadFrame => {}
        }
    }

    fn check_tracking(&mut self, now_us: u64, measured: &Joints) {
        let (Some(cmd), true) = (self.commanded, self.want_enabled) else {
            self.tracking_since = [None; 6];
            return;
        };
        // Raw measured joints against the command: the motors follow the
        // commanded values, and near q_d = 0 the nested rule applied to a
        // noisy measurement would force a d_d the motors were never sent.
        let m = measured.to_vector();
        for i in 0..6 {
            let err = (cmd[i] - m[i]).abs();
            if err > self.cfg.tracking_limit[i] {
                let since = *self.tracking_since[i].get_or_insert(now_us);
                if now_us.saturating_sub(since) >= self.cfg.tracking_time_us {
                    self.fault(Fault::Tracking { joint: i, error: err });
                }
            } else {
                self.tracking_since[i] = None;
            }
        }
    }

    fn send_pending(&mut self, now_us: u64) -> Result<(), LinkError> {
        let pending = std::mem::take(&mut self.pending);
        for c in &pending {
            let seq = self.link.send(now_us, c)?;
            match c {
                Command::ResetEStop => self.reset_seq = Some(seq),
                Command::Enable => self.enable_seq = Some(seq),
                Command::Disable => self.disable_seq = Some(seq),
                _ => {}
            }
            self.last_send_us = now_us;
        }
        Ok(())
    }

    fn send_tick(&mut self, now_us: u64, dt: f64, target: Option<&Joints>) -> Result<(), LinkError> {
        self.send_pending(now_us)?;
        self.limited = [false; 6];
        let moving = self.want_enabled && self.faults.is_empty() && !self.estop && *self.link.state() == LinkState::Connected;
        if moving && let Some(measured) = self.measured {
            let start = *self.commanded.get_or_insert_with(|| self.robot.in_force(&measured).to_vector());
            let goal = target.map_or(start, |t| self.clamp_to_ranges(t));
            let next = self.rate_limit(&start, &goal, dt);
            let next = self.nested_entry(&start, next);
            self.commanded = Some(next);
            let cmd = self.motor_targets(&Joints::from_vector(&next));
            if self.link.send_paced(now_us, &cmd)?.is_some() {
                self.last_send_us = now_us;
            }
            return Ok(());
        }
        if now_us.saturating_sub(self.last_send_us) >= self.cfg.heartbeat_us
            && *self.link.state() == LinkState::Connected
            && self.link.send_paced(now_us, &Command::Heartbeat)?.is_some()
        {
            self.last_send_us = now_us;
        }
        Ok(())
    }

    /// The nested rule without a jump: the distal tube enters the proximal
    /// (q_d < 0) only once its bend and plane match what the rule forces
    /// there (within [`NESTED_ENTRY_TOL`]); until then it waits at q_d = 0
    /// while the rate-limited d_d and phi_d converge. Once nested, the
    /// forced values are taken (they change with d_p, continuously).
    fn nested_entry(&self, start: &Vector6<f64>, next: Vector6<f64>) -> Vector6<f64> {
        if next[joint::Q_D] >= 0.0 {
            return next;
        }
        let forced = self.robot.in_force(&Joints::from_vector(&next)).to_vector();
        let matches = (next[joint::D_D] - forced[joint::D_D]).abs() <= NESTED_ENTRY_TOL.0 && next[joint::PHI_D].abs() <= NESTED_ENTRY_TOL.1;
        if start[joint::Q_D] < 0.0 || matches {
            forced
        } else {
            let mut held = next;
            held[joint::Q_D] = 0.0;
            held
        }
    }

    /// Joint ranges and the nested rule.
    fn clamp_to_ranges(&mut self, t: &Joints) -> Vector6<f64> {
        let ranges = self.robot.joints.as_array();
        let v = t.to_vector();
        let mut out = Vector6::zeros();
        for i in 0..6 {
            let x = if v[i].is_finite() {
                v[i]
            } else {
                self.commanded.map_or(ranges[i].mid(), |c| c[i])
            };
            out[i] = ranges[i].clamp(x);
            if out[i] != x {
                self.limited[i] = true;
            }
        }
        self.robot.in_force(&Joints::from_vector(&out)).to_vector()
    }

    /// At most `max_velocity` and `max_acceleration` per joint over `dt`.
    fn rate_limit(&mut self, from: &Vector6<f64>, to: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        if dt <= 0.0 {
            self.velocity = Vector6::zeros();
            return *from;
        }
        let mut next = *from;
        for i in 0..6 {
            let want_v = (to[i] - from[i]) / dt;
            let vmax = self.cfg.max_velocity[i];
            let amax = self.cfg.max_acceleration[i];
            // slow enough to stop at the goal, in whole ticks of at most
            // `amax * dt` less speed each: the speed v from which
            // v dt + (v - a dt) dt + ... reaches no further than d (the
            // continuous sqrt(2 a d) overshoots by several ticks' travel)
            let step_v = amax * dt;
            let stop_v = step_v * ((2.0 * (to[i] - from[i]).abs() / (step_v * dt) + 0.25).sqrt() - 0.5);
            let v_cap = vmax.min(stop_v.max(amax * dt));
            let v = want_v.clamp(-v_cap, v_cap);
            let v = v.clamp(self.velocity[i] - amax * dt, self.velocity[i] + amax * dt);
            self.velocity[i] = v;
            next[i] = from[i] + v * dt;
        }
        next
    }

    fn motor_targets(&self, j: &Joints) -> Command {
        let angles = self.robot.motor_angles(j);
        let counts = Robot::counts_from_motor_angles(&angles, self.robot.transmission.magnetic_counts_per_turn);
        Command::MotorTargets(std::array::from_fn(|i| MotorTarget {
            position_counts: counts[i].clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32,
            max_velocity_cps: self.cfg.motor_velocity_cps,
        }))
    }

    /// The oldest Home result not yet taken.
    pub fn take_home_result(&mut self) -> Option<HomeResult> {
        (!self.home_results.is_empty()).then(|| self.home_results.remove(0))
    }

    /// Sends a Home move of lead `axis` to `target` (raw mode, for homing;
    /// refused unless the drives are on and nothing is faulted).
    pub fn home(&mut self, axis: u8, target: MotorTarget) -> bool {
        if !self.want_enabled || !self.faults.is_empty() || self.estop || axis > 1 {
            return false;
        }
        self.pending.push(Command::Home { axis, target });
        true
    }

    /// Tells the unit it is homed: its counts are referenced from now on.
    pub fn mark_referenced(&mut self) {
        self.pending.push(Command::MarkReferenced);
    }

    /// Drives wanted on (cheap; [`Device::snapshot`] copies everything).
    #[must_use]
    pub fn is_enabled(&self) -> bool {
        self.want_enabled
    }

    /// The e-stop is latched.
    #[must_use]
    pub fn is_estopped(&self) -> bool {
        self.estop
    }

    /// The joints measured from the magnetic encoders, last frame.
    #[must_use]
    pub fn measured(&self) -> Option<Joints> {
        self.measured
    }

    /// The joints last commanded, or else the measured ones.
    #[must_use]
    pub fn joints(&self) -> Option<Joints> {
        self.commanded.map(|c| Joints::from_vector(&c)).or(self.measured)
    }

    #[must_use]
    pub fn snapshot(&self) -> DeviceSnapshot {
        DeviceSnapshot {
            link: self.link.state().clone(),
            unit: self.link.unit().cloned(),
            unit_state: self.telemetry.as_ref().map(|t| t.state),
            enabled: self.want_enabled,
            estop: self.estop,
            faults: self.faults.clone(),
            commanded: self.commanded.map(|c| Joints::from_vector(&c)),
            measured: self.measured,
            limited: self.limited,
            telemetry: self.telemetry.clone(),
            sensors: self.sensors.figures(),
        }
    }
}

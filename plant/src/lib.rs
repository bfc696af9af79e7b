//! The simulated hardware of the actuation unit, behind the traits the
//! unit's logic (`dissector-unit`) drives and reads: six DC motors with
//! first-order velocity dynamics, current limit and gear backlash; per motor
//! a built-in encoder on the shaft (a quadrature counter) and an AS5048B on
//! the gear output (on one of three I²C buses, two chips a bus); a DRV5055
//! hall sensor on each lead axis, with a field bump whose peak is the axis'
//! origin; faults to inject.
//!
//! `no_std` and `f64` through `libm`, so the console's simulator (on the
//! host) and the firmware's QEMU build (on a Cortex-M4) compute the same
//! numbers bit for bit from the same seed.
//!
//! Nothing here is the unit's logic: no watchdog, no state, no control law.
//! The plant takes a drive fraction per motor (direction line and PWM duty)
//! and answers encoder, ADC and bus reads.

#![no_std]

use core::cell::RefCell;
use dissector_protocol::diag;
use dissector_unit::IoParts;
use dissector_unit::as5048b::{self, As5048b};
use dissector_unit::hal::{AnalogInput, CurrentSense, Io, QuadratureCounter};

/// Magnetic-encoder counts per turn (AS5048B).
pub const MAGNETIC_CPT: f64 = 16384.0;
/// Motors whose output is a translation (lead screws): proximal, distal.
pub const LEAD_MOTORS: [usize; 2] = dissector_unit::LEAD_MOTORS;
/// Each motor's AS5048B: bus (0 … 2) and address.
pub const ENCODER_BUS: [(usize, u8); 6] = [
    (0, as5048b::address(false, false)),
    (0, as5048b::address(true, false)),
    (1, as5048b::address(false, false)),
    (1, as5048b::address(true, false)),
    (2, as5048b::address(false, false)),
    (2, as5048b::address(true, false)),
];

#[derive(Debug, Clone, PartialEq)]
pub struct PlantConfig {
    /// Velocity time constant of each motor.
    pub motor_time_constant_s: f64,
    /// Motor speed at full duty, counts (16384 a motor turn) per second.
    pub max_velocity_cps: f64,
    pub current_limit_ma: f64,
    /// Backlash between motor and output, motor counts.
    pub backlash_counts: f64,
    /// Motor turns per output turn, per motor.
    pub gear_ratio: [f64; 6],
    /// Built-in encoder counts per motor turn.
    pub motor_cpt: f64,
    /// Standard deviation of the magnetic-encoder noise, counts.
    pub magnetic_noise_counts: f64,
    /// Hall bump: height (ADC counts) and half-width (lead-motor counts).
    pub hall_amplitude: f64,
    pub hall_width_counts: f64,
    pub hall_noise: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            motor_time_constant_s: 0.005,
            max_velocity_cps: 16384.0 * 150.0, // 150 turns/s (9000 rpm)
            current_limit_ma: 400.0,
            backlash_counts: 40.0,
            gear_ratio: [16.0, 16.0, 4.0, 16.0, 16.0, 4.0],
            motor_cpt: 2048.0,
            magnetic_noise_counts: 0.7,
            hall_amplitude: 900.0,
            hall_width_counts: 16384.0,
            hall_noise: 1.5,
        }
    }
}

/// Where this unit's parts sit: what calibration and homing must find.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Layout {
    /// Output position of each motor at power-up, output counts from the
    /// joint's zero (the pose the unit woke in).
    pub abs0: [f64; 6],
    /// The raw angle each magnet reads with its output at the joint's zero.
    pub magnet_zero_angle: [f64; 6],
    /// +1 when the output turns with its motor, -1 against it.
    pub direction: [f64; 6],
    /// Output position (lead-motor counts from power-up, behind the
    /// backlash) of each hall peak.
    pub hall_origin_counts: [f64; 2],
}

/// Faults the plant can be given.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorFaults {
    /// Blocked: does not move.
    pub stall: bool,
    /// The AS5048B flags an invalid angle (CORDIC overflow, no field).
    pub encoder_loss: bool,
    /// The AS5048B does not answer on its bus.
    pub encoder_absent: bool,
    /// The gear slips: the output follows only 70 % of the motion.
    pub slipping: bool,
    /// The magnet is too weak.
    pub weak_magnet: bool,
    /// The magnet is too close to the sensor (magnitude high, COMP low).
    pub strong_magnet: bool,
}

#[derive(Debug, Clone, Copy, Default)]
struct Motor {
    /// Shaft position, counts (16384 a motor turn) from power-up.
    pos: f64,
    vel: f64,
    /// Output position behind the backlash, motor counts from power-up.
    out: f64,
    /// Drive: -1 … 1 of full speed.
    drive: f64,
    current_ma: f64,
    /// Accumulated slip of the output against the motor, output counts.
    slip: f64,
    faults: MotorFaults,
}

/// The plant.
#[derive(Debug, Clone)]
pub struct Plant {
    pub cfg: PlantConfig,
    pub layout: Layout,
    rng: fastrand::Rng,
    motors: [Motor; 6],
    pub hall_missing: [bool; 2],
    /// Each hall input's noise, times the configured `hall_noise` (1: as
    /// designed; a loose connector or a motor's interference is more).
    pub hall_noise_gain: [f64; 2],
}

impl Plant {
    #[must_use]
    pub fn new(cfg: PlantConfig, layout: Layout, seed: u64) -> Self {
        Self {
            cfg,
            layout,
            rng: fastrand::Rng::with_seed(seed ^ 0x5157_0000),
            motors: [Motor::default(); 6],
            hall_missing: [false; 2],
            hall_noise_gain: [1.0; 2],
        }
    }

    /// Power off and on: every motor at rest, counts from zero, in the
    /// pose `layout` says; faults stay.
    pub fn power_up(&mut self, layout: Layout, seed: u64) {
        self.layout = layout;
        self.rng = fastrand::Rng::with_seed(seed ^ 0x5157_0000);
        for m in &mut self.motors {
            *m = Motor {
                faults: m.faults,
                ..Motor::default()
            };
        }
    }

    pub fn faults_mut(&mut self, m: usize) -> Option<&mut MotorFaults> {
        self.motors.get_mut(m).map(|m| &mut m.faults)
    }

    #[must_use]
    pub fn motor_position_counts(&self, m: usize) -> f64 {
        self.motors.get(m).map_or(0.0, |m| m.pos)
    }
    #[must_use]
    pub fn output_position_counts(&self, m: usize) -> f64 {
        self.motors.get(m).map_or(0.0, |m| m.out)
    }
    #[must_use]
    pub fn motor_velocity_cps(&self, m: usize) -> f64 {
        self.motors.get(m).map_or(0.0, |m| m.vel)
    }

    /// How far motor `m`'s output has physically moved since power-up
    /// (output counts), and what its magnetic encoder makes of it.
    #[must_use]
    pub fn output_moved(&self, m: usize) -> f64 {
        let (Some(mo), Some(d), Some(g)) = (self.motors.get(m), self.layout.direction.get(m), self.cfg.gear_ratio.get(m)) else {
            return 0.0;
        };
        d * mo.out / g
    }

    /// Sets motor `m`'s drive, -1 … 1 of full speed.
    pub fn set_drive(&mut self, m: usize, fraction: f64) {
        if let Some(mo) = self.motors.get_mut(m) {
            mo.drive = fraction.clamp(-1.0, 1.0);
        }
    }

    /// Moves the plant on by `dt_us`.
    pub fn step(&mut self, dt_us: u32) {
        let dt = f64::from(dt_us) * 1e-6;
        let alpha = (dt / self.cfg.motor_time_constant_s).min(1.0);
        let (limit, vmax, half) = (self.cfg.current_limit_ma, self.cfg.max_velocity_cps, 0.5 * self.cfg.backlash_counts);
        for (m, &g) in self.motors.iter_mut().zip(&self.cfg.gear_ratio) {
            let v_cmd = m.drive * vmax;
            let prev = m.pos;
            if m.faults.stall {
                m.vel = 0.0;
            } else {
                m.vel += (v_cmd - m.vel) * alpha;
                m.pos += m.vel * dt;
            }
            // current: what accelerating takes (velocity error) plus
            // friction, saturating at the limit; a blocked motor asked to
            // move sits there
            let on = m.drive != 0.0;
            let friction = if libm::fabs(m.vel) > 1.0 {
                0.05 * limit * libm::copysign(1.0, m.vel)
            } else {
                0.0
            };
            let demand = 20.0 * limit * (v_cmd - m.vel) / vmax + friction;
            m.current_ma = if on { demand.clamp(-limit, limit) } else { 0.0 };
            if m.pos - m.out > half {
                m.out = m.pos - half;
            } else if m.out - m.pos > half {
                m.out = m.pos + half;
            }
            if m.faults.slipping {
                m.slip -= 0.3 * (m.pos - prev) / g;
            }
        }
    }

    /// Roughly normal noise of unit deviation (Irwin–Hall of four uniform
    /// draws: no transcendental function, cheap on a microcontroller).
    fn noise(&mut self) -> f64 {
        let s = self.rng.f64() + self.rng.f64() + self.rng.f64() + self.rng.f64();
        (s - 2.0) * 1.732_050_807_568_877_2
    }

    /// Motor `m`'s built-in encoder, as its 16-bit counter reads.
    #[must_use]
    pub fn quadrature(&self, m: usize) -> u16 {
        let pos = self.motors.get(m).map_or(0.0, |m| m.pos);
        libm::round(pos * self.cfg.motor_cpt / MAGNETIC_CPT) as i64 as u16
    }

    /// Motor `m`'s AS5048B registers 0xFA … 0xFF (AGC, diagnostics,
    /// magnitude, angle), read now; `None` when it does not answer.
    pub fn encoder_registers(&mut self, m: usize) -> Option<[u8; 6]> {
        let noise = self.noise() * self.cfg.magnetic_noise_counts;
        let moved = self.output_moved(m);
        let mo = self.motors.get(m)?;
        let f = mo.faults;
        if f.encoder_absent {
            return None;
        }
        let (agc, magnitude, d) = if f.encoder_loss {
            (255u8, 0u16, diag::COF)
        } else if f.weak_magnet {
            (255, 700, diag::OCF | diag::COMP_HIGH)
        } else if f.strong_magnet {
            (0, 14000, diag::OCF | diag::COMP_LOW)
        } else {
            (128, 4000, diag::OCF)
        };
        let abs0 = self.layout.abs0.get(m).copied().unwrap_or(0.0);
        let zero = self.layout.magnet_zero_angle.get(m).copied().unwrap_or(0.0);
        let angle = if f.encoder_loss {
            0
        } else {
            (rem_euclid(libm::round(abs0 + moved + mo.slip + noise + zero), MAGNETIC_CPT) as u16) & 0x3fff
        };
        let (mh, ml) = as5048b::split14(magnitude);
        let (ah, al) = as5048b::split14(angle);
        Some([agc, d, mh, ml, ah, al])
    }

    /// Lead axis `a`'s hall sensor, raw ADC counts.
    pub fn hall(&mut self, a: usize) -> u16 {
        let noise = self.noise() * self.cfg.hall_noise * self.hall_noise_gain.get(a).copied().unwrap_or(1.0);
        if self.hall_missing.get(a).copied().unwrap_or(true) {
            return 0; // an unplugged input, pulled low
        }
        let (Some(&lead), Some(&origin)) = (LEAD_MOTORS.get(a), self.layout.hall_origin_counts.get(a)) else {
            return 0;
        };
        let out = self.motors.get(lead).map_or(0.0, |m| m.out);
        let x = (out - origin) / self.cfg.hall_width_counts;
        let v = 2048.0 + self.cfg.hall_amplitude * libm::exp(-x * x) + noise;
        libm::round(v).clamp(1.0, 4094.0) as u16
    }

    #[must_use]
    pub fn current_ma(&self, m: usize) -> i16 {
        self.motors.get(m).map_or(0, |m| libm::round(m.current_ma) as i16)
    }
}

/// `x` modulo `m`, in `0 .. m` (`f64::rem_euclid` is in std only).
fn rem_euclid(x: f64, m: f64) -> f64 {
    let r = libm::fmod(x, m);
    if r < 0.0 { r + m } else { r }
}

// ---- the plant behind the unit's traits ----

/// A part of the plant: which one, and the plant it belongs to.
#[derive(Debug, Clone, Copy)]
pub struct Part<'a> {
    pub plant: &'a RefCell<Plant>,
    pub index: usize,
}

/// A motor's PWM channel (duty) and direction line: the plant's drive is
/// their product when the duty is written.
#[derive(Debug, Clone, Copy)]
pub struct Pwm<'a> {
    part: Part<'a>,
    forward: &'a core::cell::Cell<bool>,
}
/// A motor's direction line.
#[derive(Debug, Clone, Copy)]
pub struct Dir<'a> {
    forward: &'a core::cell::Cell<bool>,
}

/// PWM resolution of the simulated drivers (a 16-bit timer).
pub const PWM_MAX: u16 = u16::MAX;

impl embedded_hal::pwm::ErrorType for Pwm<'_> {
    type Error = core::convert::Infallible;
}
impl embedded_hal::pwm::SetDutyCycle for Pwm<'_> {
    fn max_duty_cycle(&self) -> u16 {
        PWM_MAX
    }
    fn set_duty_cycle(&mut self, duty: u16) -> Result<(), Self::Error> {
        let f = f64::from(duty) / f64::from(PWM_MAX);
        let f = if self.forward.get() { f } else { -f };
        self.part.plant.borrow_mut().set_drive(self.part.index, f);
        Ok(())
    }
}
impl embedded_hal::digital::ErrorType for Dir<'_> {
    type Error = core::convert::Infallible;
}
impl embedded_hal::digital::OutputPin for Dir<'_> {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        self.forward.set(false);
        Ok(())
    }
    fn set_high(&mut self) -> Result<(), Self::Error> {
        self.forward.set(true);
        Ok(())
    }
}
impl QuadratureCounter for Part<'_> {
    fn count(&mut self) -> u16 {
        self.plant.borrow().quadrature(self.index)
    }
}
impl AnalogInput for Part<'_> {
    fn read_raw(&mut self) -> u16 {
        self.plant.borrow_mut().hall(self.index)
    }
}
impl CurrentSense for Part<'_> {
    fn current_ma(&mut self) -> i16 {
        self.plant.borrow().current_ma(self.index)
    }
}

/// One of the three I²C buses, with its two AS5048B.
#[derive(Debug, Clone, Copy)]
pub struct Bus<'a> {
    pub plant: &'a RefCell<Plant>,
    pub bus: usize,
}

impl embedded_hal::i2c::ErrorType for Bus<'_> {
    type Error = embedded_hal::i2c::ErrorKind;
}

impl embedded_hal::i2c::I2c for Bus<'_> {
    fn transaction(&mut self, address: u8, operations: &mut [embedded_hal::i2c::Operation<'_>]) -> Result<(), Self::Error> {
        use embedded_hal::i2c::{ErrorKind, NoAcknowledgeSource, Operation};
        let Some(m) = ENCODER_BUS.iter().position(|&(b, a)| b == self.bus && a == address) else {
            return Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
        };
        let mut pointer = 0u8;
        for op in operations {
            match op {
                Operation::Write(bytes) => {
                    if let Some(&p) = bytes.first() {
                        pointer = p;
                    }
                }
                Operation::Read(buf) => {
                    let regs = self
                        .plant
                        .borrow_mut()
                        .encoder_registers(m)
                        .ok_or(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address))?;
                    for b in buf.iter_mut() {
                        *b = match pointer {
                            0xFA..=0xFF => regs.get(usize::from(pointer - 0xFA)).copied().unwrap_or(0),
                            _ => 0,
                        };
                        pointer = pointer.wrapping_add(1);
                    }
                }
            }
        }
        Ok(())
    }
}

/// Per-motor direction lines' state (what the driver chip latches).
pub type DirLatch = [core::cell::Cell<bool>; 6];

/// The unit's [`Io`], wired to the plant.
pub type PlantIo<'a> = Io<Pwm<'a>, Dir<'a>, Part<'a>, Bus<'a>, Part<'a>, Part<'a>>;

/// Wires the unit's I/O to `plant`; `dirs` holds the direction lines.
#[must_use]
pub fn io<'a>(plant: &'a RefCell<Plant>, dirs: &'a DirLatch) -> PlantIo<'a> {
    let part = |index| Part { plant, index };
    Io {
        pwm: core::array::from_fn(|i| Pwm {
            part: part(i),
            forward: &dirs[i],
        }),
        dir: core::array::from_fn(|i| Dir { forward: &dirs[i] }),
        qei: core::array::from_fn(part),
        bus: ENCODER_BUS.map(|(bus, _)| Bus { plant, bus }),
        encoders: ENCODER_BUS.map(|(_, a)| As5048b::new(a)),
        hall: core::array::from_fn(part),
        current: core::array::from_fn(part),
    }
}

// ---- the unit and the plant in lock step ----

/// A deterministic 64-bit mix (splitmix64).
#[must_use]
pub const fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of the unit's own generator (boot identifier, session numbers)
/// at a simulated power-up from `seed`.
#[must_use]
pub const fn unit_seed(seed: u64) -> u64 {
    mix(seed ^ 0xB007)
}

/// The layout of the unit demo mode ships a calibration for: at the
/// joints' zero, magnets reading 0 there, gears turning with their motors.
#[must_use]
pub fn ideal_layout() -> Layout {
    Layout {
        direction: [1.0; 6],
        ..Layout::default()
    }
}

/// Where a [`StepTimer`] is told a step stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    /// Before the plant's step.
    Start,
    /// The plant has stepped; the unit's step begins.
    PlantDone,
    /// The unit's step is done; of its time, this many ticks were spent in
    /// the I/O calls (the simulated sensors and drives, which a real board
    /// replaces with its peripherals).
    UnitDone { io_ticks: u64 },
}

/// Told where each step stands (the firmware times its steps with it).
pub trait StepTimer {
    fn mark(&mut self, at: Mark);
    /// A clock for timing the I/O calls; 0 when nobody times them.
    fn ticks(&mut self) -> u64 {
        0
    }
}
impl StepTimer for () {
    fn mark(&mut self, _: Mark) {}
}

/// The unit's I/O with the time spent in each call counted.
struct Timed<'t, T: StepTimer, I> {
    io: I,
    timer: &'t mut T,
    spent: u64,
}

impl<T: StepTimer, I: IoParts> Timed<'_, T, I> {
    fn timed<R>(&mut self, f: impl FnOnce(&mut I) -> R) -> R {
        let a = self.timer.ticks();
        let r = f(&mut self.io);
        self.spent += self.timer.ticks().saturating_sub(a);
        r
    }
}

impl<T: StepTimer, I: IoParts> IoParts for Timed<'_, T, I> {
    fn motor_sensors(&mut self, i: usize) -> (u16, Option<as5048b::Reading>, i16) {
        self.timed(|io| io.motor_sensors(i))
    }
    fn hall(&mut self, a: usize) -> u16 {
        self.timed(|io| io.hall(a))
    }
    fn drive(&mut self, i: usize, fraction: f32) {
        self.timed(|io| io.drive(i, fraction));
    }
}

/// The unit's logic and the plant in lock step: at each control step the
/// plant moves on to the step's time with the drive the unit last set, then
/// the unit reads its sensors and drives. The console's simulator and the
/// firmware's QEMU build both run this, so the same commands at the same
/// times give the same bytes.
pub struct Simulation {
    pub unit: dissector_unit::Unit,
    pub plant: RefCell<Plant>,
    dirs: DirLatch,
    next_step_us: u64,
    plant_us: u64,
    period_us: u32,
}

impl Simulation {
    #[must_use]
    pub fn new(unit: dissector_unit::Unit, plant: Plant) -> Self {
        let period_us = unit.config().control_period_us.max(1);
        Self {
            unit,
            plant: RefCell::new(plant),
            dirs: Default::default(),
            next_step_us: 0,
            plant_us: 0,
            period_us,
        }
    }

    /// When the next control step falls (unit time, µs since power-up).
    #[must_use]
    pub fn next_step_us(&self) -> u64 {
        self.next_step_us
    }

    /// Runs every control step due at or before `t_us`.
    pub fn advance_to(&mut self, t_us: u64, out: &mut impl FnMut(&[u8])) {
        self.advance_timed(t_us, out, &mut ());
    }

    /// [`Simulation::advance_to`], telling `timer` where each step stands.
    pub fn advance_timed(&mut self, t_us: u64, out: &mut impl FnMut(&[u8]), timer: &mut impl StepTimer) {
        while self.next_step_us <= t_us {
            let t = self.next_step_us;
            timer.mark(Mark::Start);
            if t > self.plant_us {
                self.plant.get_mut().step((t - self.plant_us).min(u64::from(u32::MAX)) as u32);
                self.plant_us = t;
            }
            timer.mark(Mark::PlantDone);
            let mut timed = Timed {
                io: io(&self.plant, &self.dirs),
                timer: &mut *timer,
                spent: 0,
            };
            self.unit.step(t, &mut timed, out);
            let io_ticks = timed.spent;
            timer.mark(Mark::UnitDone { io_ticks });
            self.next_step_us += u64::from(self.period_us);
        }
    }

    /// Bytes of a serial line, received at `t_us` (after the steps due by then).
    pub fn receive(&mut self, t_us: u64, bytes: &[u8], out: &mut impl FnMut(&[u8])) {
        self.unit.receive(t_us, bytes, out);
    }
}

//! What the unit drives and reads, as traits.
//!
//! Where embedded-hal 1.0 has a trait it is used: PWM duty
//! ([`embedded_hal::pwm::SetDutyCycle`]), the direction line
//! ([`embedded_hal::digital::OutputPin`]) and the I²C bus of the AS5048B
//! encoders ([`embedded_hal::i2c::I2c`]). It has none for a quadrature
//! counter, an ADC input or a clock (embedded-hal 1.0 dropped its ADC and
//! timer traits), so those are the three small traits here, each a register
//! read on a microcontroller.

use crate::as5048b::As5048b;
use embedded_hal::digital::OutputPin;
use embedded_hal::i2c::I2c;
use embedded_hal::pwm::SetDutyCycle;

/// A hardware quadrature counter (a timer in encoder mode): the motor's
/// built-in encoder. The count wraps at 16 bits; the unit extends it.
pub trait QuadratureCounter {
    fn count(&mut self) -> u16;
}

/// An analog input, as raw 12-bit ADC counts (0 … 4095): a DRV5055 hall
/// sensor's output.
pub trait AnalogInput {
    fn read_raw(&mut self) -> u16;
}

/// A motor driver's current sense, in milliamperes (signed with the drive
/// direction).
pub trait CurrentSense {
    fn current_ma(&mut self) -> i16;
}

/// A monotonic clock in microseconds since power-up.
pub trait Monotonic {
    fn now_us(&mut self) -> u64;
}

impl<T: QuadratureCounter + ?Sized> QuadratureCounter for &mut T {
    fn count(&mut self) -> u16 {
        T::count(self)
    }
}
impl<T: AnalogInput + ?Sized> AnalogInput for &mut T {
    fn read_raw(&mut self) -> u16 {
        T::read_raw(self)
    }
}
impl<T: CurrentSense + ?Sized> CurrentSense for &mut T {
    fn current_ma(&mut self) -> i16 {
        T::current_ma(self)
    }
}

/// Everything the unit's logic touches in one control step, per motor and
/// per lead axis.
pub struct Io<Pwm, Dir, Qei, Bus, Hall, Cur> {
    /// Drive duty (magnitude) per motor.
    pub pwm: [Pwm; 6],
    /// Drive direction per motor: high turns it forward (counts up).
    pub dir: [Dir; 6],
    /// Built-in encoder per motor.
    pub qei: [Qei; 6],
    /// The I²C bus each motor's AS5048B sits on, and the chip.
    pub bus: [Bus; 6],
    pub encoders: [As5048b; 6],
    /// Hall sensor of the proximal and the distal lead axis.
    pub hall: [Hall; 2],
    /// Current sense per motor.
    pub current: [Cur; 6],
}

/// The bounds a step needs, in one place.
pub trait Hardware {
    type Pwm: SetDutyCycle;
    type Dir: OutputPin;
    type Qei: QuadratureCounter;
    type Bus: I2c;
    type Hall: AnalogInput;
    type Cur: CurrentSense;
}

impl<Pwm: SetDutyCycle, Dir: OutputPin, Qei: QuadratureCounter, Bus: I2c, Hall: AnalogInput, Cur: CurrentSense> Hardware
    for Io<Pwm, Dir, Qei, Bus, Hall, Cur>
{
    type Pwm = Pwm;
    type Dir = Dir;
    type Qei = Qei;
    type Bus = Bus;
    type Hall = Hall;
    type Cur = Cur;
}

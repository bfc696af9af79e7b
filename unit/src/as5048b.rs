//! Driver for the AS5048B, ams' 14-bit magnetic rotary encoder on I²C
//! (there is no crate for it: `as5048a` is the SPI part).
//!
//! Register map (datasheet, "Register Description"):
//!
//! | address | register | bits |
//! |---|---|---|
//! | 0x03 | programming control | 0 enable, 3 burn, 6 verify |
//! | 0x15 | I²C slave address (OTP) | 4:0 |
//! | 0x16 | OTP zero position, high | 13:6 of the zero |
//! | 0x17 | OTP zero position, low | 5:0 of the zero |
//! | 0xFA | automatic gain control | 7:0 (0 strong field … 255 weak) |
//! | 0xFB | diagnostics | 0 OCF, 1 COF, 2 COMP low, 3 COMP high |
//! | 0xFC | magnitude, high | 13:6 |
//! | 0xFD | magnitude, low | 5:0 |
//! | 0xFE | angle, high | 13:6 |
//! | 0xFF | angle, low | 5:0 |
//!
//! The 7-bit address is `0b10000 A2 A1` (0x40 … 0x43, by the two address
//! pins, with the OTP address bits at their factory value). Reads
//! auto-increment, so one transaction from 0xFA reads AGC, diagnostics,
//! magnitude and angle together ([`As5048b::read`]), which keeps them
//! consistent with one another.

use embedded_hal::i2c::I2c;

pub const REG_PROGRAMMING: u8 = 0x03;
pub const REG_ADDRESS: u8 = 0x15;
pub const REG_ZERO_HIGH: u8 = 0x16;
pub const REG_ZERO_LOW: u8 = 0x17;
pub const REG_AGC: u8 = 0xFA;
pub const REG_DIAGNOSTICS: u8 = 0xFB;
pub const REG_MAGNITUDE_HIGH: u8 = 0xFC;
pub const REG_MAGNITUDE_LOW: u8 = 0xFD;
pub const REG_ANGLE_HIGH: u8 = 0xFE;
pub const REG_ANGLE_LOW: u8 = 0xFF;

/// Diagnostic bits of register 0xFB (the protocol's `diag` carries them as
/// the chip gives them).
pub use dissector_protocol::diag;

/// The address of a chip whose pins A1, A2 are wired as given.
#[must_use]
pub const fn address(a1: bool, a2: bool) -> u8 {
    0x40 | ((a2 as u8) << 1) | (a1 as u8)
}

/// One consistent reading of the chip.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Reading {
    /// 14-bit angle, 0 … 16383 (after the zero-position register).
    pub angle: u16,
    /// 14-bit CORDIC magnitude.
    pub magnitude: u16,
    /// Diagnostics ([`diag`]).
    pub diagnostics: u8,
    /// Automatic gain control, 0 (strong field) … 255 (weak field).
    pub agc: u8,
}

impl Reading {
    /// The angle is valid: offset compensation finished, no CORDIC overflow.
    #[must_use]
    pub fn valid(&self) -> bool {
        self.diagnostics & diag::OCF != 0 && self.diagnostics & diag::COF == 0
    }
    /// The field is too weak (COMP high: the gain at its maximum).
    #[must_use]
    pub fn field_too_weak(&self) -> bool {
        self.diagnostics & diag::COMP_HIGH != 0
    }
    /// The field is too strong (COMP low: the gain at its minimum).
    #[must_use]
    pub fn field_too_strong(&self) -> bool {
        self.diagnostics & diag::COMP_LOW != 0
    }
}

/// Joins a high register (bits 13:6) and a low one (bits 5:0).
#[must_use]
pub const fn join14(high: u8, low: u8) -> u16 {
    ((high as u16) << 6) | (low as u16 & 0x3f)
}

/// Splits a 14-bit value into its high (13:6) and low (5:0) registers.
#[must_use]
pub const fn split14(v: u16) -> (u8, u8) {
    (((v >> 6) & 0xff) as u8, (v & 0x3f) as u8)
}

/// One AS5048B on a bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct As5048b {
    pub address: u8,
}

impl As5048b {
    #[must_use]
    pub const fn new(address: u8) -> Self {
        Self { address }
    }

    /// AGC, diagnostics, magnitude and angle in one transaction.
    ///
    /// # Errors
    /// The bus's error (no answer: the chip is absent or its wiring cut).
    pub fn read<B: I2c>(&self, bus: &mut B) -> Result<Reading, B::Error> {
        let mut r = [0u8; 6];
        bus.write_read(self.address, &[REG_AGC], &mut r)?;
        let [agc, diagnostics, mh, ml, ah, al] = r;
        Ok(Reading {
            angle: join14(ah, al),
            magnitude: join14(mh, ml),
            diagnostics,
            agc,
        })
    }

    /// The angle alone (two registers).
    ///
    /// # Errors
    /// The bus's error.
    pub fn angle<B: I2c>(&self, bus: &mut B) -> Result<u16, B::Error> {
        let mut r = [0u8; 2];
        bus.write_read(self.address, &[REG_ANGLE_HIGH], &mut r)?;
        Ok(join14(r[0], r[1]))
    }

    /// Writes the zero-position registers (volatile: not burnt into the
    /// OTP, lost at power-off). The unit keeps the factory zero (0) and the
    /// console's calibration holds each magnet's angle at its joint's zero,
    /// so this is for bench use.
    ///
    /// # Errors
    /// The bus's error.
    pub fn set_zero<B: I2c>(&self, bus: &mut B, zero: u16) -> Result<(), B::Error> {
        let (h, l) = split14(zero & 0x3fff);
        bus.write(self.address, &[REG_ZERO_HIGH, h, l])
    }

    /// The zero-position registers.
    ///
    /// # Errors
    /// The bus's error.
    pub fn zero<B: I2c>(&self, bus: &mut B) -> Result<u16, B::Error> {
        let mut r = [0u8; 2];
        bus.write_read(self.address, &[REG_ZERO_HIGH], &mut r)?;
        Ok(join14(r[0], r[1]))
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction};
    use std::vec;

    #[test]
    fn addresses_follow_the_two_pins() {
        assert_eq!(address(false, false), 0x40);
        assert_eq!(address(true, false), 0x41);
        assert_eq!(address(false, true), 0x42);
        assert_eq!(address(true, true), 0x43);
    }

    #[test]
    fn one_read_gives_agc_diagnostics_magnitude_and_angle() {
        // angle 0x2ABC = 10940: high 0xAA (13:6), low 0x3C (5:0)
        let expected = [Transaction::write_read(0x41, vec![0xFA], vec![0x80, 0x01, 0x3E, 0x20, 0xAA, 0x3C])];
        let mut bus = Mock::new(&expected);
        let r = As5048b::new(0x41).read(&mut bus).unwrap();
        assert_eq!(r.angle, 0x2ABC);
        assert_eq!(r.magnitude, (0x3E << 6) | 0x20);
        assert_eq!((r.agc, r.diagnostics), (0x80, diag::OCF));
        assert!(r.valid() && !r.field_too_weak() && !r.field_too_strong());
        bus.done();
    }

    #[test]
    fn the_low_registers_count_only_their_six_bits() {
        // bits 7:6 of a low register are not part of the value
        let expected = [Transaction::write_read(0x40, vec![0xFE], vec![0xFF, 0xFF])];
        let mut bus = Mock::new(&expected);
        assert_eq!(As5048b::new(0x40).angle(&mut bus).unwrap(), 0x3FFF);
        bus.done();
    }

    #[test]
    fn diagnostics_bits_are_the_datasheets() {
        let cases = [
            (0x01, true, false, false),       // OCF only: valid
            (0x03, false, false, false),      // COF: the angle is invalid
            (0x01 | 0x08, true, true, false), // COMP high: weak field
            (0x01 | 0x04, true, false, true), // COMP low: strong field
            (0x00, false, false, false),      // offset compensation not finished
        ];
        for (d, valid, weak, strong) in cases {
            let expected = [Transaction::write_read(0x42, vec![0xFA], vec![0xFF, d, 0, 0, 0, 0])];
            let mut bus = Mock::new(&expected);
            let r = As5048b::new(0x42).read(&mut bus).unwrap();
            assert_eq!(
                (r.valid(), r.field_too_weak(), r.field_too_strong()),
                (valid, weak, strong),
                "diag {d:#x}"
            );
            bus.done();
        }
        assert_eq!((diag::OCF, diag::COF, diag::COMP_LOW, diag::COMP_HIGH), (0x01, 0x02, 0x04, 0x08));
    }

    #[test]
    fn the_zero_position_is_written_high_then_low() {
        let expected = [
            Transaction::write(0x43, vec![0x16, 0x80, 0x15]),
            Transaction::write_read(0x43, vec![0x16], vec![0x80, 0x15]),
        ];
        let mut bus = Mock::new(&expected);
        let chip = As5048b::new(0x43);
        chip.set_zero(&mut bus, (0x80 << 6) | 0x15).unwrap();
        assert_eq!(chip.zero(&mut bus).unwrap(), (0x80 << 6) | 0x15);
        bus.done();
    }

    #[test]
    fn a_chip_that_does_not_answer_is_an_error() {
        use embedded_hal::i2c::ErrorKind;
        let expected = [Transaction::write_read(0x40, vec![0xFA], vec![0; 6]).with_error(ErrorKind::Other)];
        let mut bus = Mock::new(&expected);
        assert!(As5048b::new(0x40).read(&mut bus).is_err());
        bus.done();
    }

    #[test]
    fn split_and_join_are_inverse() {
        for v in [0u16, 1, 63, 64, 0x1234, 0x3FFF] {
            let (h, l) = split14(v);
            assert_eq!(join14(h, l), v);
        }
    }
}

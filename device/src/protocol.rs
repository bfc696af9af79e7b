//! The wire protocol between the console and the actuation unit, version 1.
//!
//! `docs/protocol.md` is the byte-for-byte description (with test vectors
//! that `tests/protocol_vectors.rs` checks against this code). In short:
//!
//! ```text
//! wire:    COBS(frame) 0x00
//! frame:   version:u8  seq:u16le  kind:u8  body  crc:u32le
//! body:    postcard encoding of the message's fields (varints, zigzag for signed)
//! crc:     CRC-32/ISO-HDLC (zlib's crc32) over version..body
//! ```
//!
//! Framing, integrity and encoding use the embedded ecosystem's crates
//! (`cobs`, `crc`, `postcard`), so firmware can use the same ones or their C
//! equivalents.

use serde::{Deserialize, Serialize};

/// Protocol version carried in every frame.
pub const PROTOCOL_VERSION: u8 = 1;
/// Largest decoded frame accepted; a longer run of bytes is dropped.
pub const MAX_FRAME: usize = 512;
/// Header (version, seq, kind) plus CRC.
pub const OVERHEAD: usize = 4 + 4;

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Magnetic encoder (AS5048B) diagnostics, as the chip reports them.
pub mod diag {
    /// Offset compensation finished (the reading is valid).
    pub const OCF: u8 = 0x01;
    /// CORDIC overflow: the angle is invalid.
    pub const COF: u8 = 0x02;
    /// Magnetic field too weak.
    pub const COMP_HIGH: u8 = 0x04;
    /// Magnetic field too strong.
    pub const COMP_LOW: u8 = 0x08;
}

/// Unit fault bits (`Telemetry::fault_bits`).
pub mod fault {
    pub const WATCHDOG: u32 = 1 << 0;
    pub const ESTOP: u32 = 1 << 1;
    pub const MOTOR_STALL: u32 = 1 << 2;
    pub const ENCODER_LOSS: u32 = 1 << 3;
    pub const HALL_MISSING: u32 = 1 << 4;
    pub const ENCODER_MISMATCH: u32 = 1 << 5;
    pub const WEAK_MAGNET: u32 = 1 << 6;
    pub const OVERCURRENT: u32 = 1 << 7;
    pub const TRACKING: u32 = 1 << 8;
}

/// One motor's set point.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct MotorTarget {
    /// Target position in magnetic-encoder counts (16384 per motor turn,
    /// tracked across turns).
    pub position_counts: i32,
    /// Velocity limit, counts per second.
    pub max_velocity_cps: u32,
}

/// Messages from the console to the unit.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Command {
    /// Asks for [`Report::HelloReply`].
    Hello,
    /// Keeps the unit's watchdog fed when no targets are sent.
    Heartbeat,
    /// Drives on (refused while e-stopped or faulted).
    Enable,
    /// Drives off.
    Disable,
    /// Drives off, latched until [`Command::ResetEStop`].
    EStop,
    /// Clears the e-stop latch and faults; drives stay off.
    ResetEStop,
    /// Set points of all six motors.
    MotorTargets([MotorTarget; 6]),
    /// A slow move of one lead (translation) motor for homing: axis 0 is the
    /// proximal lead, 1 the distal lead; the others hold.
    Home { axis: u8, target: MotorTarget },
}

impl Command {
    #[must_use]
    pub fn kind(&self) -> u8 {
        match self {
            Command::Hello => 0x01,
            Command::Heartbeat => 0x02,
            Command::Enable => 0x03,
            Command::Disable => 0x04,
            Command::EStop => 0x05,
            Command::ResetEStop => 0x06,
            Command::MotorTargets(_) => 0x07,
            Command::Home { .. } => 0x08,
        }
    }
}

/// The unit's state (`Telemetry::state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum UnitState {
    /// Drives off, ready.
    Idle = 0,
    /// Drives on, following targets.
    Enabled = 1,
    /// Drives on, one lead motor homing.
    Homing = 2,
    /// Latched e-stop: drives off until reset.
    EStopped = 3,
    /// Latched fault: drives off until reset.
    Faulted = 4,
}

/// Per-motor telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct MotorTelemetry {
    /// Built-in encoder on the motor shaft, counts tracked across turns.
    pub motor_counts: i32,
    /// Magnetic encoder on the gear output, counts tracked across turns
    /// (16384 an output turn).
    pub magnetic_counts: i32,
    /// AS5048B raw 14-bit angle.
    pub magnetic_angle: u16,
    /// AS5048B field magnitude (CORDIC magnitude, 14 bit).
    pub magnitude: u16,
    /// AS5048B diagnostic flags ([`diag`]).
    pub diag: u8,
    pub current_ma: i16,
    /// 0 off, 1 holding, 2 moving, 3 stalled.
    pub state: u8,
}

/// Why the unit is faulted (`Telemetry::reason`).
pub mod reason {
    pub const NONE: u16 = 0;
    pub const WATCHDOG_EXPIRED: u16 = 1;
    pub const ESTOP_COMMANDED: u16 = 2;
    /// Motor index in the low byte: `0x0100 | motor`.
    pub const STALL: u16 = 0x0100;
    pub const ENCODER_LOST: u16 = 0x0200;
    pub const ENCODER_MISMATCH: u16 = 0x0300;
    pub const WEAK_MAGNET: u16 = 0x0400;
    pub const HALL_MISSING: u16 = 0x0500;
}

/// Messages from the unit to the console.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Report {
    HelloReply {
        protocol_version: u8,
        serial: String,
        firmware: [u8; 3],
    },
    Telemetry(Box<Telemetry>),
    /// A command refused; `reason` says why.
    Nack {
        seq: u16,
        reason: u16,
    },
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Telemetry {
    /// The unit's clock, microseconds (wraps).
    pub unit_time_us: u32,
    pub state: UnitState,
    pub fault_bits: u32,
    pub reason: u16,
    /// Sequence number of the last valid command received.
    pub last_seq: u16,
    pub motors: [MotorTelemetry; 6],
    /// DRV5055 raw ADC values, proximal and distal translation axes.
    pub hall: [u16; 2],
}

impl Report {
    #[must_use]
    pub fn kind(&self) -> u8 {
        match self {
            Report::HelloReply { .. } => 0x81,
            Report::Telemetry(_) => 0x82,
            Report::Nack { .. } => 0x83,
        }
    }
}

/// Why bytes were not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("bad COBS encoding")]
    Cobs,
    #[error("frame of {0} bytes is shorter than its header and CRC")]
    TooShort(usize),
    #[error("frame longer than {MAX_FRAME} bytes")]
    TooLong,
    #[error("CRC mismatch")]
    Crc,
    #[error("protocol version {0}, expected {PROTOCOL_VERSION}")]
    Version(u8),
    #[error("unknown message kind 0x{0:02x}")]
    UnknownKind(u8),
    #[error("malformed body of message kind 0x{0:02x}")]
    Body(u8),
}

/// A decoded frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame<M> {
    pub seq: u16,
    pub message: M,
}

/// The body of a message is its enum payload, encoded with postcard; the
/// kind byte replaces postcard's variant index so that it is stable.
trait Wire: Sized {
    fn kind_of(&self) -> u8;
    fn encode_body(&self) -> Vec<u8>;
    fn decode_body(kind: u8, body: &[u8]) -> Result<Self, FrameError>;
}

fn body<T: Serialize>(v: &T) -> Vec<u8> {
    postcard::to_allocvec(v).expect("in-memory encoding cannot fail")
}

fn exact<'a, T: Deserialize<'a>>(kind: u8, bytes: &'a [u8]) -> Result<T, FrameError> {
    match postcard::take_from_bytes::<T>(bytes) {
        Ok((v, [])) => Ok(v),
        _ => Err(FrameError::Body(kind)),
    }
}

impl Wire for Command {
    fn kind_of(&self) -> u8 {
        self.kind()
    }
    fn encode_body(&self) -> Vec<u8> {
        match self {
            Command::Hello | Command::Heartbeat | Command::Enable | Command::Disable | Command::EStop | Command::ResetEStop => Vec::new(),
            Command::MotorTargets(t) => body(t),
            Command::Home { axis, target } => body(&(axis, target)),
        }
    }
    fn decode_body(kind: u8, b: &[u8]) -> Result<Self, FrameError> {
        let empty = |c: Command| if b.is_empty() { Ok(c) } else { Err(FrameError::Body(kind)) };
        match kind {
            0x01 => empty(Command::Hello),
            0x02 => empty(Command::Heartbeat),
            0x03 => empty(Command::Enable),
            0x04 => empty(Command::Disable),
            0x05 => empty(Command::EStop),
            0x06 => empty(Command::ResetEStop),
            0x07 => Ok(Command::MotorTargets(exact(kind, b)?)),
            0x08 => {
                let (axis, target): (u8, MotorTarget) = exact(kind, b)?;
                if axis > 1 {
                    return Err(FrameError::Body(kind));
                }
                Ok(Command::Home { axis, target })
            }
            k => Err(FrameError::UnknownKind(k)),
        }
    }
}

impl Wire for Report {
    fn kind_of(&self) -> u8 {
        self.kind()
    }
    fn encode_body(&self) -> Vec<u8> {
        match self {
            Report::HelloReply {
                protocol_version,
                serial,
                firmware,
            } => body(&(protocol_version, serial, firmware)),
            Report::Telemetry(t) => body(t.as_ref()),
            Report::Nack { seq, reason } => body(&(seq, reason)),
        }
    }
    fn decode_body(kind: u8, b: &[u8]) -> Result<Self, FrameError> {
        match kind {
            0x81 => {
                let (protocol_version, serial, firmware): (u8, String, [u8; 3]) = exact(kind, b)?;
                Ok(Report::HelloReply {
                    protocol_version,
                    serial,
                    firmware,
                })
            }
            0x82 => Ok(Report::Telemetry(Box::new(exact(kind, b)?))),
            0x83 => {
                let (seq, reason): (u16, u16) = exact(kind, b)?;
                Ok(Report::Nack { seq, reason })
            }
            k => Err(FrameError::UnknownKind(k)),
        }
    }
}

fn frame_bytes<M: Wire>(seq: u16, m: &M) -> Vec<u8> {
    let mut raw = Vec::with_capacity(64);
    raw.push(PROTOCOL_VERSION);
    raw.extend_from_slice(&seq.to_le_bytes());
    raw.push(m.kind_of());
    raw.extend_from_slice(&m.encode_body());
    let crc = CRC.checksum(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    raw
}

fn wire<M: Wire>(seq: u16, m: &M) -> Vec<u8> {
    let mut out = cobs::encode_vec(&frame_bytes(seq, m));
    out.push(0);
    out
}

fn parse<M: Wire>(raw: &[u8]) -> Result<Frame<M>, FrameError> {
    if raw.len() > MAX_FRAME {
        return Err(FrameError::TooLong);
    }
    if raw.len() < OVERHEAD {
        return Err(FrameError::TooShort(raw.len()));
    }
    let (data, crc) = raw.split_at(raw.len() - 4);
    if CRC.checksum(data).to_le_bytes() != crc {
        return Err(FrameError::Crc);
    }
    if data[0] != PROTOCOL_VERSION {
        return Err(FrameError::Version(data[0]));
    }
    let seq = u16::from_le_bytes([data[1], data[2]]);
    let message = M::decode_body(data[3], &data[4..])?;
    Ok(Frame { seq, message })
}

/// The decoded frame (before COBS) of a command, for documentation and tests.
#[must_use]
pub fn command_frame(seq: u16, c: &Command) -> Vec<u8> {
    frame_bytes(seq, c)
}

/// The decoded frame (before COBS) of a report.
#[must_use]
pub fn report_frame(seq: u16, r: &Report) -> Vec<u8> {
    frame_bytes(seq, r)
}

/// Bytes on the wire for a command: COBS-encoded frame and the 0x00 delimiter.
#[must_use]
pub fn encode_command(seq: u16, c: &Command) -> Vec<u8> {
    wire(seq, c)
}

/// Bytes on the wire for a report.
#[must_use]
pub fn encode_report(seq: u16, r: &Report) -> Vec<u8> {
    wire(seq, r)
}

/// Decodes one COBS-encoded frame (without its delimiter).
///
/// # Errors
/// [`FrameError`] for anything that is not one valid command frame.
pub fn decode_command(encoded: &[u8]) -> Result<Frame<Command>, FrameError> {
    parse(&unstuff(encoded)?)
}

/// Decodes one COBS-encoded report frame (without its delimiter).
///
/// # Errors
/// [`FrameError`] for anything that is not one valid report frame.
pub fn decode_report(encoded: &[u8]) -> Result<Frame<Report>, FrameError> {
    parse(&unstuff(encoded)?)
}

fn unstuff(encoded: &[u8]) -> Result<Vec<u8>, FrameError> {
    if encoded.len() > MAX_FRAME + MAX_FRAME / 254 + 2 {
        return Err(FrameError::TooLong);
    }
    if encoded.contains(&0) {
        return Err(FrameError::Cobs);
    }
    cobs::decode_vec(encoded).map_err(|_| FrameError::Cobs)
}

/// Splits a byte stream at 0x00 delimiters and decodes each frame. Garbage
/// gives errors, never a stall: an over-long run is dropped up to the next
/// delimiter.
#[derive(Debug, Default)]
pub struct StreamDecoder {
    buf: Vec<u8>,
    overflow: bool,
}

impl StreamDecoder {
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes; calls `on_frame` with each complete frame's bytes
    /// (COBS-encoded, without the delimiter) or `Err(TooLong)`.
    pub fn push(&mut self, bytes: &[u8], mut on_frame: impl FnMut(Result<&[u8], FrameError>)) {
        for &b in bytes {
            if b == 0 {
                if self.overflow {
                    on_frame(Err(FrameError::TooLong));
                } else if !self.buf.is_empty() {
                    on_frame(Ok(&self.buf));
                }
                self.buf.clear();
                self.overflow = false;
            } else if !self.overflow {
                if self.buf.len() >= MAX_FRAME + MAX_FRAME / 254 + 2 {
                    self.overflow = true;
                    self.buf.clear();
                } else {
                    self.buf.push(b);
                }
            }
        }
    }

    /// Feeds bytes and decodes the commands among them.
    pub fn commands(&mut self, bytes: &[u8]) -> Vec<Result<Frame<Command>, FrameError>> {
        let mut out = Vec::new();
        self.push(bytes, |f| out.push(f.and_then(decode_command)));
        out
    }

    /// Feeds bytes and decodes the reports among them.
    pub fn reports(&mut self, bytes: &[u8]) -> Vec<Result<Frame<Report>, FrameError>> {
        let mut out = Vec::new();
        self.push(bytes, |f| out.push(f.and_then(decode_report)));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn sample_telemetry() -> Telemetry {
        Telemetry {
            unit_time_us: 123_456,
            state: UnitState::Enabled,
            fault_bits: 0,
            reason: reason::NONE,
            last_seq: 41,
            motors: std::array::from_fn(|i| MotorTelemetry {
                motor_counts: 1000 * i as i32 - 2500,
                magnetic_counts: 8000 * i as i32 - 20000,
                magnetic_angle: (i as u16 * 3001) & 0x3fff,
                magnitude: 4000,
                diag: diag::OCF,
                current_ma: 120 - 40 * i as i16,
                state: 1,
            }),
            hall: [2048, 1999],
        }
    }

    #[test]
    fn every_message_round_trips() {
        let cmds = [
            Command::Hello,
            Command::Heartbeat,
            Command::Enable,
            Command::Disable,
            Command::EStop,
            Command::ResetEStop,
            Command::MotorTargets(std::array::from_fn(|i| MotorTarget {
                position_counts: -7 + 100_000 * i as i32,
                max_velocity_cps: 50_000,
            })),
            Command::Home {
                axis: 1,
                target: MotorTarget {
                    position_counts: -3,
                    max_velocity_cps: 100,
                },
            },
        ];
        for (seq, c) in cmds.iter().enumerate() {
            let w = encode_command(seq as u16, c);
            assert_eq!(w.last(), Some(&0));
            assert!(!w[..w.len() - 1].contains(&0));
            let f = decode_command(&w[..w.len() - 1]).unwrap();
            assert_eq!(
                f,
                Frame {
                    seq: seq as u16,
                    message: c.clone()
                }
            );
        }
        let reps = [
            Report::HelloReply {
                protocol_version: 1,
                serial: "DSX-0001".into(),
                firmware: [1, 2, 3],
            },
            Report::Telemetry(Box::new(sample_telemetry())),
            Report::Nack {
                seq: 9,
                reason: reason::ESTOP_COMMANDED,
            },
        ];
        for r in &reps {
            let w = encode_report(65535, r);
            let f = decode_report(&w[..w.len() - 1]).unwrap();
            assert_eq!(f.message, *r);
            assert_eq!(f.seq, 65535);
        }
    }

    #[test]
    fn a_flipped_bit_is_caught() {
        let raw = command_frame(3, &Command::Enable);
        for i in 0..raw.len() * 8 {
            let mut bad = raw.clone();
            bad[i / 8] ^= 1 << (i % 8);
            assert!(parse::<Command>(&bad).is_err(), "bit {i}");
        }
    }

    #[test]
    fn stream_decoder_splits_and_survives_garbage() {
        let mut bytes = vec![1, 2, 3, 0]; // garbage frame
        bytes.extend(encode_command(1, &Command::Heartbeat));
        bytes.extend(vec![7u8; 2000]); // over-long run
        bytes.push(0);
        bytes.extend(encode_command(2, &Command::Enable));
        let mut d = StreamDecoder::new();
        // fed in two pieces, split mid-frame
        let mut got = d.commands(&bytes[..10]);
        got.extend(d.commands(&bytes[10..]));
        assert_eq!(got.len(), 4);
        assert!(got[0].is_err());
        assert_eq!(got[1].as_ref().unwrap().message, Command::Heartbeat);
        assert_eq!(got[2], Err(FrameError::TooLong));
        assert_eq!(got[3].as_ref().unwrap().seq, 2);
    }
}

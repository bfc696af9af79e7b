//! The wire protocol between the console and the actuation unit, version 2.
//!
//! `docs/protocol.md` is the byte-for-byte description (with test vectors
//! that `tests/protocol_vectors.rs` checks against this code). In short:
//!
//! ```text
//! wire:    COBS(frame) 0x00
//! frame:   version:u8  seq:u16le  session:u32le  kind:u8  body  crc:u32le
//! body:    postcard encoding of the message's fields (varints, zigzag for
//!          signed), canonical: the one encoding postcard writes
//! crc:     CRC-32/ISO-HDLC (zlib's crc32) over version..body
//! ```
//!
//! Version 2 adds the session: a Hello carries a fresh console nonce, the
//! unit's HelloReply echoes it and opens a session whose number every later
//! frame of both sides carries, so that a late or replayed Hello, or a
//! command of an earlier session, is refused (the rules are the unit's:
//! `crate::sim`).
//!
//! Framing, integrity and encoding use the embedded ecosystem's crates
//! (`cobs`, `crc`, `postcard`). The crate is `no_std` and allocates
//! nothing: frames are built in fixed buffers ([`WireFrame`]), the serial
//! number is a `heapless` string, so the unit's firmware
//! (`firmware/`) and the console's `device` crate use this one code. The
//! `alloc` feature adds `Vec`-returning conveniences for the console.

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]
#![no_std]
#[cfg(feature = "alloc")]
extern crate alloc;

use serde::{Deserialize, Serialize};

/// Protocol version carried in every frame.
pub const PROTOCOL_VERSION: u8 = 2;
/// Largest decoded frame accepted; a longer run of bytes is dropped.
pub const MAX_FRAME: usize = 512;
/// Header: version (1), seq (2), session (4), kind (1).
pub const HEADER: usize = 8;
/// Header plus CRC.
pub const OVERHEAD: usize = HEADER + 4;
/// Largest body: what a largest frame leaves.
pub const MAX_BODY: usize = MAX_FRAME - OVERHEAD;
/// Largest wire frame: COBS of the largest frame (one code byte, and one
/// more for every 254 bytes) and its 0x00.
pub const MAX_WIRE: usize = MAX_FRAME + MAX_FRAME / 254 + 1 + 1;
/// A unit's serial number: 1 to this many bytes of UTF-8.
pub const MAX_SERIAL_BYTES: usize = 32;

/// A unit's serial number, as the HelloReply carries it.
pub type Serial = heapless::String<MAX_SERIAL_BYTES>;
/// One frame as it goes on the wire: COBS bytes and the 0x00.
pub type WireFrame = heapless::Vec<u8, MAX_WIRE>;
/// One decoded frame (before COBS).
pub type RawFrame = heapless::Vec<u8, MAX_FRAME>;

/// `s` as a [`Serial`], if it is 1 to [`MAX_SERIAL_BYTES`] bytes.
#[must_use]
pub fn serial(s: &str) -> Option<Serial> {
    if s.is_empty() {
        return None;
    }
    Serial::try_from(s).ok()
}

const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Magnetic encoder (AS5048B) diagnostics, as the chip reports them.
pub mod diag {
    /// Offset compensation finished (the reading is valid).
    pub const OCF: u8 = 0x01;
    /// CORDIC overflow: the angle is invalid.
    pub const COF: u8 = 0x02;
    /// COMP low (bit 2): the gain is at its minimum, the magnetic field
    /// too strong.
    pub const COMP_LOW: u8 = 0x04;
    /// COMP high (bit 3): the gain is at its maximum, the magnetic field
    /// too weak.
    pub const COMP_HIGH: u8 = 0x08;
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
    /// Asks for [`Report::HelloReply`] and a session; `nonce` is fresh for
    /// each connection (the console draws it at random).
    Hello { nonce: u64 },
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
    /// proximal lead, 1 the distal lead; the others hold. The unit samples
    /// that axis' hall sensor against its magnetic encoder on the way and
    /// answers [`Report::HomeResult`] when the move ends.
    Home { axis: u8, target: MotorTarget },
    /// The console has homed the unit: its counts are referenced until the
    /// unit powers off or loses counts (telemetry flag [`flags::REFERENCED`]).
    MarkReferenced,
}

impl Command {
    #[must_use]
    pub fn kind(&self) -> u8 {
        match self {
            Command::Hello { .. } => 0x01,
            Command::Heartbeat => 0x02,
            Command::Enable => 0x03,
            Command::Disable => 0x04,
            Command::EStop => 0x05,
            Command::ResetEStop => 0x06,
            Command::MotorTargets(_) => 0x07,
            Command::Home { .. } => 0x08,
            Command::MarkReferenced => 0x09,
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

/// Telemetry flags (`Telemetry::flags`).
pub mod flags {
    /// The unit's counts are referenced: the console homed it
    /// ([`super::Command::MarkReferenced`]) since its power-up, and no
    /// encoder has lost counts since.
    pub const REFERENCED: u8 = 1 << 0;
}

/// Why a command was refused (`Report::Nack::reason`).
pub mod nack {
    /// MotorTargets or Home while the drives are off.
    pub const NOT_ENABLED: u16 = 1;
    /// Enable, MotorTargets, Home or MarkReferenced while e-stopped.
    pub const ESTOPPED: u16 = 2;
    /// Enable, MotorTargets, Home or MarkReferenced while faulted (the
    /// telemetry's `reason` says why).
    pub const FAULTED: u16 = 3;
    /// MotorTargets or Home while a Home move runs.
    pub const HOMING: u16 = 4;
}

/// How a Home move ended (`Report::HomeResult::outcome`).
pub mod home {
    /// A peak was found: `peak_counts` is where.
    pub const FOUND: u8 = 0;
    /// The hall signal stayed flat: no peak on the way.
    pub const FLAT: u8 = 1;
    /// The highest reading is at an end of the move: the peak lies beyond.
    pub const AT_EDGE: u8 = 2;
    /// The readings do not form a peak.
    pub const NOT_A_PEAK: u8 = 3;
    /// The move was stopped before its end (disable, e-stop, fault).
    pub const ABORTED: u8 = 4;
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
    /// The answer to a Hello: the session it opened is in the frame's
    /// header; `nonce` is the Hello's, echoed.
    HelloReply {
        protocol_version: u8,
        serial: Serial,
        firmware: [u8; 3],
        /// Differs at every power-up (never 0).
        boot_id: u32,
        nonce: u64,
        /// A simulated unit, not hardware.
        simulated: bool,
    },
    Telemetry(Telemetry),
    /// A command refused; `reason` says why ([`nack`]).
    Nack {
        seq: u16,
        reason: u16,
    },
    /// A Home move ended: `outcome` ([`home`]); when found, the magnetic
    /// (output) count of the lead at the hall peak, the peak's height over
    /// the background (ADC counts) and the samples fitted.
    HomeResult {
        axis: u8,
        outcome: u8,
        peak_counts: i32,
        amplitude: u16,
        samples: u16,
    },
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Telemetry {
    /// The unit's clock, microseconds (wraps).
    pub unit_time_us: u32,
    pub state: UnitState,
    pub fault_bits: u32,
    pub reason: u16,
    /// Sequence number of the last valid command of this session.
    pub last_seq: u16,
    /// [`flags`].
    pub flags: u8,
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
            Report::HomeResult { .. } => 0x84,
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
    #[error("a datagram must hold exactly one frame and its 0x00")]
    Datagram,
}

/// A decoded frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame<M> {
    pub seq: u16,
    /// The session the frame belongs to (0 in a Hello).
    pub session: u32,
    pub message: M,
}

/// The body of a message is its enum payload, encoded with postcard; the
/// kind byte replaces postcard's variant index so that it is stable.
trait Wire: Sized {
    fn kind_of(&self) -> u8;
    /// Writes the body into `out`; its length.
    fn encode_body(&self, out: &mut [u8; MAX_BODY]) -> usize;
    fn decode_body(kind: u8, body: &[u8]) -> Result<Self, FrameError>;
}

/// Encodes `v` into `out`; its length. Every message's body fits
/// [`MAX_BODY`] (`the_largest_frame_fits_the_stated_limits`), so the only
/// failure, a buffer too small, cannot happen: it would give an empty body,
/// which the peer refuses.
fn body<T: Serialize>(v: &T, out: &mut [u8; MAX_BODY]) -> usize {
    postcard::to_slice(v, out).map_or(0, |b| b.len())
}

/// The value `bytes` encode, if they are exactly its canonical encoding:
/// nothing left over, and no other encoding of the same value (postcard
/// itself accepts over-long varints such as `80 00` for 0; the protocol
/// does not).
fn exact<'a, T: Deserialize<'a> + Serialize>(kind: u8, bytes: &'a [u8]) -> Result<T, FrameError> {
    let mut again = [0u8; MAX_BODY];
    match postcard::take_from_bytes::<T>(bytes) {
        Ok((v, [])) => {
            let n = body(&v, &mut again);
            if again.get(..n) == Some(bytes) {
                Ok(v)
            } else {
                Err(FrameError::Body(kind))
            }
        }
        _ => Err(FrameError::Body(kind)),
    }
}

impl Wire for Command {
    fn kind_of(&self) -> u8 {
        self.kind()
    }
    fn encode_body(&self, out: &mut [u8; MAX_BODY]) -> usize {
        match self {
            Command::Heartbeat | Command::Enable | Command::Disable | Command::EStop | Command::ResetEStop | Command::MarkReferenced => 0,
            Command::Hello { nonce } => body(nonce, out),
            Command::MotorTargets(t) => body(t, out),
            Command::Home { axis, target } => body(&(axis, target), out),
        }
    }
    fn decode_body(kind: u8, b: &[u8]) -> Result<Self, FrameError> {
        let empty = |c: Command| if b.is_empty() { Ok(c) } else { Err(FrameError::Body(kind)) };
        match kind {
            0x01 => Ok(Command::Hello { nonce: exact(kind, b)? }),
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
            0x09 => empty(Command::MarkReferenced),
            k => Err(FrameError::UnknownKind(k)),
        }
    }
}

impl Wire for Report {
    fn kind_of(&self) -> u8 {
        self.kind()
    }
    fn encode_body(&self, out: &mut [u8; MAX_BODY]) -> usize {
        match self {
            Report::HelloReply {
                protocol_version,
                serial,
                firmware,
                boot_id,
                nonce,
                simulated,
            } => body(&(protocol_version, serial, firmware, boot_id, nonce, simulated), out),
            Report::Telemetry(t) => body(t, out),
            Report::Nack { seq, reason } => body(&(seq, reason), out),
            Report::HomeResult {
                axis,
                outcome,
                peak_counts,
                amplitude,
                samples,
            } => body(&(axis, outcome, peak_counts, amplitude, samples), out),
        }
    }
    fn decode_body(kind: u8, b: &[u8]) -> Result<Self, FrameError> {
        match kind {
            0x81 => {
                let (protocol_version, serial, firmware, boot_id, nonce, simulated): (u8, Serial, [u8; 3], u32, u64, bool) =
                    exact(kind, b)?;
                if serial.is_empty() || serial.len() > MAX_SERIAL_BYTES || boot_id == 0 {
                    return Err(FrameError::Body(kind));
                }
                Ok(Report::HelloReply {
                    protocol_version,
                    serial,
                    firmware,
                    boot_id,
                    nonce,
                    simulated,
                })
            }
            0x82 => {
                let t: Telemetry = exact(kind, b)?;
                if t.motors.iter().any(|m| m.magnetic_angle > 0x3fff || m.state > 3) {
                    return Err(FrameError::Body(kind));
                }
                Ok(Report::Telemetry(t))
            }
            0x83 => {
                let (seq, reason): (u16, u16) = exact(kind, b)?;
                Ok(Report::Nack { seq, reason })
            }
            0x84 => {
                let (axis, outcome, peak_counts, amplitude, samples): (u8, u8, i32, u16, u16) = exact(kind, b)?;
                if axis > 1 || outcome > home::ABORTED {
                    return Err(FrameError::Body(kind));
                }
                Ok(Report::HomeResult {
                    axis,
                    outcome,
                    peak_counts,
                    amplitude,
                    samples,
                })
            }
            k => Err(FrameError::UnknownKind(k)),
        }
    }
}

fn frame_bytes<M: Wire>(seq: u16, session: u32, m: &M) -> RawFrame {
    let mut header = [0u8; HEADER];
    header[0] = PROTOCOL_VERSION;
    header[1..3].copy_from_slice(&seq.to_le_bytes());
    header[3..7].copy_from_slice(&session.to_le_bytes());
    header[7] = m.kind_of();
    let mut b = [0u8; MAX_BODY];
    let n = m.encode_body(&mut b);
    let mut raw = RawFrame::new();
    // header + body + crc <= MAX_FRAME by construction (n <= MAX_BODY)
    let _ = raw.extend_from_slice(&header);
    let _ = raw.extend_from_slice(b.get(..n).unwrap_or_default());
    let crc = CRC.checksum(&raw);
    let _ = raw.extend_from_slice(&crc.to_le_bytes());
    raw
}

fn wire<M: Wire>(seq: u16, session: u32, m: &M) -> WireFrame {
    let raw = frame_bytes(seq, session, m);
    let mut out = [0u8; MAX_WIRE];
    let n = cobs::encode(&raw, &mut out);
    let mut w = WireFrame::new();
    let _ = w.extend_from_slice(out.get(..n).unwrap_or_default());
    let _ = w.push(0);
    w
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
    // the header as a fixed-size array: its indices are checked at compile time
    let Some((&h, body)) = data.split_first_chunk::<HEADER>() else {
        return Err(FrameError::TooShort(raw.len()));
    };
    if h[0] != PROTOCOL_VERSION {
        return Err(FrameError::Version(h[0]));
    }
    let seq = u16::from_le_bytes([h[1], h[2]]);
    let session = u32::from_le_bytes([h[3], h[4], h[5], h[6]]);
    let message = M::decode_body(h[7], body)?;
    Ok(Frame { seq, session, message })
}

/// The decoded frame (before COBS) of a command, for documentation and tests.
#[must_use]
pub fn command_frame(seq: u16, session: u32, c: &Command) -> RawFrame {
    frame_bytes(seq, session, c)
}

/// The decoded frame (before COBS) of a report.
#[must_use]
pub fn report_frame(seq: u16, session: u32, r: &Report) -> RawFrame {
    frame_bytes(seq, session, r)
}

/// Bytes on the wire for a command: COBS-encoded frame and the 0x00 delimiter.
#[must_use]
pub fn wire_command(seq: u16, session: u32, c: &Command) -> WireFrame {
    wire(seq, session, c)
}

/// Bytes on the wire for a report.
#[must_use]
pub fn wire_report(seq: u16, session: u32, r: &Report) -> WireFrame {
    wire(seq, session, r)
}

/// [`wire_command`] as a `Vec`.
#[cfg(feature = "alloc")]
#[must_use]
pub fn encode_command(seq: u16, session: u32, c: &Command) -> alloc::vec::Vec<u8> {
    wire(seq, session, c).to_vec()
}

/// [`wire_report`] as a `Vec`.
#[cfg(feature = "alloc")]
#[must_use]
pub fn encode_report(seq: u16, session: u32, r: &Report) -> alloc::vec::Vec<u8> {
    wire(seq, session, r).to_vec()
}

/// The one wire frame a UDP datagram must hold: its bytes before the
/// 0x00 that ends the datagram. A datagram with no 0x00 at its end, or
/// another 0x00 inside, holds no frame: nothing is joined across datagrams.
///
/// # Errors
/// [`FrameError::Datagram`].
pub fn datagram_frame(datagram: &[u8]) -> Result<&[u8], FrameError> {
    match datagram.split_last() {
        Some((0, frame)) if !frame.is_empty() && !frame.contains(&0) => Ok(frame),
        _ => Err(FrameError::Datagram),
    }
}

/// Decodes one COBS-encoded frame (without its delimiter).
///
/// # Errors
/// [`FrameError`] for anything that is not one valid command frame.
pub fn decode_command(encoded: &[u8]) -> Result<Frame<Command>, FrameError> {
    let mut raw = [0u8; MAX_WIRE];
    parse(unstuff(encoded, &mut raw)?)
}

/// Decodes one COBS-encoded report frame (without its delimiter).
///
/// # Errors
/// [`FrameError`] for anything that is not one valid report frame.
pub fn decode_report(encoded: &[u8]) -> Result<Frame<Report>, FrameError> {
    let mut raw = [0u8; MAX_WIRE];
    parse(unstuff(encoded, &mut raw)?)
}

fn unstuff<'a>(encoded: &[u8], raw: &'a mut [u8; MAX_WIRE]) -> Result<&'a [u8], FrameError> {
    if encoded.len() > MAX_WIRE - 1 {
        return Err(FrameError::TooLong);
    }
    if encoded.contains(&0) {
        return Err(FrameError::Cobs);
    }
    match cobs::decode(encoded, raw) {
        Ok(r) => raw.get(..r.frame_size()).ok_or(FrameError::Cobs),
        Err(_) => Err(FrameError::Cobs),
    }
}

/// Splits a byte stream at 0x00 delimiters and decodes each frame. Garbage
/// gives errors, never a stall: an over-long run is dropped up to the next
/// delimiter.
#[derive(Debug, Default)]
pub struct StreamDecoder {
    buf: heapless::Vec<u8, { MAX_WIRE - 1 }>,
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
            } else if !self.overflow && self.buf.push(b).is_err() {
                self.overflow = true;
                self.buf.clear();
            }
        }
    }

    /// Feeds bytes and decodes the commands among them.
    #[cfg(feature = "alloc")]
    pub fn commands(&mut self, bytes: &[u8]) -> alloc::vec::Vec<Result<Frame<Command>, FrameError>> {
        let mut out = alloc::vec::Vec::new();
        self.push(bytes, |f| out.push(f.and_then(decode_command)));
        out
    }

    /// Feeds bytes and decodes the reports among them.
    #[cfg(feature = "alloc")]
    pub fn reports(&mut self, bytes: &[u8]) -> alloc::vec::Vec<Result<Frame<Report>, FrameError>> {
        let mut out = alloc::vec::Vec::new();
        self.push(bytes, |f| out.push(f.and_then(decode_report)));
        out
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    pub(crate) fn sample_telemetry() -> Telemetry {
        Telemetry {
            unit_time_us: 123_456,
            state: UnitState::Enabled,
            fault_bits: 0,
            reason: reason::NONE,
            last_seq: 41,
            flags: flags::REFERENCED,
            motors: core::array::from_fn(|i| MotorTelemetry {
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
            Command::Hello { nonce: u64::MAX },
            Command::MarkReferenced,
            Command::Heartbeat,
            Command::Enable,
            Command::Disable,
            Command::EStop,
            Command::ResetEStop,
            Command::MotorTargets(core::array::from_fn(|i| MotorTarget {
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
            let w = wire_command(seq as u16, 0xdead_beef, c);
            assert_eq!(w.last(), Some(&0));
            assert!(!w[..w.len() - 1].contains(&0));
            let f = decode_command(&w[..w.len() - 1]).unwrap();
            assert_eq!(
                f,
                Frame {
                    seq: seq as u16,
                    session: 0xdead_beef,
                    message: c.clone()
                }
            );
        }
        let reps = [
            Report::HelloReply {
                protocol_version: 2,
                serial: serial("DSX-0001").unwrap(),
                firmware: [1, 2, 3],
                boot_id: 7,
                nonce: 1 << 40,
                simulated: false,
            },
            Report::Telemetry(sample_telemetry()),
            Report::Nack {
                seq: 9,
                reason: nack::ESTOPPED,
            },
            Report::HomeResult {
                axis: 1,
                outcome: home::FOUND,
                peak_counts: -123_456,
                amplitude: 900,
                samples: 4000,
            },
        ];
        for r in &reps {
            let w = wire_report(65535, 42, r);
            let f = decode_report(&w[..w.len() - 1]).unwrap();
            assert_eq!(f.message, *r);
            assert_eq!((f.seq, f.session), (65535, 42));
        }
    }

    #[test]
    fn a_flipped_bit_is_caught() {
        let raw = command_frame(3, 9, &Command::Enable);
        for i in 0..raw.len() * 8 {
            let mut bad = raw.clone();
            bad[i / 8] ^= 1 << (i % 8);
            assert!(parse::<Command>(&bad).is_err(), "bit {i}");
        }
    }

    #[test]
    fn stream_decoder_splits_and_survives_garbage() {
        let mut bytes = vec![1, 2, 3, 0]; // garbage frame
        bytes.extend_from_slice(&wire_command(1, 5, &Command::Heartbeat));
        bytes.extend(vec![7u8; 2000]); // over-long run
        bytes.push(0);
        bytes.extend_from_slice(&wire_command(2, 5, &Command::Enable));
        let mut d = StreamDecoder::new();
        // fed in two pieces, split mid-frame
        let mut got = Vec::new();
        d.push(&bytes[..10], |f| got.push(f.and_then(decode_command)));
        d.push(&bytes[10..], |f| got.push(f.and_then(decode_command)));
        assert_eq!(got.len(), 4);
        assert!(got[0].is_err());
        assert_eq!(got[1].as_ref().unwrap().message, Command::Heartbeat);
        assert_eq!(got[2], Err(FrameError::TooLong));
        assert_eq!(got[3].as_ref().unwrap().seq, 2);
    }

    #[test]
    fn only_the_canonical_encoding_of_a_body_is_accepted() {
        // Home{axis 0, 0 counts, 5 cps}: postcard writes 00 00 05; 00 80 00 05
        // is the same value with an over-long varint
        let mut raw = vec![PROTOCOL_VERSION, 1, 0, 9, 0, 0, 0, 0x08, 0x00, 0x80, 0x00, 0x05];
        let crc = CRC.checksum(&raw);
        raw.extend_from_slice(&crc.to_le_bytes());
        assert_eq!(parse::<Command>(&raw), Err(FrameError::Body(0x08)));
        let good = command_frame(
            1,
            9,
            &Command::Home {
                axis: 0,
                target: MotorTarget {
                    position_counts: 0,
                    max_velocity_cps: 5,
                },
            },
        );
        assert_eq!(&good[HEADER..good.len() - 4], &[0x00, 0x00, 0x05]);
        assert!(parse::<Command>(&good).is_ok());
    }

    #[test]
    fn a_datagram_holds_exactly_one_frame() {
        let w = wire_command(1, 3, &Command::Heartbeat);
        assert_eq!(datagram_frame(&w), Ok(&w[..w.len() - 1]));
        assert_eq!(datagram_frame(&w[..w.len() - 1]), Err(FrameError::Datagram), "unterminated");
        let mut two = w.to_vec();
        two.extend_from_slice(&w);
        assert_eq!(datagram_frame(&two), Err(FrameError::Datagram), "two frames");
        assert_eq!(datagram_frame(&[0]), Err(FrameError::Datagram), "empty");
        assert_eq!(datagram_frame(&[]), Err(FrameError::Datagram));
    }

    #[test]
    fn the_largest_frame_fits_the_stated_limits() {
        let long: std::string::String = "S".repeat(MAX_SERIAL_BYTES);
        let r = Report::HelloReply {
            protocol_version: PROTOCOL_VERSION,
            serial: serial(&long).unwrap(),
            firmware: [255; 3],
            boot_id: u32::MAX,
            nonce: u64::MAX,
            simulated: true,
        };
        let mut t = sample_telemetry();
        t.unit_time_us = u32::MAX;
        t.fault_bits = u32::MAX;
        for m in &mut t.motors {
            m.motor_counts = i32::MIN;
            m.magnetic_counts = i32::MIN;
            m.current_ma = i16::MIN;
        }
        for m in [Report::Telemetry(t), r.clone()] {
            let f = report_frame(u16::MAX, u32::MAX, &m);
            assert!(f.len() <= MAX_FRAME, "{} bytes", f.len());
            assert!(wire_report(u16::MAX, u32::MAX, &m).len() <= MAX_WIRE);
        }
        // a serial of 33 bytes does not fit, and is refused on the wire
        assert_eq!(serial(&"S".repeat(MAX_SERIAL_BYTES + 1)), None);
        let mut raw = report_frame(0, 1, &r);
        raw.truncate(raw.len() - 4);
        let at = raw.iter().position(|&b| b == MAX_SERIAL_BYTES as u8).unwrap();
        raw[at] += 1;
        raw.insert(at + 1, b'S').unwrap();
        let crc = CRC.checksum(&raw);
        raw.extend_from_slice(&crc.to_le_bytes()).unwrap();
        assert_eq!(parse::<Report>(&raw), Err(FrameError::Body(0x81)));
    }
}

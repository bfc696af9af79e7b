//! The wireless joystick link (the paper's wireless control unit): a
//! two-axis joystick, a segment selection switch and buttons, sending UDP
//! packets over WiFi.
//!
//! Every packet is authenticated with the pairing key (HMAC-SHA256,
//! truncated to 16 bytes) and carries a counter that must grow, so altered,
//! spoofed and replayed packets are refused. 100 ms without a valid packet
//! means "no input": the deadman is released. `docs/protocol.md` §7 gives
//! the bytes.

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;
use std::net::{SocketAddr, UdpSocket};

type HmacSha256 = Hmac<Sha256>;

pub const MAGIC: [u8; 2] = *b"DJ";
pub const VERSION: u8 = 1;
/// magic 2, version 1, device 4, counter 8, x 2, y 2, switch 1, buttons 2.
pub const BODY_LEN: usize = 22;
pub const TAG_LEN: usize = 16;
pub const PACKET_LEN: usize = BODY_LEN + TAG_LEN;
/// Silence after which the input counts as released.
pub const DEADMAN_US: u64 = 100_000;

/// Button bits.
pub mod button {
    pub const DEADMAN: u16 = 1 << 0;
    pub const ESTOP: u16 = 1 << 1;
    pub const MODE: u16 = 1 << 2;
    pub const ADVANCE: u16 = 1 << 3;
    pub const RETRACT: u16 = 1 << 4;
    pub const CLUTCH: u16 = 1 << 5;
}

/// The segment selection switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentSwitch {
    Proximal,
    Distal,
}

/// One sample of the joystick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JoystickState {
    /// Stick deflection, each in [-1, 1].
    pub x: f64,
    pub y: f64,
    pub segment: SegmentSwitch,
    pub buttons: u16,
}

impl JoystickState {
    #[must_use]
    pub fn pressed(&self, b: u16) -> bool {
        self.buttons & b != 0
    }
}

/// A 32-byte pairing key shared by the joystick and the console.
#[derive(Clone, PartialEq, Eq)]
pub struct PairingKey(pub [u8; 32]);

impl std::fmt::Debug for PairingKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("PairingKey(…)") // never in logs
    }
}

impl PairingKey {
    /// From 64 hex digits.
    ///
    /// # Errors
    /// A message saying what is wrong with the text.
    pub fn from_hex(text: &str) -> Result<Self, String> {
        // The key is never repeated in a message: it is a secret.
        let t = text.trim();
        let count = t.chars().count();
        if count != 64 {
            return Err(format!("a pairing key is 64 hex digits; this one has {count} characters"));
        }
        if let Some(at) = t.chars().position(|c| !c.is_ascii_hexdigit()) {
            return Err(format!("character {} of the pairing key is not a hex digit (0-9, a-f)", at + 1));
        }
        // 64 ASCII hex digits: every slice below is on a character boundary
        let mut k = [0u8; 32];
        for (i, byte) in k.iter_mut().enumerate() {
            *byte = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).map_err(|_| format!("not a hex digit pair at position {}", 2 * i))?;
        }
        Ok(Self(k))
    }
}

fn tag(key: &PairingKey, body: &[u8]) -> [u8; TAG_LEN] {
    let mut mac = <HmacSha256 as KeyInit>::new_from_slice(&key.0).expect("HMAC takes any key length");
    mac.update(body);
    let full = mac.finalize().into_bytes();
    let mut t = [0u8; TAG_LEN];
    for (d, s) in t.iter_mut().zip(full.iter()) {
        *d = *s;
    }
    t
}

fn axis_to_wire(v: f64) -> i16 {
    (v.clamp(-1.0, 1.0) * 32767.0).round() as i16
}

/// The packet of one sample.
#[must_use]
pub fn encode(key: &PairingKey, device_id: u32, counter: u64, s: &JoystickState) -> [u8; PACKET_LEN] {
    let mut p = [0u8; PACKET_LEN];
    p[0..2].copy_from_slice(&MAGIC);
    p[2] = VERSION;
    p[3..7].copy_from_slice(&device_id.to_le_bytes());
    p[7..15].copy_from_slice(&counter.to_le_bytes());
    p[15..17].copy_from_slice(&axis_to_wire(s.x).to_le_bytes());
    p[17..19].copy_from_slice(&axis_to_wire(s.y).to_le_bytes());
    p[19] = match s.segment {
        SegmentSwitch::Proximal => 0,
        SegmentSwitch::Distal => 1,
    };
    p[20..22].copy_from_slice(&s.buttons.to_le_bytes());
    let t = tag(key, &p[..BODY_LEN]);
    p[BODY_LEN..].copy_from_slice(&t);
    p
}

/// Why a packet was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Rejected {
    #[error("packet of {0} bytes, expected {PACKET_LEN}")]
    Length(usize),
    #[error("not a joystick packet")]
    Magic,
    #[error("joystick protocol version {0}, expected {VERSION}")]
    Version(u8),
    #[error("authentication failed (altered, or another key)")]
    Tag,
    #[error("from joystick {0}, not the paired one")]
    Device(u32),
    #[error("replayed or out of order (counter {counter} after {last})")]
    Replay { counter: u64, last: u64 },
    #[error("its counter could not be kept: {0}")]
    NotKept(String),
    #[error("bad switch value {0}")]
    Switch(u8),
}

/// The console's side: checks packets, remembers the last counter, and
/// says "no input" after [`DEADMAN_US`] of silence.
#[derive(Debug)]
pub struct JoystickReceiver {
    key: PairingKey,
    device_id: u32,
    last_counter: Option<u64>,
    last: Option<(u64, JoystickState)>,
    pub rejected: u64,
}

impl JoystickReceiver {
    /// `last_counter`: the highest counter accepted before (kept by the
    /// caller across restarts), so that a recording of old packets cannot be
    /// played back after the console restarts.
    #[must_use]
    pub fn new(key: PairingKey, device_id: u32, last_counter: Option<u64>) -> Self {
        Self {
            key,
            device_id,
            last_counter,
            last: None,
            rejected: 0,
        }
    }

    #[must_use]
    pub fn last_counter(&self) -> Option<u64> {
        self.last_counter
    }

    /// Checks one datagram received at `now_us`.
    ///
    /// # Errors
    /// [`Rejected`], and the packet changes nothing.
    pub fn accept(&mut self, now_us: u64, p: &[u8]) -> Result<JoystickState, Rejected> {
        self.accept_kept(now_us, p, |_| Ok(()))
    }

    /// [`Self::accept`], with `keep` given the packet's counter before it
    /// is taken: the caller writes it where a restarted console finds it
    /// (write-ahead: a packet whose counter could not be kept is refused,
    /// so a replay after a restart always meets a counter at least as new).
    ///
    /// # Errors
    /// [`Rejected`] (also [`Rejected::NotKept`]), and the packet changes nothing.
    pub fn accept_kept(&mut self, now_us: u64, p: &[u8], keep: impl FnOnce(u64) -> Result<(), String>) -> Result<JoystickState, Rejected> {
        let r = self
            .check(p)
            .and_then(|(counter, s)| keep(counter).map(|()| (counter, s)).map_err(Rejected::NotKept));
        match r {
            Ok((counter, s)) => {
                self.last_counter = Some(counter);
                self.last = Some((now_us, s));
                Ok(s)
            }
            Err(e) => {
                self.rejected += 1;
                Err(e)
            }
        }
    }

    fn check(&self, p: &[u8]) -> Result<(u64, JoystickState), Rejected> {
        // a fixed-size array from here: every index below is checked at compile time
        let p: &[u8; PACKET_LEN] = p.try_into().map_err(|_| Rejected::Length(p.len()))?;
        let (body, tag) = p.split_at(BODY_LEN);
        if p[0..2] != MAGIC {
            return Err(Rejected::Magic);
        }
        // authenticate before trusting any other field
        let mut mac = <HmacSha256 as KeyInit>::new_from_slice(&self.key.0).expect("HMAC takes any key length");
        mac.update(body);
        mac.verify_truncated_left(tag).map_err(|_| Rejected::Tag)?;
        if p[2] != VERSION {
            return Err(Rejected::Version(p[2]));
        }
        let device = u32::from_le_bytes([p[3], p[4], p[5], p[6]]);
        if device != self.device_id {
            return Err(Rejected::Device(device));
        }
        let counter = u64::from_le_bytes([p[7], p[8], p[9], p[10], p[11], p[12], p[13], p[14]]);
        if let Some(last) = self.last_counter
            && counter <= last
        {
            return Err(Rejected::Replay { counter, last });
        }
        let x = f64::from(i16::from_le_bytes([p[15], p[16]])) / 32767.0;
        let y = f64::from(i16::from_le_bytes([p[17], p[18]])) / 32767.0;
        let segment = match p[19] {
            0 => SegmentSwitch::Proximal,
            1 => SegmentSwitch::Distal,
            v => return Err(Rejected::Switch(v)),
        };
        let buttons = u16::from_le_bytes([p[20], p[21]]);
        Ok((
            counter,
            JoystickState {
                x: x.clamp(-1.0, 1.0),
                y: y.clamp(-1.0, 1.0),
                segment,
                buttons,
            },
        ))
    }

    /// The current input, or `None` ("no input", deadman released) when the
    /// last valid packet is older than [`DEADMAN_US`].
    #[must_use]
    pub fn input(&self, now_us: u64) -> Option<JoystickState> {
        self.last.filter(|(t, _)| now_us.saturating_sub(*t) <= DEADMAN_US).map(|(_, s)| s)
    }
}

/// A receiver on a UDP socket.
pub struct JoystickLink {
    socket: UdpSocket,
    pub receiver: JoystickReceiver,
}

impl JoystickLink {
    /// Binds `addr` (non-blocking).
    ///
    /// # Errors
    /// The socket's error.
    pub fn bind(addr: SocketAddr, receiver: JoystickReceiver) -> std::io::Result<Self> {
        let socket = UdpSocket::bind(addr)?;
        socket.set_nonblocking(true)?;
        Ok(Self { socket, receiver })
    }

    /// # Errors
    /// The socket's error.
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Takes every datagram waiting; returns the input in force at `now_us`.
    pub fn poll(&mut self, now_us: u64) -> Option<JoystickState> {
        let mut d = [0u8; 256];
        while let Ok((n, _)) = self.socket.recv_from(&mut d) {
            let _ = self.receiver.accept(now_us, d.get(..n).unwrap_or_default());
        }
        self.receiver.input(now_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key() -> PairingKey {
        PairingKey([7u8; 32])
    }
    fn state() -> JoystickState {
        JoystickState {
            x: 0.5,
            y: -0.25,
            segment: SegmentSwitch::Distal,
            buttons: button::DEADMAN | button::ADVANCE,
        }
    }

    #[test]
    fn a_valid_packet_is_accepted_and_expires_after_100_ms() {
        let mut r = JoystickReceiver::new(key(), 42, None);
        let s = r.accept(1_000, &encode(&key(), 42, 1, &state())).unwrap();
        assert!((s.x - 0.5).abs() < 1e-4 && (s.y + 0.25).abs() < 1e-4);
        assert_eq!(s.segment, SegmentSwitch::Distal);
        assert!(s.pressed(button::DEADMAN));
        assert!(r.input(101_000).is_some());
        assert!(r.input(101_001).is_none(), "deadman released after 100 ms");
    }

    #[test]
    fn altered_packets_are_refused() {
        let good = encode(&key(), 42, 5, &state());
        for i in 0..PACKET_LEN {
            for bit in 0..8 {
                let mut r = JoystickReceiver::new(key(), 42, None);
                let mut bad = good;
                bad[i] ^= 1 << bit;
                assert!(r.accept(0, &bad).is_err(), "byte {i} bit {bit}");
                assert!(r.input(0).is_none());
            }
        }
    }

    #[test]
    fn spoofed_packets_are_refused() {
        let mut r = JoystickReceiver::new(key(), 42, None);
        let other = PairingKey([8u8; 32]);
        assert_eq!(r.accept(0, &encode(&other, 42, 1, &state())), Err(Rejected::Tag));
        // right key, other joystick
        assert_eq!(r.accept(0, &encode(&key(), 43, 1, &state())), Err(Rejected::Device(43)));
        assert_eq!(r.accept(0, &encode(&key(), 42, 1, &state())[..20]), Err(Rejected::Length(20)));
        assert_eq!(r.rejected, 3);
    }

    #[test]
    fn replayed_packets_are_refused() {
        let mut r = JoystickReceiver::new(key(), 42, None);
        let p5 = encode(&key(), 42, 5, &state());
        r.accept(0, &p5).unwrap();
        assert_eq!(r.accept(10, &p5), Err(Rejected::Replay { counter: 5, last: 5 }));
        assert!(r.accept(10, &encode(&key(), 42, 4, &state())).is_err());
        r.accept(20, &encode(&key(), 42, 6, &state())).unwrap();
        // after a restart that kept the counter, old packets stay refused
        let mut again = JoystickReceiver::new(key(), 42, r.last_counter());
        assert!(again.accept(0, &p5).is_err());
    }

    #[test]
    fn key_from_hex() {
        let k = PairingKey::from_hex(&"0a".repeat(32)).unwrap();
        assert_eq!(k.0, [10u8; 32]);
        assert!(PairingKey::from_hex("abc").unwrap_err().contains("64 hex"));
        assert!(PairingKey::from_hex(&"zz".repeat(32)).is_err());
        // a sign is not a digit; multi-byte characters are counted, not sliced
        assert!(PairingKey::from_hex(&"+f".repeat(32)).unwrap_err().contains("character 1 "));
        let e = PairingKey::from_hex(&("€".repeat(21) + "a")).unwrap_err();
        assert!(e.contains("22 characters") && !e.contains('€'), "{e}");
        let e = PairingKey::from_hex(&("a".repeat(63) + "€")).unwrap_err();
        assert!(e.contains("character 64 "), "{e}");
        assert_eq!(format!("{k:?}"), "PairingKey(…)");
    }
}

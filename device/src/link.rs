//! Transports and the console side of the link.
//!
//! A [`Transport`] moves wire bytes: serial ([`SerialTransport`]), UDP
//! ([`UdpTransport`]) or in-process to the simulator ([`SimTransport`]).
//! [`Link`] is the one state machine on top of any of them: handshake,
//! sequence numbers, frame decoding, link watchdog and reconnection.
//! [`FaultyTransport`] wraps any transport to drop, corrupt, delay and
//! duplicate frames or to cut the link, with a seed.
//!
//! Time is passed in (`now_us`), never read from a clock here.

use crate::protocol::{self, Command, Report, StreamDecoder, Telemetry};
use crate::sim::SimUnit;
use std::collections::VecDeque;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

/// Why bytes could not be moved.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("cannot open {what}: {source}")]
    Open { what: String, source: std::io::Error },
    #[error("link I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// Moves wire bytes to and from the unit.
pub trait Transport: Send {
    /// Sends the bytes of one or more wire frames.
    ///
    /// # Errors
    /// [`LinkError`] when the bytes could not be handed to the link.
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError>;
    /// Appends to `buf` what has arrived by `now_us`, without waiting.
    ///
    /// # Errors
    /// [`LinkError`] when the link failed.
    fn recv(&mut self, now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError>;
    /// What the transport is, for people.
    fn describe(&self) -> String;
    /// The simulated unit at the other end, when it runs in this process:
    /// a simulated operator looks at it (demo mode, tests).
    fn simulated_unit(&self) -> Option<&SimUnit> {
        None
    }
}

/// In-process transport to a simulated unit, which it advances to the
/// console's clock.
#[derive(Debug)]
pub struct SimTransport {
    pub unit: SimUnit,
}

impl SimTransport {
    #[must_use]
    pub fn new(unit: SimUnit) -> Self {
        Self { unit }
    }
}

impl Transport for SimTransport {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.unit.receive(bytes);
        Ok(())
    }
    fn recv(&mut self, now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        let now = self.unit.now_us();
        if now_us > now {
            self.unit.advance(now_us - now);
        }
        buf.extend(self.unit.take_output());
        Ok(())
    }
    fn describe(&self) -> String {
        format!("simulated unit {}", self.unit.config().serial)
    }
    fn simulated_unit(&self) -> Option<&SimUnit> {
        Some(&self.unit)
    }
}

/// A serial port (a USB CDC device, or one end of a pseudo-terminal pair).
pub struct SerialTransport {
    port: serialport::TTYPort,
    path: String,
}

impl SerialTransport {
    /// Opens `path` at `baud`, 8N1, non-blocking reads.
    ///
    /// # Errors
    /// [`LinkError::Open`] naming the port.
    pub fn open(path: &str, baud: u32) -> Result<Self, LinkError> {
        let port = serialport::new(path, baud)
            .timeout(Duration::from_millis(0))
            .open_native()
            .map_err(|e| LinkError::Open {
                what: format!("serial port {path}"),
                source: std::io::Error::other(e.to_string()),
            })?;
        Self::from_port(port, path.to_owned())
    }

    /// An already open port (for example one end of `TTYPort::pair()`),
    /// switched to non-blocking reads and writes: a control tick never waits
    /// on the line.
    ///
    /// # Errors
    /// [`LinkError::Open`] if the port refuses the timeout.
    pub fn from_port(mut port: serialport::TTYPort, path: String) -> Result<Self, LinkError> {
        serialport::SerialPort::set_timeout(&mut port, Duration::ZERO).map_err(|e| LinkError::Open {
            what: format!("serial port {path}"),
            source: std::io::Error::other(e.to_string()),
        })?;
        Ok(Self { port, path })
    }
}

impl Transport for SerialTransport {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        match self.port.write_all(bytes) {
            Ok(()) => Ok(()),
            // The line's buffer is full (nobody reading): the frame is lost,
            // as on a wire; the link watchdog tells the rest.
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }
    fn recv(&mut self, _now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        read_available(&mut self.port, buf)
    }
    fn describe(&self) -> String {
        format!("serial {}", self.path)
    }
}

/// Reads what a non-blocking reader has, until it would block.
pub fn read_available(r: &mut impl Read, buf: &mut Vec<u8>) -> Result<(), LinkError> {
    let mut chunk = [0u8; 4096];
    loop {
        match r.read(&mut chunk) {
            Ok(0) => return Ok(()),
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => return Ok(()),
            Err(e) => return Err(e.into()),
        }
    }
}

/// UDP: one wire frame a datagram, to the unit's address.
pub struct UdpTransport {
    socket: UdpSocket,
    peer: SocketAddr,
    /// Datagrams from elsewhere, or holding no single frame: dropped.
    pub dropped_datagrams: u64,
}

impl UdpTransport {
    /// Binds `local` and talks to `peer`.
    ///
    /// # Errors
    /// [`LinkError::Open`] naming the addresses.
    pub fn open(local: SocketAddr, peer: SocketAddr) -> Result<Self, LinkError> {
        let socket = nonblocking_udp(local, &format!("UDP {local} -> {peer}"))?;
        Ok(Self {
            socket,
            peer,
            dropped_datagrams: 0,
        })
    }
}

impl Transport for UdpTransport {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        // one datagram per wire frame
        for frame in bytes.split_inclusive(|&b| b == 0) {
            match self.socket.send_to(frame, self.peer) {
                Ok(_) => {}
                // nobody listening yet: like a dropped frame, not a failure
                Err(e) if e.kind() == ErrorKind::ConnectionRefused || e.kind() == ErrorKind::WouldBlock => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }
    fn recv(&mut self, _now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        let mut d = [0u8; 2048];
        loop {
            match self.socket.recv_from(&mut d) {
                // one whole frame a datagram, from our unit only: nothing is
                // joined across datagrams, and nobody else is heard
                Ok((n, from)) if from == self.peer && protocol::datagram_frame(&d[..n]).is_ok() => buf.extend_from_slice(&d[..n]),
                Ok(_) => self.dropped_datagrams += 1,
                Err(e) if crate::link::nothing_now(&e) => {
                    return Ok(());
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
    fn describe(&self) -> String {
        format!("UDP {}", self.peer)
    }
}

/// An error that only means "nothing more to read now" on a non-blocking
/// socket (or an ICMP refusal from a peer not yet listening).
pub(crate) fn nothing_now(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        ErrorKind::WouldBlock | ErrorKind::ConnectionRefused | ErrorKind::Interrupted
    )
}

/// A UDP socket bound to `addr`, non-blocking; `what` names it in errors.
pub(crate) fn nonblocking_udp(addr: SocketAddr, what: &str) -> Result<UdpSocket, LinkError> {
    let open = || -> std::io::Result<UdpSocket> {
        let s = UdpSocket::bind(addr)?;
        s.set_nonblocking(true)?;
        Ok(s)
    };
    open().map_err(|source| LinkError::Open {
        what: what.to_owned(),
        source,
    })
}

/// Link faults to inject, each a probability per frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkFaults {
    pub drop: f64,
    pub corrupt: f64,
    pub duplicate: f64,
    /// Probability a frame is delayed by `delay_us`.
    pub delay: f64,
    pub delay_us: u64,
    /// Cut the link (both ways) from this time on.
    pub cut_at_us: Option<u64>,
}

/// A transport with seeded faults on the unit-to-console and
/// console-to-unit frames.
pub struct FaultyTransport<T> {
    inner: T,
    pub faults: LinkFaults,
    rng: fastrand::Rng,
    now_us: u64,
    /// Held frames and when they go on: to the unit, to the console.
    delayed_down: VecDeque<(u64, Vec<u8>)>,
    delayed_up: VecDeque<(u64, Vec<u8>)>,
    up: StreamDecoderRaw,
    down: StreamDecoderRaw,
}

/// Splits a byte stream into wire frames, keeping the bytes.
#[derive(Default)]
struct StreamDecoderRaw {
    partial: Vec<u8>,
}

impl StreamDecoderRaw {
    fn frames(&mut self, bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        for &b in bytes {
            self.partial.push(b);
            if b == 0 {
                out.push(std::mem::take(&mut self.partial));
            }
        }
        out
    }
}

impl<T: Transport> FaultyTransport<T> {
    #[must_use]
    pub fn new(inner: T, faults: LinkFaults, seed: u64) -> Self {
        Self {
            inner,
            faults,
            rng: fastrand::Rng::with_seed(seed),
            now_us: 0,
            delayed_down: VecDeque::new(),
            delayed_up: VecDeque::new(),
            up: StreamDecoderRaw::default(),
            down: StreamDecoderRaw::default(),
        }
    }

    #[must_use]
    pub fn inner(&self) -> &T {
        &self.inner
    }
    pub fn inner_mut(&mut self) -> &mut T {
        &mut self.inner
    }

    fn cut(&self) -> bool {
        self.faults.cut_at_us.is_some_and(|t| self.now_us >= t)
    }

    /// The frames that survive, possibly corrupted or doubled.
    fn mangle(&mut self, frame: Vec<u8>) -> Vec<Vec<u8>> {
        if self.cut() || self.rng.f64() < self.faults.drop {
            return Vec::new();
        }
        let mut f = frame;
        if self.rng.f64() < self.faults.corrupt && f.len() > 1 {
            let i = self.rng.usize(..f.len() - 1);
            f[i] ^= 1 << self.rng.u32(0..8);
            if f[i] == 0 {
                f[i] = 0x55;
            }
        }
        if self.rng.f64() < self.faults.duplicate {
            vec![f.clone(), f]
        } else {
            vec![f]
        }
    }
}

impl<T: Transport> Transport for FaultyTransport<T> {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        for frame in self.down.frames(bytes) {
            for f in self.mangle(frame) {
                if self.rng.f64() < self.faults.delay {
                    self.delayed_down.push_back((self.now_us + self.faults.delay_us, f));
                } else {
                    self.inner.send(&f)?;
                }
            }
        }
        Ok(())
    }
    fn recv(&mut self, now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        self.now_us = now_us;
        // held frames whose time has come, both ways (a cut link drops them)
        while self.delayed_down.front().is_some_and(|d| d.0 <= now_us) {
            let (_, f) = self.delayed_down.pop_front().expect("checked");
            if !self.cut() {
                self.inner.send(&f)?;
            }
        }
        while self.delayed_up.front().is_some_and(|d| d.0 <= now_us) {
            let (_, f) = self.delayed_up.pop_front().expect("checked");
            if !self.cut() {
                buf.extend_from_slice(&f);
            }
        }
        let mut raw = Vec::new();
        self.inner.recv(now_us, &mut raw)?;
        for frame in self.up.frames(&raw) {
            for f in self.mangle(frame) {
                if self.rng.f64() < self.faults.delay {
                    self.delayed_up.push_back((now_us + self.faults.delay_us, f));
                } else {
                    buf.extend_from_slice(&f);
                }
            }
        }
        Ok(())
    }
    fn describe(&self) -> String {
        format!("{} (with injected faults)", self.inner.describe())
    }
    fn simulated_unit(&self) -> Option<&SimUnit> {
        self.inner.simulated_unit()
    }
}

/// Who is at the other end.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnitInfo {
    pub protocol_version: u8,
    pub serial: String,
    pub firmware: [u8; 3],
    /// Differs at every power-up of the unit.
    pub boot_id: u32,
    /// A simulated unit, not hardware.
    pub simulated: bool,
}

/// The link as the console sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkState {
    /// Sending Hello, waiting for the unit.
    Connecting,
    /// Handshake done, telemetry flowing.
    Connected,
    /// The unit spoke another protocol version: nothing is sent but Hello.
    Incompatible { version: u8 },
    /// No valid frame for longer than the link timeout; reconnecting.
    Lost,
}

/// What [`Link::poll`] brought.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    Connected(UnitInfo),
    Telemetry(Box<Telemetry>),
    Nack {
        seq: u16,
        reason: u16,
    },
    /// A Home move ended (`protocol::home` outcomes).
    HomeResult {
        axis: u8,
        outcome: u8,
        peak_counts: i32,
        amplitude: u16,
        samples: u16,
    },
    /// The link timed out.
    Lost,
    /// A frame failed to decode (count only; never stops the link).
    BadFrame,
}

/// Link timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkTiming {
    /// No valid frame for this long: the link is lost (100 ms).
    pub timeout_us: u64,
    /// Hello resent this often while connecting.
    pub hello_period_us: u64,
}

impl Default for LinkTiming {
    fn default() -> Self {
        Self {
            timeout_us: 100_000,
            hello_period_us: 50_000,
        }
    }
}

impl Transport for Box<dyn Transport> {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.as_mut().send(bytes)
    }
    fn recv(&mut self, now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        self.as_mut().recv(now_us, buf)
    }
    fn describe(&self) -> String {
        self.as_ref().describe()
    }
    fn simulated_unit(&self) -> Option<&SimUnit> {
        self.as_ref().simulated_unit()
    }
}

/// The console's end of the link, over any transport.
pub struct Link<T = Box<dyn Transport>> {
    transport: T,
    timing: LinkTiming,
    tx_seq: u16,
    decoder: StreamDecoder,
    state: LinkState,
    info: Option<UnitInfo>,
    last_rx_us: Option<u64>,
    last_hello_us: Option<u64>,
    rx: Vec<u8>,
    pub bad_frames: u64,
    /// Valid frames of another session (or a reply to another Hello):
    /// dropped.
    pub foreign_frames: u64,
    /// The nonces of this console's Hellos.
    rng: fastrand::Rng,
    /// The nonce of the Hello of this connection.
    nonce: u64,
    /// The session the unit opened for it (0: none yet).
    session: u32,
}

impl<T: Transport> Link<T> {
    /// A link whose Hello nonces are drawn from the system's entropy: a
    /// console started again never repeats the nonces of its last run (the
    /// unit refuses a Hello nonce it has seen).
    #[must_use]
    pub fn new(transport: T, timing: LinkTiming) -> Self {
        Self::with_nonce_seed(transport, timing, fastrand::u64(..))
    }

    /// A link whose Hello nonces come from `seed` (deterministic tests).
    #[must_use]
    pub fn with_nonce_seed(transport: T, timing: LinkTiming, seed: u64) -> Self {
        let mut rng = fastrand::Rng::with_seed(seed);
        let nonce = rng.u64(..);
        Self {
            transport,
            timing,
            tx_seq: 0,
            decoder: StreamDecoder::new(),
            state: LinkState::Connecting,
            info: None,
            last_rx_us: None,
            last_hello_us: None,
            rx: Vec::new(),
            bad_frames: 0,
            foreign_frames: 0,
            rng,
            nonce,
            session: 0,
        }
    }

    /// The nonce of this connection's Hello.
    #[must_use]
    pub fn nonce(&self) -> u64 {
        self.nonce
    }

    /// The session of this connection, 0 before the unit answered.
    #[must_use]
    pub fn session(&self) -> u32 {
        self.session
    }

    #[must_use]
    pub fn state(&self) -> &LinkState {
        &self.state
    }
    #[must_use]
    pub fn unit(&self) -> Option<&UnitInfo> {
        self.info.as_ref()
    }
    #[must_use]
    pub fn describe(&self) -> String {
        self.transport.describe()
    }
    /// The transport, for fault injection in tests and for diagnostics.
    #[must_use]
    pub fn transport(&self) -> &T {
        &self.transport
    }
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Sends a command with the next sequence number; returns that number.
    /// Crate-private: outside this crate, commands reach the unit only
    /// through [`crate::supervisor::Device`].
    ///
    /// # Errors
    /// [`LinkError`] from the transport.
    pub(crate) fn send(&mut self, cmd: &Command) -> Result<u16, LinkError> {
        self.tx_seq = self.tx_seq.wrapping_add(1);
        let session = if matches!(cmd, Command::Hello { .. }) { 0 } else { self.session };
        self.transport.send(&protocol::encode_command(self.tx_seq, session, cmd))?;
        Ok(self.tx_seq)
    }

    /// Reads and decodes what arrived, runs the handshake and the link
    /// watchdog.
    ///
    /// # Errors
    /// [`LinkError`] from the transport (the link state is unchanged: the
    /// caller may go on polling, and the watchdog will declare it lost).
    pub fn poll(&mut self, now_us: u64) -> Result<Vec<LinkEvent>, LinkError> {
        let mut events = Vec::new();
        self.rx.clear();
        let read = self.transport.recv(now_us, &mut self.rx);
        let mut frames = Vec::new();
        self.decoder.push(&self.rx, |f| frames.push(f.and_then(protocol::decode_report)));
        for f in frames {
            match f {
                Err(_) => {
                    self.bad_frames += 1;
                    events.push(LinkEvent::BadFrame);
                }
                Ok(frame) => {
                    if let Report::HelloReply {
                        protocol_version,
                        serial,
                        firmware,
                        boot_id,
                        nonce,
                        simulated,
                    } = frame.message
                    {
                        // only the answer to this connection's Hello opens its session
                        if nonce != self.nonce || frame.session == 0 {
                            self.foreign_frames += 1;
                            continue;
                        }
                        self.last_rx_us = Some(now_us);
                        if protocol_version != protocol::PROTOCOL_VERSION {
                            self.state = LinkState::Incompatible { version: protocol_version };
                            continue;
                        }
                        let info = UnitInfo {
                            protocol_version,
                            serial: serial.as_str().to_owned(),
                            firmware,
                            boot_id,
                            simulated,
                        };
                        if self.state != LinkState::Connected || frame.session != self.session {
                            self.session = frame.session;
                            self.state = LinkState::Connected;
                            events.push(LinkEvent::Connected(info.clone()));
                        }
                        self.info = Some(info);
                        continue;
                    }
                    if self.session == 0 || frame.session != self.session {
                        self.foreign_frames += 1;
                        continue;
                    }
                    self.last_rx_us = Some(now_us);
                    match frame.message {
                        Report::HelloReply { .. } => {}
                        Report::Telemetry(t) => {
                            if self.state == LinkState::Connected {
                                events.push(LinkEvent::Telemetry(Box::new(t)));
                            }
                        }
                        Report::Nack { seq, reason } => events.push(LinkEvent::Nack { seq, reason }),
                        Report::HomeResult {
                            axis,
                            outcome,
                            peak_counts,
                            amplitude,
                            samples,
                        } => events.push(LinkEvent::HomeResult {
                            axis,
                            outcome,
                            peak_counts,
                            amplitude,
                            samples,
                        }),
                    }
                }
            }
        }
        // Watchdog: silence for longer than the timeout loses the link.
        let silent = self.last_rx_us.is_none_or(|t| now_us.saturating_sub(t) > self.timing.timeout_us);
        if self.state == LinkState::Connected && silent {
            self.state = LinkState::Lost;
            events.push(LinkEvent::Lost);
            // the next connection is a new session, asked with a new nonce
            self.session = 0;
            self.nonce = self.rng.u64(..);
        }
        // Handshake (and reconnection): Hello until the unit answers.
        if self.state != LinkState::Connected
            && self
                .last_hello_us
                .is_none_or(|t| now_us.saturating_sub(t) >= self.timing.hello_period_us)
        {
            self.last_hello_us = Some(now_us);
            self.send(&Command::Hello { nonce: self.nonce })?;
        }
        read?;
        Ok(events)
    }
}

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
    /// The rest of a frame the line's buffer took only part of: written
    /// before anything else, so that the line carries whole frames only.
    rest: Vec<u8>,
    /// Frames dropped whole because the line was still busy with the one
    /// before (a line slower than the commands: the latest target wins).
    pub dropped_frames: u64,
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
        Ok(Self {
            port,
            path,
            rest: Vec::new(),
            dropped_frames: 0,
        })
    }

    /// Writes what the line's buffer takes of `bytes` now (how much, in
    /// bytes); the rest is kept.
    fn write_some(&mut self, bytes: &[u8]) -> Result<usize, LinkError> {
        let done = write_available(&mut self.port, bytes)?;
        self.rest = bytes[done..].to_vec();
        Ok(done)
    }
}

impl Transport for SerialTransport {
    /// A frame goes out whole or not at all: a frame cut by a full buffer
    /// would run into the next and spoil both. While the line still carries
    /// the rest of the frame before, a new one is dropped (each target is
    /// absolute: the next tick's replaces it), as on a wire; the link
    /// watchdog tells the rest.
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        if !self.rest.is_empty() {
            let rest = std::mem::take(&mut self.rest);
            self.write_some(&rest)?;
            if !self.rest.is_empty() {
                self.dropped_frames += 1;
                return Ok(());
            }
        }
        if self.write_some(bytes)? == 0 {
            // nothing of it went out: nothing cut, nothing kept
            self.rest.clear();
            self.dropped_frames += 1;
        }
        Ok(())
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

/// Writes what `w` takes of `bytes` now, without waiting: how much.
///
/// # Errors
/// [`LinkError`] when the line failed (a full line is not an error: it
/// takes less).
pub fn write_available(w: &mut impl Write, bytes: &[u8]) -> Result<usize, LinkError> {
    let mut done = 0;
    while done < bytes.len() {
        match w.write(&bytes[done..]) {
            Ok(0) => break,
            Ok(n) => done += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            // The line's buffer is full (a slow line, or nobody reading)
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => break,
            Err(e) => return Err(e.into()),
        }
    }
    Ok(done)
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
    /// Pacing on a slow line: while a command sent longer ago than this is
    /// not yet taken by the unit (its telemetry's `last_seq`), or
    /// `max_in_flight` commands are not, the line is backed up, and targets
    /// and heartbeats wait for the unit to take what is on the way (or go
    /// out once this often: 20 ms, enough for the unit's watchdog, and
    /// frames lost on the way never hold the link). A line slower than the
    /// console's ticks then carries fresh targets, not a queue of stale ones
    /// (at 115 200 baud a second of 1 kHz targets would queue four seconds
    /// of motion); a real unit's line takes each command within a few
    /// milliseconds and is never paced.
    pub command_lag_us: u64,
    /// At most this many commands on the way (6: a 1 kHz console has 2 to
    /// 5 on a USB line, with telemetry every 2 ms).
    pub max_in_flight: usize,
}

impl Default for LinkTiming {
    fn default() -> Self {
        Self {
            timeout_us: 100_000,
            hello_period_us: 50_000,
            command_lag_us: 20_000,
            max_in_flight: 6,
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
    /// Commands of this session not yet taken by the unit: (seq, sent at).
    unacked: VecDeque<(u16, u64)>,
    /// When the last paced command (a target or heartbeat) went out.
    last_paced_us: Option<u64>,
    /// Targets and heartbeats held back on a backed-up line.
    pub held_commands: u64,
}

/// `a` is `b` or later, in the wrapping order of sequence numbers.
fn seq_at_or_after(a: u16, b: u16) -> bool {
    a.wrapping_sub(b) < 0x8000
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
            unacked: VecDeque::new(),
            last_paced_us: None,
            held_commands: 0,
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
    pub(crate) fn send(&mut self, now_us: u64, cmd: &Command) -> Result<u16, LinkError> {
        self.tx_seq = self.tx_seq.wrapping_add(1);
        let session = if matches!(cmd, Command::Hello { .. }) { 0 } else { self.session };
        self.transport.send(&protocol::encode_command(self.tx_seq, session, cmd))?;
        if session != 0 {
            if self.unacked.len() >= 1024 {
                self.unacked.pop_front();
            }
            self.unacked.push_back((self.tx_seq, now_us));
        }
        Ok(self.tx_seq)
    }

    /// True while the unit has not taken a command sent longer ago than
    /// [`LinkTiming::command_lag_us`], or [`LinkTiming::max_in_flight`]
    /// commands: the line is slower than the commands.
    #[must_use]
    pub fn backed_up(&self, now_us: u64) -> bool {
        self.unacked.len() >= self.timing.max_in_flight
            || self
                .unacked
                .front()
                .is_some_and(|&(_, sent)| now_us.saturating_sub(sent) > self.timing.command_lag_us)
    }

    /// Sends a target or a heartbeat, paced on a backed-up line (at most one
    /// every [`LinkTiming::command_lag_us`]: enough for the unit's watchdog,
    /// and it finds out when the line has drained); `None` when held back.
    /// Commands that change the unit's state (enable, disable, e-stop,
    /// reset, home) are never held: they go through [`Link::send`].
    ///
    /// # Errors
    /// [`LinkError`] from the transport.
    pub(crate) fn send_paced(&mut self, now_us: u64, cmd: &Command) -> Result<Option<u16>, LinkError> {
        if self.backed_up(now_us)
            && self
                .last_paced_us
                .is_some_and(|t| now_us.saturating_sub(t) < self.timing.command_lag_us)
        {
            self.held_commands += 1;
            return Ok(None);
        }
        self.last_paced_us = Some(now_us);
        self.send(now_us, cmd).map(Some)
    }

    /// The unit took every command up to `seq` (or refused it: answered).
    fn taken(&mut self, seq: u16) {
        while self.unacked.front().is_some_and(|&(s, _)| seq_at_or_after(seq, s)) {
            self.unacked.pop_front();
        }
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
                            self.unacked.clear();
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
                            if t.last_seq != 0 {
                                self.taken(t.last_seq);
                            }
                            if self.state == LinkState::Connected {
                                events.push(LinkEvent::Telemetry(Box::new(t)));
                            }
                        }
                        Report::Nack { seq, reason } => {
                            self.taken(seq);
                            events.push(LinkEvent::Nack { seq, reason });
                        }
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
            self.send(now_us, &Command::Hello { nonce: self.nonce })?;
        }
        read?;
        Ok(events)
    }
}

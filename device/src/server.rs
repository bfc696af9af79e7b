//! Runs a simulated unit behind a real port, in real time: the unit end of
//! `dissector-console sim --serial PATH` and `sim --udp ADDR`.
//!
//! The clock and the pause between polls are passed in, so that this loop
//! holds no clock of its own.

use crate::link::{LinkError, read_available};
use crate::sim::SimUnit;
use std::io::{ErrorKind, Write};
use std::net::{SocketAddr, UdpSocket};

/// The unit's side of a transport.
pub trait UnitPort {
    /// Hands what arrived to `unit`, without waiting.
    ///
    /// # Errors
    /// I/O errors of the port.
    fn receive(&mut self, unit: &mut SimUnit) -> Result<(), LinkError>;
    /// Sends what `unit` has to say (replies, telemetry) to its session's peer.
    ///
    /// # Errors
    /// I/O errors of the port.
    fn send(&mut self, unit: &mut SimUnit) -> Result<(), LinkError>;
}

/// A serial port, for the unit: a byte stream, one peer.
pub struct SerialUnitPort(pub serialport::TTYPort);

impl UnitPort for SerialUnitPort {
    fn receive(&mut self, unit: &mut SimUnit) -> Result<(), LinkError> {
        let mut buf = Vec::new();
        let read = read_available(&mut self.0, &mut buf);
        unit.receive(&buf);
        read
    }
    fn send(&mut self, unit: &mut SimUnit) -> Result<(), LinkError> {
        let bytes = unit.take_output();
        if bytes.is_empty() {
            return Ok(());
        }
        match self.0.write_all(&bytes) {
            Ok(()) => Ok(()),
            // nobody on the other end yet, or its buffer is full: the
            // frames are lost, as on a real line
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }
}

/// Senders a UDP unit tells apart (each a peer number for the unit's
/// session rules); the oldest is forgotten past this many.
const UDP_PEERS_KEPT: usize = 64;

/// A UDP socket, for the unit: one frame a datagram, each sender a peer;
/// replies and telemetry go to the current session's peer only.
pub struct UdpUnitPort {
    socket: UdpSocket,
    /// (address, peer number), oldest first.
    peers: Vec<(SocketAddr, u64)>,
    next_peer: u64,
}

impl UdpUnitPort {
    /// Binds `addr`.
    ///
    /// # Errors
    /// [`LinkError::Open`] naming the address.
    pub fn bind(addr: SocketAddr) -> Result<Self, LinkError> {
        let socket = crate::link::nonblocking_udp(addr, &format!("UDP {addr}"))?;
        Ok(Self {
            socket,
            peers: Vec::new(),
            next_peer: 1,
        })
    }

    /// The bound address.
    ///
    /// # Errors
    /// I/O errors of the socket.
    pub fn local_addr(&self) -> Result<SocketAddr, LinkError> {
        Ok(self.socket.local_addr()?)
    }

    fn peer_of(&mut self, from: SocketAddr) -> u64 {
        if let Some((_, id)) = self.peers.iter().find(|(a, _)| *a == from) {
            return *id;
        }
        if self.peers.len() >= UDP_PEERS_KEPT {
            self.peers.remove(0);
        }
        let id = self.next_peer;
        self.next_peer += 1;
        self.peers.push((from, id));
        id
    }
}

impl UnitPort for UdpUnitPort {
    fn receive(&mut self, unit: &mut SimUnit) -> Result<(), LinkError> {
        let mut d = [0u8; 2048];
        loop {
            match self.socket.recv_from(&mut d) {
                Ok((n, from)) => {
                    let peer = self.peer_of(from);
                    unit.receive_datagram(peer, &d[..n]);
                }
                Err(e) if crate::link::nothing_now(&e) => return Ok(()),
                Err(e) => return Err(e.into()),
            }
        }
    }
    fn send(&mut self, unit: &mut SimUnit) -> Result<(), LinkError> {
        let bytes = unit.take_output();
        let Some(peer) = unit.session_peer() else { return Ok(()) };
        let Some(&(addr, _)) = self.peers.iter().find(|(_, id)| *id == peer) else {
            return Ok(());
        };
        for frame in bytes.split_inclusive(|&b| b == 0) {
            match self.socket.send_to(frame, addr) {
                Ok(_) => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::ConnectionRefused) => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }
}

/// Serves `unit` on `port` until `stop()` says so: hands it what arrived,
/// moves it to `now_us()`, sends its replies and telemetry, lets `between`
/// look at it or change it (a power cycle, a fault), then `pause()`s. Port
/// errors are passed to `on_error` and the loop goes on: a garbled or
/// absent console never stops the unit.
pub fn serve(
    port: &mut dyn UnitPort,
    unit: &mut SimUnit,
    now_us: &mut dyn FnMut() -> u64,
    pause: &mut dyn FnMut(),
    stop: &dyn Fn() -> bool,
    on_error: &mut dyn FnMut(&LinkError),
    between: &mut dyn FnMut(&mut SimUnit),
) {
    while !stop() {
        if let Err(e) = port.receive(unit) {
            on_error(&e);
        }
        let t = now_us();
        if t > unit.now_us() {
            unit.advance(t - unit.now_us());
        }
        if let Err(e) = port.send(unit) {
            on_error(&e);
        }
        between(unit);
        pause();
    }
}

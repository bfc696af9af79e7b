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
    /// Appends what arrived, without waiting.
    ///
    /// # Errors
    /// I/O errors of the port.
    fn read(&mut self, buf: &mut Vec<u8>) -> Result<(), LinkError>;
    /// Sends wire bytes.
    ///
    /// # Errors
    /// I/O errors of the port.
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError>;
}

/// A serial port, for the unit.
pub struct SerialUnitPort(pub serialport::TTYPort);

impl UnitPort for SerialUnitPort {
    fn read(&mut self, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        read_available(&mut self.0, buf)
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        match self.0.write_all(bytes) {
            Ok(()) => Ok(()),
            // nobody on the other end yet, or its buffer is full: the
            // frames are lost, as on a real line
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }
}

/// A UDP socket, answering whoever last sent a datagram.
pub struct UdpUnitPort {
    socket: UdpSocket,
    peer: Option<SocketAddr>,
}

impl UdpUnitPort {
    /// Binds `addr`.
    ///
    /// # Errors
    /// [`LinkError::Open`] naming the address.
    pub fn bind(addr: SocketAddr) -> Result<Self, LinkError> {
        let socket = crate::link::nonblocking_udp(addr, &format!("UDP {addr}"))?;
        Ok(Self { socket, peer: None })
    }

    /// The bound address.
    ///
    /// # Errors
    /// I/O errors of the socket.
    pub fn local_addr(&self) -> Result<SocketAddr, LinkError> {
        Ok(self.socket.local_addr()?)
    }
}

impl UnitPort for UdpUnitPort {
    fn read(&mut self, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        let mut d = [0u8; 2048];
        loop {
            match self.socket.recv_from(&mut d) {
                Ok((n, from)) => {
                    self.peer = Some(from);
                    buf.extend_from_slice(&d[..n]);
                }
                Err(e) if crate::link::nothing_now(&e) => {
                    return Ok(());
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        let Some(peer) = self.peer else { return Ok(()) };
        for frame in bytes.split_inclusive(|&b| b == 0) {
            match self.socket.send_to(frame, peer) {
                Ok(_) => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::ConnectionRefused) => {}
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }
}

/// Serves `unit` on `port` until `stop()` says so: reads commands, moves
/// the unit to `now_us()`, writes its replies and telemetry, then `pause()`s.
/// Port errors are passed to `on_error` and the loop goes on: a garbled or
/// absent console never stops the unit.
pub fn serve(
    port: &mut dyn UnitPort,
    unit: &mut SimUnit,
    now_us: &mut dyn FnMut() -> u64,
    pause: &mut dyn FnMut(),
    stop: &dyn Fn() -> bool,
    on_error: &mut dyn FnMut(&LinkError),
) {
    let mut buf = Vec::with_capacity(4096);
    while !stop() {
        buf.clear();
        if let Err(e) = port.read(&mut buf) {
            on_error(&e);
        }
        unit.receive(&buf);
        let t = now_us();
        if t > unit.now_us() {
            unit.advance(t - unit.now_us());
        }
        let out = unit.take_output();
        if !out.is_empty()
            && let Err(e) = port.write(&out)
        {
            on_error(&e);
        }
        pause();
    }
}

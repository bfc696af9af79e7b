//! The wireless joystick (`device::joystick`), read on its own `joystick`
//! thread: each packet is checked (tag, device, a counter above every one
//! taken before) and its counter written to the counter file *before* the
//! packet is taken, so that packets recorded before a console restart are
//! refused after it. A packet whose counter cannot be written moves nothing.

use crate::config::JoystickConfig;
use crate::control::contract::{InputPoller, InputSample, InputSource, SegmentSel, Severity};
use crate::input::thread::{BlockingInput, spawn_input_thread};
use dissector_device::joystick::{JoystickReceiver, SegmentSwitch, button};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The last counter taken, as the counter file keeps it (`None`: no file,
/// a joystick never heard).
///
/// # Errors
/// A file there that is not a counter, in words: refused rather than
/// guessed (a wrong counter would take replayed packets).
pub fn read_counter(path: &Path) -> Result<Option<u64>, String> {
    let text = match crate::limits::read_text(path, crate::limits::COUNTER) {
        Err(crate::limits::ReadError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e.to_string()),
        Ok(t) => t,
    };
    text.trim().parse().map(Some).map_err(|_| {
        format!(
            "{} is not a joystick counter (a whole number): refused; delete it only if the joystick was paired anew",
            path.display()
        )
    })
}

/// Writes `counter` to `path`, replaced whole (a temporary file renamed
/// over it). Not flushed to the disk: what it guards against is a console
/// restart, and a rename a crashed process left is visible to the next one;
/// a flush per packet would cost the joystick thread milliseconds at 100 Hz.
fn write_counter(path: &Path, counter: u64) -> Result<(), String> {
    crate::limits::writable_as_file(path, "the joystick's counter file")?;
    let tmp = path.with_extension("counter.tmp");
    std::fs::write(&tmp, format!("{counter}\n"))
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// The joystick's socket and receiver, for its thread.
pub struct JoystickInput {
    socket: UdpSocket,
    receiver: JoystickReceiver,
    counter_file: PathBuf,
    clock: Box<dyn Fn() -> u64 + Send>,
    was_live: bool,
    keep_failed_said: bool,
}

impl JoystickInput {
    /// Listens on `cfg.listen` for the paired joystick; its last counter
    /// from `cfg.counter_file`; time from `clock` (the console's, µs).
    ///
    /// # Errors
    /// The socket's or the counter file's error, in words.
    pub fn bind(cfg: &JoystickConfig, clock: impl Fn() -> u64 + Send + 'static) -> Result<Self, String> {
        let last = read_counter(&cfg.counter_file)?;
        let receiver = JoystickReceiver::new(cfg.pairing_key.clone(), cfg.device_id, last);
        let socket = UdpSocket::bind(cfg.listen).map_err(|e| format!("cannot listen for the wireless joystick on {}: {e}", cfg.listen))?;
        Ok(Self {
            socket,
            receiver,
            counter_file: cfg.counter_file.clone(),
            clock: Box::new(clock),
            was_live: false,
            keep_failed_said: false,
        })
    }

    /// The address it listens on.
    ///
    /// # Errors
    /// The socket's.
    pub fn local_addr(&self) -> std::io::Result<std::net::SocketAddr> {
        self.socket.local_addr()
    }

    /// Packets refused so far (replayed, forged, another joystick's …).
    #[must_use]
    pub fn rejected(&self) -> u64 {
        self.receiver.rejected
    }

    fn take(&mut self, datagram: &[u8], log: &mut dyn FnMut(Severity, String)) {
        let now = (self.clock)();
        let file = self.counter_file.clone();
        if let Err(dissector_device::joystick::Rejected::NotKept(why)) =
            self.receiver.accept_kept(now, datagram, |c| write_counter(&file, c))
            && !self.keep_failed_said
        {
            self.keep_failed_said = true;
            log(
                Severity::Error,
                format!("Wireless joystick refused: its counter cannot be kept ({why}); a replay after a restart could not be told apart."),
            );
        }
    }
}

impl BlockingInput for JoystickInput {
    fn wait(&mut self, timeout: Duration, log: &mut dyn FnMut(Severity, String)) -> Option<InputSample> {
        let mut d = [0u8; 256];
        let _ = self.socket.set_read_timeout(Some(timeout.max(Duration::from_millis(1))));
        if let Ok((n, _)) = self.socket.recv_from(&mut d) {
            self.take(&d[..n], log);
            // and whatever else is waiting, without waiting
            let _ = self.socket.set_nonblocking(true);
            while let Ok((n, _)) = self.socket.recv_from(&mut d) {
                self.take(&d[..n], log);
            }
            let _ = self.socket.set_nonblocking(false);
        }
        let state = self.receiver.input((self.clock)());
        match (&state, self.was_live) {
            (Some(_), false) => log(Severity::Info, "Wireless joystick connected.".into()),
            (None, true) => log(
                Severity::Warning,
                "Wireless joystick silent: motion stopped (deadman released).".into(),
            ),
            _ => {}
        }
        self.was_live = state.is_some();
        let s = state?;
        Some(InputSample {
            t_us: 0,
            source: InputSource::Joystick,
            x: s.x,
            y: s.y,
            advance: if s.pressed(button::ADVANCE) { 1.0 } else { 0.0 },
            retract: if s.pressed(button::RETRACT) { 1.0 } else { 0.0 },
            deadman: s.pressed(button::DEADMAN),
            clutch: s.pressed(button::CLUTCH),
            segment: Some(match s.segment {
                SegmentSwitch::Proximal => SegmentSel::Proximal,
                SegmentSwitch::Distal => SegmentSel::Distal,
            }),
            toggle_segment: false,
            estop: s.pressed(button::ESTOP),
        })
    }
}

/// The wireless joystick on its own thread, its samples stamped by `clock`.
///
/// # Errors
/// The socket, the counter file or the thread, in words.
pub fn joystick_poller(
    cfg: &JoystickConfig,
    clock: impl Fn() -> u64 + Send + Sync + Clone + 'static,
) -> Result<Box<dyn InputPoller>, String> {
    let input = JoystickInput::bind(cfg, clock.clone())?;
    let poller = spawn_input_thread("joystick", input, clock).map_err(|e| format!("the joystick's thread did not start: {e}"))?;
    Ok(Box::new(poller))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_counter_file_is_read_back_and_anything_else_refused() {
        let dir = std::env::temp_dir().join(format!("dissector-joy-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("j.counter");
        assert_eq!(read_counter(&f), Ok(None), "no file: a joystick never heard");
        write_counter(&f, 1_234_567).unwrap();
        assert_eq!(read_counter(&f), Ok(Some(1_234_567)));
        std::fs::write(&f, "twelve").unwrap();
        assert!(read_counter(&f).unwrap_err().contains("is not a joystick counter"));
        std::fs::write(&f, "9".repeat(10_000)).unwrap();
        assert!(read_counter(&f).is_err(), "bounded and refused");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

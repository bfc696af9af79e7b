//! A console and a simulated unit on the two ends of a pseudo-terminal,
//! stepped together on a simulated clock; an operator who answers homing's
//! questions from the tube's truth. Shared by the integration tests that
//! need a whole console against a unit whose truth they can see.
//!
//! In lockstep: each side, before it reads, waits until every byte the
//! other side has written has come through the kernel. A pseudo-terminal
//! hands written bytes to the reader from a kernel worker thread, which a
//! busy machine runs milliseconds late; without the wait a late delivery
//! would be simulated silence (a link lost, a watchdog expired) that
//! depends on the machine's load, not on the console.
#![allow(dead_code)] // each test uses its part

use dissector_console::control::contract::{HomingState, Intent, Snapshot};
use dissector_console::control::controller::{ControlConfig, Controller};
use dissector_console::unit::calibrations::CalibrationSource;
use dissector_core::calibration::CalibrationFile;
use dissector_core::{Joints, Robot};
use dissector_device::homing::{Action, HomingStatus, Question, answer_from_truth};
use dissector_device::link::{Link, LinkError, LinkTiming, SerialTransport, Transport, read_available, write_available};
use dissector_device::sim::SimUnit;
use dissector_device::supervisor::{Device, SupervisorConfig};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// How long a reader waits for bytes the other side wrote: far beyond any
/// delivery delay of a loaded machine; reached only when the writer's
/// bytes never went out (its line full: then they were lost, as on a real
/// line, and the step goes on without them).
const DELIVERY_WAIT: Duration = Duration::from_secs(5);

/// Reads what `read` gives into `buf` until `*got` reaches `expected` (or
/// the wait runs out).
fn read_until(
    expected: u64,
    got: &mut u64,
    buf: &mut Vec<u8>,
    mut read: impl FnMut(&mut Vec<u8>) -> Result<(), LinkError>,
) -> Result<(), LinkError> {
    let deadline = Instant::now() + DELIVERY_WAIT;
    loop {
        let before = buf.len();
        read(buf)?;
        *got += (buf.len() - before) as u64;
        if *got >= expected || Instant::now() >= deadline {
            return Ok(());
        }
        std::thread::sleep(Duration::from_micros(20));
    }
}

/// The console's end of the line: the console's own serial transport,
/// counting what it hands to the line and waiting, before it reads, for
/// every byte the unit's end wrote.
struct LockstepTransport {
    inner: SerialTransport,
    sent_by_console: Arc<AtomicU64>,
    sent_by_unit: Arc<AtomicU64>,
    received: u64,
}

impl Transport for LockstepTransport {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.inner.send(bytes)?;
        // the unit's end reads every step: the line never fills, so the
        // transport wrote all of it
        self.sent_by_console.fetch_add(bytes.len() as u64, Ordering::SeqCst);
        Ok(())
    }
    fn recv(&mut self, now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        let expected = self.sent_by_unit.load(Ordering::SeqCst);
        let inner = &mut self.inner;
        read_until(expected, &mut self.received, buf, |b| inner.recv(now_us, b))
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
}

/// The unit's end of the line, counting what it writes and waiting, before
/// it reads, for every byte the console's end handed to the line.
struct LockstepUnitPort {
    port: serialport::TTYPort,
    sent_by_console: Arc<AtomicU64>,
    sent_by_unit: Arc<AtomicU64>,
    received: u64,
}

impl LockstepUnitPort {
    /// What arrived from the console, all of it.
    fn receive(&mut self) -> Vec<u8> {
        let expected = self.sent_by_console.load(Ordering::SeqCst);
        let mut buf = Vec::new();
        let port = &mut self.port;
        read_until(expected, &mut self.received, &mut buf, |b| read_available(port, b)).expect("the unit's end of the line reads");
        buf
    }
    /// Writes `bytes`; what the line does not take is lost, as on a real
    /// line (and not waited for).
    fn send(&mut self, bytes: &[u8]) {
        let done = write_available(&mut self.port, bytes).expect("the unit's end of the line writes");
        self.sent_by_unit.fetch_add(done as u64, Ordering::SeqCst);
    }
}

/// The calibration of `unit`, as the wizard finds it (from the simulator's
/// truth: the wizard's own tests are elsewhere).
pub fn calibration_of(unit: &SimUnit) -> CalibrationFile {
    unit.true_calibration(&Robot::default())
}

/// What an operator looking at a tube of joints `j` answers.
pub fn answer(q: Question, j: &Joints) -> Action {
    let t = &Robot::default().transmission;
    answer_from_truth(q, j, [t.proximal.thread_pitch_mm, t.distal.thread_pitch_mm])
}

/// The question homing asks now, if any, once per question (asked again
/// only after homing did something in between).
pub fn question(s: &Snapshot, last: &mut Option<(usize, Question)>) -> Option<Question> {
    let asking = match &s.homing {
        HomingState::Homing(v) => match v.status {
            HomingStatus::Asking(q) => Some((v.results.len(), q)),
            _ => None,
        },
        _ => None,
    };
    let Some(key) = asking else {
        *last = None;
        return None;
    };
    let q = key.1;
    if *last == Some(key) {
        return None;
    }
    *last = Some(key);
    Some(q)
}

/// (translation mm, rotation and bend deg) between measured and true joints.
pub fn off(m: &Joints, t: &Joints) -> (f64, f64) {
    let r = Robot::default();
    let bend = |s: &dissector_core::config::Segment, a: f64, b: f64| (s.theta_from_pull(a) - s.theta_from_pull(b)).to_degrees().abs();
    let tr = (m.q_p_mm - t.q_p_mm).abs().max((m.q_d_mm - t.q_d_mm).abs());
    let deg = [
        (m.phi_p_rad - t.phi_p_rad).to_degrees().abs(),
        (m.phi_d_rad - t.phi_d_rad).to_degrees().abs(),
        bend(&r.proximal, m.d_p_mm, t.d_p_mm),
        bend(&r.distal, m.d_d_mm, t.d_d_mm),
    ]
    .into_iter()
    .fold(0.0, f64::max);
    (tr, deg)
}

/// The console and a unit on the two ends of a pseudo-terminal, stepped
/// together a millisecond at a time.
pub struct Bench {
    pub console: Controller,
    port: LockstepUnitPort,
    pub unit: SimUnit,
    pub t_us: u64,
    /// The unit is switched off: nothing it would say reaches the line.
    pub off: bool,
    asked: Option<(usize, Question)>,
}

impl Bench {
    /// No demo tour.
    pub fn new(unit: SimUnit, dir: &Path) -> Self {
        Self::with_config(
            unit,
            dir,
            ControlConfig {
                tour_after_idle_us: None,
                ..ControlConfig::default()
            },
        )
    }

    pub fn with_config(unit: SimUnit, dir: &Path, cfg: ControlConfig) -> Self {
        let (master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
        let (sent_by_console, sent_by_unit) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
        let transport: Box<dyn Transport> = Box::new(LockstepTransport {
            inner: SerialTransport::from_port(master, "pty".into()).unwrap(),
            sent_by_console: sent_by_console.clone(),
            sent_by_unit: sent_by_unit.clone(),
            received: 0,
        });
        let dev = Device::new(
            Link::with_nonce_seed(transport, LinkTiming::default(), unit.boot_id().into()),
            Robot::default(),
            SupervisorConfig::default(),
        );
        let mut console = Controller::new(dev, cfg, false);
        console.set_calibration_source(CalibrationSource::Dir(dir.to_owned()));
        console.set_auto_homing(true);
        let mut slave = slave;
        serialport::SerialPort::set_timeout(&mut slave, Duration::ZERO).unwrap();
        let port = LockstepUnitPort {
            port: slave,
            sent_by_console,
            sent_by_unit,
            received: 0,
        };
        Self {
            console,
            port,
            unit,
            t_us: 0,
            off: false,
            asked: None,
        }
    }

    pub fn step(&mut self) {
        self.t_us += 1000;
        if self.off {
            // a unit switched off: what reaches the line is lost
            let _ = self.port.receive();
        } else {
            self.unit_step();
        }
        self.console.tick(self.t_us);
    }

    /// The unit runs on for `ms` while the console does not tick (a
    /// console stalled: its unit's watchdog expires after 100 ms).
    pub fn console_stalled(&mut self, ms: u64) {
        for _ in 0..ms {
            self.t_us += 1000;
            self.unit_step();
        }
    }

    /// The unit's millisecond: what came, its step, what it says.
    fn unit_step(&mut self) {
        let bytes = self.port.receive();
        self.unit.receive(&bytes);
        self.unit.advance(1000);
        let out = self.unit.take_output();
        if !out.is_empty() {
            self.port.send(&out);
        }
    }

    pub fn snapshot(&self) -> Snapshot {
        self.console.snapshot(self.t_us)
    }

    /// Steps until `done` holds of a snapshot (every 10 ms), the operator
    /// answering homing's questions from the tube's truth; at most `ms`.
    pub fn until(&mut self, ms: u64, done: impl Fn(&Snapshot) -> bool) -> bool {
        for k in 0..ms {
            self.step();
            if k % 10 == 0 {
                let s = self.snapshot();
                if done(&s) {
                    return true;
                }
                if let Some(q) = question(&s, &mut self.asked) {
                    let a = answer(q, &self.unit.true_joints());
                    self.console.handle(self.t_us, Intent::Homing(a));
                }
            }
        }
        false
    }
}

pub fn homed_and_on(s: &Snapshot) -> bool {
    s.homing.homed() && s.device.enabled && s.device.measured.is_some()
}

//! A console and a simulated unit on the two ends of a pseudo-terminal,
//! stepped together on a simulated clock; an operator who answers homing's
//! questions from the tube's truth. Shared by the integration tests that
//! need a whole console against a unit whose truth they can see.
#![allow(dead_code)] // each test uses its part

use dissector_console::control::contract::{HomingState, Intent, Snapshot};
use dissector_console::control::controller::{ControlConfig, Controller};
use dissector_console::unit::calibrations::CalibrationSource;
use dissector_core::calibration::CalibrationFile;
use dissector_core::{Joints, Robot};
use dissector_device::homing::{Action, HomingStatus, Question, answer_from_truth};
use dissector_device::link::{Link, LinkTiming, SerialTransport, Transport};
use dissector_device::server::{SerialUnitPort, UnitPort};
use dissector_device::sim::{SimConfig, SimUnit};
use dissector_device::supervisor::{Device, SupervisorConfig};
use std::path::Path;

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
    port: SerialUnitPort,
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
        let transport: Box<dyn Transport> = Box::new(SerialTransport::from_port(master, "pty".into()).unwrap());
        let dev = Device::new(
            Link::with_nonce_seed(transport, LinkTiming::default(), unit.boot_id().into()),
            Robot::default(),
            SupervisorConfig::default(),
        );
        let mut console = Controller::new(dev, cfg, false);
        console.set_calibration_source(CalibrationSource::Dir(dir.to_owned()));
        console.set_auto_homing(true);
        let mut port = SerialUnitPort(slave);
        serialport::SerialPort::set_timeout(&mut port.0, std::time::Duration::ZERO).unwrap();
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
            let _ = self.port.receive(&mut SimUnit::calibrated(SimConfig::default(), 0));
        } else {
            self.port.receive(&mut self.unit).unwrap();
            self.unit.advance(1000);
            self.port.send(&mut self.unit).unwrap();
        }
        self.console.tick(self.t_us);
    }

    /// The unit runs on for `ms` while the console does not tick (a
    /// console stalled: its unit's watchdog expires after 100 ms).
    pub fn console_stalled(&mut self, ms: u64) {
        for _ in 0..ms {
            self.t_us += 1000;
            self.port.receive(&mut self.unit).unwrap();
            self.unit.advance(1000);
            self.port.send(&mut self.unit).unwrap();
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

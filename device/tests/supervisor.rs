//! The console-side supervisor and link against the in-process simulated
//! unit, on a simulated clock: each link and unit fault ends in its safe
//! state with its reason; both watchdogs stop the drives within 100 ms.

use dissector_core::{Joints, Robot};
use dissector_device::crosscheck::SensorCheck;
use dissector_device::link::{FaultyTransport, Link, LinkError, LinkFaults, LinkState, LinkTiming, SimTransport, Transport};
use dissector_device::protocol::UnitState;
use dissector_device::sim::{PowerOn, SimConfig, SimUnit, UnitFault};
use dissector_device::supervisor::{Device, DeviceSnapshot, Fault, SupervisorConfig};

const TICK_US: u64 = 1000;

struct Rig {
    dev: Device<FaultyTransport<SimTransport>>,
    now_us: u64,
}

impl Rig {
    fn new(faults: LinkFaults, sim: SimConfig, sup: SupervisorConfig) -> Self {
        let unit = SimUnit::calibrated(sim, 1);
        let t = FaultyTransport::new(SimTransport::new(unit), faults, 99);
        let link = Link::new(t, LinkTiming::default());
        Self {
            dev: Device::new(link, Robot::default(), sup),
            now_us: 0,
        }
    }
    fn plain() -> Self {
        Self::new(LinkFaults::default(), SimConfig::default(), SupervisorConfig::default())
    }
    fn run(&mut self, ms: u64, target: Option<&Joints>) -> DeviceSnapshot {
        let mut s = self.dev.snapshot();
        for _ in 0..ms {
            self.now_us += TICK_US;
            s = self.dev.tick(self.now_us, target);
        }
        s
    }
    fn faulty(&mut self) -> &mut FaultyTransport<SimTransport> {
        self.dev.link_mut().transport_mut()
    }
    fn unit(&mut self) -> &mut SimUnit {
        &mut self.faulty().inner_mut().unit
    }
    /// Connected and enabled.
    fn ready(&mut self) {
        let s = self.run(20, None);
        assert_eq!(s.link, LinkState::Connected, "{s:?}");
        assert!(s.measured.is_some());
        assert!(self.dev.enable(), "{:?}", self.dev.snapshot().faults);
        self.run(5, None);
    }
}

fn target() -> Joints {
    Joints {
        q_p_mm: 4.0,
        d_p_mm: 1.5,
        phi_p_rad: 0.5,
        q_d_mm: 3.0,
        d_d_mm: 1.2,
        phi_d_rad: -0.8,
    }
}

/// The encoder cross-check as homing arms it (ranges off), with half a
/// degree of backlash at every gear.
fn encoder_check() -> SensorCheck {
    SensorCheck {
        backlash_deg: [0.5; 6],
        ..SensorCheck::encoders(&dissector_core::calibration::CalibrationFile::identity(
            &Robot::default(),
            "SIM-0001",
            "1.0.0",
            2,
        ))
    }
}

fn close(a: &Joints, b: &Joints, tol: f64) -> bool {
    (a.to_vector() - b.to_vector()).amax() < tol
}

#[test]
fn connects_enables_and_follows_within_the_rate_limits() {
    let mut r = Rig::plain();
    r.ready();
    let t = target();
    let mut prev = r.dev.snapshot().commanded.unwrap();
    let cfg = SupervisorConfig::default();
    for _ in 0..3000 {
        let s = r.run(1, Some(&t));
        let c = s.commanded.unwrap();
        let step = c.to_vector() - prev.to_vector();
        for i in 0..6 {
            assert!(step[i].abs() <= cfg.max_velocity[i] * 1e-3 + 1e-9, "joint {i} stepped {}", step[i]);
        }
        prev = c;
    }
    let s = r.dev.snapshot();
    assert!(s.faults.is_empty(), "{:?}", s.faults);
    assert!(close(&s.commanded.unwrap(), &t, 1e-9), "{:?}", s.commanded);
    assert!(close(&s.measured.unwrap(), &t, 2e-3), "measured {:?}", s.measured);
    assert_eq!(s.unit.unwrap().serial, "SIM-0001");
}

#[test]
fn out_of_range_and_nested_targets_are_clamped() {
    let mut r = Rig::plain();
    r.ready();
    let wild = Joints {
        q_p_mm: 50.0,
        d_p_mm: 1.0,
        phi_p_rad: 0.0,
        q_d_mm: -2.0,
        d_d_mm: 2.0,
        phi_d_rad: 1.0,
    };
    let s = r.run(4000, Some(&wild));
    let c = s.commanded.unwrap();
    assert_eq!(c.q_p_mm, 10.0);
    assert_eq!(c.phi_d_rad, 0.0, "nested: phi_d forced to 0");
    assert_eq!(Robot::default().in_force(&c), c);
    assert!(s.limited[0]);
}

#[test]
fn link_watchdog_and_unit_watchdog_stop_within_100_ms() {
    let mut r = Rig::plain();
    r.ready();
    r.run(200, Some(&target()));
    let cut = r.now_us;
    r.faulty().faults.cut_at_us = Some(cut);
    // console side: link lost no later than 100 ms (+ one tick) after the cut
    let mut lost_at = None;
    for _ in 0..150 {
        let s = r.run(1, Some(&target()));
        if lost_at.is_none() && s.faults.contains(&Fault::LinkLost) {
            lost_at = Some(r.now_us);
            assert!(!s.enabled);
        }
    }
    let lost_at = lost_at.expect("link lost detected");
    assert!(lost_at - cut <= 100_000 + TICK_US, "detected after {} us", lost_at - cut);
    // unit side: its own watchdog has turned the drives off
    assert_eq!(r.unit().state(), UnitState::Faulted);
    let v: f64 = (0..6).map(|m| r.unit().motor_velocity_cps(m).abs()).sum();
    assert!(v < 1.0, "motors still moving: {v}");
    let text = Fault::LinkLost.to_string();
    assert!(text.contains("lost"), "{text}");
}

#[test]
fn reconnects_without_restarting_and_needs_a_reset() {
    let mut r = Rig::plain();
    r.ready();
    r.faulty().faults.cut_at_us = Some(r.now_us);
    r.run(300, None);
    assert_eq!(r.dev.snapshot().link, LinkState::Lost);
    r.faulty().faults.cut_at_us = None;
    let s = r.run(100, None);
    assert_eq!(s.link, LinkState::Connected);
    assert!(!s.faults.contains(&Fault::LinkLost), "connected again: {:?}", s.faults);
    // the unit's watchdog fired meanwhile: it says so, and enable waits for a reset
    assert!(s.faults.iter().any(|f| matches!(f, Fault::Unit { .. })), "{:?}", s.faults);
    assert!(s.faults.iter().any(|f| f.to_string().contains("watchdog")), "{:?}", s.faults);
    assert!(!r.dev.enable());
    r.dev.reset();
    r.run(20, None);
    assert!(r.dev.enable(), "{:?}", r.dev.snapshot().faults);
    let s = r.run(2000, Some(&target()));
    assert!(s.faults.is_empty());
    assert!(close(&s.measured.unwrap(), &target(), 5e-3));
}

#[test]
fn estop_is_latched_until_reset() {
    let mut r = Rig::plain();
    r.ready();
    r.run(100, Some(&target()));
    r.dev.estop();
    let s = r.run(10, Some(&target()));
    assert!(s.estop && !s.enabled);
    assert_eq!(r.unit().state(), UnitState::EStopped);
    assert!(!r.dev.enable());
    r.run(200, Some(&target()));
    assert_eq!(r.unit().state(), UnitState::EStopped, "still latched");
    r.dev.reset();
    r.run(10, None);
    assert_eq!(r.unit().state(), UnitState::Idle);
    assert!(r.dev.enable());
}

#[test]
fn corrupted_duplicated_and_delayed_frames_do_not_move_the_robot_wrongly() {
    let faults = LinkFaults {
        corrupt: 0.2,
        duplicate: 0.2,
        delay: 0.2,
        delay_us: 3000,
        drop: 0.05,
        cut_at_us: None,
    };
    let mut r = Rig::new(faults, SimConfig::default(), SupervisorConfig::default());
    r.ready();
    let s = r.run(4000, Some(&target()));
    assert!(s.faults.is_empty(), "{:?}", s.faults);
    assert!(close(&s.measured.unwrap(), &target(), 5e-3), "{:?}", s.measured);
    assert!(
        r.unit().counters().rejected_frames > 100,
        "corrupted frames reached and were rejected"
    );
    assert!(r.dev.link().bad_frames > 100);
}

#[test]
fn a_link_that_drops_everything_ends_in_link_lost() {
    let mut r = Rig::plain();
    r.ready();
    r.faulty().faults.drop = 1.0;
    let s = r.run(200, Some(&target()));
    assert!(s.faults.contains(&Fault::LinkLost));
    assert!(!s.enabled);
}

#[test]
fn a_delay_longer_than_the_watchdog_ends_in_link_lost() {
    let mut r = Rig::plain();
    r.ready();
    r.faulty().faults.delay = 1.0;
    r.faulty().faults.delay_us = 150_000;
    let s = r.run(300, Some(&target()));
    assert!(s.faults.contains(&Fault::LinkLost), "{:?}", s.faults);
}

#[test]
fn unit_faults_stop_the_drives_and_say_why() {
    for (f, words) in [
        (UnitFault::Stall(2), "proximal lead motor stalled"),
        (UnitFault::EncoderLoss(0), "proximal spline magnetic encoder stopped answering"),
        (UnitFault::Slip(4), "distal thread encoders disagree"),
        (UnitFault::WeakMagnet(5), "distal lead encoder magnet is too weak"),
    ] {
        let mut r = Rig::plain();
        r.ready();
        r.unit().inject(f);
        let s = r.run(1500, Some(&target()));
        let text: Vec<String> = s.faults.iter().map(ToString::to_string).collect();
        assert!(text.iter().any(|t| t.contains(words)), "{f:?}: {text:?}");
        assert!(!s.enabled, "{f:?}");
        assert_eq!(r.unit().state(), UnitState::Faulted, "{f:?}");
    }
}

#[test]
fn a_joint_that_does_not_follow_is_a_tracking_fault() {
    // A sluggish unit (motors at a tenth of the speed the supervisor allows).
    let sim = SimConfig {
        max_velocity_cps: 16384.0 * 2.0,
        ..SimConfig::default()
    };
    let mut r = Rig::new(LinkFaults::default(), sim, SupervisorConfig::default());
    r.ready();
    let s = r.run(2000, Some(&target()));
    assert!(s.faults.iter().any(|f| matches!(f, Fault::Tracking { .. })), "{:?}", s.faults);
    assert!(s.faults.iter().any(|f| f.to_string().contains("off its command")));
    assert!(!s.enabled);
}

#[test]
fn entering_the_nested_region_never_jumps_a_joint() {
    let mut r = Rig::plain();
    r.ready();
    // bent distal, out of plane, then asked to nest
    let free = Joints {
        q_p_mm: 3.0,
        d_p_mm: 1.5,
        phi_p_rad: 0.2,
        q_d_mm: 1.0,
        d_d_mm: 2.0,
        phi_d_rad: 1.0,
    };
    r.run(3000, Some(&free));
    let nested = Robot::default().in_force(&Joints { q_d_mm: -3.0, ..free });
    let cfg = SupervisorConfig::default();
    let (tol_d_d, tol_phi_d) = dissector_device::supervisor::NESTED_ENTRY_TOL;
    let per_tick = cfg.max_velocity.map(|v| v * 1e-3 + 1e-9);
    let mut prev = r.dev.snapshot().commanded.unwrap();
    let mut entered_with = None;
    let mut waited_at_the_boundary = 0;
    for _ in 0..4000 {
        let s = r.run(1, Some(&nested));
        let c = s.commanded.unwrap();
        let step = c.to_vector() - prev.to_vector();
        let entering = c.q_d_mm < 0.0 && prev.q_d_mm >= 0.0;
        for i in 0..6 {
            // every joint within its velocity limit at every tick; on the
            // tick it nests, bend and plane take the forced values, which
            // they had come within the entry tolerance of
            let allowed = per_tick[i]
                + match i {
                    4 if entering => tol_d_d,
                    5 if entering => tol_phi_d,
                    _ => 0.0,
                };
            assert!(step[i].abs() <= allowed, "joint {i} stepped {} (allowed {allowed})", step[i]);
        }
        if entering {
            entered_with = Some(prev);
        }
        if entered_with.is_none() && c.q_d_mm == 0.0 && prev.q_d_mm == 0.0 {
            waited_at_the_boundary += 1;
        }
        assert_eq!(Robot::default().in_force(&c), c, "the nested rule holds at every tick");
        prev = c;
    }
    let before = entered_with.expect("it nests in the end");
    // it waited at the boundary (q_d held at 0) until bend and plane matched
    // the nesting's: phi_d from 1 rad to 0 at 3 rad/s takes over 300 ticks
    assert!(waited_at_the_boundary > 300, "waited {waited_at_the_boundary} ticks");
    assert_eq!(before.q_d_mm, 0.0, "{before:?}");
    assert!(
        (before.d_d_mm - nested.d_d_mm).abs() <= tol_d_d + per_tick[4] && before.phi_d_rad.abs() <= tol_phi_d + per_tick[5],
        "{before:?} against {nested:?}"
    );
    let s = r.dev.snapshot();
    assert!(s.faults.is_empty(), "{:?}", s.faults);
    assert!((s.commanded.unwrap().q_d_mm + 3.0).abs() < 1e-9);
}

/// A line slower than the console's commands (a serial adapter at a low
/// baud rate, an emulator's UART): `bytes_per_s` towards the unit, a 16 KiB
/// buffer that drops a frame which finds it full; how old each command is
/// when the unit takes it.
struct SlowLine {
    inner: SimTransport,
    bytes_per_s: f64,
    queue: std::collections::VecDeque<(Vec<u8>, u64)>,
    queued_bytes: usize,
    line_free_us: f64,
    now_us: u64,
    /// The oldest a command was when the unit took it, after `from_us`.
    worst_age_us: u64,
    from_us: u64,
}

impl Transport for SlowLine {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        if self.queued_bytes + bytes.len() <= 16 * 1024 {
            self.queued_bytes += bytes.len();
            self.queue.push_back((bytes.to_vec(), self.now_us));
        }
        Ok(())
    }
    fn recv(&mut self, now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        self.now_us = now_us;
        while let Some((f, sent)) = self.queue.front() {
            let done = self.line_free_us.max(*sent as f64) + f.len() as f64 / self.bytes_per_s * 1e6;
            if done > now_us as f64 {
                break;
            }
            if now_us >= self.from_us {
                self.worst_age_us = self.worst_age_us.max(now_us - sent);
            }
            self.line_free_us = done;
            let (f, _) = self.queue.pop_front().expect("checked");
            self.queued_bytes -= f.len();
            self.inner.send(&f)?;
        }
        self.inner.recv(now_us, buf)
    }
    fn describe(&self) -> String {
        "a slow line".into()
    }
}

/// On a line that takes 5 KB/s (about 100 target frames a second) under a
/// console ticking at 1 kHz, the link paces its targets: the unit takes
/// commands at most a few tens of milliseconds old and follows a moving
/// target without a fault. Unpaced, the line's buffer fills with stale
/// targets until the tube lags so far behind that the tracking check stops
/// the drives.
#[test]
fn a_slow_line_carries_fresh_targets_not_a_queue_of_stale_ones() {
    for paced in [true, false] {
        let line = SlowLine {
            inner: SimTransport::new(SimUnit::calibrated(SimConfig::default(), 1)),
            bytes_per_s: 5000.0,
            queue: std::collections::VecDeque::new(),
            queued_bytes: 0,
            line_free_us: 0.0,
            now_us: 0,
            worst_age_us: 0,
            from_us: 0,
        };
        let timing = LinkTiming {
            command_lag_us: if paced { LinkTiming::default().command_lag_us } else { u64::MAX },
            max_in_flight: if paced { LinkTiming::default().max_in_flight } else { usize::MAX },
            ..LinkTiming::default()
        };
        let mut dev = Device::new(Link::new(line, timing), Robot::default(), SupervisorConfig::default());
        let mut now_us = 0;
        let mut s = dev.snapshot();
        for _ in 0..200 {
            now_us += TICK_US;
            s = dev.tick(now_us, None);
        }
        assert_eq!(s.link, LinkState::Connected, "{s:?}");
        assert!(dev.enable());
        let mut worst_lag_mm = 0.0f64;
        for k in 0..8000u64 {
            now_us += TICK_US;
            // a slow sweep of the proximal translation: ±3 mm, 3 mm/s at most
            let t = Joints {
                q_p_mm: 4.0 + 3.0 * (k as f64 * 1e-3).sin(),
                ..Joints::default()
            };
            s = dev.tick(now_us, Some(&t));
            if !paced && !s.faults.is_empty() {
                eprintln!("unpaced: {:?} after {k} ms", s.faults);
                break;
            }
            assert!(s.faults.is_empty(), "paced: {:?}", s.faults);
            if let (Some(c), Some(m)) = (s.commanded, s.measured)
                && k > 2000
            {
                worst_lag_mm = worst_lag_mm.max((c.q_p_mm - m.q_p_mm).abs());
            }
        }
        let line = dev.link().transport();
        let age_ms = line.worst_age_us as f64 / 1000.0;
        eprintln!(
            "paced {paced}: commands up to {age_ms:.0} ms old at the unit, {} held, lag up to {worst_lag_mm:.2} mm",
            dev.link().held_commands
        );
        if paced {
            assert!(age_ms < 80.0, "paced: commands {age_ms} ms old");
            assert!(dev.link().held_commands > 1000, "paced: targets were held");
        } else {
            // the queue builds until the tracking check stops the drives
            assert!(age_ms > 200.0, "unpaced: the queue builds up ({age_ms} ms)");
        }
    }
}

/// A unit that speaks another protocol version: answers every Hello with
/// version 3 (this console speaks 2), and records what it is sent.
struct OtherVersion {
    decoder: dissector_device::protocol::StreamDecoder,
    replies: Vec<u8>,
    sent: Vec<dissector_device::protocol::Command>,
}

impl Transport for OtherVersion {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        use dissector_device::protocol::{Command, Report, encode_report};
        for f in self.decoder.commands(bytes).into_iter().flatten() {
            if let Command::Hello { nonce } = f.message {
                let reply = Report::HelloReply {
                    protocol_version: dissector_device::protocol::PROTOCOL_VERSION + 1,
                    serial: "SIM-9999".try_into().unwrap(),
                    firmware: [9, 0, 0],
                    boot_id: 77,
                    nonce,
                    simulated: true,
                };
                self.replies.extend(encode_report(1, 0x5e55, &reply));
            }
            self.sent.push(f.message);
        }
        Ok(())
    }
    fn recv(&mut self, _now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        buf.append(&mut self.replies);
        Ok(())
    }
    fn describe(&self) -> String {
        "a unit of protocol version 3".into()
    }
}

/// The `Incompatible` fault: a unit of another protocol version is named
/// with both versions, nothing but Hello is ever sent to it, and the drives
/// cannot be enabled.
#[test]
fn a_unit_of_another_protocol_version_is_refused_and_sent_nothing_but_hello() {
    let t = OtherVersion {
        decoder: dissector_device::protocol::StreamDecoder::new(),
        replies: Vec::new(),
        sent: Vec::new(),
    };
    let mut dev = Device::new(Link::new(t, LinkTiming::default()), Robot::default(), SupervisorConfig::default());
    let mut now_us = 0;
    let mut s = dev.snapshot();
    for _ in 0..300 {
        now_us += TICK_US;
        s = dev.tick(now_us, Some(&target()));
    }
    let theirs = dissector_device::protocol::PROTOCOL_VERSION + 1;
    assert_eq!(s.link, LinkState::Incompatible { version: theirs }, "{s:?}");
    assert!(s.faults.contains(&Fault::Incompatible { version: theirs }), "{:?}", s.faults);
    let said = Fault::Incompatible { version: theirs }.to_string();
    assert!(
        said.contains(&format!("version {theirs}")) && said.contains(&format!("speaks {}", theirs - 1)),
        "{said}"
    );
    assert!(!dev.enable(), "no drives on a unit of another protocol");
    for _ in 0..100 {
        now_us += TICK_US;
        s = dev.tick(now_us, Some(&target()));
    }
    assert!(!s.enabled && s.measured.is_none(), "{s:?}");
    let sent = &dev.link().transport().sent;
    assert!(sent.len() >= 5, "Hello sent again and again: {}", sent.len());
    assert!(
        sent.iter().all(|c| matches!(c, dissector_device::protocol::Command::Hello { .. })),
        "only Hello: {sent:?}"
    );
}

/// Disable turns the drives off and a target no longer moves the unit;
/// Enable is refused in each state that forbids it, each on its own:
/// nothing measured yet, e-stopped (one e-stop fault however often
/// pressed), the link not connected (its fault cleared by a reset while it
/// is still lost).
#[test]
fn disable_stops_the_drives_and_enable_is_refused_in_each_state_that_forbids_it() {
    let mut r = Rig::plain();
    assert!(!r.dev.enable(), "before any telemetry");
    r.ready();
    r.run(300, Some(&target()));
    r.dev.disable();
    let s = r.run(50, Some(&target()));
    assert!(!s.enabled, "{s:?}");
    assert_eq!(r.unit().state(), UnitState::Idle);
    let before = s.measured.unwrap();
    let further = Joints {
        q_p_mm: target().q_p_mm + 5.0,
        ..target()
    };
    let s = r.run(300, Some(&further));
    assert!(
        close(&s.measured.unwrap(), &before, 1e-3),
        "a disabled unit moved: {:?}",
        s.measured
    );
    r.dev.estop();
    r.dev.estop();
    let s = r.run(10, None);
    assert_eq!(s.faults.iter().filter(|f| **f == Fault::EStop).count(), 1, "{:?}", s.faults);
    // the unit's telemetry says e-stopped too: that is the operator's
    // e-stop, not a unit fault of its own
    assert!(!s.faults.iter().any(|f| matches!(f, Fault::Unit { .. })), "{:?}", s.faults);
    assert!(!r.dev.enable());
    r.dev.reset();
    r.run(20, None);
    assert!(r.dev.enable(), "{:?}", r.dev.snapshot().faults);
    r.run(10, None);
    r.faulty().faults.cut_at_us = Some(r.now_us);
    let s = r.run(300, None);
    assert_eq!(s.link, LinkState::Lost);
    assert!(s.measured.is_some(), "the last measurement is kept");
    r.dev.reset();
    assert!(r.dev.snapshot().faults.is_empty());
    assert!(!r.dev.enable(), "not while the link is lost");
}

/// A unit switched off and on is a new power-up (a new boot identifier):
/// the faults its last power-up reported go with it, and the drives can be
/// enabled again; a reconnection to the same power-up keeps them
/// (`reconnects_without_restarting_and_needs_a_reset`).
#[test]
fn a_new_power_up_clears_the_last_power_up_s_unit_faults() {
    let mut r = Rig::plain();
    r.ready();
    // a stall the unit reports: a unit fault in the console's list
    r.unit().inject(UnitFault::Stall(2));
    let s = r.run(1500, Some(&target()));
    assert!(s.faults.iter().any(|f| matches!(f, Fault::Unit { .. })), "{:?}", s.faults);
    assert!(!r.dev.enable());
    // switched off and on where it stood: a new power-up, no fault latched
    r.unit().power_cycle(PowerOn::AsLeft, 5);
    let s = r.run(500, None);
    assert_eq!(s.link, LinkState::Connected);
    assert!(
        !s.faults.iter().any(|f| matches!(f, Fault::Unit { .. } | Fault::LinkLost)),
        "{:?}",
        s.faults
    );
    assert!(r.dev.enable(), "{:?}", r.dev.snapshot().faults);
}

/// After an e-stop and its reset the unit's next fault is reported as any
/// other: the reset's grace (telemetry sent before the unit took it still
/// shows the old fault) ends once the unit has taken the reset.
#[test]
fn after_a_reset_the_next_unit_fault_is_reported() {
    let mut r = Rig::plain();
    r.ready();
    r.dev.estop();
    r.run(20, None);
    r.dev.reset();
    r.run(20, None);
    assert!(r.dev.snapshot().faults.is_empty(), "{:?}", r.dev.snapshot().faults);
    assert!(r.dev.enable());
    r.run(20, Some(&target()));
    r.unit().inject(UnitFault::Stall(2));
    let s = r.run(1500, Some(&target()));
    assert!(s.faults.iter().any(|f| matches!(f, Fault::Unit { .. })), "{:?}", s.faults);
    assert!(!s.enabled);
}

/// On a line that loses a third of the frames each way, Enable and Disable
/// still take effect: the supervisor sends either again while the unit's
/// telemetry, having taken a later command, shows the old state.
#[test]
fn enable_and_disable_take_effect_on_a_lossy_line() {
    let faults = LinkFaults {
        drop: 0.33,
        ..LinkFaults::default()
    };
    let mut r = Rig::new(faults, SimConfig::default(), SupervisorConfig::default());
    // the handshake too is retried until it gets through
    let s = r.run(3000, None);
    assert_eq!(s.link, LinkState::Connected);
    for k in 0..10 {
        assert!(r.dev.enable(), "cycle {k}: {:?}", r.dev.snapshot().faults);
        r.run(300, None);
        assert_eq!(r.unit().state(), UnitState::Enabled, "cycle {k}: enable lost");
        r.dev.disable();
        r.run(300, None);
        assert_eq!(r.unit().state(), UnitState::Idle, "cycle {k}: disable lost");
    }
}

/// A new robot description (a calibration applied) turns the drives off:
/// commands from the old transmission must not go on through the new one.
#[test]
fn a_new_robot_description_turns_the_drives_off() {
    let mut r = Rig::plain();
    r.ready();
    r.run(100, Some(&target()));
    r.dev.set_robot(Robot::default());
    let s = r.run(30, Some(&target()));
    assert!(!s.enabled);
    assert_eq!(r.unit().state(), UnitState::Idle);
}

/// The sensor cross-check names a magnet slipping silently (the unit does
/// not notice) once armed, and not while disarmed.
#[test]
fn an_armed_sensor_check_names_a_silent_slip_and_a_disarmed_one_does_not() {
    for armed in [false, true] {
        let mut r = Rig::plain();
        r.ready();
        if armed {
            r.dev.set_sensor_check(Some(encoder_check()));
        }
        assert_eq!(r.dev.sensor_check().is_some(), armed);
        r.unit().inject(UnitFault::SilentSlip(1));
        let s = r.run(3000, Some(&target()));
        assert_eq!(
            s.faults.iter().any(|f| matches!(f, Fault::Sensors(_))),
            armed,
            "armed {armed}: {:?}",
            s.faults
        );
    }
}

/// Counts the motor-target and heartbeat frames the console puts on the
/// line; `cut` makes it a line that carries nothing either way.
struct Tap {
    inner: SimTransport,
    decoder: dissector_device::protocol::StreamDecoder,
    targets_sent: usize,
    heartbeats_sent: usize,
    cut: bool,
}

impl Tap {
    fn new() -> Self {
        Self {
            inner: SimTransport::new(SimUnit::calibrated(SimConfig::default(), 1)),
            decoder: dissector_device::protocol::StreamDecoder::new(),
            targets_sent: 0,
            heartbeats_sent: 0,
            cut: false,
        }
    }
}

impl Transport for Tap {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        for f in self.decoder.commands(bytes).into_iter().flatten() {
            match f.message {
                dissector_device::protocol::Command::MotorTargets(_) => self.targets_sent += 1,
                dissector_device::protocol::Command::Heartbeat => self.heartbeats_sent += 1,
                _ => {}
            }
        }
        if self.cut {
            return Ok(());
        }
        self.inner.send(bytes)
    }
    fn recv(&mut self, now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        if self.cut {
            let mut lost = Vec::new();
            return self.inner.recv(now_us, &mut lost);
        }
        self.inner.recv(now_us, buf)
    }
    fn describe(&self) -> String {
        "a tapped line".into()
    }
}

/// A device on a tapped line to the in-process unit.
fn tapped() -> Device<Tap> {
    Device::new(
        Link::new(Tap::new(), LinkTiming::default()),
        Robot::default(),
        SupervisorConfig::default(),
    )
}

/// The raw path (the calibration wizard's and homing's, no joints known)
/// puts motor targets on the line only while the drives are wanted on,
/// with no fault and no e-stop, on a live link; otherwise heartbeats alone
/// keep the session. (The unit would refuse such targets too: this is the
/// console's own half of the rule.)
#[test]
fn raw_targets_go_out_only_while_the_drives_may_move() {
    let mut dev = tapped();
    let mut now_us = 0;
    let here = [dissector_device::protocol::MotorTarget {
        position_counts: 0,
        max_velocity_cps: 16_384,
    }; 6];
    let mut sent_in = |dev: &mut Device<Tap>, ms: u64| {
        let before = dev.link().transport().targets_sent;
        for _ in 0..ms {
            now_us += TICK_US;
            dev.tick_raw(now_us, Some(&here));
        }
        dev.link().transport().targets_sent - before
    };
    assert_eq!(sent_in(&mut dev, 50), 0, "connected, drives off");
    assert!(dev.enable());
    assert!(sent_in(&mut dev, 50) > 10, "enabled: targets go out");
    dev.estop();
    sent_in(&mut dev, 2);
    assert_eq!(sent_in(&mut dev, 50), 0, "e-stopped");
    dev.reset();
    sent_in(&mut dev, 20);
    assert!(dev.enable());
    assert!(sent_in(&mut dev, 50) > 10);
    dev.disable();
    sent_in(&mut dev, 2);
    assert_eq!(sent_in(&mut dev, 50), 0, "disabled");
}

/// A calibration that changes a gear's direction (what the wizard measures)
/// re-anchors an armed sensor check: the encoders' difference through the
/// new gear is another one, and the old anchor would read as a slip.
#[test]
fn a_new_gear_direction_re_anchors_the_sensor_check() {
    let mut unit = SimUnit::calibrated(SimConfig::default(), 1);
    unit.inject(UnitFault::ReversedEncoder(0));
    let t = FaultyTransport::new(SimTransport::new(unit), LinkFaults::default(), 99);
    let mut r = Rig {
        dev: Device::new(Link::new(t, LinkTiming::default()), Robot::default(), SupervisorConfig::default()),
        now_us: 0,
    };
    r.run(20, None);
    r.dev.set_sensor_check(Some(encoder_check()));
    r.run(20, None);
    // the calibration's finding: the proximal spline turns against its motor
    let mut measured = Robot::default();
    measured.drives_mut()[0].sign = -measured.drives()[0].sign;
    r.dev.set_robot(measured);
    r.run(20, None);
    assert!(r.dev.enable(), "{:?}", r.dev.snapshot().faults);
    let turned = Joints {
        phi_p_rad: 0.5,
        ..Joints::default()
    };
    let s = r.run(1500, Some(&turned));
    assert!(!s.faults.iter().any(|f| matches!(f, Fault::Sensors(_))), "{:?}", s.faults);
    assert!((s.measured.unwrap().phi_p_rad - 0.5).abs() < 0.01, "{:?}", s.measured);
}

/// With nothing to move, the console keeps the session with a heartbeat
/// every 20 ms (the unit's watchdog waits 100 ms), no more often, on both
/// paths (joints and raw), and sends none on a link that is not connected.
#[test]
fn heartbeats_keep_the_session_at_their_period_and_none_go_to_a_lost_link() {
    let mut dev = tapped();
    let mut now_us = 0;
    for _ in 0..100 {
        now_us += TICK_US;
        dev.tick(now_us, None);
    }
    assert_eq!(dev.snapshot().link, LinkState::Connected);
    // heartbeats sent in `ms` of ticks, on the joints' path or the raw one
    let mut heartbeats_in = |dev: &mut Device<Tap>, ms: u64, raw: bool| {
        let before = dev.link().transport().heartbeats_sent;
        for _ in 0..ms {
            now_us += TICK_US;
            if raw {
                dev.tick_raw(now_us, None);
            } else {
                dev.tick(now_us, None);
            }
        }
        dev.link().transport().heartbeats_sent - before
    };
    for raw in [false, true] {
        let n = heartbeats_in(&mut dev, 1000, raw);
        assert!((45..=51).contains(&n), "raw {raw}: {n} heartbeats in a second");
    }
    // the line goes dead: once the link is lost, no heartbeat is sent
    dev.link_mut().transport_mut().cut = true;
    heartbeats_in(&mut dev, 200, false);
    assert_eq!(dev.snapshot().link, LinkState::Lost);
    for raw in [false, true] {
        assert_eq!(heartbeats_in(&mut dev, 300, raw), 0, "raw {raw}: heartbeats to a lost link");
    }
}

/// A line on which someone else answers first: before every answer of the
/// real unit, a HelloReply of another unit ("EVIL-1"), for another
/// connection's nonce, with a session of its own.
struct Forger {
    inner: SimTransport,
}

impl Transport for Forger {
    fn send(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.inner.send(bytes)
    }
    fn recv(&mut self, now_us: u64, buf: &mut Vec<u8>) -> Result<(), LinkError> {
        let mut serial = dissector_device::protocol::Serial::new();
        let _ = serial.push_str("EVIL-1");
        let forged = dissector_device::protocol::Report::HelloReply {
            protocol_version: dissector_device::protocol::PROTOCOL_VERSION,
            serial,
            firmware: [1, 0, 0],
            boot_id: 0xbad,
            nonce: 0x1234_5678,
            simulated: false,
        };
        buf.extend_from_slice(&dissector_device::protocol::encode_report(1, 7, &forged));
        self.inner.recv(now_us, buf)
    }
    fn describe(&self) -> String {
        "a line with a forger on it".into()
    }
}

/// Only the answer to this connection's Hello opens its session: a reply
/// for another nonce (a replayed or forged one) is counted as foreign and
/// the console connects to the unit it asked.
#[test]
fn a_hello_reply_for_another_nonce_opens_no_session() {
    let forger = Forger {
        inner: SimTransport::new(SimUnit::calibrated(SimConfig::default(), 1)),
    };
    let mut dev = Device::new(
        Link::new(forger, LinkTiming::default()),
        Robot::default(),
        SupervisorConfig::default(),
    );
    let mut now_us = 0;
    for _ in 0..100 {
        now_us += TICK_US;
        dev.tick(now_us, None);
    }
    let s = dev.snapshot();
    assert_eq!(s.link, LinkState::Connected);
    let serial = &s.unit.as_ref().expect("connected to a unit").serial;
    assert_ne!(serial, "EVIL-1");
    assert!(dev.link().foreign_frames >= 50, "{} foreign frames", dev.link().foreign_frames);
    assert!(dev.enable());
}

/// The console's watchdog sees a silent link within its 100 ms at any tick
/// period, not only one that divides it (a console at 250 or 333 Hz, a
/// tick late).
#[test]
fn the_link_watchdog_fires_at_any_tick_period() {
    for period_us in [1000u64, 3000, 4000, 7000] {
        let mut r = Rig::plain();
        r.ready();
        let cut = r.now_us;
        r.faulty().faults.cut_at_us = Some(cut);
        let mut lost_at = None;
        for _ in 0..(300_000 / period_us) {
            r.now_us += period_us;
            let s = r.dev.tick(r.now_us, None);
            if s.faults.contains(&Fault::LinkLost) {
                lost_at = Some(r.now_us);
                break;
            }
        }
        let lost_at = lost_at.unwrap_or_else(|| panic!("{period_us} us ticks: never lost"));
        assert!(
            lost_at - cut <= 100_000 + 2 * period_us,
            "{period_us} us ticks: lost {} us after the cut",
            lost_at - cut
        );
    }
}

/// Each joint's command starts, changes speed and stops within its
/// acceleration limit (the per-tick speed changes by at most
/// `max_acceleration · dt`) and settles on the goal, never back past its
/// start, and past the goal by no more than one least step.
#[test]
fn the_command_speeds_up_and_stops_within_the_acceleration_limit() {
    let mut r = Rig::plain();
    r.ready();
    let cfg = SupervisorConfig::default();
    let dt = TICK_US as f64 * 1e-6;
    let goal = target();
    let start = r.dev.snapshot().commanded.unwrap_or_else(|| r.dev.snapshot().measured.unwrap());
    let mut prev = start.to_vector();
    let mut prev_v = nalgebra::Vector6::<f64>::zeros();
    let mut peak_dv: [f64; 6] = [0.0; 6];
    for _ in 0..3000 {
        let c = r.run(1, Some(&goal)).commanded.unwrap().to_vector();
        let v = (c - prev) / dt;
        for i in 0..6 {
            let dv = (v[i] - prev_v[i]).abs();
            peak_dv[i] = peak_dv[i].max(dv);
            assert!(
                dv <= cfg.max_acceleration[i] * dt + 1e-6,
                "joint {i}: speed changed by {dv} in a tick"
            );
            // never back past the start; past the goal by at most one tick
            // at the least speed the limiter allows (`amax · dt` for a
            // tick: 3.6 µrad seen on phi_p; with the continuous stopping
            // speed sqrt(2 a d) it was 680 µrad)
            let (from, to) = (start.to_vector()[i], goal.to_vector()[i]);
            let past_goal = (c[i] - to) * (to - from).signum();
            assert!(
                (c[i] - from) * (to - from) >= -1e-9 && past_goal <= cfg.max_acceleration[i] * dt * dt + 1e-9,
                "joint {i} left the way from {from} to {to}: {}",
                c[i]
            );
        }
        prev = c;
        prev_v = v;
    }
    assert!(close(&Joints::from_vector(&prev), &goal, 1e-9));
    // the limit was reached, not merely respected
    for (i, (peak, amax)) in peak_dv.iter().zip(cfg.max_acceleration).enumerate() {
        assert!(*peak > 0.5 * amax * dt, "joint {i}: peak {peak}");
    }
}

/// On a line with latency, telemetry already on its way when the operator
/// resets an e-stop still shows the e-stop: that is not a new fault, and
/// the drives can be enabled once the unit has taken the reset.
#[test]
fn a_reset_is_not_undone_by_telemetry_sent_before_the_unit_took_it() {
    let faults = LinkFaults {
        delay: 1.0,
        delay_us: 8000,
        ..LinkFaults::default()
    };
    let mut r = Rig::new(faults, SimConfig::default(), SupervisorConfig::default());
    let s = r.run(200, None);
    assert_eq!(s.link, LinkState::Connected);
    assert!(r.dev.enable());
    r.run(50, None);
    r.dev.estop();
    r.run(50, None);
    r.dev.reset();
    let s = r.run(100, None);
    assert!(s.faults.is_empty(), "{:?}", s.faults);
    assert!(r.dev.enable(), "{:?}", r.dev.snapshot().faults);
}

/// A Home move (homing's sweep) is sent only with the drives on, nothing
/// faulted, and for one of the two lead axes.
#[test]
fn a_home_move_is_refused_with_the_drives_off_or_for_an_axis_that_is_not_a_lead() {
    let mut r = Rig::plain();
    r.run(20, None);
    let target = dissector_device::protocol::MotorTarget {
        position_counts: 0,
        max_velocity_cps: 16_384,
    };
    assert!(!r.dev.home(0, target), "drives off");
    r.ready();
    assert!(!r.dev.home(2, target), "there are two lead axes, 0 and 1");
    assert!(r.dev.home(0, target) && r.dev.home(1, target));
    r.dev.estop();
    assert!(!r.dev.home(0, target), "e-stopped");
}

/// What the console's loop reads of the device between ticks: the measured
/// joints, and the joints in force (the last command, or else the
/// measurement), the same as the tick's snapshot.
#[test]
fn the_joints_read_between_ticks_are_the_snapshot_s() {
    let mut r = Rig::plain();
    assert_eq!((r.dev.measured(), r.dev.joints()), (None, None), "nothing read yet");
    let s = r.run(20, None);
    let measured = s.measured.expect("telemetry");
    assert_eq!(r.dev.measured(), Some(measured));
    assert_eq!(r.dev.joints(), Some(measured), "nothing commanded yet");
    assert!(r.dev.enable());
    let s = r.run(200, Some(&target()));
    assert_eq!(r.dev.measured(), s.measured);
    assert_eq!(r.dev.joints(), s.commanded);
    assert_ne!(s.commanded, s.measured, "moving: the command leads");
    assert!(r.dev.is_enabled() && !r.dev.is_estopped());
    r.dev.estop();
    assert!(r.dev.is_estopped() && !r.dev.is_enabled());
}

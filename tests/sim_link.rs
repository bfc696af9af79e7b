//! The console's link and supervisor against `dissector-console sim`, a
//! separate process, through real transports: a pseudo-terminal (serial)
//! and UDP on loopback. Real time here; the timing-exact checks (100 ms
//! watchdogs) run on a simulated clock in device/tests/supervisor.rs.

use dissector_core::{Joints, Robot};
use dissector_device::link::{Link, LinkState, LinkTiming, SerialTransport, Transport, UdpTransport};
use dissector_device::supervisor::{Device, Fault, SupervisorConfig};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Sim(Child);
impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_sim(args: &[&str]) -> Sim {
    Sim(Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .arg("sim")
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the console binary starts"))
}

/// Ticks the device at about 1 kHz until `done` or `limit`.
fn run<T: Transport>(
    dev: &mut Device<T>,
    start: Instant,
    target: Option<&Joints>,
    limit: Duration,
    mut done: impl FnMut(&dissector_device::supervisor::DeviceSnapshot) -> bool,
) -> bool {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        let s = dev.tick(start.elapsed().as_micros() as u64, target);
        if done(&s) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    false
}

fn drive_and_lose<T: Transport>(mut dev: Device<T>, mut sim: Sim) {
    let start = Instant::now();
    assert!(
        run(&mut dev, start, None, Duration::from_secs(10), |s| s.link == LinkState::Connected
            && s.measured.is_some()),
        "no handshake: {:?}, {} bad frames",
        dev.snapshot(),
        dev.link().bad_frames
    );
    assert_eq!(dev.snapshot().unit.unwrap().serial, "SIM-0042");
    assert!(dev.enable(), "{:?}", dev.snapshot().faults);
    let target = Joints {
        q_p_mm: 2.0,
        d_p_mm: 1.0,
        phi_p_rad: 0.3,
        q_d_mm: 1.5,
        d_d_mm: 0.8,
        phi_d_rad: -0.4,
    };
    let reached = run(&mut dev, start, Some(&target), Duration::from_secs(20), |s| {
        assert!(s.faults.is_empty(), "{:?}", s.faults);
        s.measured.is_some_and(|m| (m.to_vector() - target.to_vector()).amax() < 5e-3)
    });
    assert!(reached, "measured {:?}", dev.snapshot().measured);
    // the unit goes away: the console says so and stops commanding
    let _ = sim.0.kill();
    let _ = sim.0.wait();
    let lost = run(&mut dev, start, Some(&target), Duration::from_secs(5), |s| {
        s.faults.contains(&Fault::LinkLost)
    });
    assert!(lost, "{:?}", dev.snapshot());
    assert!(!dev.snapshot().enabled);
    drop(sim);
}

#[test]
fn over_a_pseudo_terminal() {
    let (master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
    let path = serialport::SerialPort::name(&slave).expect("slave has a path");
    let sim = spawn_sim(&["--serial", &path, "--unit-serial", "SIM-0042"]);
    let transport = SerialTransport::from_port(master, path.clone()).unwrap();
    let dev = Device::new(
        Link::new(transport, LinkTiming::default()),
        Robot::default(),
        SupervisorConfig::default(),
    );
    drive_and_lose(dev, sim);
    drop(slave);
}

#[test]
fn over_udp_loopback() {
    // a free port for the unit: bind, read it back, release
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let unit_addr = format!("127.0.0.1:{port}");
    let sim = spawn_sim(&["--udp", &unit_addr, "--unit-serial", "SIM-0042"]);
    let transport = UdpTransport::open("127.0.0.1:0".parse().unwrap(), unit_addr.parse().unwrap()).unwrap();
    let dev = Device::new(
        Link::new(transport, LinkTiming::default()),
        Robot::default(),
        SupervisorConfig::default(),
    );
    drive_and_lose(dev, sim);
}

#[test]
fn sim_refuses_a_port_it_cannot_open() {
    let out = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .args(["sim", "--serial", "/dev/does-not-exist"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/dev/does-not-exist"));
    let out = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .args(["sim"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "one of --serial / --udp is required");
}

#[test]
fn a_bad_device_configuration_is_refused_before_any_window() {
    let dir = std::env::temp_dir().join(format!("devcfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("device.toml");
    std::fs::write(&file, "[device]\ntransport = \"serial\"\nbaud = 5\nserial = \"/dev/ttyACM0\"\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .arg("--config")
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("device.toml") && err.contains("device.baud") && err.contains('5'),
        "{err}"
    );
    // a serial port that is not there: a clear error, no window
    std::fs::write(&file, "[device]\ntransport = \"serial\"\nserial = \"/dev/no-such-port\"\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .arg("--config")
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/dev/no-such-port"));
}

/// How telemetry flows over `window`, ticking the device: the share of
/// the frames the console could have taken that it took, and how far the
/// unit's clock went against the wall's. The console keeps the newest
/// frame a tick, so it can take at most one a tick and at most one a
/// telemetry period (2 ms) of the unit's clock: the share does not depend
/// on how fast either side runs. A sim process off the processor sends
/// nothing meanwhile: its clock says so.
fn flow_in<T: Transport>(dev: &mut Device<T>, start: Instant, window: Duration) -> (f64, f64) {
    let mut seen = std::collections::BTreeSet::new();
    let mut ticks = 0u64;
    let t0 = Instant::now();
    while t0.elapsed() < window {
        let s = dev.tick(start.elapsed().as_micros() as u64, None);
        ticks += 1;
        if let Some(t) = s.telemetry {
            seen.insert(t.unit_time_us);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let unit_us = match (seen.first(), seen.last()) {
        (Some(a), Some(b)) => u64::from(b - a),
        _ => 0,
    };
    if seen.len() < 2 {
        // nothing new came: the snapshot's last frame, or none
        return (0.0, 0.0);
    }
    let could = ticks.min(unit_us / 2000 + 1).max(1);
    (seen.len() as f64 / could as f64, unit_us as f64 * 1e-6 / t0.elapsed().as_secs_f64())
}

/// [`flow_in`] over a window in which the sim process ran (its clock went
/// at least 80 % of the wall's): a window in which the host held it off
/// the processor says nothing of the link, and is measured again, said.
fn flow_while_the_unit_runs<T: Transport>(dev: &mut Device<T>, start: Instant, what: &str) -> f64 {
    for attempt in 1..=5 {
        let (share, unit_rate) = flow_in(dev, start, Duration::from_millis(300));
        // (no telemetry at all is the link's failure, not a stall)
        if unit_rate >= 0.8 || share == 0.0 {
            return share;
        }
        eprintln!(
            "{what}: the sim process ran {:.0} % of the window (a host stall): measured again ({attempt})",
            unit_rate * 100.0
        );
    }
    panic!("{what}: the sim process never ran a whole window");
}

#[test]
fn a_second_udp_sender_can_neither_take_nor_stop_a_session() {
    use dissector_device::protocol::{Command as Cmd, UnitState, encode_command};
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let unit_addr = format!("127.0.0.1:{port}");
    let _sim = spawn_sim(&["--udp", &unit_addr, "--unit-serial", "SIM-0042"]);
    let transport = UdpTransport::open("127.0.0.1:0".parse().unwrap(), unit_addr.parse().unwrap()).unwrap();
    let mut dev = Device::new(
        Link::with_nonce_seed(transport, LinkTiming::default(), 77),
        Robot::default(),
        SupervisorConfig::default(),
    );
    let start = Instant::now();
    assert!(run(&mut dev, start, None, Duration::from_secs(10), |s| s.link
        == LinkState::Connected
        && s.telemetry.is_some()));
    let before = flow_while_the_unit_runs(&mut dev, start, "before");
    assert!(before >= 0.5, "the console took {:.0} % of the telemetry it could", before * 100.0);
    // another sender: garbage, an unterminated frame, a valid Hello of its
    // own, and the console's own Hello replayed
    let rogue = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    rogue.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    for k in 0..50u8 {
        rogue.send_to(&[k, 1, 2, 3, 0], &unit_addr).unwrap();
    }
    let hello = encode_command(0, 0, &Cmd::Hello { nonce: 12345 });
    rogue.send_to(&hello[..hello.len() - 1], &unit_addr).unwrap();
    rogue.send_to(&hello, &unit_addr).unwrap();
    rogue
        .send_to(&encode_command(0, 0, &Cmd::Hello { nonce: dev.link().nonce() }), &unit_addr)
        .unwrap();
    let during = flow_while_the_unit_runs(&mut dev, start, "during");
    eprintln!(
        "telemetry taken of what the console could take: {:.0} % before the other sender, {:.0} % after",
        before * 100.0,
        during * 100.0
    );
    assert!(
        during >= 0.5,
        "telemetry kept flowing: the console took {:.0} % of what it could, then {:.0} %",
        before * 100.0,
        during * 100.0
    );
    let mut buf = [0u8; 2048];
    assert!(rogue.recv_from(&mut buf).is_err(), "the other sender is answered nothing");
    assert_eq!(dev.snapshot().link, LinkState::Connected);
    // the console goes, another comes (once the session has lapsed); an old
    // command of the first session, sent from where the first console was,
    // is refused
    let old_session = dev.link().session();
    assert!(dev.enable());
    assert!(run(&mut dev, start, None, Duration::from_secs(2), |s| s.unit_state
        == Some(UnitState::Enabled)));
    drop(dev);
    std::thread::sleep(Duration::from_millis(1200));
    let transport = UdpTransport::open("127.0.0.1:0".parse().unwrap(), unit_addr.parse().unwrap()).unwrap();
    let mut second = Device::new(
        Link::new(transport, LinkTiming::default()),
        Robot::default(),
        SupervisorConfig::default(),
    );
    assert!(run(&mut second, start, None, Duration::from_secs(10), |s| s.link
        == LinkState::Connected
        && s.telemetry.is_some()));
    assert_ne!(second.link().session(), old_session, "a new session");
    // the first console's silence tripped the unit's watchdog: cleared, drives off
    assert!(run(&mut second, start, None, Duration::from_secs(1), |s| s.unit_state.is_some()
        && s.unit_state != Some(UnitState::Enabled)));
    second.reset();
    assert!(
        run(&mut second, start, None, Duration::from_secs(1), |s| s.unit_state
            == Some(UnitState::Idle)),
        "{:?}",
        second.snapshot()
    );
    for seq in [5000u16, 6000, 7000] {
        rogue.send_to(&encode_command(seq, old_session, &Cmd::Enable), &unit_addr).unwrap();
    }
    assert!(
        !run(&mut second, start, None, Duration::from_millis(300), |s| s.unit_state
            == Some(UnitState::Enabled)),
        "the old session's Enable is refused"
    );
}

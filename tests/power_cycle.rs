//! A unit switched off, moved and switched on again, under a console that
//! stays up: the console notices (the link goes quiet, the unit comes back
//! with another boot identifier), stops, refuses motion, homes it again,
//! and afterwards its measured joints are the tube's true ones.
//!
//! Over a real pseudo-terminal with the unit in this process on a simulated
//! clock (the bytes go through the kernel; both sides step together), for
//! ten seeds (a hundred in `make soak`); and with the real `sim` process
//! killed and started again, each time from another seed, in real time:
//! two restarts (a hundred, on four consoles side by side, in `make soak`).

use crate::support::bench::{Bench, answer, calibration_of, homed_and_on, off, question};
use dissector_console::control::contract::{HomingState, Intent, Snapshot};
use dissector_console::control::controller::{ControlConfig, Controller};
use dissector_console::unit::calibrations::{CalibrationSource, path_for};
use dissector_core::{Joints, Robot};
use dissector_device::homing::{Action, HomingStatus};
use dissector_device::link::{Link, LinkState, LinkTiming, SerialTransport, Transport};
use dissector_device::sim::{PowerOn, SimConfig, SimUnit};
use dissector_device::supervisor::{Device, SupervisorConfig};
use std::path::Path;

#[test]
fn power_cycles_are_noticed_refused_and_homed_again() {
    let dir = std::env::temp_dir().join(format!("dissector-power-cycle-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (mut worst_mm, mut worst_deg) = (0.0f64, 0.0f64);
    let seeds = crate::support::soak_or(10, 100u64);
    for seed in 0..seeds {
        let cfg = SimConfig {
            serial: format!("SIM-{:04}", 200 + seed % 5),
            ..SimConfig::default()
        };
        let unit = SimUnit::powered_on(cfg, 3000 + seed, PowerOn::AtZero);
        let cal = calibration_of(&unit);
        std::fs::write(path_for(&dir, &unit.config().serial), cal.to_toml()).unwrap();
        let mut b = Bench::new(unit, &dir);
        // first power-up: homed, then teleoperation
        assert!(
            b.until(60_000, |s| s.homing.homed()),
            "seed {seed}: first homing: {:?}",
            b.snapshot().log
        );
        b.console.handle(b.t_us, Intent::Enable);
        assert!(b.until(2_000, homed_and_on), "seed {seed}: drives on");
        let first_boot = b.unit.boot_id();
        // switched off for half a second, moved, switched on again
        b.off = true;
        assert!(
            b.until(500, |s| !s.device.enabled),
            "seed {seed}: the drives stop when the unit goes quiet"
        );
        b.unit.power_cycle(PowerOn::Random, 7000 + seed);
        b.off = false;
        assert_ne!(b.unit.boot_id(), first_boot);
        // noticed: not homed, motion refused
        assert!(
            b.until(1_000, |s| !s.homing.homed() && !matches!(s.homing, HomingState::Unknown)),
            "seed {seed}: the new power-up is noticed: {:?}",
            b.snapshot().homing
        );
        b.console.handle(b.t_us, Intent::Enable);
        b.step();
        let s = b.snapshot();
        assert!(
            s.log.iter().any(|l| l.text.contains("restarted") || l.text.contains("not homed")),
            "seed {seed}: said: {:?}",
            s.log
        );
        assert!(s.device.measured.is_none(), "seed {seed}: no shape shown before homing");
        // homed again, then the drives on for teleoperation
        assert!(
            b.until(90_000, |s| s.homing.homed()),
            "seed {seed}: homed again: {:?}",
            b.snapshot().homing
        );
        b.console.handle(b.t_us, Intent::Enable);
        assert!(b.until(2_000, homed_and_on), "seed {seed}: drives on again");
        let (mm, deg) = off(&b.snapshot().device.measured.unwrap(), &b.unit.true_joints());
        assert!(mm < 0.01 && deg < 0.1, "seed {seed}: {mm} mm, {deg}°");
        worst_mm = worst_mm.max(mm);
        worst_deg = worst_deg.max(deg);
    }
    eprintln!("{seeds} power cycles homed: worst {worst_mm:.5} mm, {worst_deg:.4}° from the truth");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A unit whose watchdog expired (the console stalled) and which is then
/// switched off and on: the old unit's fault does not keep the new
/// power-up from being homed.
#[test]
fn a_unit_faulted_then_power_cycled_is_homed_again() {
    let dir = std::env::temp_dir().join(format!("dissector-power-cycle-fault-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let unit = SimUnit::powered_on(
        SimConfig {
            serial: "SIM-0290".into(),
            ..SimConfig::default()
        },
        29,
        PowerOn::AtZero,
    );
    std::fs::write(path_for(&dir, "SIM-0290"), calibration_of(&unit).to_toml()).unwrap();
    let mut b = Bench::new(unit, &dir);
    assert!(b.until(60_000, |s| s.homing.homed()));
    b.console.handle(b.t_us, Intent::Enable);
    assert!(b.until(2_000, homed_and_on));
    b.console_stalled(150);
    assert!(
        b.until(200, |s| !s.device.faults.is_empty()),
        "the watchdog's fault: {:?}",
        b.snapshot().device
    );
    b.off = true;
    assert!(b.until(500, |s| !s.device.enabled));
    b.unit.power_cycle(PowerOn::Random, 2901);
    b.off = false;
    assert!(b.until(2_000, |s| !s.homing.homed()), "the new power-up is noticed");
    assert!(
        b.until(90_000, |s| s.homing.homed()),
        "homed again: {:?}",
        b.snapshot().log.iter().map(|l| &l.text).collect::<Vec<_>>()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A child process killed when dropped (a failing test leaves none behind).
struct Killed(std::process::Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The calling thread at nice -10, where that is allowed.
fn raise_this_thread() {
    #[allow(unsafe_code)]
    // SAFETY: setpriority on the calling thread (who = 0) only changes its
    // scheduling weight; a refusal (not root) leaves it as it was
    let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, -10) };
    if r != 0 {
        eprintln!("the console thread at its usual priority (not allowed to raise it)");
    }
}

/// The true joints the `sim` process writes to its truth file.
fn truth(path: &Path) -> Option<(u32, Joints)> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let j = &v["joints"];
    let f = |k: &str| j[k].as_f64();
    Some((
        v["boot_id"].as_u64()? as u32,
        Joints {
            q_p_mm: f("q_p")?,
            d_p_mm: f("d_p")?,
            phi_p_rad: f("phi_p")?,
            q_d_mm: f("q_d")?,
            d_d_mm: f("d_d")?,
            phi_d_rad: f("phi_d")?,
        },
    ))
}

/// One console against one `sim` process on a pseudo-terminal, in real
/// time: the process killed and started again with `--power-on random` and
/// each of `seeds` in turn. The worst (mm, deg) from the truth.
fn restart_the_sim_process(worker: usize, seeds: std::ops::Range<u64>) -> (f64, f64) {
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let dir = std::env::temp_dir().join(format!("dissector-power-cycle-proc-{}-{worker}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let serial = format!("SIM-03{worker:02}");
    let twin = SimUnit::new(
        SimConfig {
            serial: serial.clone(),
            ..SimConfig::default()
        },
        1,
    );
    std::fs::write(path_for(&dir, &serial), calibration_of(&twin).to_toml()).unwrap();
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let slave_path = serialport::SerialPort::name(&slave).expect("the slave has a path");
    let truth_file = dir.join("truth.json");
    // The sim process stands in for a unit, whose processor no other
    // program shares, and this thread for the console's control thread,
    // which runs at real-time priority: both at nice -10 where that is
    // allowed (root), so that a busy host does not starve them past the
    // unit's 100 ms watchdog (`nice` runs the sim at the usual priority
    // where it is not, saying so).
    raise_this_thread();
    let start_sim = |seed: u64| {
        Killed(
            Command::new("nice")
                .args(["-n", "-10", env!("CARGO_BIN_EXE_dissector-console")])
                .args([
                    "sim",
                    "--serial",
                    &slave_path,
                    "--uncalibrated",
                    "--unit-serial",
                    &serial,
                    "--power-on",
                    "random",
                ])
                .args(["--seed", &seed.to_string(), "--truth-file"])
                .arg(&truth_file)
                .stdin(Stdio::piped())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    };
    let transport: Box<dyn Transport> = Box::new(SerialTransport::from_port(master, "pty".into()).unwrap());
    let dev = Device::new(
        Link::new(transport, LinkTiming::default()),
        Robot::default(),
        SupervisorConfig::default(),
    );
    let mut console = Controller::new(
        dev,
        ControlConfig {
            tour_after_idle_us: None,
            ..ControlConfig::default()
        },
        false,
    );
    console.set_calibration_source(CalibrationSource::Dir(dir.clone()));
    console.set_auto_homing(true);
    let clock = Instant::now();
    let now = || clock.elapsed().as_micros() as u64;
    let mut asked = None;
    // A stall of the host (this virtual machine's processors taken away for
    // longer than the unit's 100 ms watchdog) drops the link under every
    // console at once, and a homing under way fails with "the unit stopped:
    // link lost": the operator starts it again, as a person would. Counted
    // and said; a few at most.
    let mut retries = 0;
    // real time: a tick every millisecond, the operator reading the truth
    // file when homing asks
    let mut run_until = |console: &mut Controller, ms: u64, done: &dyn Fn(&Snapshot) -> bool| -> bool {
        let end = Instant::now() + Duration::from_millis(ms);
        let mut next = Instant::now();
        while Instant::now() < end {
            console.tick(now());
            let s = console.snapshot(now());
            if done(&s) {
                return true;
            }
            // a host stall of over 100 ms (four consoles and four sim
            // processes on two processors) stops homing from one side or
            // the other: the console's link watchdog, or the unit's own
            // (no command for 100 ms); the operator starts it again, as a
            // person would
            if let HomingState::Homing(v) = &s.homing
                && let HomingStatus::Failed(why) = &v.status
                && (why.to_lowercase().contains("link") || why.contains("watchdog"))
                && s.device.link == LinkState::Connected
            {
                retries += 1;
                assert!(retries <= 5, "worker {worker}: homing failed {retries} times: {why}");
                eprintln!("worker {worker}: homing failed ({why}); started again");
                console.handle(now(), Intent::Homing(Action::Retry));
            }
            if let Some(q) = question(&s, &mut asked) {
                match truth(&truth_file) {
                    Some((_, j)) => console.handle(now(), Intent::Homing(answer(q, &j))),
                    None => asked = None, // asked again once the file is there
                }
            }
            next += Duration::from_millis(1);
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
        false
    };
    let (mut worst_mm, mut worst_deg) = (0.0f64, 0.0f64);
    let mut sim = start_sim(seeds.start);
    let w = worker;
    assert!(
        run_until(&mut console, 90_000, &|s| s.homing.homed()),
        "worker {w}: first homing: {:?} {:?}",
        console.snapshot(now()).homing,
        console.snapshot(now()).log.iter().rev().take(8).collect::<Vec<_>>()
    );
    console.handle(now(), Intent::Enable);
    assert!(run_until(&mut console, 5_000, &homed_and_on), "worker {w}: drives on");
    for seed in seeds.start + 1..seeds.end + 1 {
        let before = console.snapshot(now()).homing.clone();
        // killed, and started again with another seed: woken elsewhere
        drop(sim);
        assert!(
            run_until(&mut console, 2_000, &|s| !s.device.enabled),
            "seed {seed}: the drives stop when the unit goes quiet"
        );
        let _ = std::fs::remove_file(&truth_file);
        sim = start_sim(seed);
        assert!(
            run_until(&mut console, 5_000, &|s| matches!(
                &s.homing,
                HomingState::Homing(_) | HomingState::NotHomed(_)
            )),
            "seed {seed}: the new power-up is noticed"
        );
        // refused until homed
        console.handle(now(), Intent::Enable);
        console.tick(now());
        let s = console.snapshot(now());
        assert!(
            !s.homing.homed() && s.device.measured.is_none(),
            "seed {seed}: no shape before homing"
        );
        assert!(
            run_until(&mut console, 90_000, &|s| s.homing.homed()),
            "worker {w}, seed {seed}: homed again: {:?} {:?}",
            console.snapshot(now()).homing,
            console.snapshot(now()).log.iter().rev().take(8).collect::<Vec<_>>()
        );
        assert_ne!(console.snapshot(now()).homing, before, "seed {seed}: another power-up");
        console.handle(now(), Intent::Enable);
        assert!(run_until(&mut console, 5_000, &homed_and_on), "seed {seed}: drives on again");
        // the truth file is written every 50 ms: compare it with the
        // measured joints once the tube stands still (two truth files in a
        // row the same; ticking meanwhile: a console that stops ticking for
        // 100 ms trips the unit's watchdog), so that a stale file of a tube
        // still settling is not taken for a homing error
        let mut last = None;
        let mut looks = 0;
        let (mm, deg) = loop {
            looks += 1;
            run_until(&mut console, 120, &|_| false);
            let (_, j) = truth(&truth_file).expect("the sim's truth");
            let still = last == Some(j);
            last = Some(j);
            let e = off(&console.snapshot(now()).device.measured.unwrap(), &j);
            if still || looks >= 20 || e.0 < 0.01 && e.1 < 0.1 {
                break e;
            }
        };
        assert!(mm < 0.01 && deg < 0.1, "seed {seed}: {mm} mm, {deg}°");
        worst_mm = worst_mm.max(mm);
        worst_deg = worst_deg.max(deg);
    }
    drop(sim);
    let _ = std::fs::remove_dir_all(&dir);
    (worst_mm, worst_deg)
}

/// The real `sim` process, each time woken at a random pose from another
/// seed: two restarts under one console in `make test`; the Must-show of
/// the bring-up, a hundred restarts in one run (four consoles side by side,
/// twenty-five restarts each: homing takes seconds of real time), in `make
/// soak`.
#[test]
fn the_sim_process_killed_and_started_again_is_homed_again_each_time() {
    let (n, restarts): (usize, u64) = crate::support::soak_or((1, 2), (4, 25));
    let n: usize = std::env::var("POWER_CYCLE_WORKERS").ok().and_then(|s| s.parse().ok()).unwrap_or(n);
    let workers: Vec<_> = (0..n)
        .map(|w| {
            let first = 100 + 100 * w as u64;
            std::thread::spawn(move || restart_the_sim_process(w, first..first + restarts))
        })
        .collect();
    // every worker joined before any verdict: a worker that failed has
    // killed its sim process on the way out, and the others finish theirs
    // (a panic here would end the process with their sims still running)
    let results: Vec<_> = workers.into_iter().map(std::thread::JoinHandle::join).collect();
    let (mut mm, mut deg) = (0.0f64, 0.0f64);
    for (w, r) in results.into_iter().enumerate() {
        let (a, b) = r.unwrap_or_else(|_| panic!("worker {w} failed (its reason above)"));
        mm = mm.max(a);
        deg = deg.max(b);
    }
    eprintln!(
        "{} restarts of the sim process homed: worst {mm:.5} mm, {deg:.4}° from its truth",
        n as u64 * restarts
    );
}

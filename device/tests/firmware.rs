//! The console's side against the unit's firmware itself: the
//! `dissector-unit-qemu` image (firmware/qemu), built for the Cortex-M4 and
//! run in QEMU's `mps2-an386`, its UART0 on a pseudo-terminal.
//!
//! - The same script of commands, at the same times, with the same seed,
//!   gives the same bytes from the firmware (on the emulated Cortex-M4) as
//!   from the console's simulator (on the host): one code path, the unit's
//!   logic and the plant being the same crates.
//! - The console's link, supervisor and homing connect to the firmware,
//!   home it, enable, drive to a pose, and see the unit's watchdog stop the
//!   drives when the console goes quiet: the checks of `tests/sim_link.rs`,
//!   against the firmware.
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target (`make
//! test` installs both). Without them the tests say so and pass, unless
//! `REQUIRE_QEMU=1` (set by `make test`), where they fail.

use dissector_core::{Joints, Robot};
use dissector_device::homing::{Action, Homer, HomingConfig, HomingStatus, answer_from_truth};
use dissector_device::link::{Link, LinkState, LinkTiming, SerialTransport};
use dissector_device::protocol::{self, Command as Cmd, MotorTarget, Report, StreamDecoder, UnitState, encode_command, fault};
use dissector_device::sim::{SimConfig, SimUnit};
use dissector_device::supervisor::{Device, Fault, SupervisorConfig};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SERIAL: &str = "QEMU-0001";

/// The console's tick against the firmware: 4 ms. QEMU's model of the
/// board's UART takes one byte per turn of the emulator's main loop: 6 to
/// 9 KB/s of the console's 50-byte target frames on machines of this kind
/// (`command_throughput`, an ignored test that measures it), with stalls
/// of 100 ms at times, where a real unit's line carries 100 KB/s. At 4 ms
/// the console would send 12.5 KB/s: a queue of stale targets builds in the
/// line (the pseudo-terminal holds 16 KiB, seconds of them), the unit's
/// tracking lags and its watchdog starves behind frames cut by the full
/// buffer. The link paces itself on such a line (`LinkTiming::command_lag_us`:
/// while a command older than that is not taken, one target per that
/// period), here at 40 ms, 2.5 commands per watchdog period. The tick
/// stays at 4 ms: the console's homing reads the telemetry once a tick, and
/// at 8 ms its hall search steps over the bump.
const TICK: Duration = Duration::from_millis(4);

fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware")
}

/// The firmware image, built if it is not (or is older than its sources:
/// cargo decides). `None` when this machine cannot run it.
fn firmware() -> Option<PathBuf> {
    let have_qemu = Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have_qemu {
        assert!(
            std::env::var_os("REQUIRE_QEMU").is_none(),
            "qemu-system-arm is not installed (make test installs it)"
        );
        eprintln!("skipped: qemu-system-arm is not installed");
        return None;
    }
    let dir = firmware_dir();
    let out = Command::new(env!("CARGO"))
        .args(["build", "--release", "--locked", "-p", "dissector-unit-qemu"])
        .current_dir(&dir)
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_TARGET_DIR")
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "the firmware does not build:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(dir.join("target/thumbv7em-none-eabihf/release/dissector-unit-qemu"))
}

struct Qemu(Child);
impl Drop for Qemu {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// One QEMU at a time in this binary: two emulators on a 2-core machine
/// slow the real-time one below real time (its simulated motors then lag
/// the console's commands and the supervisor's tracking check stops them).
static ONE_QEMU: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_qemu() -> std::sync::MutexGuard<'static, ()> {
    ONE_QEMU.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn qemu(image: &Path, args: &[&str], serial: &str, icount: bool) -> Command {
    // In real time (no icount) QEMU stands in for the board's own
    // processor, which no other program shares: it runs at a raised
    // priority (nice -10), or a busy host starves it of the processor
    // time it needs to read its UART within the unit's 100 ms watchdog
    // (with six processor hogs beside it, every homing stopped so). `nice`
    // runs it at the usual priority where raising is not allowed (not
    // root), saying so on stderr.
    let mut c = if icount {
        Command::new("qemu-system-arm")
    } else {
        let mut c = Command::new("nice");
        c.args(["-n", "-10", "qemu-system-arm"]);
        c
    };
    c.args(["-machine", "mps2-an386", "-cpu", "cortex-m4", "-nographic", "-monitor", "none"]);
    if icount {
        // one instruction a nanosecond of virtual time: SysTick counts instructions
        c.args(["-icount", "shift=0"]);
    }
    let mut semi = String::from("enable=on,target=native,arg=unit");
    for a in args {
        semi.push_str(",arg=");
        semi.push_str(a);
    }
    c.args(["-semihosting-config", &semi, "-serial", serial, "-kernel"]).arg(image);
    c
}

/// A script: the commands of one console session at given unit times. The
/// session number is the unit's: the firmware and the simulator draw it from
/// the same seed, so the script learns it from the simulator's reply.
fn full_script(seed: u64) -> Vec<(u64, Vec<u8>)> {
    let mut sim = twin(seed);
    let hello = encode_command(0, 0, &Cmd::Hello { nonce: 0x1234_5678 });
    let mut s = vec![(3_000, hello.clone())];
    sim.advance(3_000);
    sim.receive(&hello);
    let mut d = StreamDecoder::new();
    let session = d
        .reports(&sim.take_output())
        .into_iter()
        .filter_map(Result::ok)
        .find(|f| matches!(f.message, Report::HelloReply { .. }))
        .expect("a HelloReply")
        .session;
    let mut seq = 0u16;
    let mut cmd = |t: u64, c: Cmd, s: &mut Vec<(u64, Vec<u8>)>| {
        seq = seq.wrapping_add(1);
        s.push((t, encode_command(seq, session, &c)));
    };
    let target = |p: [i32; 6], v: u32| {
        Cmd::MotorTargets(p.map(|position_counts| MotorTarget {
            position_counts,
            max_velocity_cps: v,
        }))
    };
    cmd(5_000, Cmd::Enable, &mut s);
    // a move of every motor, targets every 2 ms
    for k in 0..150u64 {
        let a = (k as i32) * 600;
        cmd(6_000 + 2_000 * k, target([a, -a, 2 * a, a / 2, -a / 3, a], 400_000), &mut s);
    }
    // a homing sweep of the proximal lead across its hall sensor, heartbeats meanwhile
    let t = 6_000 + 2_000 * 150;
    cmd(t, target([0; 6], 2_000_000), &mut s);
    for k in 1..50 {
        cmd(t + 2_000 * k, Cmd::Heartbeat, &mut s);
    }
    let t = t + 100_000;
    cmd(t, target([0, 0, -40_000, 0, 0, 0], 2_000_000), &mut s);
    for k in 1..60 {
        cmd(t + 2_000 * k, Cmd::Heartbeat, &mut s);
    }
    let t = t + 120_000;
    cmd(
        t,
        Cmd::Home {
            axis: 0,
            target: MotorTarget {
                position_counts: 40_000,
                max_velocity_cps: 150_000,
            },
        },
        &mut s,
    );
    for k in 1..400 {
        cmd(t + 2_000 * k, Cmd::Heartbeat, &mut s);
    }
    let t = t + 800_000;
    cmd(t, Cmd::MarkReferenced, &mut s);
    // refusals, an e-stop and its reset, then silence: the watchdog
    cmd(t + 1_000, Cmd::EStop, &mut s);
    cmd(t + 2_000, Cmd::Enable, &mut s);
    cmd(t + 3_000, Cmd::ResetEStop, &mut s);
    cmd(t + 4_000, Cmd::Enable, &mut s);
    s.push((t + 300_000, Vec::new()));
    s
}

/// The simulator's twin of the firmware's unit: same serial, same seed,
/// the ideal layout the firmware's plant has.
fn twin(seed: u64) -> SimUnit {
    SimUnit::calibrated(
        SimConfig {
            serial: SERIAL.into(),
            // the firmware's control step (firmware/qemu: CONTROL_PERIOD_US)
            physics_period_us: 1000,
            ..SimConfig::default()
        },
        seed,
    )
}

#[test]
fn the_firmware_and_the_simulator_send_the_same_frames_for_the_same_script() {
    let Some(image) = firmware() else { return };
    let _one = one_qemu();
    let seed = 7;
    let s = full_script(seed);
    let dir = std::env::temp_dir().join(format!("fw-script-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let script_path = dir.join("script.txt");
    let out_path = dir.join("uart.bin");
    let text: String = s
        .iter()
        .map(|(t, b)| format!("{t} {}\n", b.iter().map(|x| format!("{x:02x}")).collect::<String>()))
        .collect();
    std::fs::write(&script_path, text).unwrap();
    let started = Instant::now();
    let out = qemu(
        &image,
        &[&format!("seed={seed}"), &format!("script={}", script_path.display())],
        &format!("file:{}", out_path.display()),
        true,
    )
    .stdin(Stdio::null())
    .output()
    .expect("qemu starts");
    let report = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the firmware's run failed: {report}");
    eprintln!(
        "firmware (QEMU, -icount shift=0, {:.1} s): {}",
        started.elapsed().as_secs_f64(),
        report.trim()
    );
    let fw = std::fs::read(&out_path).unwrap();
    // the simulator, the same script
    let mut sim = twin(seed);
    let mut host = Vec::new();
    let mut now = 0;
    for (t, bytes) in &s {
        sim.advance(t - now);
        now = *t;
        host.extend(sim.take_output());
        sim.receive(bytes);
        host.extend(sim.take_output());
    }
    let frames = |b: &[u8]| -> Vec<protocol::Frame<Report>> {
        StreamDecoder::new()
            .reports(b)
            .into_iter()
            .map(|f| f.expect("a valid frame"))
            .collect()
    };
    let (f_fw, f_host) = (frames(&fw), frames(&host));
    let telemetry = f_host.iter().filter(|f| matches!(f.message, Report::Telemetry(_))).count();
    assert!(telemetry > 800, "{telemetry} telemetry frames");
    for (k, (a, b)) in f_fw.iter().zip(&f_host).enumerate() {
        assert_eq!(a, b, "frame {k} differs (firmware, simulator)");
    }
    assert_eq!(f_fw.len(), f_host.len(), "as many frames");
    assert_eq!(fw, host, "and the same bytes");
    // the script did reach what it was written for
    let has = |p: &dyn Fn(&Report) -> bool| f_host.iter().any(|f| p(&f.message));
    assert!(
        has(&|r| matches!(
            r,
            Report::HomeResult {
                outcome: protocol::home::FOUND,
                ..
            }
        )),
        "a homing sweep that found its peak"
    );
    assert!(has(&|r| matches!(
        r,
        Report::Nack {
            reason: protocol::nack::ESTOPPED,
            ..
        }
    )));
    assert!(
        has(&|r| matches!(r, Report::Telemetry(t) if t.fault_bits & fault::WATCHDOG != 0)),
        "the watchdog at the end"
    );
    assert!(has(
        &|r| matches!(r, Report::Telemetry(t) if t.state == UnitState::Enabled && t.motors[0].state == 2)
    ));
    let _ = std::fs::remove_dir_all(&dir);
}

/// What an operator looking at the firmware's tube answers: its plant has
/// the ideal layout (magnets read 0 at the joints' zero, gears turning with
/// their motors, awake at the zero), so the joints it is at are those its
/// magnetic counts say.
fn operator(homer: &Homer, dev: &Device<SerialTransport>) -> Option<Action> {
    let HomingStatus::Asking(q) = homer.status() else { return None };
    let t = dev.snapshot().telemetry?;
    let k = std::f64::consts::TAU / 16384.0;
    let out: [f64; 6] = std::array::from_fn(|m| f64::from(t.motors[m].magnetic_counts) * k);
    let j = Robot::default().joints_from_gear_outputs(&out);
    Some(answer_from_truth(*q, &j, [homer.thread_pitch(0), homer.thread_pitch(1)]))
}

/// The calling thread (a console's control thread, standing in for the
/// console's own, which runs at real-time priority) at nice -10, where
/// that is allowed: on a busy host its ticks keep the unit's watchdog fed.
fn raise_this_thread() {
    #[allow(unsafe_code)]
    // SAFETY: setpriority on the calling thread (who = 0) only changes its
    // scheduling weight; a refusal (not root) leaves it as it was
    let r = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, -10) };
    if r != 0 {
        eprintln!("the console thread at its usual priority (not allowed to raise it)");
    }
}

#[test]
fn the_console_homes_enables_and_drives_the_firmware_and_its_watchdog_stops_it() {
    let Some(image) = firmware() else { return };
    raise_this_thread();
    let _one = one_qemu();
    let (master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
    let path = serialport::SerialPort::name(&slave).expect("slave has a path");
    let child = qemu(&image, &["seed=11"], &path, false)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("qemu starts");
    let _qemu = Qemu(child);
    let started = Instant::now();
    let mut dev = Device::new(
        Link::new(
            SerialTransport::from_port(master, path).unwrap(),
            LinkTiming {
                // the console paces its targets to what QEMU's UART takes
                // (one every 40 ms while the line is backed up; see TICK)
                command_lag_us: 40_000,
                ..LinkTiming::default()
            },
        ),
        Robot::default(),
        SupervisorConfig::default(),
    );
    let clock = Instant::now();
    let now = || clock.elapsed().as_micros() as u64;
    let tick = |dev: &mut Device<SerialTransport>, target: Option<&Joints>| {
        let s = dev.tick(now(), target);
        std::thread::sleep(TICK);
        s
    };
    // the handshake
    let deadline = Instant::now() + Duration::from_secs(20);
    while !(dev.snapshot().link == LinkState::Connected && dev.snapshot().measured.is_some()) {
        assert!(Instant::now() < deadline, "no handshake: {:?}", dev.snapshot().link);
        tick(&mut dev, None);
    }
    let unit = dev.snapshot().unit.unwrap();
    assert_eq!((unit.serial.as_str(), unit.simulated), (SERIAL, true));
    // homing, as at every power-on
    let calibration = twin(11).true_calibration(&Robot::default());
    let mut homer = Homer::new(
        HomingConfig::default(),
        Robot::default(),
        calibration,
        "cal.toml".into(),
        unit.boot_id,
    );
    homer.act(Action::Start);
    let mut retries = 0;
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut next_print = Instant::now();
    loop {
        homer.tick(now(), &mut dev);
        if Instant::now() >= next_print && std::env::var_os("FW_DEBUG").is_some() {
            next_print += Duration::from_millis(std::env::var("FW_DEBUG").ok().and_then(|v| v.parse().ok()).unwrap_or(1000));
            let t = dev.snapshot().telemetry;
            eprintln!(
                "wall {:.3} held {} unit {:?} state {:?} m2 {:?} {:?}",
                now() as f64 * 1e-6,
                dev.link().held_commands,
                t.as_ref().map(|t| t.unit_time_us as f64 * 1e-6),
                t.as_ref().map(|t| (t.state, t.last_seq)),
                t.as_ref()
                    .map(|t| (t.motors[2].magnetic_counts, t.motors[2].motor_counts, t.hall[0])),
                homer.status()
            );
        }
        if let Some(a) = operator(&homer, &dev) {
            homer.act(a);
        }
        match homer.status() {
            HomingStatus::Done(_) => break,
            // The emulated board runs its plant too, on the host's
            // processor: on a slow or busy host it reads its UART too
            // slowly for a while, no command reaches it for 100 ms, and its
            // watchdog stops the drives, as it must; or QEMU, off the
            // processors as long, says nothing for 100 ms and the console's
            // link watchdog drops the link. The operator starts homing
            // again once the link is back, as a person would; counted and
            // said, a few at most.
            HomingStatus::Failed(f) if (f.contains("watchdog") || f.to_lowercase().contains("link")) && retries < 5 => {
                if dev.snapshot().link == LinkState::Connected {
                    retries += 1;
                    eprintln!("homing stopped by a host stall ({f}; {retries}): started again");
                    homer.act(Action::Retry);
                } else {
                    dev.tick(now(), None);
                }
            }
            HomingStatus::Failed(f) => panic!("homing failed: {f:?}"),
            _ => {}
        }
        assert!(Instant::now() < deadline, "homing took too long: {:?}", homer.status());
        std::thread::sleep(TICK);
    }
    // the unit says it is referenced once the console's word has gone
    // through QEMU's slow UART and its telemetry has come back: 80 ms on a
    // quiet machine, seconds on a busy one (the wait is the line's, not a
    // figure the test defends)
    let referenced = |dev: &Device<SerialTransport>| dev.snapshot().telemetry.is_some_and(|t| t.flags & protocol::flags::REFERENCED != 0);
    let until = Instant::now() + Duration::from_secs(20);
    while !referenced(&dev) && Instant::now() < until {
        homer.tick(now(), &mut dev);
        std::thread::sleep(TICK);
    }
    assert!(referenced(&dev), "referenced: {:?}", dev.snapshot().telemetry);
    eprintln!(
        "handshake and homing against the firmware: {:.1} s",
        started.elapsed().as_secs_f64()
    );
    // enable and drive to a pose
    if !dev.snapshot().enabled {
        assert!(dev.enable(), "{:?}", dev.snapshot().faults);
    }
    let target = Joints {
        q_p_mm: 2.0,
        d_p_mm: 1.0,
        phi_p_rad: 0.3,
        q_d_mm: 1.5,
        d_d_mm: 0.8,
        phi_d_rad: -0.4,
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut stalls = 0;
    loop {
        let s = tick(&mut dev, Some(&target));
        // A stall of the host (QEMU's emulated board, or this console, off
        // the processors for 100 ms) trips the unit's watchdog, as it must;
        // the operator resets and enables again, as a person would: said,
        // counted, a few at most. Any other fault fails the test.
        let host_stall =
            |f: &Fault| matches!(f, Fault::Unit { reason, .. } if *reason == protocol::reason::WATCHDOG_EXPIRED) || *f == Fault::LinkLost;
        if !s.faults.is_empty() && s.faults.iter().all(host_stall) && stalls < 5 {
            stalls += 1;
            eprintln!("the unit's watchdog stopped the drives on the way to the pose ({stalls}; a host stall): reset and enabled again");
            dev.reset();
            let until = Instant::now() + Duration::from_secs(10);
            while !dev.enable() {
                assert!(Instant::now() < until, "enabled again: {:?}", dev.snapshot().faults);
                tick(&mut dev, None);
            }
            continue;
        }
        assert!(s.faults.is_empty(), "{:?}", s.faults);
        if s.measured.is_some_and(|m| (m.to_vector() - target.to_vector()).amax() < 5e-3) {
            break;
        }
        assert!(Instant::now() < deadline, "measured {:?}", s.measured);
    }
    // the console goes quiet: the unit's own watchdog stops the drives
    // (1.5 s: the commands already in the line reach the unit for up to half
    // a second at QEMU's rate, then 100 ms of silence)
    std::thread::sleep(Duration::from_millis(1500));
    // (what the unit sent while the console was not reading waits in the
    // line's buffers first: read until the fault shows, 3 s at most)
    let mut seen = None;
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        let s = dev.tick(now(), None);
        if let Some(t) = s.telemetry
            && t.fault_bits & fault::WATCHDOG != 0
        {
            seen = Some(t);
            break;
        }
        std::thread::sleep(TICK);
    }
    let t = seen.expect("the firmware's watchdog fault in its telemetry");
    assert_eq!(t.state, UnitState::Faulted);
    assert_eq!(t.reason, protocol::reason::WATCHDOG_EXPIRED);
    assert!(t.motors.iter().all(|m| m.state == 0), "drives off");
    eprintln!("whole run against the firmware: {:.1} s", started.elapsed().as_secs_f64());
    drop(slave);
}

#[test]
#[ignore = "a measurement: how many commands a second the firmware in QEMU takes"]
fn command_throughput() {
    use serialport::SerialPort;
    use std::io::{Read, Write};
    let Some(image) = firmware() else { return };
    let _one = one_qemu();
    let (mut master, slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
    let path = serialport::SerialPort::name(&slave).expect("slave has a path");
    let log = std::fs::File::create(std::env::temp_dir().join("fw-throughput.log")).unwrap();
    let child = qemu(&image, &["seed=3"], &path, false)
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .expect("qemu starts");
    let _qemu = Qemu(child);
    serialport::SerialPort::set_timeout(&mut master, Duration::from_millis(1)).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    master.write_all(&encode_command(0, 0, &Cmd::Hello { nonce: 9 })).unwrap();
    let mut d = StreamDecoder::new();
    let mut session = 0;
    let mut buf = [0u8; 4096];
    let start = Instant::now();
    while session == 0 && start.elapsed() < Duration::from_secs(5) {
        if let Ok(n) = master.read(&mut buf) {
            for f in d.reports(&buf[..n]).into_iter().flatten() {
                if matches!(f.message, Report::HelloReply { .. }) {
                    session = f.session;
                }
            }
        }
    }
    assert_ne!(session, 0);
    // targets of six motors (the console's largest frequent frame), as fast
    // as the line takes them, for 3 s; the unit's last_seq says how many
    // it took
    serialport::SerialPort::set_timeout(&mut master, Duration::ZERO).unwrap();
    let targets = Cmd::MotorTargets(std::array::from_fn(|m| MotorTarget {
        position_counts: -1_000_000 + 7 * m as i32,
        max_velocity_cps: 2_000_000,
    }));
    let frame_len = encode_command(1, session, &targets).len();
    let start = Instant::now();
    let mut seq = 0u16;
    let mut taken = 0u16;
    let (mut frames_in, mut last_time, mut bad) = (0, 0, 0);
    while start.elapsed() < Duration::from_secs(3) {
        let next = encode_command(seq.wrapping_add(1), session, &targets);
        // a frame only when the line has room for all of it: none is cut
        if master.bytes_to_write().unwrap_or(u32::MAX) < 512 && master.write_all(&next).is_ok() {
            seq = seq.wrapping_add(1);
        }
        if let Ok(n) = master.read(&mut buf) {
            for f in d.reports(&buf[..n]) {
                match f {
                    Ok(f) => {
                        frames_in += 1;
                        if let Report::Telemetry(t) = f.message {
                            taken = t.last_seq;
                            last_time = t.unit_time_us;
                        }
                    }
                    Err(_) => bad += 1,
                }
            }
        }
        std::thread::sleep(Duration::from_micros(50));
    }
    eprintln!("{frames_in} frames in ({bad} bad), the last telemetry at {last_time} µs");
    let rate = f64::from(taken) * frame_len as f64 / 3.0;
    eprintln!(
        "sent {seq} frames of {frame_len} bytes in 3 s; the unit took {taken}: {:.1} KB/s, {:.0} frames/s",
        rate / 1000.0,
        f64::from(taken) / 3.0
    );
}

/// The vectors of `docs/protocol.md`, as the document writes them: name
/// and wire bytes.
fn documented_vectors() -> Vec<(String, Vec<u8>)> {
    let doc = include_str!("../../docs/protocol.md");
    let mut out = Vec::new();
    let mut name = None;
    for line in doc.lines() {
        if let Some(n) = line.strip_prefix("vector ") {
            name = Some(n.trim().to_owned());
        } else if let Some(w) = line.strip_prefix("wire:  ") {
            let bytes = w.split_whitespace().map(|h| u8::from_str_radix(h, 16).expect("hex")).collect();
            out.push((name.take().expect("a vector's name"), bytes));
        }
    }
    out
}

#[test]
fn the_documented_vectors_decode_and_encode_alike_on_the_cortex_m4() {
    let Some(image) = firmware() else { return };
    let _one = one_qemu();
    let vectors = documented_vectors();
    assert!(vectors.len() >= 8, "{} vectors in docs/protocol.md", vectors.len());
    let dir = std::env::temp_dir().join(format!("fw-vectors-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("vectors.txt");
    let text: String = vectors
        .iter()
        .map(|(n, b)| format!("{n} {}\n", b.iter().map(|x| format!("{x:02x}")).collect::<String>()))
        .collect();
    std::fs::write(&file, text).unwrap();
    let out = qemu(&image, &[&format!("vectors={}", file.display())], "null", false)
        .stdin(Stdio::null())
        .output()
        .expect("qemu starts");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let target = String::from_utf8_lossy(&out.stdout).to_string();
    let lines: Vec<&str> = target.lines().collect();
    assert_eq!(lines.len(), vectors.len(), "one line a vector:\n{target}");
    for ((name, wire), line) in vectors.iter().zip(&lines) {
        let frame = &wire[..wire.len() - 1];
        let host = if let Ok(f) = protocol::decode_command(frame) {
            format!(
                "{name} {f:?} same={}",
                protocol::encode_command(f.seq, f.session, &f.message) == *wire
            )
        } else if let Ok(f) = protocol::decode_report(frame) {
            format!(
                "{name} {f:?} same={}",
                protocol::encode_report(f.seq, f.session, &f.message) == *wire
            )
        } else {
            panic!("the host refuses documented vector {name}")
        };
        assert!(host.ends_with("same=true"), "{host}");
        assert_eq!(*line, host, "vector {name}: the Cortex-M4 and the host disagree");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

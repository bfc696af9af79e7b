//! `dissector-console joystick-sim` against the console's joystick receiver
//! over UDP loopback: states arrive in order, a wrong key is refused, and
//! silence releases the deadman.

use dissector_device::joystick::{JoystickLink, JoystickReceiver, PairingKey, SegmentSwitch, button};
use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const KEY: &str = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff";

fn spawn(key: &str, addr: &str, script: &str) -> std::process::Child {
    let mut child = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .args(["joystick-sim", "--target", addr, "--key", key, "--device-id", "7"])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(script.as_bytes()).unwrap();
    child
}

#[test]
fn scripted_states_arrive_and_silence_releases_the_deadman() {
    let mut link = JoystickLink::bind(
        "127.0.0.1:0".parse().unwrap(),
        JoystickReceiver::new(PairingKey::from_hex(KEY).unwrap(), 7, None),
    )
    .unwrap();
    let addr = link.local_addr().unwrap().to_string();
    let script = concat!(
        r#"{"x":0.5,"y":0.0,"segment":"distal","buttons":["deadman"],"hold_ms":400}"#,
        "\n",
        r#"{"x":-1.0,"y":0.25,"buttons":["deadman","advance"],"hold_ms":400}"#,
        "\n"
    );
    let mut child = spawn(KEY, &addr, script);
    let start = Instant::now();
    let now = || start.elapsed().as_micros() as u64;
    let (mut saw_first, mut saw_second, mut released) = (false, false, false);
    while start.elapsed() < Duration::from_secs(10) {
        let input = link.poll(now());
        match input {
            Some(s) if (s.x - 0.5).abs() < 1e-3 => {
                assert_eq!(s.segment, SegmentSwitch::Distal);
                assert!(s.pressed(button::DEADMAN));
                assert!(!saw_second, "out of order");
                saw_first = true;
            }
            Some(s) if (s.x + 1.0).abs() < 1e-3 => {
                assert!(s.pressed(button::ADVANCE));
                assert_eq!(s.segment, SegmentSwitch::Proximal);
                saw_second = true;
            }
            Some(s) => panic!("unexpected {s:?}"),
            None if saw_second => {
                released = true;
                break;
            }
            None => {}
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(saw_first && saw_second);
    assert!(released, "deadman released after the joystick fell silent");
    assert!(child.wait().unwrap().success());
    assert_eq!(link.receiver.rejected, 0);
}

#[test]
fn a_joystick_with_another_key_is_refused() {
    let mut link = JoystickLink::bind(
        "127.0.0.1:0".parse().unwrap(),
        JoystickReceiver::new(PairingKey::from_hex(KEY).unwrap(), 7, None),
    )
    .unwrap();
    let addr = link.local_addr().unwrap().to_string();
    let other = "ff".repeat(32);
    let mut child = spawn(&other, &addr, "{\"x\":1.0,\"buttons\":[\"deadman\"],\"hold_ms\":300}\n");
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(500) {
        assert!(link.poll(start.elapsed().as_micros() as u64).is_none(), "spoofed input accepted");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.wait().unwrap();
    assert!(link.receiver.rejected > 5, "{}", link.receiver.rejected);
}

#[test]
fn a_bad_key_or_line_is_reported() {
    let out = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .args(["joystick-sim", "--target", "127.0.0.1:9", "--key", "abc"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("64 hex"));
    let mut child = spawn(KEY, "127.0.0.1:9", "{\"segment\":\"middle\"}\n");
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(1));
    assert!(err.contains("line 1") && err.contains("middle"), "{err}");
}

/// The console's joystick input on a free loopback port, its counter kept in `counter_file`.
fn console_joystick(counter_file: &std::path::Path, port: u16) -> dissector_console::input::joystick::JoystickInput {
    let cfg = dissector_console::config::JoystickConfig {
        listen: format!("127.0.0.1:{port}").parse().unwrap(),
        device_id: 7,
        pairing_key: PairingKey::from_hex(KEY).unwrap(),
        counter_file: counter_file.to_owned(),
    };
    let start = Instant::now();
    dissector_console::input::joystick::JoystickInput::bind(&cfg, move || start.elapsed().as_micros() as u64).unwrap()
}

/// Takes what arrived for about 100 ms.
fn take(input: &mut dissector_console::input::joystick::JoystickInput) {
    use dissector_console::input::thread::BlockingInput;
    for _ in 0..20 {
        input.wait(Duration::from_millis(5), &mut |_, _| {});
    }
}

#[test]
fn packets_recorded_before_a_console_restart_are_refused_after_it() {
    use dissector_device::joystick::{JoystickState, encode};
    let dir = std::env::temp_dir().join(format!("dissector-joy-restart-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let counter_file = dir.join("joystick-7.counter");
    let key = PairingKey::from_hex(KEY).unwrap();
    let state = JoystickState {
        x: 0.5,
        y: 0.0,
        segment: SegmentSwitch::Distal,
        buttons: button::DEADMAN,
    };
    // a free port, for both runs of the console
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let sender = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = format!("127.0.0.1:{port}");
    // the first console takes 200 packets; an eavesdropper records them
    let recorded: Vec<[u8; 38]> = (0..200).map(|k| encode(&key, 7, 1_000_000 + k, &state)).collect();
    let mut first = console_joystick(&counter_file, port);
    for p in &recorded {
        sender.send_to(p, &to).unwrap();
    }
    take(&mut first);
    assert_eq!(first.rejected(), 0, "every live packet taken");
    drop(first);
    // the console restarts; the recording is played back: every packet refused
    let mut second = console_joystick(&counter_file, port);
    for p in &recorded {
        sender.send_to(p, &to).unwrap();
    }
    take(&mut second);
    assert_eq!(second.rejected(), 200, "all 200 replayed packets refused after the restart");
    {
        use dissector_console::input::thread::BlockingInput;
        assert_eq!(second.wait(Duration::from_millis(5), &mut |_, _| {}), None, "no input from them");
    }
    // the joystick itself goes on, its counter growing: taken
    sender.send_to(&encode(&key, 7, 1_000_200, &state), &to).unwrap();
    {
        use dissector_console::input::thread::BlockingInput;
        let mut got = None;
        for _ in 0..20 {
            got = got.or(second.wait(Duration::from_millis(5), &mut |_, _| {}));
        }
        assert!(got.is_some_and(|s| s.deadman), "the live packet is taken");
    }
    assert_eq!(second.rejected(), 200);
    let _ = std::fs::remove_dir_all(&dir);
}

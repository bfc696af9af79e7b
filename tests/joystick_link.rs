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

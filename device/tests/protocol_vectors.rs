//! The test vectors of `docs/protocol.md` are what the encoder produces, and
//! decode back to their messages.

use dissector_device::protocol::*;

/// The session of the documented vectors (0 in the Hello).
const SESSION: u32 = 0x1234_5678;

/// The documented vectors: name, sequence number, session, message.
pub fn vectors() -> Vec<(&'static str, u16, u32, Result<Command, Report>)> {
    let telemetry = Telemetry {
        unit_time_us: 1_000_000,
        state: UnitState::Enabled,
        fault_bits: 0,
        reason: reason::NONE,
        last_seq: 7,
        flags: flags::REFERENCED,
        motors: [
            MotorTelemetry {
                motor_counts: 100,
                magnetic_counts: 800,
                magnetic_angle: 800,
                magnitude: 4000,
                diag: diag::OCF,
                current_ma: 50,
                state: 1,
            },
            MotorTelemetry {
                motor_counts: -1,
                magnetic_counts: -8,
                magnetic_angle: 16376,
                magnitude: 4000,
                diag: diag::OCF,
                current_ma: -3,
                state: 1,
            },
            MotorTelemetry::default(),
            MotorTelemetry::default(),
            MotorTelemetry::default(),
            MotorTelemetry {
                motor_counts: 0,
                magnetic_counts: 16384,
                magnetic_angle: 0,
                magnitude: 3900,
                diag: diag::OCF,
                current_ma: 0,
                state: 2,
            },
        ],
        hall: [2048, 300],
    };
    let s = SESSION;
    vec![
        (
            "hello",
            0,
            0,
            Ok(Command::Hello {
                nonce: 0x0123_4567_89ab_cdef,
            }),
        ),
        ("heartbeat", 1, s, Ok(Command::Heartbeat)),
        ("enable", 2, s, Ok(Command::Enable)),
        ("disable", 3, s, Ok(Command::Disable)),
        ("estop", 4, s, Ok(Command::EStop)),
        ("reset_estop", 5, s, Ok(Command::ResetEStop)),
        (
            "motor_targets",
            6,
            s,
            Ok(Command::MotorTargets([
                MotorTarget {
                    position_counts: 0,
                    max_velocity_cps: 1000,
                },
                MotorTarget {
                    position_counts: 1,
                    max_velocity_cps: 1000,
                },
                MotorTarget {
                    position_counts: -1,
                    max_velocity_cps: 1000,
                },
                MotorTarget {
                    position_counts: 300,
                    max_velocity_cps: 1000,
                },
                MotorTarget {
                    position_counts: -300,
                    max_velocity_cps: 1000,
                },
                MotorTarget {
                    position_counts: 1_000_000,
                    max_velocity_cps: 200_000,
                },
            ])),
        ),
        (
            "home",
            7,
            s,
            Ok(Command::Home {
                axis: 1,
                target: MotorTarget {
                    position_counts: -20000,
                    max_velocity_cps: 500,
                },
            }),
        ),
        ("mark_referenced", 8, s, Ok(Command::MarkReferenced)),
        (
            "hello_reply",
            0,
            s,
            Err(Report::HelloReply {
                protocol_version: 2,
                serial: serial("DSX-0001").unwrap(),
                firmware: [1, 0, 2],
                boot_id: 0xcafe_0001,
                nonce: 0x0123_4567_89ab_cdef,
                simulated: false,
            }),
        ),
        ("telemetry", 258, s, Err(Report::Telemetry(telemetry))),
        (
            "nack",
            9,
            s,
            Err(Report::Nack {
                seq: 6,
                reason: nack::ESTOPPED,
            }),
        ),
        (
            "home_result",
            10,
            s,
            Err(Report::HomeResult {
                axis: 0,
                outcome: home::FOUND,
                peak_counts: -1234,
                amplitude: 900,
                samples: 4800,
            }),
        ),
    ]
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect::<Vec<_>>().join(" ")
}

fn encoded(seq: u16, session: u32, m: &Result<Command, Report>) -> (Vec<u8>, Vec<u8>) {
    match m {
        Ok(c) => (command_frame(seq, session, c).to_vec(), encode_command(seq, session, c)),
        Err(r) => (report_frame(seq, session, r).to_vec(), encode_report(seq, session, r)),
    }
}

/// `name -> (frame, wire)` as written in the document.
fn documented() -> std::collections::HashMap<String, (String, String)> {
    let doc = include_str!("../../docs/protocol.md");
    let mut out = std::collections::HashMap::new();
    let mut name = None;
    let mut frame = None;
    for line in doc.lines() {
        if let Some(n) = line.strip_prefix("vector ") {
            name = Some(n.trim().to_owned());
        } else if let Some(f) = line.strip_prefix("frame: ") {
            frame = Some(f.trim().to_owned());
        } else if let Some(w) = line.strip_prefix("wire:  ") {
            out.insert(
                name.take().expect("vector name"),
                (frame.take().expect("frame line"), w.trim().to_owned()),
            );
        }
    }
    out
}

#[test]
fn documented_joystick_vector_matches() {
    use dissector_device::joystick::*;
    let key = PairingKey::from_hex("00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff").unwrap();
    let s = JoystickState {
        x: 0.5,
        y: -1.0,
        segment: SegmentSwitch::Distal,
        buttons: button::DEADMAN | button::ADVANCE,
    };
    let p = encode(&key, 7, 1000, &s);
    let doc = include_str!("../../docs/protocol.md");
    let line = doc
        .lines()
        .find_map(|l| l.strip_prefix("joystick: "))
        .expect("joystick vector in docs/protocol.md");
    assert_eq!(line.trim(), hex(&p), "joystick packet");
    let mut r = JoystickReceiver::new(key, 7, None);
    assert_eq!(r.accept(0, &p).unwrap().segment, SegmentSwitch::Distal);
}

#[test]
fn documented_vectors_match_the_encoder() {
    let doc = documented();
    let mut missing = Vec::new();
    for (name, seq, session, m) in vectors() {
        let (frame, wire) = encoded(seq, session, &m);
        match doc.get(name) {
            None => missing.push(format!("vector {name}\nframe: {}\nwire:  {}\n", hex(&frame), hex(&wire))),
            Some((f, w)) => {
                assert_eq!(*f, hex(&frame), "frame of {name}");
                assert_eq!(*w, hex(&wire), "wire bytes of {name}");
                // and they decode back
                let w = &wire[..wire.len() - 1];
                match &m {
                    Ok(c) => assert_eq!(
                        decode_command(w).unwrap(),
                        Frame {
                            seq,
                            session,
                            message: c.clone()
                        }
                    ),
                    Err(r) => assert_eq!(
                        decode_report(w).unwrap(),
                        Frame {
                            seq,
                            session,
                            message: r.clone()
                        }
                    ),
                }
            }
        }
    }
    assert!(missing.is_empty(), "vectors missing from docs/protocol.md:\n{}", missing.join("\n"));
    assert_eq!(doc.len(), vectors().len(), "docs/protocol.md has vectors the test does not know");
}

//! The fuzz suite: arbitrary bytes and mutated valid inputs fed to every
//! parser and line handler the console has. Each case must end in a valid
//! result or a clear error (a sentence, not a megabyte of what it was
//! given), never a panic, and in bounded time: a watchdog aborts the run,
//! naming the input, when one case takes more than 30 s.
//!
//! `make test` runs 256 cases a property (64 of a mutated recording, each
//! a whole recording read: 0.15 s in a debug build); `make soak` runs
//! `FUZZ_CASES` (20 000 by default) of each.
//!
//! The protocol decoder has its own million-frame suite
//! (`device/tests/protocol_fuzz.rs`).

use dissector_console::config::DeviceConfig;
use dissector_console::limits;
use dissector_console::session::read::messages_of;
use dissector_console::session::validation::parse_tracker;
use dissector_core::calibration::CalibrationFile;
use dissector_core::phantom::{DEFAULT_PHANTOM_TOML, Phantom};
use dissector_core::{IkSolver, Robot, config::DEFAULT_ROBOT_TOML};
use dissector_device::joystick::{JoystickReceiver, PairingKey};
use proptest::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

fn cases() -> u32 {
    std::env::var("FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(256)
}

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: cases(),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// Mutated recordings: `FUZZ_CASES` when given (`make soak`), else 64.
fn recording_config() -> ProptestConfig {
    ProptestConfig {
        cases: std::env::var("FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(64),
        ..config()
    }
}

/// The case running now (what the watchdog names) and how many finished.
static CURRENT: Mutex<String> = Mutex::new(String::new());
static FINISHED: AtomicU64 = AtomicU64::new(0);

/// Runs one case under the watchdog.
fn case<T>(what: &str, input: &dyn std::fmt::Debug, f: impl FnOnce() -> T) -> T {
    static WATCHDOG: OnceLock<()> = OnceLock::new();
    WATCHDOG.get_or_init(|| {
        std::thread::spawn(|| {
            let mut seen = u64::MAX;
            loop {
                std::thread::sleep(Duration::from_secs(30));
                let now = FINISHED.load(Ordering::SeqCst);
                let running = CURRENT.lock().map(|c| c.clone()).unwrap_or_default();
                if now == seen && !running.is_empty() {
                    eprintln!("fuzz: one case ran for more than 30 s (a hang): {running}");
                    std::process::abort();
                }
                seen = now;
            }
        });
    });
    let shown = format!("{what}: {}", limits::quote(&format!("{input:?}"), 2000));
    if let Ok(mut c) = CURRENT.lock() {
        *c = shown;
    }
    let r = f();
    FINISHED.fetch_add(1, Ordering::SeqCst);
    r
}

/// A clear error: a sentence, not an echo of a large input.
fn clear(e: &str) {
    assert!(!e.trim().is_empty(), "an empty error");
    assert!(e.len() <= 1500, "an error of {} bytes: {}", e.len(), limits::quote(e, 300));
}

/// Values a hostile file or line puts where a number goes.
const HOSTILE: &[&str] = &[
    "1e308",
    "-1e308",
    "1e400",
    "nan",
    "inf",
    "-inf",
    "1e-320",
    "-0",
    "0",
    "18446744073709551616",
    "-9223372036854775809",
    "4294967296",
    "\"x\"",
    "[]",
    "{}",
    "true",
    "\"€€€\"",
    "0x10",
    "1_000",
];

/// Text edits: (where, what) — a hostile value after an `=` or `:`, a
/// byte changed, a range cut out, a long run inserted.
#[derive(Debug, Clone)]
enum Edit {
    Value(usize, usize),
    Byte(usize, u8),
    Cut(usize, usize),
    Long(usize, usize),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(
        prop_oneof![
            (any::<usize>(), 0..HOSTILE.len()).prop_map(|(a, b)| Edit::Value(a, b)),
            (any::<usize>(), any::<u8>()).prop_map(|(a, b)| Edit::Byte(a, b)),
            (any::<usize>(), 0..64usize).prop_map(|(a, b)| Edit::Cut(a, b)),
            (any::<usize>(), 1..200_000usize).prop_map(|(a, b)| Edit::Long(a, b)),
        ],
        1..4,
    )
}

/// `text` with `edits` applied (as bytes: the result may not be UTF-8).
fn edited(text: &str, edits: &[Edit], sep: u8) -> Vec<u8> {
    let mut b = text.as_bytes().to_vec();
    for e in edits {
        if b.is_empty() {
            break;
        }
        match *e {
            Edit::Value(at, v) => {
                let seps: Vec<usize> = b.iter().enumerate().filter(|(_, c)| **c == sep).map(|(i, _)| i).collect();
                if seps.is_empty() {
                    continue;
                }
                let start = seps[at % seps.len()] + 1;
                let end = b[start..]
                    .iter()
                    .position(|&c| c == b'\n' || c == b',' || c == b'}')
                    .map_or(b.len(), |p| start + p);
                b.splice(start..end, format!(" {}", HOSTILE[v]).into_bytes());
            }
            Edit::Byte(at, v) => {
                let n = b.len();
                b[at % n] = v;
            }
            Edit::Cut(at, len) => {
                let n = b.len();
                let s = at % n;
                b.drain(s..(s + len).min(n));
            }
            Edit::Long(at, len) => {
                let n = b.len();
                b.splice(at % n..at % n, std::iter::repeat_n(b'7', len));
            }
        }
    }
    b
}

fn text_of(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

const DEVICE_TOML: &str = r#"[device]
transport = "udp"
udp = "127.0.0.1:5005"
calibration_dir = "/tmp/x"
[video]
source = "simulated"
rotation_deg = 10.0
zoom = 1.5
[video.simulated]
width_px = 320
height_px = 240
fov_deg = 90.0
[joystick]
listen = "127.0.0.1:5006"
device_id = 3
pairing_key = "0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a0a"
[sim]
serial = "SIM-0042"
seed = 7
power_on = "near"
"#;

/// A file the console's `args` write to the path that follows them, made
/// once for every test process (`support::shared_file`).
fn written_by_the_console(name: &str, args: &[&str]) -> std::path::PathBuf {
    crate::support::shared_file(name, |path| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dissector-console"))
            .args(args)
            .arg(path)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    })
}

/// A calibration file the wizard wrote (once per run).
fn calibration_text() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        let path = written_by_the_console("fuzz-calibration.toml", &["calibrate", "--sim", "--seed", "3", "--out"]);
        std::fs::read_to_string(&path).unwrap()
    })
}

/// A recording of the headless demo (once per run).
fn recording() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let path = written_by_the_console("fuzz-session.mcap", &["demo", "--headless", "--seconds", "0.3", "--record"]);
        std::fs::read(&path).unwrap()
    })
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn robot_descriptions(e in edits()) {
        let text = text_of(&edited(DEFAULT_ROBOT_TOML, &e, b'='));
        case("robot", &e, || match Robot::from_toml_str(&text) {
            Ok(r) => {
                // what loads is bounded and computable
                assert!(r.proximal.steerable_mm <= 500.0 && r.distal.steerable_mm <= 500.0);
                let mid = dissector_core::Joints::default();
                let p = r.forward(&mid).tip_in_base();
                assert!(p.iter().all(|x| x.is_finite()), "{p:?}");
            }
            Err(e) => clear(&e.to_string()),
        });
    }

    #[test]
    fn phantoms(e in edits()) {
        let text = text_of(&edited(DEFAULT_PHANTOM_TOML, &e, b'='));
        case("phantom", &e, || match Phantom::from_toml_str(&text) {
            Ok(p) => assert!(p.wall_clearance_mm(&nalgebra::Point3::origin()) > 0.0),
            Err(e) => clear(&e.to_string()),
        });
    }

    #[test]
    fn device_configurations(e in edits()) {
        let text = text_of(&edited(DEVICE_TOML, &e, b'='));
        case("device configuration", &e, || {
            if let Err(e) = DeviceConfig::from_toml_str("c.toml", &text) {
                clear(&e);
                // an error about the key never shows it (a cut that merges the
                // key's text into another field's value may show it there)
                assert!(!(e.contains("pairing_key") && e.contains("0a0a0a0a0a0a0a0a")), "the key in an error: {e}");
            }
        });
    }

    #[test]
    fn calibrations(e in edits()) {
        let text = text_of(&edited(calibration_text(), &e, b'='));
        case("calibration", &e, || match CalibrationFile::from_toml_str("c.toml", &text) {
            Ok(c) => {
                if let Err(e) = c.validate("c.toml") {
                    clear(&e.to_string());
                }
                if let Err(e) = c.check_plausible("c.toml", &Robot::default()) {
                    clear(&e.to_string());
                }
            }
            Err(e) => clear(&e.to_string()),
        });
    }

    #[test]
    fn arbitrary_text_as_every_toml_file(b in prop::collection::vec(any::<u8>(), 0..512)) {
        let text = text_of(&b);
        case("toml", &b, || {
            if let Err(e) = Robot::from_toml_str(&text) { clear(&e.to_string()) }
            if let Err(e) = Phantom::from_toml_str(&text) { clear(&e.to_string()) }
            if let Err(e) = DeviceConfig::from_toml_str("c.toml", &text) { clear(&e) }
            if let Err(e) = CalibrationFile::from_toml_str("c.toml", &text) { clear(&e.to_string()) }
        });
    }

    #[test]
    fn tracker_files(e in edits(), rows in 1..60usize) {
        let mut csv = String::from("timestamp,x,y,z,quality\n");
        for k in 0..rows {
            csv.push_str(&format!("{},{},{},40,0.1\n", 0.01 * k as f64, k, -(k as f64)));
        }
        let text = text_of(&edited(&csv, &e, b','));
        case("tracker", &e, || match parse_tracker("t.csv", &text) {
            Ok((samples, _)) => {
                assert!(!samples.is_empty());
                for w in samples.windows(2) {
                    assert!(w[1].t_s > w[0].t_s, "times increase");
                }
                for s in &samples {
                    assert!(s.t_s.is_finite() && s.p.iter().all(|v| v.is_finite() && v.abs() <= dissector_console::session::validation::TRACKER_COORD_LIMIT_MM));
                }
            }
            Err(e) => clear(&e),
        });
    }

    #[test]
    fn arbitrary_bytes_as_a_recording(tail in prop::collection::vec(any::<u8>(), 0..256)) {
        let mut b = b"\x89MCAP0\r\n".to_vec();
        b.extend_from_slice(&tail);
        case("recording bytes", &tail, || {
            if let Err(e) = messages_of("r.mcap", &b) {
                clear(&e);
            }
        });
    }

    #[test]
    fn kinematics_lines(e in edits(), ik in any::<bool>()) {
        let line = if ik {
            r#"{"p":[10.0,0.5,40.0],"z":[0.1,0.0,1.0],"seed":{"q_p":1.0,"d_p":0.5,"phi_p":0.1,"q_d":2.0,"d_d":0.2,"phi_d":0.3}}"#
        } else {
            r#"{"q_p":1.0,"d_p":0.5,"phi_p":0.1,"q_d":2.0,"d_d":0.2,"phi_d":0.3}"#
        };
        let text = text_of(&edited(line, &e, b':'));
        let robot = Robot::default();
        case("kin line", &text, || {
            let r = if ik {
                let solver = IkSolver::new(&robot);
                dissector_console::cli::kin::ik_line(&solver, &mut None, &text)
            } else {
                dissector_console::cli::kin::fk_line(&robot, &text)
            };
            match r {
                Ok(v) => {
                    // every number of an answer is finite (JSON has no NaN:
                    // a non-finite one would print as null); only the
                    // condition number may be null, at a rank loss, and the
                    // direction error when no direction was asked for
                    let mut doc = v.clone();
                    if let Some(j) = doc.get_mut("jacobian") {
                        j["condition"] = serde_json::json!(0);
                    }
                    if doc.get("z_err").is_some_and(serde_json::Value::is_null) && !text.contains("\"z\"") {
                        doc["z_err"] = serde_json::json!(0);
                    }
                    assert!(!doc.to_string().contains("null"), "{v}");
                }
                Err(e) => clear(&e),
            }
        });
    }

    #[test]
    fn fk_and_ik_of_any_numbers(v in prop::array::uniform6(prop_oneof![
        -1e4..1e4f64, any::<f64>(), Just(f64::NAN), Just(1e308), Just(-1e-320)
    ]), t in prop::array::uniform3(prop_oneof![-200.0..200.0f64, any::<f64>()])) {
        let robot = Robot::default();
        let joints = dissector_core::Joints::from_vector(&nalgebra::Vector6::from(v));
        let line = serde_json::json!({
            "q_p": v[0], "d_p": v[1], "phi_p": v[2], "q_d": v[3], "d_d": v[4], "phi_d": v[5]
        });
        case("fk/ik", &(v, t), || {
            if let Err(e) = dissector_console::cli::kin::fk_line(&robot, &line.to_string()) {
                clear(&e);
            }
            let solver = IkSolver::new(&robot);
            let target = dissector_core::IkTarget {
                tip_in_base: nalgebra::Point3::from(t),
                z_in_base: None,
            };
            let s = solver.solve(&target, Some(&joints));
            assert!(s.joints.first_non_finite().is_none(), "{s:?}");
            assert!(s.iterations <= 10_000, "{s:?}");
        });
    }

    #[test]
    fn joystick_packets(b in prop::collection::vec(any::<u8>(), 0..128), flip in any::<(usize, u8)>()) {
        let key = PairingKey([7; 32]);
        let mut rx = JoystickReceiver::new(key.clone(), 1, None);
        let good = dissector_device::joystick::encode(&key, 1, 5, &dissector_device::joystick::JoystickState {
            x: 0.5, y: -0.5, segment: dissector_device::joystick::SegmentSwitch::Distal, buttons: 1,
        });
        let mut bad = good.to_vec();
        let n = bad.len();
        bad[flip.0 % n] ^= flip.1.max(1);
        case("joystick packet", &b, || {
            for p in [&b[..], &bad[..]] {
                if let Ok(s) = rx.accept(1, p) {
                    panic!("a forged packet was taken: {s:?}");
                }
            }
            let s = rx.accept(2, &good).expect("the genuine packet");
            assert!((-1.0..=1.0).contains(&s.x) && (-1.0..=1.0).contains(&s.y));
        });
    }

    #[test]
    fn lines_of_any_bytes(b in prop::collection::vec(prop_oneof![any::<u8>(), Just(b'\n'), Just(b'\r')], 0..2000), max in 1..64usize) {
        case("lines", &b, || {
            let mut total = 0;
            let mut ended = false;
            for l in limits::lines_of_at_most(&b[..], max) {
                assert!(!ended, "nothing after an error that ends the input");
                match l {
                    Ok(s) => {
                        assert!(s.len() <= max && !s.contains('\n'));
                        total += s.len();
                    }
                    Err(e) => {
                        clear(&e.to_string());
                        ended = e.ends_input();
                    }
                }
            }
            assert!(total <= b.len());
        });
    }

    #[test]
    fn pairing_keys(s in "\\PC{0,80}") {
        case("pairing key", &s, || match PairingKey::from_hex(&s) {
            Ok(_) => assert!(s.trim().len() == 64 && s.trim().chars().all(|c| c.is_ascii_hexdigit())),
            Err(e) => clear(&e),
        });
    }
}

proptest! {
    #![proptest_config(recording_config())]

    #[test]
    fn recordings(e in prop::collection::vec((any::<usize>(), any::<u8>(), 0..4u8), 1..6)) {
        let mut b = recording().to_vec();
        for &(at, v, how) in &e {
            let n = b.len();
            match how {
                0 => b[at % n] = v,
                1 => b.truncate((at % n).max(8)),
                // a length field (opcode, then u64) made huge
                2 => {
                    let i = (at % (n - 9)).max(8);
                    b[i + 1..i + 9].copy_from_slice(&(u64::MAX - u64::from(v)).to_le_bytes());
                }
                _ => {
                    let i = at % n;
                    b.splice(i..i, std::iter::repeat_n(v, 64));
                }
            }
        }
        case("recording", &e, || {
            if let Err(e) = messages_of("r.mcap", &b) {
                clear(&e);
            }
        });
    }
}

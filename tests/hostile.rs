//! Hostile inputs against the real binary: each gets a clear error and a
//! non-zero exit (or a correct answer), never a panic, a hang or a growing
//! heap. Every run is watched: killed after a deadline (a hang fails the
//! test), its peak memory read by `wait4` (must stay under 100 MB).

// wait4(2) is the one call that gives a child's own peak memory, and kill(2)
// of that child the deadline; std has neither, and rustix has no wait4.
#![allow(unsafe_code)]

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_dissector-console")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dissector-hostile-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// What one run did.
#[derive(Debug)]
struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
    peak_mb: f64,
}

/// Where stdin comes from.
enum Input<'a> {
    Nothing,
    Bytes(&'a [u8]),
    File(&'a Path),
}

const DEADLINE: Duration = Duration::from_secs(60);
const MEMORY_MB: f64 = 100.0;

/// Runs the binary with `args` and `input`, under the deadline, and
/// checks what every hostile input must give: no panic, no hang, memory
/// under the limit, a non-zero exit unless `ok` says it may succeed.
fn run(args: &[&str], input: Input<'_>) -> Run {
    let mut cmd = Command::new(bin());
    cmd.args(args)
        .env("XDG_RUNTIME_DIR", std::env::temp_dir())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    match input {
        Input::Nothing => cmd.stdin(Stdio::null()),
        Input::Bytes(_) => cmd.stdin(Stdio::piped()),
        Input::File(p) => cmd.stdin(std::fs::File::open(p).unwrap()),
    };
    // reaped by wait4 below, which std's wait cannot replace (it gives no rusage)
    #[allow(clippy::zombie_processes)]
    let mut child = cmd.spawn().unwrap();
    let pid = child.id() as libc::pid_t;
    if let Input::Bytes(b) = input {
        let mut stdin = child.stdin.take().unwrap();
        let b = b.to_vec();
        // the child may stop reading (and close) early: ignore a broken pipe
        std::thread::spawn(move || {
            let _ = stdin.write_all(&b);
        });
    }
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let read_out = std::thread::spawn(move || {
        let mut s = Vec::new();
        let _ = std::io::Read::read_to_end(&mut out, &mut s);
        s
    });
    let read_err = std::thread::spawn(move || {
        let mut s = Vec::new();
        let _ = std::io::Read::read_to_end(&mut err, &mut s);
        s
    });
    // the deadline: a run still going is killed (and the test fails below)
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watch = {
        let done = done.clone();
        std::thread::spawn(move || {
            let end = Instant::now() + DEADLINE;
            while Instant::now() < end {
                if done.load(std::sync::atomic::Ordering::SeqCst) {
                    return false;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            // SAFETY: kill(2) on our own child's pid, not yet reaped
            unsafe { libc::kill(pid, libc::SIGKILL) };
            true
        })
    };
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value to be filled
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: wait4 on our own child, with pointers to live locals
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(r, pid, "wait4");
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    let killed = watch.join().unwrap();
    let code = libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status));
    let run = Run {
        code,
        stdout: String::from_utf8_lossy(&read_out.join().unwrap()).into_owned(),
        stderr: String::from_utf8_lossy(&read_err.join().unwrap()).into_owned(),
        peak_mb: usage.ru_maxrss as f64 / 1024.0,
    };
    assert!(!killed, "{args:?}: still running after {DEADLINE:?} (a hang)");
    assert!(code.is_some(), "{args:?}: ended by a signal: {run:?}");
    assert!(
        !run.stderr.contains("panicked") && !run.stdout.contains("panicked"),
        "{args:?}: a panic: {}",
        run.stderr
    );
    assert!(run.peak_mb < MEMORY_MB, "{args:?}: {:.0} MB at its peak", run.peak_mb);
    // no message repeats a megabyte of what it was given
    assert!(run.stderr.len() < 4000, "{args:?}: {} bytes of stderr", run.stderr.len());
    run
}

/// A run that must fail with a message containing every one of `says`.
fn refused(args: &[&str], input: Input<'_>, says: &[&str]) -> Run {
    let r = run(args, input);
    assert!(r.code.is_some_and(|c| c != 0), "{args:?}: exit {:?}: {r:?}", r.code);
    let all = format!("{}{}", r.stdout, r.stderr);
    for s in says {
        assert!(all.contains(s), "{args:?}: says {all:?}, not {s:?}");
    }
    r
}

fn key_hex() -> String {
    "0a".repeat(32)
}

#[test]
fn pairing_keys_of_any_characters_are_refused_without_repeating_them() {
    let euro = "€".repeat(21) + "a";
    refused(
        &["joystick-sim", "--target", "127.0.0.1:16045", "--key", &euro],
        Input::Nothing,
        &["64 hex digits", "22 characters"],
    );
    let plus = "+f".repeat(32);
    refused(
        &["joystick-sim", "--target", "127.0.0.1:16045", "--key", &plus],
        Input::Nothing,
        &["not a hex digit"],
    );
    // in a console's configuration; the key is never printed
    let dir = tmp("key");
    for key in [euro.as_str(), plus.as_str(), "zz", ""] {
        let cfg = dir.join("c.toml");
        std::fs::write(
            &cfg,
            format!("[device]\ntransport = \"sim\"\n[joystick]\nlisten = \"127.0.0.1:0\"\ndevice_id = 1\npairing_key = \"{key}\"\n"),
        )
        .unwrap();
        let r = refused(
            &["demo", "--headless", "--seconds", "0.1", "--config", cfg.to_str().unwrap()],
            Input::Nothing,
            &["joystick.pairing_key"],
        );
        assert!(key.is_empty() || !r.stderr.contains(key), "{}", r.stderr);
    }
}

/// An MCAP file of the magic and one record whose length is `len`.
fn mcap_with_length(path: &Path, opcode: u8, len: u64) {
    let mut b = b"\x89MCAP0\r\n".to_vec();
    b.push(opcode);
    b.extend_from_slice(&len.to_le_bytes());
    b.extend_from_slice(b"xx");
    std::fs::write(path, b).unwrap();
}

#[test]
fn recordings_with_impossible_lengths_are_refused() {
    let dir = tmp("mcap");
    let good = dir.join("good.mcap");
    let r = run(
        &["demo", "--headless", "--seconds", "0.5", "--record", good.to_str().unwrap()],
        Input::Nothing,
    );
    assert_eq!(r.code, Some(0), "{r:?}");
    let tracker = dir.join("t.csv");
    std::fs::write(&tracker, "timestamp,x,y,z\n0.1,0,0,40\n0.2,0,0,40\n").unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let mut cases: Vec<(String, Vec<u8>)> = Vec::new();
    for (op, len) in [(0x01u8, u64::MAX), (0x01, u64::MAX - 8), (0x06, 1 << 62), (0x02, 0), (0x06, 3)] {
        let p = dir.join("x.mcap");
        mcap_with_length(&p, op, len);
        cases.push((format!("op {op:#x} length {len}"), std::fs::read(&p).unwrap()));
    }
    // the good file with one length of each record set near 2^64 in turn
    // (walk the records: opcode, u64 length, body)
    let mut at = 8;
    let mut k = 0;
    while at + 9 <= bytes.len() && k < 12 {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        let mut bad = bytes.clone();
        bad[at + 1..at + 9].copy_from_slice(&(u64::MAX - 3).to_le_bytes());
        cases.push((format!("record {k} at {at} (op {:#x})", bytes[at]), bad));
        at += 9 + len;
        k += 1;
    }
    for (what, b) in cases {
        let p = dir.join("bad.mcap");
        std::fs::write(&p, &b).unwrap();
        // no panic, no hang, bounded memory (what a damaged file is reported
        // as is the recording's own concern)
        let v = run(
            &[
                "validate",
                "--recording",
                p.to_str().unwrap(),
                "--tracker",
                tracker.to_str().unwrap(),
            ],
            Input::Nothing,
        );
        assert!(v.code.is_some(), "{what}: {v:?}");
        // the replay: a file with no ticks is refused before any window
        // opens; one whose damage comes after its first ticks would open
        // the window, which this test cannot look at, so only the first
        // kind is run
        if !b.windows(13).any(|w| w == b"/control/tick") {
            refused(&["--replay", p.to_str().unwrap()], Input::Nothing, &["bad.mcap"]);
        }
    }
    refused(&["--replay", dir.join("x.mcap").to_str().unwrap()], Input::Nothing, &["x.mcap"]);
}

#[test]
fn numbers_beyond_their_range_are_refused_quoting_the_value_given() {
    let r = refused(&["demo", "--headless", "--seconds", "1e300"], Input::Nothing, &["1e300", "86400"]);
    assert!(!r.stderr.contains("00000000000000000000"), "{}", r.stderr);
    for bad in ["nan", "inf", "-1", "0"] {
        refused(&["demo", "--headless", "--seconds", bad], Input::Nothing, &["--seconds"]);
    }
    refused(&["demo", "--headless", "--rate-hz", "1e9"], Input::Nothing, &["--rate-hz"]);
    refused(
        &["validate", "--recording", "x", "--tracker", "y", "--max-offset-s", "nan"],
        Input::Nothing,
        &["nan", "finite"],
    );
    refused(&["calibrate", "--sim", "--eye-error-deg", "inf"], Input::Nothing, &["finite"]);
    refused(
        &["joystick-sim", "--target", "127.0.0.1:1", "--key", &key_hex(), "--rate-hz", "0"],
        Input::Nothing,
        &["--rate-hz"],
    );
}

fn kin(sub: &str, lines: &str) -> Run {
    run(&["kin", sub], Input::Bytes(lines.as_bytes()))
}

#[test]
fn kinematics_of_impossible_joints_and_targets_says_so() {
    // each line answered with an error, in bounded time, exit 1
    for line in [
        r#"{"q_p":0,"d_p":0,"phi_p":0,"q_d":-1e300,"d_d":0,"phi_d":0}"#,
        r#"{"q_p":1e308,"d_p":1e308,"phi_p":1e308,"q_d":1e308,"d_d":1e308,"phi_d":1e308}"#,
        r#"{"q_p":0,"d_p":0,"phi_p":1e20,"q_d":0,"d_d":0,"phi_d":0}"#,
        r#"{"q_p":0,"d_p":0,"phi_p":0,"q_d":0,"d_d":-1e5,"phi_d":0}"#,
        r#"{"q_p":1e400,"d_p":0,"phi_p":0,"q_d":0,"d_d":0,"phi_d":0}"#,
    ] {
        let r = kin("fk", &format!("{line}\n{line}\n"));
        assert_eq!(r.code, Some(1), "{line}: {r:?}");
        assert_eq!(r.stdout.lines().count(), 2, "{line}: every line answered: {}", r.stdout);
        assert!(!r.stdout.contains("null"), "{line}: {}", r.stdout);
        for l in r.stdout.lines() {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            assert!(v["error"].is_string(), "{line}: {l}");
        }
    }
    // a huge joint then a good one: the good one is still answered
    let r = kin(
        "fk",
        "{\"q_p\":0,\"d_p\":0,\"phi_p\":0,\"q_d\":-1e300,\"d_d\":0,\"phi_d\":0}\n{\"q_p\":1,\"d_p\":0,\"phi_p\":0,\"q_d\":0,\"d_d\":0,\"phi_d\":0}\n",
    );
    let last: serde_json::Value = serde_json::from_str(r.stdout.lines().nth(1).unwrap()).unwrap();
    assert!(last["p"][2].as_f64().unwrap() > 1.0, "{last}");
    for line in [
        r#"{"p":[1e300,0,0]}"#,
        r#"{"p":[10,0,40],"z":[0,0,0]}"#,
        r#"{"p":[10,0,40],"seed":{"q_p":0,"d_p":0,"phi_p":1e300,"q_d":0,"d_d":0,"phi_d":0}}"#,
    ] {
        let r = kin("ik", &format!("{line}\n"));
        assert_eq!(r.code, Some(1), "{line}: {r:?}");
    }
    // a huge direction is a direction: the same answer as its unit vector
    let big = kin("ik", "{\"p\":[10,0,40],\"z\":[1e200,1e200,0]}\n");
    let unit = kin("ik", "{\"p\":[10,0,40],\"z\":[1,1,0]}\n");
    let (b, u): (serde_json::Value, serde_json::Value) = (
        serde_json::from_str(&big.stdout).unwrap(),
        serde_json::from_str(&unit.stdout).unwrap(),
    );
    assert_eq!(b["joints"], u["joints"], "{b} {u}");
    assert_eq!(b["z_err"], u["z_err"]);
}

#[test]
fn the_workspace_refuses_work_beyond_its_budget_naming_the_value_given() {
    refused(
        &["kin", "workspace", "--samples", "512"],
        Input::Nothing,
        &["512", "allowed 2 ... 20"],
    );
    let r = refused(&["kin", "workspace", "--cell-mm", "0.01"], Input::Nothing, &["cell_mm = 0.01 "]);
    assert!(!r.stderr.contains("cell_mm = 0.005"), "{}", r.stderr);
    for bad in ["nan", "-1", "0"] {
        refused(&["kin", "workspace", "--cell-mm", bad], Input::Nothing, &[]);
    }
    // a robot description far beyond this family: refused at load
    let dir = tmp("robot");
    let text = dissector_core::config::DEFAULT_ROBOT_TOML;
    // the first `key = number` given another number
    let with = |key: &str, value: &str| {
        let at = text.find(&format!("{key} = ")).unwrap_or_else(|| panic!("{key}")) + key.len() + 3;
        let end = at + text[at..].find([',', '}', '\n', ' ']).unwrap();
        format!("{}{value}{}", &text[..at], &text[end..])
    };
    for (field, value) in [
        ("steerable_mm", "1e6"),
        ("od_mm", "1e300"),
        ("gear_ratio", "1e300"),
        ("thread_pitch_mm", "1e9"),
        ("compliant_mm", "1e300"),
    ] {
        let p = dir.join("robot.toml");
        std::fs::write(&p, with(field, value)).unwrap();
        let r = refused(&["kin", "workspace", "--config", p.to_str().unwrap()], Input::Nothing, &[field]);
        assert!(r.stderr.len() < 500, "{}", r.stderr);
    }
}

#[test]
fn endless_or_special_files_are_refused_in_bounded_memory() {
    let dir = tmp("special");
    let fifo = dir.join("fifo");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let zero = Path::new("/dev/zero");
    let r = run(&["kin", "fk"], Input::File(zero));
    assert_eq!(r.code, Some(1));
    assert!(r.stdout.contains("longer than 1 MiB"), "{}", r.stdout);
    let r = run(&["kin", "ik"], Input::File(zero));
    assert_eq!(r.code, Some(1));
    let csv = dir.join("t.csv");
    std::fs::write(&csv, "timestamp,x,y,z\n0,0,0,0\n").unwrap();
    for special in [zero, fifo.as_path(), Path::new("/tmp"), Path::new("/dev/null")] {
        let s = special.to_str().unwrap();
        refused(&["--config", s], Input::Nothing, &[s]);
        refused(&["--replay", s], Input::Nothing, &[s]);
        refused(
            &["validate", "--recording", s, "--tracker", csv.to_str().unwrap()],
            Input::Nothing,
            &[s],
        );
        refused(&["kin", "fk", "--config", s], Input::Nothing, &[s]);
        let cfg = dir.join("c.toml");
        std::fs::write(&cfg, format!("[device]\ntransport = \"sim\"\n[video]\nphantom = \"{s}\"\n")).unwrap();
        refused(
            &["demo", "--headless", "--seconds", "0.1", "--config", cfg.to_str().unwrap()],
            Input::Nothing,
            &["video.phantom", s],
        );
    }
    // a tracker that never ends
    let rec = dir.join("r.mcap");
    assert_eq!(
        run(
            &["demo", "--headless", "--seconds", "0.3", "--record", rec.to_str().unwrap()],
            Input::Nothing
        )
        .code,
        Some(0)
    );
    for special in [zero, fifo.as_path()] {
        let s = special.to_str().unwrap();
        refused(
            &["validate", "--recording", rec.to_str().unwrap(), "--tracker", s],
            Input::Nothing,
            &[s],
        );
    }
    // a regular file too large for its kind
    let big = dir.join("big.toml");
    let f = std::fs::File::create(&big).unwrap();
    f.set_len(2 << 20).unwrap();
    refused(&["--config", big.to_str().unwrap()], Input::Nothing, &["larger than 1 MiB"]);
}

#[test]
fn a_toml_error_on_a_ten_megabyte_line_is_said_in_one_short_sentence() {
    let dir = tmp("toml");
    let long = format!("[device]\ntransport = \"{}\n", "x".repeat(10 << 20));
    // over the configuration's size limit: refused by size
    let p = dir.join("c.toml");
    std::fs::write(&p, &long).unwrap();
    refused(&["--config", p.to_str().unwrap()], Input::Nothing, &["larger than"]);
    // under it, but one line of 900 kB: line and column, not the line
    let line = format!(
        "[device]\ntransport = \"sim\"\n[video]\nrotation_deg = \"{}\"\n",
        "y".repeat(900_000)
    );
    std::fs::write(&p, &line).unwrap();
    let r = refused(&["--config", p.to_str().unwrap()], Input::Nothing, &["line 4"]);
    assert!(r.stderr.len() < 600, "{}", r.stderr);
    let r = refused(
        &["kin", "fk", "--config", p.to_str().unwrap()],
        Input::Nothing,
        &["robot description"],
    );
    assert!(r.stderr.len() < 600);
}

#[test]
fn a_line_that_is_not_text_is_reported_not_the_end_of_input() {
    let r = run(
        &["joystick-sim", "--target", "127.0.0.1:16045", "--key", &key_hex()],
        Input::Bytes(b"\xff\xfe\n{\"x\":0.1}\n"),
    );
    assert_eq!(r.code, Some(1), "{r:?}");
    assert!(r.stderr.contains("line 1: not UTF-8"), "{}", r.stderr);
    let r = run(
        &["joystick-sim", "--target", "127.0.0.1:16045", "--key", &key_hex()],
        Input::Bytes(b"{\"x\":0.1,\"hold_ms\":18446744073709551615}\n"),
    );
    assert_eq!(r.code, Some(1), "{r:?}");
    assert!(r.stderr.contains("hold_ms"), "{}", r.stderr);
    let r = kin("fk", "\u{0}\u{0}\n\u{ff}\n");
    assert_eq!(r.code, Some(1));
    let mut bad = b"\xc3\x28\n".to_vec();
    bad.extend_from_slice(br#"{"q_p":1,"d_p":0,"phi_p":0,"q_d":0,"d_d":0,"phi_d":0}"#);
    bad.push(b'\n');
    let r = run(&["kin", "fk"], Input::Bytes(&bad));
    assert_eq!(r.code, Some(1));
    assert_eq!(r.stdout.lines().count(), 2, "{}", r.stdout);
    assert!(r.stdout.lines().next().unwrap().contains("not UTF-8"));
}

#[test]
fn tracker_files_that_cannot_be_right_are_refused_naming_the_line() {
    let dir = tmp("tracker");
    let rec = dir.join("r.mcap");
    assert_eq!(
        run(
            &["demo", "--headless", "--seconds", "0.5", "--record", rec.to_str().unwrap()],
            Input::Nothing
        )
        .code,
        Some(0)
    );
    let mut rows = String::from("timestamp,x,y,z\n");
    for k in 0..50 {
        rows.push_str(&format!("{},{},0,40\n", 0.01 * f64::from(k), 0.1 * f64::from(k)));
    }
    for (what, text, says) in [
        ("huge coordinate", rows.replacen("0,0,40", "1e308,0,40", 1), "line 2"),
        ("beyond reach", rows.replacen("0,0,40", "2e7,0,40", 1), "line 2"),
        (
            "one timestamp",
            {
                let mut t = String::from("timestamp,x,y,z\n");
                for _ in 0..150 {
                    t.push_str("1.0,0,0,40\n");
                }
                t
            },
            "line 3",
        ),
        ("time going back", rows.replacen("0.03,", "0.001,", 1), "line 5"),
        ("infinite time", rows.replacen("0.02,", "1e400,", 1), "line 4"),
        ("no header", "1,2,3\n".to_owned(), "header"),
        ("long header", format!("{}\n1,2,3,4\n", "h".repeat(100_000)), "header"),
    ] {
        let p = dir.join("t.csv");
        std::fs::write(&p, &text).unwrap();
        let r = refused(
            &["validate", "--recording", rec.to_str().unwrap(), "--tracker", p.to_str().unwrap()],
            Input::Nothing,
            &[says],
        );
        assert!(r.stderr.len() < 600, "{what}: {}", r.stderr);
    }
}

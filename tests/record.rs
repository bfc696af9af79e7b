//! Session recording, read back by an independent MCAP reader (the `mcap`
//! Python package; `make test` installs it): channels, schemas, message
//! counts, monotonic times; and a recorder killed with SIGKILL leaves a file
//! that reader opens, missing at most the last second; one ended by SIGTERM
//! is finished (its summary written), as is one whose display vanishes.

use crate::support::mcap_bytes;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_dissector-console")
}

fn read(path: &Path) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/read_mcap.py");
    let out = Command::new("python3").arg(script).arg(path).output().expect("python3 runs");
    assert!(
        out.status.success(),
        "the mcap reader failed (make test installs the mcap package): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// A finished recording, read by the public reader: no error, and its
/// summary and its messages both count the `written` the console said.
fn read_finished(path: &Path, written: u64) -> serde_json::Value {
    let r = read(path);
    assert!(r["error"].is_null(), "{r}");
    assert_eq!(
        r["summary_message_count"].as_u64(),
        Some(written),
        "the summary counts every message: {r}"
    );
    assert_eq!(count_all(&r["channels"]), written);
    r
}

/// The count of the console's "N messages recorded in FILE" line: the
/// recording was finished and said.
fn said_recorded(stderr: &str) -> u64 {
    stderr
        .lines()
        .find_map(|l| {
            l.strip_prefix("dissector-console: ")?
                .split_once(" messages recorded in ")?
                .0
                .parse()
                .ok()
        })
        .unwrap_or_else(|| panic!("the recording was finished and said: {stderr}"))
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("dissector-record-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn a_headless_demo_recording_reads_back_with_every_channel() {
    let dir = tmp("full");
    let out = Command::new(bin())
        .args(["demo", "--headless", "--seconds", "2", "--record"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let path = std::path::PathBuf::from(doc["recording"]["path"].as_str().expect("the recording's path"));
    let name = path.file_name().unwrap().to_string_lossy().to_string();
    assert!(name.starts_with("dissector-20") && name.ends_with("-SIM-DEMO.mcap"), "{name}");
    let r = read(&path);
    assert!(r["error"].is_null(), "{r}");
    let ch = &r["channels"];
    for (topic, schema) in [
        ("/control/tick", "dissector.ControlTick"),
        ("/input", "dissector.Input"),
        ("/log", "dissector.Log"),
        ("/control/stats", "dissector.LoopStats"),
    ] {
        assert_eq!(ch[topic]["schema"], schema, "{r}");
        assert_eq!(ch[topic]["encoding"], "json");
        assert_eq!(ch[topic]["monotonic"], true, "{topic}");
        assert!(ch[topic]["count"].as_u64().unwrap() > 0, "{topic}");
    }
    assert_eq!(r["schemas"]["dissector.ControlTick"], "jsonschema");
    // Every tick the loop ran is in the file: at least as many as the loop
    // had counted at its last snapshot (it ran a few more after), and the
    // recorder dropped none. (The loop's rate is the real-time check's
    // business, `make rtcheck`, not a count against the wall clock here.)
    let ticks = ch["/control/tick"]["count"].as_u64().unwrap();
    let loop_ticks = doc["ticks"].as_u64().expect("the loop's tick count");
    assert!(loop_ticks > 1000, "the loop ran: {doc}");
    assert!(ticks >= loop_ticks, "{ticks} ticks recorded, {loop_ticks} run");
    assert_eq!(doc["recording"]["dropped"], 0, "{doc}");
    assert_eq!(
        doc["recording"]["messages"].as_u64().unwrap(),
        count_all(ch),
        "every message written is read"
    );
    assert_eq!(r["metadata"]["session"]["unit_serial"], "SIM-DEMO");
    // zstd chunks, and log times in UTC nanoseconds (after 2026-01-01)
    assert_eq!(r["chunk_compression"], serde_json::json!(["zstd"]), "{r}");
    let first_ns = ch["/control/tick"]["first_ns"].as_u64().unwrap();
    assert!(first_ns > 1_767_225_600_000_000_000, "{first_ns}");
    let epoch: u64 = r["metadata"]["session"]["clock_epoch_unix_ns"].as_str().unwrap().parse().unwrap();
    assert!(first_ns >= epoch && first_ns - epoch < 120_000_000_000, "{first_ns} {epoch}");
    // the second half is in tip mode: those ticks carry the IK's status and
    // timing, the segment-mode ones none
    let ticks: Vec<serde_json::Value> = dissector_console::session::read::read_messages(&path)
        .unwrap()
        .into_iter()
        .filter(|(topic, _, _)| topic == "/control/tick")
        .map(|(_, _, v)| v)
        .collect();
    let tip: Vec<_> = ticks.iter().filter(|t| t["mode"] == "tip").collect();
    assert!(tip.len() > 500, "{} tip-mode ticks", tip.len());
    for t in &tip {
        assert!(t["ik_us"].as_f64().is_some_and(|us| us > 0.0), "{t}");
        assert!(t["ik_iterations"].as_u64().is_some(), "{t}");
    }
    assert!(ticks.iter().filter(|t| t["mode"] == "segment").all(|t| t["ik_us"].is_null()));
    assert!(doc["ik_solve_us"]["p99"].as_f64().unwrap() > 0.0, "{doc}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A minute-long headless demo recording into `path`, started now.
fn recording_demo(path: &Path, stdout: std::process::Stdio) -> std::process::Child {
    Command::new(bin())
        .args(["demo", "--headless", "--seconds", "60", "--record"])
        .arg(path)
        .stdout(stdout)
        .spawn()
        .unwrap()
}

fn count_all(ch: &serde_json::Value) -> u64 {
    ch.as_object().unwrap().values().map(|c| c["count"].as_u64().unwrap()).sum()
}

#[test]
fn a_recorder_killed_mid_session_leaves_a_readable_file_missing_at_most_half_a_second() {
    let dir = tmp("killed");
    // killed at four points 0.2 s apart: whatever the phase of the
    // flushes, a period of a second would lose more than 0.6 s in one of
    // them (the four cover 0.6 s of its phase)
    // at 100 Hz the data fills a 256 KiB chunk in seconds, so what reaches
    // the disk is the flushes' doing (at 1 kHz full chunks would be written
    // more often than the flushes)
    for (k, after_ms) in [2000u64, 2200, 2400, 2600].into_iter().enumerate() {
        let path = dir.join(format!("killed-{k}.mcap"));
        let mut child = Command::new(bin())
            .args(["demo", "--headless", "--seconds", "60", "--rate-hz", "100", "--record"])
            .arg(&path)
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(after_ms));
        // SIGKILL: no destructor, no footer; the wall clock when it lands
        child.kill().unwrap();
        let killed_unix_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64;
        child.wait().unwrap();
        let r = read(&path);
        let tick = &r["channels"]["/control/tick"];
        // log times are UTC nanoseconds: the kill and the last recorded
        // tick on the same time line
        let last_ns = tick["last_ns"].as_u64().unwrap();
        let lost_s = killed_unix_ns.saturating_sub(last_ns) as f64 * 1e-9;
        // the README's claim: flushed twice a second, so at most the last
        // half second is lost (and 0.1 s for the kill to land and the
        // recorder's poll)
        assert!(lost_s <= 0.6, "killed after {after_ms} ms: {lost_s:.3} s lost: {r}");
        eprintln!("killed after {after_ms} ms: the last {lost_s:.3} s lost");
        assert_eq!(tick["monotonic"], true);
        assert!(tick["count"].as_u64().unwrap() > 50);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_session_ended_by_sigterm_finishes_its_recording() {
    let dir = tmp("sigterm");
    let path = dir.join("term.mcap");
    let child = recording_demo(&path, std::process::Stdio::piped());
    std::thread::sleep(Duration::from_secs(2));
    let sent = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(sent.success());
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "a SIGTERM ends the session normally: {:?}", out.status);
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["stopped_by_signal"], true, "{doc}");
    assert!(doc["ran_s"].as_f64().unwrap() < 10.0, "{doc}");
    let written = doc["recording"]["messages"].as_u64().expect("the recording was finished");
    read_finished(&path, written);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The console window under Xvfb, whose X server is killed 6 s in: the
/// console ends the session (the control loop stopped), finishes its
/// recording, says what happened in one plain message and exits with 1.
#[cfg(target_os = "linux")]
#[test]
fn a_display_that_vanishes_ends_the_session_with_its_recording_finished() {
    if Command::new("xvfb-run").arg("--help").output().is_err() {
        panic!("xvfb-run is missing (make test installs it: scripts/ensure-deps.sh)");
    }
    let dir = tmp("display");
    let runtime = dir.join("xdg");
    std::fs::create_dir_all(&runtime).unwrap();
    // the X server's pid is in its lock file
    let script = format!(
        "'{}' --demo --record-dir '{}' & P=$!; sleep 6; kill $(cat /tmp/.X${{DISPLAY#:}}-lock); wait $P; echo \"exit=$?\"",
        bin(),
        dir.display()
    );
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1280x800x24 -nolisten tcp", "sh", "-c", &script])
        .env("XDG_RUNTIME_DIR", &runtime)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stdout.contains("exit=1"), "the console exits with 1: {stdout} {stderr}");
    assert!(stderr.contains("the window system failed under the console window"), "{stderr}");
    assert!(!stderr.contains("panicked"), "said in plain words, no panic message: {stderr}");
    let written = said_recorded(&stderr);
    let path = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("a recording");
    let r = read(&path);
    assert!(r["error"].is_null(), "{r}");
    assert_eq!(r["summary_message_count"].as_u64(), Some(written), "{r}");
    assert!(written > 1000, "the session ran: {written} messages");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The other way a display goes away: inside an Xlib call, where Xlib's
/// default handler would print its own line and `exit(1)` with the loop
/// killed mid-tick and the recording unfinished. Made to happen every time:
/// this test binary, started again under Xvfb as a child, runs a session
/// (the demo unit's control loop recording, and a second sink held as the
/// screen's video tap holds one), guarded as the console guards its window,
/// and calls Xlib until the X server is killed under it. The handler ends
/// the session: the loop stopped, the recording finished and said, the
/// console's plain message, exit 1.
#[cfg(target_os = "linux")]
#[test]
fn a_display_lost_inside_an_xlib_call_ends_the_session_with_its_recording_finished() {
    const CHILD: &str = "DISSECTOR_XLIB_CHILD_DIR";
    if let Ok(dir) = std::env::var(CHILD) {
        xlib_session_until_the_display_goes(Path::new(&dir));
    }
    let dir = tmp("xlib");
    // this test's name in the binary: its module path less the crate's name
    let name = format!(
        "{}::a_display_lost_inside_an_xlib_call_ends_the_session_with_its_recording_finished",
        module_path!().split_once("::").map_or("", |(_, m)| m)
    );
    let script = format!(
        // the X server killed once the child's session runs and calls
        // Xlib (a busy machine takes seconds to get there), plus a moment
        "O='{}/child.out'; '{}' --exact {name} --nocapture --test-threads 1 > \"$O\" & P=$!; \
         for i in $(seq 1200); do grep -q 'calling Xlib' \"$O\" && break; sleep 0.05; done; sleep 0.5; \
         kill $(cat /tmp/.X${{DISPLAY#:}}-lock); wait $P; echo \"exit=$?\"; cat \"$O\"",
        dir.display(),
        std::env::current_exe().unwrap().display()
    );
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 640x480x24 -nolisten tcp", "sh", "-c", &script])
        .env(CHILD, &dir)
        .output()
        .expect("xvfb-run runs (make test installs it)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stdout.contains("calling Xlib"), "the child ran its session: {stdout} {stderr}");
    assert!(stdout.contains("exit=1"), "the session ends with 1: {stdout} {stderr}");
    assert!(
        stderr.contains("the window system failed under the console window")
            && stderr.contains("the connection to the X server was lost (Xlib I/O error)"),
        "{stderr}"
    );
    assert!(
        !stderr.contains("X connection to"),
        "Xlib's own line and exit are replaced: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    let written = said_recorded(&stderr);
    let r = read_finished(&dir.join("xlib.mcap"), written);
    let ticks = r["channels"]["/control/tick"]["count"].as_u64().unwrap_or(0);
    assert!(ticks > 100, "the loop ran and recorded until the end: {ticks} ticks: {r}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The child of the test above: never returns (the handler exits).
#[cfg(target_os = "linux")]
fn xlib_session_until_the_display_goes(dir: &Path) -> ! {
    use dissector_console::control::controller::{ControlConfig, Controller};
    use dissector_console::control::realtime;
    use dissector_console::session::record::{RecordOptions, Recorder};
    use dissector_console::unit::open::demo_device;
    use std::sync::{Arc, Mutex};
    let start = std::time::Instant::now();
    let recorder = Recorder::start(&dir.join("xlib.mcap"), &[], RecordOptions::new(start)).unwrap();
    let mut controller = Controller::new(demo_device(dissector_core::Robot::default(), 7), ControlConfig::default(), true);
    controller.set_recorder(Some(Box::new(recorder.sink())));
    let _video_tap = recorder.sink();
    let handle = realtime::spawn(controller, Vec::new(), start);
    dissector_console::launch::window::guard_session(handle.stopper(), Arc::new(Mutex::new(Some(recorder))));
    let xlib = x11_dl::xlib::Xlib::open().expect("libX11");
    #[allow(unsafe_code)]
    // SAFETY: a display opened, then pinged, from this one thread
    unsafe {
        let display = (xlib.XOpenDisplay)(std::ptr::null());
        assert!(!display.is_null(), "the X server of xvfb-run");
        println!("calling Xlib");
        loop {
            (xlib.XNoOp)(display);
            (xlib.XSync)(display, 0);
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Damage a lab meets, each made to a finished recording: the replay says
/// what was lost, `validate` refuses the file (and reports the loss), and
/// no value of the damaged region is used: every tick read is a tick of the
/// intact file.
#[test]
fn damaged_recordings_report_their_loss_and_use_no_damaged_value() {
    use dissector_console::session::read::read_recording;
    use dissector_console::session::replay::Recording;
    let dir = tmp("damage");
    let good = dir.join("good.mcap");
    let out = Command::new(bin())
        .args(["demo", "--headless", "--seconds", "3", "--record"])
        .arg(&good)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&good).unwrap();
    let intact = read_recording(&good).unwrap();
    assert!(!intact.damage.any(), "{:?}", intact.damage);
    let ticks_of = |r: &dissector_console::session::read::RecordingFile| -> Vec<String> {
        r.messages
            .iter()
            .filter(|m| m.0 == "/control/tick")
            .map(|m| m.2.to_string())
            .collect()
    };
    let known: std::collections::HashSet<String> = ticks_of(&intact).into_iter().collect();
    // the chunks: opcode 0x06 records at the top level
    let chunks = mcap_bytes::chunks(&bytes);
    assert!(chunks.len() >= 4, "{} chunks", chunks.len());
    let (mid, mid_len) = chunks[chunks.len() / 2];
    let mut cases: Vec<(&str, Vec<u8>)> = Vec::new();
    let mut b = bytes.clone();
    b[mid + 1..mid + 9].copy_from_slice(&((mid_len as u64) * 3 + 17).to_le_bytes());
    cases.push(("a chunk length changed", b));
    let mut b = bytes.clone();
    let z = mid + 9 + mid_len / 3;
    b[z..(z + 4096).min(bytes.len())].fill(0);
    cases.push(("a zeroed 4 KiB block", b));
    let mut b = bytes.clone();
    for x in &mut b[mid + 9 + 40..mid + 9 + 60] {
        *x ^= 0xff;
    }
    cases.push(("flipped bytes inside a chunk", b));
    cases.push(("a truncated tail", bytes[..bytes.len() * 2 / 3].to_vec()));
    let tracker = dir.join("t.csv");
    let mut csv = String::from("timestamp,x,y,z\n");
    for k in 0..100 {
        csv.push_str(&format!("{},{},0,40\n", 0.03 * f64::from(k), k));
    }
    std::fs::write(&tracker, csv).unwrap();
    for (what, b) in cases {
        let p = dir.join("bad.mcap");
        std::fs::write(&p, &b).unwrap();
        let r = read_recording(&p).unwrap();
        assert!(r.damage.any(), "{what}: read as intact");
        for t in ticks_of(&r) {
            assert!(known.contains(&t), "{what}: a tick that is not in the intact file: {t}");
        }
        // (a changed chunk length loses nothing: the chunk index finds the
        // chunks it ran over)
        assert!(ticks_of(&r).len() <= known.len(), "{what}");
        // the replay's banner
        let rec = Recording::load(&p).unwrap();
        let said = rec.damage.clone().unwrap_or_default();
        assert!(said.starts_with("damaged: "), "{what}: {said}");
        eprintln!("{what}: {said}");
        // validate refuses it, saying so
        let out = Command::new(bin())
            .args(["validate", "--recording"])
            .arg(&p)
            .arg("--tracker")
            .arg(&tracker)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{what}");
        let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(doc["recording"]["damaged"], true, "{what}: {doc}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("damaged"), "{what}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A disk that fills up under a headless session: the JSON and the exit
/// status say so, the file holds what was written before.
#[test]
fn a_disk_filling_up_is_said_and_what_was_written_is_kept() {
    let dir = tmp("full-disk");
    let path = dir.join("f.mcap");
    let out = Command::new(bin())
        .args([
            "demo",
            "--headless",
            "--seconds",
            "4",
            "--fail-record-after-bytes",
            "150000",
            "--record",
        ])
        .arg(&path)
        .output()
        .unwrap();
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_ne!(out.status.code(), Some(0), "{doc}");
    let rec = &doc["recording"];
    assert!(rec["error"].as_str().unwrap().starts_with("the disk is full"), "{doc}");
    // finished: cut back to the records flushed whole, closed with its end
    // records, read by the independent reader to its end
    assert_eq!(rec["finished"], true, "{doc}");
    assert!(rec["dropped"].as_u64().unwrap() > 100, "{doc}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("the disk is full"));
    // the loop's log said it at once (not only at the end)
    let warned = doc["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .any(|w| w.as_str().unwrap().contains("Recording failed"));
    assert!(warned, "{doc}");
    let back = dissector_console::session::read::read_recording(&path).unwrap();
    assert!(back.messages.len() > 500, "{}", back.messages.len());
    assert!(!back.damage.any(), "{:?}", back.damage);
    let r = read(&path);
    assert!(r["error"].is_null(), "the independent reader: {r}");
    assert_eq!(count_all(&r["channels"]), back.damage.messages_read, "{r}");
    // a second session does not write over it
    let again = Command::new(bin())
        .args(["demo", "--headless", "--seconds", "0.2", "--record"])
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--overwrite"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The window console records the endoscope panel's images beside the
/// ticks: Foxglove's `CompressedImage`, JPEG, on the same UTC timeline, read
/// by the independent reader; the replay finds them at its position.
#[cfg(target_os = "linux")]
#[test]
fn the_window_console_records_the_endoscope_video_beside_the_ticks() {
    let dir = tmp("video");
    let runtime = dir.join("xdg");
    std::fs::create_dir_all(&runtime).unwrap();
    let script = format!(
        "'{}' --demo --record-dir '{}' & P=$!; sleep 14; kill -TERM $P; wait $P; echo \"exit=$?\"",
        bin(),
        dir.display()
    );
    let out = Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1280x800x24 -nolisten tcp", "sh", "-c", &script])
        .env("XDG_RUNTIME_DIR", &runtime)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("exit=0"), "{stdout} {}", String::from_utf8_lossy(&out.stderr));
    let file = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a recording");
    let r = read(&file);
    let img = &r["channels"]["/endoscope/image"];
    assert_eq!(img["schema"], "foxglove.CompressedImage", "{r}");
    assert_eq!(img["encoding"], "json");
    assert_eq!(img["format"], "jpeg");
    assert_eq!(img["has_timestamp"], true);
    let n = img["count"].as_u64().unwrap();
    assert!(n >= 5, "{n} images: {r}");
    assert_eq!(img["jpeg_ok"].as_u64().unwrap(), n, "every image decodes as JPEG: {r}");
    assert_eq!(img["monotonic"], true);
    // on the ticks' timeline, inside the session
    let tick = &r["channels"]["/control/tick"];
    let (t0, t1) = (tick["first_ns"].as_u64().unwrap(), tick["last_ns"].as_u64().unwrap());
    let (i0, i1) = (img["first_ns"].as_u64().unwrap(), img["last_ns"].as_u64().unwrap());
    assert!(
        t0 <= i0 && i1 <= t1 + 1_000_000_000 && i0 < i1,
        "ticks {t0}..{t1}, images {i0}..{i1}"
    );
    // the replay shows them at its position
    let rec = dissector_console::session::replay::Recording::load(&file).unwrap();
    assert_eq!(rec.images.len() as u64, n);
    let control = dissector_console::session::replay::ReplayControl::new(rec);
    use dissector_console::control::contract::Playback;
    let (a, b) = control.span_us();
    let (k_late, late) = control.image_at(b).expect("an image by the end");
    assert_eq!(k_late, n - 1);
    assert_eq!(&late[..2], &[0xff, 0xd8]);
    assert!(control.image_at(a).is_none_or(|(k, _)| k == 0));
    let _ = std::fs::remove_dir_all(&dir);
}

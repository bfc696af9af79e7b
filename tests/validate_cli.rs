//! `dissector-console validate` on synthetic tracker files made from one
//! recorded simulated session: the tip positions of the recording, seen
//! from a tracker frame with a known offset and clock shift, sampled at
//! 40 Hz with known noise. The report recovers the frame and the shift
//! (within 10 ms), and its RMSE is the injected noise within 10 % — also
//! with a wide offset search, with a 1e6 mm glitch in the tracker (reported
//! as an outlier, left out), and with the tracker's times in Unix time. A
//! tracker over a tenth of the session is refused, and so is a damaged
//! recording, or one cut short by a kill, unless `--allow-damaged`.

use crate::support::mcap_bytes;

use dissector_console::session::validation::model_track;
use dissector_core::Robot;
use dissector_core::validation::{TimedPoint, sample, standard_normal};
use nalgebra::{Isometry3, Vector3};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_dissector-console")
}

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("dissector-validate-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// One recorded session of 8 s, shared by the tests (and by their
/// processes: `support::shared_file`).
fn recording() -> &'static Path {
    static REC: OnceLock<PathBuf> = OnceLock::new();
    REC.get_or_init(|| {
        crate::support::shared_file("validate-session.mcap", |rec| {
            let out = Command::new(bin())
                .args(["demo", "--headless", "--seconds", "8", "--record"])
                .arg(rec)
                .output()
                .unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        })
    })
}

const SHIFT_S: f64 = 2.25;
const SIGMA_MM: f64 = 0.2;

fn base_from_tracker() -> Isometry3<f64> {
    Isometry3::new(Vector3::new(-150.0, 80.0, 240.0), Vector3::new(0.5, -0.3, 1.2))
}

/// A tracker CSV of the session's tip between shares `from` and `to` of it
/// (0..1), in the tracker's frame, its clock shifted by [`SHIFT_S`] plus
/// `clock_s`, with noise; `edit` may change a line.
fn tracker_csv(name: &str, from: f64, to: f64, clock_s: f64, edit: impl Fn(usize, String) -> String) -> PathBuf {
    tracker_csv_of(recording(), name, from, to, clock_s, edit)
}

/// [`tracker_csv`] of another recording.
fn tracker_csv_of(rec: &Path, name: &str, from: f64, to: f64, clock_s: f64, edit: impl Fn(usize, String) -> String) -> PathBuf {
    let model: Vec<TimedPoint> = model_track(rec, &Robot::default()).unwrap().points;
    let (first, last) = (model[0].t_s + 0.5, model.last().unwrap().t_s - 0.5);
    let (t0, t1) = (first + from * (last - first), first + to * (last - first));
    let mut rng = 11u64;
    let mut csv = String::from("Timestamp,Tx,Ty,Tz,Quality\n");
    let mut k = 0;
    loop {
        let t = t0 + k as f64 * 0.025;
        if t > t1 {
            break;
        }
        let p = sample(&model, t).unwrap();
        let noisy = p + Vector3::new(standard_normal(&mut rng), standard_normal(&mut rng), standard_normal(&mut rng)) * SIGMA_MM;
        let q = base_from_tracker().inverse() * noisy;
        csv.push_str(&edit(
            k,
            format!("{:.4},{:.4},{:.4},{:.4},0.12\n", t + SHIFT_S + clock_s, q.x, q.y, q.z),
        ));
        if k % 97 == 0 {
            csv.push_str(&format!("{:.4},Missing,,,\n", t + SHIFT_S + clock_s + 0.01));
        }
        k += 1;
    }
    let path = dir().join(name);
    std::fs::write(&path, csv).unwrap();
    path
}

/// `validate` of the shared recording against `tracker` with `extra`
/// arguments: (exit code, JSON report, stderr).
fn validate(tracker: &Path, extra: &[&str]) -> (Option<i32>, serde_json::Value, String) {
    validate_of(recording(), tracker, extra)
}

/// [`validate`] of another recording.
fn validate_of(rec: &Path, tracker: &Path, extra: &[&str]) -> (Option<i32>, serde_json::Value, String) {
    let out = Command::new(bin())
        .args(["validate", "--recording"])
        .arg(rec)
        .arg("--tracker")
        .arg(tracker)
        .args(extra)
        .output()
        .unwrap();
    let doc = serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code(), doc, String::from_utf8_lossy(&out.stderr).into_owned())
}

/// The report says the injected shift, frame and noise.
fn assert_recovered(r: &serde_json::Value, clock_s: f64) {
    let expected = SIGMA_MM * 3f64.sqrt();
    let rmse = r["rmse_mm"].as_f64().unwrap();
    assert!((rmse - expected).abs() < 0.1 * expected, "rmse {rmse} vs {expected}: {r}");
    let off = r["offset_s"].as_f64().unwrap();
    assert!((off - SHIFT_S - clock_s).abs() < 0.01, "offset {off}: {r}");
    // the frame: an RMSE at the noise level says the registration is right;
    // the turn it found is the one injected
    let rpy: Vec<f64> = r["base_from_tracker"]["rotation_rpy_deg"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (er, ep, ey) = base_from_tracker().rotation.euler_angles();
    for (got, want) in rpy.iter().zip([er, ep, ey].map(f64::to_degrees)) {
        assert!(
            (got - want).abs() < 1.5,
            "rotation {rpy:?} vs {:?}",
            [er, ep, ey].map(f64::to_degrees)
        );
    }
}

#[test]
fn validation_recovers_a_known_frame_and_reports_the_injected_noise() {
    let tracker = tracker_csv("aurora.csv", 0.0, 1.0, 0.0, |_, l| l);
    let pairs_csv = dir().join("pairs.csv");
    let (code, r, err) = validate(&tracker, &["--csv-out", pairs_csv.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{err}");
    eprintln!("validate: {r}");
    assert_recovered(&r, 0.0);
    assert_eq!(r["outliers"]["count"], 0, "{r}");
    assert_eq!(r["recording"]["damaged"], false, "{r}");
    assert!(r["overlap"]["tracker_pct"].as_f64().unwrap() > 99.0, "{r}");
    assert!(r["tracker_lines_skipped"].as_u64().unwrap() > 0, "the Missing lines were skipped");
    let lines = std::fs::read_to_string(&pairs_csv).unwrap().lines().count();
    assert_eq!(lines as u64, r["pairs"].as_u64().unwrap() + 1, "a header and a line a pair");
    // per bending plane: the planes the tour visited hold every pair, each
    // with an error at the injected noise
    let expected = SIGMA_MM * 3f64.sqrt();
    let planes = r["by_bending_plane"].as_array().unwrap();
    assert!(planes.len() >= 2, "{r}");
    let in_planes: u64 = planes.iter().map(|p| p["pairs"].as_u64().unwrap()).sum();
    assert_eq!(in_planes, r["pairs"].as_u64().unwrap());
    for p in planes.iter().filter(|p| p["pairs"].as_u64().unwrap() >= 30) {
        let e = p["rmse_mm"].as_f64().unwrap();
        assert!((e - expected).abs() < 0.25 * expected, "plane {p}");
    }
}

#[test]
fn a_wide_search_a_glitch_and_unix_times_give_the_right_offset_or_a_clear_refusal() {
    // a search of ±1000 s: the same answer
    let tracker = tracker_csv("wide.csv", 0.0, 1.0, 0.0, |_, l| l);
    let (code, r, err) = validate(&tracker, &["--max-offset-s", "1000"]);
    if code == Some(0) {
        assert_recovered(&r, 0.0);
    } else {
        // a refusal must say why, never a wrong offset with exit 0
        assert!(err.contains("ambiguous") || err.contains("overlap"), "{err}");
    }
    // one row 1e6 mm off: reported as an outlier, left out of the figures
    let glitch = tracker_csv("glitch.csv", 0.0, 1.0, 0.0, |k, l| {
        if k == 100 {
            let f: Vec<&str> = l.split(',').collect();
            format!("{},1000000,{},{},{}", f[0], f[2], f[3], f[4])
        } else {
            l
        }
    });
    let (code, r, err) = validate(&glitch, &[]);
    assert_eq!(code, Some(0), "{err}");
    assert_recovered(&r, 0.0);
    assert_eq!(r["outliers"]["count"], 1, "{r}");
    assert!(r["outliers"]["worst_mm"].as_f64().unwrap() > 9e5, "{r}");
    assert_eq!(r["samples_used"].as_u64().unwrap() + 1, r["paired"].as_u64().unwrap(), "{r}");
    // kept on request: the RMSE shows it
    let (_, kept, _) = validate(&glitch, &["--keep-outliers"]);
    assert!(kept["rmse_mm"].as_f64().unwrap() > 1000.0, "{kept}");
    // the tracker's clock in Unix time
    let epoch_s = model_track(recording(), &Robot::default()).unwrap().clock_epoch_unix_s;
    assert!(epoch_s > 1.7e9, "{epoch_s}");
    let unix = tracker_csv("unix.csv", 0.0, 1.0, epoch_s, |_, l| l);
    let (code, r, err) = validate(&unix, &["--tracker-time", "unix"]);
    assert_eq!(code, Some(0), "{err}");
    assert_recovered(&r, 0.0);
    assert_eq!(r["tracker_time"], "unix");
}

#[test]
fn a_tracker_over_a_tenth_of_the_session_is_refused_in_words() {
    let tracker = tracker_csv("tenth.csv", 0.9, 1.0, 0.0, |_, l| l);
    let (code, r, err) = validate(&tracker, &[]);
    assert_eq!(code, Some(1), "{r} {err}");
    assert!(err.contains("overlap too little"), "{err}");
    assert!(err.contains("20 %"), "{err}");
}

#[test]
fn a_damaged_recording_is_refused_unless_allowed_and_its_loss_reported() {
    let tracker = tracker_csv("for-damaged.csv", 0.0, 1.0, 0.0, |_, l| l);
    let mut bytes = std::fs::read(recording()).unwrap();
    // flip bytes inside the middle chunk (records: opcode, u64 length)
    let chunks = mcap_bytes::chunks(&bytes);
    let (c, len) = chunks[chunks.len() / 2];
    let mid = c + 9 + len / 2;
    for b in &mut bytes[mid..mid + 16] {
        *b ^= 0x5a;
    }
    let damaged = dir().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();
    let run = |extra: &[&str]| validate_of(&damaged, &tracker, extra);
    let (code, r, err) = run(&[]);
    assert_eq!(code, Some(1), "{r} {err}");
    assert!(err.contains("damaged") && err.contains("--allow-damaged"), "{err}");
    assert_eq!(r["recording"]["damaged"], true, "{r}");
    assert!(r["recording"]["messages_lost"].as_u64().unwrap() > 0, "{r}");
    let (code, r, err) = run(&["--allow-damaged"]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(r["recording"]["damaged"], true);
    // what could be read is right
    let expected = SIGMA_MM * 3f64.sqrt();
    assert!((r["rmse_mm"].as_f64().unwrap() - expected).abs() < 0.15 * expected, "{r}");
}

/// A session killed (SIGKILL: no footer, no summary) is still a session:
/// `validate` refuses it as cut short unless `--allow-damaged`, then
/// validates what was flushed, at the injected noise; the replay loads it,
/// saying it was cut short, with every tick the reader finds.
#[test]
fn a_recording_cut_by_a_kill_is_validated_and_replayed() {
    use dissector_console::session::read::read_recording;
    use dissector_console::session::replay::Recording;
    let cut = dir().join("killed.mcap");
    let _ = std::fs::remove_file(&cut);
    let mut child = Command::new(bin())
        .args(["demo", "--headless", "--seconds", "60", "--record"])
        .arg(&cut)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // past homing (about 4 s), into the motion
    std::thread::sleep(std::time::Duration::from_secs(9));
    child.kill().unwrap();
    child.wait().unwrap();
    let file = read_recording(&cut).unwrap();
    assert!(file.damage.cut_short, "{:?}", file.damage);
    let tracker = tracker_csv_of(&cut, "for-killed.csv", 0.0, 1.0, 0.0, |_, l| l);
    let (code, r, err) = validate_of(&cut, &tracker, &[]);
    assert_eq!(code, Some(1), "{r} {err}");
    assert!(err.contains("--allow-damaged"), "{err}");
    assert_eq!(r["recording"]["damaged"], true, "{r}");
    let (code, r, err) = validate_of(&cut, &tracker, &["--allow-damaged"]);
    assert_eq!(code, Some(0), "{err}");
    assert_recovered(&r, 0.0);
    // the replay: every tick read from where the unit first answered (the
    // replay starts there), the loss said
    let rec = Recording::load(&cut).unwrap();
    let ticks = file
        .messages
        .iter()
        .filter(|m| m.0 == "/control/tick")
        .skip_while(|m| m.2["commanded"].is_null() && m.2["measured"].is_null())
        .count();
    assert_eq!(rec.ticks.len(), ticks);
    assert!(ticks > 3000, "{ticks} ticks before the kill");
    let said = rec.damage.expect("the replay says the loss");
    assert!(said.contains("cut short"), "{said}");
}

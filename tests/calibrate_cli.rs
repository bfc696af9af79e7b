//! `dissector-console calibrate --sim`: the wizard headless against a
//! seeded simulated unit; the recovered offsets printed beside the hidden
//! ones; a save killed halfway leaves the previous calibration intact.

use dissector_core::calibration::CalibrationFile;
use std::process::Command;
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_dissector-console")
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("dissector-calibrate-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn calibrate(seed: u64, out: &std::path::Path) -> serde_json::Value {
    let o = Command::new(bin())
        .args(["calibrate", "--sim", "--seed", &seed.to_string(), "--out"])
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn headless_calibration_reports_recovered_beside_true_offsets() {
    let dir = tmp("report");
    let out = dir.join("SIM-0011.toml");
    let r = calibrate(11, &out);
    eprintln!("{r}");
    for e in r["translation_origin_error_mm"].as_array().unwrap() {
        assert!(e.as_f64().unwrap().abs() < 0.01, "{r}");
    }
    // the operator is a person's eye drawn from the seed: the rotation and
    // bend zeros are where that operator put them, which the report says
    // beside them (the wizard cannot see the mark better than its operator;
    // its verification refuses a zero beyond 3° of the magnet's key)
    assert_eq!(r["operator_eye"]["from"], "seeded", "{r}");
    for (key, eye) in [("rotation_zero_error_deg", "turn_deg"), ("bend_zero_error_deg", "bend_deg")] {
        for (got, put) in r[key].as_array().unwrap().iter().zip(r["operator_eye"][eye].as_array().unwrap()) {
            assert!((got.as_f64().unwrap() - put.as_f64().unwrap()).abs() < 0.05, "{key}: {r}");
        }
    }
    assert!(
        r["operator_eye"]["turn_deg"]
            .as_array()
            .unwrap()
            .iter()
            .any(|t| t.as_f64().unwrap().abs() > 0.1),
        "a person's misjudgement, not an exact eye: {r}"
    );
    let motors = r["motors"].as_array().unwrap();
    assert_eq!(motors.len(), 6);
    for m in motors {
        assert!(
            m["recovered_zero_angle_counts"].is_number() && m["true_zero_angle_counts"].is_number(),
            "{m}"
        );
        assert_eq!(m["sign"].as_f64(), m["true_direction"].as_f64(), "{m}");
    }
    assert_eq!(r["steps_passed"].as_array().unwrap().len(), 5);
    let file = CalibrationFile::from_toml_str("out", &std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(file.unit_serial, "SIM-0011");
    // (JSON keeps ~15 significant digits)
    assert!((file.motors[2].zero_angle_counts - motors[2]["recovered_zero_angle_counts"].as_f64().unwrap()).abs() < 1e-9);
    // an injected fault: exit 1, the step and the reason in the JSON
    let o = Command::new(bin())
        .args(["calibrate", "--sim", "--seed", "11", "--fault", "hall-missing:1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // the unit itself sees the unplugged input as soon as its drives are on
    assert_eq!(r["failed"]["step"], "Encoders", "{r}");
    assert!(
        r["failed"]["reason"]
            .as_str()
            .unwrap()
            .contains("no hall signal on the distal translation axis"),
        "{r}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_save_killed_halfway_leaves_the_previous_calibration_intact() {
    let dir = tmp("kill");
    let out = dir.join("unit.toml");
    calibrate(5, &out);
    let before = std::fs::read_to_string(&out).unwrap();
    assert_eq!(CalibrationFile::from_toml_str("before", &before).unwrap().unit_serial, "SIM-0005");
    // a new calibration whose save stalls halfway through its temporary file
    let mut child = Command::new(bin())
        .args(["calibrate", "--sim", "--seed", "6", "--stall-save-ms", "20000", "--out"])
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let began = Instant::now();
    let tmp_file = loop {
        let found = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(Result::ok)
            .find(|e| e.file_name().to_string_lossy().contains(".tmp-"));
        if let Some(e) = found {
            break e.path();
        }
        assert!(began.elapsed() < Duration::from_secs(60), "the save never began");
        assert!(child.try_wait().unwrap().is_none(), "the calibration ended before saving");
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_millis(200));
    child.kill().unwrap(); // SIGKILL: mid-save
    child.wait().unwrap();
    // the kill did land halfway: the temporary file holds half a calibration
    let partial = std::fs::read_to_string(&tmp_file).unwrap();
    assert!(!partial.is_empty() && CalibrationFile::from_toml_str("partial", &partial).is_err());
    // and the calibration in place is the previous one, whole
    assert_eq!(std::fs::read_to_string(&out).unwrap(), before);
    // the next save replaces it whole
    calibrate(6, &out);
    let after = std::fs::read_to_string(&out).unwrap();
    assert_eq!(CalibrationFile::from_toml_str("after", &after).unwrap().unit_serial, "SIM-0006");
    // and leaves nothing of the killed one behind
    assert!(!tmp_file.exists(), "the killed save's temporary file is removed");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_misjudged_mark_an_impossible_eye_and_a_file_that_is_not_one_are_refused() {
    // 30° off the mark: the verification refuses it, exit 1, nothing saved
    let dir = tmp("eye");
    let out = dir.join("u.toml");
    let o = Command::new(bin())
        .args(["calibrate", "--sim", "--seed", "3", "--eye-error-deg", "30", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["failed"]["step"], "Verification", "{r}");
    assert!(r["failed"]["reason"].as_str().unwrap().contains("not on the handle mark"), "{r}");
    assert!(!out.exists());
    // no number, or no eye
    for bad in ["nan", "inf", "90"] {
        let o = Command::new(bin())
            .args(["calibrate", "--sim", "--eye-error-deg", bad])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{bad}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("--eye-error-deg"), "{bad}");
    }
    // --out a FIFO: refused, the FIFO left, the results printed all the same
    let fifo = dir.join("pipe");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let o = Command::new(bin())
        .args(["calibrate", "--sim", "--seed", "3", "--out"])
        .arg(&fifo)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("the results, printed");
    assert!(r["save_error"].as_str().unwrap().contains("not a regular file"), "{r}");
    assert_eq!(r["motors"].as_array().unwrap().len(), 6);
    use std::os::unix::fs::FileTypeExt;
    assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    let _ = std::fs::remove_dir_all(&dir);
}

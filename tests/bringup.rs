//! A unit's bring-up through the real binary: `demo --headless --config`
//! against a simulated unit of its own identity (calibrated by `calibrate
//! --sim`), with its calibration file corrupted in each way a lab meets: the
//! drives stay off, and the report says which file, field and value.

use dissector_core::calibration::CalibrationFile;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_dissector-console")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dissector-bringup-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A configuration naming the simulated unit SIM-0042 (woken near its
/// zeros, `as_hardware` posing as hardware), its calibrations in `cal`.
fn config(dir: &Path, cal: &Path, as_hardware: bool) -> PathBuf {
    let path = dir.join("unit.toml");
    std::fs::write(
        &path,
        format!(
            "[device]\ntransport = \"sim\"\ncalibration_dir = \"{}\"\n[sim]\nserial = \"SIM-0042\"\nseed = 7\npower_on = \"near\"\nas_hardware = {as_hardware}\n",
            cal.display()
        ),
    )
    .unwrap();
    path
}

/// The headless demo on `config`: (exit code, report).
fn headless(config: &Path) -> (Option<i32>, serde_json::Value) {
    let out = Command::new(bin())
        .args(["demo", "--headless", "--seconds", "0.5", "--config"])
        .arg(config)
        .output()
        .unwrap();
    let doc = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code(), doc)
}

/// Everything the report says in words.
fn words(doc: &serde_json::Value) -> String {
    format!("{} {} {}", doc["calibration"], doc["homing"], doc["warnings"])
}

#[test]
fn every_corrupted_calibration_keeps_the_drives_off_and_names_file_field_and_value() {
    let dir = tmp("variants");
    let cal = dir.join("cal");
    std::fs::create_dir_all(&cal).unwrap();
    let file = cal.join("SIM-0042.toml");
    let o = Command::new(bin())
        .args(["calibrate", "--sim", "--seed", "42", "--out"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let good_text = std::fs::read_to_string(&file).unwrap();
    let good = CalibrationFile::from_toml_str("good", &good_text).unwrap();
    let name = file.display().to_string();
    // the good file: homed, drives on
    let cfg = config(&dir, &cal, false);
    let (code, doc) = headless(&cfg);
    assert_eq!(code, Some(0), "{doc}");
    assert_eq!(doc["homing"]["state"], "homed", "{doc}");
    assert_eq!(doc["drives_enabled"], true);
    // motor 2's block of the text, edited
    let in_motor = |k: usize, from: &str, to: &str| {
        let mut parts: Vec<String> = good_text.split("[[motors]]").map(str::to_owned).collect();
        let line = parts[k + 1].lines().find(|l| l.starts_with(from)).expect(from).to_owned();
        parts[k + 1] = parts[k + 1].replacen(&line, to, 1);
        parts.join("[[motors]]")
    };
    let resealed = |f: &dyn Fn(&mut CalibrationFile)| {
        let mut c = good.clone();
        f(&mut c);
        c.sealed().to_toml()
    };
    let lead = good.motors[2].zero_angle_counts;
    let small = (lead + 1638.0) % 16384.0; // 0.1 mm of the proximal translation
    let cases: Vec<(&str, String, bool, Vec<String>)> = vec![
        (
            "a huge wrong zero",
            in_motor(2, "zero_angle_counts", "zero_angle_counts = 1000000.0"),
            false,
            vec![name.clone(), "motors[2].zero_angle_counts = 1000000".into()],
        ),
        (
            "a small wrong zero, edited by hand",
            in_motor(2, "zero_angle_counts", &format!("zero_angle_counts = {small}")),
            false,
            vec![
                name.clone(),
                "motors[2] (proximal lead)".into(),
                format!("zero_angle_counts {small}"),
            ],
        ),
        (
            "a small wrong zero, the file sealed again",
            resealed(&|c| c.motors[2].zero_angle_counts = small),
            false,
            vec![name.clone(), "motors[2].zero_angle_counts".into(), "hall origin".into()],
        ),
        (
            "a flipped sign",
            resealed(&|c| c.motors[1].sign = -c.motors[1].sign),
            false,
            vec![name.clone(), "motors[1].sign = -1".into()],
        ),
        (
            "another unit's serial",
            resealed(&|c| c.unit_serial = "SIM-0043".into()),
            false,
            vec![name.clone(), "calibration of unit SIM-0043".into()],
        ),
        (
            "another format version",
            good_text.replacen("version = 2", "version = 9", 1),
            false,
            vec![name.clone(), "format version 9".into()],
        ),
        (
            "a NaN",
            in_motor(0, "gear_ratio_measured", "gear_ratio_measured = nan"),
            false,
            vec![name.clone(), "motors[0].gear_ratio_measured = NaN".into()],
        ),
        (
            "a missing field",
            good_text
                .lines()
                .filter(|l| !l.starts_with("backlash_deg"))
                .map(|l| format!("{l}\n"))
                .collect(),
            false,
            vec![name.clone(), "line ".into(), "backlash_deg".into()],
        ),
        (
            "a simulated unit's calibration on hardware",
            good_text.clone(),
            true,
            vec![name.clone(), "simulated = true".into(), "hardware".into()],
        ),
    ];
    for (what, text, as_hardware, must_say) in cases {
        std::fs::write(&file, &text).unwrap();
        let cfg = config(&dir, &cal, as_hardware);
        let (code, doc) = headless(&cfg);
        let said = words(&doc);
        eprintln!("{what}: {said}");
        assert_eq!(code, Some(1), "{what}: {doc}");
        assert_eq!(doc["drives_enabled"], false, "{what}: the drives stay off");
        assert_ne!(doc["homing"]["state"], "homed", "{what}");
        for w in must_say {
            assert!(said.contains(&w), "{what}: the report does not say {w:?}: {said}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

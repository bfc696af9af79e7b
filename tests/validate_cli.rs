//! `dissector-console validate` on a synthetic tracker file made from a
//! recorded simulated session: the tip positions of the recording, seen from
//! a tracker frame with a known offset and clock shift, sampled at 40 Hz
//! with known noise. The report recovers the frame and the shift, and its
//! RMSE is the injected noise within 10 %.

use dissector_console::session::validation::model_track;
use dissector_core::Robot;
use dissector_core::validation::{sample, standard_normal};
use nalgebra::{Isometry3, Vector3};
use std::process::Command;

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_dissector-console")
}

#[test]
fn validation_recovers_a_known_frame_and_reports_the_injected_noise() {
    let dir = std::env::temp_dir().join(format!("dissector-validate-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let rec = dir.join("session.mcap");
    let out = Command::new(bin())
        .args(["demo", "--headless", "--seconds", "8", "--record"])
        .arg(&rec)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // the tracker: its own frame, its own clock, 40 Hz, 0.2 mm noise per axis
    let model = model_track(&rec, &Robot::default()).unwrap();
    let base_from_tracker = Isometry3::new(Vector3::new(-150.0, 80.0, 240.0), Vector3::new(0.5, -0.3, 1.2));
    let (shift_s, sigma) = (2.25, 0.2);
    let mut rng = 11u64;
    let mut csv = String::from("Timestamp,Tx,Ty,Tz,Quality\n");
    let (t0, t1) = (model[0].t_s + 0.5, model.last().unwrap().t_s - 0.5);
    let mut k = 0;
    loop {
        let t = t0 + f64::from(k) * 0.025;
        if t > t1 {
            break;
        }
        let p = sample(&model, t).unwrap();
        let noisy = p + Vector3::new(standard_normal(&mut rng), standard_normal(&mut rng), standard_normal(&mut rng)) * sigma;
        let q = base_from_tracker.inverse() * noisy;
        csv.push_str(&format!("{:.4},{:.4},{:.4},{:.4},0.12\n", t + shift_s, q.x, q.y, q.z));
        if k % 97 == 0 {
            csv.push_str(&format!("{:.4},Missing,,,\n", t + shift_s + 0.01));
        }
        k += 1;
    }
    let tracker = dir.join("aurora.csv");
    std::fs::write(&tracker, csv).unwrap();
    let pairs_csv = dir.join("pairs.csv");
    let out = Command::new(bin())
        .args(["validate", "--recording"])
        .arg(&rec)
        .arg("--tracker")
        .arg(&tracker)
        .arg("--csv-out")
        .arg(&pairs_csv)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("validate: {r}");
    let expected = sigma * 3f64.sqrt();
    let rmse = r["rmse_mm"].as_f64().unwrap();
    assert!((rmse - expected).abs() < 0.1 * expected, "rmse {rmse} vs {expected}: {r}");
    assert!((r["offset_s"].as_f64().unwrap() - shift_s).abs() < 0.03, "{r}");
    // the frame: an RMSE at the noise level says the registration is right;
    // the turn it found is the one injected
    let rpy: Vec<f64> = r["base_from_tracker"]["rotation_rpy_deg"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (er, ep, ey) = base_from_tracker.rotation.euler_angles();
    for (got, want) in rpy.iter().zip([er, ep, ey].map(f64::to_degrees)) {
        assert!(
            (got - want).abs() < 1.5,
            "rotation {rpy:?} vs {:?}",
            [er, ep, ey].map(f64::to_degrees)
        );
    }
    assert!(r["tracker_lines_skipped"].as_u64().unwrap() > 0, "the Missing lines were skipped");
    let lines = std::fs::read_to_string(&pairs_csv).unwrap().lines().count();
    assert_eq!(lines as u64, r["pairs"].as_u64().unwrap() + 1, "a header and a line a pair");
    // per bending plane: the planes the tour visited hold every pair, each
    // with an error at the injected noise
    let planes = r["by_bending_plane"].as_array().unwrap();
    assert!(planes.len() >= 2, "{r}");
    let in_planes: u64 = planes.iter().map(|p| p["pairs"].as_u64().unwrap()).sum();
    assert_eq!(in_planes, r["pairs"].as_u64().unwrap());
    for p in planes.iter().filter(|p| p["pairs"].as_u64().unwrap() >= 30) {
        let e = p["rmse_mm"].as_f64().unwrap();
        assert!((e - expected).abs() < 0.25 * expected, "plane {p}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

//! End-to-end tests of `dissector-console kin …`: the real binary, real
//! pipes.

use serde_json::Value;
use std::io::Write;
use std::process::{Command, Stdio};

struct Run {
    code: i32,
    lines: Vec<Value>,
    stderr: String,
}

fn kin(args: &[&str], stdin: &str) -> Run {
    let mut child = Command::new(env!("CARGO_BIN_EXE_dissector-console"))
        .arg("kin")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the console binary starts");
    // A binary that refuses its arguments exits without reading: a broken
    // pipe here is expected then, and its exit status tells the rest.
    let _ = child.stdin.take().unwrap().write_all(stdin.as_bytes());
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8(out.stdout).unwrap();
    Run {
        code: out.status.code().expect("exited, not killed"),
        lines: stdout
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
            .collect(),
        stderr: String::from_utf8(out.stderr).unwrap(),
    }
}

fn vec3(v: &Value) -> [f64; 3] {
    let a = v.as_array().unwrap();
    [a[0].as_f64().unwrap(), a[1].as_f64().unwrap(), a[2].as_f64().unwrap()]
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    a.iter().zip(&b).all(|(x, y)| (x - y).abs() < tol)
}

#[test]
fn fk_gives_the_spec_check_values() {
    let d_max = 50f64.to_radians() * 3.25;
    let input = format!(
        "{{\"q_p\":0,\"d_p\":0,\"phi_p\":0,\"q_d\":0,\"d_d\":0,\"phi_d\":0}}\n{{\"q_p\":0,\"d_p\":{d_max},\"phi_p\":0,\"q_d\":0,\"d_d\":0,\"phi_d\":0}}\n"
    );
    let r = kin(&["fk"], &input);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.lines.len(), 2);
    assert!(close(vec3(&r.lines[0]["p"]), [0.0, 0.0, 50.0], 1e-12));
    assert!(close(vec3(&r.lines[1]["p"]), [26.99368, 0.0, 37.88814], 1e-5));
    assert!(close(vec3(&r.lines[1]["z"]), [0.76604, 0.0, 0.64279], 1e-5));
    assert_eq!(r.lines[1]["nested"], false);
}

#[test]
fn fk_reports_the_joints_the_nested_rule_forces() {
    let r = kin(
        &["fk"],
        "{\"q_p\":1,\"d_p\":2,\"phi_p\":0.5,\"q_d\":-3,\"d_d\":0.1,\"phi_d\":1.2}\n",
    );
    assert_eq!(r.code, 0);
    let l = &r.lines[0];
    assert_eq!(l["nested"], true);
    assert_eq!(l["phi_d"], 0.0);
    let theta_d = l["theta_d"].as_f64().unwrap();
    assert!((l["d_d"].as_f64().unwrap() - theta_d * 2.65).abs() < 1e-12);
}

#[test]
fn every_line_is_answered_in_order_and_bad_lines_say_why() {
    let input = [
        r#"{"q_p":1,"d_p":1,"phi_p":0,"q_d":1,"d_d":1,"phi_d":0}"#,
        "not json",
        r#"{"q_p":1,"d_p":1,"phi_p":0,"q_d":1,"d_d":1}"#,
        r#"{"q_p":1e999,"d_p":1,"phi_p":0,"q_d":1,"d_d":1,"phi_d":0}"#,
        "",
        r#"{"q_p":2,"d_p":1,"phi_p":0,"q_d":1,"d_d":1,"phi_d":0}"#,
    ]
    .join("\n");
    let r = kin(&["fk"], &input);
    assert_eq!(r.code, 1);
    assert_eq!(r.lines.len(), 6);
    assert!(r.lines[0]["p"].is_array());
    assert_eq!(r.lines[1]["line"], 2);
    assert!(r.lines[1]["error"].as_str().unwrap().contains("not JSON"));
    assert_eq!(r.lines[2]["line"], 3);
    assert!(r.lines[2]["error"].as_str().unwrap().contains("phi_d"), "{}", r.lines[2]);
    assert_eq!(r.lines[3]["line"], 4);
    assert_eq!(r.lines[4]["line"], 5);
    // the line after the errors is still answered, one mm further along z
    let z0 = vec3(&r.lines[0]["p"])[2];
    let z5 = vec3(&r.lines[5]["p"])[2];
    assert!((z5 - z0 - 1.0).abs() < 1e-12);
}

#[test]
fn ik_solves_and_reports_errors_of_the_returned_joints() {
    let input = [
        r#"{"p":[10,0,45]}"#,
        r#"{"p":[10,0.2,45]}"#,
        r#"{"p":[8,3,44],"z":[0.5,0.2,0.8]}"#,
        r#"{"p":[0,0,95]}"#,
        r#"{"p":[0,0,40],"z":[0,0,0]}"#,
        r#"{"p":[1,2]}"#,
        r#"{"p":[12,1,44],"seed":{"q_p":5,"d_p":1.4,"phi_p":0,"q_d":-2,"d_d":0,"phi_d":0}}"#,
    ]
    .join("\n");
    let r = kin(&["ik"], &input);
    assert_eq!(r.code, 1);
    assert_eq!(r.lines.len(), 7);
    for l in &r.lines[0..2] {
        assert_eq!(l["status"], "converged", "{l}");
        assert!(l["p_err_mm"].as_f64().unwrap() < 1e-4);
        assert!(l["z_err"].is_null());
        assert!(l["solve_us"].as_f64().unwrap() > 0.0);
        assert!(l["iterations"].as_u64().unwrap() >= 1);
    }
    // line 2 was seeded by line 1: a 0.2 mm step moves the joints a little
    let j = |l: &Value, k: &str| l["joints"][k].as_f64().unwrap();
    for k in ["q_p", "d_p", "q_d", "d_d"] {
        assert!((j(&r.lines[0], k) - j(&r.lines[1], k)).abs() < 0.5, "{k}");
    }
    assert!(r.lines[2]["z_err"].is_number());
    assert_eq!(r.lines[3]["status"], "unreachable");
    assert!((r.lines[3]["p_err_mm"].as_f64().unwrap() - 25.0).abs() < 1e-6, "{}", r.lines[3]);
    assert!(r.lines[4]["error"].as_str().unwrap().contains("zero-length"));
    assert_eq!(r.lines[5]["line"], 6);
    assert_eq!(r.lines[6]["status"], "converged");
    // the explicit seed was nested; the solution stays in that branch
    assert!(j(&r.lines[6], "q_d") < 0.0, "{}", r.lines[6]);
    assert_eq!(j(&r.lines[6], "phi_d"), 0.0);
}

#[test]
fn all_good_input_exits_zero() {
    let r = kin(&["ik"], "{\"p\":[5,5,45]}\n{\"p\":[5,5.1,45]}\n");
    assert_eq!(r.code, 0);
    assert_eq!(r.lines.len(), 2);
}

#[test]
fn a_bad_robot_description_exits_two_and_names_the_field() {
    let dir = std::env::temp_dir().join(format!("kin-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("robot.toml");
    let text = dissector_core::config::DEFAULT_ROBOT_TOML.replace("q_p_mm = [0.0, 10.0]", "q_p_mm = [0.0, -10.0]");
    std::fs::write(&file, text).unwrap();
    let r = kin(&["fk", "--config", file.to_str().unwrap()], "{}\n");
    assert_eq!(r.code, 2);
    assert!(r.lines.is_empty());
    assert!(
        r.stderr.contains("robot.toml") && r.stderr.contains("joints.q_p_mm") && r.stderr.contains("min <= max"),
        "{}",
        r.stderr
    );

    let r = kin(&["fk", "--config", dir.join("missing.toml").to_str().unwrap()], "");
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("missing.toml"), "{}", r.stderr);

    let r = kin(&["nonsense"], "");
    assert_eq!(r.code, 2);
}

#[test]
fn paths_are_followed_within_a_micrometre() {
    for (name, n) in [("spiral", 12), ("circle", 200)] {
        let r = kin(&["path", name], "");
        assert_eq!(r.code, 0, "{}", r.stderr);
        let rep = &r.lines[0];
        assert_eq!(rep["points"], n);
        assert_eq!(rep["steps"].as_array().unwrap().len(), n);
        assert!(rep["max_err_mm"].as_f64().unwrap() <= 1e-3, "{name}: {}", rep["max_err_mm"]);
        assert_eq!(rep["converged"], n);
    }
}

#[test]
fn workspace_reports_volume_and_refinement() {
    let r = kin(&["workspace", "--samples", "6", "--cell-mm", "0.5"], "");
    assert_eq!(r.code, 0, "{}", r.stderr);
    let w = &r.lines[0];
    let v = w["volume_cm3"].as_f64().unwrap();
    assert!(v > 50.0 && v < 200.0, "{w}");
    assert_eq!(w["cell_mm"], 0.5);
    assert_eq!(w["refined"]["samples_per_axis"], 12);
    assert!(w["samples"].as_u64().unwrap() > 0);
    let r = kin(&["workspace", "--samples", "1"], "");
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("samples_per_axis"), "{}", r.stderr);
}

//! `dissector-console kin …`: the kinematics core from the command line.
//!
//! `fk` and `ik` read JSON lines on stdin and answer each with exactly one
//! JSON line on stdout, in order; a bad line gets `{"error":…,"line":N}` and
//! the others are still answered. `workspace` and `path` print one JSON
//! document. Exit status: 0 all good, 1 if any line was in error (or stdout
//! went away), 2 for a bad robot description or bad arguments.

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

use crate::limits;
use clap::{Args, Subcommand, ValueEnum};
use dissector_core::paths;
use dissector_core::workspace::{WorkspaceOptions, workspace_report};
use dissector_core::{INPUT_LIMIT, IkSolver, IkStatus, IkTarget, Joints, Robot, unit_direction};
use nalgebra::Point3;
use serde::Deserialize;
use serde_json::{Value, json};
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Debug, Args)]
pub struct KinArgs {
    #[command(subcommand)]
    command: KinCommand,
}

#[derive(Debug, Args)]
struct RobotArg {
    /// Robot description (TOML); the built-in assets/robot.toml when left out.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

#[derive(Debug, Subcommand)]
enum KinCommand {
    /// Forward kinematics. Stdin: {"q_p":mm,"d_p":mm,"phi_p":rad,"q_d":mm,"d_d":mm,"phi_d":rad} per line.
    Fk(RobotArg),
    /// Inverse kinematics. Stdin: {"p":[x,y,z]} or {"p":[…],"z":[…]}, optionally "seed":{joints}, per line.
    /// Without a seed, the previous line's solution seeds the next.
    Ik(RobotArg),
    /// Task-space volume, with its convergence under refinement.
    Workspace {
        #[command(flatten)]
        robot: RobotArg,
        /// Samples along each sampled joint.
        #[arg(long, default_value_t = WorkspaceOptions::default().samples_per_axis)]
        samples: usize,
        /// Cell size of the (r, z) raster, mm.
        #[arg(long, allow_negative_numbers = true, default_value_t = WorkspaceOptions::default().cell_mm)]
        cell_mm: f64,
    },
    /// Follow a path point after point with warm starts; report the errors.
    Path {
        which: PathKind,
        #[command(flatten)]
        robot: RobotArg,
    },
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum PathKind {
    /// 12 points on a conical spiral (the paper's Fig. ikvalidation a).
    Spiral,
    /// 200 points on a circle (the paper's Fig. ikvalidation c).
    Circle,
}

pub fn run(args: KinArgs) -> ExitCode {
    let robot_arg = match &args.command {
        KinCommand::Fk(r) | KinCommand::Ik(r) => r,
        KinCommand::Workspace { robot, .. } | KinCommand::Path { robot, .. } => robot,
    };
    let robot = match load_robot(robot_arg.config.as_ref()) {
        Ok(r) => r,
        Err(message) => {
            eprintln!("dissector-console: {message}");
            return ExitCode::from(2);
        }
    };
    let stdin = std::io::stdin();
    let stdout = std::io::stdout();
    match args.command {
        KinCommand::Fk(_) => lines(stdin.lock(), stdout.lock(), |line| fk_line(&robot, line)),
        KinCommand::Ik(_) => {
            let solver = IkSolver::new(&robot);
            let mut previous: Option<Joints> = None;
            lines(stdin.lock(), stdout.lock(), |line| ik_line(&solver, &mut previous, line))
        }
        KinCommand::Workspace { samples, cell_mm, .. } => {
            match workspace_report(
                &robot,
                &WorkspaceOptions {
                    samples_per_axis: samples,
                    cell_mm,
                },
            ) {
                Ok(rep) => print_doc(&json!({
                    "volume_cm3": rep.volume.volume_cm3,
                    "samples": rep.volume.samples,
                    "cell_mm": rep.volume.cell_mm,
                    "samples_per_axis": rep.volume.samples_per_axis,
                    "refined": {
                        "volume_cm3": rep.refined.volume_cm3,
                        "samples": rep.refined.samples,
                        "cell_mm": rep.refined.cell_mm,
                        "samples_per_axis": rep.refined.samples_per_axis,
                    },
                    "relative_change": rep.relative_change,
                    "paper_volume_cm3": 95.1,
                })),
                Err(e) => {
                    eprintln!("dissector-console: {e}");
                    ExitCode::from(2)
                }
            }
        }
        KinCommand::Path { which, .. } => {
            let solver = IkSolver::new(&robot);
            let (name, targets) = match which {
                PathKind::Spiral => ("spiral", paths::spiral()),
                PathKind::Circle => ("circle", paths::circle()),
            };
            print_doc(&path_report(name, &solver, &targets))
        }
    }
}

/// The built-in description, or the file's, with the file's name on error.
pub fn load_robot(path: Option<&PathBuf>) -> Result<Robot, String> {
    let Some(path) = path else {
        return Ok(Robot::default());
    };
    let text = limits::read_text(path, limits::ROBOT).map_err(|e| e.to_string())?;
    Robot::from_toml_str(&text).map_err(|e| format!("robot description {}: {e}", path.display()))
}

fn print_doc(doc: &Value) -> ExitCode {
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{doc}").and_then(|()| out.flush()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(_) => ExitCode::from(1),
    }
}

/// Answers every line of `input` with one line of `output`.
fn lines(input: impl BufRead, mut output: impl Write, mut answer: impl FnMut(&str) -> Result<Value, String>) -> ExitCode {
    let mut any_error = false;
    let mut number = 0;
    for line in limits::lines(input) {
        number += 1;
        let reply = match line {
            Ok(text) => answer(&text).unwrap_or_else(|e| {
                any_error = true;
                json!({ "error": e, "line": number })
            }),
            Err(e) => {
                any_error = true;
                number = e.line();
                json!({ "error": e.to_string(), "line": number })
            }
        };
        // Flush per line: a script may write a line and wait for its answer.
        if writeln!(output, "{reply}").and_then(|()| output.flush()).is_err() {
            return ExitCode::from(1);
        }
    }
    if any_error { ExitCode::from(1) } else { ExitCode::SUCCESS }
}

/// serde_json's message without its "at line 1 column N" (the input line
/// number is reported on its own).
fn json_error(e: &serde_json::Error) -> String {
    let text = e.to_string();
    let base = text.rsplit_once(" at line ").map_or(text.as_str(), |(head, _)| head);
    // the message may quote a field name of the line: at most 200 characters of it
    let base = &limits::quote(base, 200);
    match e.classify() {
        serde_json::error::Category::Syntax | serde_json::error::Category::Eof => {
            format!("not JSON: {base} (column {})", e.column())
        }
        _ => format!("{base} (column {})", e.column()),
    }
}

fn parse<T: for<'de> Deserialize<'de>>(line: &str) -> Result<T, String> {
    serde_json::from_str(line).map_err(|e| json_error(&e))
}

fn finite3(field: &str, v: &[f64; 3], limit: f64) -> Result<(), String> {
    match v.iter().enumerate().find(|(_, x)| !(x.is_finite() && x.abs() <= limit)) {
        Some((i, x)) if x.is_finite() => Err(format!(
            "field `{field}`: component {i} is {}, outside ±{}",
            limits::number(*x),
            limits::number(limit)
        )),
        Some((i, _)) => Err(format!("field `{field}`: component {i} is not a finite number")),
        None => Ok(()),
    }
}

fn joints_error(prefix: &str, joints: &Joints) -> Option<String> {
    joints.first_outside_input_limit().map(|(name, v)| {
        if v.is_finite() {
            format!(
                "field `{prefix}{name}`: {} is outside ±{INPUT_LIMIT} (mm or rad)",
                limits::number(v)
            )
        } else {
            format!("field `{prefix}{name}`: not a finite number")
        }
    })
}

/// One line of `kin fk`: its answer, or why there is none.
///
/// # Errors
/// Not the joints JSON, a joint not finite or beyond ±[`INPUT_LIMIT`], or a
/// model that gives no finite pose for them.
pub fn fk_line(robot: &Robot, line: &str) -> Result<Value, String> {
    let joints: Joints = parse(line)?;
    if let Some(e) = joints_error("", &joints) {
        return Err(e);
    }
    let f = robot.forward(&joints);
    let p = f.tip_in_base();
    let z = f.tip_z_in_base();
    if !(p.iter().chain(z.iter()).all(|x| x.is_finite()) && f.theta_p_rad.is_finite() && f.theta_d_rad.is_finite()) {
        return Err("the model gives no finite pose for these joints".to_owned());
    }
    let v = f.joints.to_vector();
    let in_range = robot.joints.as_array().iter().zip(v.iter()).all(|(r, x)| r.contains(*x));
    let jac = robot.jacobian(&f.joints);
    Ok(json!({
        "p": [p.x, p.y, p.z],
        "z": [z.x, z.y, z.z],
        "theta_p": f.theta_p_rad,
        "theta_d": f.theta_d_rad,
        "d_d": f.joints.d_d_mm,
        "phi_d": f.joints.phi_d_rad,
        "nested": f.nested,
        "in_range": in_range,
        // JSON has no infinity: a rank loss shows as a null condition number.
        "jacobian": { "rank": jac.rank, "condition": jac.condition.is_finite().then_some(jac.condition), "singular": jac.singular },
    }))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct IkLine {
    p: [f64; 3],
    #[serde(default)]
    z: Option<[f64; 3]>,
    #[serde(default)]
    seed: Option<Joints>,
}

fn status_name(s: IkStatus) -> &'static str {
    match s {
        IkStatus::Converged => "converged",
        IkStatus::PositionOnly => "position_only",
        IkStatus::Unreachable => "unreachable",
    }
}

fn target_of(line: &IkLine) -> Result<IkTarget, String> {
    finite3("p", &line.p, INPUT_LIMIT)?;
    let z_in_base = match line.z {
        None => None,
        Some(z) => {
            finite3("z", &z, f64::MAX)?;
            Some(unit_direction(z).ok_or_else(|| "field `z`: zero-length direction".to_owned())?)
        }
    };
    Ok(IkTarget {
        tip_in_base: Point3::from(line.p),
        z_in_base,
    })
}

/// One line of `kin ik`: its answer, or why there is none.
///
/// # Errors
/// Not the target JSON, a coordinate not finite or beyond ±[`INPUT_LIMIT`]
/// mm, a zero direction, or a seed as [`fk_line`] refuses joints.
pub fn ik_line(solver: &IkSolver, previous: &mut Option<Joints>, line: &str) -> Result<Value, String> {
    let input: IkLine = parse(line)?;
    let target = target_of(&input)?;
    if let Some(e) = input.seed.as_ref().and_then(|s| joints_error("seed.", s)) {
        return Err(e);
    }
    let seed = input.seed.or(*previous);
    let start = Instant::now();
    let s = solver.solve(&target, seed.as_ref());
    let solve_us = start.elapsed().as_secs_f64() * 1e6;
    *previous = Some(s.joints);
    Ok(json!({
        "status": status_name(s.status),
        "joints": s.joints,
        "p_err_mm": s.p_err_mm,
        "z_err": s.z_err,
        "iterations": s.iterations,
        "solve_us": solve_us,
    }))
}

fn path_report(name: &str, solver: &IkSolver, targets: &[IkTarget]) -> Value {
    let mut times = Vec::with_capacity(targets.len());
    let rep = paths::follow_with(solver, targets, |solve| {
        let start = Instant::now();
        let s = solve();
        times.push(start.elapsed().as_secs_f64() * 1e6);
        s
    });
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let steps: Vec<Value> = rep
        .steps
        .iter()
        .zip(&times)
        .map(|(s, us)| {
            let p = s.target.tip_in_base;
            json!({
                "target": [p.x, p.y, p.z],
                "status": status_name(s.solution.status),
                "p_err_mm": s.solution.p_err_mm,
                "joints": s.solution.joints,
                "iterations": s.solution.iterations,
                "solve_us": us,
            })
        })
        .collect();
    json!({
        "path": name,
        "points": rep.steps.len(),
        "rmse_mm": rep.rmse_mm,
        "max_err_mm": rep.max_err_mm,
        "converged": rep.converged,
        "position_only": rep.position_only,
        "unreachable": rep.unreachable,
        "solve_us_median": sorted.get(sorted.len() / 2).copied().unwrap_or(0.0),
        "solve_us_max": sorted.last().copied().unwrap_or(0.0),
        "paper": if name == "spiral" {
            json!({ "rmse_mm": 0.09, "max_err_mm": 0.23, "solve_s": 0.4, "note": "simulation, MATLAB" })
        } else {
            json!({ "rmse_mm": 1.1, "max_err_mm": 2.0, "note": "measured on the robot (model error included)" })
        },
        "steps": steps,
    })
}

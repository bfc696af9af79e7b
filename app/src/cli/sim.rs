//! `dissector-console sim --serial PATH | --udp ADDR`: the simulated
//! actuation unit as a process speaking the real protocol. It wakes as
//! `--power-on` says (at its zeros, near them, or anywhere in its ranges),
//! with a boot identifier drawn from the system's entropy, as hardware's;
//! lines on its stdin power-cycle it or inject a fault (`power-cycle
//! random 7`, `fault slip:1`); `--truth-file` writes where its tube really
//! is (for tests that play the operator).

use crate::cli::calibrate::parse_fault;
use clap::{Args, ValueEnum};
use dissector_device::server::{SerialUnitPort, UdpUnitPort, UnitPort, serve};
use dissector_device::sim::{PowerOn, SimConfig, SimUnit};
use serde_json::json;
use std::hash::{BuildHasher, Hasher};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

/// Where the unit wakes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PowerOnArg {
    /// At its joints' zeros.
    Zero,
    /// Within a few motor turns of them (parked by hand).
    Near,
    /// Anywhere within its joint ranges (moved while switched off).
    Random,
}

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Serial device to serve on (for example one end of a pseudo-terminal pair).
    #[arg(long, value_name = "PATH", required_unless_present = "udp", conflicts_with = "udp")]
    serial: Option<String>,
    /// UDP address to serve on, for example 127.0.0.1:5005.
    #[arg(long, value_name = "ADDR")]
    udp: Option<SocketAddr>,
    /// Baud rate of the serial port.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// Seed of the unit's noise and of where it wakes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A unit of its own identity, to calibrate (its magnets and gears
    /// follow its serial); without, demo mode's ideal unit.
    #[arg(long)]
    uncalibrated: bool,
    /// Where the unit wakes (default: at its zeros; near them with --uncalibrated).
    #[arg(long, value_enum)]
    power_on: Option<PowerOnArg>,
    /// Serial number the unit reports.
    #[arg(long, default_value = "SIM-0001", value_parser = unit_serial)]
    unit_serial: String,
    /// Pose as hardware: the HelloReply says it is not simulated.
    #[arg(long)]
    as_hardware: bool,
    /// Write the unit's boot identifier and true joints (JSON) to this file
    /// every 50 ms, replaced whole.
    #[arg(long, value_name = "FILE")]
    truth_file: Option<PathBuf>,
}

fn power_on(a: PowerOnArg) -> PowerOn {
    match a {
        PowerOnArg::Zero => PowerOn::AtZero,
        PowerOnArg::Near => PowerOn::NearZero,
        PowerOnArg::Random => PowerOn::Random,
    }
}

/// 32 bits of the system's entropy (std's hash seed), never 0.
fn fresh_boot_id() -> u32 {
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    (h.finish() as u32).max(1)
}

/// A serial number the protocol carries: 1 to 32 bytes of printable ASCII.
fn unit_serial(text: &str) -> Result<String, String> {
    let max = dissector_device::protocol::MAX_SERIAL_BYTES;
    if text.is_empty() || text.len() > max || !text.chars().all(|c| c.is_ascii_graphic()) {
        return Err(format!(
            "{:?}: a unit serial is 1 to {max} printable ASCII characters (no spaces)",
            crate::limits::quote(text, crate::limits::QUOTE_MAX_CHARS)
        ));
    }
    Ok(text.to_owned())
}

/// Lines of stdin, read on their own thread (bounded: a command is short).
fn stdin_lines() -> Receiver<String> {
    let (tx, rx) = std::sync::mpsc::channel();
    let _ = std::thread::Builder::new().name("sim stdin".into()).spawn(move || {
        for line in crate::limits::lines_of_at_most(std::io::stdin().lock(), 1024) {
            let line = match line {
                Ok(l) => l.trim().to_owned(),
                Err(e) => {
                    eprintln!("dissector-console sim: stdin {e}");
                    continue; // a line that ends the input ends the loop
                }
            };
            if tx.send(line).is_err() {
                return;
            }
        }
    });
    rx
}

/// One stdin command, done to `unit`; what happened, in words.
fn command(unit: &mut SimUnit, line: &str) -> String {
    let words: Vec<&str> = line.split_whitespace().collect();
    match words.as_slice() {
        ["power-cycle", rest @ ..] => {
            let how = match rest.first().copied().unwrap_or("as-left") {
                "zero" => PowerOn::AtZero,
                "near" => PowerOn::NearZero,
                "random" => PowerOn::Random,
                "as-left" => PowerOn::AsLeft,
                other => {
                    return format!(
                        "power-cycle {:?}: zero, near, random or as-left",
                        crate::limits::quote(other, crate::limits::QUOTE_MAX_CHARS)
                    );
                }
            };
            let seed = rest
                .get(1)
                .and_then(|s| s.parse().ok())
                .unwrap_or_else(|| u64::from(fresh_boot_id()));
            unit.power_cycle(how, seed);
            unit.set_boot_id(fresh_boot_id());
            format!("power-cycled ({how:?}, seed {seed}): boot {:08x}", unit.boot_id())
        }
        ["fault", spec] => match parse_fault(spec) {
            Ok(f) => {
                unit.inject(f);
                format!("fault {f:?} injected")
            }
            Err(e) => e,
        },
        [] => String::new(),
        _ => format!("{line:?}: commands are `power-cycle [zero|near|random|as-left] [seed]` and `fault KIND:N`"),
    }
}

/// Writes the unit's truth to `path`, replaced whole.
fn write_truth(path: &std::path::Path, unit: &SimUnit) {
    let j = unit.true_joints();
    let doc = json!({
        "boot_id": unit.boot_id(),
        "joints": { "q_p": j.q_p_mm, "d_p": j.d_p_mm, "phi_p": j.phi_p_rad, "q_d": j.q_d_mm, "d_d": j.d_d_mm, "phi_d": j.phi_d_rad },
    });
    let tmp = path.with_extension("tmp");
    if std::fs::write(&tmp, doc.to_string()).is_ok() {
        let _ = std::fs::rename(&tmp, path);
    }
}

pub fn run(args: SimArgs) -> ExitCode {
    let cfg = SimConfig {
        serial: args.unit_serial.clone(),
        reports_simulated: !args.as_hardware,
        ..SimConfig::default()
    };
    let mut unit = match (args.uncalibrated, args.power_on) {
        (false, None) => SimUnit::calibrated(cfg, args.seed),
        (true, None) => SimUnit::new(cfg, args.seed),
        (false, Some(p)) => {
            let mut u = SimUnit::calibrated(cfg, args.seed);
            u.power_cycle(power_on(p), args.seed);
            u
        }
        (true, Some(p)) => SimUnit::powered_on(cfg, args.seed, power_on(p)),
    };
    unit.set_boot_id(fresh_boot_id());
    let mut port: Box<dyn UnitPort> = if let Some(path) = &args.serial {
        match serialport::new(path, args.baud).timeout(Duration::ZERO).open_native() {
            Ok(p) => {
                eprintln!("dissector-console sim: unit {} on serial {path}", args.unit_serial);
                Box::new(SerialUnitPort(p))
            }
            Err(e) => {
                eprintln!("dissector-console sim: cannot open serial port {path}: {e}");
                return ExitCode::from(2);
            }
        }
    } else if let Some(addr) = args.udp {
        match UdpUnitPort::bind(addr) {
            Ok(p) => {
                eprintln!("dissector-console sim: unit {} on UDP {addr}", args.unit_serial);
                Box::new(p)
            }
            Err(e) => {
                eprintln!("dissector-console sim: {e}");
                return ExitCode::from(2);
            }
        }
    } else {
        eprintln!("dissector-console sim: give --serial PATH or --udp ADDR");
        return ExitCode::from(2);
    };
    eprintln!("dissector-console sim: boot {:08x}", unit.boot_id());
    let start = Instant::now();
    let mut last_error: Option<String> = None;
    let lines = stdin_lines();
    let mut last_truth: Option<Instant> = None;
    serve(
        port.as_mut(),
        &mut unit,
        &mut || start.elapsed().as_micros() as u64,
        &mut || std::thread::sleep(Duration::from_micros(200)),
        &|| false,
        &mut |e| {
            // say each new error once, not every poll
            let text = e.to_string();
            if last_error.as_deref() != Some(&text) {
                eprintln!("dissector-console sim: {text}");
                last_error = Some(text);
            }
        },
        &mut |unit| {
            while let Ok(line) = lines.try_recv() {
                let said = command(unit, &line);
                if !said.is_empty() {
                    eprintln!("dissector-console sim: {said}");
                }
            }
            if let Some(path) = &args.truth_file
                && last_truth.is_none_or(|t| t.elapsed() >= Duration::from_millis(50))
            {
                write_truth(path, unit);
                last_truth = Some(Instant::now());
            }
        },
    );
    ExitCode::SUCCESS
}

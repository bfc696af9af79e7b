//! `dissector-console sim --serial PATH | --udp ADDR`: the simulated
//! actuation unit as a process speaking the real protocol.

use clap::Args;
use dissector_device::server::{SerialUnitPort, UdpUnitPort, UnitPort, serve};
use dissector_device::sim::{SimConfig, SimUnit};
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::{Duration, Instant};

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
    /// Seed of the unit's noise and of its hidden offsets.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Hidden, seeded zero offsets and hall origins (a unit to calibrate);
    /// without, the unit powers up at the joints' true zero.
    #[arg(long)]
    uncalibrated: bool,
    /// Serial number the unit reports.
    #[arg(long, default_value = "SIM-0001")]
    unit_serial: String,
}

pub fn run(args: SimArgs) -> ExitCode {
    let cfg = SimConfig {
        serial: args.unit_serial.clone(),
        ..SimConfig::default()
    };
    let mut unit = if args.uncalibrated {
        SimUnit::new(cfg, args.seed)
    } else {
        SimUnit::calibrated(cfg, args.seed)
    };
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
        unreachable!("clap requires one of --serial, --udp");
    };
    let start = Instant::now();
    let mut last_error: Option<String> = None;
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
    );
    ExitCode::SUCCESS
}

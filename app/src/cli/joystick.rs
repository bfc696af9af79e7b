//! `dissector-console joystick-sim --target ADDR --key HEX`: a wireless
//! joystick emulated from the terminal or a script.
//!
//! Each stdin line is one state, JSON:
//! `{"x":0.5,"y":0,"segment":"distal","buttons":["deadman"],"hold_ms":200}`
//! (all fields optional; x, y in [-1, 1]). The current state is sent at
//! 100 Hz; a line with `hold_ms` is held that long before the next line is
//! read. At the end of input the joystick falls silent, as when it is
//! switched off: the console releases the deadman 100 ms later.

use crate::limits::{QUOTE_MAX_CHARS, lines, quote};
use clap::Args;
use dissector_device::joystick::{JoystickState, PairingKey, SegmentSwitch, button, encode};
use serde::Deserialize;
use std::net::{SocketAddr, UdpSocket};
use std::process::ExitCode;
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

#[derive(Debug, Args)]
pub struct JoystickArgs {
    /// The console's joystick address, for example 127.0.0.1:5006.
    #[arg(long, value_name = "ADDR")]
    target: SocketAddr,
    /// Pairing key, 64 hex digits.
    #[arg(long, value_name = "HEX")]
    key: String,
    /// This joystick's id.
    #[arg(long, default_value_t = 1)]
    device_id: u32,
    /// Packets per second.
    #[arg(long, default_value_t = 100, value_parser = crate::limits::whole_in(1, 1000))]
    rate_hz: u64,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct Line {
    #[serde(default)]
    x: f64,
    #[serde(default)]
    y: f64,
    #[serde(default)]
    segment: Option<String>,
    #[serde(default)]
    buttons: Vec<String>,
    #[serde(default)]
    hold_ms: Option<u64>,
}

/// The longest a line may hold its state, ms.
const MAX_HOLD_MS: u64 = 3_600_000;

fn state_of(line: &Line) -> Result<JoystickState, String> {
    if !(line.x.is_finite() && line.y.is_finite()) {
        return Err("x and y must be finite numbers".into());
    }
    let segment = match line.segment.as_deref() {
        None | Some("proximal") => SegmentSwitch::Proximal,
        Some("distal") => SegmentSwitch::Distal,
        Some(other) => return Err(format!("segment `{}`: expected proximal or distal", quote(other, QUOTE_MAX_CHARS))),
    };
    if line.hold_ms.is_some_and(|ms| ms > MAX_HOLD_MS) {
        return Err(format!(
            "hold_ms {}: allowed 0 … {MAX_HOLD_MS} (an hour)",
            line.hold_ms.unwrap_or(0)
        ));
    }
    let mut buttons = 0;
    for b in &line.buttons {
        buttons |= match b.as_str() {
            "deadman" => button::DEADMAN,
            "estop" => button::ESTOP,
            "mode" => button::MODE,
            "advance" => button::ADVANCE,
            "retract" => button::RETRACT,
            "clutch" => button::CLUTCH,
            other => {
                return Err(format!(
                    "button `{}`: expected deadman, estop, mode, advance, retract or clutch",
                    quote(other, QUOTE_MAX_CHARS)
                ));
            }
        };
    }
    Ok(JoystickState {
        x: line.x.clamp(-1.0, 1.0),
        y: line.y.clamp(-1.0, 1.0),
        segment,
        buttons,
    })
}

pub fn run(args: JoystickArgs) -> ExitCode {
    let key = match PairingKey::from_hex(&args.key) {
        Ok(k) => k,
        Err(e) => {
            eprintln!("dissector-console joystick-sim: --key: {e}");
            return ExitCode::from(2);
        }
    };
    let socket = match UdpSocket::bind(if args.target.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("dissector-console joystick-sim: cannot open a UDP socket: {e}");
            return ExitCode::from(2);
        }
    };
    // Lines come from a reader thread, so a terminal's pauses never stop the stream.
    let (tx, rx) = mpsc::sync_channel::<Result<(JoystickState, Option<u64>), String>>(16);
    std::thread::Builder::new()
        .name("joystick-stdin".into())
        .spawn(move || {
            for (k, line) in lines(std::io::stdin().lock()).enumerate() {
                let n = k + 1;
                let parsed = match line {
                    Err(e) => Err(e.to_string()),
                    Ok(text) if text.trim().is_empty() => continue,
                    Ok(text) => serde_json::from_str::<Line>(&text)
                        .map_err(|e| quote(&e.to_string(), 200))
                        .and_then(|l| state_of(&l).map(|s| (s, l.hold_ms)))
                        .map_err(|e| format!("line {n}: {e}")),
                };
                if tx.send(parsed).is_err() {
                    break;
                }
            }
        })
        .expect("spawn the stdin reader");

    // The counter starts at the wall clock in microseconds, so it keeps
    // growing across restarts of the joystick (replay protection).
    let mut counter = SystemTime::now().duration_since(UNIX_EPOCH).map_or(1, |d| d.as_micros() as u64);
    let period = Duration::from_micros(1_000_000 / args.rate_hz.clamp(1, 1000));
    let mut current: Option<JoystickState> = None;
    let mut hold_until: Option<Instant> = None;
    let mut exit = ExitCode::SUCCESS;
    let mut input_done = false;
    loop {
        let now = Instant::now();
        if hold_until.is_none_or(|t| now >= t) {
            hold_until = None;
            match rx.try_recv() {
                Ok(Ok((s, hold))) => {
                    current = Some(s);
                    hold_until = hold.map(|ms| now + Duration::from_millis(ms));
                }
                Ok(Err(e)) => {
                    eprintln!("dissector-console joystick-sim: {e}");
                    exit = ExitCode::from(1);
                }
                Err(mpsc::TryRecvError::Empty) => {}
                Err(mpsc::TryRecvError::Disconnected) => input_done = true,
            }
        }
        if input_done && hold_until.is_none() {
            return exit;
        }
        if let Some(s) = &current {
            counter += 1;
            if let Err(e) = socket.send_to(&encode(&key, args.device_id, counter, s), args.target)
                && e.kind() != std::io::ErrorKind::ConnectionRefused
            {
                eprintln!("dissector-console joystick-sim: send to {}: {e}", args.target);
            }
        }
        std::thread::sleep(period);
    }
}

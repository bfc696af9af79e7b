//! What the control loop hands out for the session's record: one
//! [`Record`] per tick, input sample, log line, fault and second of loop
//! figures, given to a [`RecordSink`] that never makes the loop wait. The
//! sink is implemented elsewhere (`session::record`, the MCAP writer); the
//! loop knows only this trait. Imports only `control::contract`.

use crate::control::contract::InputSample;
use serde::Serialize;

/// One record of the session. Times are the console clock, microseconds.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
// Ticks are nearly every record: boxing them would allocate on the control
// thread a thousand times a second to save channel slots.
#[allow(clippy::large_enum_variant)]
pub enum Record {
    /// Every control tick.
    Tick(TickRecord),
    /// A new input sample.
    Input(InputSample),
    /// A log line (mode changes, faults, warnings are all said there).
    Log(LogRecord),
    /// A new fault of the device.
    Fault(LogRecord),
    /// Loop figures, once a second.
    Stats(StatsRecord),
    /// An image of the endoscope panel, JPEG (from the screen's video tap,
    /// never from the control loop).
    Image(ImageRecord),
}

/// One endoscope image as the panel showed it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageRecord {
    pub t_us: u64,
    /// JPEG bytes (written as Foxglove's `CompressedImage`, base64 in JSON).
    #[serde(skip)]
    pub jpeg: std::sync::Arc<Vec<u8>>,
}

impl Record {
    /// The console clock of the record, µs.
    #[must_use]
    pub fn t_us(&self) -> u64 {
        match self {
            Record::Tick(r) => r.t_us,
            Record::Input(r) => r.t_us,
            Record::Log(r) | Record::Fault(r) => r.t_us,
            Record::Stats(r) => r.t_us,
            Record::Image(r) => r.t_us,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TickRecord {
    pub t_us: u64,
    pub mode: &'static str,
    pub segment: &'static str,
    pub deadman: bool,
    pub enabled: bool,
    pub estop: bool,
    /// Joints sent to the unit (mm, rad), if any.
    pub commanded: Option<dissector_core::Joints>,
    /// Joints measured from the magnetic encoders.
    pub measured: Option<dissector_core::Joints>,
    /// Motor targets sent, motor counts.
    pub motor_targets: Option<[i32; 6]>,
    /// Magnetic-encoder counts of the last telemetry.
    pub magnetic_counts: Option<[i32; 6]>,
    /// Tip mode's tracking ([`crate::control::contract::TrackState::NAMES`]):
    /// "Converged", "CatchingUp", "PositionOnly" or "Unreachable" (only when
    /// the target is outside the workspace).
    pub ik_status: Option<&'static str>,
    /// How far the commanded tip is from the target asked, mm (tip mode).
    pub tracking_lag_mm: Option<f64>,
    /// Wall time of this tick's inverse solve, microseconds (tip mode).
    pub ik_us: Option<f64>,
    /// FK + Jacobian evaluations of that solve.
    pub ik_iterations: Option<u32>,
    pub out_of_reach: bool,
    /// With a phantom (demo mode): the tube's closest approach to the
    /// vessel wall, mm (negative: into it), at the last measurement (every
    /// 20 ms), and the tip's distance to the clot's surface.
    pub wall_clearance_mm: Option<f64>,
    pub clot_distance_mm: Option<f64>,
    /// The demo tour's chapter while it runs.
    pub tour_chapter: Option<&'static str>,
    /// Work of the previous iteration, microseconds.
    pub work_us: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogRecord {
    pub t_us: u64,
    pub severity: String,
    pub text: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatsRecord {
    pub t_us: u64,
    pub rate_hz: f64,
    pub jitter_p99_us: f64,
    pub overruns: u64,
    pub late_ticks: u64,
    pub latency_p99_us: f64,
    pub work_p99_us: f64,
}

/// Where the loop's records go. `emit` never blocks: a sink that is behind
/// drops the record and counts it.
pub trait RecordSink: Send {
    fn emit(&self, r: Record);
    /// The recorder's latest sentence for the operator (disk space, a write
    /// error), once.
    fn take_notice(&self) -> Option<String>;
}

//! Replay of a recorded session in the console: the recording's ticks and
//! log served as snapshots at a playback position, so that the 3D view, the
//! plots and the log show the recorded session. A replay has no device at
//! all: nothing can reach a unit.

use crate::control::contract::{
    CalibrationState, ControlPort, HistorySample, HomingState, InputSource, Intent, LogLine, LoopStats, Mode, Playback, SegmentSel,
    Severity, Snapshot, TrackState, Tracking,
};
use crate::session::read::read_recording;
use dissector_core::Joints;
use dissector_device::link::LinkState;
use dissector_device::supervisor::DeviceSnapshot;
use std::cell::RefCell;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// One recorded tick, as replay needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct Tick {
    pub t_us: u64,
    pub mode: Mode,
    pub segment: SegmentSel,
    pub deadman: bool,
    pub enabled: bool,
    pub estop: bool,
    pub commanded: Option<Joints>,
    pub measured: Option<Joints>,
    /// Tip mode's tracking as recorded.
    pub tracking: Option<Tracking>,
    pub clot_distance_mm: Option<f64>,
}

/// The tracking a tick records: its `ik_status` and `tracking_lag_mm`. A
/// recording from before "CatchingUp" was named said "Unreachable" also
/// for a target the step limit held back; its `out_of_reach` told them
/// apart.
fn tracking(v: &serde_json::Value) -> Option<Tracking> {
    let mut state = v["ik_status"].as_str().and_then(TrackState::from_name)?;
    if state == TrackState::OutOfReach && v["out_of_reach"].as_bool() == Some(false) {
        state = TrackState::CatchingUp;
    }
    let lag_mm = v["tracking_lag_mm"].as_f64().filter(|x| x.is_finite()).unwrap_or(0.0);
    Some(Tracking { state, lag_mm })
}

/// A recording loaded for replay.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    pub ticks: Vec<Tick>,
    pub log: Vec<LogLine>,
    pub unit_serial: Option<String>,
    /// What of the file was lost, in words, when it is damaged.
    pub damage: Option<String>,
    /// The endoscope video: (console clock µs, JPEG), in time order.
    pub images: Vec<(u64, Arc<Vec<u8>>)>,
}

/// Joints of a recorded tick, if they are joints the model takes (a
/// damaged or crafted file may hold any number).
fn joints(v: &serde_json::Value) -> Option<Joints> {
    serde_json::from_value::<Joints>(v.clone())
        .ok()
        .filter(|j| j.first_outside_input_limit().is_none())
}

impl Recording {
    /// Reads a console recording (also one cut short).
    ///
    /// # Errors
    /// Not readable, not MCAP, or no tick in it.
    pub fn load(path: &Path) -> Result<Self, String> {
        let mut rec = Recording::default();
        let file = read_recording(path)?;
        let epoch_ns = file.clock_epoch_unix_ns();
        if file.damage.any() {
            rec.damage = Some(file.damage.sentence(epoch_ns));
        }
        for (topic, log_time, v) in file.messages {
            let t_us = v["t_us"].as_u64().unwrap_or(log_time.saturating_sub(epoch_ns) / 1000);
            match topic.as_str() {
                "/control/tick" => rec.ticks.push(Tick {
                    t_us,
                    mode: if v["mode"] == "tip" { Mode::Tip } else { Mode::Segment },
                    segment: if v["segment"] == "proximal" {
                        SegmentSel::Proximal
                    } else {
                        SegmentSel::Distal
                    },
                    deadman: v["deadman"].as_bool().unwrap_or(false),
                    enabled: v["enabled"].as_bool().unwrap_or(false),
                    estop: v["estop"].as_bool().unwrap_or(false),
                    commanded: joints(&v["commanded"]),
                    measured: joints(&v["measured"]),
                    tracking: tracking(&v),
                    clot_distance_mm: v["clot_distance_mm"].as_f64().filter(|x| x.is_finite()),
                }),
                crate::session::channels::IMAGE_TOPIC => {
                    use base64::Engine;
                    let jpeg = v["data"]
                        .as_str()
                        .and_then(|d| base64::engine::general_purpose::STANDARD.decode(d).ok())
                        .filter(|b| b.starts_with(&[0xff, 0xd8]));
                    if let Some(jpeg) = jpeg {
                        rec.images.push((log_time.saturating_sub(epoch_ns) / 1000, Arc::new(jpeg)));
                    }
                }
                "/log" => rec.log.push(LogLine {
                    t_us,
                    severity: match v["severity"].as_str() {
                        Some("Warning") => Severity::Warning,
                        Some("Error") => Severity::Error,
                        _ => Severity::Info,
                    },
                    // a log line of a crafted file is cut to what a screen shows
                    text: crate::limits::quote(v["text"].as_str().unwrap_or_default(), 2000),
                }),
                _ => {}
            }
        }
        rec.log.sort_by_key(|l| l.t_us);
        rec.images.sort_by_key(|i| i.0);
        if rec.ticks.is_empty() {
            return Err(format!("{}: no control ticks to replay", path.display()));
        }
        rec.ticks.sort_by_key(|t| t.t_us);
        // the session starts where the unit first answered
        if let Some(k) = rec.ticks.iter().position(|t| t.commanded.or(t.measured).is_some()) {
            rec.ticks.drain(..k);
        }
        Ok(rec)
    }

    /// The model's tip at every tick: FK of the measured joints, the
    /// commanded ones where nothing was measured.
    #[must_use]
    pub fn model_track(&self, robot: &dissector_core::Robot) -> Vec<dissector_core::validation::TimedPoint> {
        self.ticks
            .iter()
            .filter_map(|t| {
                t.measured.or(t.commanded).map(|j| dissector_core::validation::TimedPoint {
                    t_s: t.t_us as f64 * 1e-6,
                    p: robot.forward(&j).tip_in_base(),
                })
            })
            .collect()
    }

    /// (first, last) tick time, microseconds.
    #[must_use]
    pub fn span_us(&self) -> (u64, u64) {
        (self.ticks.first().map_or(0, |t| t.t_us), self.ticks.last().map_or(0, |t| t.t_us))
    }

    /// What the screen shows at `t_us`.
    #[must_use]
    pub fn snapshot_at(&self, t_us: u64) -> Snapshot {
        let k = self.ticks.partition_point(|t| t.t_us <= t_us).saturating_sub(1);
        let tick = &self.ticks[k];
        let history: Vec<HistorySample> = self.ticks[..=k]
            .iter()
            .rev()
            .take_while(|t| tick.t_us - t.t_us <= 10_000_000)
            .step_by(100)
            .filter_map(|t| t.commanded.or(t.measured).map(|c| (t.t_us as f64 * 1e-6, c, t.measured)))
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        // the last lines up to now, as many as the live console's log keeps
        // (a crafted recording may hold millions)
        let upto = self.log.partition_point(|l| l.t_us <= t_us);
        let log: Vec<LogLine> = self
            .log
            .get(upto.saturating_sub(REPLAY_LOG_LINES)..upto)
            .unwrap_or_default()
            .to_vec();
        Snapshot {
            t_us,
            mode: tick.mode,
            segment: tick.segment,
            deadman: tick.deadman,
            clutch: false,
            scale: 1.0,
            source: InputSource::None,
            tour: None,
            device: DeviceSnapshot {
                link: LinkState::Connected,
                unit: None,
                unit_state: None,
                enabled: tick.enabled,
                estop: tick.estop,
                faults: Vec::new(),
                commanded: tick.commanded,
                measured: tick.measured,
                limited: [false; 6],
                telemetry: None,
                sensors: None,
            },
            tracking: tick.tracking,
            singular: false,
            target_in_base: None,
            log: Arc::new(log),
            stats: LoopStats::default(),
            history: Arc::new(history),
            stick: [0.0; 2],
            clearance: None,
            clot_distance_mm: tick.clot_distance_mm,
            replay: true,
            calibration: CalibrationState::Waiting,
            homing: HomingState::Unknown,
            wizard: None,
        }
    }
}

/// Log lines a replayed snapshot carries, as the live console's journal.
const REPLAY_LOG_LINES: usize = 200;

struct State {
    position_us: u64,
    playing: bool,
    /// Wall time of the last step while playing.
    last: Option<Instant>,
}

/// A [`ControlPort`] over a recording: intents are refused (there is no
/// device); the position advances with the wall clock while playing.
pub struct ReplayControl {
    rec: Recording,
    state: RefCell<State>,
}

impl ReplayControl {
    #[must_use]
    pub fn new(rec: Recording) -> Self {
        let start = rec.span_us().0;
        Self {
            rec,
            state: RefCell::new(State {
                position_us: start,
                playing: false,
                last: None,
            }),
        }
    }
}

impl ControlPort for ReplayControl {
    fn send(&self, _intent: Intent) -> bool {
        false
    }
    fn latest(&self) -> Option<Arc<Snapshot>> {
        let mut s = self.state.borrow_mut();
        if s.playing {
            let now = Instant::now();
            let dt = s.last.map_or(0, |l| now.duration_since(l).as_micros() as u64);
            s.last = Some(now);
            let end = self.rec.span_us().1;
            s.position_us = (s.position_us + dt).min(end);
            if s.position_us >= end {
                s.playing = false;
                s.last = None;
            }
        }
        Some(Arc::new(self.rec.snapshot_at(s.position_us)))
    }
    fn now_us(&self) -> u64 {
        self.state.borrow().position_us
    }
    fn replay(&self) -> Option<&dyn Playback> {
        Some(self)
    }
}

impl Playback for ReplayControl {
    fn span_us(&self) -> (u64, u64) {
        self.rec.span_us()
    }
    fn position_us(&self) -> u64 {
        self.state.borrow().position_us
    }
    fn seek(&self, t_us: u64) {
        let (a, b) = self.rec.span_us();
        let mut s = self.state.borrow_mut();
        s.position_us = t_us.clamp(a, b);
        s.last = None;
    }
    fn playing(&self) -> bool {
        self.state.borrow().playing
    }
    fn set_playing(&self, on: bool) {
        let mut s = self.state.borrow_mut();
        s.playing = on;
        s.last = on.then(Instant::now);
    }
    fn model_track(&self) -> Vec<dissector_core::validation::TimedPoint> {
        self.rec.model_track(&dissector_core::Robot::default())
    }
    fn damage(&self) -> Option<String> {
        self.rec.damage.clone()
    }
    fn image_at(&self, t_us: u64) -> Option<(u64, Arc<Vec<u8>>)> {
        let k = self.rec.images.partition_point(|i| i.0 <= t_us).checked_sub(1)?;
        self.rec.images.get(k).map(|i| (k as u64, i.1.clone()))
    }
}

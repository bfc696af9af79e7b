//! The recording's channels: each kind of record's topic, schema name and
//! JSON schema (what Foxglove and the `mcap` tools show of a recording).

use crate::control::records::Record;
use serde_json::json;

/// The MCAP channel of each kind of record, in [`channels`] order.
pub fn channel(r: &Record) -> usize {
    match r {
        Record::Tick(_) => 0,
        Record::Input(_) => 1,
        Record::Log(_) => 2,
        Record::Fault(_) => 3,
        Record::Stats(_) => 4,
        Record::Image(_) => 5,
    }
}

/// How many channels a recording has.
pub const CHANNELS: usize = 6;

/// The endoscope video's topic.
pub const IMAGE_TOPIC: &str = "/endoscope/image";

/// (topic, schema name, JSON schema) of each channel, in [`channel`] order.
pub fn channels() -> [(&'static str, &'static str, serde_json::Value); CHANNELS] {
    let joints = json!({
        "type": ["object", "null"],
        "properties": {
            "q_p": {"type": "number", "description": "proximal translation, mm"},
            "d_p": {"type": "number", "description": "proximal pull, mm"},
            "phi_p": {"type": "number", "description": "proximal rotation, rad"},
            "q_d": {"type": "number", "description": "distal translation, mm"},
            "d_d": {"type": "number", "description": "distal pull, mm"},
            "phi_d": {"type": "number", "description": "distal rotation, rad"}
        }
    });
    let counts = json!({"type": ["array", "null"], "items": {"type": "integer"}, "minItems": 6, "maxItems": 6});
    let log = json!({
        "type": "object",
        "properties": {
            "t_us": {"type": "integer"},
            "severity": {"type": "string", "enum": ["Info", "Warning", "Error"]},
            "text": {"type": "string"}
        },
        "required": ["t_us", "severity", "text"]
    });
    [
        (
            "/control/tick",
            "dissector.ControlTick",
            json!({
                "type": "object",
                "properties": {
                    "t_us": {"type": "integer", "description": "console clock, microseconds"},
                    "mode": {"type": "string", "enum": ["segment", "tip"]},
                    "segment": {"type": "string", "enum": ["proximal", "distal"]},
                    "deadman": {"type": "boolean"},
                    "enabled": {"type": "boolean"},
                    "estop": {"type": "boolean"},
                    "commanded": joints,
                    "measured": joints,
                    "motor_targets": counts,
                    "magnetic_counts": counts,
                    "ik_status": {"type": ["string", "null"], "enum": ["Converged", "CatchingUp", "PositionOnly", "Unreachable", null],
                        "description": "tip mode's tracking: Converged (on target), CatchingUp (reachable, held back by the per-tick step limit), PositionOnly (direction not held), Unreachable (outside the workspace only)"},
                    "tracking_lag_mm": {"type": ["number", "null"], "description": "distance from the commanded tip to the target asked, mm (tip mode)"},
                    "ik_us": {"type": ["number", "null"], "description": "wall time of the inverse solve, microseconds"},
                    "ik_iterations": {"type": ["integer", "null"], "description": "FK + Jacobian evaluations of the solve"},
                    "out_of_reach": {"type": "boolean"},
                    "wall_clearance_mm": {"type": ["number", "null"], "description": "the tube's closest approach to the phantom's wall, mm (below 0: contact), measured every 20 ms (demo mode)"},
                    "clot_distance_mm": {"type": ["number", "null"], "description": "the tip's distance to the clot's surface, mm (demo mode)"},
                    "tour_chapter": {"type": ["string", "null"], "description": "the demo tour's chapter while it runs"},
                    "work_us": {"type": "number"}
                },
                "required": ["t_us", "mode", "segment", "deadman", "enabled", "estop"]
            }),
        ),
        (
            "/input",
            "dissector.Input",
            json!({
                "type": "object",
                "properties": {
                    "t_us": {"type": "integer"},
                    "source": {"type": "string"},
                    "x": {"type": "number"}, "y": {"type": "number"},
                    "advance": {"type": "number"}, "retract": {"type": "number"},
                    "deadman": {"type": "boolean"}, "clutch": {"type": "boolean"},
                    "segment": {"type": ["string", "null"], "enum": ["proximal", "distal", null]},
                    "toggle_segment": {"type": "boolean"}, "estop": {"type": "boolean"}
                },
                "required": ["t_us", "source", "x", "y", "deadman"]
            }),
        ),
        ("/log", "dissector.Log", log.clone()),
        ("/device/fault", "dissector.Fault", log),
        (
            "/control/stats",
            "dissector.LoopStats",
            json!({
                "type": "object",
                "properties": {
                    "t_us": {"type": "integer"},
                    "rate_hz": {"type": "number"},
                    "jitter_p99_us": {"type": "number"},
                    "overruns": {"type": "integer"},
                    "late_ticks": {"type": "integer"},
                    "latency_p99_us": {"type": "number"},
                    "work_p99_us": {"type": "number"}
                },
                "required": ["t_us", "rate_hz"]
            }),
        ),
        (
            IMAGE_TOPIC,
            // Foxglove's well-known schema, its fields as Foxglove documents
            // them; in JSON the bytes field is base64
            "foxglove.CompressedImage",
            json!({
                "title": "foxglove.CompressedImage",
                "description": "A compressed image",
                "type": "object",
                "properties": {
                    "timestamp": {
                        "type": "object",
                        "title": "time",
                        "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}},
                        "description": "Timestamp of image"
                    },
                    "frame_id": {"type": "string", "description": "Frame of reference for the image"},
                    "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
                    "format": {"type": "string", "description": "Image format: jpeg"}
                }
            }),
        ),
    ]
}

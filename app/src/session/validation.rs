//! The model's tip against an external tracker's, over a recorded session:
//! the model track from a recording, tracker CSV (NDI Aurora export style),
//! the report as JSON and every pair as CSV. Used by `validate` and by the
//! replay screen's validation panel.

// A parser of outside input: no unwrap, no unchecked index (a crafted
// input must give an error, never a panic).
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::indexing_slicing))]

use dissector_core::Robot;
use dissector_core::validation::{TimedPoint, Validation, bending_plane_deg, validate};
use nalgebra::Point3;
use serde_json::json;
use std::path::Path;

/// The model's tip track from a recording, with what the file says of its
/// clock and its damage.
#[derive(Debug, Clone)]
pub struct ModelTrack {
    /// FK of the measured joints (the commanded ones where nothing was
    /// measured) at every recorded tick, in session seconds (the console
    /// clock).
    pub points: Vec<TimedPoint>,
    /// The Unix time of the console clock's zero, seconds (0 when the
    /// recording does not say).
    pub clock_epoch_unix_s: f64,
    pub damage: crate::session::read::Damage,
}

/// [`ModelTrack`] of the recording at `path`. A damaged recording is read
/// around its damage; the damage is in the result.
///
/// # Errors
/// The file cannot be read or holds no tick.
pub fn model_track(path: &Path, robot: &Robot) -> Result<ModelTrack, String> {
    let file = crate::session::read::read_recording(path)?;
    let mut points = Vec::new();
    for (topic, log_time, v) in &file.messages {
        if topic != "/control/tick" {
            continue;
        }
        let Some(j) = v.get("measured").filter(|m| m.is_object()).or_else(|| v.get("commanded")) else {
            continue;
        };
        // session seconds: the message's own clock (log times are UTC)
        let t_s = v
            .get("t_us")
            .and_then(serde_json::Value::as_u64)
            .map_or(*log_time as f64 * 1e-9, |t| t as f64 * 1e-6);
        // joints the model takes (a crafted file may hold any number)
        if let Ok(j) = serde_json::from_value::<dissector_core::Joints>(j.clone())
            && j.first_outside_input_limit().is_none()
        {
            points.push(TimedPoint {
                t_s,
                p: robot.forward(&j).tip_in_base(),
            });
        }
    }
    if points.is_empty() {
        return Err(format!("{}: no control ticks with joints", path.display()));
    }
    points.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    Ok(ModelTrack {
        points,
        clock_epoch_unix_s: file.clock_epoch_unix_ns() as f64 * 1e-9,
        damage: file.damage,
    })
}

/// Tracker samples from CSV text: a header naming the columns (timestamp or
/// time, x or tx, y or ty, z or tz, optional quality; case-insensitive),
/// then one sample a line. Lines with a missing or non-numeric value (a
/// "Missing" sensor) are skipped and counted.
///
/// # Errors
/// No header with those columns, or no usable line.
pub fn parse_tracker(name: &str, text: &str) -> Result<(Vec<TimedPoint>, usize), String> {
    use crate::limits::{LINE_MAX_BYTES, QUOTE_MAX_CHARS, quote, size_text};
    // numbered lines, blank ones left out
    let mut lines = text
        .split('\n')
        .enumerate()
        .map(|(i, l)| (i + 1, l.strip_suffix('\r').unwrap_or(l)))
        .filter(|(_, l)| !l.trim().is_empty());
    let too_long = |n: usize| {
        format!(
            "{name}: line {n}: longer than {}, the limit for a line",
            size_text(LINE_MAX_BYTES as u64)
        )
    };
    let (n, head) = lines.next().ok_or_else(|| format!("{name}: empty"))?;
    if head.len() > LINE_MAX_BYTES {
        return Err(too_long(n));
    }
    let header: Vec<String> = head.split(',').map(|c| c.trim().trim_matches('"').to_ascii_lowercase()).collect();
    let col = |names: &[&str]| header.iter().position(|h| names.contains(&h.as_str()));
    let (Some(ti), Some(xi), Some(yi), Some(zi)) = (
        col(&["timestamp", "time", "t", "t_s"]),
        col(&["x", "tx", "x_mm"]),
        col(&["y", "ty", "y_mm"]),
        col(&["z", "tz", "z_mm"]),
    ) else {
        return Err(format!(
            "{name}: the header must name timestamp, x, y and z columns; it is {:?}",
            quote(head, QUOTE_MAX_CHARS)
        ));
    };
    let mut out: Vec<TimedPoint> = Vec::new();
    let mut skipped = 0;
    for (n, line) in lines {
        if line.len() > LINE_MAX_BYTES {
            return Err(too_long(n));
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let num = |i: usize| f.get(i).and_then(|s| s.trim_matches('"').parse::<f64>().ok());
        // a row that is not numbers (a tracker's "MISSING") is skipped and
        // counted; numbers beyond any tracker's reach are an error
        let (Some(t), Some(x), Some(y), Some(z)) = (num(ti), num(xi), num(yi), num(zi)) else {
            skipped += 1;
            continue;
        };
        if !(t.is_finite() && t.abs() <= TRACKER_TIME_LIMIT_S) {
            return Err(format!(
                "{name}: line {n}: timestamp {} is not a time (allowed ±{TRACKER_TIME_LIMIT_S:e} s)",
                crate::limits::number(t)
            ));
        }
        for (axis, v) in [("x", x), ("y", y), ("z", z)] {
            if !(v.is_finite() && v.abs() <= TRACKER_COORD_LIMIT_MM) {
                return Err(format!(
                    "{name}: line {n}: {axis} = {} mm is beyond any tracker's reach (allowed ±{} mm)",
                    crate::limits::number(v),
                    crate::limits::number(TRACKER_COORD_LIMIT_MM)
                ));
            }
        }
        if let Some(last) = out.last()
            && t <= last.t_s
        {
            return Err(format!(
                "{name}: line {n}: timestamp {t} s is not after the previous sample's {} s (times must increase)",
                last.t_s
            ));
        }
        out.push(TimedPoint {
            t_s: t,
            p: Point3::new(x, y, z),
        });
    }
    if out.is_empty() {
        return Err(format!("{name}: no usable sample"));
    }
    Ok((out, skipped))
}

/// The largest tracker coordinate taken, mm (10 km): anything a tracker
/// writes, a glitch included (the validation reports it as an outlier);
/// beyond it a number is not a measurement.
pub const TRACKER_COORD_LIMIT_MM: f64 = 1.0e7;

/// The largest tracker time taken (s): Unix time until the year 2286.
pub const TRACKER_TIME_LIMIT_S: f64 = 1.0e10;

/// Every paired sample as CSV: time, model tip, tracker tip (base frame),
/// error, bending plane (empty when straight).
#[must_use]
pub fn pairs_csv(v: &Validation) -> String {
    let mut text = String::from("t_s,model_x_mm,model_y_mm,model_z_mm,tracker_x_mm,tracker_y_mm,tracker_z_mm,error_mm,bending_plane_deg\n");
    for (t, m, k, e) in &v.samples {
        let plane = bending_plane_deg(m).map(|p| p.to_string()).unwrap_or_default();
        text.push_str(&format!(
            "{t:.6},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{e:.4},{plane}\n",
            m.x, m.y, m.z, k.x, k.y, k.z
        ));
    }
    text
}

/// The report as JSON: offset, frame, RMSE and maximum, and per bending
/// plane.
#[must_use]
pub fn report_json(v: &Validation) -> serde_json::Value {
    let t = v.base_from_tracker.translation.vector;
    let (roll, pitch, yaw) = v.base_from_tracker.rotation.euler_angles();
    json!({
        "pairs": v.pairs,
        "offset_s": v.offset_s,
        "base_from_tracker": {
            "translation_mm": [t.x, t.y, t.z],
            "rotation_rpy_deg": [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()],
        },
        "rmse_mm": v.rmse_mm,
        "max_mm": v.max_mm,
        "samples_used": v.pairs,
        "tracker_samples": v.tracker_samples,
        "paired": v.paired,
        "overlap": { "tracker_pct": v.tracker_share_pct, "session_pct": v.model_share_pct },
        "outliers": { "count": v.outliers, "worst_mm": v.worst_outlier_mm, "kept": v.outliers_kept },
        "runner_up_minimum": v.runner_up.map(|(s, mm)| json!({ "offset_s": s, "rmse_mm": mm })),
        "by_bending_plane": v.by_plane.iter().map(|p| json!({
            "plane_deg": p.plane_deg,
            "pairs": p.pairs,
            "rmse_mm": p.rmse_mm,
            "max_mm": p.max_mm,
        })).collect::<Vec<_>>(),
    })
}

/// A model track against a tracker file, as the screen runs it.
///
/// # Errors
/// The file unreadable or unusable, or no validation possible; in words.
pub fn validate_against_file(model: &[TimedPoint], tracker: &Path, max_offset_s: f64) -> Result<Validation, String> {
    let name = tracker.display().to_string();
    let text = crate::limits::read_text(tracker, crate::limits::TRACKER).map_err(|e| e.to_string())?;
    let (samples, _) = parse_tracker(&name, &text)?;
    validate(model, &samples, max_offset_s.abs()).map_err(|e| format!("{name}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ndi_style_csv_with_missing_rows() {
        let text = "Timestamp,Tx,Ty,Tz,Quality\n0.00,1,2,3,0.1\n0.02,7,8,9,0.1\n0.01,4,5,6,0.2\n";
        // times that go back are refused, naming the line (not sorted: a
        // tracker file out of order is a file to look at)
        let e = parse_tracker("t.csv", text).unwrap_err();
        assert!(e.contains("line 4") && e.contains("not after"), "{e}");
        let text = "Timestamp,Tx,Ty,Tz,Quality\n0.00,1,2,3,0.1\n0.01,Missing,,,\n0.02,4,5,6,0.2\n";
        let (v, skipped) = parse_tracker("t.csv", text).unwrap();
        assert_eq!(skipped, 1);
        assert_eq!(v.len(), 2);
        assert_eq!(v[1].p, Point3::new(4.0, 5.0, 6.0));
        assert!(
            parse_tracker("t.csv", "a,b,c\n1,2,3\n")
                .unwrap_err()
                .contains("timestamp, x, y and z")
        );
    }
}

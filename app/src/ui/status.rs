//! The status strip across the top of the screen (link, drives, e-stop,
//! mode, segment, deadman, limits, singularity, IK, homing, calibration, the first
//! fault) and the log along its bottom.

use crate::control::contract::{CalibrationState, HomingState, Mode, Severity, Snapshot, TrackState};
use crate::ui::style::{AMBER, GREEN, GREY, RED, chip};
use dissector_device::homing::HomingStatus;
use dissector_device::link::LinkState;
use egui::{Color32, RichText};

/// The status strip.
pub fn status_strip(ui: &mut egui::Ui, s: &Snapshot) {
    ui.horizontal_wrapped(|ui| {
        if s.replay {
            chip(ui, "SESSION", "REPLAY", AMBER);
        }
        let (link, lc) = match &s.device.link {
            // a replay has no link: the recording does not say it
            _ if s.replay => ("-", GREY),
            LinkState::Connected => ("CONNECTED", GREEN),
            LinkState::Connecting => ("CONNECTING", AMBER),
            LinkState::Lost => ("LOST", RED),
            LinkState::Incompatible { .. } => ("INCOMPATIBLE", RED),
        };
        chip(ui, "LINK", link, lc);
        chip(
            ui,
            "DRIVES",
            if s.device.enabled { "ON" } else { "OFF" },
            if s.device.enabled { GREEN } else { GREY },
        );
        chip(
            ui,
            "E-STOP",
            if s.device.estop { "PRESSED" } else { "clear" },
            if s.device.estop { RED } else { GREY },
        );
        chip(ui, "MODE", if s.mode == Mode::Tip { "TIP" } else { "SEGMENT" }, Color32::WHITE);
        chip(ui, "SEGMENT", &s.segment.name().to_uppercase(), Color32::WHITE);
        let (dm, dc) = if s.deadman {
            ("HELD", GREEN)
        } else if s.tour.is_some() {
            ("TOUR", AMBER)
        } else {
            ("released", GREY)
        };
        chip(ui, "DEADMAN", dm, dc);
        let limited = s.device.limited.iter().any(|&l| l);
        chip(
            ui,
            "LIMITS",
            if limited { "AT LIMIT" } else { "ok" },
            if limited { AMBER } else { GREY },
        );
        chip(
            ui,
            "SINGULAR",
            if s.singular { "YES" } else { "no" },
            if s.singular { AMBER } else { GREY },
        );
        let (ik, ic) = match (s.mode, s.tracking) {
            (Mode::Segment, _) => ("-".to_owned(), GREY),
            (_, None) => ("idle".to_owned(), GREY),
            (_, Some(t)) => (tracking_words(t), tracking_color(t.state)),
        };
        chip(ui, "IK", &ik, ic);
        if !s.replay {
            let (homing, hc) = match &s.homing {
                HomingState::Unknown => ("-", GREY),
                HomingState::NotHomed(_) => ("NOT HOMED", RED),
                HomingState::Homing(v) if matches!(v.status, HomingStatus::Failed(_)) => ("FAILED", RED),
                HomingState::Homing(v) if matches!(v.status, HomingStatus::Asking(_)) => ("ASKS YOU", AMBER),
                HomingState::Homing(_) => ("HOMING", AMBER),
                HomingState::Homed { .. } => ("HOMED", GREEN),
            };
            chip(ui, "HOMING", homing, hc);
            use CalibrationState as C;
            let (cal, cc) = match &s.calibration {
                C::Waiting => ("-", GREY),
                C::Loaded { created_utc, .. } if created_utc == "built in" => ("built in", GREY),
                C::Loaded { .. } => ("ok", GREEN),
                C::Missing(_) => ("NONE", RED),
            };
            chip(ui, "CALIBRATION", cal, cc);
        }
        if !s.device.faults.is_empty() {
            chip(ui, "FAULT", &s.device.faults[0].to_string(), RED);
        }
    });
}

/// Tip mode's tracking in words a surgeon reads at a glance: on target,
/// catching up (and how far behind), direction not held, or out of reach
/// (and by how much).
#[must_use]
pub fn tracking_words(t: crate::control::contract::Tracking) -> String {
    match t.state {
        TrackState::CatchingUp => format!("catching up, {:.1} mm behind", t.lag_mm),
        TrackState::OutOfReach => format!("OUT OF REACH by {:.1} mm", t.lag_mm),
        s => s.words().to_owned(),
    }
}

/// Only out of reach is a warning.
#[must_use]
pub fn tracking_color(s: TrackState) -> Color32 {
    match s {
        TrackState::Following => GREEN,
        TrackState::CatchingUp | TrackState::DirectionNotHeld => Color32::WHITE,
        TrackState::OutOfReach => AMBER,
    }
}

/// The last 40 log lines, newest at the bottom, coloured by severity.
pub fn log_lines(ui: &mut egui::Ui, s: &Snapshot) {
    egui::ScrollArea::vertical().stick_to_bottom(true).show(ui, |ui| {
        for l in s.log.iter().rev().take(40).rev() {
            let c = match l.severity {
                Severity::Info => GREY,
                Severity::Warning => AMBER,
                Severity::Error => RED,
            };
            ui.label(
                RichText::new(format!("{:>8.2} s  {}", l.t_us as f64 * 1e-6, l.text))
                    .color(c)
                    .monospace(),
            );
        }
    });
}

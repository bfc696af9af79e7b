//! Model validation on the replay screen: a tracker CSV checked against the
//! recording being replayed (the same maths and files as `validate`), the
//! report as a table per bending plane and a plot of every paired sample's
//! error (paper Fig. fkval c, d), exportable as CSV.

use crate::control::contract::Playback;
use crate::session::validation::{pairs_csv, validate_against_file};
use dissector_core::validation::{Validation, bending_plane_deg};
use egui::{Color32, RichText};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, channel};

/// Colours of the straight tube and the four planes, in that order.
const PLANE_COLOURS: [Color32; 5] = [
    Color32::from_rgb(170, 170, 170),
    Color32::from_rgb(240, 110, 100),
    Color32::from_rgb(110, 210, 120),
    Color32::from_rgb(110, 160, 250),
    Color32::from_rgb(230, 190, 80),
];

fn plane_index(plane: Option<u32>) -> usize {
    plane.map_or(0, |p| 1 + (p / 45) as usize)
}

fn plane_name(plane: Option<u32>) -> String {
    plane.map_or_else(|| "straight".to_owned(), |p| format!("{p}°"))
}

/// The validation section of the replay controls and its report window.
#[derive(Default)]
pub struct ValidationPanel {
    /// The tracker CSV, as typed.
    pub tracker_path: String,
    /// Largest clock offset searched, seconds.
    max_offset_s: f64,
    running: Option<Receiver<Result<Validation, String>>>,
    result: Option<Result<Validation, String>>,
    /// Where the report's pairs were last written, or why they were not.
    export: Option<Result<PathBuf, String>>,
    open: bool,
}

impl ValidationPanel {
    #[must_use]
    pub fn new() -> Self {
        Self {
            max_offset_s: 5.0,
            ..Self::default()
        }
    }

    /// True while a validation runs (on its own thread: a long session's
    /// alignment takes a moment).
    #[must_use]
    pub fn running(&self) -> bool {
        self.running.is_some()
    }

    /// The section in the replay controls: tracker file, offset, Validate.
    pub fn controls(&mut self, ui: &mut egui::Ui, replay: &dyn Playback) {
        if let Some(rx) = &self.running
            && let Ok(r) = rx.try_recv()
        {
            self.result = Some(r);
            self.running = None;
            self.export = None;
            self.open = true;
        }
        ui.label(RichText::new("Model validation").strong());
        ui.horizontal(|ui| {
            let label = ui.label("Tracker CSV");
            ui.add(
                egui::TextEdit::singleline(&mut self.tracker_path)
                    .hint_text("aurora-export.csv")
                    .desired_width(200.0),
            )
            .labelled_by(label.id);
        });
        ui.add(egui::Slider::new(&mut self.max_offset_s, 0.5..=30.0).text("Clock offset up to s"));
        ui.horizontal(|ui| {
            let can = !self.tracker_path.trim().is_empty() && self.running.is_none();
            if ui.add_enabled(can, egui::Button::new("Validate")).clicked() {
                let model = replay.model_track();
                let path = PathBuf::from(self.tracker_path.trim());
                let max = self.max_offset_s;
                let (tx, rx) = channel();
                let spawned = std::thread::Builder::new().name("validation".into()).spawn(move || {
                    let _ = tx.send(validate_against_file(&model, &path, max));
                });
                match spawned {
                    Ok(_) => self.running = Some(rx),
                    Err(e) => self.result = Some(Err(format!("cannot start the validation: {e}"))),
                }
            }
            if self.running.is_some() {
                ui.spinner();
                ui.label("Aligning and registering…");
            } else if self.result.is_some() && !self.open && ui.button("Show report").clicked() {
                self.open = true;
            }
        });
        if let Some(Err(e)) = &self.result {
            ui.label(RichText::new(format!("Validation failed: {e}")).color(Color32::from_rgb(240, 110, 100)));
        }
        if self.running.is_some() {
            ui.ctx().request_repaint_after(std::time::Duration::from_millis(50));
        }
    }

    /// The report window, when there is a report and it is open.
    pub fn window(&mut self, ctx: &egui::Context) {
        let Some(Ok(v)) = &self.result else { return };
        let mut open = self.open;
        let mut export = false;
        egui::Window::new("Tip error: model against tracker")
            .open(&mut open)
            .default_size([520.0, 460.0])
            .show(ctx, |ui| {
                let t = v.base_from_tracker.translation.vector;
                let (r, p, y) = v.base_from_tracker.rotation.euler_angles();
                ui.label(format!(
                    "{} pairs · tracker clock = console + {:.3} s · tracker frame at ({:.1}, {:.1}, {:.1}) mm, turned ({:.1}, {:.1}, {:.1})° roll-pitch-yaw",
                    v.pairs,
                    v.offset_s,
                    t.x,
                    t.y,
                    t.z,
                    r.to_degrees(),
                    p.to_degrees(),
                    y.to_degrees()
                ));
                ui.label(RichText::new(format!("RMSE {:.2} mm · maximum {:.2} mm", v.rmse_mm, v.max_mm)).size(18.0));
                egui::Grid::new("planes").striped(true).num_columns(4).show(ui, |ui| {
                    for h in ["Bending plane", "Pairs", "RMSE mm", "Max mm"] {
                        ui.label(RichText::new(h).strong());
                    }
                    ui.end_row();
                    for pl in &v.by_plane {
                        ui.label(RichText::new(plane_name(pl.plane_deg)).color(PLANE_COLOURS[plane_index(pl.plane_deg)]));
                        ui.label(pl.pairs.to_string());
                        ui.label(format!("{:.2}", pl.rmse_mm));
                        ui.label(format!("{:.2}", pl.max_mm));
                        ui.end_row();
                    }
                });
                ui.label(RichText::new("Error of every pair over the session, by bending plane").size(12.0));
                error_plot(ui, v);
                ui.horizontal(|ui| {
                    export = ui.button("Export CSV").clicked();
                    match &self.export {
                        Some(Ok(p)) => {
                            ui.label(format!("Written to {}", p.display()));
                        }
                        Some(Err(e)) => {
                            ui.label(RichText::new(e).color(Color32::from_rgb(240, 110, 100)));
                        }
                        None => {}
                    }
                });
            });
        self.open = open;
        if export {
            // beside the tracker file: <name>-pairs.csv
            let src = PathBuf::from(self.tracker_path.trim());
            let stem = src
                .file_stem()
                .map_or_else(|| "tracker".into(), |s| s.to_string_lossy().to_string());
            let out = src.with_file_name(format!("{stem}-pairs.csv"));
            self.export = Some(
                crate::limits::writable_as_file(&out, "The export")
                    .and_then(|()| std::fs::write(&out, pairs_csv(v)).map_err(|e| format!("Cannot write {}: {e}", out.display())))
                    .map(|()| out.clone()),
            );
        }
    }
}

fn error_plot(ui: &mut egui::Ui, v: &Validation) {
    use egui_plot::{Plot, PlotPoints, Points};
    ui.horizontal(|ui| {
        for pl in &v.by_plane {
            ui.label(RichText::new(plane_name(pl.plane_deg)).color(PLANE_COLOURS[plane_index(pl.plane_deg)]));
        }
    });
    let t0 = v.samples.first().map_or(0.0, |s| s.0);
    // bounds set, not fitted by egui_plot: one sample or errors a rounding
    // error apart would give it bounds of no width (ui/plots.rs)
    let window = crate::ui::plots::fitted(v.samples.iter().map(|s| [s.0 - t0, s.3]).chain([[0.0, 0.0]]), 1.0, 0.1);
    Plot::new("validation errors")
        .height(200.0)
        .x_axis_label("session time s")
        .y_axis_label("error mm")
        .auto_bounds(false)
        .allow_double_click_reset(false)
        .show(ui, |p| {
            window.apply(p);
            for pl in &v.by_plane {
                let pts: PlotPoints = v
                    .samples
                    .iter()
                    .filter(|s| bending_plane_deg(&s.1) == pl.plane_deg)
                    .map(|s| [s.0 - t0, s.3])
                    .collect();
                p.points(
                    Points::new(plane_name(pl.plane_deg), pts)
                        .color(PLANE_COLOURS[plane_index(pl.plane_deg)])
                        .radius(2.0),
                );
            }
        });
}

//! The calibration wizard's window: the steps and where the wizard is, what
//! it does and what it expects of the operator, the live hall sweep, the
//! alignment jogs, the results; Start, Retry, Cancel, Confirm, Save.
//! Everything it does goes to the control loop as intents; the file is
//! saved here (atomically) and then put in force.

use crate::control::contract::{CalibrationIntent, ControlPort, Intent};
use crate::ui::style::{AMBER, GREEN, GREY, RED};
use crate::unit::calibrations::{path_for, save_atomic};
use dissector_device::calibration::{Action, Status, StepId, WizardView};
use egui::RichText;
use std::path::PathBuf;

/// The window's own state (the wizard's is in the control loop).
pub struct CalibrationWindow {
    /// Where calibrations are saved: `<dir>/<serial>.toml`.
    pub dir: PathBuf,
    saved: Option<Result<String, String>>,
}

impl CalibrationWindow {
    #[must_use]
    pub fn new(dir: PathBuf) -> Self {
        Self { dir, saved: None }
    }

    /// Opens the wizard.
    pub fn open(&mut self, control: &dyn ControlPort) {
        self.saved = None;
        control.send(Intent::Calibration(CalibrationIntent::Open {
            created_utc: jiff::Timestamp::now().to_string(),
        }));
    }

    /// The window, while the wizard is open.
    pub fn show(&mut self, ctx: &egui::Context, control: &dyn ControlPort, view: &WizardView) {
        let act = |a: Action| {
            control.send(Intent::Calibration(CalibrationIntent::Act(a)));
        };
        // over the 3D view, clear of the endoscope (the alignment is judged
        // there) and of the e-stop
        egui::Window::new("Calibration wizard")
            .default_pos(egui::pos2(ctx.content_rect().width() * 0.42, 110.0))
            .default_width(340.0)
            .max_width(360.0)
            .constrain_to({
                let r = ctx.content_rect();
                egui::Rect::from_min_max(r.min, egui::pos2(r.right() - 370.0, r.bottom()))
            })
            .collapsible(false)
            .show(ctx, |ui| {
                // the steps, and where the wizard is
                ui.horizontal_wrapped(|ui| {
                    for (k, step) in StepId::ALL.iter().enumerate() {
                        // words, not symbols: the console's font has no check marks
                        let (mark, colour) = match &view.status {
                            Status::Failed { step: f, .. } if f == step => ("failed", RED),
                            _ if view.passed.contains(step) => ("done", GREEN),
                            Status::Running | Status::Operator if view.step == *step => ("now", AMBER),
                            _ => ("", GREY),
                        };
                        ui.label(RichText::new(format!("{}. {} {mark}", k + 1, step.title())).color(colour));
                        if k + 1 < StepId::ALL.len() {
                            ui.label(RichText::new("·").color(GREY));
                        }
                    }
                });
                ui.separator();
                let (state, colour) = match &view.status {
                    Status::Ready => ("Ready".to_owned(), GREY),
                    Status::Running => (format!("{}: running", view.step.title()), AMBER),
                    Status::Operator => (format!("{}: your turn", view.step.title()), AMBER),
                    Status::Failed { step, .. } => (format!("{}: failed", step.title()), RED),
                    Status::Done => ("Calibration complete".to_owned(), GREEN),
                    Status::Cancelled => ("Cancelled".to_owned(), GREY),
                };
                ui.label(RichText::new(state).size(20.0).strong().color(colour));
                ui.label(format!("Doing: {}", view.doing));
                ui.label(RichText::new(format!("Expected of you: {}", view.expect)).strong());
                if let Status::Failed { reason, .. } = &view.status {
                    ui.label(RichText::new(reason).color(RED));
                }
                ui.horizontal(|ui| match &view.status {
                    Status::Ready | Status::Cancelled => {
                        if ui.button("Start").clicked() {
                            act(Action::Start);
                        }
                    }
                    Status::Failed { .. } => {
                        if ui.button("Retry").clicked() {
                            act(Action::Retry);
                        }
                        if ui.button("Cancel").clicked() {
                            act(Action::Cancel);
                        }
                    }
                    Status::Running | Status::Operator => {
                        if ui.button("Cancel").clicked() {
                            act(Action::Cancel);
                        }
                    }
                    Status::Done => {
                        if ui.button("Save calibration").clicked() {
                            self.save(control, view);
                        }
                        if ui.button("Start again").clicked() {
                            self.saved = None;
                            act(Action::Start);
                        }
                    }
                });
                if let Some((segment, turned, bent)) = view.aligning {
                    ui.separator();
                    ui.label(format!(
                        "{} segment: turned {turned:+.2}°, bent {bent:+.3} mm since this step began",
                        if segment == 0 { "Proximal" } else { "Distal" }
                    ));
                    ui.horizontal_wrapped(|ui| {
                        for d in [-10.0, -1.0, -0.1, 0.1, 1.0, 10.0] {
                            if ui.button(format!("Turn {d:+}°")).clicked() {
                                act(Action::Turn(d));
                            }
                        }
                    });
                    ui.horizontal_wrapped(|ui| {
                        for d in [-0.25, -0.05, -0.01, 0.01, 0.05, 0.25] {
                            if ui.button(format!("Bend {d:+} mm")).clicked() {
                                act(Action::Bend(d));
                            }
                        }
                    });
                    if ui.button(RichText::new("Confirm: straight and on the mark").strong()).clicked() {
                        act(Action::Confirm);
                    }
                }
                if !view.hall_trace.is_empty() && view.step == StepId::Hall {
                    ui.separator();
                    let axis = if view.hall_axis == Some(1) { "distal" } else { "proximal" };
                    ui.label(format!("Hall sensor of the {axis} translation against position"));
                    egui_plot::Plot::new("hall sweep")
                        .height(150.0)
                        .x_axis_label("mm from where the axis stood")
                        .y_axis_label("hall ADC")
                        .allow_scroll(false)
                        .auto_bounds(false)
                        .allow_double_click_reset(false)
                        .show(ui, |p| {
                            // set, not fitted by egui_plot (ui/plots.rs): a
                            // flat trace keeps a scale of 1 000 ADC counts
                            // from just under its lowest value
                            let low = view.hall_trace.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
                            let mut window = crate::ui::plots::fitted(view.hall_trace.iter().copied(), 0.1, 1000.0);
                            if low.is_finite() {
                                window.y = [window.y[0].min(low - 20.0), window.y[1].max(low + 1000.0)];
                            }
                            window.apply(p);
                            let pts: egui_plot::PlotPoints = view.hall_trace.iter().copied().collect();
                            p.line(egui_plot::Line::new("hall", pts).color(AMBER));
                        });
                }
                if !view.results.is_empty() {
                    ui.separator();
                    // folded while the operator aligns: the window stays small
                    egui::CollapsingHeader::new(format!("Results ({})", view.results.len()))
                        .open(Some(view.aligning.is_none()))
                        .show(ui, |ui| {
                            egui::ScrollArea::vertical().max_height(160.0).stick_to_bottom(true).show(ui, |ui| {
                                for line in view.results.iter() {
                                    ui.label(RichText::new(line).size(12.0));
                                }
                            });
                        });
                }
                match &self.saved {
                    Some(Ok(p)) => {
                        ui.label(RichText::new(format!("Saved to {p}; in force now.")).color(GREEN));
                    }
                    Some(Err(e)) => {
                        ui.label(RichText::new(e).color(RED));
                    }
                    None => {}
                }
                ui.separator();
                if !matches!(view.status, Status::Running | Status::Operator) && ui.button("Close").clicked() {
                    control.send(Intent::Calibration(CalibrationIntent::Close));
                }
            });
    }

    fn save(&mut self, control: &dyn ControlPort, view: &WizardView) {
        let Some(cal) = &view.calibration else { return };
        let path = path_for(&self.dir, &cal.unit_serial);
        self.saved = Some(match save_atomic(&path, &cal.to_toml(), None) {
            Ok(()) => {
                let from = path.display().to_string();
                control.send(Intent::Calibration(CalibrationIntent::Use {
                    calibration: Box::new((**cal).clone()),
                    from: from.clone(),
                }));
                Ok(from)
            }
            Err(e) => Err(format!(
                "Not saved: cannot write {}: {e}. The previous calibration is unchanged.",
                path.display()
            )),
        });
    }
}

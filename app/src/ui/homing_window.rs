//! The homing window: while the unit is not homed in its present power-up,
//! what homing does, what it expects of the operator, and its questions as
//! buttons (is the segment straight, does the distal tube show); Start,
//! Retry and Cancel. Everything goes to the control loop as intents.

use crate::control::contract::{ControlPort, HomingState, Intent};
use crate::ui::style::{AMBER, GREEN, GREY, RED};
use dissector_device::homing::{Action, HomingStatus, HomingStep, Question};
use egui::RichText;

const STEPS: [HomingStep; 6] = [
    HomingStep::Directions,
    HomingStep::Magnets,
    HomingStep::Straighten,
    HomingStep::ProximalTranslation,
    HomingStep::DistalTranslation,
    HomingStep::Check,
];

/// The window, while the unit is not homed; `demo`: a simulated operator
/// answers (said, the buttons still there).
pub fn show(ctx: &egui::Context, control: &dyn ControlPort, state: &HomingState, demo: bool) {
    let act = |a: Action| {
        control.send(Intent::Homing(a));
    };
    let view = match state {
        HomingState::Homed { .. } | HomingState::Unknown => return,
        HomingState::NotHomed(_) => None,
        HomingState::Homing(v) => Some(v),
    };
    // over the 3D view, clear of the endoscope (the operator judges the tube
    // there or on the unit) and of the e-stop
    egui::Window::new("Homing")
        .default_pos(egui::pos2(ctx.content_rect().width() * 0.42, 110.0))
        .default_width(340.0)
        .max_width(360.0)
        .constrain_to({
            let r = ctx.content_rect();
            egui::Rect::from_min_max(r.min, egui::pos2(r.right() - 370.0, r.bottom()))
        })
        .collapsible(false)
        .show(ctx, |ui| {
            let Some(v) = view else {
                if let HomingState::NotHomed(why) = state {
                    ui.label(RichText::new(format!("NOT HOMED: {why}.")).color(RED).strong());
                }
                ui.label("The unit's counts restart at zero at every power-up: homing finds each joint's zero again. Teleoperation waits for it.");
                ui.label(RichText::new("Homing moves every axis: take the tool out of the patient, the tip free in the air.").color(AMBER));
                if ui.button(RichText::new("Start homing").strong()).clicked() {
                    act(Action::Start);
                }
                return;
            };
            ui.horizontal_wrapped(|ui| {
                for step in STEPS {
                    let (mark, colour) = match &v.status {
                        HomingStatus::Failed(_) if v.step == step => ("failed", RED),
                        _ if step < v.step => ("done", GREEN),
                        _ if step == v.step => ("now", AMBER),
                        _ => ("", GREY),
                    };
                    ui.label(RichText::new(format!("{} {mark}", step.title())).color(colour).size(12.0));
                }
            });
            ui.separator();
            ui.label(RichText::new(&v.doing).strong());
            ui.label(&v.expect);
            match &v.status {
                HomingStatus::Asking(q) => {
                    if demo {
                        ui.label(RichText::new("Demo: a simulated operator answers.").color(GREY).size(11.0));
                    }
                    ui.horizontal_wrapped(|ui| match q {
                        Question::Straight { .. } => {
                            if ui.button("Straight").clicked() {
                                act(Action::Straight);
                            }
                            if ui.button("Bent towards the mark").clicked() {
                                act(Action::BentTowardsMark);
                            }
                            if ui.button("Bent away from the mark").clicked() {
                                act(Action::BentAwayFromMark);
                            }
                        }
                        Question::DistalOut => {
                            if ui.button("Distal tube shows").clicked() {
                                act(Action::DistalOut);
                            }
                            if ui.button("Inside or flush").clicked() {
                                act(Action::DistalIn);
                            }
                        }
                    });
                }
                HomingStatus::Failed(why) => {
                    ui.label(RichText::new(why).color(RED));
                    ui.horizontal(|ui| {
                        if ui.button("Retry").clicked() {
                            act(Action::Retry);
                        }
                        if ui.button("Cancel").clicked() {
                            act(Action::Cancel);
                        }
                    });
                }
                _ => {
                    if ui.button("Cancel").clicked() {
                        act(Action::Cancel);
                    }
                }
            }
            if !v.results.is_empty() {
                ui.separator();
                for r in v.results.iter() {
                    ui.label(RichText::new(r).size(11.0));
                }
            }
        });
}

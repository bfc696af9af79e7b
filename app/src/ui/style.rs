//! The screen's look, shared by its panels and windows: the status
//! colours, a status chip, and the bare panel frame.

use egui::{Color32, RichText};

pub const GREEN: Color32 = Color32::from_rgb(80, 200, 120);
pub const AMBER: Color32 = Color32::from_rgb(240, 180, 60);
pub const RED: Color32 = Color32::from_rgb(240, 70, 60);
pub const GREY: Color32 = Color32::from_rgb(150, 150, 150);

/// A labelled value in a coloured frame (the status strip).
pub fn chip(ui: &mut egui::Ui, label: &str, value: &str, color: Color32) {
    egui::Frame::new()
        .fill(color.gamma_multiply(0.25))
        .stroke(egui::Stroke::new(2.0, color))
        .inner_margin(egui::Margin::symmetric(10, 4))
        .corner_radius(4.0)
        .show(ui, |ui| {
            ui.vertical(|ui| {
                ui.label(RichText::new(label).size(11.0).color(Color32::GRAY));
                ui.label(RichText::new(value).size(22.0).strong().color(color));
            });
        });
}

/// A panel frame that paints nothing: the window's clear colour is the
/// background. On a software rasteriser every full-window fill costs a
/// frame's worth of time.
pub fn bare() -> egui::Frame {
    egui::Frame::NONE.inner_margin(egui::Margin::same(6))
}

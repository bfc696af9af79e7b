//! The joint plots: commanded (thick) and measured (thin) joints of each
//! segment over the last 10 s (egui_plot).

use crate::control::contract::Snapshot;
use crate::ui::style::GREY;
use egui::{Color32, RichText};

/// Both plots, fitted to the height the panel has left.
pub fn plots(ui: &mut egui::Ui, s: &Snapshot) {
    use egui_plot::{Line, Plot, PlotPoints};
    let names = ["q_p mm", "d_p mm", "φ_p rad", "q_d mm", "d_d mm", "φ_d rad"];
    let colors = [
        Color32::from_rgb(240, 110, 100),
        Color32::from_rgb(110, 210, 120),
        Color32::from_rgb(110, 160, 250),
    ];
    // both plots fit in what the panel has left (a smaller window gets
    // shorter plots, never a plot cut off at the bottom)
    let row = ui.text_style_height(&egui::TextStyle::Body) + ui.spacing().item_spacing.y;
    let plot_h = ((ui.available_height() - 3.0 * row - 2.0 * ui.spacing().item_spacing.y) / 2.0).clamp(40.0, 105.0);
    let plot_for = |ui: &mut egui::Ui, id: &str, title: &str, idx: [usize; 3]| {
        // A legend as one row of coloured words: egui_plot's legend boxes
        // cost a software rasteriser more than the traces.
        ui.horizontal(|ui| {
            ui.label(title);
            for (k, &i) in idx.iter().enumerate() {
                ui.label(RichText::new(names[i]).color(colors[k]));
            }
        });
        Plot::new(id)
            .height(plot_h)
            .allow_scroll(false)
            .allow_drag(false)
            .show_background(false)
            .show(ui, |p| {
                for (k, &i) in idx.iter().enumerate() {
                    // the history: the last 10 s at 10 Hz, enough for the eye
                    let recent = s.history.iter();
                    let cmd: PlotPoints = recent.clone().map(|(t, c, _)| [*t, c.to_vector()[i]]).collect();
                    let meas: PlotPoints = recent.filter_map(|(t, _, m)| m.map(|m| [*t, m.to_vector()[i]])).collect();
                    p.line(Line::new(format!("{} commanded", names[i]), cmd).color(colors[k]).width(2.0));
                    p.line(
                        Line::new(format!("{} measured", names[i]), meas)
                            .color(colors[k].gamma_multiply(0.6))
                            .width(1.0),
                    );
                }
            });
    };
    ui.label(RichText::new("Commanded (thick) and measured (thin) joints").size(12.0).color(GREY));
    plot_for(ui, "prox", "Proximal joints", [0, 1, 2]);
    plot_for(ui, "dist", "Distal joints", [3, 4, 5]);
}

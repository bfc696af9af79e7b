//! The joint plots: commanded (thick) and measured (thin) joints of each
//! segment over the last 10 s (egui_plot).
//!
//! The plots' bounds are set here, never left to egui_plot's automatic
//! fit: with one sample (a span of 0 on x) and values a rounding error
//! apart, its fit gives bounds of no width (a `debug_assert!` in a debug
//! build, a plot drawn from invalid bounds in a release one).

use crate::control::contract::{HistorySample, Snapshot};
use crate::ui::style::GREY;
use egui::{Color32, RichText};

/// The span of time the joint plots show, s: always this much, ending at
/// the newest sample.
pub const PLOT_WINDOW_S: f64 = 10.0;

/// The least span of a joint plot's value axis (mm or rad): a joint that
/// stands still is drawn as a flat line in the middle, not zoomed into its
/// rounding errors.
pub const PLOT_MIN_SPAN: f64 = 1.0;

/// Bounds of one plot: x (min, max) and y (min, max), finite, each with
/// min < max.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotWindow {
    pub x: [f64; 2],
    pub y: [f64; 2],
}

/// A span of at least `least` around the middle of `[lo, hi]`, wide enough
/// to stay a span after rounding at that magnitude (a window of 10 s at
/// t = 1e17 s would be no window at all).
fn span_of_at_least(lo: f64, hi: f64, least: f64) -> [f64; 2] {
    let mid = 0.5 * (lo + hi);
    let half = (0.5 * (hi - lo)).max(0.5 * least).max(mid.abs() * 1e-9);
    [mid - half, mid + half]
}

/// The range of the finite values of `values` with a 5 % margin, at least
/// `least` wide (around 0 when there is none).
fn range_of(values: impl IntoIterator<Item = f64>, least: f64) -> [f64; 2] {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.into_iter().filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return span_of_at_least(0.0, 0.0, least);
    }
    let margin = 0.05 * (hi - lo);
    span_of_at_least(lo - margin, hi + margin, least)
}

/// The bounds of a plot of `points` (time s, value): x the last
/// `window_s` ending at the newest time (0 to `window_s` before the first
/// sample), y the finite values' range with a 5 % margin, at least
/// `min_span` wide. Values that are not finite are left out (they are not
/// drawn either).
#[must_use]
pub fn plot_window(points: impl IntoIterator<Item = [f64; 2]>, window_s: f64, min_span: f64) -> PlotWindow {
    let points: Vec<[f64; 2]> = points.into_iter().collect();
    let t_max = points
        .iter()
        .map(|p| p[0])
        .filter(|t| t.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    let x = if t_max.is_finite() {
        let [a, b] = span_of_at_least(t_max - window_s, t_max, window_s);
        // the newest sample at the right edge
        [a - (b - t_max), t_max]
    } else {
        [0.0, window_s]
    };
    PlotWindow {
        x,
        y: range_of(points.iter().map(|p| p[1]), min_span),
    }
}

/// The bounds that fit every finite point of `points` with a 5 % margin,
/// each axis at least `least_x`, `least_y` wide: for plots that show all
/// they hold (a validation's errors, a hall sweep).
#[must_use]
pub fn fitted(points: impl IntoIterator<Item = [f64; 2]>, least_x: f64, least_y: f64) -> PlotWindow {
    let points: Vec<[f64; 2]> = points.into_iter().collect();
    PlotWindow {
        x: range_of(points.iter().map(|p| p[0]), least_x),
        y: range_of(points.iter().map(|p| p[1]), least_y),
    }
}

impl PlotWindow {
    /// Sets these bounds on the plot being built (whose automatic fit is
    /// off: `Plot::auto_bounds(false)`).
    pub fn apply(&self, p: &mut egui_plot::PlotUi<'_>) {
        p.set_plot_bounds_x(self.x[0]..=self.x[1]);
        p.set_plot_bounds_y(self.y[0]..=self.y[1]);
    }
}

/// The joint plot's points of joint `i`: commanded and measured.
fn joint_points(history: &[HistorySample], i: usize) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let cmd = history.iter().map(|(t, c, _)| [*t, c.to_vector()[i]]).collect();
    let meas = history.iter().filter_map(|(t, _, m)| m.map(|m| [*t, m.to_vector()[i]])).collect();
    (cmd, meas)
}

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
        // the history: the last 10 s at 10 Hz, enough for the eye
        let traces = idx.map(|i| joint_points(&s.history, i));
        let window = plot_window(
            traces.iter().flat_map(|(c, m)| c.iter().chain(m.iter()).copied()),
            PLOT_WINDOW_S,
            PLOT_MIN_SPAN,
        );
        Plot::new(id)
            .height(plot_h)
            .allow_scroll(false)
            .allow_drag(false)
            .allow_zoom(false)
            .allow_boxed_zoom(false)
            .allow_double_click_reset(false)
            .auto_bounds(false)
            .show_background(false)
            .show(ui, |p| {
                window.apply(p);
                for ((k, &i), (cmd, meas)) in idx.iter().enumerate().zip(traces) {
                    p.line(
                        Line::new(format!("{} commanded", names[i]), PlotPoints::from(cmd))
                            .color(colors[k])
                            .width(2.0),
                    );
                    p.line(
                        Line::new(format!("{} measured", names[i]), PlotPoints::from(meas))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn valid(w: &PlotWindow) -> bool {
        w.x.iter().chain(w.y.iter()).all(|v| v.is_finite()) && w.x[0] < w.x[1] && w.y[0] < w.y[1]
    }

    /// The failure CI met: one sample (no span in time) at 7.48 s, values a
    /// rounding error from 0 (egui_plot's own fit gave bounds of no width).
    #[test]
    fn one_sample_a_constant_and_values_a_rounding_error_apart_give_valid_bounds() {
        let cases: Vec<Vec<[f64; 2]>> = vec![
            vec![],
            vec![[7.483_179, -2.95e-17]],
            vec![[7.483_179, -2.95e-17], [7.483_179, 6.05e-18]],
            vec![[0.0, 2.836]; 100],
            (0..100).map(|k| [f64::from(k) * 0.1, 1e-17 * f64::from(k % 2)]).collect(),
            (0..100).map(|k| [1e6 + f64::from(k) * 0.1, 3.0]).collect(),
            vec![[1e17, 1e17], [1e17, 1e17 + 16.0]],
            vec![[f64::NAN, f64::NAN], [3.0, f64::INFINITY]],
        ];
        for pts in cases {
            let w = plot_window(pts.iter().copied(), PLOT_WINDOW_S, PLOT_MIN_SPAN);
            assert!(valid(&w), "{pts:?}: {w:?}");
            assert!(w.y[1] - w.y[0] >= PLOT_MIN_SPAN * 0.999, "{pts:?}: {w:?}");
        }
    }

    #[test]
    fn the_time_axis_is_the_last_ten_seconds_ending_at_the_newest_sample() {
        let w = plot_window([[0.0, 1.0], [3.0, 2.0], [42.5, 0.0]], PLOT_WINDOW_S, PLOT_MIN_SPAN);
        assert_eq!(w.x, [32.5, 42.5]);
        let w = plot_window([[7.483_179, 0.0]], PLOT_WINDOW_S, PLOT_MIN_SPAN);
        assert!((w.x[1] - 7.483_179).abs() < 1e-12 && (w.x[1] - w.x[0] - 10.0).abs() < 1e-9, "{w:?}");
        assert_eq!(plot_window([], PLOT_WINDOW_S, PLOT_MIN_SPAN).x, [0.0, 10.0]);
    }

    #[test]
    fn values_that_span_more_than_the_least_span_are_all_in_view_with_a_margin() {
        let w = plot_window([[0.0, -3.0], [1.0, 5.0]], PLOT_WINDOW_S, PLOT_MIN_SPAN);
        assert!(w.y[0] < -3.0 && w.y[1] > 5.0 && w.y[1] - w.y[0] < 8.0 * 1.2, "{w:?}");
        // a constant sits in the middle of the least span
        let w = plot_window([[0.0, 2.0], [1.0, 2.0]], PLOT_WINDOW_S, PLOT_MIN_SPAN);
        assert_eq!(w.y, [1.5, 2.5]);
    }

    #[test]
    fn a_fit_of_one_point_or_none_is_a_valid_window() {
        for pts in [vec![], vec![[0.0, 0.0]], vec![[3.0, 1e-17], [3.0, 2e-17]], vec![[f64::NAN, 1.0]]] {
            let w = fitted(pts.iter().copied(), 1.0, 1.0);
            assert!(valid(&w), "{pts:?}: {w:?}");
        }
    }
}

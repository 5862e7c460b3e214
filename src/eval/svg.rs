//! The A(t) plot as a self-contained SVG, laid out like the method's Figures 6.16-6.20: x the
//! distance threshold t (0..200 mm), y the joints within t (%), one curve per run, so runs on
//! the same sequence compare at a glance.

use super::{CURVE_MAX_MM, Evaluation};
use std::fmt::Write as _;

const WIDTH: f64 = 720.0;
const PLOT_H: f64 = 376.0;
const LEFT: f64 = 72.0;
const RIGHT: f64 = 24.0;
const TOP: f64 = 44.0;
const BOTTOM: f64 = 60.0;
const X_TICK_MM: u32 = 20;
const Y_TICK_PERCENT: u32 = 10;
const LEGEND_ROW: f64 = 20.0;

/// Tableau's ten categorical colours: distinct, and readable on white and in grey print.
const PALETTE: [&str; 10] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];

/// The colour of run `index`: the palette, then hues a golden angle apart so later runs stay
/// apart too.
pub fn colour(index: usize) -> String {
    match PALETTE.get(index) {
        Some(c) => (*c).to_string(),
        None => format!("hsl({:.0},70%,38%)", (index as f64 * 137.508) % 360.0),
    }
}

/// Text made safe for XML character data and attribute values: markup characters escaped,
/// characters XML 1.0 forbids replaced by a space.
pub fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\t' | '\n' | '\r' => out.push(' '),
            c if (c as u32) < 0x20 || c == '\u{fffe}' || c == '\u{ffff}' => out.push(' '),
            c => out.push(c),
        }
    }
    out
}

/// The A(t) curves of `runs` (label, evaluation) on one plot, with axes, ticks, grid and a
/// legend giving each run's label and Δ. One `<polyline>` per run, in order.
pub fn accuracy_plot(runs: &[(&str, &Evaluation)]) -> String {
    let p = Plot::new(runs.len());
    let mut s = String::new();
    write_header(&mut s, &p);
    write_grid(&mut s, &p);
    write_ticks(&mut s, &p);
    write_axes(&mut s, &p);
    write_curves(&mut s, &p, runs);
    write_legend(&mut s, &p, runs);
    s.push_str("</svg>\n");
    s
}

/// The plot's geometry (px) and its mapping from (t, fraction) to the page.
struct Plot {
    plot_w: f64,
    plot_h: f64,
    legend_top: f64,
    height: f64,
    max_t: f64,
}

impl Plot {
    fn new(runs: usize) -> Plot {
        let plot_w = WIDTH - LEFT - RIGHT;
        let plot_h = PLOT_H;
        // The legend sits under the plot, one row per run, so it never hides a curve.
        let legend_top = TOP + PLOT_H + BOTTOM;
        let height = if runs == 0 {
            legend_top
        } else {
            legend_top + runs as f64 * LEGEND_ROW + 10.0
        };
        let max_t = f64::from(CURVE_MAX_MM);
        Plot {
            plot_w,
            plot_h,
            legend_top,
            height,
            max_t,
        }
    }

    fn x(&self, t_mm: f64) -> f64 {
        LEFT + t_mm.clamp(0.0, self.max_t) / self.max_t * self.plot_w
    }

    fn y(&self, fraction: f64) -> f64 {
        TOP + (1.0 - fraction.clamp(0.0, 1.0)) * self.plot_h
    }
}

/// The `<svg>` element, its white page and the title.
fn write_header(s: &mut String, plot: &Plot) {
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="sans-serif" font-size="12">"#,
        height = plot.height
    );
    let _ = writeln!(
        s,
        r#"<rect x="0" y="0" width="{WIDTH}" height="{height}" fill="white"/>"#,
        height = plot.height
    );
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="24" text-anchor="middle" font-size="15">Joints within t mm of the ground truth</text>"#,
        LEFT + plot.plot_w / 2.0
    );
}

/// The grid lines at every tick.
fn write_grid(s: &mut String, plot: &Plot) {
    s.push_str("<g stroke=\"#dddddd\" stroke-width=\"1\">\n");
    for t in (0..=CURVE_MAX_MM).step_by(X_TICK_MM as usize) {
        let px = plot.x(f64::from(t));
        let _ = writeln!(
            s,
            r#"<line x1="{px:.2}" y1="{TOP:.2}" x2="{px:.2}" y2="{:.2}"/>"#,
            TOP + plot.plot_h
        );
    }
    for p in (0..=100).step_by(Y_TICK_PERCENT as usize) {
        let py = plot.y(f64::from(p) / 100.0);
        let _ = writeln!(
            s,
            r#"<line x1="{LEFT:.2}" y1="{py:.2}" x2="{:.2}" y2="{py:.2}"/>"#,
            LEFT + plot.plot_w
        );
    }
    s.push_str("</g>\n");
}

/// The tick marks and their labels on both axes.
fn write_ticks(s: &mut String, plot: &Plot) {
    s.push_str("<g fill=\"#333333\">\n");
    for t in (0..=CURVE_MAX_MM).step_by(X_TICK_MM as usize) {
        let px = plot.x(f64::from(t));
        let base = TOP + plot.plot_h;
        let _ = writeln!(
            s,
            r##"<line x1="{px:.2}" y1="{base:.2}" x2="{px:.2}" y2="{:.2}" stroke="#333333"/><text x="{px:.2}" y="{:.2}" text-anchor="middle">{t}</text>"##,
            base + 5.0,
            base + 19.0
        );
    }
    for p in (0..=100).step_by(Y_TICK_PERCENT as usize) {
        let py = plot.y(f64::from(p) / 100.0);
        let _ = writeln!(
            s,
            r##"<line x1="{:.2}" y1="{py:.2}" x2="{LEFT:.2}" y2="{py:.2}" stroke="#333333"/><text x="{:.2}" y="{:.2}" text-anchor="end">{p}</text>"##,
            LEFT - 5.0,
            LEFT - 8.0,
            py + 4.0
        );
    }
    s.push_str("</g>\n");
}

/// The plot's frame and the axes' labels.
fn write_axes(s: &mut String, plot: &Plot) {
    let (plot_w, plot_h) = (plot.plot_w, plot.plot_h);
    let _ = writeln!(
        s,
        r##"<rect x="{LEFT:.2}" y="{TOP:.2}" width="{plot_w:.2}" height="{plot_h:.2}" fill="none" stroke="#333333"/>"##
    );
    let _ = writeln!(
        s,
        r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">distance threshold t (mm)</text>"#,
        LEFT + plot.plot_w / 2.0,
        plot.legend_top - 16.0
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(20 {:.2}) rotate(-90)" text-anchor="middle">joints within t (%)</text>"#,
        TOP + plot.plot_h / 2.0
    );
}

/// One A(t) polyline per run, its label as the tooltip.
fn write_curves(s: &mut String, plot: &Plot, runs: &[(&str, &Evaluation)]) {
    for (i, (label, evaluation)) in runs.iter().enumerate() {
        let points = evaluation
            .curve
            .iter()
            .map(|&(t, a)| format!("{:.2},{:.2}", plot.x(f64::from(t)), plot.y(a)))
            .collect::<Vec<_>>()
            .join(" ");
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{}" stroke-width="2" stroke-linejoin="round" points="{points}"><title>{}</title></polyline>"#,
            colour(i),
            escape(label)
        );
    }
}

/// One legend row per run: its colour, label and Δ.
fn write_legend(s: &mut String, plot: &Plot, runs: &[(&str, &Evaluation)]) {
    for (i, (label, evaluation)) in runs.iter().enumerate() {
        let ry = plot.legend_top + LEGEND_ROW * (i as f64 + 0.5);
        let _ = writeln!(
            s,
            r#"<line x1="{LEFT:.2}" y1="{ry:.2}" x2="{:.2}" y2="{ry:.2}" stroke="{}" stroke-width="3"/><text x="{:.2}" y="{:.2}">{} (Δ = {:.1} mm)</text>"#,
            LEFT + 24.0,
            colour(i),
            LEFT + 32.0,
            ry + 4.0,
            escape(label),
            evaluation.delta_mm
        );
    }
}

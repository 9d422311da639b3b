//! Plots with plotters, written as SVG and PNG: aggregate intervals (rliable's figure), PI
//! bars, performance profiles, and curves with bands (learning curves, DFM vs horizon).
//!
//! Text in PNGs is rendered by plotters' pure-Rust `ab_glyph` path with a DejaVu Sans subset
//! shipped in `assets/` (Bitstream Vera / DejaVu licence, `assets/LICENSE_DEJAVU`), so no
//! system font library is needed. SVGs name the `sans-serif` family and leave glyphs to the viewer.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::bootstrap::Interval;
use crate::error::{EvalError, Result};

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans-subset.ttf");
const FAMILY: &str = "sans-serif";

/// seaborn's colour-blind palette (rliable's figures use it).
const PALETTE: [RGBColor; 10] = [
    RGBColor(0x01, 0x73, 0xB2),
    RGBColor(0xDE, 0x8F, 0x05),
    RGBColor(0x02, 0x9E, 0x73),
    RGBColor(0xD5, 0x5E, 0x00),
    RGBColor(0xCC, 0x78, 0xBC),
    RGBColor(0xCA, 0x91, 0x61),
    RGBColor(0xFB, 0xAF, 0xE4),
    RGBColor(0x94, 0x94, 0x94),
    RGBColor(0xEC, 0xE1, 0x33),
    RGBColor(0x56, 0xB4, 0xE9),
];

/// The colour of series `i`.
pub fn color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The font is compiled in; failing to parse it is a build defect.
        if plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_err() {
            panic!("the bundled font does not parse");
        }
    });
}

type DrawResult = std::result::Result<(), String>;

fn err<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// Something that draws itself on any plotters backend.
trait Figure {
    fn size(&self) -> (u32, u32);
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult;
}

/// Writes `stem.svg` and `stem.png`.
fn save(fig: &impl Figure, stem: &Path) -> Result<Vec<PathBuf>> {
    register_font();
    let svg = stem.with_extension("svg");
    let png = stem.with_extension("png");
    let plot_err = |path: &Path, message: String| EvalError::Plot {
        path: path.to_path_buf(),
        message,
    };
    {
        let root = SVGBackend::new(&svg, fig.size()).into_drawing_area();
        fig.draw(&root).map_err(|m| plot_err(&svg, m))?;
        root.present().map_err(|e| plot_err(&svg, err(e)))?;
    }
    {
        let root = BitMapBackend::new(&png, fig.size()).into_drawing_area();
        fig.draw(&root).map_err(|m| plot_err(&png, m))?;
        root.present().map_err(|e| plot_err(&png, err(e)))?;
    }
    Ok(vec![svg, png])
}

/// A tick label: at most 3 decimals, no trailing zeros, scientific notation for big or tiny values.
fn tick(v: &f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        return format!("{v:.1e}");
    }
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".into()
    } else {
        s.into()
    }
}

fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let span = (hi - lo).abs();
    if span < 1e-9 {
        // every value equal (e.g. all success rates 0): a unit-wide axis around it
        let half = 0.5 * lo.abs().max(1.0);
        return (lo - half, hi + half);
    }
    (lo - 0.08 * span, hi + 0.08 * span)
}

/// Horizontal interval bars, one row per label, with a tick at the point estimate.
fn interval_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    rows: &[(String, Interval, RGBColor)],
    x_range: (f64, f64),
    label_width: u32,
    vline: Option<f64>,
) -> DrawResult {
    let n = rows.len();
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FAMILY, 20))
        .margin(8)
        .margin_left(label_width + 8)
        .margin_right(20)
        .x_label_area_size(30)
        .build_cartesian_2d(x_range.0..x_range.1, -0.5..(n as f64 - 0.5))
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(0)
        .x_labels(5)
        .x_label_style((FAMILY, 14))
        .x_label_formatter(&|v| format!("{v:.2}"))
        .draw()
        .map_err(err)?;
    if let Some(x) = vline {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(x, -0.5), (x, n as f64 - 0.5)],
                BLACK.mix(0.5).stroke_width(1),
            )))
            .map_err(err)?;
    }
    for (i, (_, ci, c)) in rows.iter().enumerate() {
        // Top row first, as rliable.
        let y = (n - 1 - i) as f64;
        chart
            .draw_series(std::iter::once(Rectangle::new(
                [(ci.lo, y - 0.3), (ci.hi, y + 0.3)],
                c.mix(0.75).filled(),
            )))
            .map_err(err)?;
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(ci.point, y - 0.3), (ci.point, y + 0.3)],
                BLACK.stroke_width(2),
            )))
            .map_err(err)?;
    }
    if label_width > 0 {
        let style =
            TextStyle::from((FAMILY, 15).into_font()).pos(Pos::new(HPos::Right, VPos::Center));
        for (i, (label, _, _)) in rows.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            let (px, py) = chart.backend_coord(&(x_range.0, y));
            let (ax, ay) = area.get_base_pixel();
            area.draw(&Text::new(
                label.clone(),
                (px - ax - 6, py - ay),
                style.clone(),
            ))
            .map_err(err)?;
        }
    }
    Ok(())
}

/// rliable's aggregate figure: one panel per metric, one interval bar per method.
pub struct AggregateFigure {
    /// Method names (rows, top to bottom).
    pub methods: Vec<String>,
    /// `(metric label, interval of each method in `methods` order)`.
    pub panels: Vec<(String, Vec<Interval>)>,
}

impl Figure for AggregateFigure {
    fn size(&self) -> (u32, u32) {
        (
            160 + 300 * self.panels.len() as u32,
            90 + 45 * self.methods.len() as u32,
        )
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        root.fill(&WHITE).map_err(err)?;
        let label_width = 150;
        let (left, right) = root.split_horizontally(label_width + 300);
        let mut areas = vec![left];
        if self.panels.len() > 1 {
            areas.extend(right.split_evenly((1, self.panels.len() - 1)));
        }
        for (p, (title, intervals)) in self.panels.iter().enumerate() {
            let rows: Vec<_> = self
                .methods
                .iter()
                .zip(intervals)
                .enumerate()
                .map(|(i, (m, ci))| (m.clone(), *ci, color(i)))
                .collect();
            let lo = intervals
                .iter()
                .map(|c| c.lo.min(c.point))
                .fold(f64::INFINITY, f64::min);
            let hi = intervals
                .iter()
                .map(|c| c.hi.max(c.point))
                .fold(f64::NEG_INFINITY, f64::max);
            let lw = if p == 0 { label_width } else { 0 };
            interval_panel(&areas[p], title, &rows, padded(lo, hi), lw, None)?;
        }
        Ok(())
    }
}

/// Probability-of-improvement bars: `P(X > Y)` with its interval for each pair.
pub struct PiFigure {
    /// `(label "X > Y", interval)` per pair.
    pub pairs: Vec<(String, Interval)>,
}

impl Figure for PiFigure {
    fn size(&self) -> (u32, u32) {
        (720, 100 + 40 * self.pairs.len() as u32)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        root.fill(&WHITE).map_err(err)?;
        let rows: Vec<_> = self
            .pairs
            .iter()
            .enumerate()
            .map(|(i, (l, ci))| (l.clone(), *ci, color(i)))
            .collect();
        interval_panel(
            root,
            "Probability of improvement P(X > Y)",
            &rows,
            (0.0, 1.0),
            300,
            Some(0.5),
        )
    }
}

/// One point of a banded series: `(x, value, lo, hi)`.
pub type BandPoint = (f64, f64, f64, f64);

/// Lines with shaded bands: performance profiles, learning curves, DFM vs horizon.
pub struct BandFigure {
    /// Title above the plot.
    pub title: String,
    /// x-axis description.
    pub x_label: String,
    /// y-axis description.
    pub y_label: String,
    /// `(name, points (x, value, lo, hi))` per series.
    pub series: Vec<(String, Vec<BandPoint>)>,
    /// `(name, points (x, value))` drawn as markers without lines (published numbers on a
    /// learning curve, say), coloured after the series.
    pub markers: Vec<(String, Vec<(f64, f64)>)>,
}

impl Figure for BandFigure {
    fn size(&self) -> (u32, u32) {
        (800, 560)
    }
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        root.fill(&WHITE).map_err(err)?;
        let pts = self.series.iter().flat_map(|(_, p)| p.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        let marks = self.markers.iter().flat_map(|(_, p)| p.iter());
        for (x, v, lo, hi) in pts.copied().chain(marks.map(|&(x, v)| (x, v, v, v))) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(lo.min(v));
            y1 = y1.max(hi.max(v));
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        let (y0, y1) = padded(y0, y1);
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FAMILY, 22))
            .margin(12)
            .margin_right(28)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .axis_desc_style((FAMILY, 16))
            .label_style((FAMILY, 14))
            .x_label_formatter(&tick)
            .y_label_formatter(&tick)
            .light_line_style(BLACK.mix(0.05))
            .draw()
            .map_err(err)?;
        for (i, (name, points)) in self.series.iter().enumerate() {
            let c = color(i);
            let mut band: Vec<(f64, f64)> = points.iter().map(|p| (p.0, p.3)).collect();
            band.extend(points.iter().rev().map(|p| (p.0, p.2)));
            chart
                .draw_series(std::iter::once(Polygon::new(band, c.mix(0.2))))
                .map_err(err)?;
            chart
                .draw_series(LineSeries::new(
                    points.iter().map(|p| (p.0, p.1)),
                    c.stroke_width(2),
                ))
                .map_err(err)?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            // sparse series (a learning curve's evaluations) show their points; a lone point
            // would otherwise not show at all
            if points.len() < 40 {
                chart
                    .draw_series(
                        points
                            .iter()
                            .map(|p| Circle::new((p.0, p.1), 3, c.filled())),
                    )
                    .map_err(err)?;
            }
        }
        for (i, (name, points)) in self.markers.iter().enumerate() {
            let c = color(self.series.len() + i);
            let filled = i % 2 == 0;
            let style = if filled {
                c.filled()
            } else {
                c.stroke_width(2)
            };
            chart
                .draw_series(
                    points
                        .iter()
                        .map(move |&(x, v)| TriangleMarker::new((x, v), 7, style)),
                )
                .map_err(err)?
                .label(name.as_str())
                .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, style));
        }
        chart
            .configure_series_labels()
            .label_font((FAMILY, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.4))
            .draw()
            .map_err(err)?;
        Ok(())
    }
}

/// Writes the aggregate figure to `stem.svg` and `stem.png`.
///
/// # Errors
/// [`EvalError::Plot`] when drawing or writing fails.
pub fn save_aggregates(fig: &AggregateFigure, stem: &Path) -> Result<Vec<PathBuf>> {
    save(fig, stem)
}

/// Writes the PI figure to `stem.svg` and `stem.png`.
///
/// # Errors
/// [`EvalError::Plot`] when drawing or writing fails.
pub fn save_pi(fig: &PiFigure, stem: &Path) -> Result<Vec<PathBuf>> {
    save(fig, stem)
}

/// Writes a band figure to `stem.svg` and `stem.png`.
///
/// # Errors
/// [`EvalError::Plot`] when drawing or writing fails.
pub fn save_bands(fig: &BandFigure, stem: &Path) -> Result<Vec<PathBuf>> {
    save(fig, stem)
}

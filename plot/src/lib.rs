//! # plot: PNG figures without system fonts or native libraries
//!
//! Figures drawn on a plain RGB8 [`Canvas`] (no anti-aliasing) with an embedded public-domain 8×8
//! bitmap font and written with the pure-Rust `png` encoder:
//!
//! - [`line_charts`]: a grid of line charts (training and metric curves) with nice ticks, labels
//!   and a legend;
//! - [`annotated_charts`]: the same charts with shaded vertical [`Band`]s, vertical [`VLine`]s, a
//!   fixed y range and point markers (a success-vs-release-time sweep with its window and
//!   threshold marked);
//! - [`bar_chart`]: a grouped bar chart (categories × series) with value labels;
//! - [`figure_strip`]: a grid of stick-figure panels (human and robot poses) in one isotropic
//!   metric scale, with an optional ground line.
//!
//! Files are written atomically (`<path>.tmp`, then renamed).

mod bar;
mod canvas;

use std::path::Path;

pub use bar::{BarChart, BarGroup, bar_chart};
pub use canvas::Canvas;

/// Errors writing a figure; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// An I/O failure creating, writing or renaming the file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The PNG encoder failed.
    #[error("{path}: PNG encoding: {source}")]
    Encode {
        /// The file.
        path: String,
        /// The cause.
        source: png::EncodingError,
    },
    /// The figure cannot be laid out (bad view range, image too large).
    #[error("{path}: {reason}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A bar group's values do not match the chart's series (one value per series name and
    /// colour).
    #[error("{path}: bar group {group:?} has {values} values for {series} series")]
    BarShape {
        /// The file.
        path: String,
        /// The group's label.
        group: String,
        /// How many values the group has.
        values: usize,
        /// How many series the chart has.
        series: usize,
    },
}

/// Eight distinguishable colours (the Tableau palette), for series and figures.
pub const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];

const WHITE: [u8; 3] = [255, 255, 255];
const INK: [u8; 3] = [30, 30, 30];
const FRAME: [u8; 3] = [80, 80, 80];
const GRID: [u8; 3] = [232, 232, 232];
const GROUND: [u8; 3] = [150, 150, 150];
/// Size of one line-chart panel in pixels.
const CHART_PX: (u32, u32) = (480, 300);
/// Plot-area margins of a chart panel: left, right, top, bottom.
const MARGIN: (i64, i64, i64, i64) = (78, 14, 28, 36);
/// Largest image written, in pixels.
const MAX_PIXELS: u64 = 1 << 26;

/// One curve of a [`Chart`].
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// `(x, y)` points in drawing order; a point with a non-finite coordinate leaves a gap.
    pub points: Vec<(f64, f64)>,
    /// Line colour.
    pub color: [u8; 3],
}

/// One line-chart panel.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    /// Title above the panel.
    pub title: String,
    /// Label under the x axis.
    pub x_label: String,
    /// Label along the y axis.
    pub y_label: String,
    /// The curves.
    pub series: Vec<Series>,
}

/// A line segment of a stick figure, in metres in the view plane (+y up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// One end.
    pub a: [f64; 2],
    /// The other end.
    pub b: [f64; 2],
    /// Colour.
    pub color: [u8; 3],
    /// Line width in pixels (at least 1 is drawn).
    pub width_px: u32,
}

/// One panel of a [`figure_strip`].
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Title at the top of the panel.
    pub title: String,
    /// Segments (bones, links).
    pub segments: Vec<Segment>,
    /// Points (joints) drawn as small filled circles, in metres, with their colours.
    pub points: Vec<([f64; 2], [u8; 3])>,
}

/// The view shared by all panels of a [`figure_strip`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// Horizontal range shown, metres (`lo < hi`).
    pub x_range_m: (f64, f64),
    /// Vertical range shown, metres (`lo < hi`, +y up).
    pub y_range_m: (f64, f64),
    /// Height of a grey ground line drawn across each panel, if any.
    pub ground_y_m: Option<f64>,
    /// Size of one panel in pixels (each side 16..=4096).
    pub panel_px: (u32, u32),
}

/// "Nice" tick positions (multiples of 1, 2, 2.5 or 5 × 10ⁿ) inside `[lo, hi]`, at most
/// `max_ticks` of them (taken as 2..=1000) and as many as fit: `0..1` gives 0, 0.2, …, 1 and
/// `0..37` gives 0, 10, 20, 30. The bounds may come in either order; `lo == hi` gives `[lo]`, a
/// non-finite bound gives none.
pub fn nice_ticks(lo: f64, hi: f64, max_ticks: usize) -> Vec<f64> {
    let (lo, hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
    let span = hi - lo;
    if !span.is_finite() {
        return Vec::new();
    }
    if span == 0.0 {
        return vec![lo];
    }
    let max = max_ticks.clamp(2, 1000) as f64;
    let e0 = (span / (max - 1.0)).log10().floor() as i32 - 1;
    for e in e0..e0 + 4 {
        for m in [1.0, 2.0, 2.5, 5.0] {
            // k·m·10^e, computed so that decimal steps come out correctly rounded.
            let value = |k: f64| {
                if e >= 0 {
                    k * m * 10f64.powi(e)
                } else {
                    k * m / 10f64.powi(-e)
                }
            };
            let step = value(1.0);
            let (k0, k1) = ((lo / step).ceil(), (hi / step).floor());
            if k1 - k0 + 1.0 <= max {
                return (k0 as i64..=k1 as i64)
                    .map(|k| value(k as f64))
                    .filter(|v| *v >= lo && *v <= hi)
                    .collect();
            }
        }
    }
    vec![lo, hi]
}

/// Tick labels: shortest round-trip decimals ("0.5", "1", "1.5"), or `1e4` style when the ticks
/// reach 10⁴ or stay below 10⁻³.
fn tick_labels(ticks: &[f64]) -> Vec<String> {
    let top = ticks.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let sci = top >= 1.0e4 || (top > 0.0 && top < 1.0e-3);
    let label = |v: f64| match v {
        0.0 => "0".to_string(),
        v if sci => format!("{v:e}"),
        v => format!("{v}"),
    };
    ticks.iter().map(|v| label(*v)).collect()
}

/// The range of finite values, padded by `pad` of its span; a constant range is widened by 10%
/// of its value (or 1 around 0), an empty one is `0..1`.
fn padded_range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if lo > hi {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    if span == 0.0 {
        let p = if lo == 0.0 { 1.0 } else { lo.abs() * 0.1 };
        return (lo - p, hi + p);
    }
    (lo - span * pad, hi + span * pad)
}

/// Grid layout: `(columns, width, height)` of `n` cells of `cell` pixels in rows of `columns`.
fn grid(
    path: &Path,
    n: usize,
    columns: usize,
    cell: (u32, u32),
) -> Result<(usize, u32, u32), PlotError> {
    let cols = columns.clamp(1, n.max(1));
    let rows = n.div_ceil(cols).max(1);
    let (w, h) = (
        cols as u64 * u64::from(cell.0),
        (rows as u64) * u64::from(cell.1),
    );
    if w * h > MAX_PIXELS || w > u64::from(u32::MAX) || h > u64::from(u32::MAX) {
        return Err(PlotError::Invalid {
            path: path.display().to_string(),
            reason: format!("figure {w}x{h} px is too large"),
        });
    }
    Ok((cols, w as u32, h as u32))
}

/// Writes a grid of line charts, `columns` per row (0 counts as 1), each panel 480×300 px, to the
/// PNG `path`. Each panel has a frame, 4–6 nice ticks with labels on both axes, a light grid, the
/// title, axis labels and a legend. Points with a non-finite coordinate are skipped (a gap);
/// empty and constant series are fine (the range is padded).
pub fn line_charts(path: &Path, charts: &[Chart], columns: usize) -> Result<(), PlotError> {
    let (cols, w, h) = grid(path, charts.len(), columns, CHART_PX)?;
    let mut canvas = Canvas::new(w, h, WHITE);
    for (i, chart) in charts.iter().enumerate() {
        draw_chart(&mut canvas, cell_origin(i, cols), chart, Decor::default());
    }
    canvas.save_png(path)
}

/// A shaded vertical band across the plot area of an [`AnnotatedChart`], drawn under the grid
/// and the curves (a window such as the point-of-no-return range).
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// The x range covered, in either order; a band with a non-finite end is skipped.
    pub x: (f64, f64),
    /// Fill colour, drawn as given (pick a light one so that the curves stay visible).
    pub color: [u8; 3],
    /// Legend entry; empty for none.
    pub label: String,
}

/// A vertical line across the plot area of an [`AnnotatedChart`], drawn over the curves (a
/// threshold such as τ*, or a release time); a line at a non-finite x is skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct VLine {
    /// Where the line is, in x units.
    pub x: f64,
    /// Line colour.
    pub color: [u8; 3],
    /// Dashed (6 px on, 4 px off) rather than solid.
    pub dashed: bool,
    /// Text drawn beside the top of the line and in the legend; empty for none.
    pub label: String,
}

/// A line-chart panel with annotations, for [`annotated_charts`].
#[derive(Debug, Clone, PartialEq)]
pub struct AnnotatedChart {
    /// The panel: title, axis labels and curves, drawn as [`line_charts`] draws them.
    pub chart: Chart,
    /// Shaded vertical bands, under the curves.
    pub bands: Vec<Band>,
    /// Vertical lines, over the curves.
    pub vlines: Vec<VLine>,
    /// A fixed y axis `(lo, hi)`, finite with `lo < hi` (such as `(0.0, 1.0)` for rates); curves
    /// outside it are clipped. `None` fits the axis to the points.
    pub y_range: Option<(f64, f64)>,
    /// Draws a small filled circle at every finite point (for sweeps with few points).
    pub markers: bool,
}

/// Writes a grid of annotated line charts, `columns` per row (0 counts as 1), each panel
/// 480×300 px, to the PNG `path`: each panel as [`line_charts`] draws it (with no annotations the
/// pixels are the same), plus its bands and vertical lines, included in the x range and the
/// legend, its fixed y range if any, and point markers if asked for.
///
/// Fails with [`PlotError::Invalid`], writing nothing, if a `y_range` is not finite with
/// `lo < hi`.
pub fn annotated_charts(
    path: &Path,
    charts: &[AnnotatedChart],
    columns: usize,
) -> Result<(), PlotError> {
    for (i, a) in charts.iter().enumerate() {
        if let Some(range) = a.y_range.filter(|r| !valid_range(*r)) {
            return Err(PlotError::Invalid {
                path: path.display().to_string(),
                reason: format!(
                    "chart {i} ({:?}): y_range {range:?} must be finite with lo < hi",
                    a.chart.title
                ),
            });
        }
    }
    let (cols, w, h) = grid(path, charts.len(), columns, CHART_PX)?;
    let mut canvas = Canvas::new(w, h, WHITE);
    for (i, a) in charts.iter().enumerate() {
        let decor = Decor {
            bands: &a.bands,
            vlines: &a.vlines,
            y_range: a.y_range,
            markers: a.markers,
        };
        draw_chart(&mut canvas, cell_origin(i, cols), &a.chart, decor);
    }
    canvas.save_png(path)
}

/// Whether `(lo, hi)` is a usable axis range: finite, `lo < hi`, with a finite span.
fn valid_range((lo, hi): (f64, f64)) -> bool {
    lo.is_finite() && hi.is_finite() && hi > lo && (hi - lo).is_finite()
}

/// Top-left corner of chart cell `i` in a grid of `cols` columns.
fn cell_origin(i: usize, cols: usize) -> (i64, i64) {
    let (col, row) = ((i % cols) as i64, (i / cols) as i64);
    (col * i64::from(CHART_PX.0), row * i64::from(CHART_PX.1))
}

/// The annotations of one chart panel; the default (none) is a plain [`line_charts`] panel.
#[derive(Debug, Default, Clone, Copy)]
struct Decor<'a> {
    bands: &'a [Band],
    vlines: &'a [VLine],
    y_range: Option<(f64, f64)>,
    markers: bool,
}

/// A legend entry's swatch.
enum Key {
    /// A curve: a short thick line.
    Curve,
    /// A band: a filled box.
    Band,
    /// A vertical line, dashed or not.
    Line(bool),
}

/// A darker shade of `color` (band swatch outlines).
fn darker(color: [u8; 3]) -> [u8; 3] {
    color.map(|v| (u16::from(v) * 3 / 4) as u8)
}

/// Whether the rectangles `(x, y, w, h)` overlap.
fn overlaps(a: (i64, i64, i64, i64), b: (i64, i64, i64, i64)) -> bool {
    a.0 < b.0 + b.2 && b.0 < a.0 + a.2 && a.1 < b.1 + b.3 && b.1 < a.1 + a.3
}

fn draw_chart(c: &mut Canvas, (ox, oy): (i64, i64), chart: &Chart, decor: Decor<'_>) {
    let (pw, ph) = (i64::from(CHART_PX.0), i64::from(CHART_PX.1));
    let (x0, x1) = (ox + MARGIN.0, ox + pw - MARGIN.1);
    let (y0, y1) = (oy + MARGIN.2, oy + ph - MARGIN.3);
    let ok = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let finite = || {
        chart
            .series
            .iter()
            .flat_map(|s| &s.points)
            .filter(|p| ok(p))
    };
    let bands = || {
        let bands = decor.bands.iter().filter(|b| ok(&b.x));
        bands.map(|b| (b.x.0.min(b.x.1), b.x.1.max(b.x.0), b))
    };
    let vlines = || decor.vlines.iter().filter(|l| l.x.is_finite());
    let band_x = bands().flat_map(|(lo, hi, _)| [lo, hi]);
    let xs = finite().map(|p| p.0).chain(band_x);
    let (xlo, xhi) = padded_range(xs.chain(vlines().map(|l| l.x)), 0.0);
    let (ylo, yhi) = match decor.y_range {
        Some(range) => range,
        None => padded_range(finite().map(|p| p.1), 0.05),
    };
    let map = |(x, y): (f64, f64)| {
        let u = x0 as f64 + (x - xlo) / (xhi - xlo) * (x1 - x0) as f64;
        (u, y1 as f64 - (y - ylo) / (yhi - ylo) * (y1 - y0) as f64)
    };
    let column = |x: f64| map((x, ylo)).0.round() as i64;
    c.set_clip(Some((x0, y0, x1, y1)));
    for (lo, hi, band) in bands() {
        let (a, b) = (column(lo), column(hi));
        c.fill_rect(a, y0, (b - a).max(1), y1 - y0, band.color);
    }
    c.set_clip(None);
    let (xt, yt) = (nice_ticks(xlo, xhi, 6), nice_ticks(ylo, yhi, 6));
    for (&t, label) in xt.iter().zip(tick_labels(&xt)) {
        let u = map((t, ylo)).0.round() as i64;
        c.fill_rect(u, y0, 1, y1 - y0, GRID);
        c.fill_rect(u, y1, 1, 4, FRAME);
        c.text_centered(u, y1 + 6, &label, 1, INK);
    }
    for (&t, label) in yt.iter().zip(tick_labels(&yt)) {
        let v = map((xlo, t)).1.round() as i64;
        c.fill_rect(x0, v, x1 - x0, 1, GRID);
        c.fill_rect(x0 - 4, v, 4, 1, FRAME);
        c.text(
            x0 - 6 - Canvas::text_width(&label, 1),
            v - 4,
            &label,
            1,
            INK,
        );
    }
    c.set_clip(Some((x0, y0, x1, y1)));
    for s in &chart.series {
        let mut prev = None;
        for (k, p) in s.points.iter().enumerate() {
            let cur = ok(p).then(|| map(*p));
            match (prev, cur) {
                (Some(a), Some(b)) => c.line(a, b, 2, s.color),
                // An isolated point: a dot.
                (None, Some(b)) if !s.points.get(k + 1).is_some_and(ok) => {
                    c.fill_circle(b.0, b.1, 2.0, s.color)
                }
                _ => {}
            }
            prev = cur;
        }
        if decor.markers {
            for (u, v) in s.points.iter().filter(|p| ok(p)).map(|p| map(*p)) {
                c.fill_circle(u, v, 3.0, s.color);
            }
        }
    }
    // Lines 2 px wide, centred on their x; dashes start at the top.
    let line_left = |x: f64| (map((x, ylo)).0 - 1.0).round() as i64;
    for line in vlines() {
        let u = line_left(line.x);
        if line.dashed {
            for v in (y0..y1).step_by(10) {
                c.fill_rect(u, v, 2, 6.min(y1 - v), line.color);
            }
        } else {
            c.fill_rect(u, y0, 2, y1 - y0, line.color);
        }
    }
    c.set_clip(None);
    c.rect_outline(x0, y0, x1 - x0 + 1, y1 - y0 + 1, FRAME);
    let scale = if Canvas::text_width(&chart.title, 2) <= pw - 8 {
        2
    } else {
        1
    };
    c.text_centered(ox + pw / 2, oy + 6, &chart.title, scale, INK);
    c.text_centered((x0 + x1) / 2, y1 + 20, &chart.x_label, 1, INK);
    let y_mid = (y0 + y1 + Canvas::text_width(&chart.y_label, 1)) / 2;
    c.text_vertical(ox + 4, y_mid, &chart.y_label, 1, INK);
    let curves = chart.series.iter().map(|s| (&*s.name, s.color, Key::Curve));
    let labelled = |label: &str| !label.is_empty();
    let band_keys = bands()
        .map(|(_, _, b)| (&*b.label, b.color, Key::Band))
        .filter(|k| labelled(k.0));
    let line_keys = vlines()
        .map(|l| (&*l.label, l.color, Key::Line(l.dashed)))
        .filter(|k| labelled(k.0));
    let keys: Vec<_> = curves.chain(band_keys).chain(line_keys).collect();
    // Rectangles text must avoid: the legend, then the line labels placed so far.
    let mut taken = Vec::new();
    if let Some(widest) = keys.iter().map(|k| Canvas::text_width(k.0, 1)).max() {
        let (bw, bh) = (widest + 30, keys.len() as i64 * 12 + 6);
        let (bx, by) = (x1 - bw - 6, y0 + 6);
        c.fill_rect(bx, by, bw, bh, WHITE);
        c.rect_outline(bx, by, bw, bh, FRAME);
        for (k, (name, color, key)) in keys.iter().enumerate() {
            let cy = by + 8 + k as i64 * 12;
            match key {
                Key::Curve => c.fill_rect(bx + 4, cy - 1, 16, 3, *color),
                Key::Band => {
                    c.fill_rect(bx + 4, cy - 3, 16, 7, *color);
                    c.rect_outline(bx + 4, cy - 3, 16, 7, darker(*color));
                }
                Key::Line(true) => {
                    c.fill_rect(bx + 4, cy - 1, 6, 2, *color);
                    c.fill_rect(bx + 14, cy - 1, 6, 2, *color);
                }
                Key::Line(false) => c.fill_rect(bx + 4, cy - 1, 16, 2, *color),
            }
            c.text(bx + 24, cy - 4, name, 1, INK);
        }
        taken.push((bx, by, bw, bh));
    }
    // Line labels beside the top of their line (right of it where they fit, else left), moved
    // down past the legend and earlier labels; one that no longer fits in the plot is dropped.
    for line in vlines().filter(|l| labelled(&l.label)) {
        let (u, tw) = (line_left(line.x), Canvas::text_width(&line.label, 1));
        let lx = if u + 5 + tw <= x1 - 2 {
            u + 5
        } else {
            u - 3 - tw
        };
        let mut rect = (lx - 1, y0 + 3, tw + 2, 10);
        while let Some(r) = taken.iter().find(|r| overlaps(rect, **r)) {
            rect.1 = r.1 + r.3 + 1;
        }
        if rect.1 + rect.3 < y1 {
            c.text(lx, rect.1 + 1, &line.label, 1, INK);
            taken.push(rect);
        }
    }
}

/// Writes stick-figure panels, `columns` per row (0 counts as 1), to the PNG `path`. All panels
/// share `view`: metres map to pixels isotropically (aspect ratio preserved, the view centred in
/// the panel below its title), with a grey ground line at `view.ground_y_m`; segments and points
/// outside a panel are clipped to it.
pub fn figure_strip(
    path: &Path,
    panels: &[Panel],
    columns: usize,
    view: View,
) -> Result<(), PlotError> {
    let invalid = |reason: &str| PlotError::Invalid {
        path: path.display().to_string(),
        reason: reason.to_string(),
    };
    let ok = |(lo, hi): (f64, f64)| {
        lo.is_finite() && hi.is_finite() && hi - lo > 0.0 && (hi - lo).is_finite()
    };
    if !ok(view.x_range_m) || !ok(view.y_range_m) {
        return Err(invalid("view ranges must be finite with lo < hi"));
    }
    let (pw, ph) = view.panel_px;
    if !(16..=4096).contains(&pw) || !(16..=4096).contains(&ph) {
        return Err(invalid("panel size must be 16..=4096 px a side"));
    }
    let (cols, w, h) = grid(path, panels.len(), columns, view.panel_px)?;
    let mut c = Canvas::new(w, h, WHITE);
    let (pw, ph) = (i64::from(pw), i64::from(ph));
    let ((xl, xh), (yl, yh)) = (view.x_range_m, view.y_range_m);
    let (dw, dh) = ((pw - 8) as f64, (ph - 20) as f64);
    let s = (dw / (xh - xl)).min(dh / (yh - yl));
    for (i, panel) in panels.iter().enumerate() {
        let (ox, oy) = ((i % cols) as i64 * pw, (i / cols) as i64 * ph);
        let (cx, cy) = (ox as f64 + 4.0 + dw / 2.0, oy as f64 + 16.0 + dh / 2.0);
        let map = |p: [f64; 2]| {
            (
                cx + (p[0] - (xl + xh) / 2.0) * s,
                cy - (p[1] - (yl + yh) / 2.0) * s,
            )
        };
        c.set_clip(Some((ox + 1, oy + 1, ox + pw - 1, oy + ph - 1)));
        if let Some(g) = view.ground_y_m {
            let v = map([xl, g]).1;
            c.line((ox as f64, v), ((ox + pw) as f64, v), 2, GROUND);
        }
        for seg in &panel.segments {
            c.line(map(seg.a), map(seg.b), seg.width_px, seg.color);
        }
        for &(p, color) in &panel.points {
            let (u, v) = map(p);
            c.fill_circle(u, v, 3.0, color);
        }
        c.text_centered(ox + pw / 2, oy + 4, &panel.title, 1, INK);
        c.set_clip(None);
        c.rect_outline(ox, oy, pw, ph, GRID);
    }
    c.save_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs::{self, File};
    use std::path::PathBuf;

    pub(crate) fn temp(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("tracc-plot-{}-{name}.png", std::process::id()))
    }

    /// A decoded RGB8 image.
    pub(crate) struct Img(pub(crate) u32, pub(crate) u32, pub(crate) Vec<u8>);

    impl Img {
        /// Decodes the PNG at `path` and removes the file.
        pub(crate) fn take(path: &Path) -> Self {
            let file = std::io::BufReader::new(File::open(path).unwrap());
            let mut reader = png::Decoder::new(file).read_info().unwrap();
            let mut buf = vec![0; reader.output_buffer_size().unwrap()];
            let info = reader.next_frame(&mut buf).unwrap();
            assert_eq!(info.color_type, png::ColorType::Rgb);
            fs::remove_file(path).unwrap();
            Self(info.width, info.height, buf)
        }

        /// `(x, y)` of the pixels of `color` in `[x0, x1) × [y0, y1)`.
        pub(crate) fn find(
            &self,
            (x0, y0, x1, y1): (u32, u32, u32, u32),
            color: [u8; 3],
        ) -> Vec<(u32, u32)> {
            let at = |&(x, y): &(u32, u32)| (y * self.0 + x) as usize * 3;
            let all = (y0..y1).flat_map(|y| (x0..x1).map(move |x| (x, y)));
            all.filter(|p| self.2[at(p)..at(p) + 3] == color).collect()
        }

        pub(crate) fn count(&self, rect: (u32, u32, u32, u32), color: [u8; 3]) -> usize {
            self.find(rect, color).len()
        }
    }

    fn series(name: &str, color: [u8; 3], points: &[(f64, f64)]) -> Series {
        Series {
            name: name.into(),
            points: points.to_vec(),
            color,
        }
    }

    fn chart(title: &str, series: Vec<Series>) -> Chart {
        let (x_label, y_label) = ("step".into(), "value".into());
        Chart {
            title: title.into(),
            x_label,
            y_label,
            series,
        }
    }

    #[test]
    fn nice_ticks_hand_checked() {
        assert_eq!(nice_ticks(0.0, 1.0, 6), [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        assert_eq!(nice_ticks(0.0, 37.0, 6), [0.0, 10.0, 20.0, 30.0]);
        assert_eq!(nice_ticks(-37.0, 0.0, 6), [-30.0, -20.0, -10.0, 0.0]);
        assert_eq!(nice_ticks(1.0, -1.0, 5), [-1.0, -0.5, 0.0, 0.5, 1.0]);
        let small = [-0.012, -0.01, -0.008, -0.006, -0.004, -0.002];
        assert_eq!(nice_ticks(-0.013, -0.002, 6), small);
        assert_eq!(nice_ticks(0.0, 10.1, 6), [0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(
            nice_ticks(0.0, 5.0e4, 6),
            [0.0, 1.0e4, 2.0e4, 3.0e4, 4.0e4, 5.0e4]
        );
        assert_eq!(nice_ticks(2.5, 2.5, 6), [2.5]);
        assert!(nice_ticks(f64::NAN, 1.0, 6).is_empty());
        assert!(nice_ticks(0.0, f64::INFINITY, 6).is_empty());
        for (lo, hi) in [
            (-3.7, 12.9),
            (1.0e-7, 3.0e-7),
            (-1.0e9, 7.0e9),
            (0.95, 1.05),
        ] {
            let t = nice_ticks(lo, hi, 6);
            assert!((3..=6).contains(&t.len()), "{lo}..{hi}: {t:?}");
            assert!(t.iter().all(|v| (lo..=hi).contains(v)), "{lo}..{hi}: {t:?}");
        }
    }

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(tick_labels(&[0.0, 0.5, 1.0, 1.5]), ["0", "0.5", "1", "1.5"]);
        let tenths = ["0", "0.2", "0.4", "0.6", "0.8", "1"];
        assert_eq!(tick_labels(&nice_ticks(0.0, 1.0, 6)), tenths);
        assert_eq!(tick_labels(&[0.0, 1.0e4, 2.5e4]), ["0", "1e4", "2.5e4"]);
        assert_eq!(tick_labels(&[-2.0e-4, 0.0]), ["-2e-4", "0"]);
    }

    #[test]
    fn text_puts_dark_pixels_on_glyphs() {
        let dark = |c: &Canvas, (x0, y0, x1, y1)| {
            let all = (y0..y1).flat_map(|y| (x0..x1).map(move |x| (x, y)));
            all.filter(|&(x, y)| c.pixel(x, y) == Some(INK)).count()
        };
        let glyph = font8x8::legacy::BASIC_LEGACY[b'A' as usize];
        let lit = glyph.iter().map(|r| r.count_ones() as usize).sum::<usize>();
        assert!(lit >= 10);
        let mut c = Canvas::new(40, 20, WHITE);
        c.text(2, 2, "A", 1, INK);
        assert_eq!(
            dark(&c, (2, 2, 10, 10)),
            lit,
            "the glyph's pixels in its cell"
        );
        assert_eq!(dark(&c, (0, 0, 40, 20)), lit, "no ink outside the cell");
        let mut c = Canvas::new(40, 20, WHITE);
        c.text(2, 2, "A", 2, INK);
        assert_eq!(dark(&c, (2, 2, 18, 18)), 4 * lit);
        let mut c = Canvas::new(20, 40, WHITE);
        c.text_vertical(2, 30, "A", 1, INK);
        assert_eq!(dark(&c, (2, 22, 10, 30)), lit);
    }

    #[test]
    fn line_charts_round_trip() {
        let path = temp("chart");
        let sine: Vec<_> = (0..200)
            .map(|i| (i as f64 * 50.0, (i as f64 / 20.0).sin()))
            .collect();
        let (a, b) = (&[(0.0, 1.0), (1.0, 0.5)], &[(0.0, 0.2), (1.0, 0.9)]);
        let charts = [
            chart("reward", vec![series("mean", PALETTE[3], &sine)]),
            chart(
                "loss",
                vec![series("a", PALETTE[0], a), series("b", PALETTE[2], b)],
            ),
            chart("third", vec![]),
        ];
        line_charts(&path, &charts, 2).unwrap();
        assert!(!PathBuf::from(format!("{}.tmp", path.display())).exists());
        let img = Img::take(&path);
        assert_eq!((img.0, img.1), (960, 600));
        let plot = |ox: u32, oy: u32| (ox + 80, oy + 30, ox + 464, oy + 262);
        assert!(
            img.count(plot(0, 0), PALETTE[3]) > 300,
            "series colour in panel 1"
        );
        assert!(img.count(plot(480, 0), PALETTE[0]) > 100);
        assert!(img.count(plot(480, 0), PALETTE[2]) > 100);
        assert_eq!(img.count(plot(480, 0), PALETTE[3]), 0);
        assert_eq!(
            img.count((480, 300, 960, 600), WHITE),
            480 * 300,
            "empty cell"
        );
        assert!(img.count((0, 0, 480, 28), INK) > 20, "title drawn");
        assert_eq!(img.count((0, 0, 4, 4), WHITE), 16, "corner is background");
    }

    #[test]
    fn line_charts_tolerate_bad_data() {
        let path = temp("bad");
        let (nan, inf) = (f64::NAN, f64::INFINITY);
        let gappy = [(0.0, 1.0), (1.0, nan), (2.0, 3.0), (inf, 1.0), (3.0, 2.0)];
        let charts = [
            vec![
                series("gappy", PALETTE[0], &gappy),
                series("empty", PALETTE[1], &[]),
                series("lone", PALETTE[4], &[(nan, 0.0), (1.5, 2.0), (nan, 0.0)]),
            ],
            vec![series(
                "flat",
                PALETTE[5],
                &[(0.0, 7.0), (1.0, 7.0), (2.0, 7.0)],
            )],
            vec![series("dot", PALETTE[6], &[(5.0, 5.0)])],
            vec![series("nan", PALETTE[7], &[(nan, nan), (-inf, 0.0)])],
            vec![],
        ]
        .map(|s| chart("", s));
        line_charts(&path, &charts, 0).unwrap();
        let img = Img::take(&path);
        assert_eq!((img.0, img.1), (480, 1500));
        assert!(
            img.count((80, 30, 464, 262), PALETTE[4]) > 0,
            "isolated point shown"
        );
        assert!(
            img.count((80, 330, 464, 562), PALETTE[5]) > 100,
            "constant series shown"
        );
        assert!(
            img.count((80, 630, 464, 862), PALETTE[6]) > 0,
            "single point shown"
        );
        line_charts(&path, &[], 3).unwrap();
        assert_eq!(Img::take(&path).0, 480);
    }

    fn annotated(chart: Chart, bands: Vec<Band>, vlines: Vec<VLine>) -> AnnotatedChart {
        AnnotatedChart {
            chart,
            bands,
            vlines,
            y_range: None,
            markers: false,
        }
    }

    fn band(x: (f64, f64), color: [u8; 3], label: &str) -> Band {
        let label = label.into();
        Band { x, color, label }
    }

    fn vline(x: f64, color: [u8; 3], dashed: bool, label: &str) -> VLine {
        let label = label.into();
        VLine {
            x,
            color,
            dashed,
            label,
        }
    }

    #[test]
    fn annotated_charts_without_annotations_match_line_charts() {
        let (plain, annot) = (temp("same-plain"), temp("same-annot"));
        let sine: Vec<_> = (0..120)
            .map(|i| (i as f64, (i as f64 / 9.0).sin()))
            .collect();
        let (nan, gappy) = (f64::NAN, [(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0)]);
        let charts = [
            chart("sine", vec![series("s", PALETTE[0], &sine)]),
            chart(
                "gappy",
                vec![
                    series("g", PALETTE[1], &gappy),
                    series("lone", PALETTE[2], &[(nan, 0.0), (1.5, 2.0)]),
                ],
            ),
            chart(
                "",
                vec![series("flat", PALETTE[3], &[(0.0, 7.0), (1.0, 7.0)])],
            ),
            chart("empty", vec![]),
            chart("no points", vec![series("none", PALETTE[4], &[])]),
        ];
        line_charts(&plain, &charts, 2).unwrap();
        let wrapped: Vec<_> = charts
            .iter()
            .map(|c| annotated(c.clone(), vec![], vec![]))
            .collect();
        annotated_charts(&annot, &wrapped, 2).unwrap();
        assert_eq!(fs::read(&plain).unwrap(), fs::read(&annot).unwrap());
        let (a, b) = (Img::take(&plain), Img::take(&annot));
        assert_eq!((a.0, a.1), (960, 900));
        assert!(a.0 == b.0 && a.1 == b.1 && a.2 == b.2, "same pixels");
    }

    /// Plot-area column of `x` in a panel at the origin whose x axis spans `0..10`.
    fn column(x: f64) -> u32 {
        (78.0 + x / 10.0 * 388.0).round() as u32
    }

    #[test]
    fn annotated_charts_draw_bands_lines_and_markers() {
        let path = temp("annotated");
        let (pink, dash, solid) = ([255, 224, 224], [200, 0, 200], [0, 150, 150]);
        let rising: Vec<_> = (0..=10).map(|i| (i as f64, i as f64 / 10.0)).collect();
        let mut fig = annotated(
            chart("success", vec![series("rate", PALETTE[0], &rising)]),
            vec![
                band((5.0, 3.0), pink, "window"),
                band((f64::NAN, 1.0), PALETTE[5], "skipped"),
            ],
            vec![
                vline(6.0, dash, true, "tau*"),
                vline(f64::INFINITY, PALETTE[6], false, "skipped"),
            ],
        );
        fig.y_range = Some((0.0, 2.0));
        fig.markers = true;
        let mut jerk = annotated(
            chart(
                "jerk",
                vec![series("j", PALETTE[1], &[(-1.0, 0.0), (1.0, 0.0)])],
            ),
            vec![],
            vec![vline(0.0, solid, false, "release")],
        );
        jerk.chart
            .series
            .push(series("k", PALETTE[2], &[(-1.0, 5.0)]));
        let mut plain = fig.clone();
        plain.markers = false;
        annotated_charts(&path, &[fig, jerk, plain], 2).unwrap();
        let img = Img::take(&path);
        assert_eq!((img.0, img.1), (960, 600));
        // The band fills its columns of the plot area (below the legend), and no others.
        let rows = (100, 262);
        let (a, b) = (column(3.0), column(5.0));
        let inside = img.find((a, rows.0, b, rows.1), pink);
        assert!(inside.len() > (b - a) as usize * 100, "{}", inside.len());
        assert_eq!(img.count((0, rows.0, a, rows.1), pink), 0);
        assert_eq!(img.count((b, rows.0, 480, rows.1), pink), 0);
        assert!(
            img.count((a, 0, b, 300), PALETTE[0]) > 20,
            "curve over band"
        );
        assert!(
            img.count((0, 0, 480, 300), PALETTE[5]) == 0,
            "NaN band skipped"
        );
        assert!(
            img.count((0, 0, 480, 300), PALETTE[6]) == 0,
            "infinite line skipped"
        );
        // The fixed y range 0..2 puts y = 1 (x = 10) half way up, at the right edge.
        let top = img.find((440, 28, 466, 264), PALETTE[0]);
        let high = top.iter().map(|p| p.1).min().unwrap();
        assert!(
            (140..=150).contains(&high),
            "top of the curve at row {high}"
        );
        // The dashed line: alternating runs down its column.
        let u = column(6.0) - 1;
        let col: Vec<bool> = (29..263)
            .map(|y| img.find((u, y, u + 1, y + 1), dash).len() == 1)
            .collect();
        let on = col.iter().filter(|p| **p).count();
        let runs = col.windows(2).filter(|w| w[0] != w[1]).count();
        assert!(
            on > col.len() * 2 / 5 && on < col.len() * 3 / 4,
            "{on} of {}",
            col.len()
        );
        assert!(runs >= 40, "{runs} transitions");
        assert_eq!(img.count((u + 2, 29, u + 6, 263), dash), 0, "2 px wide");
        assert!(
            img.count((u + 4, 28, u + 40, 42), INK) > 10,
            "label beside the top"
        );
        // Markers add pixels in the series colour.
        let (with, without) = (
            img.count((0, 0, 480, 300), PALETTE[0]),
            img.count((0, 300, 480, 600), PALETTE[0]),
        );
        assert!(with > without + 100, "markers: {with} vs {without}");
        // The solid line spans its column (range -1..1, so 0 is mid-plot), over the curve.
        let u = 480 + 78 + 194 - 1;
        assert_eq!(
            img.count((u, 29, u + 1, 264), solid),
            264 - 29,
            "inside the frame"
        );
        assert!(
            img.count((480 + 340, 34, 480 + 466, 80), solid) > 10,
            "in the legend"
        );
    }

    #[test]
    fn annotated_charts_place_labels_clear_of_the_legend() {
        let path = temp("labels");
        let line = |x, label| vline(x, INK, false, label);
        let charts = [annotated(
            chart(
                "t",
                vec![series(
                    "a long series name",
                    PALETTE[0],
                    &[(0.0, 0.0), (10.0, 1.0)],
                )],
            ),
            vec![],
            vec![line(10.0, "right edge"), line(9.5, "near"), line(0.0, "")],
        )];
        annotated_charts(&path, &charts, 1).unwrap();
        let img = Img::take(&path);
        // The legend (3 entries) covers rows 34..76 at the right; both labels go left of their
        // lines and below it, one under the other.
        let left = (78, 77, column(9.5) - 2, 110);
        assert!(img.count(left, INK) > 60, "{}", img.count(left, INK));
    }

    #[test]
    fn annotated_charts_reject_a_bad_y_range() {
        let path = temp("bad-range");
        for range in [
            (1.0, 1.0),
            (1.0, 0.0),
            (0.0, f64::NAN),
            (-f64::MAX, f64::MAX),
        ] {
            let mut a = annotated(chart("rates", vec![]), vec![], vec![]);
            a.y_range = Some(range);
            let err = annotated_charts(&path, &[a], 1).unwrap_err();
            assert!(matches!(err, PlotError::Invalid { .. }), "{err}");
            let msg = err.to_string();
            assert!(
                msg.contains(&*path.display().to_string()) && msg.contains("rates"),
                "{msg}"
            );
        }
        assert!(!path.exists());
    }

    fn view() -> View {
        let (x_range_m, y_range_m) = ((-1.0, 1.0), (-0.2, 1.8));
        View {
            x_range_m,
            y_range_m,
            ground_y_m: Some(0.0),
            panel_px: (200, 260),
        }
    }

    fn panel(
        title: &str,
        bones: &[([f64; 2], [f64; 2], [u8; 3])],
        points: Vec<([f64; 2], [u8; 3])>,
    ) -> Panel {
        let seg = |&(a, b, color)| Segment {
            a,
            b,
            color,
            width_px: 3,
        };
        Panel {
            title: title.into(),
            segments: bones.iter().map(seg).collect(),
            points,
        }
    }

    #[test]
    fn figure_strip_round_trip() {
        let path = temp("strip");
        let blue = [0, 0, 255];
        let (up, across) = (([0.0, 0.0], [0.0, 1.0]), ([-0.5, 0.5], [0.5, 0.5]));
        let panels = [
            panel(
                "human",
                &[(up.0, up.1, blue)],
                vec![([0.0, 1.0], PALETTE[3])],
            ),
            panel(
                "robot",
                &[(across.0, across.1, PALETTE[1]), (up.0, up.1, PALETTE[2])],
                vec![],
            ),
            panel("far", &[([-50.0, 0.5], [50.0, 0.5], PALETTE[4])], vec![]),
        ];
        figure_strip(&path, &panels, 2, view()).unwrap();
        let img = Img::take(&path);
        assert_eq!((img.0, img.1), (400, 520));
        let (first, second) = ((0, 0, 200, 260), (200, 0, 400, 260));
        assert!(img.count(first, blue) > 100, "segment in panel 1");
        assert!(img.count(first, PALETTE[3]) > 10, "joint in panel 1");
        assert_eq!(img.count(second, blue), 0);
        assert!(img.count((0, 0, 400, 260), GROUND) > 300, "ground line");
        assert!(img.count((0, 0, 200, 14), INK) > 10, "title");
        assert_eq!(
            img.count((200, 260, 400, 520), WHITE),
            200 * 260,
            "empty cell"
        );
        assert_eq!(img.count(second, PALETTE[4]), 0, "clipped to its own panel");
        // Isotropic: the 1 m horizontal and vertical bars span as many pixels.
        let span = |v: Vec<u32>| v.iter().max().unwrap() - v.iter().min().unwrap();
        let hx = span(img.find(second, PALETTE[1]).iter().map(|p| p.0).collect());
        let vy = span(img.find(second, PALETTE[2]).iter().map(|p| p.1).collect());
        assert!(
            hx >= 80 && hx.abs_diff(vy) <= 3,
            "horizontal {hx} px, vertical {vy} px"
        );
    }

    #[test]
    fn bad_view_is_an_error_and_keeps_the_old_file() {
        let path = temp("keep");
        fs::write(&path, b"old").unwrap();
        let err = figure_strip(
            &path,
            &[],
            1,
            View {
                x_range_m: (1.0, 1.0),
                ..view()
            },
        );
        let err = err.unwrap_err();
        assert!(matches!(err, PlotError::Invalid { .. }), "{err}");
        assert!(
            err.to_string().contains(&*path.display().to_string()),
            "{err}"
        );
        assert!(
            figure_strip(
                &path,
                &[],
                1,
                View {
                    panel_px: (0, 10),
                    ..view()
                }
            )
            .is_err()
        );
        assert_eq!(fs::read(&path).unwrap(), b"old");
        fs::remove_file(&path).unwrap();
    }

    #[test]
    fn missing_directory_is_an_error_naming_the_path() {
        let dir = std::env::temp_dir().join(format!("tracc-plot-missing-{}", std::process::id()));
        let path = dir.join("x.png");
        let err = line_charts(&path, &[], 1).unwrap_err();
        assert!(matches!(err, PlotError::Io { .. }), "{err}");
        assert!(
            err.to_string().contains(&*path.display().to_string()),
            "{err}"
        );
        let err = figure_strip(&path, &[], 1, view()).unwrap_err();
        assert!(
            err.to_string().contains(&*path.display().to_string()),
            "{err}"
        );
    }
}

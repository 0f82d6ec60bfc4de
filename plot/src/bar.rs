//! Grouped bar charts.

use std::path::Path;

use crate::{
    Canvas, FRAME, GRID, INK, PlotError, WHITE, grid, nice_ticks, tick_labels, valid_range,
};

/// Height of a bar chart in pixels.
const BAR_CHART_H: u32 = 320;
/// Least width of a bar chart in pixels.
const BAR_CHART_MIN_W: u32 = 480;
/// Plot-area margins of a bar chart: left, right (besides the legend), top, bottom.
const BAR_MARGIN: (i64, i64, i64, i64) = (78, 14, 40, 34);
/// Space between groups, and least width of a group, in pixels.
const GROUP_GAP: i64 = 16;
const GROUP_MIN: i64 = 48;
/// Least and greatest width of one bar in pixels.
const BAR_MIN: i64 = 20;
const BAR_MAX: i64 = 48;

/// One category of a [`BarChart`]: a bar per series.
#[derive(Debug, Clone, PartialEq)]
pub struct BarGroup {
    /// Label under the x axis (wrapped onto two lines or cut short to fit its group).
    pub label: String,
    /// One value per series, in the order of [`BarChart::series_names`]; a non-finite value
    /// leaves a gap marked `n/a`.
    pub values: Vec<f64>,
}

/// A grouped bar chart: categories along x, a bar per series side by side within each.
#[derive(Debug, Clone, PartialEq)]
pub struct BarChart {
    /// Title above the chart.
    pub title: String,
    /// Label along the y axis.
    pub y_label: String,
    /// Legend entries, one per series.
    pub series_names: Vec<String>,
    /// Bar colours, one per series.
    pub colors: Vec<[u8; 3]>,
    /// The categories, left to right.
    pub groups: Vec<BarGroup>,
    /// A fixed y axis `(lo, hi)`, finite with `lo < hi` (such as `(0.0, 1.0)` for rates); bars
    /// are clipped to it. `None` spans 0 and every value, with room for the value labels.
    pub y_range: Option<(f64, f64)>,
}

/// A bar's value label: three significant digits at most (`0.75`, `12.3`, `150`), `1.5e4`
/// style at 10⁴ and up or under 10⁻², `n/a` when not finite.
fn value_label(v: f64) -> String {
    let a = v.abs();
    match v {
        v if !v.is_finite() => "n/a".to_string(),
        0.0 => "0".to_string(),
        v if !(1.0e-2..1.0e4).contains(&a) => format!("{v:.1e}"),
        v if a >= 100.0 => format!("{v:.0}"),
        v if a >= 10.0 => trim(format!("{v:.1}")),
        v => trim(format!("{v:.2}")),
    }
}

/// `"0.50"` → `"0.5"`, `"2.00"` → `"2"`.
fn trim(s: String) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// `label` in lines of at most `max` characters: as is, else split in two (after the last space,
/// `_`, `-`, `/` or `.` in the second half of the first line, else at `max`), the second line cut
/// short with `..` if still too long.
fn fit_label(label: &str, max: usize) -> Vec<String> {
    let chars: Vec<char> = label.chars().collect();
    if chars.len() <= max {
        return vec![label.to_string()];
    }
    if max == 0 {
        return Vec::new();
    }
    let breaks =
        |k: &usize| matches!(chars[k - 1], ' ' | '_' | '-' | '/' | '.') || chars[*k] == ' ';
    let cut = (max.div_ceil(2).max(1)..=max)
        .rev()
        .find(breaks)
        .unwrap_or(max);
    let first: String = chars[..cut].iter().collect();
    let rest: String = chars[cut..].iter().collect();
    let rest = rest.trim_start();
    let second = if rest.chars().count() <= max {
        rest.to_string()
    } else if max > 2 {
        rest.chars().take(max - 2).chain("..".chars()).collect()
    } else {
        rest.chars().take(max).collect()
    };
    vec![first.trim_end().to_string(), second]
}

/// Writes a grouped bar chart to the PNG `path`: 320 px high and at least 480 px wide, wider
/// where the groups need it (each bar as wide as its value label, 20..=48 px, groups 16 px
/// apart), with the legend right of the plot.
///
/// Each group's bars stand side by side from 0 (or the nearer end of `y_range`), coloured per
/// series, each with its value printed above it (below it when negative); a non-finite value
/// leaves a gap marked `n/a`. Group labels go under the x axis, y ticks come from
/// [`nice_ticks`], with a light grid.
///
/// Fails, writing nothing, with [`PlotError::BarShape`] naming the group if a group's values do
/// not match the series, with [`PlotError::Invalid`] if `colors` does not match `series_names`
/// or `y_range` is not finite with `lo < hi`.
pub fn bar_chart(path: &Path, chart: &BarChart) -> Result<(), PlotError> {
    let name = || path.display().to_string();
    let invalid = |reason: String| PlotError::Invalid {
        path: name(),
        reason,
    };
    let n = chart.series_names.len();
    if chart.colors.len() != n {
        let k = chart.colors.len();
        return Err(invalid(format!("{k} bar colours for {n} series")));
    }
    if let Some(g) = chart.groups.iter().find(|g| g.values.len() != n) {
        return Err(PlotError::BarShape {
            path: name(),
            group: g.label.clone(),
            values: g.values.len(),
            series: n,
        });
    }
    if let Some(range) = chart.y_range.filter(|r| !valid_range(*r)) {
        return Err(invalid(format!(
            "y_range {range:?} must be finite with lo < hi"
        )));
    }
    let values = || chart.groups.iter().flat_map(|g| &g.values);
    let labels: Vec<Vec<String>> = chart
        .groups
        .iter()
        .map(|g| g.values.iter().map(|v| value_label(*v)).collect())
        .collect();
    let widest_value = labels.iter().flatten().map(|l| Canvas::text_width(l, 1));
    let bar_min = (widest_value.max().unwrap_or(0) + 4).clamp(BAR_MIN, BAR_MAX);
    let group_min = (n as i64 * bar_min + GROUP_GAP).max(GROUP_MIN);
    let widest_name = chart.series_names.iter().map(|s| Canvas::text_width(s, 1));
    let legend_w = widest_name.max().map_or(0, |w| w + 30);
    let right = BAR_MARGIN.1 + if legend_w > 0 { legend_w + 6 } else { 0 };
    let groups = chart.groups.len() as i64;
    let plot_min = groups.saturating_mul(group_min);
    let w = (BAR_MARGIN.0 + plot_min + right).max(i64::from(BAR_CHART_MIN_W));
    let w = u32::try_from(w).unwrap_or(u32::MAX);
    let (_, w, h) = grid(path, 1, 1, (w, BAR_CHART_H))?;
    let mut c = Canvas::new(w, h, WHITE);
    let (w, h) = (i64::from(w), i64::from(h));
    let (x0, x1) = (BAR_MARGIN.0, w - right);
    let (y0, y1) = (BAR_MARGIN.2, h - BAR_MARGIN.3);
    let (lo, hi) = chart.y_range.unwrap_or_else(|| {
        let finite = values().copied().filter(|v| v.is_finite());
        let (lo, hi) = finite.fold((0.0f64, 0.0f64), |(lo, hi), v| (lo.min(v), hi.max(v)));
        let span = hi - lo;
        match span {
            0.0 => (0.0, 1.0),
            s if !s.is_finite() => (lo.max(-f64::MAX / 4.0), hi.min(f64::MAX / 4.0)),
            s => (
                if lo < 0.0 { lo - s * 0.1 } else { lo },
                if hi > 0.0 { hi + s * 0.1 } else { hi },
            ),
        }
    });
    let map = |y: f64| y1 as f64 - (y.clamp(lo, hi) - lo) / (hi - lo) * (y1 - y0) as f64;
    let ticks = nice_ticks(lo, hi, 6);
    for (&t, label) in ticks.iter().zip(tick_labels(&ticks)) {
        let v = map(t).round() as i64;
        c.fill_rect(x0, v, x1 - x0, 1, GRID);
        c.fill_rect(x0 - 4, v, 4, 1, FRAME);
        let lx = x0 - 6 - Canvas::text_width(&label, 1);
        c.text(lx, v - 4, &label, 1, INK);
    }
    let base = map(0.0).round() as i64;
    let plot_w = x1 - x0;
    for (g, (group, labels)) in chart.groups.iter().zip(&labels).enumerate() {
        let g = g as i64;
        let (gx0, gx1) = (x0 + g * plot_w / groups, x0 + (g + 1) * plot_w / groups);
        let bar_w = ((gx1 - gx0 - GROUP_GAP) / (n as i64).max(1)).clamp(1, BAR_MAX);
        let left = (gx0 + gx1 - bar_w * n as i64) / 2;
        for (k, ((&v, label), color)) in group
            .values
            .iter()
            .zip(labels)
            .zip(&chart.colors)
            .enumerate()
        {
            let bx = left + k as i64 * bar_w;
            let cx = bx + bar_w / 2;
            if !v.is_finite() {
                c.text_centered(cx, base - 10, label, 1, FRAME);
                continue;
            }
            let top = map(v).round() as i64;
            c.set_clip(Some((x0, y0, x1, y1)));
            c.fill_rect(bx + 1, top.min(base), bar_w - 2, (top - base).abs(), *color);
            c.set_clip(None);
            let ly = if v >= 0.0 {
                (top - 10).max(y0 - 10)
            } else {
                (top + 2).min(y1 - 10)
            };
            c.text_centered(cx, ly, label, 1, INK);
        }
        let max_chars = ((gx1 - gx0 - 8) / 8).max(0) as usize;
        for (line, text) in fit_label(&group.label, max_chars).iter().enumerate() {
            c.text_centered((gx0 + gx1) / 2, y1 + 6 + line as i64 * 10, text, 1, INK);
        }
    }
    if base > y0 && base < y1 {
        c.fill_rect(x0, base, x1 - x0, 1, FRAME);
    }
    c.rect_outline(x0, y0, x1 - x0 + 1, y1 - y0 + 1, FRAME);
    let scale = if Canvas::text_width(&chart.title, 2) <= w - 8 {
        2
    } else {
        1
    };
    c.text_centered(w / 2, 6, &chart.title, scale, INK);
    let y_mid = (y0 + y1 + Canvas::text_width(&chart.y_label, 1)) / 2;
    c.text_vertical(4, y_mid, &chart.y_label, 1, INK);
    if legend_w > 0 {
        let (bx, by, bh) = (x1 + 10, y0, n as i64 * 12 + 6);
        c.rect_outline(bx, by, legend_w, bh, FRAME);
        for (k, (name, color)) in chart.series_names.iter().zip(&chart.colors).enumerate() {
            let cy = by + 8 + k as i64 * 12;
            c.fill_rect(bx + 4, cy - 3, 16, 7, *color);
            c.text(bx + 24, cy - 4, name, 1, INK);
        }
    }
    c.save_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PALETTE;
    use crate::tests::{Img, temp};

    fn group(label: &str, values: &[f64]) -> BarGroup {
        let (label, values) = (label.into(), values.to_vec());
        BarGroup { label, values }
    }

    fn bars(names: &[&str], groups: Vec<BarGroup>) -> BarChart {
        BarChart {
            title: "candidates".into(),
            y_label: "rate".into(),
            series_names: names.iter().map(|s| s.to_string()).collect(),
            colors: PALETTE[..names.len()].to_vec(),
            groups,
            y_range: Some((0.0, 1.0)),
        }
    }

    /// Height in pixels of the tallest column of `color` in the plot area, and its x.
    fn bar_height(img: &Img, color: [u8; 3]) -> (u32, u32) {
        let plot = |x| (x, 40, x + 1, img.1 - 34);
        let x1 = img.0 - 120; // left of any short-named legend
        let tallest = (78..x1)
            .map(|x| (img.count(plot(x), color) as u32, x))
            .max();
        tallest.unwrap()
    }

    #[test]
    fn value_and_group_labels_are_short() {
        let labels = [
            0.75, 0.5, 1.0, 0.999, 12.34, 150.2, 1.5e4, 0.004, -0.25, 0.0,
        ];
        let want = [
            "0.75", "0.5", "1", "1", "12.3", "150", "1.5e4", "4.0e-3", "-0.25", "0",
        ];
        assert_eq!(labels.map(value_label), want);
        assert_eq!(value_label(f64::NAN), "n/a");
        assert_eq!(fit_label("short", 10), ["short"]);
        assert_eq!(fit_label("two words", 5), ["two", "words"]);
        assert_eq!(
            fit_label("reward_candidate_alpha", 10),
            ["reward_", "candidat.."]
        );
        assert_eq!(fit_label("abcdefghijkl", 5), ["abcde", "fgh.."]);
        assert_eq!(fit_label("abc", 2), ["ab", "c"]);
        assert!(fit_label("abc", 0).is_empty());
        for s in ["a b c d e f g h", "x_y-z/w.v u", "ééééééééé"] {
            for max in 1..12 {
                let lines = fit_label(s, max);
                assert!(lines.len() <= 2 && lines.iter().all(|l| l.chars().count() <= max));
            }
        }
    }

    #[test]
    fn bar_chart_round_trip() {
        let path = temp("bars");
        let chart = bars(
            &["success", "survival"],
            vec![
                group("baseline", &[0.25, 0.5]),
                group("a rather long candidate label", &[0.75, f64::NAN]),
                group("", &[1.5, -0.5]),
            ],
        );
        bar_chart(&path, &chart).unwrap();
        assert!(!path.with_extension("png.tmp").exists());
        let img = Img::take(&path);
        assert_eq!((img.0, img.1), (480, 320));
        assert!(img.count((0, 0, 480, 28), INK) > 40, "title");
        assert!(img.count((78, 287, 400, 310), INK) > 60, "group labels");
        assert!(img.count((380, 40, 480, 70), PALETTE[1]) > 50, "legend");
        // The n/a gap: survival bars only in groups 1 and 3; the "n/a" in group 2.
        // Right margin: 14 px, the legend ("survival": 64 + 30 px) and 6 px.
        let plot_w = (480 - (14 + 94 + 6) - 78) / 3;
        let group2 = (78 + plot_w as u32, 40, 78 + 2 * plot_w as u32, 286);
        assert_eq!(img.count(group2, PALETTE[1]), 0);
        assert!(img.count(group2, PALETTE[0]) > 1000);
        assert!(img.count((group2.0, 270, group2.2, 286), FRAME) > 10, "n/a");
    }

    #[test]
    fn bar_heights_are_proportional() {
        for y_range in [Some((0.0, 1.0)), None] {
            let path = temp("heights");
            let mut chart = bars(&["a", "b"], vec![group("g", &[0.25, 0.5])]);
            chart.y_range = y_range;
            bar_chart(&path, &chart).unwrap();
            let img = Img::take(&path);
            let ((a, xa), (b, xb)) = (bar_height(&img, PALETTE[0]), bar_height(&img, PALETTE[1]));
            assert!(
                a > 40 && b.abs_diff(2 * a) <= 2,
                "{y_range:?}: {a} px and {b} px"
            );
            assert!(xa < xb, "side by side");
            if y_range.is_some() {
                assert!(a.abs_diff(246 / 4) <= 1, "quarter of the plot: {a}");
            }
        }
    }

    #[test]
    fn many_groups_widen_the_chart() {
        let path = temp("wide");
        let groups = (0..12).map(|i| group(&format!("policy {i}"), &[0.5; 3]));
        bar_chart(&path, &bars(&["success", "b", "c"], groups.collect())).unwrap();
        let img = Img::take(&path);
        // 12 groups of 3 bars 28 px wide (the "0.5" labels plus 4) and 16 px gaps, the margins and
        // the legend ("success": 56 + 30 px).
        assert_eq!((img.0, img.1), (78 + 12 * (3 * 28 + 16) + 14 + 86 + 6, 320));
        let path = temp("empty-bars");
        bar_chart(&path, &bars(&[], vec![group("only", &[])])).unwrap();
        assert_eq!(Img::take(&path).0, 480);
    }

    #[test]
    fn bar_chart_errors_name_the_file_and_group() {
        let path = temp("bar-errors");
        let good = bars(&["a", "b"], vec![group("ok", &[0.1, 0.2])]);
        let mut short = good.clone();
        short.groups.push(group("lopsided", &[0.3]));
        let err = bar_chart(&path, &short).unwrap_err();
        assert!(
            matches!(&err, PlotError::BarShape { group, values: 1, series: 2, .. } if group == "lopsided"),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("lopsided") && msg.contains(&*path.display().to_string()),
            "{msg}"
        );
        let mut colors = good.clone();
        colors.colors.pop();
        let err = bar_chart(&path, &colors).unwrap_err();
        assert!(matches!(err, PlotError::Invalid { .. }), "{err}");
        for range in [(0.0, 0.0), (f64::NEG_INFINITY, 1.0)] {
            let mut ranged = good.clone();
            ranged.y_range = Some(range);
            let err = bar_chart(&path, &ranged).unwrap_err();
            assert!(matches!(err, PlotError::Invalid { .. }), "{err}");
        }
        assert!(!path.exists());
    }
}

//! PNG plots (plotters): stacked panels of time series sharing the time axis, and histograms.
use plotters::prelude::*;
use std::path::Path;

/// One curve of a panel.
pub struct Series<'a> {
    pub label: String,
    pub t: &'a [f64],
    pub y: Vec<f64>,
    /// Dashed (references, limits) or solid.
    pub dashed: bool,
    /// Index into the palette; curves that belong together share a colour.
    pub color: usize,
}

/// A panel: a y-axis label and its curves.
pub struct Panel<'a> {
    pub y_label: String,
    /// Logarithmic y axis (values must be > 0).
    pub log_scale: bool,
    pub series: Vec<Series<'a>>,
}

/// Font of axis descriptions and legends. plotters clips glyphs that reach left of their
/// origin (the `j` of `panda_joint1` in a proportional font); a monospaced face has none.
const LABEL_FONT: &str = "DejaVu Sans Mono";

/// A tick label with as few digits as the value needs (`80`, `0.25`, `-1.5e-3`).
fn tick(v: f64) -> String {
    // Ticks through zero come out as ±1e-17 or so: rounding, not a value.
    if v.abs() < 1e-12 {
        return "0".into();
    }
    if v.abs() < 1e-3 || v.abs() >= 1e5 {
        return format!("{v:.1e}");
    }
    let text = format!("{v:.4}");
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn palette(i: usize) -> RGBColor {
    const COLORS: [RGBColor; 10] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
        RGBColor(188, 189, 34),
        RGBColor(23, 190, 207),
    ];
    COLORS[i % COLORS.len()]
}

fn range_of<'a>(values: impl Iterator<Item = &'a f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = if hi > lo {
        0.05 * (hi - lo)
    } else {
        0.5 * lo.abs().max(1e-9)
    };
    (lo - pad, hi + pad)
}

type PlotResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;

fn boxed<E: std::error::Error + Send + Sync + 'static>(
    e: E,
) -> Box<dyn std::error::Error + Send + Sync> {
    Box::new(e)
}

/// Stacked panels against time `t` (s), one PNG of `width × (height per panel)` pixels.
pub fn time_series(
    path: &Path,
    title: &str,
    panels: &[Panel<'_>],
    width: u32,
    panel_height: u32,
) -> PlotResult {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let height = panel_height * panels.len() as u32 + 40;
    let root = BitMapBackend::new(path, (width, height)).into_drawing_area();
    root.fill(&WHITE).map_err(boxed)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(boxed)?;
    let areas = root.split_evenly((panels.len(), 1));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let (t0, t1) = range_of(panel.series.iter().flat_map(|s| s.t.iter()));
        // A log axis is drawn as log10(y) on a linear axis, labelled as powers of ten.
        let transform = |y: f64| {
            if panel.log_scale {
                if y > 0.0 {
                    y.log10()
                } else {
                    f64::NAN
                }
            } else {
                y
            }
        };
        let ys: Vec<Vec<f64>> = panel
            .series
            .iter()
            .map(|s| s.y.iter().map(|&y| transform(y)).collect())
            .collect();
        let (y0, y1) = range_of(ys.iter().flatten());
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(70)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(boxed)?;
        let power_of_ten = |v: &f64| format!("1e{v:.0}");
        let plain = |v: &f64| tick(*v);
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .y_desc(panel.y_label.as_str())
            .y_label_formatter(if panel.log_scale {
                &power_of_ten
            } else {
                &plain
            })
            .axis_desc_style((LABEL_FONT, 13))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(boxed)?;
        for (s, y) in panel.series.iter().zip(&ys) {
            let color = palette(s.color);
            let points =
                s.t.iter()
                    .copied()
                    .zip(y.iter().copied())
                    .filter(|(_, y)| y.is_finite());
            let drawn = if s.dashed {
                chart.draw_series(DashedLineSeries::new(points, 6, 4, color.stroke_width(1)))
            } else {
                chart.draw_series(LineSeries::new(points, color.stroke_width(2)))
            }
            .map_err(boxed)?;
            if !s.label.is_empty() {
                drawn.label(s.label.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
                });
            }
        }
        if panel.series.iter().any(|s| !s.label.is_empty()) {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.3))
                .label_font((LABEL_FONT, 12))
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(boxed)?;
        }
    }
    root.present().map_err(boxed)?;
    Ok(())
}

/// A histogram of `values` with `bins` equal bins.
pub fn histogram(
    path: &Path,
    title: &str,
    x_label: &str,
    values: &[f64],
    bins: usize,
) -> PlotResult {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let bins = bins.max(1);
    let (lo, hi) = range_of(values.iter());
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for &v in values.iter().filter(|v| v.is_finite()) {
        let i = (((v - lo) / width) as usize).min(bins - 1);
        counts[i] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let root = BitMapBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(boxed)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0u32..(top + top / 10 + 1))
        .map_err(boxed)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("count")
        .draw()
        .map_err(boxed)?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &c)| {
            let x0 = lo + i as f64 * width;
            Rectangle::new([(x0, 0), (x0 + width, c)], palette(0).filled())
        }))
        .map_err(boxed)?;
    root.present().map_err(boxed)?;
    Ok(())
}

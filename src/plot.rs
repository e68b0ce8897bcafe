//! PNG plots (plotters): stacked panels of time series sharing the time axis, and histograms.
//!
//! Legends sit in a column right of the panels and panel titles above them, so neither covers
//! a curve; only the bottom panel carries the time axis.
//!
//! Each plot is drawn into a temporary file beside its target and renamed into place, so a
//! failure never leaves a truncated or empty PNG under the name asked for.
use plotters::backend::DrawingBackend;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// One curve of a panel.
pub struct Series<'a> {
    pub label: String,
    pub t: &'a [f64],
    pub y: Vec<f64>,
    /// Dashed (references, limits) or solid.
    pub dashed: bool,
    /// Index into the palette; curves that belong together share a colour.
    pub color: usize,
    /// Held from each sample to the next (a zero-order-hold input), not joined by lines.
    pub step: bool,
}

/// A panel: a title above it (empty: none), a y-axis label with its unit, and its curves.
pub struct Panel<'a> {
    pub title: String,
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

/// Largest |value| an axis spans: beyond it `hi − lo` overflows and plotters' tick search
/// never ends. Values past it are drawn at the edge (they are divergence, not data).
const AXIS_LIMIT: f64 = 1e300;

fn range_of<'a>(values: impl Iterator<Item = &'a f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &v in values.filter(|v| v.is_finite()) {
        let v = v.clamp(-AXIS_LIMIT, AXIS_LIMIT);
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

/// Why a plot was not written; every message names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    #[error("{} is a directory; give a file name like {}", .path.display(), .example.display())]
    IsDirectory { path: PathBuf, example: PathBuf },
    #[error("{} is not a regular file (a device, pipe or socket); give a file name for the PNG", .path.display())]
    NotAFile { path: PathBuf },
    #[error("{}: {} is a file, not a directory; choose another place for the plot", .path.display(), .file.display())]
    ParentIsFile { path: PathBuf, file: PathBuf },
    #[error("{}: cannot create the directory {}: {source}", .path.display(), .dir.display())]
    CreateDir {
        path: PathBuf,
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {}: {source}", .path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: {} × {} pixels is too large an image; plot fewer series", .path.display(), .width, .height)]
    TooLarge {
        path: PathBuf,
        width: u64,
        height: u64,
    },
    #[error("cannot draw {}: {message}", .path.display())]
    Draw { path: PathBuf, message: String },
}

/// What the plot functions return: a [`PlotError`], boxed.
pub type PlotResult = Result<(), Box<dyn std::error::Error + Send + Sync>>;

/// The bitmap backend's error type (plotters does not export its name).
type BitmapError = <BitMapBackend<'static> as DrawingBackend>::ErrorType;

/// plotters' errors show their cause with `Debug`; this says it in words.
fn drawing_error(path: &Path, error: DrawingAreaErrorKind<BitmapError>) -> PlotError {
    use plotters_backend::DrawingErrorKind;
    let message = match error {
        DrawingAreaErrorKind::BackendError(DrawingErrorKind::DrawingError(e)) => match e {
            BitmapError::IOError(source) => {
                return PlotError::Write {
                    path: path.to_path_buf(),
                    source,
                }
            }
            BitmapError::ImageError(e) => {
                // The encoder's I/O failures (a full disk) carry the OS error as their source.
                let io = std::error::Error::source(&e)
                    .and_then(|s| s.downcast_ref::<std::io::Error>())
                    .map(|io| match io.raw_os_error() {
                        Some(code) => std::io::Error::from_raw_os_error(code),
                        None => std::io::Error::new(io.kind(), io.to_string()),
                    });
                match io {
                    Some(source) => {
                        return PlotError::Write {
                            path: path.to_path_buf(),
                            source,
                        }
                    }
                    None => e.to_string(),
                }
            }
            BitmapError::InvalidBuffer => "the pixel buffer does not match the image size".into(),
            #[allow(unreachable_patterns)]
            other => format!("{other:?}"),
        },
        DrawingAreaErrorKind::BackendError(DrawingErrorKind::FontError(e)) => {
            format!("font error: {e}")
        }
        other => other.to_string(),
    };
    PlotError::Draw {
        path: path.to_path_buf(),
        message,
    }
}

/// Checks that `path` can name a plot file: not a directory, and no ancestor is a file.
/// `example` is the file name the message suggests inside a directory (`lesson.png`).
pub fn check_target(path: &Path, example: &str) -> Result<(), PlotError> {
    let names_a_directory = path.is_dir()
        || path.file_name().is_none()
        || path
            .as_os_str()
            .to_string_lossy()
            .ends_with(std::path::MAIN_SEPARATOR);
    if names_a_directory {
        return Err(PlotError::IsDirectory {
            path: path.to_path_buf(),
            example: path.join(example),
        });
    }
    // The PNG replaces the file by a rename: never a device such as /dev/null.
    if let Ok(meta) = std::fs::metadata(path) {
        if !meta.is_file() {
            return Err(PlotError::NotAFile {
                path: path.to_path_buf(),
            });
        }
    }
    // The nearest ancestor that exists must be a directory (the rest is created).
    if let Some(existing) = path
        .ancestors()
        .skip(1)
        .find(|a| !a.as_os_str().is_empty() && std::fs::symlink_metadata(a).is_ok())
    {
        if !existing.is_dir() {
            return Err(PlotError::ParentIsFile {
                path: path.to_path_buf(),
                file: existing.to_path_buf(),
            });
        }
    }
    Ok(())
}

/// A hidden file beside `path` that a plot is drawn into before it replaces `path`; its
/// `.png` extension makes the encoder write PNG whatever `path` is called.
fn staging_path(path: &Path) -> PathBuf {
    let mut name = std::ffi::OsString::from(".");
    name.push(path.file_name().unwrap_or_default());
    name.push(format!(".{}.tmp.png", std::process::id()));
    path.with_file_name(name)
}

/// Draws with `draw` into a staging file and renames it to `path`; on failure the staging
/// file is removed and `path` is left as it was.
fn write_png(
    path: &Path,
    (width, height): (u64, u64),
    draw: impl FnOnce(&Path, (u32, u32)) -> Result<(), DrawingAreaErrorKind<BitmapError>>,
) -> PlotResult {
    check_target(path, "plot.png")?;
    // A symbolic link keeps pointing where it did: the file it names is replaced.
    let resolved;
    let path = if path.is_symlink() {
        resolved = std::fs::canonicalize(path).or_else(|_| {
            // A dangling link: the file it will name, relative to the link's directory.
            std::fs::read_link(path).map(|to| path.parent().unwrap_or(Path::new("")).join(to))
        });
        match &resolved {
            Ok(real) => real.as_path(),
            Err(_) => path,
        }
    } else {
        path
    };
    // 10⁸ pixels are 300 MB of RGB: far beyond any plot drawn here.
    let size = match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) if width.saturating_mul(height) <= 100_000_000 => (w, h),
        _ => {
            return Err(PlotError::TooLarge {
                path: path.to_path_buf(),
                width,
                height,
            }
            .into())
        }
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::CreateDir {
            path: path.to_path_buf(),
            dir: dir.to_path_buf(),
            source,
        })?;
    }
    let staging = staging_path(path);
    let write = |source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    };
    // Created here, so that an unwritable place is reported as such before any drawing.
    std::fs::File::create(&staging).map_err(write)?;
    let outcome = draw(&staging, size)
        .map_err(|e| drawing_error(path, e))
        .and_then(|()| std::fs::rename(&staging, path).map_err(write));
    if outcome.is_err() {
        let _ = std::fs::remove_file(&staging);
    }
    Ok(outcome?)
}

/// Width of the legend column right of the panels (px).
const LEGEND_WIDTH: u32 = 180;
/// Height of the shared time axis under the bottom panel (px).
const TIME_AXIS_HEIGHT: u32 = 40;

/// Stacked panels against time `t` (s), one PNG of `width × (height per panel)` pixels, the
/// legend column included in `width`.
pub fn time_series(
    path: &Path,
    title: &str,
    panels: &[Panel<'_>],
    width: u32,
    panel_height: u32,
) -> PlotResult {
    if panels.is_empty() {
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            message: "no panels to draw".into(),
        }
        .into());
    }
    let height = u64::from(panel_height)
        .saturating_mul(panels.len() as u64)
        .saturating_add(40 + u64::from(TIME_AXIS_HEIGHT));
    let width = width.max(LEGEND_WIDTH + 200);
    write_png(path, (u64::from(width), height), |file, size| {
        draw_time_series(file, size, title, panels)
    })
}

/// A legend entry: label, colour, dashed.
type LegendEntry = (String, RGBColor, bool);

fn legend_of(panel: &Panel<'_>) -> Vec<LegendEntry> {
    let mut entries: Vec<LegendEntry> = Vec::new();
    for s in &panel.series {
        if !s.label.is_empty() && !entries.iter().any(|(l, _, _)| *l == s.label) {
            entries.push((s.label.clone(), palette(s.color), s.dashed));
        }
    }
    entries
}

fn draw_time_series(
    file: &Path,
    size: (u32, u32),
    title: &str,
    panels: &[Panel<'_>],
) -> Result<(), DrawingAreaErrorKind<BitmapError>> {
    let root = BitMapBackend::new(file, size).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let (plots, legends) = root.split_horizontally(size.0.saturating_sub(LEGEND_WIDTH));
    let n = panels.len() as u32;
    let height = plots.dim_in_pixel().1;
    let each = height.saturating_sub(TIME_AXIS_HEIGHT) / n;
    let breaks: Vec<u32> = (1..n).map(|i| i * each).collect();
    let areas = plots.split_by_breakpoints([] as [u32; 0], &breaks);
    let legend_areas = legends.split_by_breakpoints([] as [u32; 0], &breaks);
    // One legend for the plot when every panel has the same curves.
    let first_legend = legend_of(&panels[0]);
    let shared = panels.iter().all(|p| legend_of(p) == first_legend);
    let (t0, t1) = range_of(
        panels
            .iter()
            .flat_map(|p| p.series.iter().flat_map(|s| s.t.iter())),
    );
    for (i, ((panel, area), legend)) in panels
        .iter()
        .zip(areas.iter())
        .zip(legend_areas.iter())
        .enumerate()
    {
        let bottom = i + 1 == panels.len();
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
        let mut builder = ChartBuilder::on(area);
        builder
            .margin_left(8)
            .margin_right(12)
            .margin_top(4)
            .margin_bottom(4)
            .x_label_area_size(if bottom { TIME_AXIS_HEIGHT } else { 0 })
            .y_label_area_size(78);
        if !panel.title.is_empty() {
            builder.caption(panel.title.as_str(), (LABEL_FONT, 13));
        }
        let mut chart = builder.build_cartesian_2d(t0..t1, y0..y1)?;
        let power_of_ten = |v: &f64| format!("1e{v:.0}");
        let plain = |v: &f64| tick(*v);
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(panel.y_label.as_str())
            .y_labels(6)
            .y_label_formatter(if panel.log_scale {
                &power_of_ten
            } else {
                &plain
            })
            .axis_desc_style((LABEL_FONT, 13))
            .light_line_style(RGBColor(235, 235, 235));
        if bottom {
            mesh.x_desc("t [s]");
        }
        mesh.draw()?;
        for (s, y) in panel.series.iter().zip(&ys) {
            let color = palette(s.color);
            // On the axes: plotters' pixel arithmetic overflows for points far outside.
            let samples: Vec<(f64, f64)> =
                s.t.iter()
                    .copied()
                    .zip(y.iter().copied())
                    .filter(|(t, y)| t.is_finite() && y.is_finite())
                    .map(|(t, y)| (t.clamp(t0, t1), y.clamp(y0, y1)))
                    .collect();
            let points = if s.step { held(&samples, t1) } else { samples };
            if s.dashed {
                chart.draw_series(DashedLineSeries::new(points, 6, 4, color.stroke_width(1)))?;
            } else {
                chart.draw_series(LineSeries::new(points, color.stroke_width(2)))?;
            }
        }
        if !shared || i == 0 {
            draw_legend(legend, &legend_of(panel))?;
        }
    }
    root.present()?;
    Ok(())
}

/// A zero-order hold through `samples`: each value held until the next sample's time, the
/// last for one more period (up to `t_end`).
fn held(samples: &[(f64, f64)], t_end: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(2 * samples.len());
    for (k, &(t, y)) in samples.iter().enumerate() {
        let next = match samples.get(k + 1) {
            Some(&(t_next, _)) => t_next,
            None if k > 0 => (t + (t - samples[k - 1].0)).min(t_end),
            None => t,
        };
        out.push((t, y));
        out.push((next, y));
    }
    out
}

fn draw_legend(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    entries: &[LegendEntry],
) -> Result<(), DrawingAreaErrorKind<BitmapError>> {
    const MAX_CHARS: usize = 20;
    for (j, (label, color, dashed)) in entries.iter().enumerate() {
        let y = 22 + 18 * j as i32;
        if *dashed {
            for x in [6, 18] {
                area.draw(&PathElement::new(
                    vec![(x, y), (x + 8, y)],
                    color.stroke_width(2),
                ))?;
            }
        } else {
            area.draw(&PathElement::new(
                vec![(6, y), (28, y)],
                color.stroke_width(2),
            ))?;
        }
        let text: String = if label.chars().count() > MAX_CHARS {
            label.chars().take(MAX_CHARS - 1).chain(['…']).collect()
        } else {
            label.clone()
        };
        area.draw(&Text::new(
            text,
            (34, y - 7),
            (LABEL_FONT, 12).into_font().color(&BLACK),
        ))?;
    }
    Ok(())
}

/// A histogram of step times (µs) on a logarithmic axis with the period `budget_us` drawn as
/// a vertical line: how far the steps are from the deadline, whatever their spread.
pub fn step_time_histogram(
    path: &Path,
    title: &str,
    values_us: &[f64],
    budget_us: f64,
    bins: usize,
) -> PlotResult {
    write_png(path, (900, 500), |file, size| {
        draw_step_times(file, size, title, values_us, budget_us, bins)
    })
}

fn draw_step_times(
    file: &Path,
    size: (u32, u32),
    title: &str,
    values_us: &[f64],
    budget_us: f64,
    bins: usize,
) -> Result<(), DrawingAreaErrorKind<BitmapError>> {
    let bins = bins.max(1);
    let logs: Vec<f64> = values_us
        .iter()
        .filter(|v| v.is_finite() && **v > 0.0)
        .map(|v| v.log10())
        .collect();
    let budget = (budget_us.is_finite() && budget_us > 0.0).then(|| budget_us.log10());
    let (lo, hi) = range_of(logs.iter().chain(budget.iter()));
    let (lo, hi) = (lo.floor().min(hi - 1.0), hi.ceil());
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for &x in &logs {
        let i = (((x - lo) / width).floor().max(0.0) as usize).min(bins - 1);
        counts[i] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let root = BitMapBackend::new(file, size).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(64)
        .build_cartesian_2d(lo..hi, 0u32..(top + top / 5 + 1))?;
    let decade = |v: &f64| {
        let us = 10f64.powf(*v);
        if (v - v.round()).abs() < 1e-9 {
            tick(us)
        } else {
            String::new()
        }
    };
    chart
        .configure_mesh()
        .x_desc("controller step time [µs] (log scale)")
        .y_desc("steps")
        .x_labels((hi - lo) as usize + 1)
        .x_label_formatter(&decade)
        .axis_desc_style((LABEL_FONT, 13))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
        let x0 = lo + i as f64 * width;
        Rectangle::new([(x0, 0), (x0 + width, c)], palette(0).filled())
    }))?;
    if let Some(x) = budget {
        let red = palette(3);
        chart.draw_series(DashedLineSeries::new(
            [(x, 0), (x, top + top / 5 + 1)],
            6,
            4,
            red.stroke_width(2),
        ))?;
        let (px, _) = chart.backend_coord(&(x, top + top / 5));
        root.draw(&Text::new(
            format!("Ts = {} µs", tick(budget_us)),
            (px - 110, 60),
            (LABEL_FONT, 13).into_font().color(&red),
        ))?;
    }
    root.present()?;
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
    write_png(path, (900, 500), |file, size| {
        draw_histogram(file, size, title, x_label, values, bins)
    })
}

fn draw_histogram(
    file: &Path,
    size: (u32, u32),
    title: &str,
    x_label: &str,
    values: &[f64],
    bins: usize,
) -> Result<(), DrawingAreaErrorKind<BitmapError>> {
    let bins = bins.max(1);
    let (lo, hi) = range_of(values.iter());
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for &v in values.iter().filter(|v| v.is_finite()) {
        // Values past the axis limit count in the edge bins; x is in [0, bins] then.
        let x = (v.clamp(lo, hi) - lo) / width;
        let i = if x.is_finite() && x >= 0.0 {
            (x.floor() as usize).min(bins - 1)
        } else {
            0
        };
        counts[i] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    let root = BitMapBackend::new(file, size).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0u32..(top + top / 10 + 1))?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("count")
        .draw()?;
    chart.draw_series(counts.iter().enumerate().map(|(i, &c)| {
        let x0 = lo + i as f64 * width;
        Rectangle::new([(x0, 0), (x0 + width, c)], palette(0).filled())
    }))?;
    root.present()?;
    Ok(())
}

/// Points that belong together: a legend label, the points, a palette index.
pub type ScatterGroup = (String, Vec<(f64, f64)>, usize);

/// A scatter panel: points in groups on a log y axis; a point with a NaN y (a run without a
/// figure) is drawn as a cross on the top edge.
pub struct ScatterPanel {
    pub x_label: String,
    pub y_label: String,
    pub groups: Vec<ScatterGroup>,
}

/// Scatter panels two to a row, one legend for all beside them.
pub fn scatter(path: &Path, title: &str, panels: &[ScatterPanel]) -> PlotResult {
    if panels.is_empty() {
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            message: "no panels to draw".into(),
        }
        .into());
    }
    let rows = panels.len().div_ceil(2) as u64;
    let width = if panels.len() == 1 { 760 } else { 1260 };
    write_png(path, (width, 60 + 380 * rows), |file, size| {
        draw_scatter(file, size, title, panels)
    })
}

fn draw_scatter(
    file: &Path,
    size: (u32, u32),
    title: &str,
    panels: &[ScatterPanel],
) -> Result<(), DrawingAreaErrorKind<BitmapError>> {
    let root = BitMapBackend::new(file, size).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 20))?;
    let (plots, legend) = root.split_horizontally(size.0.saturating_sub(LEGEND_WIDTH));
    let columns = if panels.len() == 1 { 1 } else { 2 };
    let areas = plots.split_evenly((panels.len().div_ceil(columns), columns));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let points = || panel.groups.iter().flat_map(|(_, p, _)| p.iter());
        let (x0, x1) = range_of(points().map(|(x, _)| x));
        let logs: Vec<f64> = points()
            .filter(|(_, y)| *y > 0.0)
            .map(|(_, y)| y.log10())
            .collect();
        let (y0, y1) = range_of(logs.iter());
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        let power_of_ten = |v: &f64| format!("{:.1e}", 10f64.powf(*v));
        let plain = |v: &f64| tick(*v);
        chart
            .configure_mesh()
            .x_desc(panel.x_label.as_str())
            .y_desc(panel.y_label.as_str())
            .x_label_formatter(&plain)
            .y_label_formatter(&power_of_ten)
            .y_labels(6)
            .axis_desc_style((LABEL_FONT, 13))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for (_, group, color) in &panel.groups {
            let color = palette(*color);
            let finite = group
                .iter()
                .filter(|(x, y)| x.is_finite() && *y > 0.0)
                .map(|&(x, y)| {
                    Circle::new(
                        (x.clamp(x0, x1), y.log10().clamp(y0, y1)),
                        3,
                        color.filled(),
                    )
                });
            chart.draw_series(finite)?;
            let missing = group
                .iter()
                .filter(|(x, y)| x.is_finite() && (y.is_nan() || *y <= 0.0))
                .map(|&(x, _)| Cross::new((x.clamp(x0, x1), y1), 4, color.stroke_width(2)));
            chart.draw_series(missing)?;
        }
    }
    let entries: Vec<LegendEntry> = panels[0]
        .groups
        .iter()
        .map(|(label, _, color)| (label.clone(), palette(*color), false))
        .collect();
    draw_legend(&legend, &entries)?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("recede-plot-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn files(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn a_failed_drawing_leaves_the_old_file_and_no_staging_file() {
        let dir = scratch("failed");
        let path = dir.join("plot.png");
        std::fs::write(&path, "old").unwrap();
        let outcome = write_png(&path, (100, 100), |file, size| {
            let root = BitMapBackend::new(file, size).into_drawing_area();
            root.fill(&WHITE)?;
            Err(DrawingAreaErrorKind::LayoutError)
        });
        let message = outcome.unwrap_err().to_string();
        assert!(
            message.contains("cannot draw") && message.contains("plot.png"),
            "{message}"
        );
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
        assert_eq!(files(&dir), ["plot.png"]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_plot_replaces_its_file_whole() {
        let dir = scratch("whole");
        let path = dir.join("h.png");
        std::fs::write(&path, "old").unwrap();
        histogram(
            &path,
            "t",
            "x",
            &[1.0, 2.0, 2.5, f64::NAN, 1e308, -1e308],
            10,
        )
        .unwrap();
        assert!(std::fs::read(&path).unwrap().starts_with(b"\x89PNG"));
        // Values of a diverged run: the axes stay finite and the drawing ends.
        let t = [0.0, 1.0, 2.0, 3.0];
        let panel = |log_scale| Panel {
            y_label: "y".into(),
            log_scale,
            title: "panel".into(),
            series: vec![Series {
                label: "y".into(),
                t: &t,
                y: vec![1e308, -1e308, f64::NAN, 0.0],
                dashed: false,
                color: 0,
                step: true,
            }],
        };
        time_series(
            &dir.join("t.png"),
            "t",
            &[panel(false), panel(true)],
            300,
            100,
        )
        .unwrap();
        assert_eq!(files(&dir), ["h.png", "t.png"]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn targets_that_are_no_file_are_refused_by_name() {
        let dir = scratch("targets");
        let message = check_target(&dir, "lesson.png").unwrap_err().to_string();
        assert_eq!(
            message,
            format!(
                "{} is a directory; give a file name like {}",
                dir.display(),
                dir.join("lesson.png").display()
            )
        );
        let message = check_target(Path::new("/dev/null"), "x.png")
            .unwrap_err()
            .to_string();
        assert!(
            message.contains("/dev/null is not a regular file"),
            "{message}"
        );
        let too_large = time_series(&dir.join("big.png"), "t", &[], 10, 10).unwrap_err();
        assert!(too_large.to_string().contains("no panels"), "{too_large}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_held_input_steps_at_each_sample() {
        let held = held(&[(0.0, 1.0), (0.1, 2.0), (0.2, -1.0)], 1.0);
        assert_eq!(
            held,
            [
                (0.0, 1.0),
                (0.1, 1.0),
                (0.1, 2.0),
                (0.2, 2.0),
                (0.2, -1.0),
                (0.30000000000000004, -1.0)
            ]
        );
        // The last sample is held up to the axis end at most.
        assert_eq!(held_end(&[(0.0, 1.0), (0.1, 2.0)], 0.15), 0.15);
        assert!(super::held(&[], 1.0).is_empty());
        assert_eq!(super::held(&[(0.5, 3.0)], 1.0), [(0.5, 3.0), (0.5, 3.0)]);
    }

    fn held_end(samples: &[(f64, f64)], t_end: f64) -> f64 {
        held(samples, t_end).last().unwrap().0
    }

    #[test]
    fn step_times_draw_with_the_budget_whatever_the_values() {
        let dir = scratch("steps");
        for (name, values) in [
            ("spread.png", vec![90.0, 110.0, 130.0, 4000.0]),
            ("one.png", vec![100.0]),
            ("odd.png", vec![0.0, -1.0, f64::NAN, f64::INFINITY, 50.0]),
            ("none.png", vec![]),
        ] {
            step_time_histogram(&dir.join(name), "t", &values, 5000.0, 40).unwrap();
            assert!(std::fs::read(dir.join(name))
                .unwrap()
                .starts_with(b"\x89PNG"));
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn scatter_draws_groups_with_missing_and_odd_points() {
        let dir = scratch("scatter");
        let panel = |x_label: &str| ScatterPanel {
            x_label: x_label.into(),
            y_label: "e [rad]".into(),
            groups: vec![
                ("ok".into(), vec![(0.0, 1e-3), (1.0, 2e-2), (2.0, 0.0)], 0),
                ("not".into(), vec![(1.5, f64::NAN), (f64::INFINITY, 1.0)], 7),
            ],
        };
        for (name, panels) in [
            ("one.png", vec![panel("a")]),
            ("three.png", vec![panel("a"), panel("b"), panel("c")]),
        ] {
            scatter(&dir.join(name), "t", &panels).unwrap();
            assert!(std::fs::read(dir.join(name))
                .unwrap()
                .starts_with(b"\x89PNG"));
        }
        assert!(scatter(&dir.join("none.png"), "t", &[]).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}

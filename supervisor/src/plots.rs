//! SVG plots of a run: the paper's figures from `trace.csv`, and latency percentile
//! curves from the run's serialized histograms.
//!
//! | function | file | paper |
//! |---|---|---|
//! | [`tracking_error`] | `tracking_error.svg` | Figs. 4, 9 |
//! | [`uncertainty`] | `uncertainty_joint{j}.svg` | Figs. 6, 7, 11 |
//! | [`voltages`] | `voltages.svg` | Fig. 8 |
//! | [`adaptive_parameters`] | `adaptive_parameters_joint{j}.svg` | Fig. 5 |
//! | [`compare_joint_error`] | caller's path | Fig. 10 |
//! | [`latency_percentiles`] | caller's path (`latency_percentiles.svg` in a run) | - |
//!
//! Text is written as SVG `<text>` elements (plotters' SVG backend with its built-in
//! size estimate), so no font files or font libraries are needed. Long traces are
//! decimated for drawing only ([`decimate`]: first and last point plus the minimum and
//! maximum of every pixel column), never for any number a report prints.

use crate::events::RunEvent;
use crate::trace::{Trace, TraceError};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use shared_types::latency;
use shared_types::messages::ADAPTIVE_PARAMETERS;
use shared_types::trace::{JointColumn, TIME_COLUMN};
use std::path::{Path, PathBuf};

/// The command limit u_max (Table 4), drawn on the voltage plot when it is approached.
pub const U_MAX_V: f64 = 40.0;
/// Voltages above this magnitude make [`voltages`] draw the +/- u_max lines.
pub const U_LIMIT_DRAW_THRESHOLD_V: f64 = 30.0;
/// Pixel columns a series is decimated to; each keeps at most two points.
pub const DECIMATION_BUCKETS: usize = 1000;
/// The file names of the run plots.
pub const TRACKING_ERROR_SVG: &str = "tracking_error.svg";
/// See [`voltages`].
pub const VOLTAGES_SVG: &str = "voltages.svg";
/// See [`latency_percentiles`].
pub const LATENCY_SVG: &str = "latency_percentiles.svg";
/// The joint whose uncertainty and adaptive parameters a run directory gets (the paper's).
pub const RUN_PLOT_JOINT: usize = 2;
/// The fuzzy sets of each input in rule order (N, Z, P), in words for the legend.
pub const FUZZY_WORDS: [&str; 3] = ["neg", "zero", "pos"];

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 640;
const LEGEND_WIDTH: u32 = 190;
const FONT: &str = "sans-serif";

/// Why a plot could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The trace could not be read.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A file of the run could not be read (not regular, too large...).
    #[error(transparent)]
    Read(#[from] shared_types::input::ReadError),
    /// The trace lacks a column the plot needs.
    #[error("trace has no column `{0}`")]
    MissingColumn(String),
    /// A histogram file is not a serialized histogram.
    #[error("{}: {source}", path.display())]
    Histogram {
        /// The file.
        path: PathBuf,
        /// What HdrHistogram said.
        #[source]
        source: shared_types::latency::HistogramError,
    },
    /// There is nothing to draw.
    #[error("{0}: nothing to plot")]
    NoData(String),
    /// plotters failed.
    #[error("drawing {}: {message}", path.display())]
    Draw {
        /// The file being drawn.
        path: PathBuf,
        /// plotters' message.
        message: String,
    },
}

// ---------------------------------------------------------------------------------
// Decimation

/// Points of `(x, y)` to draw at most `buckets` pixel columns wide: the first and the
/// last point, and in every column (equal spans of x between the first and last x) the
/// point of minimum and of maximum y, in their original order. Non-finite points are
/// dropped. Series of at most `2 * buckets + 2` points are returned whole.
pub fn decimate(x: &[f64], y: &[f64], buckets: usize) -> Vec<(f64, f64)> {
    let pts: Vec<(f64, f64)> = x
        .iter()
        .zip(y)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(&a, &b)| (a, b))
        .collect();
    let buckets = buckets.max(1);
    if pts.len() <= 2 * buckets + 2 {
        return pts;
    }
    let n = pts.len();
    let (x0, x1) = (pts[0].0, pts[n - 1].0);
    let span = x1 - x0;
    // Column of point i: by x when x spans a range, else by index.
    let column = |i: usize| -> usize {
        let f = if span > 0.0 {
            (pts[i].0 - x0) / span
        } else {
            i as f64 / (n - 1) as f64
        };
        ((f * buckets as f64) as usize).min(buckets - 1)
    };
    let mut out = Vec::with_capacity(2 * buckets + 2);
    out.push(pts[0]);
    let mut last_kept = 0usize;
    let mut i = 1usize;
    while i < n - 1 {
        let b = column(i);
        let (mut imin, mut imax) = (i, i);
        let mut j = i + 1;
        while j < n - 1 && column(j) == b {
            if pts[j].1 < pts[imin].1 {
                imin = j;
            }
            if pts[j].1 > pts[imax].1 {
                imax = j;
            }
            j += 1;
        }
        let (lo, hi) = if imin <= imax {
            (imin, imax)
        } else {
            (imax, imin)
        };
        for k in [lo, hi] {
            if k != last_kept {
                out.push(pts[k]);
                last_kept = k;
            }
        }
        i = j;
    }
    out.push(pts[n - 1]);
    out
}

// ---------------------------------------------------------------------------------
// histograms

/// Reads a serialized (HdrHistogram V2) histogram of the run directory into its
/// percentile curve: `(latency in microseconds, percentile in 0..=1)`. An empty histogram
/// gives an empty list.
pub fn read_percentiles(path: &Path) -> Result<Vec<(f64, f64)>, PlotError> {
    let bytes = shared_types::input::read_bytes(path, shared_types::run_dir::RUN_FILE)?;
    let h = latency::deserialize(&bytes).map_err(|source| PlotError::Histogram {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(latency::percentile_steps(&h)
        .into_iter()
        .map(|s| (s.value_ns as f64 / 1e3, s.quantile))
        .collect())
}

// ---------------------------------------------------------------------------------
// Drawing helpers

/// The series colours of every plot, in order.
pub(crate) const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(100, 100, 100),
    RGBColor(23, 190, 207),
];

struct Series {
    label: String,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    /// Stroke width in pixels.
    width: u32,
    dashed: bool,
}

impl Series {
    fn line(label: impl Into<String>, x: &[f64], y: &[f64], color: RGBColor) -> Series {
        Series {
            label: label.into(),
            points: decimate(x, y, DECIMATION_BUCKETS),
            color,
            width: 1,
            dashed: false,
        }
    }
}

/// How an axis maps its numbers to labels.
#[derive(Clone, Copy)]
enum Axis {
    /// Plain numbers.
    Linear,
    /// Values are log10 of the quantity; labelled by 10^v.
    Log10,
    /// Values are log10(1/(1-p)); labelled 0%, 90%, 99%, 99.9%, ...
    PercentileLog,
}

struct Panel {
    caption: String,
    x_desc: String,
    y_desc: String,
    x_axis: Axis,
    y_axis: Axis,
    /// Forced x range (else the data's).
    x_range: Option<(f64, f64)>,
    /// Values the y range must include.
    y_include: Vec<f64>,
    series: Vec<Series>,
    /// Vertical markers at these x, each with a few words (the run's events).
    markers: Vec<(f64, String)>,
}

fn draw_err(path: &Path) -> impl Fn(String) -> PlotError + '_ {
    move |message| PlotError::Draw {
        path: path.to_path_buf(),
        message,
    }
}

fn data_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// Largest magnitude an axis reaches. plotters' tick search loops forever on an infinite
/// span, so the extent is clamped here, which keeps the span (at most 2 x this), its
/// padding and the tick arithmetic finite; points beyond are drawn at the edge.
pub const AXIS_LIMIT: f64 = f64::MAX / 8.0;
/// Narrowest span of an axis relative to its magnitude: on a narrower one plotters' tick
/// steps approach the spacing of f64 values near it, where its tick search need not end.
pub const MIN_RELATIVE_SPAN: f64 = 1e-9;

/// The range an axis shows for `values`: the extent of the finite ones (NaN and infinities
/// are not drawn), clamped to +/-[`AXIS_LIMIT`], widened to at least [`MIN_RELATIVE_SPAN`]
/// of its magnitude (all-equal values get +/-10 % of their value, or +/-1 around zero),
/// then padded by `pad` (a fraction of the span, 0 to 1) on each side. `None` when no
/// value is finite. The result is always finite with `lo < hi`.
pub fn axis_range(values: impl IntoIterator<Item = f64>, pad: f64) -> Option<(f64, f64)> {
    let (lo, hi) = data_range(values.into_iter().filter(|v| v.is_finite()))?;
    let (lo, hi) = (
        lo.clamp(-AXIS_LIMIT, AXIS_LIMIT),
        hi.clamp(-AXIS_LIMIT, AXIS_LIMIT),
    );
    let magnitude = lo.abs().max(hi.abs());
    let (lo, hi) = if hi == lo {
        let half = if lo != 0.0 { 0.1 * magnitude } else { 1.0 };
        (lo - half, hi + half)
    } else {
        (lo, hi)
    };
    // Subnormal values have no 10 % to widen by: the floor is then the smallest normal.
    let min_span = (MIN_RELATIVE_SPAN * magnitude).max(f64::MIN_POSITIVE);
    let (lo, hi) = if hi - lo < min_span {
        // Halves, so that the midpoint of two large values cannot overflow.
        let mid = lo / 2.0 + hi / 2.0;
        (mid - min_span / 2.0, mid + min_span / 2.0)
    } else {
        (lo, hi)
    };
    // hi - lo <= 2 AXIS_LIMIT, so the padded range stays within 5/8 of f64::MAX.
    let pad = pad.clamp(0.0, 1.0) * (hi - lo);
    Some((lo - pad, hi + pad))
}

/// `s` without trailing zeros after a decimal point (and without a bare point).
fn trim_zeros(s: String) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// Tick labels readable at any scale: fixed decimals for ordinary magnitudes, and
/// mantissa-exponent with one exponent for the whole axis for very small or large
/// ones; one digit more than the tick step needs, trailing zeros trimmed.
fn number_formatter(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let span = (hi - lo).abs().max(f64::MIN_POSITIVE);
    let step = span / 10.0;
    let max_abs = lo.abs().max(hi.abs());
    let step_exp = step.log10().floor() as i32;
    let exp = max_abs.max(f64::MIN_POSITIVE).log10().floor() as i32;
    move |v: &f64| {
        let v = *v;
        if v.abs() < step * 1e-6 {
            return "0".to_string();
        }
        if !(1e-3..1e5).contains(&max_abs) {
            let digits = (exp - step_exp + 1).clamp(0, 5) as usize;
            let mantissa = v / 10f64.powi(exp);
            format!("{}e{exp}", trim_zeros(format!("{mantissa:.digits$}")))
        } else {
            let digits = (1 - step_exp).clamp(0, 9) as usize;
            trim_zeros(format!("{v:.digits$}"))
        }
    }
}

/// Label of a log10 axis value: 10^v to three significant digits, trimmed.
fn log10_label(v: &f64) -> String {
    let x = 10f64.powf(*v);
    if !(1e-3..1e6).contains(&x) {
        return format!("{x:.1e}");
    }
    let digits = (2 - x.log10().floor() as i32).max(0) as usize;
    trim_zeros(format!("{x:.digits$}"))
}

/// 0 -> "0%", 1 -> "90%", 2 -> "99%", 3 -> "99.9%", ...; "" off the decades.
fn percentile_label(v: &f64) -> String {
    let d = v.round();
    if (v - d).abs() > 1e-6 || d < 0.0 {
        return String::new();
    }
    match d as u32 {
        0 => "0%".to_string(),
        1 => "90%".to_string(),
        2 => "99%".to_string(),
        n => format!("99.{}%", "9".repeat(n as usize - 2)),
    }
}

fn formatter(axis: Axis, lo: f64, hi: f64) -> Box<dyn Fn(&f64) -> String> {
    match axis {
        Axis::Linear => Box::new(number_formatter(lo, hi)),
        Axis::Log10 => Box::new(log10_label),
        Axis::PercentileLog => Box::new(percentile_label),
    }
}

fn light_lines(axis: Axis) -> usize {
    match axis {
        Axis::Linear => 5,
        Axis::Log10 | Axis::PercentileLog => 0,
    }
}

/// Draws one chart with its legend (a column at the right, when there are several
/// series) into `area`.
fn draw_panel(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    panel: &Panel,
    reserve_legend: bool,
    path: &Path,
) -> Result<(), PlotError> {
    let err = draw_err(path);
    let all = || panel.series.iter().flat_map(|s| s.points.iter());
    // A panel without one finite point is drawn empty and says so, so that one hostile
    // column does not cost the run its other plots.
    let x_range = match panel.x_range {
        Some((lo, hi)) => axis_range([lo, hi], 0.0),
        None => axis_range(all().map(|p| p.0), 0.0),
    };
    let y_range = axis_range(
        all().map(|p| p.1).chain(panel.y_include.iter().copied()),
        0.05,
    );
    let has_data = all().next().is_some();
    let caption = if has_data {
        panel.caption.clone()
    } else {
        format!("{} (no finite values)", panel.caption)
    };
    let (x_lo, x_hi) = x_range.unwrap_or((0.0, 1.0));
    let (y_lo, y_hi) = y_range.unwrap_or((-1.0, 1.0));

    // Series with an empty label (e.g. the second limit line) share the entry before.
    let labelled: Vec<&Series> = panel
        .series
        .iter()
        .filter(|s| !s.label.is_empty())
        .collect();
    // A figure whose panels stack keeps the legend column in all of them, so that
    // their time axes line up.
    let legend = labelled.len() > 1 || (reserve_legend && !labelled.is_empty());
    let (chart_area, legend_area) = if legend {
        let (w, _) = area.dim_in_pixel();
        let (a, b) = area.split_horizontally(w.saturating_sub(LEGEND_WIDTH));
        (a, Some(b))
    } else {
        (area.clone(), None)
    };

    let mut chart = ChartBuilder::on(&chart_area)
        .caption(&caption, (FONT, 24))
        .margin(12)
        .x_label_area_size(52)
        .y_label_area_size(96)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(|e| err(e.to_string()))?;
    let x_fmt = formatter(panel.x_axis, x_lo, x_hi);
    let y_fmt = formatter(panel.y_axis, y_lo, y_hi);
    let x_labels = match panel.x_axis {
        Axis::PercentileLog => (x_hi - x_lo).round() as usize + 1,
        _ => 10,
    };
    chart
        .configure_mesh()
        .x_desc(panel.x_desc.as_str())
        .y_desc(panel.y_desc.as_str())
        .axis_desc_style((FONT, 18))
        .label_style((FONT, 15))
        .x_labels(x_labels)
        .y_labels(10)
        .x_label_formatter(&*x_fmt)
        .y_label_formatter(&*y_fmt)
        // Linear minor lines would mislead on a log axis.
        .x_max_light_lines(light_lines(panel.x_axis))
        .y_max_light_lines(light_lines(panel.y_axis))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()
        .map_err(|e| err(e.to_string()))?;

    for s in &panel.series {
        let style = ShapeStyle::from(&s.color).stroke_width(s.width);
        if s.dashed {
            chart
                .draw_series(DashedLineSeries::new(
                    s.points.iter().copied(),
                    10,
                    6,
                    style,
                ))
                .map_err(|e| err(e.to_string()))?;
        } else {
            chart
                .draw_series(LineSeries::new(s.points.iter().copied(), style))
                .map_err(|e| err(e.to_string()))?;
        }
    }

    // The run's events: a dashed line each, its words at the top, in the first row where they
    // do not run into the words before (events close in time stay readable).
    let marker_style = ShapeStyle::from(&RGBColor(200, 40, 40)).stroke_width(1);
    const MARKER_ROWS: usize = 6;
    let mut row_ends = [i32::MIN; MARKER_ROWS];
    for (x, words) in panel
        .markers
        .iter()
        .filter(|(x, _)| (x_lo..=x_hi).contains(x))
    {
        chart
            .draw_series(DashedLineSeries::new(
                [(*x, y_lo), (*x, y_hi)],
                6,
                4,
                marker_style,
            ))
            .map_err(|e| err(e.to_string()))?;
        let (px, _) = chart.backend_coord(&(*x, y_hi));
        let row = row_ends
            .iter()
            .position(|end| *end < px)
            .unwrap_or_else(|| (0..MARKER_ROWS).min_by_key(|r| row_ends[*r]).unwrap_or(0));
        // About 7 px a character at 13 px.
        row_ends[row] = px + 7 * words.len() as i32 + 4;
        let y = y_hi - (y_hi - y_lo) * (0.02 + 0.05 * row as f64);
        chart
            .draw_series(std::iter::once(Text::new(
                words.clone(),
                (*x, y),
                TextStyle::from((FONT, 13).into_font())
                    .color(&RGBColor(160, 30, 30))
                    .pos(Pos::new(HPos::Left, VPos::Top)),
            )))
            .map_err(|e| err(e.to_string()))?;
    }

    if let Some(legend_area) = legend_area {
        // Lined up with the plotting area's top edge.
        let top = 12 + 34;
        let row = 24;
        for (i, s) in labelled.iter().enumerate() {
            let y = top + row * i as i32 + 8;
            let style = ShapeStyle::from(&s.color).stroke_width(s.width.max(2));
            if s.dashed {
                for x0 in [6, 22] {
                    legend_area
                        .draw(&PathElement::new(vec![(x0, y), (x0 + 10, y)], style))
                        .map_err(|e| err(e.to_string()))?;
                }
            } else {
                legend_area
                    .draw(&PathElement::new(vec![(6, y), (32, y)], style))
                    .map_err(|e| err(e.to_string()))?;
            }
            legend_area
                .draw(&Text::new(
                    s.label.clone(),
                    (40, y),
                    TextStyle::from((FONT, 16).into_font()).pos(Pos::new(HPos::Left, VPos::Center)),
                ))
                .map_err(|e| err(e.to_string()))?;
        }
    }
    Ok(())
}

/// Draws `panels` stacked vertically into one SVG at `path`, under `title` when the
/// figure has more than one panel.
fn write_svg(path: &Path, title: Option<&str>, panels: &[Panel]) -> Result<PathBuf, PlotError> {
    let err = draw_err(path);
    let height = if panels.len() > 1 {
        (HEIGHT * 2 / 3) * panels.len() as u32 + 40
    } else {
        HEIGHT
    };
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let body = match title {
            Some(t) => root.titled(t, (FONT, 26)).map_err(|e| err(e.to_string()))?,
            None => root.clone(),
        };
        let areas = body.split_evenly((panels.len().max(1), 1));
        let reserve_legend = panels
            .iter()
            .any(|p| p.series.iter().filter(|s| !s.label.is_empty()).count() > 1);
        for (area, panel) in areas.iter().zip(panels) {
            draw_panel(area, panel, reserve_legend, path)?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    std::fs::write(path, svg).map_err(|source| PlotError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(path.to_path_buf())
}

fn col<'a>(trace: &'a Trace, name: &str) -> Result<&'a [f64], PlotError> {
    trace
        .column(name)
        .ok_or_else(|| PlotError::MissingColumn(name.to_string()))
}

/// Joints present in the trace (1, 2, ... while `e{j}_rad` exists).
pub fn joints(trace: &Trace) -> Vec<usize> {
    (1..)
        .take_while(|j| trace.column(&JointColumn::E.name(*j)).is_some())
        .collect()
}

fn joints_or_err(trace: &Trace) -> Result<Vec<usize>, PlotError> {
    let js = joints(trace);
    if js.is_empty() {
        return Err(PlotError::MissingColumn(JointColumn::E.name(1)));
    }
    Ok(js)
}

const TIME_DESC: &str = "time t (s)";

/// The markers of `events` within the trace's time, and the caption's note of those after
/// its end (a fault timed past `duration_s` was never applied, so it is not drawn as if).
fn event_markers(t: &[f64], events: &[RunEvent]) -> (Vec<(f64, String)>, String) {
    let end = t
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    let (within, after): (Vec<&RunEvent>, Vec<&RunEvent>) =
        events.iter().partition(|e| e.at_s() <= end);
    let markers = within.iter().map(|e| (e.at_s(), e.label())).collect();
    let note = match after.len() {
        0 => String::new(),
        1 => format!(
            " ({} at {} s is after the run's end)",
            after[0].label(),
            after[0].at_s()
        ),
        n => format!(" ({n} events after the run's end, not drawn)"),
    };
    (markers, note)
}

// ---------------------------------------------------------------------------------
// The figures

/// Tracking error e = q_d - q of every joint against time (the paper's Figs. 4 and 9), with
/// a marker at each of the run's `events`: `out_dir/tracking_error.svg`.
pub fn tracking_error(
    trace: &Trace,
    out_dir: &Path,
    events: &[RunEvent],
) -> Result<PathBuf, PlotError> {
    let t = col(trace, TIME_COLUMN)?;
    let (markers, note) = event_markers(t, events);
    let mut series = Vec::new();
    for (i, j) in joints_or_err(trace)?.into_iter().enumerate() {
        let e = col(trace, &JointColumn::E.name(j))?;
        series.push(Series::line(
            format!("e{j} (joint {j})"),
            t,
            e,
            PALETTE[i % 9],
        ));
    }
    let panel = Panel {
        caption: format!("Tracking error e = q_d - q{note}"),
        x_desc: TIME_DESC.into(),
        y_desc: "tracking error e (rad)".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers,
        y_include: vec![],
        series,
    };
    write_svg(&out_dir.join(TRACKING_ERROR_SVG), None, &[panel])
}

/// The lumped uncertainty F, its estimate F^ and the estimation error F - F^ of one
/// joint (Figs. 6, 7, 11): `out_dir/uncertainty_joint{j}.svg`, F and F^ above, F - F^
/// below (its own scale: it is orders of magnitude smaller).
pub fn uncertainty(trace: &Trace, joint: usize, out_dir: &Path) -> Result<PathBuf, PlotError> {
    let t = col(trace, TIME_COLUMN)?;
    let f = col(trace, &JointColumn::F.name(joint))?;
    let f_hat = col(trace, &JointColumn::FHat.name(joint))?;
    let diff: Vec<f64> = f.iter().zip(f_hat).map(|(a, b)| a - b).collect();
    let top = Panel {
        caption: format!("Uncertainty F and its estimate F^, joint {joint}"),
        x_desc: TIME_DESC.into(),
        y_desc: "voltage (V)".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers: vec![],
        y_include: vec![],
        series: vec![
            Series::line("F", t, f, PALETTE[0]),
            Series::line("F^ (estimate)", t, f_hat, PALETTE[1]),
        ],
    };
    let bottom = Panel {
        caption: format!("Estimation error F - F^, joint {joint}"),
        x_desc: TIME_DESC.into(),
        y_desc: "F - F^ (V)".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers: vec![],
        y_include: vec![],
        series: vec![Series::line("F - F^", t, &diff, PALETTE[2])],
    };
    write_svg(
        &out_dir.join(format!("uncertainty_joint{joint}.svg")),
        Some(&format!("Uncertainty estimation, joint {joint}")),
        &[top, bottom],
    )
}

/// The applied voltage v of every joint (Fig. 8): `out_dir/voltages.svg`, with the
/// +/- 40 V limit as dashed lines when any |v| exceeds 30 V, and a marker at each of the
/// run's `events`.
pub fn voltages(trace: &Trace, out_dir: &Path, events: &[RunEvent]) -> Result<PathBuf, PlotError> {
    let t = col(trace, TIME_COLUMN)?;
    let (markers, note) = event_markers(t, events);
    let mut series = Vec::new();
    let mut v_max = 0.0f64;
    for (i, j) in joints_or_err(trace)?.into_iter().enumerate() {
        let v = col(trace, &JointColumn::V.name(j))?;
        v_max = v
            .iter()
            .filter(|x| x.is_finite())
            .fold(v_max, |m, x| m.max(x.abs()));
        series.push(Series::line(
            format!("v{j} (joint {j})"),
            t,
            v,
            PALETTE[i % 9],
        ));
    }
    let mut y_include = vec![];
    let t_extent = data_range(t.iter().copied().filter(|x| x.is_finite()));
    if let Some((t0, t1)) = t_extent.filter(|_| v_max > U_LIMIT_DRAW_THRESHOLD_V) {
        for (k, lim) in [U_MAX_V, -U_MAX_V].into_iter().enumerate() {
            series.push(Series {
                label: if k == 0 {
                    format!("+/-{U_MAX_V:.0} V limit")
                } else {
                    String::new()
                },
                points: vec![(t0, lim), (t1, lim)],
                color: RGBColor(0, 0, 0),
                width: 2,
                dashed: true,
            });
        }
        y_include = vec![U_MAX_V, -U_MAX_V];
    }
    let panel = Panel {
        caption: format!("Motor voltages v{note}"),
        x_desc: TIME_DESC.into(),
        y_desc: "voltage v (V)".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers,
        y_include,
        series,
    };
    write_svg(&out_dir.join(VOLTAGES_SVG), None, &[panel])
}

/// The nine adaptive parameters p^ of one joint's NAFC (Fig. 5):
/// `out_dir/adaptive_parameters_joint{j}.svg`. Rule l = 3a + b + 1 (1-based) pairs the
/// a-th set of x1 = k1 e with the b-th set of x2 = k2 edot, each in the order N, Z, P.
/// Rules over x1's N, Z, P sets are drawn thick, medium and thin (see the legend).
pub fn adaptive_parameters(
    trace: &Trace,
    joint: usize,
    out_dir: &Path,
) -> Result<PathBuf, PlotError> {
    let t = col(trace, TIME_COLUMN)?;
    let mut series = Vec::new();
    for l in 1..=ADAPTIVE_PARAMETERS {
        let p = col(trace, &JointColumn::AdaptiveParameter(l).name(joint))?;
        let (a, b) = ((l - 1) / 3, (l - 1) % 3);
        let mut s = Series::line(
            format!("p{l}: e {}, de/dt {}", FUZZY_WORDS[a], FUZZY_WORDS[b]),
            t,
            p,
            PALETTE[l - 1],
        );
        // While |x1| = |k1 e| is small, mu_N(x1) and mu_P(x1) are nearly equal and so
        // are the parameters of rules (N, b) and (P, b): draw x1's sets N, Z, P thick
        // to thin, so a curve lying on another still shows.
        s.width = [5, 3, 1][a];
        series.push(s);
    }
    let panel = Panel {
        caption: format!(
            "NAFC adaptive parameters p^, joint {joint}: rule l for the sets of e and de/dt"
        ),
        x_desc: TIME_DESC.into(),
        y_desc: "parameter p^ (V)".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers: vec![],
        y_include: vec![],
        series,
    };
    write_svg(
        &out_dir.join(format!("adaptive_parameters_joint{joint}.svg")),
        None,
        &[panel],
    )
}

/// The tracking error of one joint from several runs on one chart (Fig. 10: NAFC against
/// RNC on joint 2 under a step disturbance), written to `out_path`.
pub fn compare_joint_error(
    runs: &[(&str, &Trace)],
    joint: usize,
    out_path: &Path,
) -> Result<PathBuf, PlotError> {
    let name = JointColumn::E.name(joint);
    let mut series = Vec::new();
    for (i, (label, trace)) in runs.iter().enumerate() {
        series.push(Series::line(
            *label,
            col(trace, TIME_COLUMN)?,
            col(trace, &name)?,
            PALETTE[i % PALETTE.len()],
        ));
    }
    let labels: Vec<&str> = runs.iter().map(|r| r.0).collect();
    // On a linear axis a controller whose error is a hundredth of another's lies flat on
    // zero (the paper's Fig. 10); log10 |e| below shows both. Exact zeros have no log.
    let mut log_series = Vec::new();
    for (i, (label, trace)) in runs.iter().enumerate() {
        let (t, e) = (col(trace, TIME_COLUMN)?, col(trace, &name)?);
        let (t, log_e): (Vec<f64>, Vec<f64>) = t
            .iter()
            .zip(e)
            .filter(|(_, e)| e.is_finite() && **e != 0.0)
            .map(|(t, e)| (*t, e.abs().log10()))
            .unzip();
        log_series.push(Series::line(*label, &t, &log_e, PALETTE[i % PALETTE.len()]));
    }
    let panel = Panel {
        caption: format!(
            "Tracking error e{joint}, joint {joint}: {}",
            labels.join(" vs ")
        ),
        x_desc: TIME_DESC.into(),
        y_desc: format!("tracking error e{joint} (rad)"),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers: vec![],
        y_include: vec![],
        series,
    };
    let log_panel = Panel {
        caption: format!("|e{joint}| on a log scale"),
        x_desc: TIME_DESC.into(),
        y_desc: format!("|e{joint}| (rad, log scale)"),
        x_axis: Axis::Linear,
        y_axis: Axis::Log10,
        x_range: None,
        markers: vec![],
        y_include: vec![],
        series: log_series,
    };
    write_svg(
        out_path,
        Some(&format!("Tracking error, joint {joint}")),
        &[panel, log_panel],
    )
}

/// Percentile curves of histogram files, drawn the way HdrHistogram's own plotter draws
/// them: x = percentile on a logarithmic 1/(1-p) axis (0%, 90%, 99%, 99.9%, ...), y =
/// latency in microseconds, one series per file. The y axis turns logarithmic when the
/// curves span more than two decades (then it says so). `deadline_us` (the period) is a
/// dashed line: a round trip above it missed its deadline. Empty files are skipped; if all
/// are empty, this is [`PlotError::NoData`].
pub fn latency_percentiles(
    histograms: &[(&str, &Path)],
    out_path: &Path,
    deadline_us: Option<f64>,
) -> Result<PathBuf, PlotError> {
    let mut curves = Vec::new();
    for (label, path) in histograms {
        // The p = 1 row (the maximum) has no finite 1/(1-p); the row before it already
        // holds the maximum value.
        let pts: Vec<(f64, f64)> = read_percentiles(path)?
            .into_iter()
            .filter(|&(_, p)| p < 1.0)
            .map(|(v, p)| ((1.0 / (1.0 - p)).log10(), v))
            .collect();
        if !pts.is_empty() {
            curves.push((label.to_string(), pts));
        }
    }
    if curves.is_empty() {
        return Err(PlotError::NoData(out_path.display().to_string()));
    }
    let x_max = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.0))
        .fold(0.0f64, f64::max);
    // At least to 99.999%, as HdrHistogram's plotter shows; further if the data goes.
    let x_hi = x_max.ceil().max(5.0);
    let (v_lo, v_hi) = data_range(
        curves
            .iter()
            .flat_map(|(_, c)| c.iter().map(|p| p.1))
            .filter(|v| *v > 0.0),
    )
    .unwrap_or((1.0, 1.0));
    let deadline_us = deadline_us.filter(|d| d.is_finite() && *d > 0.0);
    let (v_lo, v_hi) = match deadline_us {
        Some(d) => (v_lo.min(d), v_hi.max(d)),
        None => (v_lo, v_hi),
    };
    let log_y = v_hi / v_lo > 100.0;
    let mut series: Vec<Series> = curves
        .into_iter()
        .enumerate()
        .map(|(i, (label, pts))| Series {
            label,
            points: if log_y {
                pts.into_iter()
                    .filter(|p| p.1 > 0.0)
                    .map(|(x, v)| (x, v.log10()))
                    .collect()
            } else {
                pts
            },
            color: PALETTE[i % 9],
            width: 1,
            dashed: false,
        })
        .collect();
    if let Some(d) = deadline_us {
        let y = if log_y { d.log10() } else { d };
        series.push(Series {
            // Short enough for the legend's column; the deadline is the period.
            label: format!("deadline {} us", trim_zeros(format!("{d:.1}"))),
            points: vec![(0.0, y), (x_hi, y)],
            color: RGBColor(0, 0, 0),
            width: 2,
            dashed: true,
        });
    }
    let panel = Panel {
        caption: "Latency by percentile".into(),
        x_desc: "percentile".into(),
        y_desc: if log_y {
            "latency (us, log scale)".into()
        } else {
            "latency (us)".into()
        },
        x_axis: Axis::PercentileLog,
        y_axis: if log_y { Axis::Log10 } else { Axis::Linear },
        x_range: Some((0.0, x_hi)),
        markers: vec![],
        y_include: if log_y { vec![] } else { vec![0.0] },
        series,
    };
    write_svg(out_path, None, &[panel])
}

/// The histograms of a run directory that hold at least one value, with labels: round
/// trip, controller compute and wake-up lateness, in that order.
pub fn run_histograms(run_dir: &Path) -> Result<Vec<(String, PathBuf)>, PlotError> {
    let mut out = Vec::new();
    for (name, label) in shared_types::run_dir::HISTOGRAMS {
        let path = run_dir.join(name);
        if path.is_file() && !read_percentiles(&path)?.is_empty() {
            out.push((label.to_string(), path));
        }
    }
    Ok(out)
}

/// The most rows of a trace the run's plots draw (every row of a session of up to 10 s at
/// 10 kHz; evenly spaced ones of a longer one).
pub const PLOT_ROWS: usize = 100_001;

/// Every plot that applies to a run directory, written into it: from `trace.csv` (if
/// present) the tracking error, voltages, and for joint 2 the uncertainty and (when
/// any is non-zero, i.e. NAFC ran) the adaptive parameters; and the latency
/// percentiles of the non-empty histograms. With the run's `summary`, the tracking error
/// and voltages mark its events and the latencies its deadline. Returns the files written.
pub fn write_run_plots(
    run_dir: &Path,
    summary: Option<&shared_types::run_dir::Summary>,
) -> Result<Vec<PathBuf>, PlotError> {
    let events = summary.map(crate::events::run_events).unwrap_or_default();
    let mut out = Vec::new();
    if !shared_types::run_dir::trace_files(run_dir).is_empty() {
        let trace = Trace::read_run(run_dir, PLOT_ROWS)?;
        if !trace.is_empty() {
            out.push(tracking_error(&trace, run_dir, &events)?);
            out.push(voltages(&trace, run_dir, &events)?);
            let j = RUN_PLOT_JOINT;
            if trace.column(&JointColumn::F.name(j)).is_some() {
                out.push(uncertainty(&trace, j, run_dir)?);
            }
            let adapted = (1..=ADAPTIVE_PARAMETERS).any(|l| {
                trace
                    .column(&JointColumn::AdaptiveParameter(l).name(j))
                    .is_some_and(|c| c.iter().any(|&p| p != 0.0))
            });
            if adapted {
                out.push(adaptive_parameters(&trace, j, run_dir)?);
            }
        }
    }
    let files = run_histograms(run_dir)?;
    if !files.is_empty() {
        let refs: Vec<(&str, &Path)> = files
            .iter()
            .map(|(l, p)| (l.as_str(), p.as_path()))
            .collect();
        let period_us = summary.map(|s| 1e6 / s.rate_hz);
        out.push(latency_percentiles(
            &refs,
            &run_dir.join(LATENCY_SVG),
            period_us,
        )?);
    }
    Ok(out)
}

/// The soak's latency over time: `soak_latency.svg`.
pub const SOAK_LATENCY_SVG: &str = "soak_latency.svg";
/// The soak's memory over time: `soak_memory.svg`.
pub const SOAK_MEMORY_SVG: &str = "soak_memory.svg";

/// One window of a soak as [`soak_plots`] draws it: its start (min), the round trip's
/// median, p99.9 and maximum (ns) and the deadlines missed.
pub type SoakWindowPoint = (f64, u64, u64, u64, u64);
/// One memory point of a soak: wall time (min), the plant's and the controllers' resident
/// memory (KiB) and the trace's size (bytes).
pub type SoakMemoryPoint = (f64, u64, u64, u64);

/// A soak's plots in `out_dir`: per window of `window_s`, the round trip's maximum, p99.9 and
/// median (us, log scale, as the OSADL latency plots draw cyclictest's) above the deadlines
/// missed; and the plant's and the controllers' resident memory and the trace's size over
/// wall time.
pub fn soak_plots(
    windows: &[SoakWindowPoint],
    memory: &[SoakMemoryPoint],
    window_s: f64,
    out_dir: &Path,
) -> Result<Vec<PathBuf>, PlotError> {
    let minutes: Vec<f64> = windows.iter().map(|w| w.0).collect();
    let log_us = |ns: u64| (ns.max(1) as f64 / 1e3).log10();
    let series = |label: &str, y: Vec<f64>, color| Series {
        label: label.into(),
        points: minutes.iter().copied().zip(y).collect(),
        color,
        width: 2,
        dashed: false,
    };
    let latency = Panel {
        caption: format!("Round trip per {window_s:.0} s window"),
        x_desc: "session time (min)".into(),
        y_desc: "round trip (us)".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Log10,
        x_range: None,
        markers: vec![],
        y_include: vec![],
        series: vec![
            series(
                "max",
                windows.iter().map(|w| log_us(w.3)).collect(),
                PALETTE[0],
            ),
            series(
                "p99.9",
                windows.iter().map(|w| log_us(w.2)).collect(),
                PALETTE[1],
            ),
            series(
                "p50",
                windows.iter().map(|w| log_us(w.1)).collect(),
                PALETTE[2],
            ),
        ],
    };
    let misses = Panel {
        caption: "Deadlines missed per window".into(),
        x_desc: "session time (min)".into(),
        y_desc: "misses".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers: vec![],
        y_include: vec![0.0],
        series: vec![series(
            "misses",
            windows.iter().map(|w| w.4 as f64).collect(),
            PALETTE[3],
        )],
    };
    let wall: Vec<f64> = memory.iter().map(|m| m.0).collect();
    let mem = |label: &str, y: Vec<f64>, color| Series {
        label: label.into(),
        points: wall.iter().copied().zip(y).collect(),
        color,
        width: 2,
        dashed: false,
    };
    let rss = Panel {
        caption: "Resident memory".into(),
        x_desc: "wall time (min)".into(),
        y_desc: "RSS (MB)".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers: vec![],
        y_include: vec![0.0],
        series: vec![
            mem(
                "plant",
                memory.iter().map(|m| m.1 as f64 / 1024.0).collect(),
                PALETTE[0],
            ),
            mem(
                "controllers (all)",
                memory.iter().map(|m| m.2 as f64 / 1024.0).collect(),
                PALETTE[1],
            ),
        ],
    };
    let trace = Panel {
        caption: "Trace written".into(),
        x_desc: "wall time (min)".into(),
        y_desc: "trace (MB)".into(),
        x_axis: Axis::Linear,
        y_axis: Axis::Linear,
        x_range: None,
        markers: vec![],
        y_include: vec![0.0],
        series: vec![mem(
            "trace.csv",
            memory.iter().map(|m| m.3 as f64 / 1e6).collect(),
            PALETTE[2],
        )],
    };
    if windows.is_empty() || memory.is_empty() {
        return Err(PlotError::NoData("soak".into()));
    }
    Ok(vec![
        write_svg(&out_dir.join(SOAK_LATENCY_SVG), None, &[latency, misses])?,
        write_svg(&out_dir.join(SOAK_MEMORY_SVG), None, &[rss, trace])?,
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_labels() {
        let l: Vec<String> = (0..6).map(|d| percentile_label(&(d as f64))).collect();
        assert_eq!(l, ["0%", "90%", "99%", "99.9%", "99.99%", "99.999%"]);
        assert_eq!(percentile_label(&0.5), "");
    }

    /// Finite, ordered, and wide enough for plotters' tick search at its magnitude.
    fn assert_drawable(r: (f64, f64)) {
        let (lo, hi) = r;
        assert!(lo.is_finite() && hi.is_finite() && lo < hi, "{r:?}");
        assert!((hi - lo).is_finite(), "span of {r:?}");
        assert!(
            hi - lo >= MIN_RELATIVE_SPAN * lo.abs().max(hi.abs()),
            "{r:?} too narrow"
        );
    }

    #[test]
    fn axis_range_is_finite_on_hostile_values() {
        let big = 1.7e308;
        for values in [
            vec![-big, big],
            vec![big, big],
            vec![f64::MAX, f64::MIN, 0.0],
            vec![f64::NAN, 1.0, f64::INFINITY, f64::NEG_INFINITY, 2.0],
            vec![1e10, 1e10 + 2e-6],
            vec![1.0, 1.0 + f64::EPSILON],
            vec![5e-324, 5e-324],
            vec![-3.0, -3.0],
        ] {
            let r = axis_range(values.iter().copied(), 0.05)
                .unwrap_or_else(|| panic!("{values:?}: no range"));
            assert_drawable(r);
            assert!(
                r.0.abs() <= f64::MAX / 2.0 && r.1.abs() <= f64::MAX / 2.0,
                "{r:?}"
            );
        }
        assert_eq!(axis_range([], 0.05), None);
        assert_eq!(
            axis_range([f64::NAN, f64::INFINITY, f64::NEG_INFINITY], 0.05),
            None
        );
    }

    #[test]
    fn axis_range_pads_and_widens_as_documented() {
        assert_eq!(axis_range([0.0, 10.0], 0.05), Some((-0.5, 10.5)));
        assert_eq!(axis_range([0.0, 10.0, f64::NAN], 0.0), Some((0.0, 10.0)));
        assert_eq!(axis_range([0.0, 0.0], 0.05), Some((-1.1, 1.1)));
        let (lo, hi) = axis_range([2.0], 0.0).unwrap();
        assert!(
            (lo - 1.8).abs() < 1e-12 && (hi - 2.2).abs() < 1e-12,
            "{lo} {hi}"
        );
        let (lo, hi) = axis_range([-1.7e308, 1.7e308], 0.0).unwrap();
        assert_eq!((lo, hi), (-AXIS_LIMIT, AXIS_LIMIT));
        let (lo, hi) = axis_range([1e10, 1e10 + 2e-6], 0.0).unwrap();
        assert!(
            lo < 1e10 && hi > 1e10 + 2e-6 && hi - lo >= 9.99,
            "{lo} {hi}"
        );
    }

    #[test]
    fn number_labels() {
        let f = number_formatter(-1.2e-4, 1.1e-4);
        assert_eq!(f(&0.0), "0");
        assert_eq!(f(&5e-5), "0.5e-4");
        assert_eq!(f(&-1e-4), "-1e-4");
        assert_eq!(f(&2.5e-5), "0.25e-4");
        let f = number_formatter(-2.0, 12.0);
        assert_eq!(f(&4.0), "4");
        assert_eq!(f(&2.5), "2.5");
        let f = number_formatter(0.0, 0.35);
        assert_eq!(f(&0.05), "0.05");
        assert_eq!(f(&0.1), "0.1");
        assert_eq!(log10_label(&0.0), "1");
        assert_eq!(log10_label(&-1.0), "0.1");
        assert_eq!(log10_label(&4.0), "10000");
        assert_eq!(log10_label(&0.5), "3.16");
    }
}

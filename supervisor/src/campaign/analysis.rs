//! What a campaign's rows say: per group, the median, p95 and worst of each metric and the
//! share that tracks (`campaign.md`); the distribution, sensitivity and stability-map plots;
//! and the worst runs as session files that `supervisor run` reproduces.

use super::record::{RunRecord, Verdict};
use super::spec::{Campaign, Distribution};
use super::{CampaignError, Results, CAMPAIGN_JSON};
use crate::plots::{axis_range, PALETTE};
use crate::table::{Column, Table};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use shared_types::JOINTS;
use std::fmt::Write as _;
use std::path::Path;

/// The table of a campaign.
pub const CAMPAIGN_MD: &str = "campaign.md";
/// The distribution of max |e| per group.
pub const DISTRIBUTION_SVG: &str = "max_error_distribution.svg";
/// max |e| against each drawn parameter.
pub const SENSITIVITY_SVG: &str = "sensitivity.svg";
/// Worst runs kept per group as session files.
pub const WORST_PER_GROUP: usize = 3;

/// The statistics of one metric over a group's runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricStats {
    /// What it is, with its unit.
    pub metric: String,
    /// Median.
    pub median: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest.
    pub worst: f64,
}

/// One group's runs: a grid cell, or all runs of one controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellStats {
    /// The group's name.
    pub group: String,
    /// Runs in it.
    pub runs: u64,
    /// Runs per verdict.
    pub tracks: u64,
    /// See [`Verdict::OffTrack`].
    pub off_track: u64,
    /// See [`Verdict::LimitCycle`].
    pub limit_cycle: u64,
    /// See [`Verdict::Diverged`].
    pub diverged: u64,
    /// The metrics, over the runs that did not diverge.
    pub metrics: Vec<MetricStats>,
}

/// The nearest-rank percentile p (0-100) of sorted `v`.
fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let rank = ((p / 100.0) * v.len() as f64).ceil() as usize;
    v[rank.clamp(1, v.len()) - 1]
}

/// The worst joint's value of a joint metric.
fn worst_joint(r: &RunRecord, f: impl Fn(&super::record::JointMetrics) -> f64) -> f64 {
    r.joints.iter().map(f).fold(0.0, f64::max)
}

type Metric = (&'static str, fn(&RunRecord) -> f64);

const METRICS: [Metric; 8] = [
    ("max |e|, worst joint (rad)", |r| {
        worst_joint(r, |j| j.max_abs_error_rad)
    }),
    ("max |e| joint 1 (rad)", |r| r.joints[0].max_abs_error_rad),
    ("max |e| joint 2 (rad)", |r| r.joints[1].max_abs_error_rad),
    ("max |e| joint 3 (rad)", |r| r.joints[2].max_abs_error_rad),
    ("mean |e|, worst joint (rad)", |r| {
        worst_joint(r, |j| j.mean_abs_error_rad)
    }),
    ("max |F - F^|, worst joint (V)", |r| {
        worst_joint(r, |j| j.max_abs_estimation_error_v)
    }),
    ("saturated share, worst joint", |r| {
        worst_joint(r, |j| j.saturated_share)
    }),
    ("max |v|, worst joint (V)", |r| {
        worst_joint(r, |j| j.max_abs_voltage_v)
    }),
];

fn stats(group: String, rows: &[&RunRecord]) -> CellStats {
    let count = |v: Verdict| rows.iter().filter(|r| r.verdict == v).count() as u64;
    let live: Vec<&&RunRecord> = rows
        .iter()
        .filter(|r| r.verdict != Verdict::Diverged)
        .collect();
    let metrics = METRICS
        .iter()
        .map(|(name, f)| {
            let mut v: Vec<f64> = live.iter().map(|r| f(r)).collect();
            v.sort_by(f64::total_cmp);
            MetricStats {
                metric: name.to_string(),
                median: crate::stats::median(&v),
                p95: percentile(&v, 95.0),
                worst: v.last().copied().unwrap_or(f64::NAN),
            }
        })
        .collect();
    CellStats {
        group,
        runs: rows.len() as u64,
        tracks: count(Verdict::Tracks),
        off_track: count(Verdict::OffTrack),
        limit_cycle: count(Verdict::LimitCycle),
        diverged: count(Verdict::Diverged),
        metrics,
    }
}

/// The group a run's figures are shown under: its controller when the grid crosses
/// controllers, else its cell.
fn group_of(c: &Campaign, r: &RunRecord) -> String {
    match controller_axis(c) {
        Some(a) => c.grid[a].labels[r.plan.grid[a]].clone(),
        None => c.cell_label(&r.plan.grid),
    }
}

fn controller_axis(c: &Campaign) -> Option<usize> {
    c.grid
        .iter()
        .position(|g| g.key.to_string() == "controller.kind")
}

/// Groups in first-seen order of the runs.
fn groups(rows: &[RunRecord], by: impl Fn(&RunRecord) -> String) -> Vec<(String, Vec<&RunRecord>)> {
    let mut out: Vec<(String, Vec<&RunRecord>)> = Vec::new();
    for r in rows {
        let g = by(r);
        match out.iter_mut().find(|(name, _)| *name == g) {
            Some((_, v)) => v.push(r),
            None => out.push((g, vec![r])),
        }
    }
    out
}

/// Statistics per controller (or cell), then per cell when the grid has more than that axis.
pub fn cell_stats(c: &Campaign, rows: &[RunRecord]) -> Vec<CellStats> {
    let mut out: Vec<CellStats> = groups(rows, |r| group_of(c, r))
        .into_iter()
        .map(|(g, rs)| stats(g, &rs))
        .collect();
    if controller_axis(c).is_some() && c.grid.len() > 1 {
        out.extend(
            groups(rows, |r| c.cell_label(&r.plan.grid))
                .into_iter()
                .map(|(g, rs)| stats(format!("cell {g}"), &rs)),
        );
    }
    out
}

/// Writes `campaign.md`, the plots and the worst runs into `dir`; returns their names.
pub fn write(
    c: &Campaign,
    rows: &[RunRecord],
    results: &Results,
    dir: &Path,
) -> Result<Vec<String>, CampaignError> {
    let mut files = Vec::new();
    let mut plot_notes = Vec::new();
    let mut plot = |name: String, drawn: Result<(), String>| match drawn {
        Ok(()) => files.push(name),
        Err(e) => plot_notes.push(format!("{name}: not drawn: {e}")),
    };
    plot(
        DISTRIBUTION_SVG.into(),
        distribution(c, rows, &dir.join(DISTRIBUTION_SVG)),
    );
    if !c.dims.is_empty() {
        plot(
            SENSITIVITY_SVG.into(),
            sensitivity(c, rows, &dir.join(SENSITIVITY_SVG)),
        );
    }
    for (name, map) in stability_maps(c, rows) {
        let path = dir.join(&name);
        plot(name, map.draw(&path));
    }
    let worst = write_worst(c, rows, dir)?;
    files.extend(worst.iter().map(|w| w.file.clone()));
    let md = markdown(c, rows, results, &worst, &files, &plot_notes);
    let path = dir.join(CAMPAIGN_MD);
    std::fs::write(&path, md).map_err(|source| CampaignError::Io {
        path: path.clone(),
        source,
    })?;
    files.push(CAMPAIGN_MD.into());
    files.push(CAMPAIGN_JSON.into());
    Ok(files)
}

/// A worst run written as a session file.
struct Worst {
    file: String,
    group: String,
    run: u64,
    max_abs_error_rad: f64,
    verdict: Verdict,
}

fn file_safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn write_worst(c: &Campaign, rows: &[RunRecord], dir: &Path) -> Result<Vec<Worst>, CampaignError> {
    let mut out = Vec::new();
    for (group, mut rs) in groups(rows, |r| group_of(c, r)) {
        rs.sort_by(|a, b| {
            b.max_abs_error_rad()
                .total_cmp(&a.max_abs_error_rad())
                .then(a.plan.run.cmp(&b.plan.run))
        });
        for (rank, r) in rs.iter().take(WORST_PER_GROUP).enumerate() {
            let cfg = c.session(&r.plan)?;
            let file = format!("worst-{}-{}.toml", file_safe(&group), rank + 1);
            let what: String = c
                .settings(&r.plan)
                .iter()
                .map(|line| format!("#   {line}\n"))
                .collect();
            let figures = r
                .joints
                .iter()
                .enumerate()
                .map(|(j, m)| format!("joint {}: {}", j + 1, m.max_abs_error_rad))
                .collect::<Vec<_>>()
                .join(", ");
            let text = format!(
                "# Worst run {} of {} for {group} (campaign {}, run {}): {}.\n# max |e| (rad): {figures}.\n# `supervisor run {file}` reproduces these figures (lockstep is deterministic).\n# The run set:\n{what}\n{}",
                rank + 1,
                WORST_PER_GROUP,
                c.origin,
                r.plan.run,
                r.verdict.name(),
                cfg.to_toml_string()
            );
            let path = dir.join(&file);
            std::fs::write(&path, text).map_err(|source| CampaignError::Io { path, source })?;
            out.push(Worst {
                file,
                group: group.clone(),
                run: r.plan.run,
                max_abs_error_rad: r.max_abs_error_rad(),
                verdict: r.verdict,
            });
        }
    }
    Ok(out)
}

fn law_text(law: &Distribution) -> String {
    match law {
        Distribution::Uniform { lo, hi } => format!("uniform on [{lo:.6}, {hi:.6}]"),
        Distribution::Normal { mean, sd } => format!("normal, mean {mean:.6}, sd {sd:.6}"),
        Distribution::LogUniform { lo, hi } => format!("log-uniform on [{lo}, {hi}]"),
        Distribution::List(v) => format!("one of {v:?}"),
    }
}

fn share(n: u64, of: u64) -> String {
    format!("{:.1} %", 100.0 * n as f64 / of.max(1) as f64)
}

fn markdown(
    c: &Campaign,
    rows: &[RunRecord],
    results: &Results,
    worst: &[Worst],
    files: &[String],
    notes: &[String],
) -> String {
    let mut o = String::new();
    let s = &c.settings;
    let _ = writeln!(o, "# Campaign {}\n", c.origin);
    let _ = writeln!(
        o,
        "{} of {} runs ({} grid cells x {} samples, {} sampling, seed {}), lockstep, {} s each at {} Hz (base), controller nominal model `estimate_ratio` = {} of the nameplate.\n",
        results.runs_done,
        c.runs,
        c.cells(),
        c.samples(),
        s.sampling.name(),
        s.seed,
        c.base.duration_s,
        c.base.rate_hz,
        c.base.controller.estimate_ratio,
    );
    for late in c.faults_after_end() {
        let _ = writeln!(o, "**Not applied:** {late}.\n");
    }
    if results.manifest.shard.count > 1 {
        let _ = writeln!(
            o,
            "This is shard {}/{} only: `supervisor campaign merge` of every shard gives the whole campaign.\n",
            results.manifest.shard.index, results.manifest.shard.count
        );
    }
    let _ = writeln!(o, "A run **tracks** when it neither diverges nor limit-cycles (some joint at +/-u_max on more than {} % of its commands) and every joint's max |e| stays within {} rad.\n", 100.0 * shared_types::run_dir::LIMIT_CYCLE_SHARE, s.tracks_max_error_rad);
    if !c.dims.is_empty() {
        let mut t = Table::new(["key", "distribution"].map(Column::markdown).into());
        for d in &c.dims {
            t.row([format!("`{}`", d.key), law_text(&d.law)]);
        }
        let _ = write!(o, "## Drawn\n\n{}", t.markdown());
        o.push('\n');
    }
    if !c.grid.is_empty() {
        let mut t = Table::new(["key", "values"].map(Column::markdown).into());
        for g in &c.grid {
            t.row([format!("`{}`", g.key), g.labels.join(", ")]);
        }
        let _ = write!(o, "## Crossed\n\n{}", t.markdown());
        o.push('\n');
    }
    let mut t = Table::new(
        std::iter::once(Column::markdown("group"))
            .chain(
                ["runs", "tracks", "off track", "limit cycle", "diverged"]
                    .map(|h| Column::markdown(h).right()),
            )
            .collect(),
    );
    for cs in &results.cells {
        t.row([
            cs.group.clone(),
            cs.runs.to_string(),
            share(cs.tracks, cs.runs),
            share(cs.off_track, cs.runs),
            share(cs.limit_cycle, cs.runs),
            share(cs.diverged, cs.runs),
        ]);
    }
    let _ = write!(o, "## Verdicts\n\n{}", t.markdown());
    let _ = writeln!(
        o,
        "\n## Figures (median / p95 / worst, over the runs that did not diverge)\n"
    );
    let mut t = Table::new(
        std::iter::once(Column::markdown("metric"))
            .chain(
                results
                    .cells
                    .iter()
                    .map(|cs| Column::markdown(cs.group.as_str())),
            )
            .collect(),
    );
    for (m, (name, _)) in METRICS.iter().enumerate() {
        let stats = results.cells.iter().map(|cs| {
            let st = &cs.metrics[m];
            format!("{:.3e} / {:.3e} / {:.3e}", st.median, st.p95, st.worst)
        });
        t.row(std::iter::once(name.replace('|', "\\|")).chain(stats));
    }
    let _ = write!(o, "{}", t.markdown());
    let mut t = Table::new(vec![
        Column::markdown("group"),
        Column::markdown("file"),
        Column::markdown("run").right(),
        Column::markdown("verdict"),
        Column::markdown("max \\|e\\| (rad)").right(),
    ]);
    for w in worst {
        t.row([
            w.group.to_string(),
            format!("`{}`", w.file),
            w.run.to_string(),
            w.verdict.name().to_string(),
            format!("{:.4e}", w.max_abs_error_rad),
        ]);
    }
    let _ = write!(o, "\n## Worst runs\n\nEach is a session file; `supervisor run FILE` reproduces its figures (its header lists what the run drew).\n\n{}", t.markdown());
    let _ = writeln!(o, "\n## How it ran\n");
    match &results.speed {
        Some(sp) => {
            let _ = writeln!(
                o,
                "- Workers: {} ({}). One run alone (before and after the pool) took {} s; the pool did {} runs in {:.2} s: **{:.2} runs/s against {:.2} for perfect scaling ({:.0} %)**.",
                sp.jobs,
                sp.jobs_reason,
                sp.single_run_s.iter().map(|t| format!("{t:.3}")).collect::<Vec<_>>().join(" and "),
                sp.pool_runs,
                sp.pool_wall_s,
                sp.runs_per_s,
                sp.ideal_runs_per_s,
                100.0 * sp.efficiency
            );
        }
        None => {
            let _ = writeln!(o, "- No speed figure: this invocation ran too few runs in its pool (a resume of a finished campaign, or a merge).");
        }
    }
    let _ = writeln!(
        o,
        "- Through the real plant and controller processes, bit-identical to the in-process loop: {} run(s){}.",
        results.processes_checked.len(),
        if results.processes_checked.is_empty() {
            String::new()
        } else {
            format!(" ({})", results.processes_checked.iter().map(|r| r.to_string()).collect::<Vec<_>>().join(", "))
        }
    );
    let diverged: Vec<u64> = rows
        .iter()
        .filter(|r| r.verdict == Verdict::Diverged)
        .map(|r| r.plan.run)
        .collect();
    if !diverged.is_empty() {
        let _ = writeln!(o, "- Diverged runs: {diverged:?}.");
    }
    let _ = writeln!(o, "\n## Files\n");
    for f in files {
        let _ = writeln!(o, "- `{f}`");
    }
    for n in notes {
        let _ = writeln!(o, "- {n}");
    }
    o
}

// ---------------------------------------------------------------------------------------
// Plots

const FONT: &str = "sans-serif";

fn draw<T, E: std::fmt::Display>(r: Result<T, E>) -> Result<(), String> {
    r.map(|_| ()).map_err(|e| e.to_string())
}

fn save(svg: String, path: &Path) -> Result<(), String> {
    std::fs::write(path, svg).map_err(|e| format!("{}: {e}", path.display()))
}

/// log10 of a positive finite value.
fn log10(x: f64) -> Option<f64> {
    (x.is_finite() && x > 0.0).then(|| x.log10())
}

/// The label of a log10 axis value: the quantity itself.
fn pow10_label(v: &f64) -> String {
    format!("{:.1e}", 10f64.powf(*v))
}

/// The empirical distribution of the worst joint's max |e|, one curve per group.
fn distribution(c: &Campaign, rows: &[RunRecord], path: &Path) -> Result<(), String> {
    let gs = groups(rows, |r| group_of(c, r));
    let curves: Vec<(String, Vec<(f64, f64)>)> = gs
        .iter()
        .map(|(g, rs)| {
            let mut xs: Vec<f64> = rs
                .iter()
                .filter_map(|r| log10(r.max_abs_error_rad()))
                .collect();
            xs.sort_by(f64::total_cmp);
            let n = rs.len() as f64;
            let pts = xs
                .iter()
                .enumerate()
                .map(|(i, &x)| (x, (i + 1) as f64 / n))
                .collect();
            let diverged = rs.iter().filter(|r| r.verdict == Verdict::Diverged).count();
            let label = if diverged > 0 {
                format!("{g} ({diverged} diverged)")
            } else {
                g.clone()
            };
            (label, pts)
        })
        .collect();
    let (lo, hi) = axis_range(curves.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)), 0.05)
        .ok_or("no finite max |e|")?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 600)).into_drawing_area();
        draw(root.fill(&WHITE))?;
        let mut chart = draw_chart(
            &root,
            "Distribution of max |e| (worst joint) per run",
            lo,
            hi,
            0.0,
            1.02,
        )?;
        draw(
            chart
                .configure_mesh()
                .x_desc("max |e| (rad, log scale)")
                .y_desc("share of runs at or below")
                .x_label_formatter(&pow10_label)
                .axis_desc_style((FONT, 18))
                .label_style((FONT, 14))
                .draw(),
        )?;
        let tol = log10(c.settings.tracks_max_error_rad);
        if let Some(t) = tol.filter(|t| (lo..hi).contains(t)) {
            draw(
                chart
                    .draw_series(DashedLineSeries::new(
                        [(t, 0.0), (t, 1.0)],
                        6,
                        4,
                        BLACK.stroke_width(1),
                    ))
                    .map(|s| {
                        s.label(format!(
                            "tracks below {} rad",
                            c.settings.tracks_max_error_rad
                        ))
                        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
                    }),
            )?;
        }
        for (i, (label, pts)) in curves.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let mut step = Vec::new();
            let mut prev = 0.0;
            for &(x, y) in pts {
                step.push((x, prev));
                step.push((x, y));
                prev = y;
            }
            draw(
                chart
                    .draw_series(LineSeries::new(step, color.stroke_width(2)))
                    .map(|s| {
                        s.label(label.clone()).legend(move |(x, y)| {
                            PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2))
                        });
                    }),
            )?;
        }
        draw(
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font((FONT, 14))
                .draw(),
        )?;
        draw(root.present())?;
    }
    save(svg, path)
}

fn draw_chart<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, plotters::coord::Shift>,
    caption: &str,
    x_lo: f64,
    x_hi: f64,
    y_lo: f64,
    y_hi: f64,
) -> Result<
    ChartContext<
        'a,
        SVGBackend<'b>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    String,
> {
    ChartBuilder::on(area)
        .caption(caption, (FONT, 20))
        .margin(10)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(|e| e.to_string())
}

/// max |e| against each drawn parameter, one panel per parameter, a colour per group.
fn sensitivity(c: &Campaign, rows: &[RunRecord], path: &Path) -> Result<(), String> {
    let gs = groups(rows, |r| group_of(c, r));
    let cols = 4usize;
    let panels = c.dims.len();
    let panel_rows = panels.div_ceil(cols);
    let (w, h) = (1600u32, 60 + 300 * panel_rows as u32);
    let (ylo, yhi) = axis_range(
        rows.iter().filter_map(|r| log10(r.max_abs_error_rad())),
        0.05,
    )
    .ok_or("no finite max |e|")?;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        draw(root.fill(&WHITE))?;
        let root = root.titled("max |e| (worst joint, log scale) against each drawn parameter; open circles: limit cycles", (FONT, 22)).map_err(|e| e.to_string())?;
        let (legend, body) = root.split_vertically(28);
        let mut x = 10;
        for (i, (g, _)) in gs.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            draw(legend.draw(&Circle::new((x + 6, 14), 5, color.filled())))?;
            draw(legend.draw(&Text::new(g.clone(), (x + 16, 6), (FONT, 15))))?;
            x += 30 + 9 * g.len() as i32;
        }
        let areas = body.split_evenly((panel_rows, cols));
        for (d, area) in c.dims.iter().enumerate().zip(areas.iter()) {
            let (d, dim) = d;
            let (xlo, xhi) = axis_range(rows.iter().map(|r| r.plan.params[d]), 0.05)
                .ok_or("no finite parameter")?;
            let mut chart = ChartBuilder::on(area)
                .caption(dim.key.to_string(), (FONT, 14))
                .margin(6)
                .x_label_area_size(28)
                .y_label_area_size(48)
                .build_cartesian_2d(xlo..xhi, ylo..yhi)
                .map_err(|e| e.to_string())?;
            draw(
                chart
                    .configure_mesh()
                    .x_labels(4)
                    .y_labels(5)
                    .y_label_formatter(&pow10_label)
                    .label_style((FONT, 11))
                    .draw(),
            )?;
            for (i, (_, rs)) in gs.iter().enumerate() {
                let color = PALETTE[i % PALETTE.len()];
                draw(chart.draw_series(rs.iter().filter_map(|r| {
                    let y = log10(r.max_abs_error_rad())?;
                    let style = if r.verdict == Verdict::LimitCycle {
                        color.stroke_width(1)
                    } else {
                        color.mix(0.7).filled()
                    };
                    Some(Circle::new((r.plan.params[d], y), 2, style))
                })))?;
            }
        }
        draw(root.present())?;
    }
    save(svg, path)
}

/// A stability map: two numeric grid axes, each cell coloured by its worst max |e|.
struct StabilityMap {
    caption: String,
    x_key: String,
    y_key: String,
    x_labels: Vec<String>,
    y_labels: Vec<String>,
    /// `cells[y][x]`: worst max |e| and the worst verdict of the cell's runs.
    cells: Vec<Vec<Option<(f64, Verdict)>>>,
}

fn severity(v: Verdict) -> u8 {
    match v {
        Verdict::Tracks => 0,
        Verdict::OffTrack => 1,
        Verdict::LimitCycle => 2,
        Verdict::Diverged => 3,
    }
}

/// The maps of a campaign whose grid has two numeric axes (the first two), one per value of
/// the other axes.
fn stability_maps(c: &Campaign, rows: &[RunRecord]) -> Vec<(String, StabilityMap)> {
    let numeric: Vec<usize> = (0..c.grid.len())
        .filter(|&g| c.grid[g].numbers().is_some())
        .collect();
    let [xa, ya] = match numeric.as_slice() {
        [a, b, ..] => [*a, *b],
        _ => return Vec::new(),
    };
    let others: Vec<usize> = (0..c.grid.len()).filter(|g| *g != xa && *g != ya).collect();
    let mut maps: Vec<(String, StabilityMap)> = Vec::new();
    for r in rows {
        let label = others
            .iter()
            .map(|&g| c.grid[g].labels[r.plan.grid[g]].as_str())
            .collect::<Vec<_>>()
            .join(" ");
        let name = if label.is_empty() {
            "stability_map.svg".to_string()
        } else {
            format!("stability_map-{}.svg", file_safe(&label))
        };
        let map = match maps.iter_mut().find(|(n, _)| *n == name) {
            Some((_, m)) => m,
            None => {
                maps.push((
                    name.clone(),
                    StabilityMap {
                        caption: format!(
                            "Stability map: worst max |e| per cell{}",
                            if label.is_empty() {
                                String::new()
                            } else {
                                format!(", {label}")
                            }
                        ),
                        x_key: c.grid[xa].key.to_string(),
                        y_key: c.grid[ya].key.to_string(),
                        x_labels: c.grid[xa].labels.clone(),
                        y_labels: c.grid[ya].labels.clone(),
                        cells: vec![vec![None; c.grid[xa].values.len()]; c.grid[ya].values.len()],
                    },
                ));
                &mut maps.last_mut().expect("just pushed").1
            }
        };
        let slot = &mut map.cells[r.plan.grid[ya]][r.plan.grid[xa]];
        let e = r.max_abs_error_rad();
        *slot = Some(match *slot {
            None => (e, r.verdict),
            Some((e0, v0)) => (
                e0.max(e),
                if severity(r.verdict) > severity(v0) {
                    r.verdict
                } else {
                    v0
                },
            ),
        });
    }
    maps
}

/// A colour from blue (small) to red (large) for t in [0, 1].
fn heat(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    if t < 0.5 {
        let t2 = t * 2.0;
        let l = |a: f64, b: f64| (a + (b - a) * t2) as u8;
        RGBColor(l(49.0, 255.0), l(54.0, 255.0), l(149.0, 191.0))
    } else {
        let t2 = (t - 0.5) * 2.0;
        let l = |a: f64, b: f64| (a + (b - a) * t2) as u8;
        RGBColor(l(255.0, 165.0), l(255.0, 0.0), l(191.0, 38.0))
    }
}

impl StabilityMap {
    fn draw(&self, path: &Path) -> Result<(), String> {
        let logs: Vec<f64> = self
            .cells
            .iter()
            .flatten()
            .filter_map(|c| c.and_then(|(e, _)| log10(e)))
            .collect();
        let (lo, hi) = axis_range(logs.iter().copied(), 0.0).ok_or("no finite max |e|")?;
        let (nx, ny) = (self.x_labels.len(), self.y_labels.len());
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (1100, 720)).into_drawing_area();
            draw(root.fill(&WHITE))?;
            let (main, bar) = root.split_horizontally(960);
            let mut chart = ChartBuilder::on(&main)
                .caption(&self.caption, (FONT, 20))
                .margin(12)
                .x_label_area_size(50)
                .y_label_area_size(90)
                .build_cartesian_2d(0.0..nx as f64, 0.0..ny as f64)
                .map_err(|e| e.to_string())?;
            let xl = self.x_labels.clone();
            let yl = self.y_labels.clone();
            let xf = move |v: &f64| xl.get(v.floor() as usize).cloned().unwrap_or_default();
            let yf = move |v: &f64| yl.get(v.floor() as usize).cloned().unwrap_or_default();
            draw(
                chart
                    .configure_mesh()
                    .disable_mesh()
                    .x_labels(nx * 2 + 1)
                    .y_labels(ny * 2 + 1)
                    .x_label_formatter(&|v| {
                        if (v.fract() - 0.5).abs() < 1e-9 {
                            xf(v)
                        } else {
                            String::new()
                        }
                    })
                    .y_label_formatter(&|v| {
                        if (v.fract() - 0.5).abs() < 1e-9 {
                            yf(v)
                        } else {
                            String::new()
                        }
                    })
                    .x_desc(self.x_key.as_str())
                    .y_desc(self.y_key.as_str())
                    .axis_desc_style((FONT, 18))
                    .label_style((FONT, 14))
                    .draw(),
            )?;
            for (y, row) in self.cells.iter().enumerate() {
                for (x, cell) in row.iter().enumerate() {
                    let Some((e, verdict)) = cell else { continue };
                    let (x0, y0) = (x as f64, y as f64);
                    let fill = match (verdict, log10(*e)) {
                        (Verdict::Diverged, _) | (_, None) => BLACK,
                        (_, Some(l)) => heat((l - lo) / (hi - lo)),
                    };
                    draw(chart.draw_series([Rectangle::new(
                        [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                        fill.filled(),
                    )]))?;
                    draw(chart.draw_series([Rectangle::new(
                        [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                        WHITE.stroke_width(1),
                    )]))?;
                    let text = match verdict {
                        Verdict::Diverged => "diverged".to_string(),
                        Verdict::LimitCycle => format!("limit cycle\n{e:.1e}"),
                        _ => format!("{e:.1e}"),
                    };
                    for (k, line) in text.lines().enumerate() {
                        let color = if *verdict == Verdict::Diverged {
                            WHITE
                        } else {
                            BLACK
                        };
                        draw(chart.draw_series([Text::new(
                            line.to_string(),
                            (x0 + 0.08, y0 + 0.6 - 0.22 * k as f64),
                            TextStyle::from((FONT, 13)).color(&color),
                        )]))?;
                    }
                    if *verdict == Verdict::LimitCycle {
                        draw(chart.draw_series([
                            PathElement::new(
                                [(x0, y0), (x0 + 1.0, y0 + 1.0)],
                                BLACK.stroke_width(1),
                            ),
                            PathElement::new(
                                [(x0, y0 + 1.0), (x0 + 1.0, y0)],
                                BLACK.stroke_width(1),
                            ),
                        ]))?;
                    }
                }
            }
            // The colour bar: log10 max |e|.
            let mut bar_chart = ChartBuilder::on(&bar)
                .margin_top(60)
                .margin_bottom(62)
                .margin_right(10)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..1.0, lo..hi)
                .map_err(|e| e.to_string())?;
            draw(
                bar_chart
                    .configure_mesh()
                    .disable_mesh()
                    .disable_x_axis()
                    .y_labels(6)
                    .y_label_formatter(&pow10_label)
                    .y_desc("max |e| (rad)")
                    .label_style((FONT, 12))
                    .draw(),
            )?;
            let steps = 64;
            draw(bar_chart.draw_series((0..steps).map(|i| {
                let a = lo + (hi - lo) * i as f64 / steps as f64;
                let b = lo + (hi - lo) * (i + 1) as f64 / steps as f64;
                Rectangle::new(
                    [(0.0, a), (1.0, b)],
                    heat(i as f64 / (steps - 1) as f64).filled(),
                )
            })))?;
            draw(root.present())?;
        }
        save(svg, path)
    }
}

const _: () = assert!(JOINTS == 3, "METRICS names three joints");

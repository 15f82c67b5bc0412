//! The run plots on a real run directory: the workspace's `supervisor` binary runs a
//! short lockstep session (it starts `plant-proc` and `controller-proc` from next to
//! itself, so build the workspace first when testing this package alone), then every
//! SVG is parsed as XML and checked for its title, axis labels and series.

use std::path::Path;
use std::process::Command;
use supervisor::plots::{self, decimate};
use supervisor::trace::Trace;

fn tmp_dir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("supervisor-plots-{name}-"))
        .tempdir()
        .expect("create temp dir")
}

/// Runs a 0.5 s session into a fresh directory, removed when the result is dropped.
fn real_run(name: &str) -> tempfile::TempDir {
    let dir = tmp_dir(name);
    let out = Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .args(["run", "--duration-s", "0.5", "--out"])
        .arg(dir.path())
        .output()
        .expect("start supervisor");
    assert!(
        out.status.success(),
        "supervisor run failed ({}); are plant-proc and controller-proc built next to it?\n\
         stdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        dir.path().join("trace.csv").is_file(),
        "no trace.csv in {dir:?}"
    );
    dir
}

/// What a plotted SVG holds.
struct Svg {
    texts: Vec<String>,
    /// (stroke colour, number of points) of every polyline.
    polylines: Vec<(String, usize)>,
}

fn parse_svg(path: &Path) -> Svg {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    let doc = roxmltree::Document::parse(&text).unwrap_or_else(|e| panic!("{path:?}: {e}"));
    let root = doc.root_element();
    assert_eq!(root.tag_name().name(), "svg", "{path:?}: root element");
    let texts = doc
        .descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| n.text().unwrap_or("").trim().to_string())
        .collect();
    let polylines = doc
        .descendants()
        .filter(|n| n.has_tag_name("polyline") || n.has_tag_name("path"))
        .map(|n| {
            let pts = n
                .attribute("points")
                .map(|p| p.split_whitespace().count())
                .unwrap_or(0);
            (n.attribute("stroke").unwrap_or("").to_string(), pts)
        })
        .collect();
    Svg { texts, polylines }
}

impl Svg {
    fn assert_texts(&self, path: &Path, wanted: &[&str]) {
        for w in wanted {
            assert!(
                self.texts.iter().any(|t| t == w),
                "{path:?}: no text `{w}` among {:?}",
                self.texts
            );
        }
    }

    /// Polylines long enough to be data series (axes, grid and legend keys are short).
    fn series(&self) -> Vec<&(String, usize)> {
        self.polylines.iter().filter(|(_, n)| *n > 10).collect()
    }

    fn assert_series(&self, path: &Path, count: usize) {
        let s = self.series();
        assert_eq!(s.len(), count, "{path:?}: data series {s:?}");
        let mut colours: Vec<&str> = s.iter().map(|(c, _)| c.as_str()).collect();
        colours.sort_unstable();
        colours.dedup();
        assert_eq!(colours.len(), count, "{path:?}: series colours {colours:?}");
        for (_, n) in s {
            assert!(
                *n <= 2 * plots::DECIMATION_BUCKETS + 2,
                "{path:?}: {n} points"
            );
        }
    }
}

fn non_empty_histograms(dir: &Path) -> usize {
    shared_types::run_dir::HISTOGRAMS
        .iter()
        .map(|(name, _)| dir.join(name))
        .filter(|p| !plots::read_percentiles(p).unwrap().is_empty())
        .count()
}

#[test]
fn run_plots_are_well_formed_svg() {
    let run = real_run("run");
    let dir = run.path();
    let written = plots::write_run_plots(dir, None).expect("write_run_plots");
    let names: Vec<String> = written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for want in [
        "tracking_error.svg",
        "voltages.svg",
        "uncertainty_joint2.svg",
        "adaptive_parameters_joint2.svg",
        "latency_percentiles.svg",
    ] {
        assert!(names.iter().any(|n| n == want), "{want} not in {names:?}");
    }
    for p in &written {
        assert!(p.starts_with(dir) && p.is_file(), "{p:?}");
    }

    let p = dir.join("tracking_error.svg");
    let svg = parse_svg(&p);
    svg.assert_texts(
        &p,
        &[
            "Tracking error e = q_d - q",
            "time t (s)",
            "tracking error e (rad)",
            "e1 (joint 1)",
            "e2 (joint 2)",
            "e3 (joint 3)",
        ],
    );
    svg.assert_series(&p, 3);

    let p = dir.join("voltages.svg");
    let svg = parse_svg(&p);
    svg.assert_texts(
        &p,
        &[
            "Motor voltages v",
            "time t (s)",
            "voltage v (V)",
            "v1 (joint 1)",
            "v2 (joint 2)",
            "v3 (joint 3)",
        ],
    );
    svg.assert_series(&p, 3);
    // The default NAFC run stays well below 30 V: no limit lines.
    assert!(!svg.texts.iter().any(|t| t.contains("limit")), "{p:?}");

    let p = dir.join("uncertainty_joint2.svg");
    let svg = parse_svg(&p);
    svg.assert_texts(
        &p,
        &[
            "Uncertainty estimation, joint 2",
            "Uncertainty F and its estimate F^, joint 2",
            "Estimation error F - F^, joint 2",
            "time t (s)",
            "voltage (V)",
            "F - F^ (V)",
            "F",
            "F^ (estimate)",
        ],
    );
    svg.assert_series(&p, 3);

    let p = dir.join("adaptive_parameters_joint2.svg");
    let svg = parse_svg(&p);
    let mut want = vec![
        "NAFC adaptive parameters p^, joint 2: rule l for the sets of e and de/dt".to_string(),
        "time t (s)".to_string(),
        "parameter p^ (V)".to_string(),
    ];
    for l in 1..=9 {
        let (a, b) = ((l - 1) / 3, (l - 1) % 3);
        want.push(format!(
            "p{l}: e {}, de/dt {}",
            plots::FUZZY_WORDS[a],
            plots::FUZZY_WORDS[b]
        ));
    }
    svg.assert_texts(&p, &want.iter().map(String::as_str).collect::<Vec<_>>());
    svg.assert_texts(
        &p,
        &[
            "p1: e neg, de/dt neg",
            "p2: e neg, de/dt zero",
            "p9: e pos, de/dt pos",
        ],
    );
    svg.assert_series(&p, 9);

    let p = dir.join("latency_percentiles.svg");
    let svg = parse_svg(&p);
    svg.assert_texts(
        &p,
        &[
            "Latency by percentile",
            "percentile",
            "0%",
            "90%",
            "99%",
            "99.9%",
            "99.99%",
            "99.999%",
        ],
    );
    assert!(
        svg.texts.iter().any(|t| t.starts_with("latency (us")),
        "{p:?}: y label"
    );
    let n = non_empty_histograms(dir);
    assert!(
        n >= 2,
        "round trip and compute histograms hold samples: {n}"
    );
    assert_eq!(
        svg.series().len(),
        n,
        "{p:?}: one series per non-empty histogram"
    );
    svg.assert_texts(&p, &["round trip", "controller compute"]);
}

#[test]
fn compare_and_saturated_voltages() {
    let run = real_run("cmp");
    let dir = run.path();
    let trace = Trace::read(&dir.join("trace.csv")).expect("read trace");
    assert!(trace.len() > 400, "{} rows", trace.len());

    // A second "run": the same trace with joint 2's error doubled and a voltage near
    // the limit, to exercise the comparison and the +/-40 V lines.
    let mut cols: Vec<(String, Vec<f64>)> = trace
        .header
        .iter()
        .map(|h| (h.clone(), trace.column(h).unwrap().to_vec()))
        .collect();
    for (name, c) in cols.iter_mut() {
        if name == "e2_rad" {
            c.iter_mut().for_each(|v| *v *= 2.0);
        }
        if name == "v1_v" {
            let n = c.len();
            c[n / 2] = 39.0;
        }
    }
    let other = Trace::from_columns(cols).expect("same lengths");

    let p = dir.join("compare_e2.svg");
    plots::compare_joint_error(&[("NAFC", &trace), ("RNC", &other)], 2, &p).expect("compare");
    let svg = parse_svg(&p);
    svg.assert_texts(
        &p,
        &[
            "Tracking error, joint 2",
            "Tracking error e2, joint 2: NAFC vs RNC",
            "|e2| on a log scale",
            "time t (s)",
            "tracking error e2 (rad)",
            "|e2| (rad, log scale)",
            "NAFC",
            "RNC",
        ],
    );
    // Each run twice, in its colour: e, and log10 |e| below.
    assert_eq!(svg.series().len(), 4, "{p:?}");

    let out = dir.join("sat");
    std::fs::create_dir_all(&out).unwrap();
    let p = plots::voltages(&other, &out, &[]).expect("voltages");
    let svg = parse_svg(&p);
    svg.assert_texts(&p, &["+/-40 V limit", "v1 (joint 1)"]);
    svg.assert_series(&p, 3);
    // The two dashed limit lines: many short strokes in black.
    let dashes = svg
        .polylines
        .iter()
        .filter(|(c, n)| c == "#000000" && *n == 2)
        .count();
    assert!(dashes > 20, "dashed limit lines: {dashes} strokes");

    assert!(plots::uncertainty(&trace, 7, &out).is_err());
}

#[test]
fn decimation_keeps_ends_and_bucket_extrema() {
    let n = 100_000usize;
    let x: Vec<f64> = (0..n).map(|i| i as f64 * 1e-4).collect();
    let y: Vec<f64> = (0..n)
        .map(|i| ((i as f64) * 0.0137).sin() + if i == 54_321 { 5.0 } else { 0.0 })
        .collect();
    let buckets = 500;
    let d = decimate(&x, &y, buckets);
    assert!(d.len() <= 2 * buckets + 2, "{}", d.len());
    assert!(d.len() > buckets, "{}", d.len());
    assert_eq!(d.first(), Some(&(x[0], y[0])));
    assert_eq!(d.last(), Some(&(x[n - 1], y[n - 1])));
    assert!(d.windows(2).all(|w| w[0].0 < w[1].0), "x order kept");
    assert!(d.contains(&(x[54_321], y[54_321])), "spike kept");

    // Every bucket's min and max are kept.
    let span = x[n - 1] - x[0];
    for b in 0..buckets {
        let idx: Vec<usize> = (1..n - 1)
            .filter(|&i| ((((x[i] - x[0]) / span) * buckets as f64) as usize).min(buckets - 1) == b)
            .collect();
        let lo = idx.iter().map(|&i| y[i]).fold(f64::INFINITY, f64::min);
        let hi = idx.iter().map(|&i| y[i]).fold(f64::NEG_INFINITY, f64::max);
        let in_bucket: Vec<f64> = d
            .iter()
            .filter(|p| idx.iter().any(|&i| x[i] == p.0))
            .map(|p| p.1)
            .collect();
        assert!(in_bucket.contains(&lo), "bucket {b} min");
        assert!(in_bucket.contains(&hi), "bucket {b} max");
        assert!(in_bucket.len() <= 2, "bucket {b}: {}", in_bucket.len());
    }

    // Short series pass whole; non-finite points are dropped.
    let short = decimate(&[0.0, 1.0, 2.0], &[1.0, f64::NAN, 3.0], 10);
    assert_eq!(short, vec![(0.0, 1.0), (2.0, 3.0)]);
}

#[test]
fn histogram_files_give_percentile_curves() {
    let mut h = shared_types::latency::new_histogram();
    for v in 1..=1000u64 {
        h.record(v * 1000).expect("record");
    }
    let tmp = tmp_dir("hist");
    let dir = tmp.path();
    let f = dir.join("x.hist");
    std::fs::write(&f, shared_types::latency::serialize(&h)).unwrap();
    let e = dir.join("empty.hist");
    let empty = shared_types::latency::new_histogram();
    std::fs::write(&e, shared_types::latency::serialize(&empty)).unwrap();
    let rows = plots::read_percentiles(&f).expect("read");
    assert!(rows.len() > 10, "{rows:?}");
    assert!(
        rows.windows(2)
            .all(|w| w[0].0 <= w[1].0 && w[0].1 <= w[1].1),
        "{rows:?}"
    );
    let last = rows.last().unwrap();
    assert_eq!(last.1, 1.0, "{rows:?}");
    assert!((last.0 - 1000.0).abs() <= 1.0, "max near 1000 us: {rows:?}");
    assert!(plots::read_percentiles(&e).expect("read").is_empty());
    let bad = dir.join("bad.hist");
    std::fs::write(&bad, "1.0 0.5 3\n").unwrap();
    let err = plots::read_percentiles(&bad).expect_err("text is not a histogram");
    assert!(matches!(err, plots::PlotError::Histogram { .. }), "{err}");
    assert!(err.to_string().contains("bad.hist"), "{err}");

    // Into a plot with one series.
    let out = dir.join("lat.svg");
    plots::latency_percentiles(&[("x", f.as_path()), ("empty", e.as_path())], &out, None)
        .expect("plot");
    let svg = parse_svg(&out);
    svg.assert_texts(&out, &["0%", "99.999%"]);
    assert!(matches!(
        plots::latency_percentiles(&[("empty", e.as_path())], &dir.join("none.svg"), None),
        Err(plots::PlotError::NoData(_))
    ));
}

/// Every run plot drawn from a trace of hostile but parseable numbers returns, within a
/// budget far above the milliseconds a plot takes (60 s on this shared 2-core machine): an
/// extreme F^ once made plotters spin forever on an infinite axis span.
#[test]
fn run_plots_end_on_hostile_data() {
    let cases: [(&str, [&str; 3]); 9] = [
        ("extreme", ["1.7e308", "-1.7e308", "0"]),
        (
            "max",
            ["1.7976931348623157e308", "-1.7976931348623157e308", "1e308"],
        ),
        ("nan", ["NaN", "NaN", "NaN"]),
        ("inf", ["inf", "-inf", "1"]),
        ("equal", ["3", "3", "3"]),
        ("zero", ["0", "0", "0"]),
        ("ulp", ["1e10", "1.0000000000000002e10", "1e10"]),
        ("subnormal", ["5e-324", "5e-324", "0"]),
        ("huge_t", ["1e308", "-1e308", "2"]),
    ];
    let columns: Vec<String> = [
        "t_s", "e1_rad", "v1_v", "e2_rad", "v2_v", "f2_v", "f_hat2_v",
    ]
    .into_iter()
    .map(str::to_string)
    .chain((1..=9).map(|l| format!("p2_{l}_v")))
    .collect();
    let dir = tmp_dir("hostile");
    for (name, values) in cases {
        let run_dir = dir.path().join(name);
        std::fs::create_dir_all(&run_dir).unwrap();
        let mut csv = columns.join(",") + "\n";
        for (k, v) in values.iter().enumerate() {
            // t_s is ordinary except in the case that makes it hostile too.
            let t = if name == "huge_t" {
                v.to_string()
            } else {
                format!("{}", k as f64 * 1e-3)
            };
            let row: Vec<String> = std::iter::once(t)
                .chain((1..columns.len()).map(|c| {
                    // F stays ordinary, so F - F^ meets F^'s extremes.
                    if columns[c] == "f2_v" {
                        "1".to_string()
                    } else {
                        v.to_string()
                    }
                }))
                .collect();
            csv += &(row.join(",") + "\n");
        }
        std::fs::write(run_dir.join("trace.csv"), csv).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let d = run_dir.clone();
        std::thread::spawn(move || {
            let _ = tx.send(plots::write_run_plots(&d, None).map_err(|e| e.to_string()));
        });
        let result = rx
            .recv_timeout(std::time::Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("{name}: plotting did not end within 60 s"));
        let written = result.unwrap_or_else(|e| panic!("{name}: {e}"));
        // All-zero parameters mean no NAFC ran, so no parameter plot.
        let expected = if name == "zero" { 3 } else { 4 };
        assert_eq!(written.len(), expected, "{name}: {written:?}");
        for p in &written {
            parse_svg(p);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

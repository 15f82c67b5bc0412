//! `supervisor compare`: the paper's three simulations as real multi-process lockstep sessions.

use serde_json::Value;
use stack_tests::*;

fn row<'a>(report: &'a Value, prefix: &str) -> &'a Value {
    report["rows"]
        .as_array()
        .and_then(|r| {
            r.iter()
                .find(|x| x["figure"].as_str().is_some_and(|f| f.starts_with(prefix)))
        })
        .unwrap_or_else(|| panic!("no row {prefix:?}"))
}

/// SPEC §5's table at 10 kHz (joint 2: max |e| 8.02e-5, mean 6.36e-6): sim1's NAFC figures equal
/// tests/fixtures/closed_loop.json's nafc_default_upright_10kHz within 1 %; the RNC runs are called
/// limit cycles, not shown as if they tracked; every run directory has its report and plots.
#[test]
fn compare_at_10khz_matches_the_reference_and_calls_limit_cycles_so() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("compare10k");
    let out = dir.join("cmp");
    let started = std::time::Instant::now();
    let result = supervisor(&["compare", "--json", "--out", &out.display().to_string()]);
    assert_exit(&result, 0);
    eprintln!(
        "supervisor compare at 10 kHz took {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let report: Value = serde_json::from_slice(&result.stdout).expect("JSON on stdout");
    let r = &fixture_json("closed_loop.json")["nafc_default_upright_10kHz"]["summary"];
    for (prefix, key) in [
        ("sim1 NAFC: max |e|", "max_e"),
        ("sim1 NAFC: mean |e|", "mean_e"),
    ] {
        let ours = row(&report, prefix)["ours"].as_f64().expect("number");
        let theirs = r[key][1].as_f64().expect("number");
        assert!(
            (ours - theirs).abs() <= 0.01 * theirs,
            "{prefix}: {ours:e} vs reference {theirs:e}"
        );
        assert_eq!(row(&report, prefix)["verdict"]["state"], "tracks");
    }
    for prefix in ["sim2 RNC: max |e|", "sim2 RNC: mean |e|", "sim3 RNC"] {
        let v = &row(&report, prefix)["verdict"];
        assert_eq!(v["state"], "limit_cycle", "{prefix}: {v}");
        assert!(v["saturated_share"].as_f64() > Some(0.01));
    }
    assert_eq!(
        row(&report, "sim3 NAFC")["verdict"]["state"],
        "tracks",
        "NAFC handles the step at 10 kHz"
    );
    // Issue 29: on the paper's plant the robust law stays within 10 % of the paper's law.
    for (paper, robust) in [
        ("sim1 NAFC: max |e|", "sim1 NAFC robust: max |e|"),
        ("sim1 NAFC: mean |e|", "sim1 NAFC robust: mean |e|"),
        ("sim3 NAFC: max |e|", "sim3 NAFC robust: max |e|"),
    ] {
        let of = |p: &str| row(&report, p)["ours"].as_f64().expect("number");
        let (p, r) = (of(paper), of(robust));
        assert!(
            (r - p).abs() <= 0.1 * p,
            "{robust}: {r:e} against the paper's law's {p:e}"
        );
        assert_eq!(row(&report, robust)["verdict"]["state"], "tracks");
    }
    for ratio in report["rows"]
        .as_array()
        .expect("rows")
        .iter()
        .map(|x| x["ratio"].as_f64().expect("ratio"))
    {
        assert!(ratio.is_finite() && ratio > 0.0);
    }
    for run in ["sim1_nafc", "sim2_rnc", "sim3_nafc_step", "sim3_rnc_step"] {
        for f in [
            "report.md",
            "summary.json",
            "trace.csv",
            "tracking_error.svg",
            "voltages.svg",
        ] {
            assert!(out.join(run).join(f).is_file(), "{run}/{f} missing");
        }
    }
    assert!(out.join("fig10_nafc_vs_rnc_joint2_step.svg").is_file());
    assert!(out.join("compare.md").is_file());
    // `supervisor report` prints a finished run's report again.
    let again = supervisor(&["report", &out.join("sim1_nafc").display().to_string()]);
    assert_exit(&again, 0);
    let text = String::from_utf8_lossy(&again.stdout);
    assert_eq!(
        text,
        std::fs::read_to_string(out.join("sim1_nafc/report.md")).expect("report.md")
    );
    assert!(text.contains("## Latency") && text.contains("tracking_error.svg"));
    assert_nothing_left(&before);
}

/// At 1 kHz the paper's law limit-cycles under the 2 V step on the paper's plant; the robust
/// law, with the identified current feedback, tracks it without saturating (issue 29).
#[test]
fn at_1khz_under_the_step_the_robust_law_tracks_where_the_paper_s_law_limit_cycles() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let out = scratch_dir("compare1k").join("cmp");
    let result = supervisor(&[
        "compare",
        "--json",
        "--rate-hz",
        "1000",
        "--out",
        &out.display().to_string(),
    ]);
    assert_exit(&result, 0);
    let report: Value = serde_json::from_slice(&result.stdout).expect("JSON on stdout");
    let paper = &row(&report, "sim3 NAFC: max |e|")["verdict"];
    assert_eq!(paper["state"], "limit_cycle", "{paper}");
    let robust = &row(&report, "sim3 NAFC robust: max |e|")["verdict"];
    assert_eq!(robust["state"], "tracks", "{robust}");
    for j in summary(&out.join("sim3_nafc_robust_step"))["joints"]
        .as_array()
        .expect("joints")
    {
        assert_eq!(j["saturated_samples"].as_u64(), Some(0), "{j}");
    }
    assert_nothing_left(&before);
}

/// The trace has the documented header and one row per sample k = 0..N of summary.json.
#[test]
fn trace_header_and_rows_match_the_summary() {
    let _g = ipc_lock();
    let dir = scratch_dir("trace_csv");
    let out = supervisor(&[
        "run",
        "--out",
        &dir.display().to_string(),
        "--duration-s",
        "0.25",
        "--controller",
        "rnc",
    ]);
    assert_exit(&out, 0);
    let s = summary(&dir);
    let (header, rows) = trace(&dir);
    let mut expected = vec!["t_s".to_string()];
    for j in 1..=3 {
        for c in [
            "q",
            "qd",
            "q_desired",
            "e",
            "ia",
            "v",
            "f",
            "f_hat",
            "saturated",
            "held",
        ] {
            let unit = match c {
                "q" | "q_desired" | "e" => "_rad",
                "qd" => "_rad_s",
                "ia" => "_a",
                "v" | "f" | "f_hat" => "_v",
                _ => "",
            };
            let name = match c {
                "q_desired" => format!("q{j}_desired{unit}"),
                "f_hat" => format!("f_hat{j}{unit}"),
                _ => format!("{c}{j}{unit}"),
            };
            expected.push(name);
        }
        for l in 1..=9 {
            expected.push(format!("p{j}_{l}_v"));
        }
    }
    assert_eq!(header, expected);
    assert_eq!(rows.len() as u64, s["cycles"].as_u64().expect("cycles") + 1);
    assert!(rows.iter().all(|r| r.len() == header.len()));
}

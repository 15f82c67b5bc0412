//! The integration-step study of SPEC §1, on the default session (NAFC, upright start, 1 kHz,
//! 5 s, in process): how the per-joint max and mean |e| and the max |F - F^| figures move
//! when the RK4 step h changes from the default 1e-5 s to 5e-6 s and to 1e-4 s.
//!
//! What it shows:
//! - max and mean |e| move by far under 0.1 % both ways (about 1e-5 on halving, 5e-5 at
//!   h = 1e-4 s): the integration is converged and h = 1e-4 s is allowed at 1 kHz by SPEC §1's
//!   rule, which is stated on max and mean |e|.
//! - max |F - F^| (whole run and after 0.5 s) moves by more than 0.1 % even on halving h (joint
//!   2 whole run 1.4e-3, joint 1 after 0.5 s 2.8e-3), and by up to 5 % at h = 1e-4 s. Not an
//!   integration error: SPEC §5 takes this figure at the start of every integration step, a
//!   maximum over a grid of spacing h of a quantity that moves within each control period
//!   (Ia and qd change while F^ is held), so it lags the true supremum by about h |d(F - F^)/dt|,
//!   first order in h. The changes scale with h accordingly (the h = 1e-4 change is about 18
//!   times the halving change) and the grid maximum grows as h shrinks. The reference's max_dF
//!   is taken on its 1e-5 s grid, so only h = 1e-5 s reproduces that figure to 1 %.

use shared_types::run_dir::JointFigures;
use shared_types::{SessionConfig, JOINTS};
use std::sync::OnceLock;
use supervisor::inprocess::run_in_process;

/// SPEC §1's bound on the relative change of max and mean |e| for an allowed step.
const STEP_TOLERANCE: f64 = 1e-3;

/// The default session's figures with RK4 step `h` (s).
fn figures_with_step(h: f64) -> [JointFigures; JOINTS] {
    let mut cfg = SessionConfig::default();
    cfg.plant.integration_step_s = h;
    cfg.validate().expect("valid session");
    run_in_process(&cfg)
        .unwrap_or_else(|e| panic!("h = {h:e}: {e}"))
        .figures()
}

/// Each run once, shared by the tests (which run in parallel).
fn default_step() -> &'static [JointFigures; JOINTS] {
    static F: OnceLock<[JointFigures; JOINTS]> = OnceLock::new();
    F.get_or_init(|| figures_with_step(1e-5))
}
fn half_step() -> &'static [JointFigures; JOINTS] {
    static F: OnceLock<[JointFigures; JOINTS]> = OnceLock::new();
    F.get_or_init(|| figures_with_step(5e-6))
}
fn step_1e_4() -> &'static [JointFigures; JOINTS] {
    static F: OnceLock<[JointFigures; JOINTS]> = OnceLock::new();
    F.get_or_init(|| figures_with_step(1e-4))
}

/// A figure of one joint's run.
type Figure = fn(&JointFigures) -> f64;

const ERROR_FIGURES: [(&str, Figure); 2] = [
    ("max |e|", |f| f.max_abs_error_fine_rad),
    ("mean |e|", |f| f.mean_abs_error_fine_rad),
];
const ESTIMATION_FIGURES: [(&str, Figure); 2] = [
    ("max |F - F^|", |f| f.max_abs_estimation_error_v),
    ("max |F - F^| after 0.5 s", |f| {
        f.max_abs_estimation_error_after_0p5_v
    }),
];

fn rel(x: f64, reference: f64) -> f64 {
    (x - reference).abs() / reference.abs().max(f64::MIN_POSITIVE)
}

/// Prints every figure's relative change from the default step and returns the largest
/// change among `figures`.
fn largest_change(label: &str, other: &[JointFigures; JOINTS], figures: &[(&str, Figure)]) -> f64 {
    let base = default_step();
    let mut worst = 0.0_f64;
    let mut lines = vec![format!(
        "{label}: figure at h = 1e-5 s -> other h (relative change)"
    )];
    for j in 0..JOINTS {
        for (name, fig) in ERROR_FIGURES.iter().chain(&ESTIMATION_FIGURES) {
            let (x, y) = (fig(&other[j]), fig(&base[j]));
            lines.push(format!(
                "  joint {} {name}: {y:.6e} -> {x:.6e} ({:.2e})",
                j + 1,
                rel(x, y)
            ));
            if figures.iter().any(|(n, _)| n == name) {
                worst = worst.max(rel(x, y));
            }
        }
    }
    lines.push(format!(
        "  largest relative change of the checked figures {worst:.2e}"
    ));
    // One eprintln, so that tables of tests running in parallel do not interleave.
    eprintln!("{}", lines.join("\n"));
    worst
}

/// Halving h from the default 1e-5 s moves max and mean |e| of every joint by under 0.1 %.
#[test]
fn halving_the_default_step_moves_max_and_mean_error_under_0p1_percent() {
    let worst = largest_change("h 1e-5 -> 5e-6 s", half_step(), &ERROR_FIGURES);
    assert!(
        worst < STEP_TOLERANCE,
        "halving h moved max or mean |e| by {worst:.2e}"
    );
}

/// h = 1e-4 s (10 steps per 1 kHz period instead of 100) moves max and mean |e| of every joint
/// by under 0.1 % on the default 1 kHz session: an allowed step there by SPEC §1's rule.
#[test]
fn step_1e_4_at_1khz_moves_max_and_mean_error_under_0p1_percent() {
    let worst = largest_change("h 1e-5 -> 1e-4 s", step_1e_4(), &ERROR_FIGURES);
    assert!(
        worst < STEP_TOLERANCE,
        "h = 1e-4 s moved max or mean |e| by {worst:.2e}"
    );
}

/// max |F - F^| is a maximum over the integration grid, so it converges at first order in h:
/// the change from 1e-5 to 1e-4 s is (1e-4 - 1e-5)/(1e-5 - 5e-6) = 18 times the change from
/// 1e-5 to 5e-6 s, and the finer grid (which contains the coarser one) finds the larger
/// maximum. That is why it moves by more than 0.1 % with h while max and mean |e| do not.
#[test]
fn max_estimation_error_is_a_grid_maximum_converging_at_first_order_in_h() {
    let (coarse, base, fine) = (step_1e_4(), default_step(), half_step());
    let mut scaled = 0;
    let mut lines = vec![
        "max |F - F^| on the step grid: change 1e-5 -> 1e-4 s over change 1e-5 -> 5e-6 s \
         (first order predicts 18)"
            .to_string(),
    ];
    for j in 0..JOINTS {
        for (name, fig) in ESTIMATION_FIGURES {
            let (c, b, f) = (fig(&coarse[j]), fig(&base[j]), fig(&fine[j]));
            let halving = rel(f, b);
            // Only where the grid effect stands out from rounding and integration error.
            if halving > 1e-4 {
                assert!(
                    c <= b && b <= f,
                    "joint {} {name}: a finer grid found a smaller maximum ({c:e}, {b:e}, {f:e})",
                    j + 1
                );
                let ratio = (b - c) / (f - b);
                lines.push(format!(
                    "  joint {} {name}: changes {:.2e} and {halving:.2e}, ratio {ratio:.1}",
                    j + 1,
                    rel(c, b)
                ));
                assert!(
                    (15.0..=22.0).contains(&ratio),
                    "joint {} {name}: ratio {ratio:.2} is not first order",
                    j + 1
                );
                scaled += 1;
            }
        }
    }
    eprintln!("{}", lines.join("\n"));
    assert!(scaled > 0, "no figure moved enough to show the grid effect");
}

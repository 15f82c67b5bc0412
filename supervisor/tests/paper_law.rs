//! The defaults are the paper's law wherever the paper's law tracks: over starts away from
//! upright (q0 = 0 and asymmetric ones), both trajectories, 1, 2, 5 and 10 kHz, with and
//! without the 2 V step, a default session's commands equal those of the law alone (every
//! protective mechanism off) to the bit, unless the law alone limit-cycles. In-process
//! lockstep, which the multi-process session reproduces to the bit
//! (`tests/tests/session.rs` checks that for this family's q0 = 0 case).

use plant_proc::session::PlantSession;
use shared_types::SessionConfig;
use supervisor::inprocess::run_to_end;

/// Starts: the literal reading (links horizontal), two asymmetric poses, and upright.
const STARTS: [&str; 4] = [
    "[0.0, 0.0, 0.0]",
    "[0.4, 0.9, -0.6]",
    "[-1.0, 0.3, 1.2]",
    "[0.0, 1.5707963267948966, 0.0]",
];

fn session(q0: &str, shape: &str, rate_hz: u32, step: bool) -> SessionConfig {
    let mut text = format!(
        "rate_hz = {rate_hz}.0\n[plant]\ninitial_q_rad = {q0}\n[trajectory]\nshape = \"{shape}\"\n"
    );
    if step {
        text +=
            "[[fault]]\nkind = \"step_disturbance\"\njoint = \"all\"\nat_s = 2.0\nvolts = 2.0\n";
    }
    SessionConfig::from_toml_str(&text, "paper_law").expect("valid session")
}

/// The paper's law alone: every mechanism the defaults add is off.
fn law_alone(cfg: &SessionConfig) -> SessionConfig {
    let mut alone = cfg.clone();
    alone.controller.limit_cycle_reentry = false;
    alone.controller.shape_guard = false;
    alone
}

fn commands_bits(s: &PlantSession) -> Vec<[u64; 6]> {
    s.trace()
        .expect("the whole trace")
        .iter()
        .map(|r| {
            let v = r.command.voltage_v.map(f64::to_bits);
            let f = r.command.f_hat_v.map(f64::to_bits);
            [v[0], v[1], v[2], f[0], f[1], f[2]]
        })
        .collect()
}

/// What one rate's cases gave: (case, law alone tracked, default equal to it).
fn run_rate(rate_hz: u32) -> Vec<(String, bool, bool)> {
    let mut out = Vec::new();
    for q0 in STARTS {
        for shape in ["cosine", "quintic"] {
            for step in [false, true] {
                let cfg = session(q0, shape, rate_hz, step);
                let (alone, alone_end) = run_to_end(&law_alone(&cfg));
                let (default, _) = run_to_end(&cfg);
                let n = alone.cycle();
                let tracked =
                    alone_end.is_ok() && !alone.figures().iter().any(|f| f.in_limit_cycle(n));
                let equal = commands_bits(&alone) == commands_bits(&default);
                let case = format!("q0 {q0}, {shape}, {rate_hz} Hz, step {step}");
                if tracked {
                    assert!(
                        equal,
                        "{case}: the law alone tracks, but the default session's commands differ"
                    );
                }
                out.push((case, tracked, equal));
            }
        }
    }
    out
}

#[test]
fn at_10khz_every_start_tracks_and_the_default_is_the_law_to_the_bit() {
    let cases = run_rate(10_000);
    // At 10 kHz the law tracks from every start, q0 = 0's saturated start transient included:
    // the breaker fired on that transient 13 times before it told the two apart.
    for (case, tracked, _) in &cases {
        assert!(tracked, "{case}: the law alone no longer tracks");
    }
}

#[test]
fn at_5khz_the_default_is_the_law_wherever_it_tracks() {
    let cases = run_rate(5_000);
    assert!(cases.iter().filter(|c| c.1).count() >= 8, "{cases:#?}");
}

/// At 1 and 2 kHz the law alone limit-cycles from every start away from upright; there the
/// breaker acts (it is not dead code), and from upright without the step it stays silent.
#[test]
fn at_2khz_the_breaker_acts_only_where_the_law_limit_cycles() {
    let cases = run_rate(2_000);
    assert!(cases.iter().any(|c| !c.1 && !c.2), "{cases:#?}");
    assert!(cases.iter().filter(|c| c.1).count() >= 2, "{cases:#?}");
}

#[test]
fn at_1khz_the_breaker_acts_only_where_the_law_limit_cycles() {
    let cases = run_rate(1_000);
    assert!(cases.iter().any(|c| !c.1 && !c.2), "{cases:#?}");
    assert!(cases.iter().filter(|c| c.1).count() >= 2, "{cases:#?}");
}

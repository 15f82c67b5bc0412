//! supervisor: the command a user runs.

use clap::Parser;
use shared_types::console::print_then;
use shared_types::run_dir::{BENCH_FILE, REPORT_FILE, RUN_FILE};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use supervisor::cli::{BenchArgs, CampaignAction, CampaignArgs, CompareArgs};
use supervisor::cli::{Cli, Command, RunArgs};
use supervisor::report::render;
use supervisor::run::{run_session, stderr_is_terminal};

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        // clap echoes a bad value whole; a huge one would make a huge message.
        Err(e) if e.use_stderr() => {
            let text = e.render().to_string();
            let words: Vec<String> = text.split(' ').map(shared_types::input::elide).collect();
            eprint!("{}", words.join(" "));
            return ExitCode::from(e.exit_code().clamp(0, 255) as u8);
        }
        Err(e) => e.exit(),
    };
    match cli.command.unwrap_or(Command::Run(cli.run)) {
        Command::Run(args) => run(&args),
        Command::Report { run_dir } if run_dir.join(BENCH_FILE).is_file() => {
            match supervisor::bench::report_again(&run_dir) {
                Ok(text) => print_then("supervisor", &text, ExitCode::SUCCESS),
                Err(e) => {
                    shared_types::errln!("supervisor: {e}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Report { run_dir } => {
            let path = run_dir.join(REPORT_FILE);
            match shared_types::input::read_text(&path, RUN_FILE) {
                Ok(text) => print_then("supervisor", &text, ExitCode::SUCCESS),
                Err(e) => {
                    shared_types::errln!("supervisor: {e}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Compare(args) => compare(&args),
        Command::Bench(args) => bench(&args),
        Command::Campaign(args) => campaign(&args),
        Command::Replay {
            run_dir,
            controllers_only,
            args,
        } => replay(&run_dir, controllers_only, &args),
        Command::Export {
            run_dir,
            mcap: Some(file),
            ..
        } => match supervisor::mcap_export::export_mcap(&run_dir, &file) {
            Ok(e) => {
                let every = match e.trace_every {
                    1 => "every sample".to_string(),
                    n => format!("every {n}th sample only: trace.every = {n}"),
                };
                let mut text = format!(
                    "{}: {} trace rows ({every}), {} bytes in {:.2} s\n",
                    e.path.display(),
                    e.rows,
                    e.bytes,
                    e.seconds
                );
                let width = e.topics.iter().map(|t| t.0.len()).max().unwrap_or(0);
                for (topic, type_name, n) in &e.topics {
                    text += &format!("  {topic:<width$}  {type_name:<31} {n:>10}\n");
                }
                print_then("supervisor", &text, ExitCode::SUCCESS)
            }
            Err(e) => {
                shared_types::errln!("supervisor: {e}");
                ExitCode::from(e.exit_code())
            }
        },
        Command::Export { run_dir, out, .. } => {
            let out = out.unwrap_or_else(|| default_dir("export"));
            match supervisor::export::export_iox2(&run_dir, &out) {
                Ok(e) => {
                    let text = format!(
                        "{} samples -> {} (service {})\n{} commands -> {} (service {})\nrepublish: iox2 service replay --input {} {}\n",
                        e.samples,
                        e.state.0.display(),
                        e.state.1,
                        e.commands,
                        e.command.0.display(),
                        e.command.1,
                        e.state.0.display(),
                        e.state.1
                    );
                    print_then("supervisor", &text, ExitCode::SUCCESS)
                }
                Err(e) => {
                    shared_types::errln!("supervisor: {e}");
                    ExitCode::from(e.exit_code())
                }
            }
        }
        Command::Watch(args) => watch(&args),
        Command::Join(args) => join(&args),
        Command::Iceoryx2Config { domain } => {
            // An empty NAFC_DOMAIN is none, as for `run`.
            let domain = domain.filter(|d| !d.is_empty());
            if let Some(d) = domain.as_deref() {
                if let Err(e) = shared_types::config::validate_domain("--domain", d) {
                    shared_types::errln!("supervisor: {e}");
                    return ExitCode::from(2);
                }
            }
            let text = shared_types::services::iceoryx2_toml(domain.as_deref());
            print_then("supervisor", &text, ExitCode::SUCCESS)
        }
        Command::Sessions { domain } => {
            // An empty NAFC_DOMAIN is none, as for `run`.
            let domain = domain.filter(|d| !d.is_empty());
            match sessions_in(domain.as_deref()) {
                Ok(list) if list.is_empty() => {
                    print_then("supervisor", "no live session\n", ExitCode::SUCCESS)
                }
                Ok(list) => {
                    let mut text = format!("{:<14} {:>6} {:>6}\n", "session", "nodes", "alive");
                    for s in list {
                        text += &format!("{:<14} {:>6} {:>6}\n", s.session, s.nodes, s.alive);
                    }
                    let d = domain
                        .as_deref()
                        .map(|d| format!(" --domain {d}"))
                        .unwrap_or_default();
                    text += &format!(
                    "\nwatch: supervisor watch SESSION{d} (or target/py-venv/bin/nafc-monitor attach SESSION{d}, python/README.md)\n"
                );
                    print_then("supervisor", &text, ExitCode::SUCCESS)
                }
                Err(e) => {
                    shared_types::errln!("supervisor: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

/// The live sessions of `domain`, after checking its name.
fn sessions_in(domain: Option<&str>) -> Result<Vec<shared_types::services::LiveSession>, String> {
    if let Some(d) = domain {
        shared_types::config::validate_domain("--domain", d).map_err(|e| e.to_string())?;
    }
    shared_types::services::select_domain(domain).map_err(|e| e.to_string())?;
    shared_types::services::live_sessions().map_err(|e| e.to_string())
}

fn watch(args: &supervisor::cli::WatchArgs) -> ExitCode {
    let stop = match stop_flag() {
        Ok(s) => s,
        Err(code) => return code,
    };
    let req = supervisor::watch::WatchRequest {
        session: args.session.clone(),
        // An empty NAFC_DOMAIN is none, as for `run`.
        domain: args.domain.clone().filter(|d| !d.is_empty()),
        link: args.link.clone().map(|l| supervisor::cli::LinkSpec {
            secret: args.link_secret.clone(),
            ..l
        }),
        seconds: args.seconds,
        timeout_s: args.timeout_s,
        json: args.json,
    };
    match supervisor::watch::watch(&req, &stop) {
        Ok(report) if args.json => match serde_json::to_string_pretty(&report) {
            Ok(json) => print_then("supervisor", &format!("{json}\n"), ExitCode::SUCCESS),
            Err(e) => {
                shared_types::errln!("supervisor: {e}");
                ExitCode::FAILURE
            }
        },
        Ok(report) => print_then(
            "supervisor",
            &supervisor::watch::render(&report),
            ExitCode::SUCCESS,
        ),
        Err(e) => {
            shared_types::errln!("supervisor: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn join(args: &supervisor::cli::JoinArgs) -> ExitCode {
    let stop = match stop_flag() {
        Ok(s) => s,
        Err(code) => return code,
    };
    let req = supervisor::join::JoinRequest {
        session: args.session.clone(),
        joint: args.joint,
        // An empty NAFC_DOMAIN is none, as for `run`.
        domain: args.domain.clone().filter(|d| !d.is_empty()),
        link: supervisor::cli::LinkSpec {
            secret: args.link_secret.clone(),
            insecure: args.link_insecure,
            ..args.link.clone()
        },
        out: args.out.clone(),
        timeout_s: args.timeout_s,
    };
    match supervisor::join::join(&req, &stop) {
        Ok(report) => {
            let text = if args.json {
                serde_json::to_string_pretty(&report)
                    .map(|j| j + "\n")
                    .unwrap_or_default()
            } else {
                supervisor::join::render(&report)
            };
            let code = if report.session_state == "ended" {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            };
            print_then("supervisor", &text, code)
        }
        Err(e) => {
            shared_types::errln!("supervisor: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn run(args: &RunArgs) -> ExitCode {
    // Everything is validated before any process starts.
    let cfg = match args.session_config() {
        Ok(c) => c,
        Err(e) => {
            shared_types::errln!("supervisor: {e}");
            return ExitCode::from(2);
        }
    };
    let stop = match stop_flag() {
        Ok(s) => s,
        Err(code) => return code,
    };
    let progress = !args.json && stderr_is_terminal();
    match run_session(&cfg, args.out.clone(), progress, &stop) {
        Ok(outcome) => {
            let text = if args.json {
                format!(
                    "{}\n",
                    serde_json::to_string_pretty(&outcome.summary).unwrap_or_default()
                )
            } else {
                render(&outcome.summary, &outcome.run_dir.display().to_string())
            };
            let code = if outcome.summary.interrupted {
                shared_types::errln!(
                    "supervisor: interrupted; what ran is in {}",
                    outcome.run_dir.display()
                );
                ExitCode::from(130)
            } else {
                ExitCode::SUCCESS
            };
            print_then("supervisor", &text, code)
        }
        Err(e) => {
            shared_types::errln!("supervisor: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn compare(args: &CompareArgs) -> ExitCode {
    if !(args.rate_hz.is_finite()
        && args.rate_hz > 0.0
        && args.rate_hz <= shared_types::config::MAX_RATE_HZ)
    {
        shared_types::errln!(
            "supervisor: invalid --rate-hz = {}: must be greater than 0 and at most {} Hz",
            args.rate_hz,
            shared_types::config::MAX_RATE_HZ
        );
        return ExitCode::from(2);
    }
    let stop = match stop_flag() {
        Ok(s) => s,
        Err(code) => return code,
    };
    let dir = args.out.clone().unwrap_or_else(|| default_dir("compare"));
    match supervisor::compare::run_compare(args.rate_hz, args.start, &dir, &stop) {
        Ok(report) => {
            let text = if args.json {
                format!(
                    "{}\n",
                    serde_json::to_string_pretty(&report).unwrap_or_default()
                )
            } else {
                supervisor::compare::render(&report)
            };
            print_then("supervisor", &text, ExitCode::SUCCESS)
        }
        Err(e) => {
            shared_types::errln!("supervisor: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn stop_flag() -> Result<Arc<AtomicBool>, ExitCode> {
    shared_types::os::stop_flag().map_err(|e| {
        shared_types::errln!("supervisor: {e}");
        ExitCode::FAILURE
    })
}

fn default_dir(prefix: &str) -> std::path::PathBuf {
    std::path::PathBuf::from("runs").join(format!("{prefix}-{}", supervisor::run::utc_now_label()))
}

fn bench(args: &BenchArgs) -> ExitCode {
    let stop = match stop_flag() {
        Ok(s) => s,
        Err(code) => return code,
    };
    // A rate or placement given twice would name the same run directories twice.
    fn first_of_each<T: PartialEq + Copy>(items: impl IntoIterator<Item = T>) -> Vec<T> {
        let mut out = Vec::new();
        for x in items {
            if !out.contains(&x) {
                out.push(x);
            }
        }
        out
    }
    if let Some(duration_s) = args.soak {
        let plan = supervisor::soak::SoakPlan {
            duration_s,
            rate_hz: args.soak_rate_hz,
            trace_every: args.trace_every,
            dir: args.out.clone().unwrap_or_else(|| default_dir("soak")),
        };
        return match supervisor::soak::soak(&plan, &stop) {
            Ok(report) => {
                let text = format!(
                    "{}
soak.json, soak.md and the plots in {}
",
                    supervisor::soak::render_markdown(&report),
                    plan.dir.display()
                );
                print_then("supervisor", &text, ExitCode::SUCCESS)
            }
            Err(e) => {
                shared_types::errln!("supervisor: {e}");
                ExitCode::from(e.exit_code())
            }
        };
    }
    let plan = supervisor::bench::BenchPlan {
        rates_hz: first_of_each(args.rates_hz.iter().copied()),
        duration_s: args.duration_s,
        rt: args.rt,
        cores: first_of_each(args.cores.iter().copied()),
        rounds: args.rounds as usize,
        nice: args.nice,
        load: match args.load {
            None => 0,
            Some(None) => shared_types::os::allowed_cores().len(),
            Some(Some(n)) => n as usize,
        },
        dir: args.out.clone().unwrap_or_else(|| default_dir("bench")),
    };
    match supervisor::bench::run_bench(&plan, &stop) {
        Ok(report) => {
            let text = format!(
                "{}\nbench.json and bench.md in {}\n",
                supervisor::bench::render_markdown(&report),
                plan.dir.display()
            );
            print_then("supervisor", &text, ExitCode::SUCCESS)
        }
        Err(e) => {
            shared_types::errln!("supervisor: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

fn campaign(args: &CampaignArgs) -> ExitCode {
    use supervisor::campaign::{self, spec::Campaign, spec::Overrides, Options, Shard};
    let fail = |e: campaign::CampaignError| {
        shared_types::errln!("supervisor: {e}");
        ExitCode::from(e.exit_code())
    };
    let show = |outcome: campaign::Outcome| {
        let text = if args.json {
            format!(
                "{}\n",
                serde_json::to_string_pretty(&outcome.results).unwrap_or_default()
            )
        } else {
            let md = outcome.dir.join(campaign::analysis::CAMPAIGN_MD);
            format!(
                "{}\n{} in {}\n",
                std::fs::read_to_string(&md).unwrap_or_default(),
                outcome.results.files.join(", "),
                outcome.dir.display()
            )
        };
        print_then("supervisor", &text, ExitCode::SUCCESS)
    };
    if let Some(CampaignAction::Merge { dirs, out }) = &args.action {
        return match campaign::merge(dirs, out) {
            Ok(o) => show(o),
            Err(e) => fail(e),
        };
    }
    let Some(file) = &args.file else {
        shared_types::errln!("supervisor: campaign: give a campaign file (examples/campaigns/robustness.toml), or `merge DIR... --out DIR`");
        return ExitCode::from(2);
    };
    let shard = match Shard::parse(args.shard.as_deref(), |k| std::env::var(k).ok()) {
        Ok(s) => s,
        Err(e) => {
            shared_types::errln!("supervisor: {e}");
            return ExitCode::from(2);
        }
    };
    if args.shard.as_deref().is_none_or(|s| s.starts_with('/')) && shard != Shard::WHOLE {
        shared_types::errln!(
            "campaign: shard {}/{} from the scheduler's environment",
            shard.index,
            shard.count
        );
    }
    let overrides = Overrides {
        runs: args.runs,
        duration_s: args.duration_s,
    };
    let c = match Campaign::from_file(file, overrides) {
        Ok(c) => c,
        Err(e) => return fail(e.into()),
    };
    if shard.count > c.runs {
        shared_types::errln!(
            "supervisor: invalid --shard = {}/{}: more shards than the campaign's {} runs",
            shard.index,
            shard.count,
            c.runs
        );
        return ExitCode::from(2);
    }
    let stop = match stop_flag() {
        Ok(s) => s,
        Err(code) => return code,
    };
    let opts = Options {
        out: args.out.clone().unwrap_or_else(|| default_dir("campaign")),
        jobs: args.jobs,
        shard,
        processes: args.processes,
        progress: !args.json && stderr_is_terminal(),
    };
    match campaign::run_campaign(&c, &opts, &stop) {
        Ok(o) => show(o),
        Err(e) => fail(e),
    }
}

fn replay(recorded: &std::path::Path, controllers_only: bool, args: &RunArgs) -> ExitCode {
    if let Some(extra) = &args.session {
        shared_types::errln!(
            "supervisor: replay takes its session from {}; {} is one argument too many",
            recorded.display(),
            extra.display()
        );
        return ExitCode::from(2);
    }
    // The recorded session with the flags over it: a counterfactual when they change it.
    let session = recorded.join(shared_types::run_dir::SESSION_FILE);
    let counterfactual = if session.is_file() {
        let with_flags = RunArgs {
            session: Some(session.clone()),
            ..args.clone()
        };
        match (
            with_flags.session_config(),
            shared_types::SessionConfig::from_file(&session),
        ) {
            (Ok(cf), Ok(cfg)) => (cf != cfg).then_some(cf),
            (Err(e), _) | (_, Err(e)) => {
                shared_types::errln!("supervisor: {e}");
                return ExitCode::from(2);
            }
        }
    } else {
        None
    };
    let json = args.json;
    let stop = match stop_flag() {
        Ok(s) => s,
        Err(code) => return code,
    };
    let out = args.out.clone().unwrap_or_else(|| default_dir("replay"));
    let is_counterfactual = counterfactual.is_some() && !controllers_only;
    match supervisor::replay::replay(recorded, Some(out), &stop, counterfactual, controllers_only) {
        Ok(r) if is_counterfactual => {
            let text = if json {
                format!(
                    "{}\n",
                    serde_json::to_string_pretty(&r.report).unwrap_or_default()
                )
            } else {
                let md = r
                    .outcome
                    .run_dir
                    .join(supervisor::replay::COUNTERFACTUAL_MD);
                format!(
                    "{}\ncounterfactual in {}\n",
                    std::fs::read_to_string(&md).unwrap_or_default(),
                    r.report.replayed
                )
            };
            print_then("supervisor", &text, ExitCode::SUCCESS)
        }
        Ok(r) => {
            let verdict = match &r.report.first_difference {
                None => format!(
                    "replay of {} is bit-identical: {} trace rows, {} cycles of recorded timing imposed ({} held and {} skipped joint-cycles, {} late samples)\nreplay in {}\n",
                    r.report.recorded,
                    r.report.rows_compared,
                    r.report.imposed.imposed_cycles,
                    r.report.imposed.held_joint_cycles,
                    r.report.imposed.skipped_joint_cycles,
                    r.report.imposed.plant_late_cycles,
                    r.report.replayed
                ),
                Some(d) => format!("replay of {} differs: {d}\nreplay in {}\n", r.report.recorded, r.report.replayed),
            };
            let text = if json {
                format!(
                    "{}\n",
                    serde_json::to_string_pretty(&r.report).unwrap_or_default()
                )
            } else {
                verdict
            };
            let code = if r.report.identical {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            };
            if !r.report.identical && json {
                if let Some(d) = &r.report.first_difference {
                    shared_types::errln!("supervisor: replay differs: {d}");
                }
            }
            print_then("supervisor", &text, code)
        }
        Err(e) => {
            shared_types::errln!("supervisor: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

//! supervisor: the command a user runs.

use clap::Parser;
use shared_types::console::print_then;
use shared_types::run_dir::{REPORT_FILE, RUN_FILE};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use supervisor::cli::{BenchArgs, CompareArgs};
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
    match cli.command.unwrap_or(Command::Run(RunArgs::default())) {
        Command::Run(args) => run(&args),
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
        Command::Sessions => match shared_types::services::live_sessions() {
            Ok(list) if list.is_empty() => {
                print_then("supervisor", "no live session\n", ExitCode::SUCCESS)
            }
            Ok(list) => {
                let mut text = format!("{:<14} {:>6} {:>6}\n", "session", "nodes", "alive");
                for s in list {
                    text += &format!("{:<14} {:>6} {:>6}\n", s.session, s.nodes, s.alive);
                }
                text +=
                    "\nattach: target/py-venv/bin/nafc-monitor attach SESSION (python/README.md)\n";
                print_then("supervisor", &text, ExitCode::SUCCESS)
            }
            Err(e) => {
                shared_types::errln!("supervisor: {e}");
                ExitCode::FAILURE
            }
        },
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
    let plan = supervisor::bench::BenchPlan {
        rates_hz: first_of_each(args.rates_hz.iter().copied()),
        duration_s: args.duration_s,
        rt: args.rt,
        cores: first_of_each(args.cores.iter().copied()),
        rounds: args.rounds as usize,
        nice: args.nice,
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

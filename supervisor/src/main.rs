//! supervisor: the command a user runs.

use clap::Parser;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use supervisor::cli::{Cli, Command, RunArgs};
use supervisor::report::{render, Summary, SUMMARY_FILE};
use supervisor::run::{run_session, stderr_is_terminal};

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command.unwrap_or(Command::Run(RunArgs::default())) {
        Command::Run(args) => run(&args),
        Command::Report { run_dir } => {
            let path = run_dir.join(SUMMARY_FILE);
            let summary: Result<Summary, String> = std::fs::read_to_string(&path)
                .map_err(|e| e.to_string())
                .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()));
            match summary {
                Ok(s) => {
                    print!("{}", render(&s, &run_dir.display().to_string()));
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("supervisor: cannot read {}: {e}", path.display());
                    ExitCode::from(2)
                }
            }
        }
    }
}

fn run(args: &RunArgs) -> ExitCode {
    // Everything is validated before any process starts.
    let cfg = match args.session_config() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("supervisor: {e}");
            return ExitCode::from(2);
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        if let Err(e) = signal_hook::flag::register(sig, Arc::clone(&stop)) {
            eprintln!("supervisor: cannot handle signal {sig}: {e}");
            return ExitCode::FAILURE;
        }
    }
    let progress = !args.json && stderr_is_terminal();
    match run_session(&cfg, args.out.clone(), progress, &stop) {
        Ok(outcome) => {
            if args.json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&outcome.summary).unwrap_or_default()
                );
            } else {
                print!(
                    "{}",
                    render(&outcome.summary, &outcome.run_dir.display().to_string())
                );
            }
            if outcome.summary.interrupted {
                eprintln!(
                    "supervisor: interrupted; what ran is in {}",
                    outcome.run_dir.display()
                );
                return ExitCode::from(130);
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("supervisor: {e}");
            ExitCode::FAILURE
        }
    }
}

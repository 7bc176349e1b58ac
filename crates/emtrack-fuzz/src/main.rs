//! `emtrack-fuzz`: runs emtrack's fuzz targets (10^6 cases each by default) and reports cases,
//! time and failures per target. Not part of CI: `cargo test` runs each target briefly.

#![forbid(unsafe_code)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

/// Runs emtrack's fuzz targets: property-based runs against hostile input, zero panics allowed.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// Targets to run (default: all); `--list` names them.
    targets: Vec<String>,
    /// Cases per target.
    #[arg(long, default_value_t = 1_000_000)]
    cases: u32,
    /// Seed: the same seed and cases repeat the same inputs.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also write the outcomes as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// List the targets and exit.
    #[arg(long)]
    list: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let targets = emtrack_fuzz::all_targets();
    if args.list {
        for t in &targets {
            println!("{:16} {}", t.name, t.what);
        }
        return ExitCode::SUCCESS;
    }
    for name in &args.targets {
        if !targets.iter().any(|t| t.name == name) {
            eprintln!("emtrack-fuzz: no target `{name}` (see --list)");
            return ExitCode::from(2);
        }
    }
    // Panics inside a case are caught and reported by proptest with their message; the default
    // hook would print each one again (and every shrinking step).
    emtrack_fuzz::record_panics_quietly();
    let mut outcomes = Vec::new();
    println!(
        "{:16} {:>10} {:>10} {:>9} {:>11}  result",
        "target", "cases", "run", "time s", "µs/case"
    );
    for t in targets
        .iter()
        .filter(|t| args.targets.is_empty() || args.targets.iter().any(|n| n == t.name))
    {
        let o = emtrack_fuzz::run_target(t, args.cases, args.seed);
        println!(
            "{:16} {:>10} {:>10} {:>9.1} {:>11.2}  {}",
            o.target,
            o.cases_requested,
            o.cases_run,
            o.seconds,
            o.seconds * 1e6 / o.cases_run.max(1) as f64,
            o.failure
                .as_deref()
                .map_or("ok, 0 panics".to_owned(), |f| format!("FAILED: {f}")),
        );
        outcomes.push(o);
    }
    if let Some(path) = &args.json {
        let json = serde_json::json!({
            "seed": args.seed,
            "cases_per_target": args.cases,
            "targets": outcomes.iter().map(|o| o.to_json()).collect::<Vec<_>>(),
        });
        if let Err(e) = std::fs::write(path, format!("{json:#}\n")) {
            eprintln!("emtrack-fuzz: writing {}: {e}", path.display());
            return ExitCode::FAILURE;
        }
    }
    if outcomes.iter().any(|o| o.failure.is_some()) {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}

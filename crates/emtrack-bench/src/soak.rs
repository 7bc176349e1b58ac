//! `emtrack soak`: the pipeline at a sustained rate for a million frames, to show that every
//! frame is accounted for, few are lost, and no process grows.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Args;
use serde_json::json;

use super::pipeline::{self, Derived, Plan};
use super::{PIPELINE, REMOTE, load, machine, print_run, remote_watch};

/// Largest private-memory growth allowed per process after warm-up, kB.
const MAX_GROWTH_KB: i64 = 1024;

/// Arguments of `emtrack soak`.
#[derive(Debug, Args)]
pub struct SoakArgs {
    /// Frames to run (warm-up included).
    #[arg(long, default_value_t = 1_000_000)]
    frames: u64,
    /// Camera rate, Hz: the rate `emtrack bench` targets (it measured 2–4 kHz sustained on
    /// this 2-vCPU machine, depending on the day).
    #[arg(long, default_value_t = 2000.0)]
    rate: f64,
    /// Warm-up before the memory baseline is taken, s.
    #[arg(long, default_value_t = 10.0)]
    warmup: f64,
    /// Also run the gateway with a remote Zenoh subscriber (`emtrack watch`) for the whole
    /// window, so the gateway's memory is soaked with a client attached.
    #[arg(long)]
    remote: bool,
    /// Write the figures as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// The run config the soak is derived from.
    #[arg(long, default_value = "config/demo.toml")]
    config: PathBuf,
    /// The largest share of the frames the run may lose (each counted by the process that
    /// lost it) and still pass; the accounting must reconcile whatever it is. A test of the
    /// accounting on a shared machine sets 1: what it loses is speed, not honesty.
    #[arg(long, default_value_t = pipeline::MAX_LOSS_RATE)]
    max_loss_rate: f64,
    /// Run N busy loops of the soak's own beside the pipeline the whole time (one per core
    /// without N), as other work on the companion computer would (`emtrack bench --load`).
    #[arg(long, value_name = "N", num_args = 0..=1, default_missing_value = "0")]
    load: Option<usize>,
}

/// Runs the soak; fails (non-zero exit) if the run's accounting does not reconcile, more than
/// `--max-loss-rate` of the frames were lost, or a process grew more than [`MAX_GROWTH_KB`]
/// after warm-up.
pub fn run(args: &SoakArgs) -> Result<()> {
    if !(args.rate.is_finite() && args.rate > 0.0 && args.warmup >= 0.0) || args.frames == 0 {
        bail!("--rate must be > 0, --warmup >= 0 and --frames > 0");
    }
    if !(0.0..=1.0).contains(&args.max_loss_rate) {
        bail!("--max-loss-rate must be 0 to 1, got {}", args.max_loss_rate);
    }
    let total_s = args.frames as f64 / args.rate;
    if total_s <= args.warmup + 1.0 {
        bail!(
            "{} frames at {} Hz do not outlast a {} s warm-up",
            args.frames,
            args.rate,
            args.warmup
        );
    }
    let warmup = Duration::from_secs_f64(args.warmup);
    // One second more than the frames need: the camera starts before the window is timed.
    let window = Duration::from_secs_f64(total_s - args.warmup + 1.0);
    let plan = Plan {
        base: &args.config,
        processes: if args.remote { REMOTE } else { PIPELINE },
        frame_rate_hz: args.rate,
        warmup,
        window,
        edit: None,
    };
    println!(
        "soak: {} frames at {} Hz ({:.0} s), memory baseline after {} s{}",
        args.frames,
        args.rate,
        total_s,
        args.warmup,
        if args.remote {
            ", gateway with a remote subscriber"
        } else {
            ""
        }
    );
    let started = Instant::now();
    let watch = |derived: &Derived| remote_watch(derived, window);
    let id = format!("soak{}", std::process::id());
    let loops = args.load.map(load::loops_for);
    let busy = match loops {
        Some(n) => {
            println!("soak: {n} busy loops beside the pipeline");
            // Bounded by the soak's own length and a margin for start-up and stop.
            let bound = warmup + window + Duration::from_secs(120);
            Some(load::BusyLoops::start(n, bound)?)
        }
        None => None,
    };
    let (figures, remote) =
        pipeline::measure(&plan, &id, if args.remote { Some(&watch) } else { None })?;
    let busy = busy.map(load::BusyLoops::stop);
    print_run("soak", &figures);
    if let Some(b) = &busy {
        println!(
            "soak: the {} busy loops used {:.2} cores over {:.0} s",
            b.loops, b.cores_used, b.wall_s
        );
    }
    let frames = figures.summary["accounting"]["sent"].as_u64().unwrap_or(0);
    let grown: Vec<String> = figures
        .processes
        .iter()
        .filter(|(_, p)| p.private_growth_kb > MAX_GROWTH_KB)
        .map(|(name, p)| format!("{name} +{} kB", p.private_growth_kb))
        .collect();
    let accounted = figures.accounted_within(args.max_loss_rate);
    println!(
        "soak: {frames} frames, every frame accounted for and at most {} lost: {} ({}); private growth after warm-up ≤ {MAX_GROWTH_KB} kB per process: {}; {:.0} s",
        args.max_loss_rate,
        if accounted { "yes" } else { "NO" },
        figures.accounting_line(),
        if grown.is_empty() {
            "yes".to_owned()
        } else {
            format!("NO ({})", grown.join(", "))
        },
        started.elapsed().as_secs_f64()
    );
    if let Some(path) = &args.json {
        let report = json!({
            "machine": machine(),
            "frames_requested": args.frames,
            "rate_hz": args.rate,
            "warmup_s": args.warmup,
            "accounted": accounted,
            "max_loss_rate": args.max_loss_rate,
            "max_growth_kb": MAX_GROWTH_KB,
            "run": figures.report(),
            "remote": remote,
            "load": busy,
        });
        std::fs::write(path, format!("{report:#}\n"))?;
    }
    if !accounted {
        bail!(
            "frames unaccounted for, or more than {} of them lost: {}",
            args.max_loss_rate,
            figures.summary["accounting"]
        );
    }
    if frames < args.frames {
        bail!(
            "the camera published {frames} frames, fewer than the {} asked for",
            args.frames
        );
    }
    if !grown.is_empty() {
        bail!("memory grew after warm-up: {}", grown.join(", "));
    }
    Ok(())
}

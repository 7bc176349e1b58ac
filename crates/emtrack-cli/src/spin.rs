//! `emtrack spin` (hidden): a process that reports ready, heartbeats like every emtrack
//! service, and then spins on its one thread without blocking or reporting again: what a hot
//! process stuck in a loop looks like to the launcher. The real-time safety test runs it at a
//! real-time priority to show the kernel's RT throttling keeps the machine responsive and the
//! watchdog kills it. Its first incarnation spins; a restarted one only heartbeats, so the
//! test sees one hang and a recovery. The spin is bounded (`--bound-s`): if nothing kills it,
//! it exits with an error rather than spinning on.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Args;
use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{BusConfig, Names, StatusReporter, create_node, load_config};
use emtrack_msgs::process_state;
use serde::Deserialize;

use emtrack_bench::load::BusyLoops;

/// Arguments of `emtrack spin`.
#[derive(Debug, Args)]
pub struct SpinArgs {
    /// Heartbeat this long after ready before spinning, s.
    #[arg(long, default_value_t = 2.0)]
    after_s: f64,
    /// Threads that spin (each started with the main thread's policy).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Spin at most this long, s, then exit with an error.
    #[arg(long, default_value_t = 60.0)]
    bound_s: f64,
    /// The process's config (`emtrack run` writes it: only its `[bus]` is read).
    #[arg(long)]
    config: PathBuf,
    /// Process name.
    #[arg(long)]
    name: String,
}

#[derive(Debug, Deserialize)]
struct SpinConfig {
    #[serde(default)]
    bus: BusConfig,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Heartbeat;

/// Runs `emtrack spin`.
pub fn run(args: &SpinArgs) -> Result<()> {
    let config: SpinConfig = load_config(&args.config)?;
    let node = create_node(&config.bus, &args.name)?;
    let status = StatusReporter::open(&node, &Names::new(&config.bus.namespace), &args.name)?;
    let spins = status.restart() == 0;
    status.ready([("spins", u64::from(spins))])?;
    let spin_at = Instant::now() + Duration::from_secs_f64(args.after_s);
    let mut spun = false;
    let mut events = EventLoop::new();
    events.tick(Heartbeat, Duration::from_secs(1))?;
    events.run(|wake| {
        if let Wake::Tick(Heartbeat) = wake {
            status.heartbeat(process_state::READY, [("spins", u64::from(spins))]);
        }
        if spins && Instant::now() >= spin_at {
            tracing::warn!("spinning now, without blocking or reporting");
            // The loops inherit this thread's policy; it waits on them without reporting.
            spun = BusyLoops::start(args.threads, Duration::from_secs_f64(args.bound_s))
                .map(BusyLoops::wait)
                .is_ok();
            return Flow::Stop;
        }
        Flow::Continue
    })?;
    if spun {
        bail!(
            "spun {} s and nothing killed it: the watchdog did not act",
            args.bound_s
        );
    }
    Ok(())
}

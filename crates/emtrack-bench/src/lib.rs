//! `emtrack bench`: emtrack's speed, measured in one run on this machine, every figure next to
//! what it is compared with (the detector's same-run memory floor, the targets).
//!
//! 1. detector: ns per 640×480 frame, full detection against one plain read pass;
//! 2. filters: ns per predict + update of every estimator;
//! 3. pipeline: the real camera → detector → estimator processes at 50 Hz on a private iceoryx2
//!    prefix, this process subscribed to the estimates: frame-publish-to-estimate latency, CPU %
//!    and memory per process;
//! 4. remote: the same plus the gateway, an `emtrack watch` process subscribed over Zenoh on
//!    loopback: estimator-publish-to-remote-receipt latency;
//! 5. the floor under those latencies: one bare iceoryx2 hop between two threads at 50 Hz;
//! 6. restarts: the detector and the estimator SIGKILLed in turn, each timed from its restart
//!    to the first estimate answering a new measurement;
//! 7. the highest camera rate the pipeline sustains with every frame accounted for (the run's
//!    accounting reconciled, at most 1 frame in 200 lost);
//! 8. the recorder: the 50 Hz pipeline with `emtrack-recorder` beside it in each of its
//!    configurations (all frames in zstd chunks, uncompressed, the view alone): its CPU, the
//!    file's rate, its counted losses and the pipeline's latency beside it.
//!
//! Medians and percentiles only: this machine is shared and has 2 cores.
//!
//! A library of its own, compiled at full optimization (the CLI that calls it is not, see the
//! workspace's Cargo.toml): what it times inline (the detector's frame loops, iceoryx2's send and
//! wake) is then compiled as the processes it stands for are.

#![forbid(unsafe_code)]

pub mod flood;
mod hop;
pub mod load;
mod micro;
mod pipeline;
mod record;
pub mod soak;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};
use clap::Args;
use serde_json::{Value, json};

use pipeline::{Derived, Plan, RunFigures};

/// Arguments of `emtrack bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Short windows (about 60 s in all) instead of the full run (about 4 minutes, with a 60 s
    /// pipeline window for the memory-growth figure).
    #[arg(long)]
    quick: bool,
    /// Write every figure as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// The run config the pipeline runs are derived from (its processes' sections, camera.yaml
    /// and zenoh/ beside it).
    #[arg(long, default_value = "config/demo.toml")]
    config: PathBuf,
    /// Also measure the 50 Hz latency and the highest sustained rate while N busy loops of the
    /// bench's own load the cores (one per core without N), with the config's real-time
    /// settings (`load.rt`) and without them (`load.default`), side by side.
    #[arg(long, value_name = "N", num_args = 0..=1, default_missing_value = "0")]
    load: Option<usize>,
}

/// Targets of the speed figures on a 2-core companion computer (BENCHMARKS.md).
mod target {
    pub const DETECTOR_RATIO: f64 = 1.3;
    pub const CANDIDATES_RATIO: f64 = 1.5;
    /// A multi-target step with 10 tracks and 30 candidates, µs.
    pub const TRACKER_STEP_US: f64 = 20.0;
    pub const FILTER_NS: f64 = 500.0;
    pub const PIPELINE_P99_US: f64 = 250.0;
    pub const MAX_FPS: f64 = 2000.0;
    pub const REMOTE_P99_US: f64 = 1000.0;
    /// A restarted process's pipeline back to estimates answering new measurements.
    pub const RESUME_S: f64 = 1.0;
    /// The whole 50 Hz pipeline, % of one core (the processes, not the bench).
    pub const PIPELINE_CPU_PERCENT: f64 = 10.0;
    /// The recorder beside the 50 Hz pipeline in its default configuration (every frame
    /// natively, every 5th as an image, zstd), % of one core.
    pub const RECORDER_CPU_PERCENT: f64 = 1.0;
    /// A recorded 50 Hz flight replayed at speed max, times real time.
    pub const REPLAY_SPEEDUP: f64 = 20.0;
    /// Under a busy loop per core, with the real-time settings: the 50 Hz latency's p99 at
    /// most this many times the same run's idle hop floor p99.
    pub const LOADED_P99_OVER_FLOOR: f64 = 3.5;
}

struct Durations {
    detector: Duration,
    filter: Duration,
    warmup: Duration,
    pipeline: Duration,
    remote: Duration,
    hops: u64,
    fps_window: Duration,
    rates: &'static [f64],
    replays: usize,
}

impl Durations {
    fn new(quick: bool) -> Self {
        if quick {
            Self {
                detector: Duration::from_millis(1200),
                filter: Duration::from_millis(200),
                warmup: Duration::from_millis(1000),
                pipeline: Duration::from_secs(6),
                remote: Duration::from_secs(4),
                hops: 150,
                fps_window: Duration::from_millis(1500),
                rates: &[2000.0, 3000.0, 4000.0],
                replays: 3,
            }
        } else {
            Self {
                detector: Duration::from_secs(5),
                filter: Duration::from_secs(1),
                warmup: Duration::from_secs(2),
                pipeline: Duration::from_secs(60),
                remote: Duration::from_secs(20),
                hops: 1000,
                fps_window: Duration::from_secs(5),
                rates: &[1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0, 8000.0],
                replays: 5,
            }
        }
    }
}

const PIPELINE: &[&str] = &["estimator", "detector", "camera"];
const REMOTE: &[&str] = &["estimator", "gateway", "detector", "camera"];

fn verdict(ok: bool) -> &'static str {
    if ok { "meets" } else { "MISSES" }
}

/// Runs `emtrack bench`.
pub fn run(args: &BenchArgs) -> Result<()> {
    let started = Instant::now();
    let d = Durations::new(args.quick);
    let id = std::process::id().to_string();

    let det = micro::detector(d.detector)?;
    println!(
        "detector 640x480   full {:>7.2} µs   floor {:>7.2} µs   argmax {:>7.2} µs   full/floor {:.2} (target ≤ {}: {})",
        det.ns_per_frame / 1e3,
        det.floor_ns_per_frame / 1e3,
        det.argmax_ns_per_frame / 1e3,
        det.ratio_to_floor,
        target::DETECTOR_RATIO,
        verdict(det.ratio_to_floor <= target::DETECTOR_RATIO)
    );
    let cand = micro::candidates(d.detector)?;
    println!(
        "candidates 640x480 {} spots {:>7.2} µs   floor {:>7.2} µs   search/floor {:.2} (target ≤ {}: {})",
        cand.spots,
        cand.ns_per_frame / 1e3,
        cand.floor_ns_per_frame / 1e3,
        cand.ratio_to_floor,
        target::CANDIDATES_RATIO,
        verdict(cand.ratio_to_floor <= target::CANDIDATES_RATIO)
    );
    let tracker = micro::tracker(d.filter)?;
    println!(
        "tracker {} tracks {:.0} candidates {:>7.2} µs a step (target ≤ {}: {})   clutter scene {:>6.2} µs a step",
        tracker.tracks,
        tracker.candidates_per_frame,
        tracker.ns_per_step / 1e3,
        target::TRACKER_STEP_US,
        verdict(tracker.ns_per_step / 1e3 <= target::TRACKER_STEP_US),
        tracker.clutter_scene_ns_per_step / 1e3
    );
    let filters = micro::filters(d.filter)?;
    for (name, ns) in &filters.by_name {
        println!("filter {name:<13} predict+update {ns:>8.0} ns");
    }
    println!(
        "filter default ({}) {:.0} ns (target ≤ {}: {})",
        filters.default,
        filters.ns_per_update,
        target::FILTER_NS,
        verdict(filters.ns_per_update <= target::FILTER_NS)
    );

    let plan = |processes, rate, warmup, window| Plan {
        base: &args.config,
        processes,
        frame_rate_hz: rate,
        warmup,
        window,
        edit: None,
    };
    let (local, _) = pipeline::measure(
        &plan(PIPELINE, 50.0, d.warmup, d.pipeline),
        &format!("{id}_p"),
        None,
    )?;
    print_run("pipeline @50 Hz", &local);
    println!(
        "pipeline p99 {:.0} µs (target ≤ {}: {})",
        local.latency_us.p99,
        target::PIPELINE_P99_US,
        verdict(local.latency_us.p99 <= target::PIPELINE_P99_US)
    );

    let (recorder, recorder_cpu, replay) = recordings(&d, &plan, &id, &local)?;

    let hop_bus = emtrack_bus::BusConfig {
        iceoryx2_prefix: format!("emtrack_bench_{id}_hop_"),
        namespace: format!("bench{id}hop"),
    };
    let floor = hop::measure(&hop_bus, 50.0, d.hops)?;
    println!(
        "iceoryx2 hop floor @50 Hz (send → WaitSet wake on another thread)   p50 {:.0} µs  p90 {:.0}  p99 {:.0}  max {:.0}   pipeline p50 / (3 × hop p50) = {:.2}",
        floor.p50,
        floor.p90,
        floor.p99,
        floor.max,
        local.latency_us.p50 / (3.0 * floor.p50)
    );

    let (remote, flood) = remote_and_flood(args, &d, &plan, &id)?;
    let remote_p99 = remote["latency_us"]["p99"].as_f64().unwrap_or(f64::NAN);

    // Restarts: the detector and then the estimator SIGKILLed, each replacement timed to the
    // first estimate that answers a new measurement.
    let resumed = pipeline::restarts(
        &plan(PIPELINE, 50.0, d.warmup, d.pipeline),
        &format!("{id}_k"),
        &["detector", "estimator"],
        2,
    )?;
    let slowest = resumed.values().copied().fold(0.0, f64::max);
    println!(
        "restart (SIGKILL → estimates answering new measurements)   {}   (target ≤ {} s: {})",
        resumed
            .iter()
            .map(|(p, s)| format!("{p} {:.0} ms", s * 1e3))
            .collect::<Vec<_>>()
            .join(", "),
        target::RESUME_S,
        verdict(slowest <= target::RESUME_S)
    );
    let pipeline_cpu: f64 = local.processes.values().map(|p| p.cpu_percent).sum();

    let (max_fps, rates) = max_sustained(
        |rate| plan(PIPELINE, rate, d.warmup / 2, d.fps_window),
        d.rates,
        &format!("{id}_f"),
    )?;
    println!(
        "max sustained rate {max_fps:.0} frames/s (target ≥ {}: {})",
        target::MAX_FPS,
        verdict(max_fps >= target::MAX_FPS)
    );
    let load = match args.load {
        Some(asked) => Some(under_load(
            load::loops_for(asked),
            &d,
            &plan,
            &floor,
            &format!("{id}_l"),
        )?),
        None => None,
    };
    let elapsed = started.elapsed().as_secs_f64();
    println!("bench took {elapsed:.1} s");

    let mut pipeline_report = local.report();
    pipeline_report["max_fps"] = json!(max_fps);
    pipeline_report["rates"] = json!(rates);
    let report = json!({
        "quick": args.quick,
        "machine": machine(),
        "seconds": elapsed,
        "detector": det,
        "candidates": cand,
        "tracker": tracker,
        "filter": filters,
        "pipeline": pipeline_report,
        "hop_floor_us": floor,
        "recorder": recorder,
        "replay": replay,
        "restart_resume_s": resumed,
        "load": load,
        "remote": remote,
        "flood": flood,
        "targets": {
            "detector_ratio_to_floor": {"target": target::DETECTOR_RATIO, "measured": det.ratio_to_floor, "met": det.ratio_to_floor <= target::DETECTOR_RATIO},
            "candidates_ratio_to_floor": {"target": target::CANDIDATES_RATIO, "measured": cand.ratio_to_floor, "met": cand.ratio_to_floor <= target::CANDIDATES_RATIO},
            "tracker_step_us": {"target": target::TRACKER_STEP_US, "measured": tracker.ns_per_step / 1e3, "met": tracker.ns_per_step / 1e3 <= target::TRACKER_STEP_US},
            "filter_ns_per_update": {"target": target::FILTER_NS, "measured": filters.ns_per_update, "met": filters.ns_per_update <= target::FILTER_NS},
            "pipeline_p99_us": {"target": target::PIPELINE_P99_US, "measured": local.latency_us.p99, "met": local.latency_us.p99 <= target::PIPELINE_P99_US},
            "max_fps": {"target": target::MAX_FPS, "measured": max_fps, "met": max_fps >= target::MAX_FPS},
            "remote_p99_us": {"target": target::REMOTE_P99_US, "measured": remote_p99, "met": remote_p99 <= target::REMOTE_P99_US},
            "restart_resume_s": {"target": target::RESUME_S, "measured": slowest, "met": slowest <= target::RESUME_S},
            "pipeline_cpu_percent": {"target": target::PIPELINE_CPU_PERCENT, "measured": pipeline_cpu, "met": pipeline_cpu <= target::PIPELINE_CPU_PERCENT},
            "recorder_cpu_percent": {"target": target::RECORDER_CPU_PERCENT, "measured": recorder_cpu, "met": recorder_cpu <= target::RECORDER_CPU_PERCENT},
            "replay_speedup": {"target": target::REPLAY_SPEEDUP, "measured": replay.speedup, "met": replay.speedup >= target::REPLAY_SPEEDUP},
        },
    });
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// The 50 Hz pipeline with a recorder beside it, in every [`record::VARIANTS`], the default
/// recording replayed: each variant's figures, the default's recorder CPU and its replays.
fn recordings<'a>(
    d: &Durations,
    plan: &dyn Fn(&'a [&'a str], f64, Duration, Duration) -> Plan<'a>,
    id: &str,
    local: &RunFigures,
) -> Result<(serde_json::Map<String, Value>, f64, record::ReplayFigures)> {
    let mut recorder = serde_json::Map::new();
    for (k, variant) in record::VARIANTS.into_iter().enumerate() {
        let r = record::measure(
            &plan(PIPELINE, 50.0, d.warmup, d.remote),
            &format!("{id}_w{k}"),
            variant,
            if k == 0 { d.replays } else { 0 },
        )?;
        let lost: u64 = [
            "frames_lost",
            "poses_lost",
            "measurements_lost",
            "estimates_lost",
        ]
        .iter()
        .map(|c| r.counters[c].as_u64().unwrap_or(0))
        .sum();
        println!(
            "recorder @50 Hz {:<22} (frames {}, {})   cpu {:>5.2} %   file {:>5.2} MB/s   lost {lost}   write failures {}   pipeline p50 {:.0} µs p99 {:.0} µs (without: {:.0}, {:.0})   accounted {}",
            r.variant.label,
            r.variant.frames,
            r.variant.compression,
            r.cpu_percent,
            r.file_mb_per_s,
            r.counters["write_failures"],
            r.pipeline_latency_us.p50,
            r.pipeline_latency_us.p99,
            local.latency_us.p50,
            local.latency_us.p99,
            r.accounted,
        );
        recorder.insert(variant.label.to_owned(), serde_json::to_value(&r)?);
    }
    let recorder_cpu = recorder["default"]["cpu_percent"]
        .as_f64()
        .unwrap_or(f64::NAN);
    println!(
        "recorder cpu (default) {recorder_cpu:.2} % (target ≤ {}: {})",
        target::RECORDER_CPU_PERCENT,
        verdict(recorder_cpu <= target::RECORDER_CPU_PERCENT)
    );
    let replay: record::ReplayFigures =
        serde_json::from_value(recorder["default"]["replay"].clone())
            .context("the default recording's replays")?;
    println!(
        "replay --speed max of the default recording ({:.1} s, {} estimates)   speedup median {:.1}× (runs {:?}; wall {:?} s)   identical {} (target ≥ {}×: {})",
        replay.recorded_span_s,
        replay.estimates,
        replay.speedup,
        replay
            .speedups
            .iter()
            .map(|x| (x * 10.0).round() / 10.0)
            .collect::<Vec<_>>(),
        replay
            .wall_s
            .iter()
            .map(|x| (x * 100.0).round() / 100.0)
            .collect::<Vec<_>>(),
        replay.identical,
        target::REPLAY_SPEEDUP,
        verdict(replay.speedup >= target::REPLAY_SPEEDUP)
    );

    Ok((recorder, recorder_cpu, replay))
}

/// The 50 Hz pipeline with the gateway, watched over Zenoh, then again with a peer flooding the
/// command key over both links: the remote figures and the flood's.
fn remote_and_flood<'a>(
    args: &BenchArgs,
    d: &Durations,
    plan: &dyn Fn(&'a [&'a str], f64, Duration, Duration) -> Plan<'a>,
    id: &str,
) -> Result<(Value, Value)> {
    let watch = |derived: &Derived| remote_watch(derived, d.remote);
    let (with_gateway, remote) = pipeline::measure(
        &plan(REMOTE, 50.0, d.warmup, d.remote),
        &format!("{id}_r"),
        Some(&watch),
    )?;
    let remote = remote.ok_or_else(|| anyhow!("no remote figure"))?;
    let remote_p99 = remote["latency_us"]["p99"].as_f64().unwrap_or(f64::NAN);
    println!(
        "remote (gateway → Zenoh loopback → emtrack watch)   p50 {:.0} µs   p99 {:.0} µs   {} samples (target p99 ≤ {}: {})",
        remote["latency_us"]["p50"].as_f64().unwrap_or(f64::NAN),
        remote_p99,
        remote["latency_us"]["samples"],
        target::REMOTE_P99_US,
        verdict(remote_p99 <= target::REMOTE_P99_US)
    );

    // The same run with a peer flooding the command key over both links.
    let flooder = |derived: &Derived| flood::flood(derived, &args.config, d.remote);
    let (flooded, pushed) = pipeline::measure(
        &plan(REMOTE, 50.0, d.warmup, d.remote),
        &format!("{id}_c"),
        Some(&flooder),
    )?;
    let pushed = pushed.ok_or_else(|| anyhow!("no flood figure"))?;
    let count = |r: &RunFigures, process: &str, name: &str| {
        r.summary["counters"][process][name].as_u64().unwrap_or(0)
    };
    let applied = count(&flooded, "estimator", "commands");
    let cpu = |r: &RunFigures, p: &str| r.processes.get(p).map_or(f64::NAN, |f| f.cpu_percent);
    println!(
        "command flood: {:.0} queries/s unauthenticated + {:.0}/s authenticated for {:.0} s → refused unauthenticated {}, rate-limited {}, applied by the estimator {} ({:.1}/s)",
        pushed["unauthenticated"]["sent_per_s"]
            .as_f64()
            .unwrap_or(f64::NAN),
        pushed["authenticated"]["sent_per_s"]
            .as_f64()
            .unwrap_or(f64::NAN),
        pushed["seconds"].as_f64().unwrap_or(f64::NAN),
        count(&flooded, "gateway", "commands_unauthenticated"),
        count(&flooded, "gateway", "commands_rate_limited"),
        applied,
        applied as f64 / flooded.summary["duration_s"].as_f64().unwrap_or(f64::NAN),
    );
    println!(
        "  estimator under the flood: frame → estimate p50 {:.0} → {:.0} µs, p99 {:.0} → {:.0} µs, {:.1} → {:.1} estimates/s, estimator cpu {:.2} → {:.2} %, gateway cpu {:.2} → {:.2} %",
        with_gateway.latency_us.p50,
        flooded.latency_us.p50,
        with_gateway.latency_us.p99,
        flooded.latency_us.p99,
        with_gateway.estimates_per_s,
        flooded.estimates_per_s,
        cpu(&with_gateway, "estimator"),
        cpu(&flooded, "estimator"),
        cpu(&with_gateway, "gateway"),
        cpu(&flooded, "gateway"),
    );

    let remote = json!({
        "latency_us": remote["latency_us"],
        "rate_hz": remote["rate_hz"],
        "local_latency_us_with_gateway": with_gateway.latency_us,
        "processes": with_gateway.processes,
    });
    let flood = json!({
        "pushed": pushed,
        "commands_unauthenticated": count(&flooded, "gateway", "commands_unauthenticated"),
        "commands_rate_limited": count(&flooded, "gateway", "commands_rate_limited"),
        "commands_applied": applied,
        "run_s": flooded.summary["duration_s"],
        "latency_us_without": with_gateway.latency_us,
        "latency_us_with": flooded.latency_us,
        "estimates_per_s_without": with_gateway.estimates_per_s,
        "estimates_per_s_with": flooded.estimates_per_s,
        "estimates_missed_with": flooded.estimates_missed,
        "accounting_with": flooded.summary["accounting"],
        "processes_without": with_gateway.processes,
        "processes_with": flooded.processes,
    });
    Ok((remote, flood))
}

/// The highest rate of `rates` (ascending) the pipeline sustains, stopping at the first it does
/// not; every rate's figures.
fn max_sustained<'a>(
    plan: impl Fn(f64) -> Plan<'a>,
    rates: &[f64],
    id: &str,
) -> Result<(f64, Vec<Value>)> {
    let mut max_fps = 0.0;
    let mut figures = Vec::new();
    for (k, rate) in rates.iter().enumerate() {
        let (r, _) = pipeline::measure(&plan(*rate), &format!("{id}{k}"), None)?;
        // Sustained: the camera kept its rate, at most 1 frame in 200 of the window went
        // unmeasured, and the whole run's accounting reconciled with at most 1 frame in 200
        // lost (every loss counted by the process that saw it).
        let sustained = r.accounted()
            && r.window_drop_fraction() <= 5e-3
            && r.window_frame_rate() >= 0.97 * rate
            && r.estimates_missed == 0;
        println!(
            "rate {rate:>5.0} Hz   window: {:.0} frames/s, {:.3} % unmeasured   run: {}   p50 {:.0} µs p99 {:.0} µs   {}",
            r.window_frame_rate(),
            100.0 * r.window_drop_fraction(),
            r.accounting_line(),
            r.latency_us.p50,
            r.latency_us.p99,
            if sustained {
                "sustained"
            } else {
                "NOT sustained"
            }
        );
        let mut entry = r.report();
        entry["sustained"] = json!(sustained);
        figures.push(entry);
        if !sustained {
            break;
        }
        max_fps = *rate;
    }
    Ok((max_fps, figures))
}

/// `--load`: the 50 Hz latency and the highest sustained rate while `loops` busy loops run,
/// with the config's real-time settings and without them; beside the idle hop floor.
fn under_load<'a>(
    loops: usize,
    d: &Durations,
    plan: &dyn Fn(&'a [&'a str], f64, Duration, Duration) -> Plan<'a>,
    floor: &emtrack_core::stats::Spread,
    id: &str,
) -> Result<Value> {
    let strip: &dyn Fn(&mut toml::Table) = &load::without_realtime;
    let mut out = serde_json::Map::new();
    for (label, edit) in [("rt", None), ("default", Some(strip))] {
        let with = |mut p: Plan<'a>| {
            p.edit = edit;
            p
        };
        // Bounded: the longest these measurements can take, and a margin.
        let bound = Duration::from_secs(300);
        let busy = load::BusyLoops::start(loops, bound)?;
        let (latency, _) = pipeline::measure(
            &with(plan(PIPELINE, 50.0, d.warmup, d.pipeline)),
            &format!("{id}{label}"),
            None,
        )?;
        println!("under load ({loops} busy loops), {label} scheduling:");
        print_run("  pipeline @50 Hz", &latency);
        let (max_fps, rates) = max_sustained(
            |rate| with(plan(PIPELINE, rate, d.warmup / 2, d.fps_window)),
            d.rates,
            &format!("{id}{label}f"),
        )?;
        let figures = busy.stop();
        println!(
            "  {label}: p99 {:.0} µs ({:.2} × the idle hop floor's p99 {:.0} µs), max sustained {max_fps:.0} frames/s; the busy loops used {:.2} cores over {:.0} s",
            latency.latency_us.p99,
            latency.latency_us.p99 / floor.p99,
            floor.p99,
            figures.cores_used,
            figures.wall_s
        );
        let mut pipeline = latency.report();
        pipeline["max_fps"] = json!(max_fps);
        pipeline["rates"] = json!(rates);
        out.insert(
            label.to_owned(),
            json!({ "pipeline": pipeline, "busy_loops": figures }),
        );
    }
    let rt_p99 = out["rt"]["pipeline"]["latency_us"]["p99"]
        .as_f64()
        .unwrap_or(f64::NAN);
    let rt_fps = out["rt"]["pipeline"]["max_fps"].as_f64().unwrap_or(0.0);
    let ratio = rt_p99 / floor.p99;
    println!(
        "under load, real-time: p99 / idle hop floor p99 {ratio:.2} (target ≤ {}: {}), max sustained {rt_fps:.0} frames/s (target ≥ {}: {}); without real-time: p99 {:.0} µs, max {:.0} frames/s",
        target::LOADED_P99_OVER_FLOOR,
        verdict(ratio <= target::LOADED_P99_OVER_FLOOR),
        target::MAX_FPS,
        verdict(rt_fps >= target::MAX_FPS),
        out["default"]["pipeline"]["latency_us"]["p99"]
            .as_f64()
            .unwrap_or(f64::NAN),
        out["default"]["pipeline"]["max_fps"]
            .as_f64()
            .unwrap_or(0.0),
    );
    out.insert("loops".into(), json!(loops));
    out.insert("idle_hop_floor_us".into(), json!(floor));
    out.insert(
        "targets".into(),
        json!({
            "rt_p99_over_idle_hop_floor_p99": {"target": target::LOADED_P99_OVER_FLOOR, "measured": ratio, "met": ratio <= target::LOADED_P99_OVER_FLOOR},
            "rt_max_fps": {"target": target::MAX_FPS, "measured": rt_fps, "met": rt_fps >= target::MAX_FPS},
        }),
    );
    Ok(Value::Object(out))
}

fn print_run(label: &str, r: &RunFigures) {
    let l = &r.latency_us;
    println!(
        "{label}   frame → estimate p50 {:.0} µs  p90 {:.0}  p99 {:.0}  max {:.0}  ({} samples; in pipeline p50 {:.0} µs, last hop p50 {:.0} µs)",
        l.p50, l.p90, l.p99, l.max, l.samples, r.in_pipeline_us.p50, r.last_hop_us.p50
    );
    for (name, p) in &r.processes {
        println!(
            "  {name:<10} cpu {:>5.2} %   rss {:>6} kB (shm {:>5} kB)   growth over {:.0} s: private {:+} kB, shm {:+} kB",
            p.cpu_percent,
            p.rss_kb,
            p.rss_shmem_kb,
            r.window_s,
            p.private_growth_kb,
            p.shmem_growth_kb
        );
    }
    println!(
        "  cpu total {:.2} %   /dev/shm {:.1} MB   {}",
        r.processes.values().map(|p| p.cpu_percent).sum::<f64>(),
        r.shm_bytes as f64 / 1e6,
        r.accounting_line(),
    );
}

/// `emtrack watch --latency` against the bench's gateway for `window`: a separate process, so
/// the figure includes a real Zenoh client's receive path.
fn remote_watch(derived: &Derived, window: Duration) -> Result<Value> {
    let (vehicle, endpoint) = derived
        .gateway
        .as_ref()
        .ok_or_else(|| anyhow!("no gateway in the remote run"))?;
    let out = Command::new(std::env::current_exe()?)
        .args(["watch", "--connect", endpoint, "--latency", "--seconds"])
        .arg(
            window
                .saturating_sub(Duration::from_millis(500))
                .as_secs_f64()
                .to_string(),
        )
        .arg("--key")
        .arg(format!("emtrack/{vehicle}/*/estimate"))
        .env("RUST_LOG", "warn,zenoh=error")
        .output()
        .context("starting emtrack watch")?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().unwrap_or("");
    let value: Value = serde_json::from_str(last).map_err(|_| {
        anyhow!(
            "emtrack watch ({}) printed no summary; it said:\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        )
    })?;
    Ok(value)
}

/// What this machine is: the figures mean nothing without it.
fn machine() -> Value {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map(|m| m.trim().to_owned());
    json!({
        "cpu": model,
        "cores": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "kernel": std::fs::read_to_string("/proc/sys/kernel/osrelease").ok().map(|s| s.trim().to_owned()),
    })
}

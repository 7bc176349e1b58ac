//! The recorder's cost: the 50 Hz pipeline run again with a recorder process beside it, as
//! `emtrack run --record` adds one (started first, `nice 10`), in each of the configurations a
//! deployment chooses between. The recorder's CPU is its own process's, over the window; the
//! pipeline's latency beside it shows whether recording slowed the frame path (it must not:
//! the recorder is only a subscriber). The default configuration's recording is then
//! replayed (`emtrack replay --speed max`, a child process like any user's): how many times
//! faster than the flight it runs, and whether it reproduced the recorded estimates.

use anyhow::{Context, Result, anyhow};
use serde::Serialize;

use super::pipeline::{self, Plan, RunFigures, Scratch};
use emtrack_core::stats::Spread;

/// One recorder configuration the bench measures.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Variant {
    /// Name in the output and the JSON.
    pub label: &'static str,
    /// `frames`: every frame's pixels natively (what a replay needs).
    pub frames: bool,
    /// `compression`: `zstd` or `none`.
    pub compression: &'static str,
}

/// The default first (`emtrack run --record`): the target applies to it.
pub const VARIANTS: [Variant; 4] = [
    Variant {
        label: "default",
        frames: true,
        compression: "zstd",
    },
    Variant {
        label: "uncompressed",
        frames: true,
        compression: "none",
    },
    Variant {
        label: "view_only",
        frames: false,
        compression: "zstd",
    },
    Variant {
        label: "view_only_uncompressed",
        frames: false,
        compression: "none",
    },
];

/// What a recorded run measured.
#[derive(Debug, Clone, Serialize)]
pub struct RecordFigures {
    /// The configuration.
    pub variant: Variant,
    /// The recorder's CPU over the window, % of one core.
    pub cpu_percent: f64,
    /// The file's size over the whole run's length, MB/s.
    pub file_mb_per_s: f64,
    /// The file's size, bytes.
    pub file_bytes: u64,
    /// The recorder's own counts (`messages`, each `*_lost`, `write_failures`, ...).
    pub counters: serde_json::Value,
    /// Frame publish → estimate received by the bench, with the recorder running, µs.
    pub pipeline_latency_us: Spread,
    /// The whole run's frame accounting reconciled with at most 1 in 200 frames lost.
    pub accounted: bool,
    /// The recording replayed, if asked for.
    pub replay: Option<ReplayFigures>,
}

/// Replays of a bench recording at speed max.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct ReplayFigures {
    /// Median of `speedups`: the recording's span over the replay's work (its first frame
    /// published to its last estimate published).
    pub speedup: f64,
    /// Each replay's.
    pub speedups: Vec<f64>,
    /// Each replay's wall time, command start to exit (process start-ups, the camera's
    /// reading of the file and the ordered stop included), s.
    pub wall_s: Vec<f64>,
    /// The recording's span, s.
    pub recorded_span_s: f64,
    /// Estimates answering a measurement in the recording.
    pub estimates: u64,
    /// Every replay reproduced every one of them bit for bit.
    pub identical: bool,
}

/// Runs `plan` with a recorder in `variant`'s configuration and measures it; then replays the
/// recording `replays` times.
pub fn measure(
    plan: &Plan<'_>,
    id: &str,
    variant: Variant,
    replays: usize,
) -> Result<RecordFigures> {
    let dir = Scratch(std::env::temp_dir().join(format!("emtrack_bench_{id}_recording")));
    std::fs::create_dir_all(&dir.0).with_context(|| format!("creating {}", dir.0.display()))?;
    let file = dir.0.join("bench.mcap");
    let add_recorder = |config: &mut toml::Table| add(config, &file, variant);
    let plan = Plan {
        edit: Some(&add_recorder),
        ..*plan
    };
    let (run, _) = pipeline::measure(&plan, id, None)?;
    let mut figures = figures(&run, &file, variant)?;
    if replays > 0 {
        figures.replay = Some(replay(&file, plan.base, &dir.0, id, replays)?);
    }
    Ok(figures)
}

/// `emtrack replay FILE --speed max --config BASE`, `runs` times, each on a prefix of its own.
fn replay(
    file: &std::path::Path,
    base: &std::path::Path,
    dir: &std::path::Path,
    id: &str,
    runs: usize,
) -> Result<ReplayFigures> {
    let exe = std::env::current_exe().context("the bench's own executable")?;
    let mut out = ReplayFigures {
        speedup: 0.0,
        speedups: Vec::new(),
        wall_s: Vec::new(),
        recorded_span_s: 0.0,
        estimates: 0,
        identical: true,
    };
    for k in 0..runs {
        let summary = dir.join(format!("replay{k}.json"));
        let started = std::time::Instant::now();
        let done = std::process::Command::new(&exe)
            .arg("replay")
            .arg(file)
            .args(["--speed", "max", "--config"])
            .arg(base)
            .arg("--summary")
            .arg(&summary)
            .arg("--iceoryx2-prefix")
            .arg(format!("emtrack_bench_{id}_replay{k}_"))
            .stdin(std::process::Stdio::null())
            .output()
            .context("starting emtrack replay")?;
        let wall = started.elapsed().as_secs_f64();
        if !done.status.success() {
            let err = String::from_utf8_lossy(&done.stderr);
            let tail: Vec<&str> = err.lines().rev().take(5).collect();
            anyhow::bail!(
                "emtrack replay {}: {}: {}",
                file.display(),
                done.status,
                tail.join(" | ")
            );
        }
        let s: serde_json::Value = serde_json::from_slice(
            &std::fs::read(&summary).with_context(|| format!("reading {}", summary.display()))?,
        )?;
        let r = &s["replay"];
        let e = &r["estimates"];
        out.speedups.push(r["speedup"].as_f64().unwrap_or(0.0));
        out.wall_s.push(wall);
        out.recorded_span_s = r["recorded_span_s"].as_f64().unwrap_or(0.0);
        out.estimates = e["recorded"].as_u64().unwrap_or(0);
        out.identical &= out.estimates > 0 && e["identical"] == e["recorded"];
    }
    out.speedup = emtrack_core::stats::median(&out.speedups);
    Ok(out)
}

fn figures(run: &RunFigures, file: &std::path::Path, variant: Variant) -> Result<RecordFigures> {
    let cpu_percent = run
        .processes
        .get("recorder")
        .map(|p| p.cpu_percent)
        .ok_or_else(|| anyhow!("the recorded run has no recorder process"))?;
    let file_bytes = std::fs::metadata(file)
        .with_context(|| format!("the recording {}", file.display()))?
        .len();
    let duration_s = run.summary["duration_s"].as_f64().unwrap_or(f64::NAN);
    Ok(RecordFigures {
        variant,
        cpu_percent,
        file_mb_per_s: file_bytes as f64 / 1e6 / duration_s,
        file_bytes,
        counters: run.summary["counters"]["recorder"].clone(),
        pipeline_latency_us: run.latency_us,
        accounted: run.accounted(),
        replay: None,
    })
}

/// Adds the recorder `[[process]]` to a bench run config, first in the start order.
fn add(config: &mut toml::Table, file: &std::path::Path, variant: Variant) {
    let run = config.get("run").and_then(|r| r.as_table());
    let name = |key: &str, default: &str| {
        run.and_then(|r| r.get(key))
            .and_then(|v| v.as_str())
            .unwrap_or(default)
            .to_owned()
    };
    let mut recorder = toml::Table::new();
    recorder.insert("path".into(), file.display().to_string().into());
    recorder.insert("sensor".into(), name("sensor", "cam0").into());
    recorder.insert("target".into(), name("target", "target0").into());
    recorder.insert("frames".into(), variant.frames.into());
    recorder.insert("compression".into(), variant.compression.into());
    let camera_info = emtrack_supervisor::harness::process_table(config, "camera")
        .and_then(|c| c.get("config"))
        .and_then(|c| c.get("camera_info"))
        .cloned();
    if let Some(c) = camera_info {
        recorder.insert("camera_info".into(), c);
    }
    let mut process = toml::Table::new();
    process.insert("name".into(), "recorder".into());
    process.insert("executable".into(), "emtrack-recorder".into());
    process.insert("nice".into(), 10.into());
    process.insert("config".into(), recorder.into());
    if let Some(list) = config.get_mut("process").and_then(|p| p.as_array_mut()) {
        list.insert(0, process.into());
    }
}

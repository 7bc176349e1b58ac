//! `emtrack replay FILE.mcap`: a recorded flight through the real detector and estimator again.
//!
//! The run config is the one the flight was recorded with (kept in the recording) or
//! `--config`. From it the replay keeps the frame path (every process but the camera, the
//! vehicle, the planner, the gateway and a recorder), replaces the camera by one replaying the
//! recording (`source = "recording"`, services/camera/src/recording.rs: the recorded poses and
//! frames in the order the recorded estimator consumed them, each frame waiting for the
//! previous one's estimate), and adds a recorder of its own (no frames) that keeps what the
//! replay's estimator made. The camera ends the run when the recording ends.
//!
//! The summary is `emtrack run`'s with a `replay` section: the replayed estimates compared with
//! the recorded ones, field by field and bit for bit (`identical`), a digest of the replayed
//! estimates (two replays with one config give one digest), and the speed-up over the
//! recording's own time (its work, first frame to last estimate, by the processes' stamps; the
//! command's wall time beside it).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use emtrack_msgs::Estimate;
use emtrack_msgs::counters::recorder::Recorder;
use emtrack_supervisor::RunConfig;
use serde::Serialize;

use crate::execute::{Launch, execute};
use crate::recorder::add_recorder;
use crate::{TempFile, registry};

/// What `emtrack replay` was asked.
#[derive(Debug, Clone)]
pub struct Request {
    /// The recording (`emtrack run --record FILE.mcap`, with its native frames).
    pub file: PathBuf,
    /// Run config to replay with (default: the one the flight was recorded with).
    pub config: Option<PathBuf>,
    /// `max`, or a factor of real time.
    pub speed: String,
    /// Where the summary goes.
    pub summary: Option<PathBuf>,
    /// How long each frame waits for its estimate, ms.
    pub wait_ms: u64,
    /// Where the replay's own recording is kept (default: a temporary file).
    pub record: Option<PathBuf>,
    /// How the run is launched (prefix, namespace, events, verbosity; no duration).
    pub launch: Launch,
}

/// Executables the replay leaves out: the recording stands in for the vehicle's poses, the
/// planner's commands would go nowhere, the gateway would serve the outside, and the replay
/// brings its own recorder.
const LEFT_OUT: [&str; 4] = [
    registry::VEHICLE,
    registry::PLANNER,
    registry::GATEWAY,
    registry::RECORDER,
];

/// The `speed` of the replay's camera, checked.
fn speed(text: &str) -> Result<toml::Value> {
    if text == "max" {
        return Ok("max".into());
    }
    match text.parse::<f64>() {
        Ok(f) if f.is_finite() && f > 0.0 => Ok(f.into()),
        _ => bail!("--speed {text}: `max` or a factor > 0 (1 is real time)"),
    }
}

/// The run config to replay with: `--config`, or the recording's own, resolved against the
/// directory it was flown from.
fn config_of(args: &Request) -> Result<(RunConfig, PathBuf)> {
    if let Some(path) = &args.config {
        return Ok((RunConfig::load(path)?, path.clone()));
    }
    let recorded = emtrack_flight::run_config(&args.file)?.with_context(|| {
        format!(
            "{} holds no run config (recorded before emtrack kept it, or by a recorder \
             without `run_config`): pass --config",
            args.file.display()
        )
    })?;
    let config = RunConfig::parse(recorded.toml, &recorded.path).with_context(|| {
        format!(
            "the run config the flight was recorded with ({}): pass --config if its \
             directory is not on this computer",
            recorded.path.display()
        )
    })?;
    Ok((config, recorded.path))
}

/// Replaces the camera by the recording's, and leaves out what a replay does not run.
fn derive(config: &mut RunConfig, file: &Path, speed: toml::Value, wait_ms: u64) -> Result<()> {
    let camera = config.run.camera.clone();
    config.processes.retain(|p| {
        p.name == camera || registry::service(&p.executable).is_none_or(|s| !LEFT_OUT.contains(&s))
    });
    let Some(spec) = config.processes.iter_mut().find(|p| p.name == camera) else {
        bail!(
            "the run config has no camera process `{camera}` (`run.camera`) to replace with \
             the recording"
        );
    };
    let mut recording = toml::Table::new();
    recording.insert(
        "path".into(),
        std::path::absolute(file)?
            .to_string_lossy()
            .into_owned()
            .into(),
    );
    recording.insert("speed".into(), speed);
    recording.insert("wait_ms".into(), i64::try_from(wait_ms)?.into());
    recording.insert("target".into(), config.run.target.clone().into());
    let mut table = toml::Table::new();
    for key in ["sensor", "camera_info"] {
        if let Some(v) = spec.config.get(key) {
            table.insert(key.into(), v.clone());
        }
    }
    table.insert("source".into(), "recording".into());
    table.insert("recording".into(), recording.into());
    spec.config = table;
    spec.executable = registry::CAMERA.into();
    spec.args.clear();
    // Restarted, it would replay the flight from the start again.
    spec.restart = false;
    spec.ends_run = true;
    Ok(())
}

/// The fields of an estimate a replay must reproduce: everything but the counters and the
/// clock (`seq`, `measurement_seq`: the replay numbers frames from 0 and skips what the
/// recorded estimator never saw; `publish_ns`, `frame_publish_ns`: this run's clock).
fn reproduced(e: &Estimate) -> Estimate {
    Estimate {
        seq: 0,
        measurement_seq: 0,
        publish_ns: 0,
        frame_publish_ns: 0,
        ..*e
    }
}

/// Estimates answering a measurement (a coast depends on wall time, not on the flight).
fn answering(estimates: &[Estimate]) -> Vec<Estimate> {
    estimates
        .iter()
        .filter(|e| e.measurement_seq != u64::MAX)
        .map(reproduced)
        .collect()
}

/// 64-bit FNV-1a over the reproduced bytes of `estimates`, as hex.
fn digest(estimates: &[Estimate]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for e in estimates {
        for b in bytemuck::bytes_of(e) {
            h = (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// The replayed estimates against the recorded ones.
#[derive(Debug, Serialize, PartialEq)]
pub struct Comparison {
    /// Estimates answering a measurement in the recording.
    pub recorded: usize,
    /// In the replay.
    pub replayed: usize,
    /// Pairs compared, in order (the shorter of the two).
    pub compared: usize,
    /// Of which bit-identical in every reproduced field.
    pub identical: usize,
    /// The first pair that differs: its index and recorded stamp, and which fields.
    pub first_difference: Option<Difference>,
    /// Largest distance between paired positions (both with a state), m.
    pub max_position_difference_m: f64,
    /// [`digest`] of the replayed estimates.
    pub digest: String,
}

/// Where a replay first departs from the recording.
#[derive(Debug, Serialize, PartialEq)]
pub struct Difference {
    /// Index among the estimates answering a measurement.
    pub index: usize,
    /// The recorded estimate's stamp, ns.
    pub stamp_ns: u64,
    /// The fields that differ.
    pub fields: Vec<&'static str>,
}

fn differing_fields(a: &Estimate, b: &Estimate) -> Vec<&'static str> {
    let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    let checks: [(&'static str, bool); 12] = [
        ("status", a.status == b.status),
        ("stamp_ns", a.stamp_ns == b.stamp_ns),
        ("position", bits(&a.position) == bits(&b.position)),
        ("velocity", bits(&a.velocity) == bits(&b.velocity)),
        (
            "sqrt_power",
            a.sqrt_power.to_bits() == b.sqrt_power.to_bits(),
        ),
        ("covariance", bits(&a.covariance) == bits(&b.covariance)),
        ("nis", a.nis.to_bits() == b.nis.to_bits()),
        (
            "observability",
            a.observability.to_bits() == b.observability.to_bits(),
        ),
        ("nis_dof", a.nis_dof == b.nis_dof),
        ("update", a.update == b.update),
        ("flags", a.flags == b.flags),
        ("filter", a.filter == b.filter),
    ];
    checks
        .into_iter()
        .filter(|(_, same)| !same)
        .map(|(name, _)| name)
        .collect()
}

/// Compares the estimates answering a measurement, in order.
pub fn compare(recorded: &[Estimate], replayed: &[Estimate]) -> Comparison {
    let (a, b) = (answering(recorded), answering(replayed));
    let mut c = Comparison {
        recorded: a.len(),
        replayed: b.len(),
        compared: a.len().min(b.len()),
        identical: 0,
        first_difference: None,
        max_position_difference_m: 0.0,
        digest: digest(&b),
    };
    for (index, (x, y)) in a.iter().zip(&b).enumerate() {
        let fields = differing_fields(x, y);
        if fields.is_empty() {
            c.identical += 1;
        } else if c.first_difference.is_none() {
            c.first_difference = Some(Difference {
                index,
                stamp_ns: x.stamp_ns,
                fields,
            });
        }
        let has = emtrack_msgs::estimate_flags::HAS_STATE;
        if x.has(has) && y.has(has) {
            let d = (0..3)
                .map(|k| (x.position[k] - y.position[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            c.max_position_difference_m = c.max_position_difference_m.max(d);
        }
    }
    c
}

/// First frame published to last estimate published among `estimates` answering a frame, s
/// (0 without two of them).
fn processing_s(estimates: &[Estimate]) -> f64 {
    let answering = || {
        estimates
            .iter()
            .filter(|e| e.measurement_seq != u64::MAX && e.frame_publish_ns > 0)
    };
    let first = answering().map(|e| e.frame_publish_ns).min();
    let last = answering().map(|e| e.publish_ns).max();
    match (first, last) {
        (Some(a), Some(b)) if b > a => (b - a) as f64 * 1e-9,
        _ => 0.0,
    }
}

/// The `replay` section of the summary.
#[derive(Debug, Serialize)]
struct ReplaySection {
    recording: PathBuf,
    config: PathBuf,
    speed: String,
    /// The recording's span: its first to its last estimate answering a measurement, s.
    recorded_span_s: f64,
    /// The replay's work: its first frame published to its last estimate published, by the
    /// processes' own stamps (`frame_publish_ns`, `publish_ns`), s.
    processing_s: f64,
    /// `recorded_span_s / processing_s`: times faster than the flight.
    speedup: f64,
    /// The whole command, process start-ups, the camera's reading of the file and the ordered
    /// stop included, s.
    wall_s: f64,
    /// Whether the recording held the estimator's consumption record (without it the frames
    /// go by their stamps, and the estimates need not reproduce).
    consumption_recorded: bool,
    /// The replay's own recorder lost nothing: every replayed estimate was compared.
    complete: bool,
    estimates: Comparison,
}

/// Runs `emtrack replay`.
pub fn replay(args: &Request) -> Result<()> {
    let started = std::time::Instant::now();
    let speed_value = speed(&args.speed)?;
    // Replayable (MCAP, with frames) before anything starts; read whole only after the run,
    // for the comparison (the camera reads it for the replay).
    emtrack_flight::first_frame(&args.file)?;
    let (mut config, config_path) = config_of(args)?;
    crate::check::check_tables(&config, &config_path)?;
    derive(&mut config, &args.file, speed_value, args.wait_ms)?;
    let (out, _temporary) = match &args.record {
        Some(p) => (p.clone(), None),
        None => {
            let p =
                std::env::temp_dir().join(format!("emtrack-replay-{}.mcap", std::process::id()));
            let _ = std::fs::remove_file(&p);
            // Removed when the replay is done with it.
            (p.clone(), Some(TempFile(p)))
        }
    };
    let mut settings = toml::Table::new();
    settings.insert("frames".into(), false.into());
    settings.insert("image_decimation".into(), 0.into());
    // Plain chunks: a fifth of zstd's CPU, on cores the replayed pipeline is using.
    settings.insert("compression".into(), "none".into());
    add_recorder(&mut config, &out, settings)?;
    let launch = Launch {
        duration: None,
        ..args.launch.clone()
    };
    let summary = execute(config, &launch)?;
    let recorded = emtrack_flight::read(&args.file)?;
    let replayed = emtrack_flight::read(&out)
        .with_context(|| format!("the replay's recording {}", out.display()))?;
    // What the replay's own recorder lost of the replayed estimates (its own counts).
    let recorder = summary
        .counters
        .get(crate::recorder::RECORDER_PROCESS)
        .map(Recorder::read)
        .transpose()
        .map_err(|m| anyhow::anyhow!("the replay's recorder publishes {m}"))?
        .unwrap_or_default();
    let lost = recorder.estimates_lost + recorder.estimator_inputs_lost;
    let stamps: Vec<u64> = answering(&recorded.estimates)
        .iter()
        .map(|e| e.stamp_ns)
        .collect();
    let span_ns = stamps.iter().max().unwrap_or(&0) - stamps.iter().min().unwrap_or(&0);
    let processing_s = processing_s(&replayed.estimates);
    let section = ReplaySection {
        recording: args.file.clone(),
        config: config_path,
        speed: args.speed.clone(),
        recorded_span_s: span_ns as f64 * 1e-9,
        processing_s,
        speedup: if processing_s > 0.0 {
            span_ns as f64 * 1e-9 / processing_s
        } else {
            0.0
        },
        wall_s: started.elapsed().as_secs_f64(),
        consumption_recorded: !recorded.inputs.is_empty(),
        complete: lost == 0 && replayed.truncated.is_none(),
        estimates: compare(&recorded.estimates, &replayed.estimates),
    };
    let e = &section.estimates;
    eprintln!(
        "replay: {} of {} estimates bit-identical to the recording ({} replayed), {:.1}× real \
         time ({:.2} s for {:.2} s of flight; {:.2} s with start-up and stop)",
        e.identical,
        e.recorded,
        e.replayed,
        section.speedup,
        section.processing_s,
        section.recorded_span_s,
        section.wall_s
    );
    let mut extra = serde_json::Map::new();
    extra.insert("replay".into(), serde_json::to_value(&section)?);
    crate::summary::finish(&summary, extra, args.summary.as_deref(), args.launch.events)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate(seq: u64, x: f64) -> Estimate {
        let mut e: Estimate = bytemuck::Zeroable::zeroed();
        e.version = emtrack_msgs::VERSION;
        e.seq = seq;
        e.measurement_seq = seq;
        e.stamp_ns = seq * 20_000_000;
        e.position = [x, 1.0, 2.0];
        e.flags = emtrack_msgs::estimate_flags::HAS_STATE;
        e
    }

    #[test]
    fn a_replay_is_compared_bit_for_bit_but_not_on_its_clock_or_counters() {
        let recorded: Vec<_> = (0..5).map(|i| estimate(i, i as f64)).collect();
        let mut replayed: Vec<_> = recorded
            .iter()
            .map(|e| Estimate {
                seq: e.seq + 7,
                measurement_seq: e.measurement_seq + 3,
                publish_ns: 99,
                frame_publish_ns: 98,
                ..*e
            })
            .collect();
        let same = compare(&recorded, &replayed);
        assert_eq!((same.compared, same.identical), (5, 5));
        assert_eq!(same.first_difference, None);
        assert_eq!(same.digest, compare(&replayed, &recorded).digest);
        // One ulp in one coordinate is a difference, and so is a status.
        replayed[3].position[0] = f64::from_bits(replayed[3].position[0].to_bits() + 1);
        replayed[4].status = 2;
        let c = compare(&recorded, &replayed);
        assert_eq!(c.identical, 3);
        assert_eq!(
            c.first_difference,
            Some(Difference {
                index: 3,
                stamp_ns: 60_000_000,
                fields: vec!["position"],
            })
        );
        assert!(c.max_position_difference_m > 0.0 && c.max_position_difference_m < 1e-12);
        assert_ne!(c.digest, same.digest);
    }

    #[test]
    fn coasts_are_not_compared_and_lengths_may_differ() {
        let mut recorded: Vec<_> = (0..4).map(|i| estimate(i, 0.0)).collect();
        recorded.insert(
            2,
            Estimate {
                measurement_seq: u64::MAX,
                ..estimate(9, 5.0)
            },
        );
        let replayed: Vec<_> = (0..3).map(|i| estimate(i, 0.0)).collect();
        let c = compare(&recorded, &replayed);
        assert_eq!(
            (c.recorded, c.replayed, c.compared, c.identical),
            (4, 3, 3, 3)
        );
    }

    #[test]
    fn processing_time_runs_from_the_first_frame_to_the_last_estimate() {
        let at = |frame: u64, publish: u64| Estimate {
            frame_publish_ns: frame,
            publish_ns: publish,
            ..estimate(0, 0.0)
        };
        let coast = Estimate {
            measurement_seq: u64::MAX,
            ..at(0, 9_000_000_000)
        };
        let s = processing_s(&[
            at(1_000_000_000, 1_100_000_000),
            coast,
            at(1_500_000_000, 3_000_000_000),
        ]);
        assert!((s - 2.0).abs() < 1e-12, "{s}");
        assert_eq!(processing_s(&[coast]), 0.0);
    }

    #[test]
    fn speed_is_max_or_a_positive_factor() {
        assert_eq!(speed("max").ok(), Some("max".into()));
        assert_eq!(speed("2").ok(), Some(2.0.into()));
        for bad in ["0", "-1", "fast", "inf", "NaN"] {
            assert!(speed(bad).is_err(), "{bad}");
        }
    }
}

//! `emtrack sim --scenario clean|clutter|crossing|sun`: scenes with several lights, every run through
//! the multi-target tracker and through today's brightest-spot front end.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result, bail};
use emtrack_sim::scene::{SceneConfig, Source};
use emtrack_sim::scene_study::{
    FrontEndSummary, SceneStudyConfig, SceneStudyReport, record_run, study,
};
use serde_json::json;

use super::{SimArgs, progress_bar, write_report};

/// Whether `name` is a scene of this module.
pub fn is_scene(name: &str) -> bool {
    SceneConfig::NAMES.contains(&name)
}

/// Runs the scene study of `args.scenario`.
pub fn run(args: &SimArgs) -> Result<()> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let mut scene = SceneConfig::named(&args.scenario)?;
    if let Some(glints) = args.glints {
        scene.glints.per_frame = glints;
        scene = scene.validated()?;
    }
    let mut config = SceneStudyConfig::new(scene, args.runs, args.seed);
    config.threads = args.threads;
    let bar = progress_bar(args.runs as u64);
    let started = std::time::Instant::now();
    let report = study(&config, &|| bar.inc(1))?;
    bar.finish_and_clear();
    tracing::info!(
        runs = args.runs,
        elapsed_s = started.elapsed().as_secs_f64(),
        "scene Monte Carlo done"
    );
    print(&report);
    write_report(args.json.as_deref(), &report)?;
    if let Some(path) = &args.frames {
        write_frames(path, &config).with_context(|| format!("writing {}", path.display()))?;
        tracing::info!(path = %path.display(), "wrote the frames");
    }
    Ok(())
}

/// Every run's frames as JSON lines, then a line with that run's figures of the multi-target
/// tracker (its GOSPA parts, to set beside an outside tracker's on the same frames).
fn write_frames(path: &Path, config: &SceneStudyConfig) -> Result<()> {
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    let v = |p: &emtrack_core::geometry::Vec3| [p.x, p.y, p.z];
    for run in 0..config.runs {
        let (records, figures) = record_run(config, run)?;
        for (k, r) in records.iter().enumerate() {
            let f = &r.frame;
            let candidates: Vec<_> = f
                .candidates
                .iter()
                .map(|c| {
                    let m = &c.candidate.measurement;
                    json!({
                        "bearing": v(&m.bearing),
                        "strength": m.strength,
                        "extended": c.candidate.extended,
                        "source": match c.source {
                            Source::Light(i) => format!("light {i}"),
                            Source::Glint => "glint".into(),
                            Source::Sun => "sun".into(),
                        },
                    })
                })
                .collect();
            let line = json!({
                "run": run,
                "frame": k,
                "stamp_ns": f.stamp_ns,
                "sensor": v(&f.sensor),
                "candidates": candidates,
                "truth": f.truth.iter().map(|t| t.as_ref().map(v)).collect::<Vec<_>>(),
                "tracks": r.tracks.iter().map(|(id, p)| json!([id.0, p.x, p.y, p.z])).collect::<Vec<_>>(),
            });
            writeln!(out, "{line}")?;
        }
        let s = &figures.score;
        writeln!(
            out,
            "{}",
            json!({"run": run, "emtrack": {
                "gospa_mean": s.gospa_mean,
                "localisation_mean": s.localisation_mean,
                "missed_mean": s.missed_mean,
                "false_mean": s.false_mean,
            }})
        )?;
    }
    out.flush()?;
    Ok(())
}

fn print(r: &SceneStudyReport) {
    println!(
        "scene {}, {} runs, seed {}, {} frames a run; lights: {}; GOSPA c = {} m, p = {}",
        r.scene,
        r.runs,
        r.seed,
        r.frames_per_run,
        r.lights.join(", "),
        r.gospa.c,
        r.gospa.p
    );
    println!(
        "{:<16} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "front end",
        "chosen",
        "worst",
        "held",
        "GOSPA",
        "false/run",
        "no swap",
        "breaks",
        "all trk",
        "final m"
    );
    for (name, s) in [
        ("all candidates", &r.all_candidates),
        ("brightest only", &r.brightest),
    ] {
        row(name, s);
    }
    let times = |s: &FrontEndSummary| {
        r.lights
            .iter()
            .zip(&s.time_to_track_s)
            .map(|(l, t)| match t {
                Some(t) => format!("{l} {t:.2} s"),
                None => format!("{l} never"),
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!(
        "time to a track: all candidates: {}; brightest only: {}",
        times(&r.all_candidates),
        times(&r.brightest)
    );
    let c = &r.counters;
    println!(
        "candidates {}: associated {}, initiated {}, beside a track {}, extended {}, invalid {}, track capacity {}; tracks started {}, confirmed {}",
        c.candidates,
        c.associated,
        c.initiated,
        c.beside_track,
        c.extended,
        c.invalid_candidates,
        c.track_capacity,
        c.tracks_started,
        c.tracks_confirmed
    );
}

fn row(name: &str, s: &FrontEndSummary) {
    let figure = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.4}"));
    println!(
        "{:<16} {:>8} {:>8} {:>8} {:>8.3} {:>9.2} {:>8.2} {:>8.2} {:>8.2} {:>8}",
        name,
        figure(s.chosen_is_pursued),
        figure(s.chosen_is_pursued_worst_run),
        figure(s.pursued_held),
        s.gospa_mean,
        s.false_tracks_per_run,
        s.runs_without_swap,
        s.breaks_per_run,
        s.runs_all_tracked,
        s.final_error_m
            .map_or_else(|| "-".to_owned(), |e| format!("{e:.3}"))
    );
}

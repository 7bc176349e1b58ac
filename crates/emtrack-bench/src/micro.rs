//! In-process timings: the detector against its same-run memory floor, every estimator's
//! predict + update, and the multi-target tracker's frame step. Each figure is the median over many batches of the time per iteration; the
//! detector and its floor are timed in alternating batches so that a noisy neighbour (this is a
//! 2-core machine) hits both alike and their ratio stays meaningful.

use std::hint::black_box;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use emtrack_core::filter::fixture::{FRAME_NS, converged_prior, measurement};
use emtrack_core::filter::{FilterKind, FilterOptions, new_estimator};
use emtrack_detect::{
    CandidateConfig, CandidateDetector, Candidates, DetectorConfig, Frame, benchmark_frame,
    benchmark_scene, detect,
};
use emtrack_multitarget::{Candidate, Frame as TrackerFrame, MultiTargetTracker};
use emtrack_sim::scene::{Light, LightPath, SceneConfig, SceneRun};
use emtrack_sim::scene_study::SceneStudyConfig;
use serde::Serialize;

use emtrack_core::stats::median;

/// Iterations per batch so that a batch takes about `batch`: timer overhead stays negligible.
fn calibrate(f: &mut impl FnMut(), batch: Duration) -> u64 {
    let mut n = 1u64;
    loop {
        let t = Instant::now();
        for _ in 0..n {
            f();
        }
        let elapsed = t.elapsed();
        if elapsed >= batch / 4 || n >= 1 << 30 {
            let per = elapsed.as_secs_f64() / n as f64;
            return ((batch.as_secs_f64() / per.max(1e-12)) as u64).max(1);
        }
        n *= 4;
    }
}

/// Time per iteration of one batch of `n`, ns.
fn batch_ns(f: &mut impl FnMut(), n: u64) -> f64 {
    let t = Instant::now();
    for _ in 0..n {
        f();
    }
    t.elapsed().as_nanos() as f64 / n as f64
}

/// Per-iteration times of `cases`, ns, in batches of about 2 ms each (every case calibrated on
/// its own) taken in turn until `budget` has passed and each has five: a noisy neighbour hits
/// every case alike, so their ratios stay meaningful. One sample list per case, in order. (A
/// case is called through `dyn`: about a nanosecond an iteration, on every case alike.)
fn alternating(budget: Duration, cases: &mut [&mut dyn FnMut()]) -> Vec<Vec<f64>> {
    let batch = Duration::from_millis(2);
    let sizes: Vec<u64> = cases.iter_mut().map(|c| calibrate(c, batch)).collect();
    let mut samples = vec![Vec::new(); cases.len()];
    let end = Instant::now() + budget;
    while Instant::now() < end || samples[0].len() < 5 {
        for ((case, n), out) in cases.iter_mut().zip(&sizes).zip(&mut samples) {
            out.push(batch_ns(case, *n));
        }
    }
    samples
}

/// Detector figures on a 640×480 frame, ns per frame (medians over batches).
#[derive(Debug, Clone, Serialize)]
pub struct DetectorFigures {
    /// Full detection: argmax, window background, centroid, flux.
    pub ns_per_frame: f64,
    /// The memory floor: one vectorized max fold over the same frame.
    pub floor_ns_per_frame: f64,
    /// The brightest pixel alone (fold + memchr in the winning block).
    pub argmax_ns_per_frame: f64,
    /// `ns_per_frame / floor_ns_per_frame`.
    pub ratio_to_floor: f64,
    /// Frame size, pixels.
    pub width: usize,
    /// Frame size, pixels.
    pub height: usize,
    /// Batches per figure.
    pub batches: usize,
}

/// Times the detector for about `budget`.
pub fn detector(budget: Duration) -> Result<DetectorFigures> {
    let (width, height) = (640, 480);
    let data = benchmark_frame(width, height);
    let frame = Frame::new(&data, width, height, width).context("benchmark frame")?;
    let config = DetectorConfig::default();
    let mut floor = || {
        black_box(black_box(&frame).max_value());
    };
    let mut argmax = || {
        black_box(black_box(&frame).argmax());
    };
    let mut full = || {
        black_box(detect(black_box(&frame), &config));
    };
    let [f, a, d]: [Vec<f64>; 3] = alternating(budget, &mut [&mut floor, &mut argmax, &mut full])
        .try_into()
        .map_err(|_| anyhow::anyhow!("three cases timed"))?;
    let (floor_ns, full_ns) = (median(&f), median(&d));
    Ok(DetectorFigures {
        ns_per_frame: full_ns,
        floor_ns_per_frame: floor_ns,
        argmax_ns_per_frame: median(&a),
        ratio_to_floor: full_ns / floor_ns,
        width,
        height,
        batches: f.len(),
    })
}

/// Spots in the candidate search's frame.
pub const CANDIDATE_SPOTS: usize = 20;

/// The candidate search's figures on a 640×480 frame with [`CANDIDATE_SPOTS`] spots, ns per
/// frame (medians over batches, alternating with the memory floor on the same frame).
#[derive(Debug, Clone, Serialize)]
pub struct CandidateFigures {
    /// Every candidate found, each measured (`CandidateDetector::find`).
    pub ns_per_frame: f64,
    /// The memory floor on the same frame.
    pub floor_ns_per_frame: f64,
    /// `ns_per_frame / floor_ns_per_frame`.
    pub ratio_to_floor: f64,
    /// Spots in the frame, and candidates the search found in it (the same, or the figure
    /// would time other work: then it is an error).
    pub spots: usize,
    /// Batches per figure.
    pub batches: usize,
}

/// Times the candidate search for about `budget`.
pub fn candidates(budget: Duration) -> Result<CandidateFigures> {
    let (width, height) = (640, 480);
    let data = benchmark_scene(width, height, CANDIDATE_SPOTS);
    let frame = Frame::new(&data, width, height, width).context("benchmark scene")?;
    let config = DetectorConfig::default();
    let mut search =
        CandidateDetector::new(CandidateConfig::default()).map_err(anyhow::Error::msg)?;
    let mut out = Candidates::default();
    search
        .find(&frame, &config, None, &mut out)
        .map_err(anyhow::Error::msg)?;
    anyhow::ensure!(
        out.list.len() == CANDIDATE_SPOTS && out.beyond_capacity == 0,
        "the candidate search found {} candidates (+{} beyond capacity) of the scene's {CANDIDATE_SPOTS} spots",
        out.list.len(),
        out.beyond_capacity
    );
    let mut floor = || {
        black_box(black_box(&frame).max_value());
    };
    let mut find = || {
        let _ = black_box(search.find(black_box(&frame), &config, None, &mut out));
    };
    let [f, c]: [Vec<f64>; 2] = alternating(budget, &mut [&mut floor, &mut find])
        .try_into()
        .map_err(|_| anyhow::anyhow!("two cases timed"))?;
    let (floor_ns, find_ns) = (median(&f), median(&c));
    Ok(CandidateFigures {
        ns_per_frame: find_ns,
        floor_ns_per_frame: floor_ns,
        ratio_to_floor: find_ns / floor_ns,
        spots: CANDIDATE_SPOTS,
        batches: f.len(),
    })
}

/// Estimator figures: ns per predict + update on `filter::fixture`'s converged track.
#[derive(Debug, Clone, Serialize)]
pub struct FilterFigures {
    /// The default estimator's figure.
    pub ns_per_update: f64,
    /// Name of the default estimator.
    pub default: &'static str,
    /// Every estimator by name.
    pub by_name: std::collections::BTreeMap<&'static str, f64>,
}

/// Times every estimator, about `budget` each.
pub fn filters(budget: Duration) -> Result<FilterFigures> {
    let mut by_name = std::collections::BTreeMap::new();
    for kind in FilterKind::ALL {
        let mut filter = new_estimator(kind, &converged_prior(), FilterOptions::paper())
            .with_context(|| format!("creating {}", kind.name()))?;
        let mut stamp = 0u64;
        let mut failures = 0u64;
        let mut step = || {
            stamp += FRAME_NS;
            if filter.predict(black_box(stamp)).is_err()
                || filter.update(black_box(&measurement(stamp))).is_err()
            {
                failures += 1;
            }
        };
        let samples = alternating(budget, &mut [&mut step]).concat();
        anyhow::ensure!(
            failures == 0,
            "{}: {failures} predict/update steps failed on the benchmark track",
            kind.name()
        );
        by_name.insert(kind.name(), median(&samples));
    }
    let default = FilterKind::DEFAULT.name();
    Ok(FilterFigures {
        ns_per_update: by_name[default],
        default,
        by_name,
    })
}

/// Multi-target tracker figures, ns per frame step (medians over batches).
#[derive(Debug, Clone, Serialize)]
pub struct TrackerFigures {
    /// A step with [`TRACKED_LIGHTS`] confirmed tracks and their candidates plus
    /// [`CLUTTER_PER_FRAME`] glints on average: every pair tested, the assignment solved, the
    /// tracks updated (the tracker full, so the glints end `track_capacity`).
    pub ns_per_step: f64,
    /// Tracks in that step.
    pub tracks: usize,
    /// Candidates per frame in that step, mean.
    pub candidates_per_frame: f64,
    /// A step of the `clutter` scene (one emitter, a lamp, 2 glints a frame, each glint starting
    /// a tentative track), mean over a run; the median over runs.
    pub clutter_scene_ns_per_step: f64,
    /// Batches of the first figure.
    pub batches: usize,
}

/// Lights in the tracker's benchmark scene.
pub const TRACKED_LIGHTS: usize = 10;
/// Glints a frame in it (Poisson mean).
pub const CLUTTER_PER_FRAME: f64 = 20.0;

/// Ten static lights across the field of view at 8–16 m, glints that last one frame, every
/// light detected every frame.
fn tracker_scene() -> Result<SceneConfig> {
    let mut scene = SceneConfig::named("clean")?;
    let first = scene.lights[0].clone();
    scene.lights = (0..TRACKED_LIGHTS)
        .map(|i| {
            let a = i as f64 / TRACKED_LIGHTS as f64 * std::f64::consts::TAU;
            let range = 8.0 + (i % 5) as f64 * 2.0;
            Light {
                name: format!("light {i}"),
                path: LightPath::Static {
                    position: [3.0 * a.cos(), range, 1.0 + 2.0 * a.sin()],
                },
                sqrt_power: 0.8 + 0.1 * i as f64,
                pursued: false,
                ..first.clone()
            }
        })
        .collect();
    scene.glints.per_frame = CLUTTER_PER_FRAME;
    scene.glints.max_frames = 1;
    Ok(scene.validated()?)
}

/// The frames of run 0 of `scene`.
fn scene_frames(
    scene: &SceneConfig,
) -> Result<Vec<(u64, emtrack_core::geometry::Vec3, Vec<Candidate>)>> {
    let mut run = SceneRun::new(scene, 1, 0)?;
    Ok(std::iter::from_fn(|| run.next_frame())
        .map(|f| {
            let mut c = Vec::new();
            f.tracker_candidates(&mut c);
            (f.stamp_ns, f.sensor, c)
        })
        .collect())
}

/// Times the multi-target tracker for about `budget`.
pub fn tracker(budget: Duration) -> Result<TrackerFigures> {
    const WARM: usize = 100;
    const BATCH: usize = 100;
    let scene = tracker_scene()?;
    let frames = scene_frames(&scene)?;
    let mut config = SceneStudyConfig::new(scene, 1, 1).tracker;
    config.max_tracks = TRACKED_LIGHTS;
    let step = |mtt: &mut MultiTargetTracker,
                (stamp_ns, sensor, candidates): &(u64, _, Vec<Candidate>)| {
        mtt.step(black_box(&TrackerFrame {
            stamp_ns: *stamp_ns,
            sensor_position: *sensor,
            candidates,
            blinded: false,
        }))
        .map(|out| out.tracks.len())
    };
    let mut samples = Vec::new();
    let end = Instant::now() + budget;
    while Instant::now() < end || samples.len() < 5 {
        let mut mtt = MultiTargetTracker::new(config)?;
        for f in &frames[..WARM] {
            step(&mut mtt, f)?;
        }
        for chunk in frames[WARM..].chunks_exact(BATCH) {
            let t = Instant::now();
            for f in chunk {
                step(&mut mtt, f)?;
            }
            samples.push(t.elapsed().as_nanos() as f64 / BATCH as f64);
        }
        let confirmed = mtt.counters().tracks_confirmed;
        anyhow::ensure!(
            confirmed == TRACKED_LIGHTS as u64
                && mtt.counters().tracks_alive() == TRACKED_LIGHTS as u64,
            "the benchmark scene's {TRACKED_LIGHTS} lights gave {confirmed} confirmed tracks: {:?}",
            mtt.counters()
        );
    }
    let candidates_per_frame =
        frames.iter().map(|f| f.2.len()).sum::<usize>() as f64 / frames.len() as f64;

    let clutter = SceneConfig::named("clutter")?;
    let clutter_frames = scene_frames(&clutter)?;
    let clutter_config = SceneStudyConfig::new(clutter, 1, 1).tracker;
    let mut runs = Vec::new();
    let end = Instant::now() + budget / 4;
    while Instant::now() < end || runs.len() < 3 {
        let mut mtt = MultiTargetTracker::new(clutter_config)?;
        let t = Instant::now();
        for f in &clutter_frames {
            step(&mut mtt, f)?;
        }
        runs.push(t.elapsed().as_nanos() as f64 / clutter_frames.len() as f64);
    }
    Ok(TrackerFigures {
        ns_per_step: median(&samples),
        tracks: TRACKED_LIGHTS,
        candidates_per_frame,
        clutter_scene_ns_per_step: median(&runs),
        batches: samples.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_are_positive_and_named() {
        let d = detector(Duration::from_millis(20)).expect("detector");
        assert!(d.floor_ns_per_frame > 0.0 && d.ns_per_frame > 0.0 && d.batches >= 5);
        assert!(d.argmax_ns_per_frame > 0.0 && d.ratio_to_floor.is_finite());
        let c = candidates(Duration::from_millis(20)).expect("candidates");
        assert!(c.floor_ns_per_frame > 0.0 && c.ns_per_frame > 0.0 && c.batches >= 5);
        let f = filters(Duration::from_millis(5)).expect("filters");
        // Every estimator timed under its own name (the names the estimator's config takes).
        let names: Vec<&str> = f.by_name.keys().copied().collect();
        let mut expected: Vec<&str> = FilterKind::ALL.iter().map(|k| k.name()).collect();
        expected.sort_unstable();
        assert_eq!(names, expected);
        assert!(
            f.by_name.values().all(|v| v.is_finite() && *v > 0.0),
            "{:?}",
            f.by_name
        );
        assert_eq!(FilterKind::parse(f.default).ok(), Some(FilterKind::DEFAULT));
        let t = tracker(Duration::from_millis(20)).expect("tracker");
        assert!(t.ns_per_step > 0.0 && t.clutter_scene_ns_per_step > 0.0 && t.batches >= 5);
        assert!((25.0..35.0).contains(&t.candidates_per_frame), "{t:?}");
    }
}

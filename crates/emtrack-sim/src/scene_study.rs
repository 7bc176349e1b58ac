//! The measurement-level Monte Carlo of scenes with several lights: every run of a
//! [`SceneConfig`] through two front ends on the same frames, scored against the scene's truth.
//!
//! - **all candidates** (what the candidate detector publishes): every candidate into the
//!   [`MultiTargetTracker`], the pursued track chosen by a [`Selector`];
//! - **brightest** (today's front end): the candidate with the brightest peak alone into one
//!   single-target [`Tracker`], as the estimator runs today; its track is the chosen one.
//!
//! Per run: GOSPA over the persistent lights ([`Scorer`]), swaps, breaks, false tracks, the
//! time to each light's first track, and the figures of the pursued light: the time to the
//! first choice of a track, the fraction of the frames from then on in which the chosen track
//! is the pursued light's (`chosen_is_pursued`: before the first choice the vehicle holds,
//! after it a wrong choice flies it to the wrong light), and the fraction of all frames it is in
//! view in which it is (`pursued_held`). "The pursued light's track" is the track GOSPA assigns
//! to it in that frame (within `c`).

use emtrack_core::geometry::Vec3;
use emtrack_core::tracker::{Observation, TrackStatus, Tracker};
use emtrack_multitarget::metrics::{GospaConfig, Score, Scorer};
use emtrack_multitarget::select::{SelectConfig, Selector};
use emtrack_multitarget::{
    Candidate, Counters, Frame, MultiTargetConfig, MultiTargetTracker, Stage, TrackId,
};
use serde::Serialize;

use crate::error::Result;
use crate::montecarlo::parallel;
use crate::scene::{SceneConfig, SceneFrame, SceneRun};

/// What to run.
#[derive(Debug, Clone)]
pub struct SceneStudyConfig {
    /// The scene.
    pub scene: SceneConfig,
    /// The multi-target tracker (its filter's noise is set to the scene's).
    pub tracker: MultiTargetConfig,
    /// How the pursued track is chosen.
    pub select: SelectConfig,
    /// GOSPA's `c` and `p`.
    pub gospa: GospaConfig,
    /// Runs.
    pub runs: usize,
    /// Seed (run `i` uses stream `i`).
    pub seed: u64,
    /// Worker threads (0: one per core).
    pub threads: usize,
}

impl SceneStudyConfig {
    /// The defaults for `scene`: the tracker's default lifecycle with the scene's noise, the
    /// `moving` policy, GOSPA with `c = 2 m`, `p = 1`.
    pub fn new(scene: SceneConfig, runs: usize, seed: u64) -> Self {
        let mut tracker = MultiTargetConfig::default();
        tracker.track.noise.bearing_sigma = scene.bearing_sigma;
        tracker.track.noise.sqrt_strength_sigma = scene.sqrt_strength_sigma;
        tracker.track.noise.accel_sigma = 0.1;
        Self {
            scene,
            tracker,
            select: SelectConfig::default(),
            gospa: GospaConfig::default(),
            runs,
            seed,
            threads: 0,
        }
    }
}

/// One run through one front end.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunFigures {
    /// GOSPA and the identity figures.
    pub score: Score,
    /// Frames from the first choice of a track to the end, with the pursued light in view.
    pub frames_after_choice: u64,
    /// … of which the chosen track was its track.
    pub frames_chosen_is_pursued: u64,
    /// Frames with the pursued light in view.
    pub frames_pursued_in_view: u64,
    /// Changes of the chosen track (choices and releases).
    pub selection_changes: u64,
    /// Time to the first choice of a track, s.
    pub time_to_choice_s: Option<f64>,
    /// Whether every persistent light had a track at some frame.
    pub all_tracked: bool,
    /// The chosen track's position error to the pursued light at the last frame it was in view,
    /// m.
    pub final_error_m: Option<f64>,
}

/// The runs of one front end, reduced.
#[derive(Debug, Clone, Serialize)]
pub struct FrontEndSummary {
    /// Pooled over the runs: frames in which the chosen track is the pursued light's, over the
    /// frames from the first choice on (`None` in a scene without a pursued light).
    pub chosen_is_pursued: Option<f64>,
    /// The lowest run's figure.
    pub chosen_is_pursued_worst_run: Option<f64>,
    /// Pooled: frames in which the chosen track is the pursued light's, over the frames it is
    /// in view.
    pub pursued_held: Option<f64>,
    /// Runs in which nothing was ever chosen.
    pub runs_never_chosen: usize,
    /// Mean time to the first choice over the runs that chose, s.
    pub time_to_choice_s: Option<f64>,
    /// Changes of the chosen track per run (a choice, a release: 1 is one choice kept).
    pub selection_changes_per_run: f64,
    /// Mean over runs of the mean GOSPA, m.
    pub gospa_mean: f64,
    /// Its parts' means (see `emtrack_multitarget::metrics`).
    pub localisation_mean: f64,
    /// See `localisation_mean`.
    pub missed_mean: f64,
    /// See `localisation_mean`.
    pub false_mean: f64,
    /// False confirmed tracks per run.
    pub false_tracks_per_run: f64,
    /// Swaps per run.
    pub swaps_per_run: f64,
    /// Fraction of runs without a swap.
    pub runs_without_swap: f64,
    /// Breaks per run.
    pub breaks_per_run: f64,
    /// Fraction of runs in which every persistent light had a track.
    pub runs_all_tracked: f64,
    /// Per light, the mean time to its first track over the runs that tracked it, s.
    pub time_to_track_s: Vec<Option<f64>>,
    /// Mean of the final error, m, over runs that had a chosen track at the end.
    pub final_error_m: Option<f64>,
}

/// The study's result.
#[derive(Debug, Clone, Serialize)]
pub struct SceneStudyReport {
    /// Scene name.
    pub scene: String,
    /// Runs.
    pub runs: usize,
    /// Seed.
    pub seed: u64,
    /// Frames per run.
    pub frames_per_run: usize,
    /// Light names, in the order of `time_to_track_s`.
    pub lights: Vec<String>,
    /// GOSPA's parameters.
    pub gospa: GospaConfig,
    /// Every candidate into the multi-target tracker.
    pub all_candidates: FrontEndSummary,
    /// The brightest candidate into today's single-target tracker.
    pub brightest: FrontEndSummary,
    /// The multi-target tracker's counters, summed over the runs.
    pub counters: Counters,
}

/// What the scoring of a frame needs from a front end.
struct Scored<'a> {
    tracks: &'a [(TrackId, Vec3)],
    chosen: Option<TrackId>,
}

/// Scores a run frame by frame.
struct RunScorer {
    scorer: Scorer,
    pursued: Option<usize>,
    figures: RunFigures,
    last_chosen: Option<TrackId>,
}

impl RunScorer {
    fn new(lights: usize, pursued: Option<usize>, gospa: GospaConfig) -> Result<Self> {
        Ok(Self {
            scorer: Scorer::new(lights, gospa)?,
            pursued,
            figures: RunFigures::default(),
            last_chosen: None,
        })
    }

    fn frame(&mut self, f: &SceneFrame, s: Scored<'_>) -> Result<()> {
        let assigned = self.scorer.step(f.stamp_ns, &f.truth, s.tracks)?;
        if s.chosen != self.last_chosen {
            self.figures.selection_changes += 1;
            self.last_chosen = s.chosen;
        }
        if s.chosen.is_some() {
            self.figures
                .time_to_choice_s
                .get_or_insert(f.stamp_ns as f64 * 1e-9);
        }
        let Some(p) = self.pursued else {
            return Ok(());
        };
        if f.truth[p].is_none() {
            return Ok(());
        }
        self.figures.frames_pursued_in_view += 1;
        let good = s.chosen.is_some() && s.chosen == assigned[p];
        if self.figures.time_to_choice_s.is_some() {
            self.figures.frames_after_choice += 1;
        }
        self.figures.frames_chosen_is_pursued += u64::from(good);
        self.figures.final_error_m = s.chosen.and_then(|id| {
            let track = s.tracks.iter().find(|t| t.0 == id)?;
            Some((track.1 - f.truth[p]?).norm())
        });
        Ok(())
    }

    fn finish(mut self) -> RunFigures {
        self.figures.score = self.scorer.finish();
        self.figures.all_tracked = self
            .figures
            .score
            .time_to_track_s
            .iter()
            .all(Option::is_some);
        self.figures
    }
}

/// One run, both front ends on the same frames.
struct RunOutcome {
    all: RunFigures,
    brightest: RunFigures,
    counters: Counters,
}

/// One frame as the multi-target tracker saw and left it: what an outside tracker (Stone Soup,
/// `bench/stonesoup_compare.py`) is run and scored on.
#[derive(Debug, Clone)]
pub struct FrameRecord {
    /// The frame: candidates with their truth, the sensor, the lights in view.
    pub frame: SceneFrame,
    /// The confirmed tracks after it.
    pub tracks: Vec<(TrackId, Vec3)>,
}

/// Run `run` of the study with every frame recorded, and the multi-target tracker's figures.
pub fn record_run(cfg: &SceneStudyConfig, run: usize) -> Result<(Vec<FrameRecord>, RunFigures)> {
    let mut records = Vec::with_capacity(cfg.scene.frames());
    let outcome = run_once(cfg, run, Some(&mut records))?;
    Ok((records, outcome.all))
}

fn run_once(
    cfg: &SceneStudyConfig,
    run: usize,
    mut records: Option<&mut Vec<FrameRecord>>,
) -> Result<RunOutcome> {
    let scene = &cfg.scene;
    let mut frames = SceneRun::new(scene, cfg.seed, run)?;
    let mut mtt = MultiTargetTracker::new(cfg.tracker)?;
    let mut selector = Selector::new(cfg.select)?;
    let mut single = Tracker::new(mtt.config().track)?;
    let lights = scene.lights.len();
    let mut all = RunScorer::new(lights, scene.pursued(), cfg.gospa)?;
    let mut brightest = RunScorer::new(lights, scene.pursued(), cfg.gospa)?;
    let mut candidates: Vec<Candidate> = Vec::new();
    let mut confirmed = Vec::new();
    while let Some(f) = frames.next_frame() {
        f.tracker_candidates(&mut candidates);
        let out = mtt.step(&Frame {
            stamp_ns: f.stamp_ns,
            sensor_position: f.sensor,
            candidates: &candidates,
            blinded: false,
        })?;
        selector.update(f.stamp_ns, &f.sensor, out.tracks);
        confirmed.clear();
        confirmed.extend(
            out.tracks
                .iter()
                .filter(|t| t.stage == Stage::Confirmed)
                .map(|t| (t.id, t.position())),
        );
        all.frame(
            &f,
            Scored {
                tracks: &confirmed,
                chosen: selector.chosen(),
            },
        )?;

        // Today's front end: the brightest peak, one track.
        let top = f.candidates.iter().max_by(|a, b| a.peak.total_cmp(&b.peak));
        let obs = match top {
            Some(c) => Observation::Detected(c.candidate.measurement),
            None => Observation::Missed {
                stamp_ns: f.stamp_ns,
                sensor_position: f.sensor,
            },
        };
        // A refused observation is counted by the tracker and changes nothing; the frame is
        // scored without a track.
        let status = single.process(&obs).map(|o| o.status).ok();
        let id = TrackId(single.counters().initializations as u32);
        let track = single
            .belief()
            .filter(|_| matches!(status, Some(TrackStatus::Tracking | TrackStatus::Coasting)))
            .map(|(x, _, _)| (id, x.fixed_rows::<3>(0).into_owned()));
        brightest.frame(
            &f,
            Scored {
                chosen: track.map(|t| t.0),
                tracks: track.as_slice(),
            },
        )?;
        if let Some(records) = records.as_deref_mut() {
            records.push(FrameRecord {
                tracks: confirmed.clone(),
                frame: f,
            });
        }
    }
    Ok(RunOutcome {
        all: all.finish(),
        brightest: brightest.finish(),
        counters: *mtt.counters(),
    })
}

fn summarize(runs: &[&RunFigures], lights: usize) -> FrontEndSummary {
    let n = runs.len().max(1) as f64;
    let sum = |f: &dyn Fn(&RunFigures) -> f64| runs.iter().map(|r| f(r)).sum::<f64>();
    let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let pursued = runs.iter().any(|r| r.frames_pursued_in_view > 0);
    let after: u64 = runs.iter().map(|r| r.frames_after_choice).sum();
    let good: u64 = runs.iter().map(|r| r.frames_chosen_is_pursued).sum();
    let in_view: u64 = runs.iter().map(|r| r.frames_pursued_in_view).sum();
    FrontEndSummary {
        chosen_is_pursued: pursued.then(|| ratio(good, after)),
        chosen_is_pursued_worst_run: pursued.then(|| {
            runs.iter()
                .map(|r| ratio(r.frames_chosen_is_pursued, r.frames_after_choice))
                .fold(1.0, f64::min)
        }),
        pursued_held: pursued.then(|| ratio(good, in_view)),
        runs_never_chosen: runs.iter().filter(|r| r.time_to_choice_s.is_none()).count(),
        time_to_choice_s: mean(runs.iter().filter_map(|r| r.time_to_choice_s)),
        selection_changes_per_run: sum(&|r| r.selection_changes as f64) / n,
        gospa_mean: sum(&|r| r.score.gospa_mean) / n,
        localisation_mean: sum(&|r| r.score.localisation_mean) / n,
        missed_mean: sum(&|r| r.score.missed_mean) / n,
        false_mean: sum(&|r| r.score.false_mean) / n,
        false_tracks_per_run: sum(&|r| r.score.false_tracks as f64) / n,
        swaps_per_run: sum(&|r| r.score.swaps as f64) / n,
        runs_without_swap: runs.iter().filter(|r| r.score.swaps == 0).count() as f64 / n,
        breaks_per_run: sum(&|r| r.score.breaks as f64) / n,
        runs_all_tracked: runs.iter().filter(|r| r.all_tracked).count() as f64 / n,
        time_to_track_s: (0..lights)
            .map(|i| mean(runs.iter().filter_map(|r| r.score.time_to_track_s[i])))
            .collect(),
        final_error_m: mean(runs.iter().filter_map(|r| r.final_error_m)),
    }
}

/// The mean of `values`, `None` when there are none.
fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (n, sum) = values.fold((0usize, 0.0), |(n, s), v| (n + 1, s + v));
    (n > 0).then(|| sum / n as f64)
}

/// Runs the study; `progress` is called once per finished run.
pub fn study(cfg: &SceneStudyConfig, progress: &(dyn Fn() + Sync)) -> Result<SceneStudyReport> {
    if cfg.runs == 0 {
        return Err(crate::Error::Config("runs must be at least 1".into()));
    }
    cfg.scene.check()?;
    let outcomes = parallel(cfg.runs, cfg.threads, progress, |run| {
        run_once(cfg, run, None)
    })?;
    let lights = cfg.scene.lights.len();
    let mut counters = Counters::default();
    for o in &outcomes {
        counters += o.counters;
    }
    Ok(SceneStudyReport {
        scene: cfg.scene.name.clone(),
        runs: cfg.runs,
        seed: cfg.seed,
        frames_per_run: cfg.scene.frames(),
        lights: cfg.scene.lights.iter().map(|l| l.name.clone()).collect(),
        gospa: cfg.gospa,
        all_candidates: summarize(&outcomes.iter().map(|o| &o.all).collect::<Vec<_>>(), lights),
        brightest: summarize(
            &outcomes.iter().map(|o| &o.brightest).collect::<Vec<_>>(),
            lights,
        ),
        counters,
    })
}

#[cfg(test)]
mod tests;

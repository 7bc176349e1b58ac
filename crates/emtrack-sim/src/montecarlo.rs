//! The seeded Monte Carlo runner: every estimator on the same noisy runs, scored against the
//! truth and the posterior Cramér–Rao bound.
//!
//! Run `i` draws all its randomness from ChaCha8 seeded with `seed`, stream `i`, so results do
//! not depend on the number of threads or the order runs finish in; per-run results are reduced
//! in run order, so sums are bit-for-bit reproducible too.

use std::sync::atomic::{AtomicUsize, Ordering};

use emtrack_core::filter::{
    Covariance, Estimator, FilterKind, FilterOptions, Gate, NoiseModel, POS, State, UpdateKind,
    new_estimator,
};
use emtrack_core::pcrlb::{Pcrlb, leading_block, measurement_information};
use emtrack_core::stats::{mean_chi2_band, nees};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::scenario::Scenario;
use crate::truth::{TruthMode, draw_truth, measure, paper_p0, stamp_ns};

/// What to simulate.
#[derive(Debug, Clone)]
pub struct MonteCarloConfig {
    /// Scenario and timing.
    pub scenario: Scenario,
    /// How truth and prior are drawn.
    pub truth: TruthMode,
    /// Number of runs.
    pub runs: usize,
    /// Seed of run 0's stream (run `i` uses stream `i` of the same seed).
    pub seed: u64,
    /// Estimators to compare (each runs on the same measurements).
    pub filters: Vec<FilterKind>,
    /// Noise of the simulation and of the filters (they are matched).
    pub noise: NoiseModel,
    /// Prior covariance.
    pub p0: Covariance,
    /// Innovation gate probability; `None` (the paper) gates nothing.
    pub gate_probability: Option<f64>,
    /// Worker threads; 0 uses every core.
    pub threads: usize,
}

impl MonteCarloConfig {
    /// The paper's setting for a scenario: its noise, `P0 = 0.1 I`, 100 runs, no gating.
    pub fn paper(
        scenario: Scenario,
        truth: TruthMode,
        seed: u64,
        filters: Vec<FilterKind>,
    ) -> Self {
        Self {
            scenario,
            truth,
            runs: 100,
            seed,
            filters,
            noise: NoiseModel::paper(),
            p0: paper_p0(),
            gate_probability: None,
            threads: 0,
        }
    }
}

/// Per-frame results of one estimator over all runs.
#[derive(Debug, Clone, Serialize)]
pub struct FilterSeries {
    /// Which estimator.
    pub kind: FilterKind,
    /// Degrees of freedom of its NEES (its state dimension).
    pub nees_dof: usize,
    /// Position RMSE over the runs at each frame, m.
    pub rmse_position_m: Vec<f64>,
    /// Norm of the mean position error over the runs at each frame (the bias), m.
    pub mean_error_position_m: Vec<f64>,
    /// Mean NEES over the runs at each frame.
    pub nees_mean: Vec<f64>,
    /// Updates that used bearing and strength.
    pub full_updates: u64,
    /// Updates that used the bearing only.
    pub bearing_only_updates: u64,
    /// Measurements refused by a gate.
    pub rejected: u64,
    /// Steps that returned an error (the filter stayed at its previous belief).
    pub errors: u64,
}

/// Everything a Monte Carlo study produced.
#[derive(Debug, Clone, Serialize)]
pub struct MonteCarloReport {
    /// Scenario name.
    pub scenario: String,
    /// Truth mode name.
    pub truth: String,
    /// Runs.
    pub runs: usize,
    /// Seed.
    pub seed: u64,
    /// Frame times, s.
    pub times_s: Vec<f64>,
    /// sqrt of the bearing-strength PCRLB on position at each frame, m: the mean over the runs
    /// of each run's own Tichavský recursion (the bound given that run's truth). What
    /// efficiencies are computed against.
    pub pcrlb_position_m: Vec<f64>,
    /// The same for the bearing-only model.
    pub pcrlb_bearing_only_position_m: Vec<f64>,
    /// sqrt of the bearing-strength PCRLB with the measurement information averaged over the
    /// runs' truths (one recursion): looser, because averaging information from different
    /// geometries makes directions observable together that no single run observes.
    pub pcrlb_averaged_position_m: Vec<f64>,
    /// The same for the bearing-only model: 0.028 m against the per-run 0.111 m at the end of
    /// `radial` (consistent truth, seed 7), four times looser.
    pub pcrlb_averaged_bearing_only_position_m: Vec<f64>,
    /// One series per estimator, in the order asked for.
    pub filters: Vec<FilterSeries>,
}

/// Scalar summaries of one estimator.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FilterSummary {
    /// Position RMSE at 1 s, 2 s, 5 s (NaN past the end).
    pub rmse_at_1_2_5_s: [f64; 3],
    /// Position RMSE at the last frame.
    pub final_rmse_m: f64,
    /// Mean NEES over the frames of the last half.
    pub nees_mean_last_half: f64,
    /// Mean NEES over the frames of the first half (the transient).
    pub nees_mean_first_half: f64,
    /// Two-sided 95 % band of a single frame's mean NEES over `runs` runs.
    pub nees_band_95: (f64, f64),
    /// Mean over the last half of RMSE / sqrt(PCRLB) (its own model's per-run bound).
    pub efficiency_last_half: f64,
    /// Largest bias (norm of the mean error) over the first half, m.
    pub max_bias_first_half_m: f64,
}

impl MonteCarloReport {
    /// Index of the frame closest to `t` seconds, if inside the run.
    pub fn frame_at(&self, t: f64) -> Option<usize> {
        let dt = self.times_s.first()?;
        let k = (t / dt).round() as usize;
        (k >= 1 && k <= self.times_s.len()).then(|| k - 1)
    }

    /// Summaries of `series`.
    pub fn summary(&self, series: &FilterSeries) -> FilterSummary {
        let n = self.times_s.len();
        let half = n / 2;
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let at = |t: f64| {
            self.frame_at(t)
                .map_or(f64::NAN, |k| series.rmse_position_m[k])
        };
        let bound = if series.kind.uses_strength() {
            &self.pcrlb_position_m
        } else {
            &self.pcrlb_bearing_only_position_m
        };
        let ratios: Vec<f64> = (half..n)
            .map(|k| series.rmse_position_m[k] / bound[k])
            .collect();
        FilterSummary {
            rmse_at_1_2_5_s: [at(1.0), at(2.0), at(5.0)],
            final_rmse_m: series.rmse_position_m.last().copied().unwrap_or(f64::NAN),
            nees_mean_last_half: mean(&series.nees_mean[half..]),
            nees_mean_first_half: mean(&series.nees_mean[..half]),
            nees_band_95: mean_chi2_band(series.nees_dof, self.runs, 0.95),
            efficiency_last_half: mean(&ratios),
            max_bias_first_half_m: series.mean_error_position_m[..half]
                .iter()
                .fold(0.0, |a, b| a.max(*b)),
        }
    }
}

/// What one run of one estimator produced, per frame.
struct FilterRun {
    sq_err: Vec<f64>,
    err: Vec<[f64; 3]>,
    nees: Vec<f64>,
    full: u64,
    bearing_only: u64,
    rejected: u64,
    errors: u64,
}

struct RunResult {
    truth: Vec<State>,
    filters: Vec<FilterRun>,
}

fn run_once(cfg: &MonteCarloConfig, run: usize, options: &FilterOptions) -> Result<RunResult> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    rng.set_stream(run as u64);
    let sc = &cfg.scenario;
    let truth = draw_truth(sc, cfg.truth, &cfg.noise, &cfg.p0, &mut rng)?;
    let steps = sc.steps();
    let measurements: Vec<_> = (1..=steps)
        .map(|k| {
            let t = sc.time(k);
            measure(&truth.states[k], &sc.sensor(t).0, t, &cfg.noise, &mut rng)
        })
        .collect();
    let mut filters = Vec::with_capacity(cfg.filters.len());
    for kind in &cfg.filters {
        let mut est: Box<dyn Estimator> = new_estimator(*kind, &truth.prior, *options)?;
        let dim = kind.dim();
        let mut out = FilterRun {
            sq_err: Vec::with_capacity(steps),
            err: Vec::with_capacity(steps),
            nees: Vec::with_capacity(steps),
            full: 0,
            bearing_only: 0,
            rejected: 0,
            errors: 0,
        };
        for (k, m) in measurements.iter().enumerate() {
            let stepped = est
                .predict(stamp_ns(sc.time(k + 1)))
                .and_then(|()| est.update(m));
            match stepped {
                Ok(r) => match r.kind {
                    UpdateKind::Full => out.full += 1,
                    UpdateKind::BearingOnly => out.bearing_only += 1,
                    UpdateKind::Rejected => out.rejected += 1,
                },
                Err(_) => out.errors += 1,
            }
            let e = est.state() - truth.states[k + 1];
            let pe = e.fixed_rows::<3>(POS);
            out.sq_err.push(pe.norm_squared());
            out.err.push([pe.x, pe.y, pe.z]);
            out.nees
                .push(nees(&e, &est.covariance(), dim).unwrap_or(f64::NAN));
        }
        filters.push(out);
    }
    Ok(RunResult {
        truth: truth.states,
        filters,
    })
}

/// Runs the study. `progress` is called once per finished run (from worker threads).
pub fn run(cfg: &MonteCarloConfig, progress: &(dyn Fn() + Sync)) -> Result<MonteCarloReport> {
    if cfg.runs == 0 {
        return Err(Error::Config("runs must be at least 1".into()));
    }
    if cfg.filters.is_empty() {
        return Err(Error::Config("no filter to run".into()));
    }
    let options = FilterOptions {
        noise: cfg.noise.validated()?,
        gate: cfg
            .gate_probability
            .map(Gate::with_probability)
            .transpose()?,
        min_sqrt_power: 1e-6,
    };
    let runs = parallel(cfg.runs, cfg.threads, progress, |run| {
        run_once(cfg, run, &options)
    })?;
    reduce(cfg, &runs)
}

/// Runs `f(0..runs)` on `threads` worker threads (0: one per core) and returns the results in
/// run order, so that reductions over them do not depend on the threads; `progress` is called
/// once per finished run. The first failed run's error is the result.
pub(crate) fn parallel<T: Send>(
    runs: usize,
    threads: usize,
    progress: &(dyn Fn() + Sync),
    f: impl Fn(usize) -> Result<T> + Sync,
) -> Result<Vec<T>> {
    let threads = match threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .min(runs);
    let next = AtomicUsize::new(0);
    let mut results: Vec<(usize, Result<T>)> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let run = next.fetch_add(1, Ordering::Relaxed);
                        if run >= runs {
                            break;
                        }
                        mine.push((run, f(run)));
                        progress();
                    }
                    mine
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap_or_default())
            .collect()
    });
    if results.len() != runs {
        return Err(Error::Config("a Monte Carlo worker thread panicked".into()));
    }
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, r)| r).collect()
}

fn reduce(cfg: &MonteCarloConfig, runs: &[RunResult]) -> Result<MonteCarloReport> {
    let sc = &cfg.scenario;
    let steps = sc.steps();
    let n = runs.len() as f64;
    let times_s: Vec<f64> = (1..=steps).map(|k| sc.time(k)).collect();

    // PCRLB with the measurement information averaged over the runs' truths (the expectation in
    // the Tichavský recursion), and each run's own recursion, averaged after.
    let mut bs = Pcrlb::<7>::new(&cfg.p0, cfg.noise)?;
    let mut bo = Pcrlb::<6>::new(&leading_block::<6>(&cfg.p0), cfg.noise)?;
    let mut per_run_bs = vec![Pcrlb::<7>::new(&cfg.p0, cfg.noise)?; runs.len()];
    let mut per_run_bo =
        vec![Pcrlb::<6>::new(&leading_block::<6>(&cfg.p0), cfg.noise)?; runs.len()];
    let (mut pcrlb_bs, mut pcrlb_bo) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    let (mut averaged_bs, mut averaged_bo) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
    for k in 1..=steps {
        let sensor = sc.sensor(sc.time(k)).0;
        let mut j_bs = Covariance::zeros();
        let mut j_bo = Covariance::zeros();
        let (mut mse_bs, mut mse_bo) = (0.0, 0.0);
        for ((r, b_bs), b_bo) in runs.iter().zip(&mut per_run_bs).zip(&mut per_run_bo) {
            let i_bs = measurement_information(&r.truth[k], &sensor, &cfg.noise, true);
            let i_bo = measurement_information(&r.truth[k], &sensor, &cfg.noise, false);
            b_bs.step(sc.dt_s, &i_bs)?;
            b_bo.step(sc.dt_s, &leading_block::<6>(&i_bo))?;
            mse_bs += b_bs.position_mse();
            mse_bo += b_bo.position_mse();
            j_bs += i_bs;
            j_bo += i_bo;
        }
        bs.step(sc.dt_s, &(j_bs / n))?;
        bo.step(sc.dt_s, &leading_block::<6>(&(j_bo / n)))?;
        averaged_bs.push(bs.position_mse().sqrt());
        averaged_bo.push(bo.position_mse().sqrt());
        pcrlb_bs.push((mse_bs / n).sqrt());
        pcrlb_bo.push((mse_bo / n).sqrt());
    }

    let filters = cfg
        .filters
        .iter()
        .enumerate()
        .map(|(f, kind)| {
            let mut series = FilterSeries {
                kind: *kind,
                nees_dof: kind.dim(),
                rmse_position_m: vec![0.0; steps],
                mean_error_position_m: vec![0.0; steps],
                nees_mean: vec![0.0; steps],
                full_updates: 0,
                bearing_only_updates: 0,
                rejected: 0,
                errors: 0,
            };
            let mut mean_err = vec![[0.0; 3]; steps];
            let mut nees_count = vec![0usize; steps];
            for r in runs {
                let fr = &r.filters[f];
                for k in 0..steps {
                    series.rmse_position_m[k] += fr.sq_err[k];
                    for (sum, e) in mean_err[k].iter_mut().zip(fr.err[k]) {
                        *sum += e;
                    }
                    if fr.nees[k].is_finite() {
                        series.nees_mean[k] += fr.nees[k];
                        nees_count[k] += 1;
                    }
                }
                series.full_updates += fr.full;
                series.bearing_only_updates += fr.bearing_only;
                series.rejected += fr.rejected;
                series.errors += fr.errors;
            }
            for k in 0..steps {
                series.rmse_position_m[k] = (series.rmse_position_m[k] / n).sqrt();
                series.mean_error_position_m[k] = mean_err[k]
                    .iter()
                    .map(|e| (e / n).powi(2))
                    .sum::<f64>()
                    .sqrt();
                series.nees_mean[k] = if nees_count[k] > 0 {
                    series.nees_mean[k] / nees_count[k] as f64
                } else {
                    f64::NAN
                };
            }
            series
        })
        .collect();

    Ok(MonteCarloReport {
        scenario: sc.kind.name().to_owned(),
        truth: cfg.truth.name().to_owned(),
        runs: runs.len(),
        seed: cfg.seed,
        times_s,
        pcrlb_position_m: pcrlb_bs,
        pcrlb_bearing_only_position_m: pcrlb_bo,
        pcrlb_averaged_position_m: averaged_bs,
        pcrlb_averaged_bearing_only_position_m: averaged_bo,
        filters,
    })
}

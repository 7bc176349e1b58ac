//! `emtrack sim`: run a Monte Carlo study, print a table, write JSON, CSV and a plot.

mod plot;
mod scenes;

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use emtrack_core::filter::FilterKind;
use emtrack_sim::closed_loop::{ClosedLoopReport, Setup, Tables, study};
use emtrack_sim::{
    FilterSeries, FilterSummary, MonteCarloConfig, MonteCarloReport, Scenario, ScenarioKind,
    TruthMode,
};
use emtrack_supervisor::RunConfig;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

/// Arguments of `emtrack sim`.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// Scenario: circle, radial, approach or pursuit-3d; pursuit-closed, the closed loop of
    /// `--config` (planner, vehicle and estimator models in one process); or a scene with
    /// several lights, clean, clutter, crossing or sun (the multi-target tracker beside today's
    /// brightest-spot front end).
    #[arg(long, default_value = "radial")]
    scenario: String,
    /// pursuit-closed: the run config its models come from.
    #[arg(long, default_value = "config/pursuit.toml")]
    config: PathBuf,
    /// Number of Monte Carlo runs.
    #[arg(long, default_value_t = 100)]
    runs: usize,
    /// Seed of the runs' random streams.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// paper: the scenario's truth and the paper's fixed initial estimate (a reproduction);
    /// consistent: truth drawn from the filters' process model, initial estimate from N(x0, P0).
    #[arg(long, default_value = "paper")]
    truth: String,
    /// Comma-separated estimators: bearing-only, paper, plkf, bc-plkf, ekf, iekf,
    /// bearing-only-ekf, default (the EKF).
    #[arg(
        long,
        default_value = "bearing-only,paper,default",
        value_delimiter = ','
    )]
    filters: Vec<String>,
    /// Chi-square gate probability (e.g. 0.999); the paper gates nothing, nor does the default.
    #[arg(long)]
    gate: Option<f64>,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Write the results as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write a PNG plot (RMSE with the Cramér–Rao bound, NEES with its band) to this file.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Write per-frame CSV files (one per estimator) into this directory.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Scenes: write every run's frames (candidates, truth, the confirmed tracks) as JSON
    /// lines to this file, for an outside tracker to run on (`bench/stonesoup_compare.py`).
    #[arg(long)]
    frames: Option<PathBuf>,
    /// Scenes: glints a frame (Poisson mean), instead of the scene's own.
    #[arg(long)]
    glints: Option<f64>,
}

/// A requested estimator: the name the user gave and what it resolves to.
struct Requested {
    label: String,
    kind: FilterKind,
}

fn requested_filters(names: &[String]) -> Result<Vec<Requested>> {
    let mut out: Vec<Requested> = Vec::new();
    for name in names.iter().map(|n| n.trim()).filter(|n| !n.is_empty()) {
        let kind = FilterKind::parse(name)?;
        if out.iter().any(|r| r.label == name) {
            bail!("filter `{name}` is listed twice");
        }
        out.push(Requested {
            label: name.to_owned(),
            kind,
        });
    }
    if out.is_empty() {
        bail!("--filters is empty");
    }
    Ok(out)
}

/// The JSON document `--json` writes.
#[derive(Serialize)]
struct JsonReport<'a> {
    scenario: &'a str,
    runs: usize,
    seed: u64,
    truth: &'a str,
    gate_probability: Option<f64>,
    times_s: &'a [f64],
    /// Mean of the runs' own bounds (what efficiency is computed against).
    pcrlb_position_m: &'a [f64],
    pcrlb_bearing_only_position_m: &'a [f64],
    /// One recursion on the information averaged over the runs (looser).
    pcrlb_averaged_position_m: &'a [f64],
    pcrlb_averaged_bearing_only_position_m: &'a [f64],
    filters: BTreeMap<&'a str, JsonFilter<'a>>,
}

#[derive(Serialize)]
struct JsonFilter<'a> {
    estimator: &'a str,
    rmse_position_m: &'a [f64],
    mean_error_position_m: &'a [f64],
    nees_mean: &'a [f64],
    final_rmse_m: f64,
    rmse_at_1_2_5_s: [f64; 3],
    nees_mean_last_half: f64,
    nees_mean_first_half: f64,
    nees_dof: usize,
    nees_band_95: (f64, f64),
    efficiency_last_half: f64,
    max_bias_first_half_m: f64,
    full_updates: u64,
    bearing_only_updates: u64,
    rejected: u64,
    errors: u64,
}

/// Runs `emtrack sim`.
pub fn run(args: &SimArgs) -> Result<()> {
    if args.scenario == "pursuit-closed" {
        return run_closed_loop(args);
    }
    if scenes::is_scene(&args.scenario) {
        return scenes::run(args);
    }
    let Ok(kind) = ScenarioKind::parse(&args.scenario) else {
        bail!(
            "unknown scenario `{}`; expected one of: {}, pursuit-closed, {}",
            args.scenario,
            ScenarioKind::ALL.map(ScenarioKind::name).join(", "),
            emtrack_sim::scene::SceneConfig::NAMES.join(", ")
        );
    };
    let scenario = Scenario::new(kind);
    let truth = TruthMode::parse(&args.truth)?;
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let requested = requested_filters(&args.filters)?;
    let mut config = MonteCarloConfig::paper(
        scenario,
        truth,
        args.seed,
        requested.iter().map(|r| r.kind).collect(),
    );
    config.runs = args.runs;
    config.gate_probability = args.gate;
    config.threads = args.threads;

    let bar = progress_bar(args.runs as u64);
    let started = std::time::Instant::now();
    let report = emtrack_sim::run(&config, &|| bar.inc(1))?;
    bar.finish_and_clear();
    tracing::info!(
        runs = args.runs,
        elapsed_s = started.elapsed().as_secs_f64(),
        "Monte Carlo done"
    );

    let summaries: Vec<FilterSummary> = report.filters.iter().map(|f| report.summary(f)).collect();
    print_table(&report, &requested, &summaries, args.gate);

    if let Some(path) = &args.json {
        write_json(path, &report, &requested, &summaries, args.gate)?;
    }
    if let Some(dir) = &args.csv {
        write_csv(dir, &report, &requested)?;
    }
    if let Some(path) = &args.plot {
        let labels: Vec<&str> = requested.iter().map(|r| r.label.as_str()).collect();
        plot::write(path, &report, &labels)
            .with_context(|| format!("writing plot {}", path.display()))?;
    }
    Ok(())
}

/// The `[process.config]` table of the process of `run` running the service `executable`.
fn table<'c>(run: &'c RunConfig, executable: &str) -> Result<&'c toml::Table> {
    emtrack_launch::registry::process_of(run, executable)
        .map(|p| &p.config)
        .with_context(|| format!("{}: no `{executable}` process", run.path.display()))
}

/// The closed loop of a pursuit run config (estimator, planner, a `[source.sim]` vehicle and a
/// camera rendering from its pose), every table first checked by its own service.
fn closed_loop_setup(path: &Path) -> Result<Setup> {
    use emtrack_launch::registry::{CAMERA, ESTIMATOR, PLANNER, VEHICLE};
    let run = RunConfig::load(path)?;
    emtrack_launch::check_tables(&run, path)?;
    let camera = table(&run, CAMERA)?;
    let info = camera
        .get("camera_info")
        .and_then(|v| v.as_str())
        .with_context(|| format!("{}: the camera has no `camera_info`", path.display()))?;
    let model = emtrack_bus::load_camera_info(&run.dir.join(info))?;
    let tables = Tables {
        estimator: table(&run, ESTIMATOR)?,
        planner: table(&run, PLANNER)?,
        vehicle: table(&run, VEHICLE)?,
        camera,
    };
    Setup::new(tables, model, run.run.duration_s.unwrap_or(40.0))
        .with_context(|| path.display().to_string())
}

/// `--scenario pursuit-closed`.
fn run_closed_loop(args: &SimArgs) -> Result<()> {
    let setup = closed_loop_setup(&args.config)?;
    let requested = requested_filters(&args.filters)?;
    let filters: Vec<(String, FilterKind)> = requested
        .iter()
        .map(|r| (r.label.clone(), r.kind))
        .collect();
    let started = std::time::Instant::now();
    let report = study(&setup, args.config.clone(), &filters, args.runs, args.seed)?;
    tracing::info!(
        runs = args.runs,
        elapsed_s = started.elapsed().as_secs_f64(),
        "closed-loop Monte Carlo done"
    );
    print_closed_loop(&report);
    write_report(args.json.as_deref(), &report)
}

/// `--json`: a study's whole report, pretty-printed.
fn write_report(path: Option<&Path>, report: &impl Serialize) -> Result<()> {
    if let Some(path) = path {
        std::fs::write(path, serde_json::to_string_pretty(report)?)
            .with_context(|| format!("writing {}", path.display()))?;
        tracing::info!(path = %path.display(), "wrote JSON");
    }
    Ok(())
}

fn progress_bar(runs: u64) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(runs), ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template("{spinner} runs {pos}/{len} {wide_bar} {eta}") {
        bar.set_style(style);
    }
    bar
}

fn label(r: &Requested) -> String {
    if r.label == r.kind.name() {
        r.label.clone()
    } else {
        format!("{} ({})", r.label, r.kind.name())
    }
}

fn print_table(
    report: &MonteCarloReport,
    requested: &[Requested],
    summaries: &[FilterSummary],
    gate: Option<f64>,
) {
    let at = |series: &[f64], t: f64| report.frame_at(t).map_or(f64::NAN, |k| series[k]);
    println!(
        "scenario {}, truth {}, {} runs, seed {}, {} frames at {:.0} Hz{}",
        report.scenario,
        report.truth,
        report.runs,
        report.seed,
        report.times_s.len(),
        1.0 / report.times_s[0],
        gate.map_or(String::new(), |g| format!(", gate {g}")),
    );
    println!(
        "{:<22} {:>9} {:>9} {:>9} {:>9}  {:>22}  {:>10}  {:>9} {:>9}",
        "position RMSE (m)",
        "1 s",
        "2 s",
        "5 s",
        "end",
        "NEES last half (dof)",
        "efficiency",
        "NEES 1st",
        "bias 1st"
    );
    for ((r, s), f) in requested.iter().zip(summaries).zip(&report.filters) {
        let [a, b, c] = s.rmse_at_1_2_5_s;
        let inside = (s.nees_band_95.0..=s.nees_band_95.1).contains(&s.nees_mean_last_half);
        println!(
            "{:<22} {:>9.4} {:>9.4} {:>9.4} {:>9.4}  {:>10.3} ({}) {:<7}  {:>10.3}  {:>9.3} {:>9.3}",
            label(r),
            a,
            b,
            c,
            s.final_rmse_m,
            s.nees_mean_last_half,
            f.nees_dof,
            if inside { "in" } else { "OUT" },
            s.efficiency_last_half,
            s.nees_mean_first_half,
            s.max_bias_first_half_m,
        );
    }
    for (name, series) in [
        ("sqrt(PCRLB)", &report.pcrlb_position_m),
        ("  bearing-only", &report.pcrlb_bearing_only_position_m),
        ("  averaged info", &report.pcrlb_averaged_position_m),
        (
            "  averaged, b.-only",
            &report.pcrlb_averaged_bearing_only_position_m,
        ),
    ] {
        println!(
            "{:<22} {:>9.4} {:>9.4} {:>9.4} {:>9.4}",
            name,
            at(series, 1.0),
            at(series, 2.0),
            at(series, 5.0),
            series.last().copied().unwrap_or(f64::NAN)
        );
    }
    let mut bands: Vec<(usize, (f64, f64))> = summaries
        .iter()
        .zip(&report.filters)
        .map(|(s, f)| (f.nees_dof, s.nees_band_95))
        .collect();
    bands.dedup_by_key(|b| b.0);
    for (dof, (lo, hi)) in bands {
        println!(
            "NEES 95 % band for the mean of {} runs, dof {dof}: [{lo:.3}, {hi:.3}]",
            report.runs
        );
    }
    println!(
        "sqrt(PCRLB) = mean of each run's own bound; averaged info = one recursion on the information \
         averaged over the runs (looser); \
         efficiency = mean over the last half of RMSE / sqrt(PCRLB) (bearing-only: its own bound); \
         NEES 1st / bias 1st = mean NEES and largest |mean error| (m) over the first half"
    );
}

fn write_json(
    path: &Path,
    report: &MonteCarloReport,
    requested: &[Requested],
    summaries: &[FilterSummary],
    gate: Option<f64>,
) -> Result<()> {
    let filters = requested
        .iter()
        .zip(&report.filters)
        .zip(summaries)
        .map(|((r, f), s)| (r.label.as_str(), json_filter(f, s)))
        .collect();
    let doc = JsonReport {
        scenario: &report.scenario,
        runs: report.runs,
        seed: report.seed,
        truth: &report.truth,
        gate_probability: gate,
        times_s: &report.times_s,
        pcrlb_position_m: &report.pcrlb_position_m,
        pcrlb_bearing_only_position_m: &report.pcrlb_bearing_only_position_m,
        pcrlb_averaged_position_m: &report.pcrlb_averaged_position_m,
        pcrlb_averaged_bearing_only_position_m: &report.pcrlb_averaged_bearing_only_position_m,
        filters,
    };
    let text = serde_json::to_string_pretty(&doc)?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    tracing::info!(path = %path.display(), "wrote JSON");
    Ok(())
}

fn json_filter<'a>(f: &'a FilterSeries, s: &FilterSummary) -> JsonFilter<'a> {
    JsonFilter {
        estimator: f.kind.name(),
        rmse_position_m: &f.rmse_position_m,
        mean_error_position_m: &f.mean_error_position_m,
        nees_mean: &f.nees_mean,
        final_rmse_m: s.final_rmse_m,
        rmse_at_1_2_5_s: s.rmse_at_1_2_5_s,
        nees_mean_last_half: s.nees_mean_last_half,
        nees_mean_first_half: s.nees_mean_first_half,
        nees_dof: f.nees_dof,
        nees_band_95: s.nees_band_95,
        efficiency_last_half: s.efficiency_last_half,
        max_bias_first_half_m: s.max_bias_first_half_m,
        full_updates: f.full_updates,
        bearing_only_updates: f.bearing_only_updates,
        rejected: f.rejected,
        errors: f.errors,
    }
}

fn write_csv(dir: &Path, report: &MonteCarloReport, requested: &[Requested]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (r, f) in requested.iter().zip(&report.filters) {
        let bound = if f.kind.uses_strength() {
            &report.pcrlb_position_m
        } else {
            &report.pcrlb_bearing_only_position_m
        };
        let mut text = String::from(
            "time_s,rmse_position_m,mean_error_position_m,nees_mean,pcrlb_position_m\n",
        );
        for (k, t) in report.times_s.iter().enumerate() {
            text.push_str(&format!(
                "{t},{},{},{},{}\n",
                f.rmse_position_m[k], f.mean_error_position_m[k], f.nees_mean[k], bound[k]
            ));
        }
        let path = dir.join(format!(
            "{}_{}_{}.csv",
            report.scenario, report.truth, r.label
        ));
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    tracing::info!(dir = %dir.display(), "wrote CSV");
    Ok(())
}

/// Prints the study as a table.
fn print_closed_loop(report: &ClosedLoopReport) {
    println!(
        "scenario pursuit-closed ({}), {} runs per estimator, seed {}, {:.0} s a run, capture within {:.1} m",
        report.config.display(),
        report.runs,
        report.seed,
        report.duration_s,
        report.capture_distance_m
    );
    println!(
        "{:<18} {:>8} {:>14} {:>12} {:>9} {:>10} {:>12} {:>11} {:>7}",
        "estimator",
        "capture",
        "tracking then",
        "t median s",
        "t p90 s",
        "closest m",
        "final dist m",
        "final err m",
        "losses"
    );
    let t = |v: Option<f64>| v.map_or("-".to_owned(), |t| format!("{t:.2}"));
    for (label, f) in &report.filters {
        println!(
            "{:<18} {:>8.2} {:>14.2} {:>12} {:>9} {:>10.2} {:>12.2} {:>11.2} {:>7.2}",
            label,
            f.capture_rate,
            f.tracking_at_capture_rate,
            t(f.time_to_capture_s),
            t(f.time_to_capture_p90_s),
            f.closest_approach_median_m,
            f.final_distance_median_m,
            f.final_error_median_m,
            f.track_losses_mean
        );
    }
    println!(
        "capture = the 3-D distance within standoff + 0.5 m before the end; tracking then = of the \
         captures, those whose track was `tracking` (not flown in on the acquisition bearing); \
         medians over all runs"
    );
}

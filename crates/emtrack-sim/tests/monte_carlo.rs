//! The estimator claims, checked against seeded Monte Carlo figures (100 runs, as the paper).
//!
//! - Reproduction (`--truth paper`): bearing-only diverges in the radial scenario, the paper's
//!   filter and the default converge; on the circle all converge.
//! - Consistency and efficiency (`--truth consistent`): the default's mean NEES over the last
//!   half lies in the two-sided 95 % band of 100 runs and its RMSE is within 10 % of the
//!   posterior Cramér–Rao bound; the paper's filter is over-confident.
//! - Determinism: the same seed gives the same numbers whatever the thread count.

use emtrack_core::filter::FilterKind;
use emtrack_sim::{MonteCarloConfig, MonteCarloReport, Scenario, ScenarioKind, TruthMode, run};

const FILTERS: [FilterKind; 3] = [
    FilterKind::BearingOnly,
    FilterKind::Paper,
    FilterKind::DEFAULT,
];

fn study(kind: ScenarioKind, truth: TruthMode) -> MonteCarloReport {
    let config = MonteCarloConfig::paper(Scenario::new(kind), truth, 7, FILTERS.to_vec());
    run(&config, &|| {}).expect("valid study")
}

fn final_rmse(report: &MonteCarloReport, kind: FilterKind) -> f64 {
    let series = report.filters.iter().find(|f| f.kind == kind).expect("ran");
    report.summary(series).final_rmse_m
}

#[test]
fn radial_motion_defeats_bearing_only_but_not_bearing_strength() {
    let r = study(ScenarioKind::Radial, TruthMode::Paper);
    let bo = final_rmse(&r, FilterKind::BearingOnly);
    assert!(bo > 1.0, "bearing-only final RMSE {bo} m should diverge");
    for kind in [FilterKind::Paper, FilterKind::DEFAULT] {
        let e = final_rmse(&r, kind);
        assert!(e < 0.05, "{kind} final RMSE {e} m");
    }
}

#[test]
fn on_the_circle_every_estimator_converges() {
    let r = study(ScenarioKind::Circle, TruthMode::Paper);
    for kind in FILTERS {
        let e = final_rmse(&r, kind);
        assert!(e < 0.05, "{kind} final RMSE {e} m");
    }
}

#[test]
fn the_default_is_consistent_and_efficient_and_the_paper_filter_is_not() {
    for scenario in [ScenarioKind::Radial, ScenarioKind::Circle] {
        let r = study(scenario, TruthMode::Consistent);
        for series in &r.filters {
            let s = r.summary(series);
            let (lo, hi) = s.nees_band_95;
            match series.kind {
                FilterKind::DEFAULT => {
                    assert_eq!(series.nees_dof, 7);
                    assert!(
                        (lo..=hi).contains(&s.nees_mean_last_half),
                        "{scenario}: default NEES {} outside [{lo}, {hi}]",
                        s.nees_mean_last_half
                    );
                    assert!(
                        s.efficiency_last_half <= 1.10,
                        "{scenario}: default efficiency {}",
                        s.efficiency_last_half
                    );
                    assert!(
                        s.efficiency_last_half > 0.9,
                        "better than the bound is a bug"
                    );
                }
                FilterKind::Paper => {
                    assert!(
                        s.nees_mean_last_half > 2.0 * hi,
                        "{scenario}: paper NEES {} should be over-confident",
                        s.nees_mean_last_half
                    );
                    assert!(s.efficiency_last_half > 1.5, "{scenario}: paper biased");
                }
                _ => {}
            }
            assert_eq!(series.errors, 0, "{scenario}: {} had errors", series.kind);
        }
    }
}

/// The fair baseline: a bearing-only EKF does better than the pseudo-linear bearing-only filter
/// on the radial runs (measured: 1.60 m against 2.55 m final RMSE, seed 7), and bearing-strength
/// still beats it by two orders of magnitude (0.014 m), because along the line of sight bearings
/// cannot see range however they are filtered.
#[test]
fn the_bearing_only_ekf_is_the_fair_baseline_and_bearing_strength_still_wins() {
    let filters = vec![
        FilterKind::BearingOnly,
        FilterKind::BearingOnlyEkf,
        FilterKind::DEFAULT,
    ];
    let config = MonteCarloConfig::paper(
        Scenario::new(ScenarioKind::Radial),
        TruthMode::Consistent,
        7,
        filters,
    );
    let r = run(&config, &|| {}).expect("valid study");
    let plkf = final_rmse(&r, FilterKind::BearingOnly);
    let ekf = final_rmse(&r, FilterKind::BearingOnlyEkf);
    let default = final_rmse(&r, FilterKind::DEFAULT);
    eprintln!(
        "radial, consistent truth: bearing-only {plkf} m, bearing-only-ekf {ekf} m, default {default} m"
    );
    assert!(
        ekf < 0.75 * plkf,
        "bearing-only-ekf {ekf} m vs pseudo-linear {plkf} m"
    );
    assert!(
        default < 0.1 * ekf,
        "default {default} m vs bearing-only-ekf {ekf} m"
    );
    let series = r
        .filters
        .iter()
        .find(|f| f.kind == FilterKind::BearingOnlyEkf)
        .expect("ran");
    assert_eq!(series.nees_dof, 6);
    assert_eq!(series.errors, 0);
}

#[test]
fn moving_emitter_in_3d_is_tracked_consistently() {
    let config = MonteCarloConfig::paper(
        Scenario::new(ScenarioKind::Pursuit3d),
        TruthMode::Consistent,
        7,
        vec![FilterKind::DEFAULT],
    );
    let r = run(&config, &|| {}).expect("valid");
    let s = r.summary(&r.filters[0]);
    let (lo, hi) = s.nees_band_95;
    assert!(
        (lo..=hi).contains(&s.nees_mean_last_half),
        "NEES {}",
        s.nees_mean_last_half
    );
    assert!(
        (0.85..=1.10).contains(&s.efficiency_last_half),
        "efficiency {}",
        s.efficiency_last_half
    );
    assert!(s.final_rmse_m < 0.2, "final RMSE {}", s.final_rmse_m);
}

#[test]
fn the_same_seed_gives_the_same_numbers_on_any_thread_count() {
    let mut config = MonteCarloConfig::paper(
        Scenario::new(ScenarioKind::Radial),
        TruthMode::Consistent,
        42,
        FILTERS.to_vec(),
    );
    config.runs = 12;
    config.threads = 1;
    let one = run(&config, &|| {}).expect("valid");
    config.threads = 3;
    let three = run(&config, &|| {}).expect("valid");
    for (a, b) in one.filters.iter().zip(&three.filters) {
        assert_eq!(a.rmse_position_m, b.rmse_position_m);
        assert_eq!(a.nees_mean, b.nees_mean);
    }
    assert_eq!(one.pcrlb_position_m, three.pcrlb_position_m);
    config.seed = 43;
    let other = run(&config, &|| {}).expect("valid");
    assert_ne!(
        one.filters[2].rmse_position_m,
        other.filters[2].rmse_position_m
    );
}

#[test]
fn progress_is_reported_once_per_run() {
    let mut config = MonteCarloConfig::paper(
        Scenario::new(ScenarioKind::Approach),
        TruthMode::Paper,
        1,
        vec![FilterKind::DEFAULT],
    );
    config.runs = 9;
    let count = std::sync::atomic::AtomicUsize::new(0);
    run(&config, &|| {
        count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .expect("valid");
    assert_eq!(count.into_inner(), 9);
}

#[test]
fn impossible_studies_are_refused() {
    let mut config = MonteCarloConfig::paper(
        Scenario::new(ScenarioKind::Circle),
        TruthMode::Paper,
        1,
        vec![],
    );
    assert!(run(&config, &|| {}).is_err(), "no filter");
    config.filters = vec![FilterKind::DEFAULT];
    config.runs = 0;
    assert!(run(&config, &|| {}).is_err(), "no run");
    config.runs = 2;
    config.gate_probability = Some(2.0);
    assert!(run(&config, &|| {}).is_err(), "bad gate");
}

/// Efficiency is computed against the mean of the runs' own bounds; the bound of one recursion
/// on the information averaged over the runs is never above it (the inverse of an average
/// information is at most the average of the inverses) and, for bearing-only along the line
/// of sight, far below: the runs' different truths make observable together what no single
/// run observes.
#[test]
fn the_per_run_bound_is_never_below_the_averaged_one_and_much_above_it_for_bearing_only() {
    let config = MonteCarloConfig::paper(
        Scenario::new(ScenarioKind::Radial),
        TruthMode::Consistent,
        7,
        vec![FilterKind::BearingOnlyEkf],
    );
    let r = run(&config, &|| {}).expect("valid study");
    for (per_run, averaged) in [
        (&r.pcrlb_position_m, &r.pcrlb_averaged_position_m),
        (
            &r.pcrlb_bearing_only_position_m,
            &r.pcrlb_averaged_bearing_only_position_m,
        ),
    ] {
        for (k, (p, a)) in per_run.iter().zip(averaged).enumerate() {
            assert!(
                p >= &(a * (1.0 - 1e-9)),
                "frame {k}: per-run {p} < averaged {a}"
            );
        }
    }
    let (p, a) = (
        r.pcrlb_bearing_only_position_m
            .last()
            .copied()
            .expect("frames"),
        r.pcrlb_averaged_bearing_only_position_m
            .last()
            .copied()
            .expect("frames"),
    );
    eprintln!("radial end, bearing-only bound: per-run {p} m, averaged {a} m");
    assert!(p > 3.0 * a, "per-run {p} m vs averaged {a} m");
}

//! `emtrack sim` end to end: the real binary, the acceptance figures of the estimation core, and
//! every output it writes (table, JSON, CSV, PNG).

use std::process::Command;

use emtrack_tests::summary::number as num;
use emtrack_tests::{TempDir, binary, succeed};
use serde_json::Value;

fn sim(args: &[&str], dir: &TempDir) -> (String, Value) {
    let json = dir.path().join("out.json");
    let out = succeed(
        Command::new(binary("emtrack"))
            .arg("sim")
            .args(args)
            .arg("--json")
            .arg(&json),
    );
    let doc = serde_json::from_str(&std::fs::read_to_string(&json).expect("json written"))
        .expect("valid JSON");
    (String::from_utf8_lossy(&out.stdout).into_owned(), doc)
}

#[test]
fn radial_paper_truth_reproduces_the_paper() {
    let dir = TempDir::new("sim-radial");
    let (table, doc) = sim(
        &[
            "--scenario",
            "radial",
            "--runs",
            "100",
            "--seed",
            "7",
            "--truth",
            "paper",
            "--filters",
            "bearing-only,paper,default",
        ],
        &dir,
    );
    for key in [
        "scenario",
        "runs",
        "seed",
        "truth",
        "times_s",
        "pcrlb_position_m",
        "filters",
    ] {
        assert!(doc.get(key).is_some(), "JSON lacks `{key}`");
    }
    assert_eq!(doc["scenario"], "radial");
    assert_eq!(doc["truth"], "paper");
    assert_eq!(doc["runs"], 100);
    assert_eq!(doc["seed"], 7);
    let frames = doc["times_s"].as_array().expect("array").len();
    assert_eq!(frames, 600);
    assert_eq!(
        doc["pcrlb_position_m"].as_array().expect("array").len(),
        frames
    );
    let f = &doc["filters"];
    for name in ["bearing-only", "paper", "default"] {
        for key in [
            "rmse_position_m",
            "final_rmse_m",
            "nees_mean_last_half",
            "nees_dof",
            "efficiency_last_half",
        ] {
            assert!(f[name].get(key).is_some(), "filters.{name} lacks `{key}`");
        }
        assert_eq!(
            f[name]["rmse_position_m"].as_array().expect("array").len(),
            frames
        );
    }
    assert!(num(&f["bearing-only"], "final_rmse_m") > 1.0);
    assert!(num(&f["paper"], "final_rmse_m") < 0.05);
    assert!(num(&f["default"], "final_rmse_m") < 0.05);
    assert_eq!(f["default"]["estimator"], "ekf");
    assert_eq!(f["default"]["nees_dof"], 7);
    assert_eq!(f["bearing-only"]["nees_dof"], 6);
    assert!(
        table.contains("default (ekf)") && table.contains("sqrt(PCRLB)"),
        "{table}"
    );
}

#[test]
fn consistent_truth_default_is_in_the_nees_band_and_near_the_bound() {
    for scenario in ["radial", "circle"] {
        let dir = TempDir::new("sim-consistent");
        let (_, doc) = sim(
            &[
                "--scenario",
                scenario,
                "--truth",
                "consistent",
                "--filters",
                "paper,default",
            ],
            &dir,
        );
        let d = &doc["filters"]["default"];
        let nees = num(d, "nees_mean_last_half");
        assert!((6.286..=7.752).contains(&nees), "{scenario}: NEES {nees}");
        let eff = num(d, "efficiency_last_half");
        assert!(eff <= 1.10, "{scenario}: efficiency {eff}");
        assert!(num(&doc["filters"]["paper"], "nees_mean_last_half") > 7.752);
    }
}

#[test]
fn plot_and_csv_are_written() {
    let dir = TempDir::new("sim-outputs");
    let png = dir.path().join("plot.png");
    let csv = dir.path().join("csv");
    let out = Command::new(binary("emtrack"))
        .args([
            "sim",
            "--scenario",
            "circle",
            "--runs",
            "10",
            "--filters",
            "bearing-only,default",
        ])
        .arg("--plot")
        .arg(&png)
        .arg("--csv")
        .arg(&csv)
        .output()
        .expect("emtrack runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&png).expect("png written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    assert!(
        bytes.len() > 20_000,
        "suspiciously small plot: {} bytes",
        bytes.len()
    );
    for name in ["bearing-only", "default"] {
        let text = std::fs::read_to_string(csv.join(format!("circle_paper_{name}.csv")))
            .expect("csv written");
        let mut lines = text.lines();
        assert_eq!(
            lines.next(),
            Some("time_s,rmse_position_m,mean_error_position_m,nees_mean,pcrlb_position_m")
        );
        assert_eq!(lines.count(), 500);
    }
}

/// The closed loop of `config/pursuit.toml` as a Monte Carlo, the 100 runs at seed 7:
/// the same seed gives the same figures, the default captures at least 95 % of the runs, and
/// against the bearing-only EKF the default is the filter that knows where the
/// emitter is when the vehicle gets there: its captures are made while tracking and its final
/// estimate is better, where the bearing-only EKF mostly flies in along the acquisition bearing.
#[test]
fn the_closed_loop_study_is_seeded_and_the_default_captures_while_tracking() {
    let dir = TempDir::new("sim-closed");
    let config = emtrack_tests::config_dir().join("pursuit.toml");
    let args = [
        "--scenario",
        "pursuit-closed",
        "--config",
        config.to_str().expect("a UTF-8 path"),
        "--runs",
        "100",
        "--seed",
        "7",
        "--filters",
        "bearing-only-ekf,default",
    ];
    let (table, first) = sim(&args, &dir);
    let (_, second) = sim(&args, &dir);
    assert_eq!(first, second, "seeded");
    assert!(table.contains("capture"), "{table}");
    let default = &first["filters"]["default"];
    let baseline = &first["filters"]["bearing-only-ekf"];
    for f in [default, baseline] {
        let rate = num(f, "capture_rate");
        assert!((0.0..=1.0).contains(&rate), "{f}");
        if rate > 0.0 {
            assert!(num(f, "time_to_capture_s") > 0.0, "{f}");
        }
    }
    // The figure for these 100 seeded runs (docs/vehicle.md has the table).
    assert!(num(default, "capture_rate") >= 0.95, "{default}");
    assert!(num(default, "tracking_at_capture_rate") >= 0.9, "{default}");
    // And it holds the standoff rather than creeping inside it (following the emitter at the
    // standoff, without the orbit, came within 3.5 m and lost 0.58 tracks a run).
    assert!(
        num(default, "closest_approach_median_m") >= 4.5,
        "{default}"
    );
    assert!(num(default, "track_losses_mean") < 0.2, "{default}");
    assert!(
        num(baseline, "tracking_at_capture_rate") < num(default, "tracking_at_capture_rate"),
        "{baseline} vs {default}"
    );
    assert!(
        num(default, "final_error_median_m") < num(baseline, "final_error_median_m"),
        "{default} vs {baseline}"
    );
}

/// The scene study's JSON of one front end.
fn front_end<'a>(doc: &'a Value, name: &str) -> &'a Value {
    let v = &doc[name];
    assert!(v.is_object(), "JSON lacks `{name}`: {doc}");
    v
}

#[test]
fn in_the_clutter_scene_the_chosen_track_is_the_emitter_and_todays_front_end_loses_it() {
    let dir = TempDir::new("sim-clutter");
    let (table, doc) = sim(
        &["--scenario", "clutter", "--runs", "100", "--seed", "7"],
        &dir,
    );
    assert!(
        table.contains("all candidates") && table.contains("brightest only"),
        "{table}"
    );
    assert_eq!(
        (doc["runs"].as_u64(), doc["seed"].as_u64()),
        (Some(100), Some(7))
    );
    let all = front_end(&doc, "all_candidates");
    assert!(num(all, "chosen_is_pursued") >= 0.99, "{all}");
    assert!(num(all, "false_tracks_per_run") <= 0.1, "{all}");
    assert!(num(all, "gospa_mean") > 0.0, "{all}");
    let brightest = front_end(&doc, "brightest");
    assert!(num(brightest, "pursued_held") < 0.05, "{brightest}");
}

#[test]
fn in_the_crossing_scene_both_emitters_are_confirmed_and_keep_their_ids() {
    let dir = TempDir::new("sim-crossing");
    let (_, doc) = sim(
        &["--scenario", "crossing", "--runs", "100", "--seed", "7"],
        &dir,
    );
    let all = front_end(&doc, "all_candidates");
    assert_eq!(num(all, "runs_all_tracked"), 1.0, "{all}");
    assert!(num(all, "runs_without_swap") >= 0.95, "{all}");
    assert_eq!(doc["lights"], serde_json::json!(["near", "far"]));
}

#[test]
fn an_unknown_scene_is_refused_with_the_names() {
    let out = Command::new(binary("emtrack"))
        .args(["sim", "--scenario", "fog"])
        .output()
        .expect("emtrack runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("pursuit-closed, clean, clutter, crossing, sun"),
        "{err}"
    );
}

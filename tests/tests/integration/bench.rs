//! `emtrack bench --quick` runs end to end on the real processes and writes every figure the
//! benchmark report needs. No speed is asserted here (speed is for the benchmark to measure on
//! a quiet machine, not for a test on a shared one): only that the figures exist, are sane, and
//! that the runs accounted for every frame and left nothing behind.

use std::path::Path;
use std::process::Command;

use emtrack_tests::{TempDir, alone, binary, config_dir};

fn number(v: &serde_json::Value, path: &str) -> f64 {
    let mut at = v;
    for key in path.split('.') {
        at = &at[key];
    }
    at.as_f64()
        .unwrap_or_else(|| panic!("`{path}` is not a number in the bench JSON: {at}"))
}

/// `pipeline.max_fps` of `p` is 0 (nothing sustained: a speed figure, possible on a starved
/// machine) or the highest of its `rates` that the bench marked sustained.
fn assert_one_of_the_rates_tried(p: &serde_json::Value, label: &str) {
    let max_fps = number(p, "max_fps");
    let rates = p["rates"].as_array().expect("rates");
    assert!(!rates.is_empty(), "{label}: no rate tried: {p}");
    let sustained = rates
        .iter()
        .filter(|r| r["sustained"] == true)
        .filter_map(|r| r["frame_rate_hz"].as_f64())
        .fold(0.0, f64::max);
    assert_eq!(
        max_fps, sustained,
        "{label}: max_fps against the rates tried: {p}"
    );
}

#[test]
fn the_quick_bench_measures_everything_and_cleans_up() {
    if !emtrack_tests::program(
        "nice",
        "runs the bench's command flooder below the pipeline",
    ) {
        return;
    }
    let _slot = alone();
    let dir = TempDir::new("bench");
    let json = dir.path().join("bench.json");
    let child = Command::new(binary("emtrack"))
        .args(["bench", "--quick", "--load", "1", "--json"])
        .arg(&json)
        .arg("--config")
        .arg(config_dir().join("demo.toml"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("emtrack bench starts");
    let pid = child.id();
    let out = child.wait_with_output().expect("emtrack bench ends");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "emtrack bench failed: {}\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("bench JSON")).expect("JSON");
    for key in [
        "detector.ns_per_frame",
        "detector.floor_ns_per_frame",
        "candidates.ns_per_frame",
        "candidates.floor_ns_per_frame",
        "filter.ns_per_update",
        "pipeline.latency_us.p50",
        "pipeline.latency_us.p90",
        "pipeline.latency_us.p99",
        "pipeline.latency_us.max",
        "remote.latency_us.p50",
        "remote.latency_us.p99",
        "hop_floor_us.p50",
        "restart_resume_s.detector",
        "restart_resume_s.estimator",
    ] {
        // A time of 0 cannot be measured: it would mean the figure was never taken.
        let v = number(&report, key);
        assert!(v.is_finite() && v > 0.0, "{key} = {v}");
    }
    // The highest sustained rate may be 0 on a starved machine (it is a speed figure), but it is
    // one of the rates tried, and one the bench judged sustained.
    assert_one_of_the_rates_tried(&report["pipeline"], "idle");
    for name in ["bearing-only", "paper", "ekf"] {
        assert!(number(&report, &format!("filter.by_name.{name}")) > 0.0);
    }
    let p = &report["pipeline"];
    // The 50 Hz run: every frame accounted for by the processes' own counts, none lost.
    assert_eq!(p["accounting"]["reconciled"], true, "{p}");
    assert_eq!(p["accounting"]["lost"], serde_json::json!({}), "{p}");
    // Every estimate of the window reached the bench's own subscriber, one per frame.
    assert_eq!(p["estimates_missed"], 0, "{p}");
    assert_eq!(p["window_measured"], p["window_frames"], "{p}");
    for name in ["camera", "detector", "estimator"] {
        let cpu = number(p, &format!("processes.{name}.cpu_percent"));
        assert!((0.0..100.0).contains(&cpu), "{name}: {cpu} %");
        assert!(number(p, &format!("processes.{name}.rss_kb")) > 0.0);
    }
    // Every rate tried accounted for its frames, sustained or not: what it lost was counted by
    // the process that lost it.
    for r in p["rates"].as_array().expect("rates") {
        assert_eq!(r["accounting"]["reconciled"], true, "{r}");
    }
    // Under load (`--load 1`: one busy loop, so that the rest of the suite does not follow half
    // a minute of both cores at full load): the same figures with the demo's real-time settings
    // and without them, each measured while the bench's own busy loop ran (their CPU time is the
    // loops' own account); every run accounted for its frames. Speeds are not asserted.
    let load = &report["load"];
    assert_eq!(load["loops"], 1, "{load}");
    for label in ["rt", "default"] {
        let l = &load[label];
        let p99 = number(l, "pipeline.latency_us.p99");
        assert!(p99.is_finite() && p99 > 0.0, "{label}: {l}");
        assert_one_of_the_rates_tried(&l["pipeline"], label);
        assert_eq!(
            l["pipeline"]["accounting"]["reconciled"], true,
            "{label}: {l}"
        );
        assert!(number(l, "busy_loops.cores_used") > 0.5, "{label}: {l}");
        assert_eq!(l["busy_loops"]["loops"], 1, "{label}: {l}");
    }
    assert!(
        number(load, "targets.rt_p99_over_idle_hop_floor_p99.measured") > 0.0,
        "{load}"
    );
    // The command flood: both links were flooded, the gateway counted every refusal, and no
    // more commands reached the estimator than its rate limit lets through (5 a second, with a
    // burst of 5), while estimates kept their rate.
    let flood = &report["flood"];
    assert!(
        number(flood, "pushed.unauthenticated.sent") > 100.0,
        "{flood}"
    );
    assert!(
        number(flood, "pushed.authenticated.sent") > 100.0,
        "{flood}"
    );
    assert!(number(flood, "commands_unauthenticated") > 100.0, "{flood}");
    assert!(number(flood, "commands_rate_limited") > 100.0, "{flood}");
    let applied = number(flood, "commands_applied");
    assert!(
        applied >= 1.0 && applied <= 5.0 * number(flood, "run_s") + 5.0,
        "{flood}"
    );
    // The pipeline under the flood: every frame an estimate, each seen by the bench.
    assert_eq!(flood["accounting_with"]["reconciled"], true, "{flood}");
    assert_eq!(
        flood["accounting_with"]["lost"],
        serde_json::json!({}),
        "{flood}"
    );
    assert_eq!(flood["estimates_missed_with"], 0, "{flood}");
    // The recorder beside the 50 Hz pipeline: each configuration wrote a file, recorded what
    // it was asked to (the counts are the recorder's own), and the pipeline kept its frames.
    let recorder = &report["recorder"];
    for variant in [
        "default",
        "uncompressed",
        "view_only",
        "view_only_uncompressed",
    ] {
        let r = &recorder[variant];
        let cpu = number(r, "cpu_percent");
        assert!(cpu > 0.0 && cpu < 100.0, "{variant}: {r}");
        assert!(number(r, "file_bytes") > 0.0, "{variant}: {r}");
        assert!(number(r, "counters.estimates") > 100.0, "{variant}: {r}");
        assert_eq!(r["counters"]["write_failures"], 0, "{variant}: {r}");
        assert_eq!(r["accounted"], true, "{variant}: {r}");
        let frames = number(r, "counters.frames");
        assert_eq!(
            frames > 0.0,
            r["variant"]["frames"] == true,
            "{variant}: frames recorded natively: {r}"
        );
    }
    // zstd shrinks the demo's frames (the same stream, compressed and not).
    assert!(
        number(recorder, "default.file_mb_per_s")
            < 0.8 * number(recorder, "uncompressed.file_mb_per_s"),
        "{recorder}"
    );
    assert!(number(&report, "targets.recorder_cpu_percent.measured") > 0.0);
    // The default recording replayed at speed max (3 times): the recorded estimates again, bit
    // for bit, each replay faster than the flight (how much faster is the bench's figure,
    // judged against its target in BENCHMARKS.md, not here).
    let replay = &report["replay"];
    assert_eq!(replay["identical"], true, "{replay}");
    assert!(number(replay, "estimates") > 100.0, "{replay}");
    let speedups = replay["speedups"].as_array().expect("speedups");
    assert_eq!(speedups.len(), 3, "{replay}");
    assert!(
        speedups.iter().all(|x| x.as_f64().is_some_and(|x| x > 1.0)),
        "{replay}"
    );
    // The figure is the median of the three replays.
    let mut sorted: Vec<f64> = speedups.iter().filter_map(|x| x.as_f64()).collect();
    sorted.sort_by(f64::total_cmp);
    assert_eq!(number(replay, "speedup"), sorted[1], "{replay}");
    let prefix = format!("emtrack_bench_{pid}_");
    let left: Vec<_> = std::fs::read_dir(Path::new("/dev/shm"))
        .expect("/dev/shm")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.file_name())
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

/// `emtrack soak`, shortened (6 000 frames at 500 Hz, alone on the machine): it runs the real
/// pipeline, accounts for every frame (each one an estimate or a loss counted by the process
/// that lost it) and checks memory growth, and writes its figures. How many it lost is this
/// shared machine's speed, not a property of the code (on 2026-12-21 this VM lost 0–11 % at
/// 1 kHz, and 0.9 % at 500 Hz right after the bench, with and without real-time scheduling
/// alike), so the test runs it with `--max-loss-rate 1` and asserts the accounting, not the
/// loss; the 10^6-frame soak at 2 kHz with its 0.5 % bound is a separate command
/// (RELIABILITY.md).
#[test]
fn a_short_soak_accounts_for_every_frame_and_reports_memory() {
    let _slot = alone();
    let dir = TempDir::new("soak");
    let json = dir.path().join("soak.json");
    let out = Command::new(binary("emtrack"))
        .args([
            "soak",
            "--frames",
            "6000",
            "--rate",
            "500",
            "--warmup",
            "2",
            "--max-loss-rate",
            "1",
            "--json",
        ])
        .arg(&json)
        .arg("--config")
        .arg(config_dir().join("demo.toml"))
        .output()
        .expect("emtrack soak runs");
    assert!(
        out.status.success(),
        "emtrack soak failed: {}\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("soak JSON")).expect("JSON");
    assert_eq!(report["accounted"], true, "{report}");
    let run = &report["run"];
    assert!(number(run, "frames") >= 6000.0, "{run}");
    assert_eq!(run["accounting"]["reconciled"], true, "{run}");
    // Reported, from the processes' own counts: what was lost, by cause, adds up.
    let loss_rate = number(run, "accounting.loss_rate");
    let lost: f64 = run["accounting"]["lost"]
        .as_object()
        .expect("lost")
        .values()
        .filter_map(serde_json::Value::as_f64)
        .sum();
    assert!(
        (loss_rate - lost / number(run, "accounting.sent")).abs() < 1e-9,
        "{run}"
    );
    assert_eq!(report["max_loss_rate"], 1.0, "{report}");
    for name in ["camera", "detector", "estimator"] {
        let growth = number(run, &format!("processes.{name}.private_growth_kb"));
        assert!(growth <= 1024.0, "{name} grew {growth} kB");
    }
}

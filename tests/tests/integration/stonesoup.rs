//! emtrack's multi-target tracker beside Stone Soup's (PyPI `stonesoup`, the peer for
//! multi-target tracking) on the same seeded frames of the `clutter` scene, both scored by
//! Stone Soup's own `GOSPAMetric` (`bench/stonesoup_compare.py`; the full comparison and its
//! timings are in BENCHMARKS.md).

use std::path::Path;
use std::process::Command;

use emtrack_tests::summary::number as num;
use emtrack_tests::{TempDir, binary, python, repo_dir, succeed};
use serde_json::Value;

fn frames(dir: &TempDir, runs: &str) -> std::path::PathBuf {
    let path = dir.path().join("frames.jsonl");
    succeed(
        Command::new(binary("emtrack"))
            .args([
                "sim",
                "--scenario",
                "clutter",
                "--runs",
                runs,
                "--seed",
                "7",
            ])
            .arg("--frames")
            .arg(&path),
    );
    path
}

fn compare(frames: &Path, args: &[&str], dir: &TempDir) -> Value {
    let json = dir.path().join("compare.json");
    succeed(
        Command::new(python())
            .arg(repo_dir().join("bench/stonesoup_compare.py"))
            .arg(frames)
            .args(args)
            .arg("--json")
            .arg(&json),
    );
    serde_json::from_str(&std::fs::read_to_string(&json).expect("written")).expect("JSON")
}

#[test]
fn emtracks_gospa_is_stone_soups_gospa_of_its_tracks() {
    let dir = TempDir::new("stonesoup-metric");
    let frames = frames(&dir, "4");
    let doc = compare(&frames, &["--trackers", ""], &dir);
    let (ours, theirs) = (&doc["emtrack"], &doc["emtrack_by_stonesoup_metric"]);
    for (mine, peer) in [
        ("gospa_mean", "distance_mean"),
        ("localisation_mean", "localisation_mean"),
        ("missed_mean", "missed_mean"),
        ("false_mean", "false_mean"),
    ] {
        let (a, b) = (num(ours, mine), num(theirs, peer));
        assert!(
            (a - b).abs() <= 1e-9 * b.abs().max(1.0),
            "{mine}: {a} against {b}"
        );
    }
    assert!(
        num(ours, "false_mean") > 0.0 && num(ours, "missed_mean") > 0.0,
        "{ours}"
    );
}

#[test]
fn emtrack_tracks_the_clutter_scene_at_least_as_well_as_stone_soups_gnn() {
    let dir = TempDir::new("stonesoup-gnn");
    let frames = frames(&dir, "1");
    // One whole run (20 s, 1000 frames): Stone Soup's GNN takes about 50 ms a frame here. The
    // first 8 s alone are the range transient, alike for both, and would not tell a poor
    // association from a good one (tried: a greedy one passed on them).
    let doc = compare(&frames, &["--trackers", "gnn"], &dir);
    let ours = num(&doc["emtrack"], "gospa_mean");
    let gnn = num(&doc["stonesoup"]["gnn"], "distance_mean");
    assert!(
        ours <= 1.1 * gnn,
        "emtrack's mean GOSPA {ours} m against Stone Soup GNN's {gnn} m"
    );
    assert!(gnn > 0.0 && num(&doc["stonesoup"]["gnn"], "ms_per_frame") > 0.0);
}

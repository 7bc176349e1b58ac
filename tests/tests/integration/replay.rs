//! Replay for real: the demo recorded, then `emtrack replay` on the recording, which starts the
//! real detector and estimator again behind a camera replaying the file. With the recording's
//! own config the replayed estimates must equal the recorded ones bit for bit, twice, at speed
//! max and paced in time; with another filter setting they must differ and say where; and a
//! recording a replay cannot run (no frames, not MCAP) is refused with the reason.

use std::ffi::OsString;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use emtrack_tests::summary::{count, counter, reconciled};
use emtrack_tests::{
    Pipeline, TempDir, binary, demo_config, pipeline_slot, process, read_count, read_mcap, unique,
};
use serde_json::Value;

/// Runs `emtrack replay FILE ARGS... --summary dir/<tag>.json` on a prefix of its own; its exit
/// status, stderr and summary.
fn replay(file: &Path, dir: &Path, tag: &str, args: &[&OsString]) -> (bool, String, Value) {
    let summary = dir.join(format!("{tag}.json"));
    let out = Command::new(binary("emtrack"))
        .arg("replay")
        .arg(file)
        .args(args)
        .arg("--summary")
        .arg(&summary)
        .arg("--iceoryx2-prefix")
        .arg(format!("emtrack_replay_{}_", unique()))
        .output()
        .expect("emtrack replay runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let value = std::fs::read(&summary)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(Value::Null);
    (out.status.success(), stderr, value)
}

#[test]
fn a_replayed_flight_reproduces_its_estimates_bit_for_bit_and_another_config_departs() {
    let _slot = pipeline_slot();
    let dir = TempDir::new("replay");
    let file = dir.path().join("r.mcap");
    let (config, iso) = demo_config();
    let args = [OsString::from("--record"), file.clone().into()];
    // Kept until the replays are done: the recording names the run config this run wrote.
    let mut run = Pipeline::start_with_args(&config, &iso, 8.0, &args);
    let live = run.finish_ok(Duration::from_secs(60));
    reconciled(&live);
    let measured = counter(&live, "estimator", "measurements");
    assert!(measured >= 300, "{measured} measurements in 8 s");
    for lost in ["estimator_inputs_lost", "frames_lost"] {
        assert_eq!(
            counter(&live, "recorder", lost),
            0,
            "{lost}: {:#}\n{}",
            live["processes"],
            run.output()
        );
    }

    // Twice with the recording's own config, at speed max: every estimate that answered a
    // measurement, bit-identical, and one digest.
    let out = dir.path().join("out.mcap");
    let keep = [&OsString::from("--record"), &out.clone().into_os_string()];
    let mut digests = Vec::new();
    for (tag, extra) in [("max1", &keep[..]), ("max2", &[][..])] {
        let (ok, stderr, s) = replay(&file, dir.path(), tag, extra);
        assert!(ok, "{tag}: {stderr}\n{s:#}");
        reconciled(&s);
        let r = &s["replay"];
        let e = &r["estimates"];
        assert_eq!(r["consumption_recorded"], true, "{r:#}");
        assert_eq!(r["complete"], true, "{r:#}");
        assert_eq!(count(e, "recorded"), measured, "{e:#}");
        assert_eq!(count(e, "replayed"), measured, "{e:#}");
        assert_eq!(count(e, "identical"), measured, "{tag}: {e:#}");
        assert!(e["first_difference"].is_null(), "{e:#}");
        // The replay's camera replayed what the recorded detector measured, and waited for
        // every frame's estimate.
        assert_eq!(counter(&s, "camera", "frames_replayed"), measured);
        assert_eq!(counter(&s, "camera", "consumption_timeouts"), 0);
        assert_eq!(counter(&s, "camera", "exact_plan"), 1);
        assert_eq!(counter(&s, "estimator", "measurements"), measured);
        assert!(r["speedup"].as_f64().is_some_and(|x| x > 1.0), "{r:#}");
        digests.push(e["digest"].clone());
    }
    assert_eq!(digests[0], digests[1]);
    // The replay's own recording, read by the independent reader: as many estimates as its
    // estimator made.
    let r = read_mcap(&out, false);
    assert_eq!(
        read_count(&r, &format!("/{}/target0/estimate", iso.bus.namespace)),
        measured
    );

    // It holds no frames (a replay records none): not replayed, and the reason given.
    let (ok, stderr, _) = replay(&out, dir.path(), "no_frames", &[]);
    assert!(!ok && stderr.contains("holds no native frames"), "{stderr}");

    // Paced in time (5× real time): the same estimates.
    let (ok, stderr, s) = replay(
        &file,
        dir.path(),
        "paced",
        &[&"--speed".into(), &"5".into()],
    );
    assert!(ok, "{stderr}\n{s:#}");
    assert_eq!(count(&s["replay"]["estimates"], "identical"), measured);
    assert_eq!(s["replay"]["estimates"]["digest"], digests[0]);
    let speedup = s["replay"]["speedup"].as_f64().expect("speedup");
    assert!(speedup < 5.5, "paced at 5×, ran at {speedup}×");

    // Another noise model on the same flight: it departs, and says where.
    let mut other = config.clone();
    let noise = process(&mut other, "estimator")
        .get_mut("config")
        .and_then(|c| c.get_mut("tracker"))
        .and_then(|t| t.get_mut("noise"))
        .and_then(|n| n.as_table_mut())
        .expect("[process.config.tracker.noise]");
    noise.insert("bearing_sigma".into(), 0.003.into());
    let other_file = dir.path().join("other.toml");
    std::fs::write(&other_file, toml::to_string(&other).expect("toml")).expect("written");
    let (ok, stderr, s) = replay(
        &file,
        dir.path(),
        "other",
        &[&"--config".into(), &other_file.clone().into_os_string()],
    );
    assert!(ok, "{stderr}\n{s:#}");
    let e = &s["replay"]["estimates"];
    assert_eq!(count(e, "replayed"), measured, "{e:#}");
    assert!(count(e, "identical") < measured / 2, "{e:#}");
    assert!(
        e["first_difference"]["fields"]
            .as_array()
            .is_some_and(|f| f.iter().any(|x| x == "covariance")),
        "{e:#}"
    );
    assert!(
        e["max_position_difference_m"]
            .as_f64()
            .is_some_and(|d| d > 0.0),
        "{e:#}"
    );
    assert_ne!(e["digest"], digests[0]);
    drop(run);
}

/// A recording of the demo, made once for the tests that only need one.
fn a_recording(dir: &Path) -> std::path::PathBuf {
    let file = dir.join("r.mcap");
    let (config, iso) = demo_config();
    let args = [OsString::from("--record"), file.clone().into()];
    let mut run = Pipeline::start_with_args(&config, &iso, 2.0, &args);
    run.finish_ok(Duration::from_secs(60));
    file
}

#[test]
fn a_replay_whose_frames_nobody_consumes_ends_with_the_reason() {
    let _slot = pipeline_slot();
    let dir = TempDir::new("replay_unconsumed");
    let file = a_recording(dir.path());
    // The demo without its estimator: the replayed frames are measured and never estimated.
    let (mut config, _) = demo_config();
    config
        .get_mut("process")
        .and_then(|p| p.as_array_mut())
        .expect("[[process]]")
        .retain(|p| p.get("name").and_then(|n| n.as_str()) != Some("estimator"));
    let path = dir.path().join("no_estimator.toml");
    std::fs::write(&path, toml::to_string(&config).expect("toml")).expect("written");
    let (ok, stderr, s) = replay(
        &file,
        dir.path(),
        "unconsumed",
        &[
            &"--config".into(),
            &path.into_os_string(),
            &"--wait-ms".into(),
            &"200".into(),
        ],
    );
    assert!(!ok, "{stderr}");
    assert!(stderr.contains("were not consumed"), "{stderr}");
    assert_eq!(s["healthy"], false, "{s:#}");
    assert!(
        s["unhealthy"].to_string().contains("camera failed"),
        "{:#}",
        s["unhealthy"]
    );
    assert_eq!(counter(&s, "camera", "consumption_timeouts"), 5);
}

#[test]
fn what_a_replay_cannot_run_is_refused_with_the_reason() {
    let dir = TempDir::new("replay_refused");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an MCAP file").expect("written");
    let (ok, stderr, _) = replay(&junk, dir.path(), "junk", &[]);
    assert!(
        !ok && stderr.contains("not a readable MCAP file"),
        "{stderr}"
    );
    let missing = dir.path().join("missing.mcap");
    let (ok, stderr, _) = replay(&missing, dir.path(), "missing", &[]);
    assert!(!ok && stderr.contains("missing.mcap"), "{stderr}");
    let (ok, stderr, _) = replay(
        &junk,
        dir.path(),
        "speed",
        &[&"--speed".into(), &"0".into()],
    );
    assert!(!ok && stderr.contains("--speed 0"), "{stderr}");
}

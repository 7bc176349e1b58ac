//! The flight recorder for real: the demo pipeline recorded into MCAP and the file read back by
//! an independent reader (PyPI's `mcap` with its protobuf decoder and Foxglove's schemas,
//! `tests/python/read_mcap.py`), the counts checked against those of the processes that did the
//! work. Then the faults a recorder must survive without touching the flight: SIGKILL, SIGSTOP,
//! a file that stops taking data, and a path it must refuse before anything starts.

use std::ffi::OsString;
use std::process::Command;
use std::time::Duration;

use emtrack_tests::summary::{counter, reconciled};
use emtrack_tests::{
    Pipeline, TempDir, alone, binary, demo_config, pipeline_slot, read_count, read_mcap as read,
    repo_dir, with_recorder,
};
use serde_json::Value;

/// Messages the reader read on every channel.
fn read_total(r: &Value) -> u64 {
    r["channels"]
        .as_object()
        .map_or(0, |c| c.values().filter_map(|v| v["count"].as_u64()).sum())
}

#[test]
fn a_recorded_demo_opens_in_an_independent_reader_with_every_count_of_the_run() {
    let _slot = pipeline_slot();
    let dir = TempDir::new("record");
    let file = dir.path().join("r.mcap");
    let (config, iso) = demo_config();
    let args = [OsString::from("--record"), file.clone().into()];
    let mut run = Pipeline::start_with_args(&config, &iso, 10.0, &args);
    let s = run.finish_ok(Duration::from_secs(60));
    assert!(reconciled(&s).is_empty(), "{:#}", s["accounting"]);
    let r = read(&file, false);
    assert_eq!(r["complete"], true, "a clean stop writes the summary");
    assert!(r["stopped"].is_null(), "{}", r["stopped"]);
    let ns = &iso.bus.namespace;
    let native = |what: &str| format!("/{ns}/{what}");
    // The channels a replay and the Foxglove app need, with their schemas.
    for (topic, schema, encoding) in [
        (native("cam0/frame"), "emtrack.Frame.v3", "emtrack.repr_c"),
        (
            native("target0/estimate"),
            "emtrack.Estimate.v3",
            "emtrack.repr_c",
        ),
        (
            native("cam0/pose"),
            "emtrack.SensorPose.v3",
            "emtrack.repr_c",
        ),
        (
            native("cam0/measurement"),
            "emtrack.Measurement.v3",
            "emtrack.repr_c",
        ),
        ("/cam0/image".into(), "foxglove.RawImage", "protobuf"),
        ("/target0/scene".into(), "foxglove.SceneUpdate", "protobuf"),
        (
            "/cam0/camera_info".into(),
            "foxglove.CameraCalibration",
            "protobuf",
        ),
        (
            "/cam0/detection".into(),
            "foxglove.ImageAnnotations",
            "protobuf",
        ),
        ("/tf".into(), "foxglove.FrameTransform", "protobuf"),
        ("/cam0/pose".into(), "foxglove.PoseInFrame", "protobuf"),
    ] {
        let c = &r["channels"][&topic];
        assert_eq!(c["schema"], schema, "{topic}: {c}");
        assert_eq!(c["message_encoding"], encoding, "{topic}: {c}");
    }
    // Counts: the file against the processes that made the data, and against the file's own
    // statistics.
    let estimates = counter(&s, "estimator", "estimates");
    assert!(estimates >= 400, "{estimates} estimates in 10 s");
    assert_eq!(read_count(&r, &native("target0/estimate")), estimates);
    assert_eq!(read_count(&r, "/target0/scene"), estimates);
    let frames = counter(&s, "camera", "frames");
    assert_eq!(read_count(&r, &native("cam0/frame")), frames);
    assert_eq!(
        read_count(&r, &native("cam0/measurement")),
        counter(&s, "detector", "measurements")
    );
    assert_eq!(
        read_count(&r, &native("cam0/pose")),
        counter(&s, "vehicle", "poses")
    );
    // Every fifth frame (seq 0, 5, ...) as an image.
    assert_eq!(read_count(&r, "/cam0/image"), frames.div_ceil(5));
    assert_eq!(read_total(&r), counter(&s, "recorder", "messages"));
    for (topic, n) in r["summary"].as_object().expect("statistics") {
        assert_eq!(Some(read_count(&r, topic)), n.as_u64(), "{topic}");
    }
    for lost in ["frames_lost", "poses_lost", "estimates_lost", "unrecorded"] {
        assert_eq!(counter(&s, "recorder", lost), 0, "{lost}");
    }
    // A decoded image is the native frame of its stamp; the scene's estimate is the native one.
    let image = &r["image"];
    assert_eq!(
        (&image["width"], &image["height"], &image["encoding"]),
        (&Value::from(640), &Value::from(480), &Value::from("mono8")),
        "{image}"
    );
    assert_eq!(image["step"], 640);
    assert_eq!(image["bytes"], 640 * 480);
    assert_eq!(image["frame_id"], "cam0_optical_frame");
    assert_eq!(image["matches_native_frame"], true, "{image}");
    let scene = &r["scene"];
    assert_eq!(scene["entities"], serde_json::json!(["truth", "estimate"]));
    assert_eq!(
        scene["estimate_position"], scene["native_position"],
        "{scene}"
    );
    assert!(scene["native_position"].is_array(), "{scene}");

    // `emtrack report` on the same file: its figures, recomputed from the recording alone,
    // against the launcher's, scored live from its own samplers.
    let out = dir.path().join("report");
    let rep = Command::new(binary("emtrack"))
        .arg("report")
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("emtrack report runs");
    assert!(
        rep.status.success(),
        "{}",
        String::from_utf8_lossy(&rep.stderr)
    );
    let report: Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).expect("report.json"))
            .expect("JSON");
    assert_eq!(report["estimates"], estimates);
    assert_eq!(report["truth"], true);
    assert!(report["truncated"].is_null() && report["rejected"] == serde_json::json!({}));
    for key in ["final_position_error_m", "rmse_last_half_m"] {
        let (mine, launcher) = (
            report[key].as_f64().expect(key),
            s[key].as_f64().expect(key),
        );
        assert!(
            (mine - launcher).abs() <= 1e-12 * launcher.max(1.0),
            "{key}: report {mine}, launcher {launcher}"
        );
    }
    // The inverse-square law on the flight's own strengths, against the simulation's power.
    let strength = &report["strength"];
    assert_eq!(strength["range_from"], "truth");
    let slope = strength["slope"].as_f64().expect("slope");
    assert!((slope + 2.0).abs() < 0.1, "log-log slope {slope}");
    let (fit, truth) = (
        strength["sqrt_power_fit"].as_f64().expect("fit"),
        strength["sqrt_power_truth"].as_f64().expect("truth"),
    );
    assert!(
        (fit / truth - 1.0).abs() < 0.05,
        "c fitted {fit}, truth {truth}"
    );
    // NIS per dof: the report's aggregation against the independent decode of the same
    // estimates, and its update counts against the estimator's own counters. (Whether the
    // demo's filter is consistent is a figure the report shows, not one asserted here: its
    // bearing σ covers pose interpolation too, so its NIS runs below the dof: recording.md.)
    // A strength lockout counts its bearing-only update, then publishes the restarted track's
    // first estimate (no NIS) in its place.
    let lockouts = counter(&s, "estimator", "strength_lockouts");
    for (dof, counter_name, unpublished) in [
        (3, "full_updates", 0),
        (2, "bearing_only_updates", lockouts),
    ] {
        let mine = report["nis"]
            .as_array()
            .and_then(|n| n.iter().find(|f| f["dof"] == dof))
            .unwrap_or_else(|| panic!("dof {dof} in {:#}", report["nis"]));
        let python = &r["nis"][dof.to_string()];
        assert_eq!(mine["updates"], python["updates"], "dof {dof}: {python}");
        assert_eq!(
            mine["updates"].as_u64().map(|n| n + unpublished),
            Some(counter(&s, "estimator", counter_name)),
            "dof {dof}"
        );
        let (m, p) = (
            mine["mean"].as_f64().expect("mean"),
            python["mean"].as_f64().expect("mean"),
        );
        assert!((m - p).abs() <= 1e-9 * p, "dof {dof}: mean NIS {m} vs {p}");
        let inside = mine["inside"].as_f64().expect("inside");
        assert!(inside > 0.0 && inside <= 1.0, "{mine}");
    }
    let plots = report["plots"].as_array().expect("plots");
    assert_eq!(plots.len(), 5, "{:#}", report["not_plotted"]);
    for (name, size) in [
        ("path.png", (900, 900)),
        ("error.png", (1200, 1100)),
        ("nis.png", (1200, 600)),
        ("observability.png", (1200, 600)),
        ("strength.png", (1000, 700)),
    ] {
        let decoder = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(out.join(name)).expect(name),
        ));
        let reader = decoder.read_info().expect("a PNG");
        assert_eq!((reader.info().width, reader.info().height), size, "{name}");
    }
}

#[test]
fn a_killed_recorder_leaves_a_file_readable_to_its_last_chunk_and_a_restart_records_beside_it() {
    let _slot = pipeline_slot();
    let dir = TempDir::new("record-kill");
    let file = dir.path().join("k.mcap");
    let (mut config, iso) = demo_config();
    with_recorder(&mut config, &file, &[("flush_ms", 200.into())]);
    let mut run = Pipeline::start(&config, &iso, 12.0);
    run.ready();
    run.seconds(3);
    let pid = run.pid("recorder").expect("the recorder runs");
    emtrack_tests::signal(pid, nix::sys::signal::Signal::SIGKILL);
    assert!(
        run.wait_restart("recorder", Duration::from_secs(15))
            .is_some(),
        "the recorder was not restarted:\n{}",
        run.output()
    );
    let s = run.finish_ok(Duration::from_secs(60));
    assert!(
        reconciled(&s).is_empty(),
        "the flight does not notice: {:#}",
        s["accounting"]
    );
    assert_eq!(counter(&s, "recorder", "restarted"), 1);
    let killed = read(&file, true);
    assert_eq!(killed["complete"], false);
    assert!(
        killed["stopped"]
            .as_str()
            .is_some_and(|e| e.contains("EndOfFile")),
        "the file ends in an incomplete record: {}",
        killed["stopped"]
    );
    let successor = read(&dir.path().join("k.1.mcap"), false);
    assert_eq!(successor["complete"], true);
    // The board (owned by the launcher) has both incarnations' counts: every message made
    // durable by a flush survived the kill, and nothing appeared that was never written.
    let (durable, written) = (
        counter(&s, "recorder", "messages_durable"),
        counter(&s, "recorder", "messages"),
    );
    let survived = read_total(&killed) + read_total(&successor);
    assert!(
        durable <= survived && survived <= written,
        "durable {durable} <= read {survived} <= written {written}"
    );
    assert!(read_total(&killed) > 1000, "{}", read_total(&killed));
}

#[test]
fn a_stopped_recorder_loses_only_its_own_samples_and_counts_them() {
    let _slot = alone();
    let dir = TempDir::new("record-stop");
    let file = dir.path().join("s.mcap");
    let (mut config, iso) = demo_config();
    with_recorder(&mut config, &file, &[]);
    let mut run = Pipeline::start(&config, &iso, 10.0);
    run.ready();
    run.seconds(2);
    let pid = run.pid("recorder").expect("the recorder runs");
    emtrack_tests::signal(pid, nix::sys::signal::Signal::SIGSTOP);
    // 2 s: 100 frames against the recorder's 5-frame queue, under the watchdog's 5 s.
    run.seconds(2);
    emtrack_tests::signal(pid, nix::sys::signal::Signal::SIGCONT);
    let s = run.finish_ok(Duration::from_secs(60));
    // The pipeline did not wait for it: every frame of the flight accounted, none dropped.
    assert!(reconciled(&s).is_empty(), "{:#}", s["accounting"]);
    assert_eq!(counter(&s, "detector", "dropped"), 0);
    assert_eq!(counter(&s, "camera", "frames_unread"), 0);
    // The recorder lost frames and poses (short queues) and no estimate (512 deep, 10 s at
    // 50 Hz), and counted each loss itself.
    let frames = counter(&s, "camera", "frames");
    let (got, lost) = (
        counter(&s, "recorder", "frames"),
        counter(&s, "recorder", "frames_lost"),
    );
    assert!(lost >= 50, "{lost} frames lost in 2 s stopped");
    assert_eq!(got + lost, frames, "recorded + lost = sent");
    assert!(counter(&s, "recorder", "poses_lost") > 0);
    assert_eq!(counter(&s, "recorder", "estimates_lost"), 0);
    let r = read(&file, false);
    assert_eq!(
        read_count(&r, &format!("/{}/cam0/frame", iso.bus.namespace)),
        got
    );
    assert_eq!(
        read_count(&r, &format!("/{}/target0/estimate", iso.bus.namespace)),
        counter(&s, "estimator", "estimates")
    );
}

#[test]
fn a_file_that_stops_taking_data_degrades_the_recorder_not_the_flight() {
    if !emtrack_tests::program("prlimit", "limits the recorder's file size in this test") {
        return;
    }
    let _slot = pipeline_slot();
    let dir = TempDir::new("record-full");
    let file = dir.path().join("f.mcap");
    let (mut config, iso) = demo_config();
    // RLIMIT_FSIZE stands in for a full disk: past 4 MB every write fails (EFBIG; the recorder
    // blocks SIGXFSZ, which would kill it), as writes fail on a full disk (ENOSPC: the unit
    // test writes to /dev/full). prlimit execs the recorder: same pid, so its status counts.
    const LIMIT: u64 = 4 << 20;
    with_recorder(&mut config, &file, &[("flush_ms", 100.into())]);
    let recorder = emtrack_tests::process(&mut config, "recorder");
    recorder.insert("executable".into(), "prlimit".into());
    recorder.insert(
        "args".into(),
        toml::Value::Array(vec![
            format!("--fsize={LIMIT}").into(),
            binary("emtrack-recorder")
                .to_string_lossy()
                .into_owned()
                .into(),
        ]),
    );
    let mut run = Pipeline::start(&config, &iso, 8.0);
    let s = run.finish_ok(Duration::from_secs(60));
    assert!(reconciled(&s).is_empty(), "{:#}", s["accounting"]);
    assert_eq!(counter(&s, "recorder", "write_failures"), 1);
    assert_eq!(
        counter(&s, "recorder", "restarted"),
        0,
        "degraded, not crashed"
    );
    let estimates = counter(&s, "estimator", "estimates");
    assert_eq!(
        counter(&s, "recorder", "estimates"),
        estimates,
        "still received"
    );
    let unrecorded = counter(&s, "recorder", "unrecorded");
    assert!(
        unrecorded > 1000,
        "{unrecorded} messages counted unrecorded"
    );
    let size = std::fs::metadata(&file).expect("the file").len();
    assert!(size <= LIMIT, "{size} bytes");
    let r = read(&file, true);
    let durable = counter(&s, "recorder", "messages_durable");
    assert!(durable > 0, "something was flushed before the limit");
    assert!(
        read_total(&r) >= durable,
        "read {} of {durable} durable",
        read_total(&r)
    );
}

#[test]
fn a_recording_path_that_cannot_be_written_is_refused_before_anything_starts() {
    let dir = TempDir::new("record-refused");
    let exists = dir.path().join("exists.mcap");
    std::fs::write(&exists, b"a flight").expect("a file");
    let config = repo_dir().join("config/demo.toml");
    for (path, says) in [
        (dir.path().join("no-such-dir/r.mcap"), "does not exist"),
        (exists.clone(), "never overwritten"),
        ("/proc/r.mcap".into(), "does not take a new file"),
    ] {
        let out = Command::new(binary("emtrack"))
            .arg("run")
            .arg(&config)
            .arg("--record")
            .arg(&path)
            .args(["--duration", "5", "--events"])
            .output()
            .expect("emtrack runs");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{}: {stderr}", path.display());
        assert!(stderr.contains(says), "{}: {stderr}", path.display());
        assert!(
            out.stdout.is_empty(),
            "nothing started: {}",
            String::from_utf8_lossy(&out.stdout)
        );
    }
    assert_eq!(std::fs::read(&exists).expect("still there"), b"a flight");
}

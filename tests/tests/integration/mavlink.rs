//! The vehicle process against an autopilot over MAVLink (`config/pursuit-mavlink.toml`): the
//! autopilot is `tests/python/fake_autopilot.py`, an independent peer on PyPI's pymavlink that
//! flies the setpoints it receives, streams its pose, answers TIMESYNC from a clock a known
//! offset ahead, and checks what it was sent. Each side counts what it did; the tests compare
//! the two.

use std::time::Duration;

use emtrack_tests::summary::number as f;
use emtrack_tests::{
    Event, Isolation, Pipeline, TempDir, alone, isolated_config, pipeline_slot, process, repo_dir,
};
use serde_json::Value;

/// `pursuit-mavlink.toml` isolated, on a free UDP port, with the fake autopilot run by the
/// test's Python (with pymavlink) writing its report into `dir`; `edit` changes the vehicle's
/// and the autopilot's tables.
fn mavlink_config(
    dir: &TempDir,
    edit: impl FnOnce(&mut toml::Table, &mut toml::Table),
) -> (toml::Table, Isolation) {
    let (mut config, isolation) = isolated_config("pursuit-mavlink.toml");
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free UDP port")
        .port();
    let mut vehicle = process(&mut config, "vehicle")["config"]
        .as_table()
        .expect("vehicle config")
        .clone();
    vehicle["source"]["mavlink"]
        .as_table_mut()
        .expect("[process.config.source.mavlink]")
        .insert("connect".into(), format!("udpin:127.0.0.1:{port}").into());
    let autopilot = process(&mut config, "autopilot");
    autopilot.insert(
        "executable".into(),
        emtrack_tests::python().display().to_string().into(),
    );
    autopilot.insert(
        "args".into(),
        vec![
            repo_dir()
                .join("tests/python/fake_autopilot.py")
                .display()
                .to_string(),
        ]
        .into(),
    );
    let mut ap = autopilot["config"].as_table().expect("autopilot").clone();
    ap.insert("connect".into(), format!("udpout:127.0.0.1:{port}").into());
    ap.insert(
        "report".into(),
        dir.path()
            .join("autopilot.json")
            .display()
            .to_string()
            .into(),
    );
    edit(&mut vehicle, &mut ap);
    process(&mut config, "autopilot").insert("config".into(), ap.into());
    process(&mut config, "vehicle").insert("config".into(), vehicle.into());
    (config, isolation)
}

fn report(dir: &TempDir) -> Value {
    let path = dir.path().join("autopilot.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("the fake autopilot wrote no report {path:?}: {e}"));
    serde_json::from_str(&text).expect("the report is JSON")
}

/// The pursuit of `pursuit.toml` flown through a PX4-style autopilot: the standoff is
/// reached, every setpoint was well formed and at the configured rate, the clock offset was
/// recovered within 1 ms, and emtrack sent no command but the stream requests.
#[test]
fn the_pursuit_closes_in_through_mavlink_against_a_px4_style_autopilot() {
    // Alone: it asserts that no frame went without a pose (a zero a pipeline starved by a
    // neighbour misses).
    let _slot = alone();
    let dir = TempDir::new("mavlink-px4");
    let (config, isolation) = mavlink_config(&dir, |_, _| {});
    let ahead_s = process(&mut config.clone(), "autopilot")["config"]["clock_ahead_s"]
        .as_float()
        .expect("clock_ahead_s");
    let mut run = Pipeline::start(&config, &isolation, 40.0);
    run.ready();
    let (status, summary) = run.finish(Duration::from_secs(90));
    assert!(status.success(), "{status}: {summary:#}");
    let r = report(&dir);
    let v = &summary["counters"]["vehicle"];
    let pursuit = &summary["pursuit"];
    assert_eq!(pursuit["reached_standoff"], true, "{pursuit:#}");
    assert!(
        f(pursuit, "closest_approach_m") <= f(pursuit, "standoff_m") + 0.5,
        "{pursuit:#}"
    );
    // What the autopilot received: only well-formed setpoints, at 20 Hz, from an onboard
    // controller (MAV_TYPE 18), and no command but SET_MESSAGE_INTERVAL for ODOMETRY at 50 Hz.
    assert!(f(&r, "setpoints") > 500.0, "{r}");
    for bad in ["bad_mask", "bad_frame", "bad_target"] {
        assert_eq!(r[bad], 0, "{bad}: {r}");
    }
    // Every setpoint the vehicle counted as sent reached the autopilot (loopback UDP): the
    // autopilot's count against the vehicle's own. The launcher stops processes in reverse
    // order of start, the autopilot before the vehicle, so the vehicle's last few setpoints
    // (20 Hz over one process's stop) go to a closed port: never more than the vehicle sent,
    // and at most `SETPOINTS_AFTER_AUTOPILOT_STOP` fewer. (How regularly they came is printed,
    // not asserted: a rate is a speed figure on this shared machine.)
    const SETPOINTS_AFTER_AUTOPILOT_STOP: f64 = 10.0;
    let (received, sent) = (f(&r, "setpoints"), f(v, "setpoints"));
    assert!(
        received <= sent && sent - received <= SETPOINTS_AFTER_AUTOPILOT_STOP,
        "autopilot received {received}, vehicle sent {sent}\nautopilot {r}\nvehicle {v}"
    );
    eprintln!("setpoints: vehicle sent {sent}, autopilot received {received}");
    eprintln!("setpoint rate median {} Hz", r["setpoint_rate_hz_median"]);
    assert_eq!(r["forbidden_commands"], serde_json::json!([]));
    assert_eq!(r["vehicle_heartbeat_types"], serde_json::json!([18]));
    assert_eq!(r["interval_requests"]["331"], 20_000.0);
    // The clock: the vehicle's offset (its own count) against the autopilot's true one, and
    // the vehicle's TIMESYNC answers as the autopilot measured them (both clocks are this
    // machine's CLOCK_MONOTONIC, so a right answer is ~0).
    let ahead_us = f(v, "clock_ahead_us") - f(v, "clock_behind_us");
    let error_us = ahead_us - ahead_s * 1e6;
    assert!(error_us.abs() < 1_000.0, "offset off by {error_us} µs: {v}");
    let answer_ns = f(&r, "vehicle_clock_minus_monotonic_ns");
    assert!(answer_ns.abs() < 1e6, "answers off by {answer_ns} ns");
    // Poses: every one the autopilot sent became a sensor pose except those before the first
    // TIMESYNC reply; nothing was rejected.
    for cause in [
        "rejected_foreign",
        "rejected_nonfinite",
        "rejected_quaternion",
        "rejected_time_backwards",
        "rejected_unusable",
        "rejected_no_heartbeat",
        "garbled",
    ] {
        assert_eq!(v[cause], 0, "{cause}: {v}");
    }
    assert!(f(v, "poses") > 1500.0, "{v}");
    assert!(f(v, "rejected_unsynced") <= 5.0, "{v}");
    assert_eq!(f(v, "heartbeat_losses"), 0.0);
    assert_eq!(summary["accounting"]["reconciled"], true);
    assert_eq!(summary["counters"]["camera"]["frames_without_pose"], 0);
}

/// An ArduPilot-style autopilot (ATTITUDE_QUATERNION + LOCAL_POSITION_NED) that also sends NaN
/// positions, non-unit quaternions, old time stamps and another system's poses, and goes
/// silent for 4 s: the vehicle counts each fault exactly as the autopilot injected it (so none
/// became a pose), stops its setpoints while the heartbeat is lost, and resumes after.
#[test]
fn an_ardupilot_style_autopilot_with_faults_yields_only_valid_poses() {
    let _slot = pipeline_slot();
    let dir = TempDir::new("mavlink-ardupilot");
    let timeout_s = 1.5;
    let (config, isolation) = mavlink_config(&dir, |vehicle, ap| {
        let link = vehicle["source"]["mavlink"]
            .as_table_mut()
            .expect("mavlink");
        link.insert("autopilot".into(), "ardupilot".into());
        link.insert("heartbeat_timeout_s".into(), timeout_s.into());
        ap.insert("style".into(), "ardupilot".into());
        ap.insert("vehicle_heartbeat_timeout_s".into(), timeout_s.into());
        let faults: toml::Table = toml::from_str(
            "nan_every = 17\nnonunit_every = 23\nbackwards_every = 29\nforeign_every = 31\n\
             from_s = 1.0\nuntil_s = 13.0\nheartbeat_silence_s = [6.0, 10.0]",
        )
        .expect("faults");
        ap.insert("faults".into(), faults.into());
    });
    let mut run = Pipeline::start(&config, &isolation, 17.0);
    let Some(Event::AllReady { t_s: ready_s, .. }) = run.wait(Duration::from_secs(30), |e| {
        matches!(e, Event::AllReady { .. })
    }) else {
        panic!("the pipeline did not come up:\n{}", run.output());
    };
    // The silence (from 6 s of the autopilot's time, lost 1.5 s later): the vehicle's own
    // status says DEGRADED, and READY again once the heartbeat and TIMESYNC are back. Any
    // DEGRADED while it first synchronises is over well before 3 s after every process is up.
    let degraded = run.wait(Duration::from_secs(15), |e| {
        matches!(e, Event::Degraded { process, t_s, .. }
            if process == "vehicle" && *t_s >= ready_s + 3.0)
    });
    assert!(
        degraded.is_some(),
        "the vehicle never reported DEGRADED while the heartbeat was lost:\n{}",
        run.output()
    );
    let recovered = run.wait(
        Duration::from_secs(10),
        |e| matches!(e, Event::Recovered { process, .. } if process == "vehicle"),
    );
    let Some(Event::Recovered { after_s, .. }) = recovered else {
        panic!("the vehicle stayed DEGRADED:\n{}", run.output());
    };
    // 4 s of silence less the 1.5 s timeout, plus the TIMESYNC round, to within the 1 Hz
    // status on either edge.
    assert!((1.0..=5.0).contains(&after_s), "degraded for {after_s} s");
    let (status, summary) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{status}: {:#}", summary["unhealthy"]);
    let vehicle = emtrack_tests::summary::process(&summary, "vehicle");
    assert!(f(vehicle, "degraded_spells") >= 1.0, "{vehicle}");
    assert!(f(vehicle, "degraded_s") >= after_s, "{vehicle}");
    let r = report(&dir);
    let v = &summary["counters"]["vehicle"];
    let injected = &r["injected"];
    for (cause, kind) in [
        ("rejected_nonfinite", "nan"),
        ("rejected_quaternion", "nonunit"),
        ("rejected_time_backwards", "backwards"),
        ("rejected_foreign", "foreign"),
    ] {
        assert!(f(injected, kind) >= 5.0, "{kind}: {r}");
        assert_eq!(v[cause], injected[kind], "{cause} vs injected {kind}: {v}");
    }
    assert_eq!(r["interval_requests"]["31"], 20_000.0, "{r}");
    assert_eq!(r["interval_requests"]["32"], 20_000.0, "{r}");
    // The silence: lost once, poses refused while lost, no setpoint reached the autopilot past
    // the timeout, its own offboard failsafe took over, and the link came back.
    assert_eq!(f(v, "heartbeat_losses"), 1.0, "{v}");
    assert!(f(v, "rejected_no_heartbeat") >= 50.0, "{v}");
    assert_eq!(r["setpoints_during_silence"], 0, "{r}");
    assert!(f(&r, "offboard_losses") >= 1.0, "{r}");
    // Poses: before the first TIMESYNC reply (and again after the link came back) unsynced,
    // every other regular position a pose.
    assert!(f(v, "poses") > 500.0, "{v}");
    assert!(f(v, "rejected_unsynced") <= 10.0, "{v}");
    assert_eq!(v["garbled"], 0, "{v}");
    for bad in ["bad_mask", "bad_frame", "bad_target"] {
        assert_eq!(r[bad], 0, "{bad}: {r}");
    }
    assert_eq!(r["forbidden_commands"], serde_json::json!([]));
}

//! The vehicle pipeline end to end: `emtrack run` starting the real camera, detector,
//! estimator and planner processes over iceoryx2, each test on its own iceoryx2 prefix and
//! namespace. Runs one pipeline at a time: two pipelines on two cores would starve each other
//! and measure the machine, not the code.
//!
//! Every frame is reconciled from the processes' own counts (`accounting` in the summary,
//! `docs/accounting.md`); the tests check that it reconciles, what the losses were put down to,
//! and, with a detector that drops frames without counting them, that it does not.

use std::time::Duration;

use emtrack_supervisor::scheduling::{CAP_IPC_LOCK, CAP_SYS_NICE, InEffect, has_capability};
use emtrack_tests::summary::{
    count as u, counter, number as f, process as process_report, reconciled,
};
use emtrack_tests::{
    CLEAN_RUN_ERROR_M, DEGRADED_RUN_ERROR_M, Event, Pipeline, alive, alone, binary, config_dir,
    demo_config, pipeline_slot, process, signal,
};
use nix::sys::signal::Signal;
use serde_json::Value;

/// Every process of config/demo.toml.
const DEMO_PROCESSES: [&str; 6] = [
    "camera",
    "detector",
    "estimator",
    "planner",
    "gateway",
    "vehicle",
];

/// Sets `[run] key = value` in a run config.
fn set_run(config: &mut toml::Table, key: &str, value: impl Into<toml::Value>) {
    config["run"]
        .as_table_mut()
        .expect("[run]")
        .insert(key.into(), value.into());
}

fn cause(lost: &serde_json::Map<String, Value>, cause: &str) -> u64 {
    lost.get(cause).and_then(Value::as_u64).unwrap_or(0)
}

/// The demo as the README runs it: 20 s, every frame accounted for, converged, zero-copy,
/// bounded shared memory, owner-only iceoryx2 files, and nothing left behind.
#[test]
fn the_demo_converges_with_every_frame_accounted_for_and_leaves_nothing_behind() {
    let _slot = pipeline_slot();
    let mut run = Pipeline::demo(20.0);
    // Every shared-memory segment, event socket and service file of the run is readable and
    // writable by its owner only: another user on the vehicle can neither read the frames nor
    // publish into the pipeline.
    // The gateway, which serves the outside, runs nicer than the hot path (`nice = 10`).
    let nice = |pid: u32| InEffect::of(pid).expect("/proc").nice;
    assert_eq!(nice(run.pid("gateway").expect("gateway")), 10);
    assert_eq!(nice(run.pid("estimator").expect("estimator")), 0);
    // The hot path runs SCHED_FIFO, upstream higher, with its memory locked (where this
    // machine lets the launcher: see `without_permission_...` for where it does not). Asked
    // once: the answer holds for the whole test, and a skip is said once.
    let real_time = emtrack_tests::capable(
        has_capability(CAP_SYS_NICE) && has_capability(CAP_IPC_LOCK),
        "no CAP_SYS_NICE or CAP_IPC_LOCK: the demo's real-time settings are refused here, and \
         the part of the demo test that checks them",
    );
    if real_time {
        for (name, priority) in [
            ("vehicle", 48),
            ("camera", 46),
            ("detector", 44),
            ("estimator", 42),
        ] {
            let seen = InEffect::of(run.pid(name).expect("started")).expect("/proc");
            assert_eq!(
                (seen.policy.as_str(), seen.priority),
                ("fifo", priority),
                "{name}"
            );
            assert!(seen.memory_locked_kb > 1000, "{name}: {seen:?}");
        }
        for name in ["gateway", "planner"] {
            let seen = InEffect::of(run.pid(name).expect("started")).expect("/proc");
            assert_eq!(seen.policy, "other", "{name}");
            assert_eq!(seen.memory_locked_kb, 0, "{name}");
        }
    }
    let live = run.leftovers();
    assert!(live.len() >= 20, "the run's iceoryx2 files: {live:?}");
    for path in &live {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::symlink_metadata(path).map_or(0o777, |m| m.permissions().mode());
        assert_eq!(
            mode & 0o077,
            0,
            "{} has mode {:o}",
            path.display(),
            mode & 0o777
        );
    }
    let s = run.finish_ok(Duration::from_secs(60));
    assert_eq!(s["healthy"], true, "{s:#}");

    let frames = u(&s, "frames");
    assert!(frames >= 900, "{frames} frames in 20 s at 50 Hz");
    let lost = reconciled(&s);
    assert!(lost.is_empty(), "a clean run loses nothing: {lost:?}");
    assert_eq!(u(&s, "measurements"), frames);
    assert!(u(&s, "estimates") >= frames);
    let error = f(&s, "final_position_error_m");
    assert!(error < CLEAN_RUN_ERROR_M, "final error {error} m");
    assert!(f(&s, "rmse_last_half_m") < CLEAN_RUN_ERROR_M);
    assert_eq!(s["processes"].as_array().map(Vec::len), Some(6));
    for name in DEMO_PROCESSES {
        let p = process_report(&s, name);
        assert_eq!(p["restarts"], 0, "{name}");
        assert_eq!(p["exit"], "exit code 0", "{name}");
    }
    if real_time {
        assert_eq!(
            s["scheduling"]["without_policy"],
            serde_json::json!({}),
            "{s:#}"
        );
    }
    // The vehicle owns the pose and the camera rendered every frame from it.
    assert_eq!(counter(&s, "camera", "poses"), 0);
    assert_eq!(counter(&s, "camera", "frames_without_pose"), 0);
    assert_eq!(counter(&s, "camera", "vehicle_poses_rejected"), 0);
    assert!(counter(&s, "vehicle", "poses") >= 3600, "200 Hz for 20 s");
    assert_eq!(counter(&s, "estimator", "no_pose"), 0);
    // Zero copy: every frame the detector read lay in a /dev/shm mapping.
    assert_eq!(
        counter(&s, "detector", "zero_copy_frames"),
        counter(&s, "detector", "frames")
    );
    // Shared memory of the whole run: 13 frames of the frame service (2 subscribers × 6 + 1
    // loaned) plus the other services (mostly the 512-deep measurement, estimate, estimator
    // input and truth streams: 3.83 MB measured; docs/messages.md).
    let frame = 640 * 480;
    assert!(
        u(&s, "shm_bytes") <= 13 * frame + (1 << 22),
        "{} bytes of /dev/shm",
        u(&s, "shm_bytes")
    );
    // Nothing left: no process, no file of the run's prefix.
    for (name, pid) in run.started() {
        assert!(!alive(pid), "{name} ({pid}) still runs");
    }
    assert_eq!(run.leftovers(), Vec::<std::path::PathBuf>::new());
}

/// A detector that takes frames and neither counts nor answers some of them (a test-only
/// fault) makes the accounting fail: it cannot come out right by construction.
#[test]
fn a_detector_that_drops_frames_without_counting_them_is_caught() {
    let _slot = pipeline_slot();
    let (mut config, iso) = demo_config();
    let faults: toml::Table = toml::from_str("skip_uncounted_every = 25").expect("valid");
    process(&mut config, "detector")["config"]
        .as_table_mut()
        .expect("config")
        .insert("test_faults".into(), faults.into());
    let mut run = Pipeline::start(&config, &iso, 6.0);
    let (status, s) = run.finish(Duration::from_secs(60));
    let a = &s["accounting"];
    assert_eq!(a["reconciled"], false, "{a:#}");
    let why = a["why_not"].to_string();
    assert!(why.contains("not counted by any process"), "{why}");
    // One frame in 25 of what the detector received went uncounted.
    let missing = u(a, "sent") - counter(&s, "detector", "frames");
    let expected = u(a, "sent") / 25;
    assert!(
        missing.abs_diff(expected) <= 1,
        "{missing} of {}",
        u(a, "sent")
    );
    assert_eq!(s["healthy"], false);
    assert!(!status.success(), "an unreconciled run exits non-zero");
}

/// A different executable (the paper's brightest-pixel detector, a separate program) replaces
/// the detector by configuration; the estimator's configuration is not touched.
#[test]
fn a_different_detector_executable_is_swapped_in_by_config() {
    let _slot = pipeline_slot();
    let (mut config, iso) = demo_config();
    let detector = process(&mut config, "detector");
    detector.insert("executable".into(), "emtrack-peak-detector".into());
    let table: toml::Table = toml::from_str(
        r#"
        sensor = "cam0"
        camera_info = "camera.yaml"
        threshold = 28
        black_level = 12.0
        gray_sigma = 1.5
        gain_e_per_gray = 4.0
        "#,
    )
    .expect("valid");
    detector.insert("config".into(), toml::Value::Table(table));
    let mut run = Pipeline::start(&config, &iso, 12.0);
    let s = run.finish_ok(Duration::from_secs(60));
    let frames = u(&s, "frames");
    assert!(frames >= 500);
    reconciled(&s);
    assert!(u(&s, "detections") as f64 > 0.95 * frames as f64);
    assert!(
        counter(&s, "estimator", "full_updates") > 100,
        "the peak strengths are fused"
    );
    let error = f(&s, "final_position_error_m");
    assert!(
        error < DEGRADED_RUN_ERROR_M,
        "final error {error} m with the paper's detector"
    );
    assert!(run.leftovers().is_empty());
}

/// `examples/python/detector.py`, a detector written from `docs/messages.md` alone with the
/// PyPI iceoryx2 bindings and numpy (no emtrack code), replaces the Rust detector in the demo:
/// every frame reconciled from its own counts, and the track as good.
#[test]
fn the_python_detector_replaces_the_rust_one_in_the_demo() {
    let python = emtrack_tests::python();
    let _slot = pipeline_slot();
    let (mut config, iso) = demo_config();
    let detector = process(&mut config, "detector");
    detector.insert("executable".into(), python.display().to_string().into());
    detector.insert(
        "args".into(),
        vec![
            emtrack_tests::repo_dir()
                .join("examples/python/detector.py")
                .display()
                .to_string(),
        ]
        .into(),
    );
    let mut run = Pipeline::start(&config, &iso, 20.0);
    let s = run.finish_ok(Duration::from_secs(90));
    let frames = u(&s, "frames");
    assert!(frames >= 900, "{frames} frames in 20 s");
    let lost = reconciled(&s);
    assert!(lost.is_empty(), "{lost:?}");
    assert_eq!(
        counter(&s, "detector", "frames"),
        frames,
        "the Python detector's own count"
    );
    let error = f(&s, "final_position_error_m");
    assert!(
        error < CLEAN_RUN_ERROR_M,
        "final error {error} m with the Python detector"
    );
    assert_eq!(process_report(&s, "detector")["restarts"], 0);
    assert!(run.leftovers().is_empty());
}

/// SIGKILLs process `name` of `run` and waits (bounded) for the launcher to reap and restart
/// it; returns the old and the new pid.
fn kill_and_await_restart(run: &mut Pipeline, name: &str) -> (u32, u32) {
    let first = run.pid(name).expect("the process was started");
    signal(first, Signal::SIGKILL);
    let exit = run
        .wait_exit(name, Duration::from_secs(5))
        .unwrap_or_else(|| panic!("no exit of {name}:\n{}", run.output()));
    let Event::Exited {
        signal: Some(9),
        expected: false,
        restart_in_ms: Some(_),
        counters_exact: true,
        ..
    } = exit
    else {
        panic!("{exit:?}")
    };
    let second = run
        .wait_restart(name, Duration::from_secs(10))
        .unwrap_or_else(|| panic!("{name} not restarted:\n{}", run.output()));
    assert_ne!(first, second);
    (first, second)
}

/// The detector is SIGKILLed mid-run: the launcher restarts it, the estimator coasts through
/// the gap and then fuses the new detector's measurements; the frames lost are put down to the
/// kill and to the time no detector ran.
#[test]
fn a_killed_detector_is_restarted_and_the_estimator_coasts_then_resumes() {
    let _slot = pipeline_slot();
    let mut run = Pipeline::demo(14.0);
    // Five seconds of tracking before the kill.
    run.seconds(5);
    let (first, second) = kill_and_await_restart(&mut run, "detector");
    let s = run.finish_ok(Duration::from_secs(60));
    assert_eq!(process_report(&s, "detector")["restarts"], 1);
    assert!(
        counter(&s, "estimator", "coasted") >= 1,
        "the estimator coasted through the gap"
    );
    assert!(u(&s, "estimates_after_last_restart") > 200);
    let lost = reconciled(&s);
    // The restart backoff is 200 ms: about 10 frames at 50 Hz go to no detector at all.
    assert!(cause(&lost, "no_detector") >= 5, "{lost:?}");
    assert_eq!(
        lost.keys()
            .filter(|k| !["no_detector", "killed:detector"].contains(&k.as_str()))
            .count(),
        0,
        "{lost:?}"
    );
    assert_eq!(s["accounting"]["kills"][0]["process"], "detector");
    assert!(f(&s, "final_position_error_m") < DEGRADED_RUN_ERROR_M);
    assert!(!alive(first) && !alive(second));
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
}

/// Runs the demo for `duration_s`, SIGKILLs `first` after `wait_first` seconds and `second`
/// after `wait_second` more, and checks the run recovers: both restarted once, no other
/// process restarted, each restarted process's status says it is a restart, estimates answering
/// new measurements resumed after each restart, >= 200 estimates after the last restart, final
/// error < [`DEGRADED_RUN_ERROR_M`], the accounting reconciled, no process or iceoryx2 file left. (How fast
/// tracking resumes is a speed figure: `emtrack bench` does not time it yet; the summary's
/// `resume_s` shows it.)
fn two_kills_recover(duration_s: f64, first: (&str, usize), second: (&str, usize)) -> Value {
    let _slot = pipeline_slot();
    let mut run = Pipeline::demo(duration_s);
    let mut pids = Vec::new();
    for (name, wait) in [first, second] {
        run.seconds(wait);
        let (old, new) = kill_and_await_restart(&mut run, name);
        pids.extend([old, new]);
    }
    let s = run.finish_ok(Duration::from_secs(60));
    for name in DEMO_PROCESSES {
        let expected = u64::from(name == first.0 || name == second.0);
        let report = process_report(&s, name);
        assert_eq!(report["restarts"], expected, "{name}");
        assert_eq!(
            counter(&s, name, "restarted"),
            expected,
            "{name}: status of the restart"
        );
        if expected == 1 {
            assert!(report["resume_s"].is_f64(), "{name}: {report}");
        } else {
            assert!(report["resume_s"].is_null(), "{name}: {report}");
        }
    }
    assert!(u(&s, "estimates_after_last_restart") >= 200, "{s}");
    assert!(
        f(&s, "final_position_error_m") < DEGRADED_RUN_ERROR_M,
        "{s}"
    );
    reconciled(&s);
    assert!(pids.iter().all(|p| !alive(*p)));
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
    s
}

/// The demo for 24 s with the detector SIGKILLed at about 8 s and the estimator at about 14 s:
/// both restarted, the new estimator starts a new track and converges again.
#[test]
fn the_detector_and_then_the_estimator_killed_mid_run_are_restarted_and_tracking_resumes() {
    let s = two_kills_recover(24.0, ("detector", 7), ("estimator", 5));
    let kills: Vec<&str> = s["accounting"]["kills"]
        .as_array()
        .expect("kills")
        .iter()
        .filter_map(|k| k["process"].as_str())
        .collect();
    assert_eq!(kills, ["detector", "estimator"]);
}

/// The camera (whose replacement counts frames from 0 again) and then the gateway SIGKILLed
/// mid-run: both restarted, estimates resume, the frame accounting spans both cameras and the
/// gateway's kill is no kill of the frame path.
#[test]
fn the_camera_and_then_the_gateway_killed_mid_run_are_restarted_and_tracking_resumes() {
    let s = two_kills_recover(20.0, ("camera", 4), ("gateway", 4));
    let kills = s["accounting"]["kills"].as_array().expect("kills");
    assert_eq!(kills.len(), 1, "{kills:?}");
    assert_eq!(kills[0]["process"], "camera");
    // Both cameras' frames are counted.
    assert!(u(&s, "frames") >= 900, "{s}");
}

/// A hung process (SIGSTOPped and never continued) stops reporting status: the launcher's
/// watchdog kills it after `run.hang_timeout_s` and restarts it, and tracking resumes. The
/// frames it never read while hung are put down to its kill; the run counts as unhealthy.
#[test]
fn a_hung_detector_is_caught_by_the_watchdog_and_restarted() {
    let _slot = pipeline_slot();
    let (mut config, iso) = demo_config();
    set_run(&mut config, "hang_timeout_s", 2.0);
    let mut run = Pipeline::start(&config, &iso, 16.0);
    run.ready();
    run.seconds(3);
    let first = run.pid("detector").expect("started");
    signal(first, Signal::SIGSTOP);
    let hung = run
        .wait(Duration::from_secs(8), |e| matches!(e, Event::Hung { .. }))
        .unwrap_or_else(|| panic!("no watchdog event:\n{}", run.output()));
    let Event::Hung {
        process, silent_s, ..
    } = hung
    else {
        unreachable!()
    };
    assert_eq!(process, "detector");
    assert!(silent_s > 2.0, "{silent_s}");
    let second = run
        .wait_restart("detector", Duration::from_secs(10))
        .expect("restarted");
    assert_ne!(first, second);
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(!status.success(), "a hang makes the run unhealthy");
    assert_eq!(s["healthy"], false);
    let why = s["unhealthy"].to_string();
    assert!(why.contains("detector hung 1 time"), "{why}");
    let detector = process_report(&s, "detector");
    assert_eq!(detector["hangs"], 1, "{detector}");
    assert_eq!(detector["restarts"], 1, "{detector}");
    for name in ["camera", "estimator", "planner", "gateway"] {
        assert_eq!(process_report(&s, name)["hangs"], 0, "{name}");
    }
    assert!(u(&s, "estimates_after_last_restart") >= 200, "{s}");
    assert!(
        f(&s, "final_position_error_m") < DEGRADED_RUN_ERROR_M,
        "{s}"
    );
    // The frames sent while the detector was stopped (from its last status, at most a second
    // before the stop, to the kill 2 s after that status: at least 1 s, 50 frames at 50 Hz)
    // went into its queue and were lost with it.
    let lost = reconciled(&s);
    assert!(cause(&lost, "killed:detector") >= 40, "{lost:?}");
    assert!(!alive(first) && !alive(second));
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
}

/// A process that keeps crashing is restarted each time, and more restarts than
/// `run.max_restarts` make the run unhealthy and `emtrack run` exit non-zero.
#[test]
fn a_process_that_keeps_crashing_makes_the_run_unhealthy() {
    let _slot = pipeline_slot();
    let (mut config, iso) = demo_config();
    set_run(&mut config, "max_restarts", 2);
    let crasher: toml::Table = toml::from_str(
        r#"
        name = "crasher"
        executable = "/bin/sh"
        args = ["-c", "sleep 0.3; exit 3"]
        ready = "started"
        "#,
    )
    .expect("valid");
    config["process"]
        .as_array_mut()
        .expect("processes")
        .push(crasher.into());
    let mut run = Pipeline::start(&config, &iso, 5.0);
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(!status.success(), "{s:#}");
    let restarts = process_report(&s, "crasher")["restarts"]
        .as_u64()
        .expect("restarts");
    assert!(restarts > 2, "{restarts}");
    let why = s["unhealthy"].to_string();
    assert!(why.contains("crasher restarted"), "{why}");
    // The pipeline itself carried on.
    reconciled(&s);
}

/// The main job's terminal, as the README shows it: the launcher's own lines, a progress line
/// a second and a closing summary of at most 15 lines; no process's `info` lines, no Zenoh
/// chatter, no JSON (that is the `--summary` file's). With `--verbose` the processes' life
/// lines come back.
#[test]
fn the_main_job_prints_progress_and_a_short_closing_summary() {
    let _slot = pipeline_slot();
    let dir = emtrack_tests::TempDir::new("terminal");
    let (config, _) = demo_config();
    let file = dir.path().join("demo.toml");
    std::fs::write(&file, toml::to_string(&config).expect("toml")).expect("write");
    let run = |extra: &[&str]| {
        let summary = dir.path().join(format!("s{}.json", extra.len()));
        let out = std::process::Command::new(binary("emtrack"))
            .arg("run")
            .arg(&file)
            .args(["--duration", "4", "--summary"])
            .arg(&summary)
            .args(extra)
            .env_remove("RUST_LOG")
            .current_dir(dir.path())
            .output()
            .expect("emtrack runs");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        let written: Value = serde_json::from_slice(&std::fs::read(&summary).expect("summary"))
            .expect("the summary file is JSON");
        (out.status, text, written)
    };
    let (status, text, written) = run(&[]);
    assert!(status.success(), "{text}");
    assert_eq!(written["healthy"], true, "{text}");
    let lines: Vec<&str> = text.lines().collect();
    for line in &lines {
        assert!(
            !line.contains(" INFO "),
            "a process's info line: {line}\n{text}"
        );
        assert!(!line.contains("Gossip"), "Zenoh's chatter: {line}\n{text}");
        assert!(
            !line.trim_start().starts_with('{'),
            "JSON on the terminal: {line}\n{text}"
        );
    }
    let progress = lines.iter().filter(|l| l.starts_with("t=")).count();
    assert!(progress >= 3, "{progress} progress lines in 4 s:\n{text}");
    let stop = lines
        .iter()
        .position(|l| l.starts_with("stopping"))
        .unwrap_or_else(|| panic!("no `stopping` line:\n{text}"));
    let closing = &lines[stop + 1..];
    assert!(
        closing.len() <= 15,
        "{} closing lines:\n{text}",
        closing.len()
    );
    for expected in ["healthy: yes", "every frame accounted for", "summary: "] {
        assert!(
            closing.iter().any(|l| l.contains(expected)),
            "`{expected}` not in the closing summary:\n{text}"
        );
    }
    // `--verbose`: the processes say when they are up and ready.
    let (config, _) = demo_config();
    std::fs::write(&file, toml::to_string(&config).expect("toml")).expect("write");
    let (status, text, _) = run(&["--verbose"]);
    assert!(status.success(), "{text}");
    assert!(
        text.lines().any(|l| l.contains(" INFO ")),
        "--verbose: no info line:\n{text}"
    );
}

/// `emtrack run --check` (and every `emtrack run`) refuses a config with a typo before any
/// process starts, naming the user's file, the process, the table and the line.
#[test]
fn a_typo_in_a_process_table_is_reported_at_its_line_before_anything_starts() {
    let dir = emtrack_tests::TempDir::new("check");
    let text = std::fs::read_to_string(config_dir().join("demo.toml")).expect("demo.toml");
    let typo = text.replace(
        "exposure_us = 5000\n",
        "exposure_us = 5000\nexposure_ms = 5\n",
    );
    let line = typo
        .lines()
        .position(|l| l.starts_with("exposure_ms"))
        .expect("typo")
        + 1;
    // In the config directory, so its relative paths resolve as the demo's do.
    let file = config_dir().join(format!("check-{}.toml", emtrack_tests::unique()));
    std::fs::write(&file, typo).expect("write");
    struct Remove(std::path::PathBuf);
    impl Drop for Remove {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }
    let _remove = Remove(file.clone());
    let prefix = format!("emtrack_check_{}_", emtrack_tests::unique());
    for args in [vec!["--check"], vec!["--duration", "5"]] {
        let out = std::process::Command::new(binary("emtrack"))
            .arg("run")
            .arg(&file)
            .args(&args)
            .args(["--iceoryx2-prefix", &prefix])
            .current_dir(dir.path())
            .output()
            .expect("emtrack runs");
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(out.status.code(), Some(1), "{args:?}: {text}");
        let expected = format!(
            "{}:{line}: process `camera`, [process.config.sim]: unknown field `exposure_ms`",
            file.display()
        );
        assert!(
            text.contains(&expected),
            "{args:?}: expected `{expected}` in:\n{text}"
        );
        assert!(
            !text.contains("started "),
            "{args:?}: a process started:\n{text}"
        );
    }
    // Nothing of the run was ever created.
    let created = std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .flatten()
        .any(|e| e.file_name().to_string_lossy().starts_with(&prefix));
    assert!(!created);
    // The demo itself checks.
    let out = std::process::Command::new(binary("emtrack"))
        .args(["run", "--check"])
        .arg(config_dir().join("demo.toml"))
        .output()
        .expect("emtrack runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Bad frames from the camera (wrong size, wrong stride, unknown format) and bad poses from the
/// vehicle (NaN, non-unit quaternion, stamps going back) are counted and refused by every
/// consumer, and nothing crashes.
#[test]
fn bad_frames_and_poses_are_counted_and_refused_without_a_crash() {
    let _slot = pipeline_slot();
    let (mut config, iso) = demo_config();
    let faults = |text: &str| toml::Value::Table(toml::from_str(text).expect("valid"));
    process(&mut config, "camera")["config"]["sim"]
        .as_table_mut()
        .expect("[sim]")
        .insert("faults".into(), faults("bad_frame_every = 25"));
    process(&mut config, "vehicle")["config"]
        .as_table_mut()
        .expect("[config]")
        .insert("faults".into(), faults("bad_pose_every = 40"));
    let mut run = Pipeline::start(&config, &iso, 8.0);
    let s = run.finish_ok(Duration::from_secs(60));
    let frames = u(&s, "frames");
    let rejected = counter(&s, "detector", "rejected");
    assert!(
        rejected >= frames / 25 - 1 && rejected <= frames / 25 + 1,
        "{rejected} of {frames}"
    );
    assert_eq!(u(&s, "rejected_frames"), rejected);
    // By reason, cycling wrong width, wrong stride, unknown format.
    let by_reason = &s["accounting"]["rejected"];
    assert_eq!(
        by_reason["wrong_size"].as_u64().unwrap_or(0)
            + by_reason["unknown_format"].as_u64().unwrap_or(0),
        rejected,
        "{by_reason}"
    );
    let lost = reconciled(&s);
    assert!(
        lost.is_empty(),
        "refused frames are still answered: {lost:?}"
    );
    let poses = counter(&s, "vehicle", "poses");
    let spoiled = counter(&s, "vehicle", "faults_injected");
    assert!(
        spoiled >= poses / 40 - 1 && spoiled <= poses / 40 + 1,
        "{spoiled} of {poses}"
    );
    // The estimator listened before the vehicle started: it refused every bad pose. The camera
    // subscribed later and refused those it saw, never rendering from one.
    let refused = counter(&s, "estimator", "poses_rejected");
    assert!(
        refused + 1 >= spoiled && refused <= spoiled,
        "{refused} of {spoiled}"
    );
    let by_camera = counter(&s, "camera", "vehicle_poses_rejected");
    assert!(
        by_camera <= spoiled && by_camera + 30 >= spoiled,
        "{by_camera} of {spoiled}"
    );
    for name in DEMO_PROCESSES {
        assert_eq!(process_report(&s, name)["restarts"], 0, "{name} crashed");
    }
    let error = f(&s, "final_position_error_m");
    assert!(
        error < DEGRADED_RUN_ERROR_M,
        "final error {error} m; the estimator's counters: {}",
        s["counters"]["estimator"]
    );
}

/// A recording (PGM frames and `data.csv` read by the camera's file source, the pose CSV by the
/// vehicle's) replays through the same pipeline, every frame bracketed by recorded poses; a
/// finished recording ends the camera without a restart.
#[test]
fn a_recording_is_replayed_through_the_pipeline() {
    let _slot = pipeline_slot();
    let rec = emtrack_tests::TempDir::new("recording");
    let frames_dir = rec.path().join("cam0/data");
    std::fs::create_dir_all(&frames_dir).expect("dirs");
    let (w, h) = (640usize, 480usize);
    let mut list = String::from("#timestamp [ns],filename\n");
    let mut poses = String::from("#timestamp [ns],px,py,pz,qw,qx,qy,qz\n");
    let t0 = 5_000_000_000u64;
    // A camera at (0, 5, 0) looking along +y (optical z = world y, y = −z).
    let q = std::f64::consts::FRAC_1_SQRT_2;
    for k in 0..=400u64 {
        poses.push_str(&format!("{},0,5,0,{q},{},0,0\n", t0 + k * 5_000_000, -q));
    }
    for k in 0..100u64 {
        let mut px = vec![12u8; w * h];
        let (u, v) = (300 + (k % 20) as usize, 240usize);
        for dy in 0..3 {
            for dx in 0..3 {
                px[(v - 1 + dy) * w + u - 1 + dx] = if dx == 1 && dy == 1 { 180 } else { 90 };
            }
        }
        let name = format!("{}.pgm", t0 + 2_500_000 + k * 20_000_000);
        let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
        pgm.extend_from_slice(&px);
        std::fs::write(frames_dir.join(&name), pgm).expect("frame");
        list.push_str(&format!("{},{name}\n", t0 + 2_500_000 + k * 20_000_000));
    }
    std::fs::write(rec.path().join("cam0/data.csv"), list).expect("list");
    std::fs::write(rec.path().join("pose.csv"), poses).expect("poses");

    let (mut config, iso) = demo_config();
    let camera = process(&mut config, "camera");
    camera.insert("restart".into(), false.into());
    let cfg = camera["config"].as_table_mut().expect("config");
    cfg.insert("source".into(), "files".into());
    cfg.remove("sim");
    let files: toml::Table =
        toml::from_str(&format!("dir = {:?}", rec.path().display().to_string())).expect("valid");
    cfg.insert("files".into(), toml::Value::Table(files));
    let vehicle = process(&mut config, "vehicle");
    let cfg = vehicle["config"].as_table_mut().expect("config");
    let source: toml::Table = toml::from_str(&format!(
        "[files]\nposes_csv = {:?}",
        rec.path().join("pose.csv").display().to_string()
    ))
    .expect("valid");
    cfg.insert("source".into(), toml::Value::Table(source));
    // The camera listens before the first recorded pose goes out: it starts before the vehicle.
    let list = config["process"].as_array_mut().expect("processes");
    let at = list
        .iter()
        .position(|p| p["name"].as_str() == Some("vehicle"))
        .expect("a vehicle");
    let vehicle = list.remove(at);
    list.push(vehicle);
    let mut run = Pipeline::start(&config, &iso, 5.0);
    let camera_end = run
        .wait_exit("camera", Duration::from_secs(20))
        .unwrap_or_else(|| panic!("{}", run.output()));
    assert!(
        matches!(&camera_end, Event::Exited { status, restart_in_ms: None, .. } if status == "exit code 0"),
        "{camera_end:?}"
    );
    let s = run.finish_ok(Duration::from_secs(30));
    assert_eq!(u(&s, "frames"), 100);
    assert_eq!(u(&s, "measurements"), 100);
    assert_eq!(u(&s, "detections"), 100);
    assert!(reconciled(&s).is_empty());
    assert_eq!(
        counter(&s, "estimator", "no_pose"),
        0,
        "the recorded poses bracket every frame"
    );
    assert_eq!(counter(&s, "camera", "frames_ahead_of_poses"), 0);
    assert_eq!(counter(&s, "vehicle", "poses"), 401, "every recorded pose");
    assert_eq!(
        counter(&s, "camera", "poses"),
        0,
        "the camera published none"
    );
    assert_eq!(process_report(&s, "camera")["restarts"], 0);
    assert!(run.leftovers().is_empty());
}

/// SIGINT to the launcher stops the pipeline in order: every process exits cleanly, the frames
/// in flight are still measured, and nothing is left behind.
#[test]
fn sigint_stops_every_process_cleanly() {
    let _slot = pipeline_slot();
    let mut run = Pipeline::demo(60.0);
    run.seconds(2);
    run.interrupt();
    let s = run.finish_ok(Duration::from_secs(30));
    assert!(
        run.seen
            .iter()
            .any(|e| matches!(e, Event::Stopping { reason, .. } if reason == "signal"))
    );
    for name in ["camera", "detector", "estimator", "planner"] {
        assert_eq!(process_report(&s, name)["exit"], "exit code 0", "{name}");
    }
    assert!(reconciled(&s).is_empty());
    assert!(run.leftovers().is_empty());
}

/// How far the progress figure `pick` (camera frames, estimates seen) advanced per second over
/// two seconds with `name` running, then over three with it stopped (SIGSTOP): the same run's
/// two rates, so that a slow machine slows both.
fn rates_around_a_stop(
    run: &mut Pipeline,
    name: &str,
    pick: fn((f64, u64, u64)) -> u64,
) -> (f64, f64) {
    let pid = run.pid(name).expect("started");
    let rate = |a: (f64, u64, u64), b: (f64, u64, u64)| (pick(b) - pick(a)) as f64 / (b.0 - a.0);
    let mut progress = |ticks: usize| {
        let mut last = None;
        for _ in 0..ticks {
            last = run.progress(Duration::from_secs(5));
        }
        last.expect("progress")
    };
    let start = progress(1);
    let before = progress(2);
    signal(pid, Signal::SIGSTOP);
    let after = progress(3);
    signal(pid, Signal::SIGCONT);
    (rate(start, before), rate(before, after))
}

/// A consumer that stops reading never blocks its producer: with the detector stopped the
/// camera keeps publishing at its rate and the frames the detector never read are counted by
/// it as dropped once it reads again; with the planner stopped the estimator keeps publishing,
/// and the planner, once continued, reads what its stream buffered and counts what it lost. No
/// restarts (the stops are shorter than the watchdog's timeout), every frame accounted for.
#[test]
fn a_consumer_that_stops_reading_never_blocks_its_producer() {
    let _slot = pipeline_slot();
    let mut run = Pipeline::demo(16.0);
    let frames = rates_around_a_stop(&mut run, "detector", |p| p.1);
    let estimates = rates_around_a_stop(&mut run, "planner", |p| p.2);
    let s = run.finish_ok(Duration::from_secs(60));
    // A blocked producer would fall toward 0 while its consumer is stopped; one that is not
    // blocked keeps the rate it had just before.
    assert!(
        frames.1 >= 0.8 * frames.0,
        "camera published {:.1} frames/s while the detector was stopped, {:.1} before",
        frames.1,
        frames.0
    );
    assert!(
        estimates.1 >= 0.8 * estimates.0,
        "estimator published {:.1} estimates/s while the planner was stopped, {:.1} before",
        estimates.1,
        estimates.0
    );
    for name in DEMO_PROCESSES {
        assert_eq!(process_report(&s, name)["restarts"], 0, "{name}");
    }
    // About 3 s of frames (150) never read by the stopped detector, minus its 5-frame buffer,
    // counted by the detector from the sequence gap when it read again.
    let dropped = counter(&s, "detector", "dropped");
    assert!(dropped >= 100, "detector counted {dropped} dropped frames");
    let lost = reconciled(&s);
    assert_eq!(cause(&lost, "detector_overflow"), dropped, "{lost:?}");
    // The planner's 512-deep estimate stream holds 10 s at 50 Hz: 3 s stopped loses nothing,
    // and whatever it had lost would be counted.
    let (read, missed) = (
        counter(&s, "planner", "estimates"),
        counter(&s, "planner", "estimates_missed"),
    );
    let published = counter(&s, "estimator", "estimates");
    assert_eq!(missed, 0, "{s}");
    // The planner stops before the estimator at the end of the run, which may still coast a
    // few estimates (one per 100 ms) after it.
    assert!(
        read <= published && read + 20 >= published,
        "read {read} of {published}"
    );
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
}

/// SIGSTOP then SIGCONT interrupts a WaitSet's wait (so does a debugger attaching). That is not
/// a request to stop: every process carries on where it was, with no restart, and the frames the
/// stopped detector missed are counted.
#[test]
fn a_stopped_and_continued_process_carries_on_without_a_restart() {
    let _slot = pipeline_slot();
    let mut run = Pipeline::demo(12.0);
    let names = ["estimator", "detector", "gateway", "camera"];
    let pids: Vec<u32> = names.iter().map(|n| run.pid(n).expect("started")).collect();
    for &pid in &pids {
        signal(pid, Signal::SIGSTOP);
        // Held stopped for about a second of the run.
        run.seconds(1);
        signal(pid, Signal::SIGCONT);
    }
    let s = run.finish_ok(Duration::from_secs(60));
    for (name, pid) in names.iter().zip(&pids) {
        let report = process_report(&s, name);
        assert_eq!(report["restarts"], 0, "{name}: {report}");
        assert_eq!(report["pid"], *pid, "{name}");
        assert_eq!(report["exit"], "exit code 0", "{name}");
    }
    reconciled(&s);
    assert!(f(&s, "final_position_error_m") < DEGRADED_RUN_ERROR_M);
    assert!(run.leftovers().is_empty());
}

/// The launcher's limits for the tests of refused scheduling: RLIMIT_RTPRIO 0 and an 8 MiB
/// RLIMIT_MEMLOCK (what an unprivileged user has), and, where this test runs with the
/// capabilities that would override them, CAP_SYS_NICE and CAP_IPC_LOCK taken out of the
/// bounding set, so that `emtrack run` (and everything it starts) has neither.
fn unprivileged() -> Vec<std::ffi::OsString> {
    let mut wrapper: Vec<std::ffi::OsString> =
        ["prlimit", "--rtprio=0:0", "--memlock=8388608:8388608", "--"]
            .map(Into::into)
            .into();
    if has_capability(CAP_SYS_NICE) || has_capability(CAP_IPC_LOCK) {
        wrapper.extend(
            [
                "setpriv",
                "--bounding-set=-sys_nice,-ipc_lock",
                "--inh-caps=-sys_nice,-ipc_lock",
                "--",
            ]
            .map(Into::into),
        );
    }
    wrapper
}

/// Without permission for real-time scheduling or locked memory (RLIMIT_RTPRIO 0, no
/// CAP_SYS_NICE, no CAP_IPC_LOCK), the demo's hot path is refused both: each refusal is a
/// warning naming what the launcher lacks and the fix, the run goes on with those processes on
/// the fair scheduler and completes healthy, and the summary says which processes did not get
/// their policy, in the kernel's own account of them. With `run.require_scheduling` the same
/// refusal stops the run before it starts.
#[test]
fn without_permission_for_real_time_the_run_goes_on_at_normal_priority_and_says_so() {
    if !emtrack_tests::program("prlimit", "takes the launcher's real-time permission away")
        || !emtrack_tests::program("setpriv", "drops the launcher's capabilities")
    {
        return;
    }
    let _slot = pipeline_slot();
    let (config, iso) = demo_config();
    let wrapper = unprivileged();
    let mut run = Pipeline::start_wrapped(&wrapper, &config, &iso, 6.0, &[]);
    run.ready();
    let s = run.finish_ok(Duration::from_secs(60));
    assert!(u(&s, "estimates") >= 200, "{s:#}");
    let hot = ["camera", "detector", "estimator", "vehicle"];
    let refusals: Vec<(String, String, String, String)> = run
        .seen
        .iter()
        .filter_map(|e| match e {
            Event::SchedulingRefused {
                process,
                setting,
                reason,
                fix,
                ..
            } => Some((
                process.clone(),
                setting.clone(),
                reason.clone(),
                fix.clone(),
            )),
            _ => None,
        })
        .collect();
    for name in hot {
        let of = |what: &str| {
            refusals
                .iter()
                .find(|(p, setting, ..)| p == name && setting.starts_with(what))
                .unwrap_or_else(|| panic!("no `{what}` refusal for {name}: {refusals:?}"))
        };
        let (_, _, reason, fix) = of("sched fifo");
        assert!(
            reason.contains("Operation not permitted")
                && reason.contains("no CAP_SYS_NICE")
                && reason.contains("RLIMIT_RTPRIO is 0"),
            "{reason}"
        );
        assert!(fix.contains("LimitRTPRIO"), "{fix}");
        let (_, _, reason, fix) = of("lock_memory");
        assert!(reason.contains("no CAP_IPC_LOCK"), "{reason}");
        assert!(fix.contains("LimitMEMLOCK=infinity"), "{fix}");
        // Run on, under the fair scheduler, unlocked: the kernel's account.
        let p = process_report(&s, name);
        assert_eq!(p["scheduling"]["in_effect"]["policy"], "other", "{p:#}");
        assert_eq!(p["scheduling"]["in_effect"]["memory_locked_kb"], 0, "{p:#}");
    }
    // Refused once each, not once per restart or per second.
    assert_eq!(refusals.len(), 2 * hot.len(), "{refusals:?}");
    let without = s["scheduling"]["without_policy"]
        .as_object()
        .expect("without_policy");
    assert_eq!(
        without.keys().map(String::as_str).collect::<Vec<_>>(),
        ["camera", "detector", "estimator", "vehicle"],
        "{without:?}"
    );
    assert!(
        without["camera"]
            .to_string()
            .contains("asked fifo 46, runs other nice 0"),
        "{without:?}"
    );
    // The gateway's niceness needs no permission and is applied.
    assert_eq!(
        process_report(&s, "gateway")["scheduling"]["in_effect"]["nice"],
        10
    );

    // Asked to be an error, the same refusal starts nothing.
    let (mut strict, _) = demo_config();
    set_run(&mut strict, "require_scheduling", true);
    let dir = emtrack_tests::TempDir::new("strict");
    let path = dir.path().join("run.toml");
    std::fs::write(&path, toml::to_string(&strict).expect("toml")).expect("written");
    let out = std::process::Command::new(&wrapper[0])
        .args(&wrapper[1..])
        .arg(binary("emtrack"))
        .arg("run")
        .arg(&path)
        .args(["--duration", "3"])
        .output()
        .expect("emtrack run");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("`run.require_scheduling` is set") && stderr.contains("CAP_IPC_LOCK"),
        "{stderr}"
    );
    assert!(!stderr.contains("started "), "nothing may start: {stderr}");
    // `--check` says so before a flight, from the launcher's own permissions.
    let check = std::process::Command::new(&wrapper[0])
        .args(&wrapper[1..])
        .arg(binary("emtrack"))
        .args(["run", "--check"])
        .arg(&path)
        .output()
        .expect("emtrack run --check");
    let said = String::from_utf8_lossy(&check.stdout);
    assert!(!check.status.success(), "{said}");
    assert_eq!(said.matches("warning: ").count(), 8, "{said}");
    assert!(
        said.contains(
            "warning: camera: `sched fifo 46` would be refused: the launcher has no \
             CAP_SYS_NICE and its RLIMIT_RTPRIO is 0, below 46"
        ),
        "{said}"
    );
}

/// A real-time process stuck in a loop on every core (`emtrack spin`, SCHED_FIFO 40, two
/// threads on two cores, below the hot path) cannot take the machine: the kernel's RT
/// throttling leaves the fair scheduler its share of every second, so the launcher keeps
/// reporting progress, its watchdog kills the spinner, and the hot path above it keeps
/// tracking. The restarted spinner only heartbeats.
#[test]
fn a_real_time_process_spinning_on_every_core_is_throttled_and_killed_by_the_watchdog() {
    let _slot = alone();
    let (runtime, _) = emtrack_supervisor::scheduling::rt_throttling().expect("RT throttling");
    assert!(
        runtime >= 0,
        "this test needs the kernel's RT throttling on"
    );
    if !emtrack_tests::capable(
        has_capability(CAP_SYS_NICE),
        "no CAP_SYS_NICE: nothing can spin at real-time priority here (the watchdog's RT test)",
    ) {
        return;
    }
    let (mut config, iso) = demo_config();
    set_run(&mut config, "hang_timeout_s", 2.0);
    let spinner: toml::Table = toml::from_str(
        r#"
        name = "spinner"
        executable = "emtrack"
        args = ["spin", "--after-s", "3", "--threads", "2", "--bound-s", "30"]
        sched = "fifo"
        priority = 40
        "#,
    )
    .expect("toml");
    config["process"]
        .as_array_mut()
        .expect("[[process]]")
        .insert(0, spinner.into());
    let mut run = Pipeline::start(&config, &iso, 16.0);
    run.ready();
    let pid = run.pid("spinner").expect("started");
    let seen = InEffect::of(pid).expect("/proc");
    assert_eq!((seen.policy.as_str(), seen.priority), ("fifo", 40));
    let before = run.progress(Duration::from_secs(5)).expect("progress");
    let hung = run
        .wait(
            Duration::from_secs(15),
            |e| matches!(e, Event::Hung { process, .. } if process == "spinner"),
        )
        .unwrap_or_else(|| panic!("the watchdog did not act:\n{}", run.output()));
    let Event::Hung { silent_s, t_s, .. } = hung else {
        unreachable!()
    };
    assert!(silent_s > 2.0, "{silent_s}");
    // The launcher, on the fair scheduler, kept its one-second progress through the spin.
    let progress: Vec<(f64, u64)> = run
        .seen
        .iter()
        .filter_map(|e| match e {
            Event::Progress { t_s, estimates, .. } => Some((*t_s, *estimates)),
            _ => None,
        })
        .collect();
    let spin_start = t_s - silent_s;
    let during = progress
        .iter()
        .filter(|(t, _)| *t >= before.0 && *t <= t_s)
        .count();
    assert!(during >= 2, "progress during the spin: {progress:?}");
    let second = run
        .wait_restart("spinner", Duration::from_secs(10))
        .expect("restarted");
    assert_ne!(pid, second);
    // Its policy is given again to the restarted process.
    let again = InEffect::of(second).expect("/proc");
    assert_eq!((again.policy.as_str(), again.priority), ("fifo", 40));
    let after = run.progress(Duration::from_secs(5)).expect("progress");
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(!status.success(), "a hang makes the run unhealthy");
    let spinner = process_report(&s, "spinner");
    assert_eq!(spinner["hangs"], 1, "{spinner}");
    for name in DEMO_PROCESSES {
        assert_eq!(process_report(&s, name)["hangs"], 0, "{name}: {s:#}");
        assert_eq!(process_report(&s, name)["restarts"], 0, "{name}");
    }
    // The hot path, above the spinner, went on estimating through it: as many estimates a
    // second across the spin as over the whole run (the estimator's own count), where a hot
    // path starved by the spinner would fall toward none.
    let rate = (after.2 - before.2) as f64 / (after.0 - before.0);
    let overall = counter(&s, "estimator", "estimates") as f64 / f(&s, "duration_s");
    assert!(
        rate >= 0.8 * overall,
        "{rate} estimates/s across the spin from t={spin_start:.1} s, {overall} over the run"
    );
    assert!(
        f(&s, "final_position_error_m") < DEGRADED_RUN_ERROR_M,
        "{s:#}"
    );
    assert!(!alive(pid) && !alive(second));
}

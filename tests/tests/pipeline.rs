//! The vehicle pipeline end to end: `emtrack run` starting the real camera, detector,
//! estimator and planner processes over iceoryx2, each test on its own iceoryx2 prefix and
//! namespace. Runs one pipeline at a time: two pipelines on two cores would starve each other
//! and measure the machine, not the code.

use std::sync::Mutex;
use std::time::Duration;

use emtrack_tests::{Pipeline, alive, demo_config, process, signal};
use nix::sys::signal::Signal;
use serde_json::Value;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn u(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("`{key}` is not a count in {v:#}"))
}

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("`{key}` is not a number in {v:#}"))
}

fn process_report<'a>(summary: &'a Value, name: &str) -> &'a Value {
    summary["processes"]
        .as_array()
        .and_then(|ps| ps.iter().find(|p| p["name"] == name))
        .unwrap_or_else(|| panic!("no process `{name}` in {summary:#}"))
}

fn counter(summary: &Value, process: &str, name: &str) -> u64 {
    summary["counters"][process][name]
        .as_u64()
        .unwrap_or_else(|| panic!("no counter {process}.{name}"))
}

/// The demo as the README runs it: 20 s, every frame accounted for, converged, zero-copy,
/// bounded shared memory, owner-only iceoryx2 files, and nothing left behind.
#[test]
fn the_demo_converges_with_every_frame_accounted_for_and_leaves_nothing_behind() {
    let _one = serial();
    let (config, prefix) = demo_config();
    let mut run = Pipeline::start(&config, &prefix, 20.0);
    assert!(
        run.wait_for("all 5 processes ready", Duration::from_secs(30))
            .is_some(),
        "{}",
        run.output.join("\n")
    );
    // Every shared-memory segment, event socket and service file of the run is readable and
    // writable by its owner only: another user on the vehicle can neither read the frames nor
    // publish into the pipeline.
    // The gateway, which serves the outside, runs nicer than the hot path (`nice = 10`).
    let nice = |pid: u32| {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("stat");
        let fields: Vec<&str> = stat[stat.rfind(')').expect(")") + 2..].split(' ').collect();
        fields[16].parse::<i32>().expect("niceness")
    };
    assert_eq!(nice(run.pid("gateway").expect("gateway")), 10);
    assert_eq!(nice(run.pid("estimator").expect("estimator")), 0);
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
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{}", run.output.join("\n"));

    let frames = u(&s, "frames");
    assert!(frames >= 900, "{frames} frames in 20 s at 50 Hz");
    assert_eq!(u(&s, "measurements") + u(&s, "frames_dropped"), frames);
    assert_eq!(u(&s, "frames_dropped"), 0, "a clean run drops nothing");
    assert!(u(&s, "estimates") as f64 >= 0.9 * u(&s, "measurements") as f64);
    let error = f(&s, "final_position_error_m");
    assert!(error < 0.2, "final error {error} m");
    assert!(f(&s, "rmse_last_half_m") < 0.2);
    assert_eq!(s["processes"].as_array().map(Vec::len), Some(5));
    for name in ["camera", "detector", "estimator", "planner", "gateway"] {
        let p = process_report(&s, name);
        assert_eq!(p["restarts"], 0, "{name}");
        assert_eq!(p["exit"], "exit code 0", "{name}");
    }
    // Zero copy: every frame the detector read lay in a /dev/shm mapping.
    assert_eq!(
        counter(&s, "detector", "zero_copy_frames"),
        counter(&s, "detector", "frames")
    );
    // Shared memory of the whole run: 7 frames of the frame service plus the other services
    // (mostly the 512-deep measurement, estimate and truth streams; docs/messages.md).
    let frame = 640 * 480;
    assert!(
        u(&s, "shm_bytes") <= 7 * frame + (7 << 19),
        "{} bytes of /dev/shm",
        u(&s, "shm_bytes")
    );
    // The pipeline at 50 Hz is light: no busy loop anywhere.
    assert!(
        f(&s, "cpu_percent_total") < 10.0,
        "{} % CPU",
        f(&s, "cpu_percent_total")
    );

    // Nothing left: no process, no file of the run's prefix.
    for (name, pid) in &run.started {
        assert!(!alive(*pid), "{name} ({pid}) still runs");
    }
    assert_eq!(run.leftovers(), Vec::<std::path::PathBuf>::new());
}

/// A different executable (the paper's brightest-pixel detector, a separate program sharing
/// only the message contract) replaces the detector by configuration; the estimator's
/// configuration is not touched.
#[test]
fn a_different_detector_executable_is_swapped_in_by_config() {
    let _one = serial();
    let (mut config, prefix) = demo_config();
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
    let mut run = Pipeline::start(&config, &prefix, 12.0);
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{}", run.output.join("\n"));
    let frames = u(&s, "frames");
    assert!(frames >= 500);
    assert_eq!(u(&s, "measurements") + u(&s, "frames_dropped"), frames);
    assert!(u(&s, "detections") as f64 > 0.95 * frames as f64);
    assert!(
        counter(&s, "estimator", "full_updates") > 100,
        "the peak strengths are fused"
    );
    let error = f(&s, "final_position_error_m");
    assert!(
        error < 0.5,
        "final error {error} m with the paper's detector"
    );
    assert!(run.leftovers().is_empty());
}

/// SIGKILLs process `name` of `run` and waits (bounded) for the launcher to reap and restart
/// it; returns the old and the new pid.
fn kill_and_await_restart(run: &mut Pipeline, name: &str) -> (u32, u32) {
    let first = run.pid(name).expect("the process was started");
    signal(first, Signal::SIGKILL);
    assert!(
        run.wait_for(&format!("{name} exited (signal 9)"), Duration::from_secs(5))
            .is_some(),
        "{}",
        run.output.join("\n")
    );
    assert!(
        run.wait_for(&format!("started {name}"), Duration::from_secs(10))
            .is_some(),
        "{}",
        run.output.join("\n")
    );
    let second = run.pid(name).expect("restarted");
    assert_ne!(first, second);
    (first, second)
}

/// Waits for `n` progress lines (one per second of the run).
fn wait_seconds(run: &mut Pipeline, n: usize) {
    for _ in 0..n {
        assert!(run.wait_for("t=", Duration::from_secs(5)).is_some());
    }
}

/// The detector is SIGKILLed mid-run: the launcher restarts it, the estimator coasts through
/// the gap and then fuses the new detector's measurements.
#[test]
fn a_killed_detector_is_restarted_and_the_estimator_coasts_then_resumes() {
    let _one = serial();
    let (config, prefix) = demo_config();
    let mut run = Pipeline::start(&config, &prefix, 14.0);
    assert!(
        run.wait_for("all 5 processes ready", Duration::from_secs(30))
            .is_some()
    );
    // Five seconds of tracking before the kill.
    wait_seconds(&mut run, 5);
    let (first, second) = kill_and_await_restart(&mut run, "detector");
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{}", run.output.join("\n"));
    assert_eq!(process_report(&s, "detector")["restarts"], 1);
    assert!(
        counter(&s, "estimator", "coasted") >= 1,
        "the estimator coasted through the gap"
    );
    assert!(u(&s, "estimates_after_last_restart") > 200);
    let frames = u(&s, "frames");
    assert_eq!(u(&s, "measurements") + u(&s, "frames_dropped"), frames);
    assert!(
        u(&s, "frames_dropped") > 0,
        "frames sent while no detector ran are counted"
    );
    assert!(f(&s, "final_position_error_m") < 0.5);
    assert!(!alive(first) && !alive(second));
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
}

/// Runs the demo for `duration_s`, SIGKILLs `first` after `wait_first` progress lines and
/// `second` after `wait_second` more, and checks the run recovers: both restarted once, no other
/// process restarted, each restarted process's status says it is a restart, estimates answering
/// new measurements resumed within 1 s of each restart, >= 200 estimates after the last
/// restart, final error < 0.5 m, every frame measured or counted as dropped, no process or
/// iceoryx2 file left.
fn two_kills_recover(duration_s: f64, first: (&str, usize), second: (&str, usize)) {
    let _one = serial();
    let (config, prefix) = demo_config();
    let mut run = Pipeline::start(&config, &prefix, duration_s);
    assert!(
        run.wait_for("all 5 processes ready", Duration::from_secs(30))
            .is_some()
    );
    let mut pids = Vec::new();
    for (name, wait) in [first, second] {
        wait_seconds(&mut run, wait);
        let (old, new) = kill_and_await_restart(&mut run, name);
        pids.extend([old, new]);
    }
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{}", run.output.join("\n"));
    for name in ["camera", "detector", "estimator", "planner", "gateway"] {
        let expected = u64::from(name == first.0 || name == second.0);
        let report = process_report(&s, name);
        assert_eq!(report["restarts"], expected, "{name}");
        assert_eq!(
            counter(&s, name, "restarted"),
            expected,
            "{name}: status of the restart"
        );
        if expected == 1 {
            let resume = report["resume_s"].as_f64().unwrap_or(f64::NAN);
            assert!(
                resume <= 1.0,
                "{name}: estimates resumed {resume} s after the restart"
            );
        } else {
            assert!(report["resume_s"].is_null(), "{name}: {report}");
        }
    }
    assert!(u(&s, "estimates_after_last_restart") >= 200, "{s}");
    assert!(f(&s, "final_position_error_m") < 0.5, "{s}");
    assert_eq!(
        u(&s, "measurements") + u(&s, "frames_dropped"),
        u(&s, "frames"),
        "{s}"
    );
    assert!(pids.iter().all(|p| !alive(*p)));
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
}

/// The demo for 24 s with the detector SIGKILLed at about 8 s and the estimator at about 14 s:
/// both restarted, the new estimator starts a new track and converges again.
#[test]
fn the_detector_and_then_the_estimator_killed_mid_run_are_restarted_and_tracking_resumes() {
    two_kills_recover(24.0, ("detector", 7), ("estimator", 5));
}

/// The camera (whose replacement counts frames from 0 again) and then the gateway SIGKILLed
/// mid-run: both restarted, estimates resume, the frame accounting spans both cameras.
#[test]
fn the_camera_and_then_the_gateway_killed_mid_run_are_restarted_and_tracking_resumes() {
    two_kills_recover(20.0, ("camera", 4), ("gateway", 4));
}

/// A hung process (SIGSTOPped and never continued) stops reporting status: the launcher's
/// watchdog kills it after `run.hang_timeout_s` and restarts it, and tracking resumes.
#[test]
fn a_hung_detector_is_caught_by_the_watchdog_and_restarted() {
    let _one = serial();
    let (mut config, prefix) = demo_config();
    config["run"]
        .as_table_mut()
        .expect("[run]")
        .insert("hang_timeout_s".into(), 2.0.into());
    let mut run = Pipeline::start(&config, &prefix, 16.0);
    assert!(
        run.wait_for("all 5 processes ready", Duration::from_secs(30))
            .is_some()
    );
    wait_seconds(&mut run, 3);
    let first = run.pid("detector").expect("started");
    signal(first, Signal::SIGSTOP);
    let line = run
        .wait_for("detector hung", Duration::from_secs(8))
        .unwrap_or_else(|| panic!("no watchdog line:\n{}", run.output.join("\n")));
    assert!(line.contains("no status for"), "{line}");
    assert!(
        run.wait_for("started detector", Duration::from_secs(10))
            .is_some()
    );
    let second = run.pid("detector").expect("restarted");
    assert_ne!(first, second);
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{}", run.output.join("\n"));
    let detector = process_report(&s, "detector");
    assert_eq!(detector["hangs"], 1, "{detector}");
    assert_eq!(detector["restarts"], 1, "{detector}");
    for name in ["camera", "estimator", "planner", "gateway"] {
        assert_eq!(process_report(&s, name)["hangs"], 0, "{name}");
    }
    assert!(u(&s, "estimates_after_last_restart") >= 200, "{s}");
    assert!(f(&s, "final_position_error_m") < 0.5, "{s}");
    assert_eq!(
        u(&s, "measurements") + u(&s, "frames_dropped"),
        u(&s, "frames")
    );
    assert!(!alive(first) && !alive(second));
    assert!(run.leftovers().is_empty(), "{:?}", run.leftovers());
}

/// Bad frames (wrong size, wrong stride, unknown format) and bad poses (NaN, non-unit
/// quaternion, stamps going back) are counted and refused, and nothing crashes.
#[test]
fn bad_frames_and_poses_are_counted_and_refused_without_a_crash() {
    let _one = serial();
    let (mut config, prefix) = demo_config();
    let camera = process(&mut config, "camera");
    let faults: toml::Table =
        toml::from_str("bad_frame_every = 25\nbad_pose_every = 40").expect("valid");
    camera["config"]["sim"]
        .as_table_mut()
        .expect("[sim]")
        .insert("faults".into(), toml::Value::Table(faults));
    let mut run = Pipeline::start(&config, &prefix, 8.0);
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{}", run.output.join("\n"));
    let frames = u(&s, "frames");
    let rejected = counter(&s, "detector", "rejected");
    assert!(
        rejected >= frames / 25 - 1 && rejected <= frames / 25 + 1,
        "{rejected} of {frames}"
    );
    assert_eq!(u(&s, "rejected_frames"), rejected);
    assert_eq!(
        u(&s, "measurements") + u(&s, "frames_dropped"),
        frames,
        "refused frames are still answered"
    );
    let poses = counter(&s, "camera", "poses");
    let refused = counter(&s, "estimator", "poses_rejected");
    assert!(
        refused >= poses / 40 - 1 && refused <= poses / 40 + 1,
        "{refused} of {poses}"
    );
    for name in ["camera", "detector", "estimator", "planner", "gateway"] {
        assert_eq!(process_report(&s, name)["restarts"], 0, "{name} crashed");
    }
    assert!(f(&s, "final_position_error_m") < 0.5);
}

/// The file source replays an EuRoC-style recording (PGM frames, `data.csv`, a pose CSV)
/// through the same pipeline; a finished recording ends the camera without a restart.
#[test]
fn a_recording_is_replayed_through_the_pipeline() {
    let _one = serial();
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

    let (mut config, prefix) = demo_config();
    let camera = process(&mut config, "camera");
    camera.insert("restart".into(), false.into());
    let cfg = camera["config"].as_table_mut().expect("config");
    cfg.insert("source".into(), "files".into());
    cfg.remove("sim");
    let files: toml::Table =
        toml::from_str(&format!("dir = {:?}", rec.path().display().to_string())).expect("valid");
    cfg.insert("files".into(), toml::Value::Table(files));
    let mut run = Pipeline::start(&config, &prefix, 5.0);
    assert!(
        run.wait_for(
            "camera exited (exit code 0), not restarted",
            Duration::from_secs(20)
        )
        .is_some(),
        "{}",
        run.output.join("\n")
    );
    let (status, s) = run.finish(Duration::from_secs(30));
    assert!(status.success(), "{}", run.output.join("\n"));
    assert_eq!(u(&s, "frames"), 100);
    assert_eq!(u(&s, "measurements"), 100);
    assert_eq!(u(&s, "detections"), 100);
    assert_eq!(
        counter(&s, "estimator", "no_pose"),
        0,
        "the recorded poses bracket every frame"
    );
    assert_eq!(process_report(&s, "camera")["restarts"], 0);
    assert!(run.leftovers().is_empty());
}

/// SIGINT to the launcher stops the pipeline in order: every process exits cleanly, the frames
/// in flight are still measured, and nothing is left behind.
#[test]
fn sigint_stops_every_process_cleanly() {
    let _one = serial();
    let (config, prefix) = demo_config();
    let mut run = Pipeline::start(&config, &prefix, 60.0);
    assert!(
        run.wait_for("all 5 processes ready", Duration::from_secs(30))
            .is_some()
    );
    assert!(run.wait_for("t=", Duration::from_secs(5)).is_some());
    assert!(run.wait_for("t=", Duration::from_secs(5)).is_some());
    signal(run.launcher_pid(), Signal::SIGINT);
    let (status, s) = run.finish(Duration::from_secs(30));
    assert!(status.success(), "{}", run.output.join("\n"));
    assert!(run.output.iter().any(|l| l == "stopping on signal"));
    for name in ["camera", "detector", "estimator", "planner"] {
        assert_eq!(process_report(&s, name)["exit"], "exit code 0", "{name}");
    }
    assert_eq!(
        u(&s, "measurements") + u(&s, "frames_dropped"),
        u(&s, "frames")
    );
    assert_eq!(u(&s, "frames_dropped"), 0);
    assert!(run.leftovers().is_empty());
}

/// The number after `key` in a launcher progress line (`t=  5.0 s  frames    250 ...`).
fn progress_number(line: &str, key: &str) -> u64 {
    line.split_whitespace()
        .skip_while(|w| *w != key)
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no `{key}` in progress line {line:?}"))
}

/// Stops `name` (SIGSTOP) for three progress lines and returns how far the launcher's `key`
/// figure (camera frames, estimates seen) advanced meanwhile, per second.
fn rate_while_stopped(run: &mut Pipeline, name: &str, key: &str) -> f64 {
    let pid = run.pid(name).expect("started");
    let before = run
        .wait_for("t=", Duration::from_secs(5))
        .expect("progress");
    signal(pid, Signal::SIGSTOP);
    let start = std::time::Instant::now();
    let mut after = before.clone();
    for _ in 0..3 {
        after = run
            .wait_for("t=", Duration::from_secs(5))
            .expect("progress");
    }
    let elapsed = start.elapsed().as_secs_f64();
    signal(pid, Signal::SIGCONT);
    (progress_number(&after, key) - progress_number(&before, key)) as f64 / elapsed
}

/// A consumer that stops reading never blocks its producer: with the detector stopped the
/// camera keeps publishing at its rate and the frames the detector never read are counted as
/// dropped; with the planner stopped the estimator keeps publishing, and the planner, once
/// continued, reads what its stream buffered and counts what it lost. No restarts (the stops
/// are shorter than the watchdog's timeout), every frame accounted for.
#[test]
fn a_consumer_that_stops_reading_never_blocks_its_producer() {
    let _one = serial();
    let (config, prefix) = demo_config();
    let mut run = Pipeline::start(&config, &prefix, 16.0);
    assert!(
        run.wait_for("all 5 processes ready", Duration::from_secs(30))
            .is_some()
    );
    wait_seconds(&mut run, 2);
    let frame_rate = rate_while_stopped(&mut run, "detector", "frames");
    let estimate_rate = rate_while_stopped(&mut run, "planner", "estimates");
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{}", run.output.join("\n"));
    // The demo runs at 50 Hz; frames are read from 1 Hz statuses (±50 over the 3 s), and a
    // blocked producer would show about 0.
    assert!(
        frame_rate > 30.0,
        "camera published {frame_rate:.1} frames/s while the detector was stopped"
    );
    assert!(
        estimate_rate > 30.0,
        "estimator published {estimate_rate:.1} estimates/s while the planner was stopped"
    );
    for name in ["camera", "detector", "estimator", "planner", "gateway"] {
        assert_eq!(process_report(&s, name)["restarts"], 0, "{name}");
    }
    // About 3 s of frames (150) never read by the stopped detector, minus its 5-frame buffer.
    let dropped = counter(&s, "detector", "dropped");
    assert!(dropped >= 100, "detector counted {dropped} dropped frames");
    assert!(u(&s, "frames_dropped") >= dropped, "{s}");
    assert_eq!(
        u(&s, "measurements") + u(&s, "frames_dropped"),
        u(&s, "frames"),
        "{s}"
    );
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
    let _one = serial();
    let (config, prefix) = demo_config();
    let mut run = Pipeline::start(&config, &prefix, 12.0);
    assert!(
        run.wait_for("all 5 processes ready", Duration::from_secs(30))
            .is_some()
    );
    let names = ["estimator", "detector", "gateway", "camera"];
    let pids: Vec<u32> = names.iter().map(|n| run.pid(n).expect("started")).collect();
    for &pid in &pids {
        signal(pid, Signal::SIGSTOP);
        // Held stopped for one progress line of the launcher (about a second).
        assert!(run.wait_for("t=", Duration::from_secs(5)).is_some());
        signal(pid, Signal::SIGCONT);
    }
    let (status, s) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{}", run.output.join("\n"));
    for (name, pid) in names.iter().zip(&pids) {
        let report = process_report(&s, name);
        assert_eq!(report["restarts"], 0, "{name}: {report}");
        assert_eq!(report["pid"], *pid, "{name}");
        assert_eq!(report["exit"], "exit code 0", "{name}");
    }
    assert_eq!(
        u(&s, "measurements") + u(&s, "frames_dropped"),
        u(&s, "frames")
    );
    assert!(f(&s, "final_position_error_m") < 0.5);
    assert!(run.leftovers().is_empty());
}

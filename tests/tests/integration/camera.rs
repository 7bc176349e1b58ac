//! The live-camera path for real, without a camera: `source = "pipe"` reading a command's raw
//! frames, a spot drawn on a known path (config/pipe-demo.toml's scene), through the real
//! camera, detector and estimator processes. The measured pixels are read off the measurement
//! service by this test and compared with the path drawn.
//!
//! The command is the project's own generator (`tests/python/spot_frames.py`, Python's standard
//! library only); one test draws the same scene with ffmpeg's synthetic `lavfi` input, as
//! config/pipe-demo.toml does, where ffmpeg is on PATH (`.ci/run` installs it and requires it).

use std::time::Duration;

use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{Names, Qos, Receiver, create_node};
use emtrack_msgs::{Measurement, measurement_flags};
use emtrack_tests::summary::{counter, reconciled};
use emtrack_tests::{Pipeline, isolated_config, pipeline_slot, process};

/// The spot's centre at frame `n` of the drawn scene (config/pipe-demo.toml), pixels.
fn drawn(n: u64) -> (f64, f64) {
    let t = n as f64 / 25.0;
    (
        159.5 + 80.0 * (0.8 * t).cos(),
        119.5 + 60.0 * (0.8 * t).sin(),
    )
}

/// What draws the frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Drawer {
    /// `tests/python/spot_frames.py`.
    Generator,
    /// ffmpeg's `lavfi` input, as config/pipe-demo.toml runs it.
    Ffmpeg,
}

/// config/pipe-demo.toml, isolated, its frames drawn by `drawer` (`sixteen_bit`, the generator
/// only: the same scene in `gray16le`, read as V4L2 `Y16`, published MONO16), then its camera's
/// `[pipe]` table edited by `edit`.
fn pipe_demo(
    drawer: Drawer,
    sixteen_bit: bool,
    edit: impl FnOnce(&mut toml::Table),
) -> (toml::Table, emtrack_tests::Isolation) {
    let (mut config, iso) = isolated_config("pipe-demo.toml");
    let camera = process(&mut config, "camera");
    let pipe = camera["config"]["pipe"].as_table_mut().expect("[pipe]");
    if sixteen_bit {
        pipe.insert("format".into(), "y16".into());
    }
    let command = pipe["command"].as_array_mut().expect("command");
    match drawer {
        Drawer::Generator => {
            let script = emtrack_tests::repo_dir().join("tests/python/spot_frames.py");
            *command = vec![
                "python3".into(),
                script.display().to_string().into(),
                "--format".into(),
                if sixteen_bit { "gray16le" } else { "gray" }.into(),
            ];
        }
        // As config/pipe-demo.toml has it. (No test draws 16-bit frames with ffmpeg.)
        Drawer::Ffmpeg => assert!(!sixteen_bit, "16-bit frames are drawn by the generator"),
    }
    edit(pipe);
    (config, iso)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Measurements,
    Done,
}

/// Runs config/pipe-demo.toml drawn by `drawer` for `duration_s` and collects the
/// measurements published while it runs: `(frame_seq, pixel, flags)`. Returns them with the
/// summary.
fn run_pipe_demo(
    drawer: Drawer,
    sixteen_bit: bool,
    duration_s: f64,
) -> (Vec<(u64, [f64; 2], u32)>, serde_json::Value) {
    let (config, iso) = pipe_demo(drawer, sixteen_bit, |_| {});
    let mut run = Pipeline::start(&config, &iso, duration_s);
    run.ready();
    let node = create_node(&iso.bus, "pipe-test").expect("node");
    let names = Names::new(&iso.bus.namespace);
    let rx: Receiver<Measurement> = Receiver::open(
        &node,
        &names.measurement("cam0").expect("name"),
        Qos::STREAM,
    )
    .expect("measurement subscriber");
    let mut seen = Vec::new();
    let mut events = EventLoop::new();
    events
        .input(Key::Measurements, rx.listener())
        .tick(Key::Done, Duration::from_secs_f64(duration_s - 3.0))
        .expect("tick");
    let mut failed = None;
    events
        .run(|wake| match wake {
            Wake::Input(Key::Measurements) => {
                if let Err(e) = rx.drain(|m| seen.push((m.frame_seq, m.pixel, m.flags))) {
                    failed = Some(e);
                    return Flow::Stop;
                }
                Flow::Continue
            }
            _ => Flow::Stop,
        })
        .expect("event loop");
    assert!(failed.is_none(), "{failed:?}");
    let s = run.finish_ok(Duration::from_secs(30));
    (seen, s)
}

/// Checks what the test saw against the drawn path; returns the largest error, px.
fn check_against_the_drawn_path(seen: &[(u64, [f64; 2], u32)], s: &serde_json::Value) -> f64 {
    assert!(reconciled(s).is_empty(), "{:#}", s["accounting"]);
    let frames = counter(s, "camera", "frames");
    let detections = counter(s, "detector", "detections");
    assert!(frames >= 100, "{frames} frames in the run");
    assert!(
        detections as f64 >= 0.95 * frames as f64,
        "{detections} of {frames} frames detected"
    );
    // The camera's frame numbers are the drawer's only if no frame was skipped: counted by the
    // camera itself.
    for skip in [
        "frames_replaced",
        "loan_failures",
        "pipe_restarts",
        "pipe_convert_failures",
    ] {
        assert_eq!(counter(s, "camera", skip), 0, "{skip}");
    }
    assert_eq!(counter(s, "camera", "pipe_starts"), 1);
    assert!(seen.len() >= 50, "{} measurements seen", seen.len());
    let mut worst: f64 = 0.0;
    for (n, px, flags) in seen {
        assert!(
            flags & measurement_flags::DETECTED != 0,
            "frame {n}: {flags:#x}"
        );
        let (u, v) = drawn(*n);
        let err = (px[0] - u).hypot(px[1] - v);
        assert!(
            err <= 0.5,
            "frame {n}: measured ({:.3}, {:.3}), drawn ({u:.3}, {v:.3}): {err:.3} px",
            px[0],
            px[1]
        );
        worst = worst.max(err);
    }
    worst
}

/// The spot `drawer` draws, measured on its drawn path, every frame read in place.
fn measures_the_drawn_spot(drawer: Drawer) {
    let _slot = pipeline_slot();
    let (seen, s) = run_pipe_demo(drawer, false, 10.0);
    let worst = check_against_the_drawn_path(&seen, &s);
    eprintln!(
        "MONO8 ({drawer:?}): {} measurements, worst {worst:.3} px",
        seen.len()
    );
    assert_eq!(
        counter(&s, "detector", "zero_copy_frames"),
        counter(&s, "detector", "frames")
    );
    assert!(counter(&s, "detector", "strength_auto_exposure") == 0);
}

#[test]
fn the_pipe_source_measures_a_spot_on_its_drawn_path() {
    measures_the_drawn_spot(Drawer::Generator);
}

/// The same scene drawn by an independent program, ffmpeg, as config/pipe-demo.toml runs it.
#[test]
fn the_pipe_source_measures_an_ffmpeg_spot_on_its_drawn_path() {
    if emtrack_tests::program("ffmpeg", "draws this test's frames") {
        measures_the_drawn_spot(Drawer::Ffmpeg);
    }
}

#[test]
fn mono16_frames_go_through_the_detector_and_the_estimator() {
    let _slot = pipeline_slot();
    let (seen, s) = run_pipe_demo(Drawer::Generator, true, 8.0);
    let worst = check_against_the_drawn_path(&seen, &s);
    eprintln!("MONO16: {} measurements, worst {worst:.3} px", seen.len());
    // Read in place (an aligned payload), with valid strengths, and estimated from.
    assert_eq!(counter(&s, "detector", "frames_realigned"), 0);
    assert_eq!(counter(&s, "detector", "rejected"), 0);
    assert!(counter(&s, "estimator", "measurements") == counter(&s, "detector", "measurements"));
    assert!(
        counter(&s, "estimator", "full_updates") > 0,
        "the estimator used the 16-bit strengths: {:#}",
        s["counters"]["estimator"]
    );
}

#[test]
fn a_pipe_command_without_a_fixed_exposure_runs_bearing_only() {
    let _slot = pipeline_slot();
    let (config, iso) = pipe_demo(Drawer::Generator, false, |pipe| {
        pipe.remove("exposure_us");
    });
    let mut run = Pipeline::start(&config, &iso, 5.0);
    let (status, s) = run.finish(Duration::from_secs(30));
    assert!(status.success(), "{}", run.output());
    let detections = counter(&s, "detector", "detections");
    assert!(detections > 50);
    assert_eq!(
        counter(&s, "detector", "strength_auto_exposure"),
        detections
    );
    assert_eq!(
        s["strength_valid"], 0,
        "no strength from an automatic exposure"
    );
    assert_eq!(counter(&s, "estimator", "full_updates"), 0);
}

/// `emtrack camera-check --source sim`: the paper's linearity test on emtrack's image model.
fn camera_check(
    gamma: &str,
    dir: &std::path::Path,
) -> (std::process::ExitStatus, serde_json::Value) {
    let json = dir.join(format!("check-{gamma}.json"));
    let png = dir.join(format!("check-{gamma}.png"));
    let out = std::process::Command::new(emtrack_tests::binary("emtrack"))
        .args([
            "camera-check",
            "--source",
            "sim",
            "--gamma",
            gamma,
            "--json",
        ])
        .arg(&json)
        .arg("--plot")
        .arg(&png)
        .output()
        .expect("emtrack runs");
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(&json)
            .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr))),
    )
    .expect("JSON");
    let png = std::fs::read(&png).expect("a plot");
    assert_eq!(&png[1..4], b"PNG");
    (out.status, report)
}

#[test]
fn camera_check_passes_a_linear_camera_and_fails_a_gamma_encoded_one() {
    let dir = emtrack_tests::TempDir::new("camera-check");
    let (status, linear) = camera_check("1", dir.path());
    assert!(status.success(), "{linear:#}");
    assert_eq!(linear["linear"], true);
    let r2 = linear["fit"]["r2"].as_f64().expect("r2");
    assert!(r2 >= 0.999, "R² {r2}");
    // The knee: the brightest steps saturate, and they are left out of the fit.
    let knee = linear["knee"].as_f64().expect("a knee");
    assert!((0.7..0.9).contains(&knee), "knee {knee}");
    let steps = linear["steps"].as_array().expect("steps").len() as u64;
    assert!(linear["fit"]["points"].as_u64().expect("points") < steps);
    let black = linear["black_level"].as_f64().expect("black level");
    assert!(
        (black - 12.0).abs() < 0.5,
        "the model's background: {black}"
    );

    let (status, encoded) = camera_check("2.2", dir.path());
    assert!(
        !status.success(),
        "a gamma-encoded camera must fail: {encoded:#}"
    );
    assert_eq!(encoded["linear"], false);
    assert!(encoded["fit"]["r2"].as_f64().expect("r2") < 0.999);
}

/// The children of `pid`, from `/proc/*/stat` (field 4 is the parent).
fn children_of(pid: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .expect("/proc")
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|child| {
            std::fs::read_to_string(format!("/proc/{child}/stat")).is_ok_and(|stat| {
                // "pid (comm) state ppid ...": comm may hold spaces, so split after ')'.
                stat.rsplit_once(')')
                    .and_then(|(_, rest)| rest.split_whitespace().nth(1)?.parse::<u32>().ok())
                    == Some(pid)
            })
        })
        .collect()
}

#[test]
fn a_pipe_command_that_dies_is_restarted_and_counted_and_none_outlives_the_camera() {
    let _slot = pipeline_slot();
    let (config, iso) = pipe_demo(Drawer::Generator, false, |pipe| {
        pipe.insert("restart_backoff_ms".into(), 100.into());
    });
    let mut run = Pipeline::start(&config, &iso, 8.0);
    run.ready();
    run.seconds(2);
    let camera_pid = run.pid("camera").expect("a camera");
    let command = children_of(camera_pid);
    assert_eq!(command.len(), 1, "one command: {command:?}");
    emtrack_tests::signal(command[0], nix::sys::signal::Signal::SIGKILL);
    // Two progress seconds later (the back-off is 0.1 s), its successor runs.
    run.seconds(4);
    let successor = children_of(camera_pid);
    assert_eq!(successor.len(), 1, "the command again: {successor:?}");
    assert_ne!(successor, command);
    let s = run.finish_ok(Duration::from_secs(30));
    assert_eq!(counter(&s, "camera", "pipe_restarts"), 1);
    assert_eq!(counter(&s, "camera", "pipe_starts"), 2);
    assert!(reconciled(&s).is_empty(), "{:#}", s["accounting"]);
    // Frames kept coming after the restart: more than the 2 s before the kill.
    assert!(
        counter(&s, "camera", "frames") > 100,
        "{:#}",
        s["counters"]["camera"]
    );
    assert_eq!(
        counter(&s, "camera", "restarted"),
        0,
        "the camera itself was not restarted"
    );
    // The camera stops its command when it stops.
    assert!(
        !emtrack_tests::alive(successor[0]),
        "the command {} outlived the camera",
        successor[0]
    );
}

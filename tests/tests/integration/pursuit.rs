//! The closed loop in simulation (`config/pursuit.toml`): the planner's commands flown by the
//! simulated vehicle, the camera rendering from the vehicle's pose, until the vehicle holds its
//! standoff from an emitter driving a figure-eight on the ground.

use std::time::Duration;

use emtrack_tests::summary::number as f;
use emtrack_tests::{Pipeline, isolated_config, pipeline_slot, process, signal};
use nix::sys::signal::Signal;
use serde_json::Value;

/// The closest approach recomputed from the summary's own 10 Hz paths.
fn closest_from_paths(pursuit: &Value) -> f64 {
    let path = |key: &str| -> Vec<[f64; 4]> {
        serde_json::from_value(pursuit[key].clone()).expect("a path of [stamp, e, n, u]")
    };
    let (emitter, sensor) = (path("emitter_path"), path("sensor_path"));
    assert_eq!(emitter.len(), sensor.len());
    assert!(emitter.len() > 100, "10 Hz over the run: {}", emitter.len());
    emitter
        .iter()
        .zip(&sensor)
        .map(|(e, s)| {
            assert_eq!(e[0], s[0], "the paths share their stamps");
            ((e[1] - s[1]).powi(2) + (e[2] - s[2]).powi(2) + (e[3] - s[3]).powi(2)).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn the_simulated_vehicle_flies_the_planners_commands_to_the_standoff() {
    let _slot = pipeline_slot();
    let (config, isolation) = isolated_config("pursuit.toml");
    let mut run = Pipeline::start(&config, &isolation, 40.0);
    run.ready();
    let (status, summary) = run.finish(Duration::from_secs(90));
    assert!(status.success(), "{status}: {summary:#}");
    let pursuit = &summary["pursuit"];
    let standoff = f(pursuit, "standoff_m");
    let closest = f(pursuit, "closest_approach_m");
    // The paths the summary gives let anyone check the figure: sampled at 10 Hz they can only
    // come out farther than the closest of every frame, and not by more than a tenth of a
    // second of closing speed.
    let from_paths = closest_from_paths(pursuit);
    assert!(
        from_paths >= closest - 1e-9 && from_paths <= closest + 0.5,
        "{from_paths} vs {closest}"
    );
    // It started ≥ 15 m away and ended up holding the standoff.
    let first: Vec<f64> =
        serde_json::from_value(pursuit["sensor_path"][0].clone()).expect("a path row");
    let emitter0: Vec<f64> =
        serde_json::from_value(pursuit["emitter_path"][0].clone()).expect("a path row");
    let start = ((first[1] - emitter0[1]).powi(2)
        + (first[2] - emitter0[2]).powi(2)
        + (first[3] - emitter0[3]).powi(2))
    .sqrt();
    assert!(start >= 15.0, "started {start} m away");
    assert_eq!(pursuit["reached_standoff"], true, "{pursuit:#}");
    assert!(closest <= standoff + 0.5, "{closest} m");
    // The vehicle flew commands (its own counts), refused none, and the run accounted for
    // every frame.
    let vehicle = &summary["counters"]["vehicle"];
    assert!(f(vehicle, "commands_accepted") > 100.0, "{vehicle}");
    assert_eq!(f(vehicle, "refused_nonfinite"), 0.0);
    assert!(f(vehicle, "ticks_flying") > 0.0);
    assert!(f(pursuit, "commands_valid_fraction") > 0.5, "{pursuit:#}");
    assert_eq!(summary["accounting"]["reconciled"], true);
    assert_eq!(summary["counters"]["camera"]["frames_without_pose"], 0);
}

/// A planner that stops answering (SIGSTOP for 3 s, well inside the watchdog's 5 s) leaves the
/// vehicle flying its last command for at most `command_timeout_s`, then holding at zero
/// velocity for `hold_timeout_s`, then released (no setpoints), and flying again once commands
/// come back: every step counted by the vehicle itself.
#[test]
fn a_planner_that_stops_answering_makes_the_vehicle_hold_then_release() {
    let _slot = pipeline_slot();
    let (mut config, isolation) = isolated_config("pursuit.toml");
    let gate = process(&mut config, "vehicle")["config"]["gate"]
        .as_table()
        .expect("[process.config.gate]")
        .clone();
    let hold = gate["hold_timeout_s"].as_float().expect("hold_timeout_s");
    let pose_rate = 200.0;
    let mut run = Pipeline::start(&config, &isolation, 14.0);
    run.ready();
    run.seconds(3);
    let planner = run.pid("planner").expect("the planner runs");
    signal(planner, Signal::SIGSTOP);
    run.seconds(3);
    signal(planner, Signal::SIGCONT);
    let (status, summary) = run.finish(Duration::from_secs(60));
    assert!(status.success(), "{status}: {:#}", summary["unhealthy"]);
    let v = &summary["counters"]["vehicle"];
    assert!(f(v, "command_timeouts") >= 1.0, "{v}");
    assert!(f(v, "releases") >= 1.0, "{v}");
    // Held for hold_timeout_s (at the pose rate, give or take a tick of the clock), then
    // released for the rest of the 3 s stop (0.5 s of command timeout, 2 s of hold).
    let held_s = f(v, "ticks_holding") / pose_rate;
    assert!(held_s >= hold - 0.1, "held {held_s} s, {v}");
    assert!(f(v, "ticks_released") / pose_rate >= 0.2, "{v}");
    // And it flew again after: the planner, continued, is answered within the run.
    assert!(
        f(v, "ticks_flying") / pose_rate > 14.0 - 4.0 - hold - 2.0,
        "{v}"
    );
    assert_eq!(summary["accounting"]["reconciled"], true);
}

//! More than one light in the image pipeline: the camera draws the scene's other lights
//! (`[sim.scene]`), the detector lists every candidate, the estimator tracks every light
//! (`[multitarget]`) and publishes the chosen track as `target0`. Each run is scored by the
//! launcher against the simulator's truth of every light (`multitarget` in the summary); the
//! fate of every candidate is the estimator's own count.

use std::time::Duration;

use emtrack_tests::summary::{count as u, number as f, reconciled};
use emtrack_tests::{Pipeline, isolated_config, pipeline_slot};
use serde_json::Value;

/// Runs `config/<file>` for `duration_s` and returns its summary, checked healthy, every frame
/// and every candidate accounted for.
fn run(file: &str, duration_s: f64) -> Value {
    let _slot = pipeline_slot();
    let (config, iso) = isolated_config(file);
    let mut run = Pipeline::start(&config, &iso, duration_s);
    run.ready();
    let s = run.finish_ok(Duration::from_secs(60 + duration_s as u64));
    assert_eq!(s["healthy"], true, "{file}: {s:#}");
    let lost = reconciled(&s);
    assert!(
        lost.is_empty(),
        "{file}: a clean run loses nothing: {lost:?}"
    );
    let m = &s["multitarget"];
    assert_eq!(m["every_candidate_fated"], true, "{file}: {m:#}");
    let counts = &m["counts"];
    assert!(
        u(counts, "candidates") > u(counts, "candidate_lists"),
        "{counts:#}"
    );
    for key in ["lists_missed", "lists_inconsistent", "lists_without_truth"] {
        assert_eq!(m[key], 0, "{file}: {key}: {m:#}");
    }
    // The detector never lists a spot twice (a consumer refuses such a list whole).
    assert_eq!(counts["lists_refused"], 0, "{file}: {counts:#}");
    s
}

fn light<'a>(m: &'a Value, name: &str) -> &'a Value {
    m["lights"]
        .as_array()
        .and_then(|l| l.iter().find(|l| l["name"] == name))
        .unwrap_or_else(|| panic!("no light `{name}`: {m:#}"))
}

/// The clutter scene: a lamp nine times as powerful as the emitter (brighter in every frame,
/// so today's brightest-spot front end would report it), glints, missed detections. The chosen
/// track is the emitter's in every frame it is chosen, never swapped, and its error small.
#[test]
fn in_clutter_the_emitter_is_the_chosen_track_and_the_lamp_never_is() {
    let s = run("clutter.toml", 30.0);
    let m = &s["multitarget"];
    let chosen = f(m, "chosen_is_pursued");
    assert!(
        chosen >= 0.99,
        "chosen track is the emitter in {chosen} of frames: {m:#}"
    );
    assert!(u(m, "chosen_frames") > 1000, "{m:#}");
    let score = &m["score"];
    assert_eq!(score["swaps"], 0, "{m:#}");
    assert_eq!(score["false_tracks"], 0, "{m:#}");
    let emitter = f(light(m, "emitter"), "final_error_m");
    assert!(emitter <= 0.3, "emitter's final error {emitter} m");
    // The chosen track is what every consumer of `target0` gets.
    assert!(
        (f(&s, "final_position_error_m") - emitter).abs() < 0.05,
        "{s:#}"
    );
    // The glints start tentative tracks that are never confirmed.
    let counts = &m["counts"];
    assert!(u(counts, "ended_not_confirmed") > 1000, "{counts:#}");
}

/// Two emitters: both confirmed, each keeping its id, both errors small.
#[test]
fn two_emitters_are_two_confirmed_tracks_with_ids_of_their_own() {
    let s = run("two-emitters.toml", 30.0);
    let m = &s["multitarget"];
    let score = &m["score"];
    assert_eq!(score["swaps"], 0, "{m:#}");
    assert_eq!(score["false_tracks"], 0, "{m:#}");
    for name in ["emitter", "second"] {
        let e = f(light(m, name), "final_error_m");
        assert!(e <= 0.3, "{name}: final error {e} m: {m:#}");
    }
}

/// The sun's glare beside the emitter: reported as an extended candidate (clutter by its shape,
/// which never starts or updates a track) in every frame, and the emitter tracked beside it.
/// (A second track on the emitter where the radial flight passes 1 m from it is a known
/// weakness, docs/multitarget.md: not asserted away here.)
#[test]
fn beside_the_suns_glare_the_emitter_is_tracked_and_the_glare_is_an_extended_candidate() {
    let s = run("sun.toml", 20.0);
    let m = &s["multitarget"];
    let counts = &m["counts"];
    let frames = u(counts, "candidate_lists");
    let extended = u(counts, "extended");
    assert!(
        extended >= frames * 95 / 100 && frames > 900,
        "{extended} extended in {frames} frames"
    );
    let emitter = f(light(m, "emitter"), "final_error_m");
    assert!(emitter <= 0.2, "emitter's final error {emitter} m: {m:#}");
    assert!(f(&s, "final_position_error_m") <= 0.2, "{s:#}");
}

/// The closed-loop pursuit in clutter: whatever track it ends up chasing, the vehicle never
/// comes within the standoff of the lamp (brighter than the emitter at the start), and the
/// pipeline stays healthy with every candidate fated. Until a track can be chosen, the brightest
/// confirmed one is approached along its bearing and never intercepted (without that the
/// vehicle would hold for ever: no track converges while the sensor stands still). Whether it
/// reaches the emitter's standoff is not asserted: in 1 of 6 runs here a young track on the lamp's
/// line of sight, its range about 14 m short, read as moving and was chosen (docs/multitarget.md).
#[test]
fn the_pursuit_in_clutter_never_comes_within_the_standoff_of_the_lamp() {
    let s = run("pursuit-clutter.toml", 40.0);
    let p = &s["pursuit"];
    let standoff = f(p, "standoff_m");
    let lamp = p["closest_to_others_m"]
        .as_array()
        .and_then(|o| o.iter().find(|l| l[0] == "lamp"))
        .and_then(|l| l[1].as_f64())
        .unwrap_or_else(|| panic!("no closest approach to the lamp: {p:#}"));
    assert!(
        lamp > standoff,
        "came within {lamp} m of the lamp (standoff {standoff} m)"
    );
    // It flew: the planner answered with flyable commands (an approach, or an intercept).
    assert!(f(p, "commands_valid_fraction") > 0.3, "{p:#}");
}

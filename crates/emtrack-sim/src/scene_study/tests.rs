//! The scene study's claims at a small size (20 runs a scene, seed 7; `emtrack sim --scenario
//! … --runs 100` prints the full figures, docs/multitarget.md has them).

use super::*;

fn report(name: &str) -> SceneStudyReport {
    let scene = SceneConfig::named(name).expect("a built-in scene");
    study(&SceneStudyConfig::new(scene, 20, 7), &|| {}).expect("runs")
}

#[test]
fn in_clutter_the_chosen_track_is_the_emitter_and_the_brightest_spot_is_not() {
    let r = report("clutter");
    let all = &r.all_candidates;
    assert!(all.chosen_is_pursued.expect("pursued") >= 0.99, "{all:?}");
    assert!(all.false_tracks_per_run <= 0.1, "{all:?}");
    assert_eq!(all.runs_never_chosen, 0);
    assert!(all.final_error_m.expect("chosen") < 0.2, "{all:?}");
    // Today's front end follows the lamp (brighter) or a glint, nearly never the emitter.
    let brightest = &r.brightest;
    assert!(
        brightest.pursued_held.expect("pursued") < 0.05,
        "{brightest:?}"
    );
    assert!(
        all.gospa_mean < 0.5 * brightest.gospa_mean,
        "{all:?} {brightest:?}"
    );
    // Every candidate was counted once, in the tracker that did the work.
    let c = &r.counters;
    assert_eq!(c.candidates, c.fated());
    assert_eq!(c.frames, 20 * r.frames_per_run as u64);
    assert_eq!(
        c.tracks_confirmed, 40,
        "the emitter and the lamp, once a run: {c:?}"
    );
}

#[test]
fn crossing_emitters_keep_their_tracks() {
    let r = report("crossing");
    let all = &r.all_candidates;
    assert_eq!(all.runs_all_tracked, 1.0, "{all:?}");
    assert!(all.runs_without_swap >= 0.95, "{all:?}");
    assert!(all.breaks_per_run <= 0.1, "{all:?}");
    assert!(all.chosen_is_pursued.is_none(), "no light is pursued");
}

#[test]
fn the_sun_is_an_extended_candidate_and_never_a_track() {
    let r = report("sun");
    let all = &r.all_candidates;
    assert!(all.chosen_is_pursued.expect("pursued") >= 0.99, "{all:?}");
    assert!(all.false_tracks_per_run <= 0.1, "{all:?}");
    assert_eq!(
        r.counters.extended,
        20 * r.frames_per_run as u64,
        "the glare, every frame"
    );
    // The brightest spot is the glare in every frame: today's front end never sees the emitter.
    assert_eq!(r.brightest.pursued_held, Some(0.0));
    assert_eq!(r.brightest.time_to_track_s, vec![None]);
}

#[test]
fn one_clean_light_is_tracked_as_the_single_target_tracker_does() {
    let r = report("clean");
    let (all, one) = (&r.all_candidates, &r.brightest);
    let (a, b) = (
        all.final_error_m.expect("chosen"),
        one.final_error_m.expect("tracked"),
    );
    assert!(a < 0.1 && a < 1.2 * b, "final error {a} against {b}");
    assert!(all.gospa_mean < 1.3 * one.gospa_mean, "{all:?} {one:?}");
    assert_eq!(all.false_tracks_per_run, 0.0);
}

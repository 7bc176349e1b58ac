use super::*;
use crate::filter::POW;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const FRAME_NS: u64 = 20_000_000;
const EMITTER: Vec3 = Vec3::new(0.0, 10.0, 0.0);

/// Sensor of the paper's radial scenario (±2 m/s² along the line of sight).
fn radial_sensor(t: f64) -> Vec3 {
    let tau = t.rem_euclid(8.0);
    let y = if tau < 4.0 {
        5.0 + 4.0 * tau - tau * tau
    } else {
        let u = tau - 4.0;
        5.0 - 4.0 * u + u * u
    };
    Vec3::new(0.0, y, 0.0)
}

fn detection(k: u64, rng: &mut ChaCha8Rng) -> Observation {
    let t = k as f64 * 0.02;
    let sensor = radial_sensor(t);
    let d = EMITTER - sensor;
    let noise = Vec3::from_fn(|_, _| StandardNormal.sample(rng)) * 0.01;
    let mu: f64 = StandardNormal.sample(rng);
    let s = 1.0 / d.norm() + 0.01 * mu;
    Observation::Detected(Measurement {
        stamp_ns: k * FRAME_NS,
        sensor_position: sensor,
        bearing: (d.normalize() + noise).normalize(),
        strength: Some(s * s),
        sqrt_strength_sigma: None,
    })
}

fn missed(k: u64) -> Observation {
    Observation::Missed {
        stamp_ns: k * FRAME_NS,
        sensor_position: radial_sensor(k as f64 * 0.02),
    }
}

fn tracker(filter: FilterKind) -> Tracker {
    Tracker::new(TrackerConfig {
        filter,
        init: InitConfig {
            prior: crate::filter::RangePrior::Range {
                mean_m: 7.0,
                sigma_m: 3.0,
            },
            velocity_sigma: 0.3,
        },
        ..TrackerConfig::default()
    })
    .expect("valid config")
}

#[test]
fn a_track_starts_converges_and_sees_range_in_radial_motion() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut t = tracker(FilterKind::DEFAULT);
    let first = t.process(&missed(0)).expect("valid");
    assert_eq!(first.status, TrackStatus::Lost);
    assert!(first.state.is_none());
    let out = t.process(&detection(1, &mut rng)).expect("valid");
    assert!(out.initialized);
    assert_eq!(out.status, TrackStatus::Initializing);
    let mut last = out;
    let mut tracking_at = None;
    for k in 2..=500 {
        last = t.process(&detection(k, &mut rng)).expect("valid");
        if tracking_at.is_none() && last.status == TrackStatus::Tracking {
            tracking_at = Some(k);
        }
    }
    let x = last.state.expect("a track");
    let err = (x.fixed_rows::<3>(0) - EMITTER).norm();
    assert!(err < 0.1, "error {err} m after 10 s");
    assert!((x[POW] - 1.0).abs() < 0.05, "c = {}", x[POW]);
    assert_eq!(last.status, TrackStatus::Tracking);
    assert!(
        tracking_at.is_some_and(|k| k < 250),
        "tracking from frame {tracking_at:?}"
    );
    assert!(last.observable, "observability {}", last.observability);
    let c = t.counters();
    assert_eq!(c.frames, 501);
    assert_eq!(c.initializations, 1);
    assert_eq!(c.full_updates + c.bearing_only_updates + c.gated, 499);
    assert!(c.gated < 5, "{c:?}");
}

#[test]
fn bearing_only_cannot_see_range_in_radial_motion() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut t = tracker(FilterKind::BearingOnly);
    let mut last = None;
    for k in 1..=300 {
        last = Some(t.process(&detection(k, &mut rng)).expect("valid"));
    }
    let last = last.expect("ran");
    assert!(!last.observable, "observability {}", last.observability);
    assert!(last.observability < NOT_OBSERVABLE_BELOW);
}

#[test]
fn missed_frames_coast_then_lose_the_track_then_it_restarts() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut t = tracker(FilterKind::DEFAULT);
    for k in 1..=100 {
        t.process(&detection(k, &mut rng)).expect("valid");
    }
    let coast = t.process(&missed(101)).expect("valid");
    assert_eq!(coast.status, TrackStatus::Coasting);
    assert!(coast.state.is_some());
    // 1 s without a fused measurement (the default max_coast) and the track is lost...
    let mut status = coast.status;
    let mut k = 101;
    while status == TrackStatus::Coasting {
        k += 1;
        status = t.process(&missed(k)).expect("valid").status;
    }
    assert_eq!(status, TrackStatus::Lost);
    assert_eq!(k, 100 + 51, "lost after 50 frames = 1 s, at frame {k}");
    // ...stays without a track while nothing is seen...
    let idle = t.process(&missed(k + 1)).expect("valid");
    assert!(idle.state.is_none());
    // ...and restarts on the next detection.
    let again = t.process(&detection(k + 2, &mut rng)).expect("valid");
    assert!(again.initialized);
    let c = t.counters();
    assert_eq!((c.initializations, c.losses), (2, 1));
    assert_eq!(c.missed, 52);
}

#[test]
fn invalid_observations_are_counted_and_change_nothing() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let mut t = tracker(FilterKind::DEFAULT);
    // A twin fed the same valid frames and none of the invalid ones.
    let mut twin = tracker(FilterKind::DEFAULT);
    for k in 1..=50 {
        let obs = detection(k, &mut rng);
        t.process(&obs).expect("valid");
        twin.process(&obs).expect("valid");
    }
    let Observation::Detected(good) = detection(51, &mut rng) else {
        unreachable!()
    };
    let before = t.belief();
    assert!(before.is_some());
    let bad = [
        Observation::Detected(Measurement {
            bearing: Vec3::new(f64::NAN, 0.0, 1.0),
            ..good
        }),
        Observation::Detected(Measurement {
            bearing: Vec3::new(0.0, 0.0, 3.0),
            ..good
        }),
        Observation::Detected(Measurement {
            stamp_ns: 10 * FRAME_NS,
            ..good
        }),
        Observation::Missed {
            stamp_ns: good.stamp_ns,
            sensor_position: Vec3::new(f64::NAN, 0.0, 0.0),
        },
    ];
    for obs in &bad {
        assert!(t.process(obs).is_err(), "{obs:?} accepted");
    }
    assert_eq!(t.counters().invalid, 4);
    assert_eq!(t.counters().frames, 54);
    assert_eq!(t.belief(), before, "a refused observation moved the belief");
    // The track carries on with the good frame exactly as the twin's does: nothing of the
    // refused observations (stamp, observability window, lifecycle) was kept.
    let out = t.process(&Observation::Detected(good)).expect("valid");
    assert_eq!(
        out,
        twin.process(&Observation::Detected(good)).expect("valid")
    );
    assert_ne!(out.status, TrackStatus::Lost);
    let out = t
        .process(&Observation::Detected(Measurement {
            stamp_ns: good.stamp_ns + FRAME_NS,
            strength: Some(0.0),
            ..good
        }))
        .expect("valid");
    assert_eq!(out.update.map(|u| u.kind), Some(UpdateKind::BearingOnly));
    assert_eq!(t.counters().strength_rejected, 1);
}

#[test]
fn reset_drops_the_track() {
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let mut t = tracker(FilterKind::DEFAULT);
    t.process(&detection(1, &mut rng)).expect("valid");
    t.reset();
    assert!(t.process(&missed(2)).expect("valid").state.is_none());
    assert_eq!(t.counters().losses, 1);
}

#[test]
fn bad_configs_are_refused() {
    for config in [
        TrackerConfig {
            gate_probability: Some(1.5),
            ..TrackerConfig::default()
        },
        TrackerConfig {
            converged_sigma_ratio: 0.0,
            ..TrackerConfig::default()
        },
        TrackerConfig {
            noise: crate::filter::NoiseModel {
                sqrt_strength_sigma: f64::NAN,
                ..crate::filter::NoiseModel::paper()
            },
            ..TrackerConfig::default()
        },
    ] {
        assert!(Tracker::new(config).is_err(), "{config:?}");
    }
}

/// The reason `ekf` is the default: started the way a drone starts a track, from one frame and a
/// range guess (7 ± 3 m; the truth is 5 m), in the radial scenario. Over 40 seeded runs of 10 s
/// the EKF (and the bias-compensated PLKF) converge every time; the iterated EKF's MAP iterate
/// is pulled toward the sensor and gets lost about half the time; the plain pseudo-linear
/// filters, the paper's included, diverge every time because their bias grows with `P`.
#[test]
fn single_frame_initialization_converges_with_the_default_and_not_with_the_pseudo_linear_filters() {
    let converged = |kind: FilterKind| {
        (0..40u64)
            .filter(|seed| {
                let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
                let mut t = tracker(kind);
                let mut last = None;
                for k in 1..=500 {
                    last = t.process(&detection(k, &mut rng)).ok();
                }
                let x = last.and_then(|o| o.state).expect("a track");
                (x.fixed_rows::<3>(0) - EMITTER).norm() < 0.1 && t.counters().initializations == 1
            })
            .count()
    };
    assert_eq!(converged(FilterKind::DEFAULT), 40);
    assert_eq!(converged(FilterKind::BcPlkf), 40);
    let iekf = converged(FilterKind::Iekf);
    assert!((10..35).contains(&iekf), "iekf converged {iekf}/40");
    assert_eq!(converged(FilterKind::Plkf), 0);
    assert_eq!(converged(FilterKind::Paper), 0);
}

#[test]
fn a_gate_that_keeps_refusing_valid_strengths_restarts_the_track() {
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let mut t = tracker(FilterKind::DEFAULT);
    for k in 1..=150 {
        t.process(&detection(k, &mut rng)).expect("valid");
    }
    assert_eq!(t.counters().strength_lockouts, 0);
    // The emitter suddenly looks 9× brighter (a different power than the track believes): every
    // strength is refused, the track restarts after `strength_lockout_frames` of them.
    let mut restarted_at = None;
    for k in 151..=200 {
        let Observation::Detected(mut m) = detection(k, &mut rng) else {
            unreachable!()
        };
        m.strength = m.strength.map(|s| 9.0 * s);
        let out = t.process(&Observation::Detected(m)).expect("valid");
        if out.initialized && restarted_at.is_none() {
            restarted_at = Some(k);
        }
    }
    assert_eq!(restarted_at, Some(160), "after 10 refused strengths");
    assert!(t.counters().strength_lockouts >= 1);
    assert_eq!(
        t.counters().initializations,
        1 + t.counters().strength_lockouts
    );
}

//! The fuzz targets and what they share: a small camera, a coherent measurement stream to
//! corrupt, and the invariants every published message must hold.

mod camera_info;
mod command;
mod config;
mod decoders;
mod detector;
mod fusion;
mod multitarget;
#[cfg(test)]
mod regressions;

use emtrack_core::camera::CameraModel;
use emtrack_msgs::{
    Estimate, Measurement, SensorPose, TrackerCommand, VERSION, estimate_flags as ef,
    measurement_flags as mf, track_status,
};
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;

use crate::Target;

/// Every target.
pub fn all() -> Vec<Target> {
    vec![
        Target {
            name: "camera-info",
            what: "ROS camera_info YAML parser and the camera model it builds",
            run: camera_info::run,
        },
        Target {
            name: "config",
            what: "TOML service configurations and what each service builds from them",
            run: config::run,
        },
        Target {
            name: "remote-command",
            what: "remote command decoder (JSON over Zenoh) applied to a live track",
            run: command::run,
        },
        Target {
            name: "remote-decoders",
            what: "bincode and JSON decoders of remote estimates, statuses, health and poses",
            run: decoders::run,
        },
        Target {
            name: "fusion",
            what: "estimator entry points (pose, measurement, command, coast) for every filter",
            run: fusion::run,
        },
        Target {
            name: "detector",
            what: "detector on random frames, headers and detector settings",
            run: detector::run,
        },
        Target {
            name: "multitarget",
            what: "multi-target tracker and selector on a corrupted clutter scene",
            run: multitarget::run,
        },
    ]
}

/// A 64×48 pinhole camera: small enough that a random frame costs microseconds.
pub(crate) fn camera_model() -> CameraModel {
    CameraModel::pinhole_from_fov("fuzz", 64, 48, std::f64::consts::FRAC_PI_2).expect("camera")
}

/// What the estimator receives, in order.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Event {
    /// A sensor pose.
    Pose(SensorPose),
    /// A measurement.
    Measurement(Measurement),
    /// A coasting tick at this time.
    Coast(u64),
    /// A command.
    Command(TrackerCommand),
}

/// Feeds `event` to `fusion` as the estimator's loop does; returns the estimate it publishes,
/// if any (measurements always publish one, coasting ticks sometimes, poses and commands never).
pub(crate) fn feed(fusion: &mut emtrack_fusion::Fusion, event: &Event) -> Option<Estimate> {
    match event {
        Event::Pose(p) => {
            fusion.pose(p);
            None
        }
        Event::Measurement(m) => Some(fusion.measurement(m, m.stamp_ns)),
        Event::Coast(t) => fusion.coast(*t),
        Event::Command(c) => {
            fusion.command(c);
            None
        }
    }
}

/// Frame period of [`scenario_events`], ns.
const PERIOD_NS: u64 = 20_000_000;

/// `frames` frames of a sensor closing on a static emitter along the line of sight (the
/// paper's hard case), as the estimator receives them: a pose, then the frame's measurement.
pub(crate) fn scenario_events(frames: u64) -> Vec<Event> {
    let emitter = [0.3, -0.2, 8.0];
    let mut events = Vec::with_capacity(2 * frames as usize + 1);
    for k in 0..frames {
        let t = 1_000_000_000 + k * PERIOD_NS;
        let s = k as f64 * 0.02;
        let sensor = [0.02 * s, 0.0, 1.5 * s];
        events.push(Event::Pose(SensorPose {
            version: VERSION,
            reserved: 0,
            seq: k,
            stamp_ns: t,
            position: sensor,
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        }));
        let d = [
            emitter[0] - sensor[0],
            emitter[1] - sensor[1],
            emitter[2] - sensor[2],
        ];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let r = r2.sqrt();
        let strength = 18_000.0 / r2;
        events.push(Event::Measurement(Measurement {
            flags: mf::DETECTED | mf::STRENGTH_VALID,
            bearing: [d[0] / r, d[1] / r, d[2] / r],
            pixel: [32.0, 24.0],
            strength,
            strength_sigma: 0.02 * strength + 1.0,
            peak: 200.0,
            flux: strength,
            background: 10.0,
            ..Measurement::undetected(k, t)
        }));
        if k % 5 == 4 {
            events.push(Event::Coast(t + PERIOD_NS / 2));
        }
    }
    events
}

/// An estimate a planner acts on: tracking, observable, 5 m away.
pub(crate) fn tracking_estimate() -> Estimate {
    let mut covariance = [0.0; 49];
    for i in 0..7 {
        covariance[i * 8] = 0.01;
    }
    Estimate {
        version: VERSION,
        status: track_status::TRACKING,
        seq: 1,
        stamp_ns: 1_000_000_000,
        measurement_seq: 1,
        position: [5.0, 1.0, 0.0],
        velocity: [0.1, 0.0, 0.0],
        sqrt_power: 100.0,
        covariance,
        nis: 1.0,
        observability: 1.0,
        nis_dof: 3,
        update: emtrack_msgs::update_kind::FULL,
        flags: ef::HAS_STATE | ef::OBSERVABLE,
        filter: 4,
        publish_ns: 1_000_000_000,
        frame_publish_ns: 0,
    }
}

/// A published estimate holding a state holds a finite one with a non-negative covariance
/// diagonal: a filter never publishes corruption.
pub(crate) fn check_estimate(e: &Estimate) -> Result<(), TestCaseError> {
    if e.flags & ef::HAS_STATE == 0 {
        return Ok(());
    }
    prop_assert!(
        e.position.iter().chain(&e.velocity).all(|v| v.is_finite()) && e.sqrt_power.is_finite(),
        "estimate state not finite: {:?} {:?} {}",
        e.position,
        e.velocity,
        e.sqrt_power
    );
    prop_assert!(
        e.covariance.iter().all(|v| v.is_finite()),
        "covariance not finite"
    );
    for i in 0..7 {
        prop_assert!(
            e.covariance[i * 8] >= 0.0,
            "covariance diagonal {i} = {}",
            e.covariance[i * 8]
        );
    }
    Ok(())
}

/// A measurement says what it is: a detection has a finite unit bearing and pixel, a valid
/// strength is finite and positive, a refused frame names its reason.
pub(crate) fn check_measurement(m: &Measurement) -> Result<(), TestCaseError> {
    if m.flags & mf::FRAME_REJECTED != 0 {
        prop_assert!(m.reject_reason != 0, "refused frame without a reason");
        prop_assert!(
            m.flags & mf::DETECTED == 0,
            "refused frame flagged detected"
        );
        return Ok(());
    }
    if m.flags & mf::DETECTED != 0 {
        let b = m.bearing;
        prop_assert!(
            b.iter().chain(&m.pixel).all(|v| v.is_finite()),
            "detection {m:?}"
        );
        let n = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
        prop_assert!((n - 1.0).abs() < 1e-9, "bearing norm {n}");
    }
    if m.flags & mf::STRENGTH_VALID != 0 {
        prop_assert!(
            m.flags & mf::DETECTED != 0,
            "strength valid without a detection"
        );
        prop_assert!(
            m.strength.is_finite() && m.strength > 0.0,
            "strength {}",
            m.strength
        );
        prop_assert!(
            m.strength_sigma.is_finite() && m.strength_sigma >= 0.0,
            "σ {}",
            m.strength_sigma
        );
    }
    Ok(())
}

/// A valid velocity command is finite and no faster than `speed`.
pub(crate) fn check_velocity(
    cmd: &emtrack_msgs::VelocityCommand,
    speed: f64,
) -> Result<(), TestCaseError> {
    if cmd.valid != 0 {
        let v = cmd.velocity;
        prop_assert!(
            v.iter().all(|c| c.is_finite()),
            "valid command with velocity {v:?}"
        );
        let norm = v[0].hypot(v[1]).hypot(v[2]);
        prop_assert!(norm <= speed * (1.0 + 1e-9), "speed {norm} above {speed}");
        prop_assert!(!cmd.time_to_go_s.is_nan(), "time to go NaN");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_fusion::{Fusion, FusionConfig};

    /// The uncorrupted scenario is tracked: the targets corrupt a stream that reaches the filter.
    #[test]
    fn the_clean_scenario_is_tracked() {
        let config: FusionConfig = toml::from_str("").unwrap();
        let mut fusion = Fusion::new(&config).unwrap();
        let (mut first, mut last) = (None, None);
        for event in scenario_events(100) {
            match event {
                Event::Pose(p) => fusion.pose(&p),
                Event::Measurement(m) => {
                    let e = fusion.measurement(&m, m.stamp_ns);
                    if first.is_none() && e.flags & ef::HAS_STATE != 0 {
                        first = Some(e);
                    }
                    last = Some(e);
                }
                _ => {}
            }
        }
        let (first, e) = (first.unwrap(), last.unwrap());
        assert!(e.flags & ef::HAS_STATE != 0);
        check_estimate(&e).unwrap();
        let full = fusion.counters().full_updates;
        assert!(full >= 90, "{full} full updates");
        let truth = [0.3, -0.2, 8.0];
        let offset = |e: &Estimate| [0, 1, 2].map(|i| e.position[i] - truth[i]);
        let norm = |d: [f64; 3]| d.iter().map(|x| x * x).sum::<f64>().sqrt();
        let (error, prior) = (norm(offset(&e)), norm(offset(&first)));
        // Its own uncertainty covers the error (the position block of the 7×7 covariance).
        let p = nalgebra::Matrix3::from_fn(|r, c| e.covariance[r * 7 + c]);
        let d = nalgebra::Vector3::from(offset(&e));
        let nees = d.dot(&(p.try_inverse().expect("a positive covariance") * d));
        // Noise-free measurements over 2 s of flight toward the emitter: the estimate has left
        // its prior (1.99 m off, where a filter that never moved stays) for half the error or
        // less (1.03 m, as the default noise settings weigh them), and its own covariance
        // covers where it is (NEES within the 99 % bound of 3 degrees of freedom).
        assert!(
            error <= 0.6 * prior,
            "error {error} m against {prior} m for the first estimate: {:?}",
            e.position
        );
        assert!(nees <= 11.34, "NEES {nees} with error {error} m");
    }
}

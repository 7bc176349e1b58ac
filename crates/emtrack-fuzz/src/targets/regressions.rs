//! The minimal inputs of every failure the fuzz targets found, replayed on each `cargo test`.

use emtrack_detect::{DetectorConfig, Frame, detect};
use emtrack_fusion::{Fusion, FusionConfig};
use emtrack_msgs::remote::{RemotePose, RemoteStatus, from_bincode};
use emtrack_pursuit::Guidance;

use super::{Event, check_estimate, check_velocity, scenario_events, tracking_estimate};

#[test]
fn a_status_claiming_a_huge_string_is_refused_not_allocated() {
    // Found by remote-decoders: the length prefix asked for 7e18 bytes and the process aborted.
    let mut bytes = vec![1, 0, 0, 0];
    bytes.extend_from_slice(&7_063_159_010_572_252_642u64.to_le_bytes());
    bytes.extend_from_slice(&[0; 64]);
    assert!(from_bincode::<RemoteStatus>(&bytes).is_err());
}

#[test]
fn a_json_float_survives_a_round_trip() {
    // Found by remote-decoders: without serde_json's float_roundtrip the value changed.
    let text = br#"{"stamp_ns":5,"position":[1.0,2.0,3.0],"orientation_wxyz":[118446744073709551616.0,0.0,0.0,0.0]}"#;
    let pose: RemotePose = serde_json::from_slice(text).unwrap();
    let again: RemotePose = serde_json::from_slice(&serde_json::to_vec(&pose).unwrap()).unwrap();
    assert_eq!(again, pose);
}

#[test]
fn an_absurd_initial_velocity_sigma_drops_the_track_instead_of_publishing_it() {
    // Found by config: velocity_sigma = 9.2e18 gave a negative covariance diagonal.
    let mut config: FusionConfig = toml::from_str("").unwrap();
    config.tracker.init.velocity_sigma = 9_223_372_036_854_775_807.0;
    let mut fusion = Fusion::new(&config).unwrap();
    for event in scenario_events(20) {
        match event {
            Event::Pose(p) => fusion.pose(&p),
            Event::Measurement(m) => check_estimate(&fusion.measurement(&m, m.stamp_ns)).unwrap(),
            _ => {}
        }
    }
    let failures = fusion.counters().numerical_failures;
    assert!(failures > 0, "{failures} numerical failures");
}

#[test]
fn a_sequence_at_u64_max_is_counted_not_overflowed() {
    // Found by fusion: `seq + 1` overflowed when a measurement carried frame_seq = u64::MAX (the
    // gap counting now runs on the measurement's own `seq`, and must saturate the same way).
    let config: FusionConfig = toml::from_str("").unwrap();
    let mut fusion = Fusion::new(&config).unwrap();
    let measurements: Vec<_> = scenario_events(4)
        .into_iter()
        .filter_map(|e| match e {
            Event::Measurement(m) => Some(m),
            _ => None,
        })
        .collect();
    let mut m = measurements[0];
    m.seq = 0;
    check_estimate(&fusion.measurement(&m, m.stamp_ns)).unwrap();
    m.seq = u64::MAX;
    m.frame_seq = u64::MAX;
    check_estimate(&fusion.measurement(&m, m.stamp_ns)).unwrap();
    // Every measurement between 0 and u64::MAX was lost, and the next expected one stays at the
    // top instead of wrapping to 0.
    assert_eq!(fusion.counters().measurements_missed, u64::MAX - 1);
    assert_eq!(fusion.counters().next_measurement_seq, u64::MAX);
    // Again at u64::MAX: no gap (not after the last), and the counts saturate, not wrap.
    fusion.measurement(&m, m.stamp_ns);
    assert_eq!(fusion.counters().measurements_missed, u64::MAX - 1);
    assert_eq!(fusion.counters().measurements, 3);
}

#[test]
fn the_planner_never_commands_nan() {
    // Found by remote-decoders: a decoded estimate far away overflowed into a NaN velocity.
    let guidance = Guidance::default();
    let mut e = tracking_estimate();
    for position in [
        [1e308, -1e308, 1e308],
        [f64::NAN, 0.0, 0.0],
        [f64::INFINITY, 0.0, 0.0],
    ] {
        e.position = position;
        for sensor in [Some([0.0; 3]), Some([-1e308, 1e308, 0.0])] {
            check_velocity(&guidance.command(&e, sensor), guidance.speed_mps).unwrap();
        }
    }
    assert!(
        Guidance {
            speed_mps: f64::NAN,
            ..guidance
        }
        .validated()
        .is_err()
    );
    assert!(
        Guidance {
            slow_radius_m: 0.0,
            ..guidance
        }
        .validated()
        .is_err()
    );
}

#[test]
fn a_window_radius_of_usize_max_is_clipped_to_the_frame() {
    // Found by detector: `argmax + radius` overflowed.
    let data = [0u8; 4];
    let frame = Frame::new(&data, 1, 4, 1).unwrap();
    let config = DetectorConfig {
        window_radius: usize::MAX,
        ..DetectorConfig::default()
    };
    assert!(!detect(&frame, &config).detected);
}

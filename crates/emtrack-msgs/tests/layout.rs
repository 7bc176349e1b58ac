//! Pins the wire layout that `docs/messages.md` documents: sizes, alignments and every field's
//! offset. A change here is a protocol change: bump `VERSION` and the document with it.

use std::mem::{align_of, offset_of, size_of};

use emtrack_msgs::*;
use iceoryx2::prelude::ZeroCopySend;

macro_rules! assert_layout {
    ($t:ty, size $size:expr, $($field:ident @ $off:expr),+ $(,)?) => {{
        assert_eq!(size_of::<$t>(), $size, "size of {}", stringify!($t));
        assert_eq!(align_of::<$t>(), 8, "alignment of {}", stringify!($t));
        $(assert_eq!(offset_of!($t, $field), $off, "{}::{}", stringify!($t), stringify!($field));)+
    }};
}

#[test]
fn frame_header() {
    assert_layout!(FrameHeader, size 48,
        version @ 0, pixel_format @ 4, seq @ 8, stamp_ns @ 16,
        width @ 24, height @ 28, stride @ 32, exposure_us @ 36, publish_ns @ 40);
}

#[test]
fn sensor_pose() {
    assert_layout!(SensorPose, size 80,
        version @ 0, reserved @ 4, seq @ 8, stamp_ns @ 16, position @ 24, orientation_wxyz @ 48);
}

#[test]
fn measurement() {
    assert_layout!(Measurement, size 136,
        version @ 0, flags @ 4, seq @ 8, frame_seq @ 16, stamp_ns @ 24, bearing @ 32, pixel @ 56,
        strength @ 72, strength_sigma @ 80, peak @ 88, flux @ 96, background @ 104,
        saturated_pixels @ 112, reject_reason @ 116, frames_missed_before @ 120, frame_publish_ns @ 128);
}

#[test]
fn candidate_list() {
    assert_layout!(emtrack_msgs::candidates::CandidateSpot, size 120,
        bearing @ 0, pixel @ 24, strength @ 40, strength_sigma @ 48, peak @ 56, flux @ 64,
        background @ 72, moments @ 80, area @ 104, saturated_pixels @ 108, flags @ 112, reserved @ 116);
    assert_layout!(emtrack_msgs::candidates::CandidateList, size 7752,
        version @ 0, flags @ 4, seq @ 8, frame_seq @ 16, stamp_ns @ 24, frame_publish_ns @ 32,
        reject_reason @ 40, count @ 44, beyond_capacity @ 48, masked_pixels @ 52, background @ 56,
        background_sigma @ 64, spots @ 72);
}

#[test]
fn track_list_and_scene_truth() {
    use emtrack_msgs::tracks::*;
    assert_layout!(TrackEntry, size 504,
        id @ 0, stage @ 4, motion @ 8, status @ 12, flags @ 16, candidate @ 20, started_ns @ 24,
        confirmed_ns @ 32, last_hit_ns @ 40, hits @ 48, position @ 56, velocity @ 80,
        sqrt_power @ 104, covariance @ 112);
    assert_layout!(TrackList, size 32368,
        version @ 0, count @ 4, seq @ 8, frame_seq @ 16, stamp_ns @ 24, frame_publish_ns @ 32,
        publish_ns @ 40, tracker_epoch_ns @ 48, chosen @ 56, ended @ 60, source @ 64, tracks @ 112);
    assert_layout!(LightTruth, size 88,
        position @ 0, velocity @ 24, sqrt_power @ 48, in_view @ 56, drawn @ 60, pursued @ 64,
        reserved @ 68, name @ 72);
    assert_layout!(SceneTruth, size 1464,
        version @ 0, count @ 4, frame_seq @ 8, stamp_ns @ 16, sensor_position @ 24,
        glints @ 48, sun @ 52, lights @ 56);
}

#[test]
fn estimate() {
    assert_layout!(Estimate, size 528,
        version @ 0, status @ 4, seq @ 8, stamp_ns @ 16, measurement_seq @ 24, position @ 32,
        velocity @ 56, sqrt_power @ 80, covariance @ 88, nis @ 480, observability @ 488,
        nis_dof @ 496, update @ 500, flags @ 504, filter @ 508, publish_ns @ 512, frame_publish_ns @ 520);
}

#[test]
fn estimator_input() {
    assert_layout!(EstimatorInput, size 64,
        version @ 0, kind @ 4, estimate_seq @ 8, measurement_seq @ 16, frame_seq @ 24,
        stamp_ns @ 32, pose_seq @ 40, pose_stamp_ns @ 48, poses_drained @ 56);
}

#[test]
fn image_patch() {
    assert_layout!(ImagePatch, size 8240,
        version @ 0, kind @ 4, frame_seq @ 8, stamp_ns @ 16, pixel_format @ 24, width @ 28,
        height @ 32, origin @ 36, scale @ 44, pixels @ 48);
}

#[test]
fn truth() {
    assert_layout!(Truth, size 104,
        version @ 0, reserved @ 4, frame_seq @ 8, stamp_ns @ 16, emitter_position @ 24,
        emitter_velocity @ 48, sqrt_power @ 72, sensor_position @ 80);
}

#[test]
fn velocity_command() {
    assert_layout!(VelocityCommand, size 56,
        version @ 0, valid @ 4, stamp_ns @ 8, estimate_seq @ 16, velocity @ 24, time_to_go_s @ 48);
}

#[test]
fn commands() {
    assert_layout!(TrackerCommand, size 48, version @ 0, kind @ 4, id @ 8, values @ 16);
    assert_layout!(CommandAck, size 80, version @ 0, applied @ 4, id @ 8, message @ 16);
}

#[test]
fn status() {
    assert_layout!(Counter, size 32, name @ 0, value @ 24);
    assert_layout!(Status, size 824,
        version @ 0, state @ 4, stamp_ns @ 8, pid @ 16, counter_count @ 20, name @ 24,
        counters @ 56);
    assert_layout!(CounterBoardHeader, size 24,
        version @ 0, pid @ 4, counter_count @ 8, reserved @ 12, updated_ns @ 16);
}

#[test]
fn type_names_are_explicit_and_stable() {
    // SAFETY-free: `type_name` is an `unsafe fn` only because implementors must keep it unique.
    #[allow(unsafe_code)]
    let names = unsafe {
        [
            FrameHeader::type_name(),
            SensorPose::type_name(),
            Measurement::type_name(),
            Estimate::type_name(),
            EstimatorInput::type_name(),
            Truth::type_name(),
            ImagePatch::type_name(),
            VelocityCommand::type_name(),
            Status::type_name(),
            TrackerCommand::type_name(),
            CommandAck::type_name(),
            CounterBoardHeader::type_name(),
            emtrack_msgs::candidates::CandidateSpot::type_name(),
            emtrack_msgs::candidates::CandidateList::type_name(),
            emtrack_msgs::tracks::TrackEntry::type_name(),
            emtrack_msgs::tracks::TrackList::type_name(),
            emtrack_msgs::tracks::LightTruth::type_name(),
            emtrack_msgs::tracks::SceneTruth::type_name(),
        ]
    };
    assert_eq!(
        names,
        [
            "emtrack::FrameHeader",
            "emtrack::SensorPose",
            "emtrack::Measurement",
            "emtrack::Estimate",
            "emtrack::EstimatorInput",
            "emtrack::Truth",
            "emtrack::ImagePatch",
            "emtrack::VelocityCommand",
            "emtrack::Status",
            "emtrack::TrackerCommand",
            "emtrack::CommandAck",
            "emtrack::CounterBoardHeader",
            "emtrack::CandidateSpot",
            "emtrack::CandidateList",
            "emtrack::TrackEntry",
            "emtrack::TrackList",
            "emtrack::LightTruth",
            "emtrack::SceneTruth",
        ]
    );
}

#[test]
fn status_counters_round_trip() {
    let s = Status::new(
        "detector",
        process_state::READY,
        5,
        &[("frames", 3), ("dropped", 1)],
    );
    assert_eq!(s.name(), "detector");
    assert_eq!(s.counter("frames"), Some(3));
    assert_eq!(s.counter("dropped"), Some(1));
    assert_eq!(s.counter("nope"), None);
    assert_eq!(str_of(&fixed_str::<4>("toolong")), "tool");
}

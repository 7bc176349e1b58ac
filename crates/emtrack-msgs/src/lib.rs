//! emtrack's wire types: what the pipeline processes exchange over iceoryx2 shared memory.
//!
//! Every message is `#[repr(C)]` with fixed-size fields only, laid out without implicit padding,
//! and carries `version: u32` first, so a C, C++ or Python iceoryx2 client can publish or
//! subscribe without Rust; `docs/messages.md` gives every field's offset, unit and frame, and
//! `tests/layout.rs` pins them. Each type has an explicit iceoryx2 type name
//! (`emtrack::<Name>`): iceoryx2 matches services by that name, size and alignment.
//!
//! [`counters`] names what each process counts of its own work (the accounting's contract),
//! [`SequenceGaps`] counts what a consumer of a numbered stream missed, and [`Failures`] counts
//! a failure that can repeat at the data's rate every time and logs it once.
//!
//! [`remote`] holds what leaves the vehicle: the JSON and bincode encodings the gateway puts on
//! Zenoh, and the commands it accepts.
//!
//! Conventions: SI units; timestamps `u64` nanoseconds (CLOCK_MONOTONIC on a vehicle, the
//! simulation clock in sim); world frame ENU; camera optical frame x right, y down, z forward;
//! quaternions `[w, x, y, z]`, rotating sensor-frame vectors into the world frame; matrices
//! row-major.

#![forbid(unsafe_code)]

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

pub mod candidates;
pub mod counters;
mod failures;
pub mod remote;
mod sequence;
pub mod tracks;

pub use failures::{Failures, SharedFailures};
pub use sequence::SequenceGaps;

/// Version of every message layout in this crate; a reader refuses other versions.
pub const VERSION: u32 = 3;

/// Pixel formats of a frame payload.
pub mod pixel_format {
    /// 8-bit grayscale, one byte per pixel, rows `stride` bytes apart.
    pub const MONO8: u32 = 1;
    /// 16-bit grayscale, little-endian, full scale: a sensor of fewer bits (V4L2 `Y10`, `Y12`)
    /// is scaled to 0..=65535 by the camera, so 65535 is saturation whatever the sensor. Rows
    /// `stride` bytes apart (≥ 2 × width, even).
    pub const MONO16: u32 = 2;

    /// Bytes per pixel of `format`, `None` for a format this version does not define.
    pub fn bytes_per_pixel(format: u32) -> Option<usize> {
        match format {
            MONO8 => Some(1),
            MONO16 => Some(2),
            _ => None,
        }
    }
}

/// [`FrameHeader::exposure_us`] of a camera whose exposure is not fixed (automatic exposure or
/// gain left on, `allow_auto_exposure`): its gray values are not proportional to the received
/// power, so the detector flags every strength invalid and the estimator runs bearing-only.
pub const EXPOSURE_AUTO: u32 = u32::MAX;

/// User header of a frame on `<ns>/<sensor>/frame`; the payload is the raw `[u8]` image.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::FrameHeader")]
pub struct FrameHeader {
    /// [`VERSION`].
    pub version: u32,
    /// One of [`pixel_format`].
    pub pixel_format: u32,
    /// Frame counter of the camera, from 0, +1 per published frame.
    pub seq: u64,
    /// Mid-exposure time, ns.
    pub stamp_ns: u64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Bytes from one row to the next (≥ width × bytes per pixel).
    pub stride: u32,
    /// Exposure time, µs (fixed: the strength is only linear in power at fixed exposure);
    /// [`EXPOSURE_AUTO`] when the camera does not hold it fixed.
    pub exposure_us: u32,
    /// When the frame was sent (CLOCK_MONOTONIC), ns: stamped by the bus after the pixels
    /// are written, so latencies downstream start at the frame's publish, not its exposure.
    pub publish_ns: u64,
}

/// Pose of the sensor (camera optical frame) in the world, on `<ns>/<sensor>/pose`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::SensorPose")]
pub struct SensorPose {
    /// [`VERSION`].
    pub version: u32,
    /// Reserved, 0.
    pub reserved: u32,
    /// Pose counter.
    pub seq: u64,
    /// Time of the pose, ns.
    pub stamp_ns: u64,
    /// Optical centre in the world frame (ENU), m.
    pub position: [f64; 3],
    /// Rotation optical frame → world, `[w, x, y, z]`, unit norm.
    pub orientation_wxyz: [f64; 4],
}

impl SensorPose {
    /// A pose of this layout version, `seq` 0 (the publisher numbers it).
    pub fn new(stamp_ns: u64, position: [f64; 3], orientation_wxyz: [f64; 4]) -> Self {
        Self {
            version: VERSION,
            reserved: 0,
            seq: 0,
            stamp_ns,
            position,
            orientation_wxyz,
        }
    }
}

/// Bit flags of [`Measurement::flags`].
pub mod measurement_flags {
    /// A flare was found; `bearing` and `pixel` are meaningful.
    pub const DETECTED: u32 = 1 << 0;
    /// `strength` may be used (not saturated, above the noise floor).
    pub const STRENGTH_VALID: u32 = 1 << 1;
    /// At least one pixel of the spot reached the sensor's maximum.
    pub const SATURATED: u32 = 1 << 2;
    /// The frame itself was refused (see `reject_reason`); nothing else is meaningful.
    pub const FRAME_REJECTED: u32 = 1 << 3;
}

/// Why a detector refused a frame ([`Measurement::reject_reason`]).
pub mod reject_reason {
    /// Not refused.
    pub const NONE: u32 = 0;
    /// Width, height or stride disagree with the camera model or the payload length.
    pub const WRONG_SIZE: u32 = 1;
    /// A pixel format the detector does not read.
    pub const UNKNOWN_FORMAT: u32 = 2;
    /// A header of another layout version.
    pub const WRONG_VERSION: u32 = 3;
    /// The frame's stamp is not after the previous frame's.
    pub const STAMP_BACKWARDS: u32 = 4;
}

/// One detection result per frame, on `<ns>/<sensor>/measurement`. A radio or acoustic front
/// end publishes the same message: that is how a different detector is swapped in.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::Measurement")]
pub struct Measurement {
    /// [`VERSION`].
    pub version: u32,
    /// [`measurement_flags`].
    pub flags: u32,
    /// Measurement counter of the front end, from 0 when it starts, +1 per published
    /// measurement. Consumers count its gaps as measurements lost in the stream; a 0 after a
    /// higher value is a restarted front end (no gap information across it).
    pub seq: u64,
    /// `seq` of the frame this measures.
    pub frame_seq: u64,
    /// Stamp of that frame, ns.
    pub stamp_ns: u64,
    /// Unit bearing to the flare in the sensor (optical) frame.
    pub bearing: [f64; 3],
    /// Flare centroid `[u, v]`, pixels (integer = pixel centre, (0, 0) top left).
    pub pixel: [f64; 2],
    /// The strength the estimator should use (flux or peak, per the detector's config),
    /// background subtracted, in gray levels.
    pub strength: f64,
    /// 1σ of `strength`, gray levels (read + shot noise).
    pub strength_sigma: f64,
    /// Brightest pixel value.
    pub peak: f64,
    /// Background-subtracted sum over the spot window, gray levels.
    pub flux: f64,
    /// Background level (median of the window's border), gray levels.
    pub background: f64,
    /// Pixels of the window at the sensor's maximum value.
    pub saturated_pixels: u32,
    /// [`reject_reason`].
    pub reject_reason: u32,
    /// Frames the detector knows it missed just before this one (camera seq gap).
    pub frames_missed_before: u64,
    /// `publish_ns` of the frame (CLOCK_MONOTONIC, ns; 0 if the front end has no frames):
    /// carried through so the frame-to-estimate latency can be measured downstream.
    pub frame_publish_ns: u64,
}

/// Track status codes of [`Estimate::status`].
pub mod track_status {
    /// No track.
    pub const LOST: u32 = 0;
    /// Started from one frame, range not yet resolved.
    pub const INITIALIZING: u32 = 1;
    /// Converged and fusing.
    pub const TRACKING: u32 = 2;
    /// Predicting through frames without a fused measurement.
    pub const COASTING: u32 = 3;
}

/// What the update did ([`Estimate::update`]).
pub mod update_kind {
    /// No update ran (no detection, track just started, or the frame was refused).
    pub const NONE: u32 = 0;
    /// Bearing and strength fused.
    pub const FULL: u32 = 1;
    /// Bearing only (strength unusable or gated).
    pub const BEARING_ONLY: u32 = 2;
    /// Measurement gated out.
    pub const REJECTED: u32 = 3;
}

/// Bit flags of [`Estimate::flags`].
pub mod estimate_flags {
    /// `position`, `velocity`, `sqrt_power`, `covariance` hold a state (a track exists).
    pub const HAS_STATE: u32 = 1 << 0;
    /// The live observability figure is at or above its threshold.
    pub const OBSERVABLE: u32 = 1 << 1;
    /// This estimate started a new track.
    pub const INITIALIZED: u32 = 1 << 2;
    /// The measurement was refused before the filter (no pose, bad input); see the status.
    pub const MEASUREMENT_REFUSED: u32 = 1 << 3;
}

/// The emitter estimate, one per measurement, on `<ns>/<target>/estimate`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::Estimate")]
pub struct Estimate {
    /// [`VERSION`].
    pub version: u32,
    /// [`track_status`].
    pub status: u32,
    /// Estimate counter.
    pub seq: u64,
    /// Stamp of the estimate (= the measurement's), ns.
    pub stamp_ns: u64,
    /// `frame_seq` of the measurement it answers.
    pub measurement_seq: u64,
    /// Emitter position, world frame, m.
    pub position: [f64; 3],
    /// Emitter velocity, world frame, m/s.
    pub velocity: [f64; 3],
    /// `c = sqrt(n_e)`: sqrt of the strength at 1 m (0 for bearing-only).
    pub sqrt_power: f64,
    /// 7×7 covariance of `[position, velocity, sqrt_power]`, row-major.
    pub covariance: [f64; 49],
    /// NIS of the tested residual (0 if no update).
    pub nis: f64,
    /// Live observability figure (range / worst-direction σ from the last window).
    pub observability: f64,
    /// Degrees of freedom of `nis` (3 full, 2 bearing-only, 0 none).
    pub nis_dof: u32,
    /// [`update_kind`].
    pub update: u32,
    /// [`estimate_flags`].
    pub flags: u32,
    /// Estimator code: 0 bearing-only, 1 paper, 2 plkf, 3 bc-plkf, 4 ekf, 5 iekf.
    pub filter: u32,
    /// When the estimator published it (CLOCK_MONOTONIC), ns: for latency measurements.
    pub publish_ns: u64,
    /// `frame_publish_ns` of the measurement (0 if unknown): `publish_ns - frame_publish_ns`
    /// is the vehicle pipeline's frame-to-estimate latency.
    pub frame_publish_ns: u64,
}

/// Kinds of [`EstimatorInput::kind`].
pub mod input_kind {
    /// The estimate answered a measurement.
    pub const MEASUREMENT: u32 = 1;
    /// A coasting estimate: no measurement for a coasting period.
    pub const COAST: u32 = 2;
}

/// What the estimator had consumed when it made one estimate, on
/// `<ns>/<target>/estimator_input`, published right after that estimate: the measurement it
/// answered and the newest pose it had drained. The estimator interpolates each measurement's
/// pose from the poses that had arrived by then, so this is what makes a recorded flight
/// replay exactly (`emtrack replay` publishes the same poses before the same frame), and what
/// paces a lossless replay (the next frame waits for it).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::EstimatorInput")]
pub struct EstimatorInput {
    /// [`VERSION`].
    pub version: u32,
    /// [`input_kind`].
    pub kind: u32,
    /// `seq` of the estimate it produced.
    pub estimate_seq: u64,
    /// The measurement's own `seq` (`u64::MAX` for a coast).
    pub measurement_seq: u64,
    /// The measurement's `frame_seq` (`u64::MAX` for a coast).
    pub frame_seq: u64,
    /// The measurement's stamp (or the coast's), ns.
    pub stamp_ns: u64,
    /// `seq` of the newest pose drained before it, accepted or refused (`u64::MAX`: none yet).
    pub pose_seq: u64,
    /// That pose's stamp, ns (0: none yet).
    pub pose_stamp_ns: u64,
    /// Poses drained so far by this incarnation, accepted or refused.
    pub poses_drained: u64,
}

/// Truth of a simulated run, on `<ns>/<sensor>/truth`: for scoring only, never for estimation.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::Truth")]
pub struct Truth {
    /// [`VERSION`].
    pub version: u32,
    /// Reserved, 0.
    pub reserved: u32,
    /// `seq` of the frame rendered from this truth.
    pub frame_seq: u64,
    /// Its stamp, ns.
    pub stamp_ns: u64,
    /// Emitter position, world, m.
    pub emitter_position: [f64; 3],
    /// Emitter velocity, world, m/s.
    pub emitter_velocity: [f64; 3],
    /// `sqrt(n_e)` of the rendered emitter, sqrt(gray) · m.
    pub sqrt_power: f64,
    /// Sensor position, world, m.
    pub sensor_position: [f64; 3],
}

/// Largest side of an [`ImagePatch`], pixels.
pub const PATCH_SIDE: usize = 64;

/// Kinds of [`ImagePatch::kind`].
pub mod patch_kind {
    /// A window of the frame at full resolution around the detected flare.
    pub const CROP: u32 = 1;
    /// The whole frame, block-averaged down to fit the patch.
    pub const THUMBNAIL: u32 = 2;
}

/// A small picture of a frame for people, on `<ns>/<sensor>/patch`: the detector cuts it at a
/// low rate (it already holds the frame and knows where the flare is), the gateway forwards it
/// to remote viewers. Full frames never leave the vehicle; this is at most 8 kB.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::ImagePatch")]
pub struct ImagePatch {
    /// [`VERSION`].
    pub version: u32,
    /// [`patch_kind`].
    pub kind: u32,
    /// `seq` of the frame it was cut from.
    pub frame_seq: u64,
    /// That frame's stamp, ns.
    pub stamp_ns: u64,
    /// [`pixel_format`] of the frame (the values below keep its depth).
    pub pixel_format: u32,
    /// Patch width, pixels (≤ [`PATCH_SIDE`]).
    pub width: u32,
    /// Patch height, pixels (≤ [`PATCH_SIDE`]).
    pub height: u32,
    /// Frame pixel of the patch's top-left corner, `[u, v]`.
    pub origin: [u32; 2],
    /// Frame pixels per patch pixel along each axis (1 for a crop).
    pub scale: u32,
    /// Gray values, row-major, `width` per row; the rest is 0.
    pub pixels: [u16; PATCH_SIDE * PATCH_SIDE],
}

impl ImagePatch {
    /// The patch's values, `width × height`, row-major.
    pub fn values(&self) -> &[u16] {
        let n = (self.width as usize * self.height as usize).min(self.pixels.len());
        &self.pixels[..n]
    }
}

/// A pursuit command from the planner, on `<ns>/<vehicle>/cmd_vel`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::VelocityCommand")]
pub struct VelocityCommand {
    /// [`VERSION`].
    pub version: u32,
    /// 1 if the command may be flown, 0 to hold (no track, or not observable).
    pub valid: u32,
    /// Stamp of the estimate it answers, ns.
    pub stamp_ns: u64,
    /// `seq` of that estimate.
    pub estimate_seq: u64,
    /// Commanded sensor velocity, world frame, m/s.
    pub velocity: [f64; 3],
    /// Predicted time to intercept, s (∞ when not closing).
    pub time_to_go_s: f64,
}

/// What a [`TrackerCommand`] asks ([`TrackerCommand::kind`]).
pub mod command_kind {
    /// Drop the track; the next detection starts a new one.
    pub const RESET: u32 = 1;
    /// New range prior `[mean_m, sigma_m]` for the next track (applied with a reset).
    pub const SET_PRIOR_RANGE: u32 = 2;
    /// New noise `[bearing_sigma, sqrt_strength_sigma, accel_sigma, power_sigma]` (applied with
    /// a reset).
    pub const SET_NOISE: u32 = 3;
    /// Pursue track `values[0]` (a confirmed track's id) of a multi-target estimator, until it
    /// ends.
    pub const SELECT: u32 = 4;
}

/// A command to the estimator, on `<ns>/<target>/command` (from the gateway, after it
/// authenticated and authorized the remote peer).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("emtrack::TrackerCommand")]
pub struct TrackerCommand {
    /// [`VERSION`].
    pub version: u32,
    /// [`command_kind`].
    pub kind: u32,
    /// Id the answer carries back.
    pub id: u64,
    /// Parameters, by kind (unused ones 0).
    pub values: [f64; 4],
}

/// The estimator's answer to a [`TrackerCommand`], on `<ns>/<target>/command_ack`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("emtrack::CommandAck")]
pub struct CommandAck {
    /// [`VERSION`].
    pub version: u32,
    /// 1 applied, 0 refused.
    pub applied: u32,
    /// The command's id.
    pub id: u64,
    /// Why, ASCII, NUL padded.
    pub message: [u8; 64],
}

/// Process lifecycle codes of [`Status::state`].
pub mod process_state {
    /// Ports open, loop not yet entered.
    pub const STARTING: u32 = 0;
    /// Ports open and the loop is running: the launcher's readiness signal.
    pub const READY: u32 = 1;
    /// Running, but an input has been silent past its deadline.
    pub const DEGRADED: u32 = 2;
    /// Leaving its loop; the counters are final.
    pub const STOPPED: u32 = 3;
}

/// A named counter in a [`Status`]; unused slots have an empty name.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("emtrack::Counter")]
pub struct Counter {
    /// ASCII name, NUL padded.
    pub name: [u8; 24],
    /// Value.
    pub value: u64,
}

/// Number of counter slots in a [`Status`].
pub const STATUS_COUNTERS: usize = 24;

/// Health and counters of one process, on `<ns>/<process>/status`, at 1 Hz, on readiness and on
/// exit.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("emtrack::Status")]
pub struct Status {
    /// [`VERSION`].
    pub version: u32,
    /// [`process_state`].
    pub state: u32,
    /// Time of the status, ns.
    pub stamp_ns: u64,
    /// Process id.
    pub pid: u32,
    /// Number of counters in use.
    pub counter_count: u32,
    /// Process name, ASCII, NUL padded.
    pub name: [u8; 32],
    /// Counters, the first `counter_count` in use.
    pub counters: [Counter; STATUS_COUNTERS],
}

/// The header entry of a process's counter board, `<ns>/<process>/counters` (an iceoryx2
/// blackboard the launcher creates; see `emtrack_bus::counters`): which incarnation wrote the
/// counter slots beside it, how many, and when.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("emtrack::CounterBoardHeader")]
pub struct CounterBoardHeader {
    /// [`VERSION`].
    pub version: u32,
    /// Process id of the incarnation that wrote the slots (0: never written).
    pub pid: u32,
    /// Counter slots in use, from key 0.
    pub counter_count: u32,
    /// Reserved, 0.
    pub reserved: u32,
    /// When the slots were last written (CLOCK_MONOTONIC), ns.
    pub updated_ns: u64,
}

/// Copies `s` into a NUL-padded fixed buffer, truncating at `N` bytes.
pub fn fixed_str<const N: usize>(s: &str) -> [u8; N] {
    let mut out = [0u8; N];
    let bytes = s.as_bytes();
    let n = bytes.len().min(N);
    out[..n].copy_from_slice(&bytes[..n]);
    out
}

/// Reads a NUL-padded fixed buffer back (lossy for non-UTF-8).
pub fn str_of(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

impl Status {
    /// A status of process `name` in `state` with the given counters (at most
    /// [`STATUS_COUNTERS`]; extra ones are dropped).
    pub fn new(name: &str, state: u32, stamp_ns: u64, counters: &[(&str, u64)]) -> Self {
        let mut slots = [Counter {
            name: [0; 24],
            value: 0,
        }; STATUS_COUNTERS];
        for (slot, (n, v)) in slots.iter_mut().zip(counters) {
            *slot = Counter {
                name: fixed_str(n),
                value: *v,
            };
        }
        Self {
            version: VERSION,
            state,
            stamp_ns,
            pid: std::process::id(),
            counter_count: counters.len().min(STATUS_COUNTERS) as u32,
            name: fixed_str(name),
            counters: slots,
        }
    }

    /// The process name.
    pub fn name(&self) -> String {
        str_of(&self.name)
    }

    /// The value of counter `name`, if present.
    pub fn counter(&self, name: &str) -> Option<u64> {
        self.counters
            .iter()
            .take(self.counter_count as usize)
            .find(|c| str_of(&c.name) == name)
            .map(|c| c.value)
    }
}

impl Measurement {
    /// Frame `frame_seq` at `stamp_ns` with nothing detected and nothing refused: what a front
    /// end fills in.
    pub fn undetected(frame_seq: u64, stamp_ns: u64) -> Self {
        Self {
            version: VERSION,
            flags: 0,
            seq: 0,
            frame_seq,
            stamp_ns,
            bearing: [0.0; 3],
            pixel: [0.0; 2],
            strength: 0.0,
            strength_sigma: 0.0,
            peak: 0.0,
            flux: 0.0,
            background: 0.0,
            saturated_pixels: 0,
            reject_reason: 0,
            frames_missed_before: 0,
            frame_publish_ns: 0,
        }
    }

    /// Whether `flag` (one of [`measurement_flags`]) is set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }
}

impl Estimate {
    /// Whether `flag` (one of [`estimate_flags`]) is set.
    pub fn has(&self, flag: u32) -> bool {
        self.flags & flag != 0
    }
}

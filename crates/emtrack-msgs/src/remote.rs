//! What leaves the vehicle: the encodings the gateway publishes on Zenoh and the commands it
//! accepts. Every sample carries its encoding in Zenoh's `Encoding` field:
//!
//! - `application/json` — [`RemoteEstimate`] / [`RemoteStatus`] / [`Health`] as JSON, field names
//!   as below; for humans and quick scripts. Published on `.../estimate` and `.../status`.
//! - `application/octet-stream;emtrack.Estimate.v1` (or `...Status.v1`) — the same structs in
//!   bincode 2 with fixed-size little-endian integers ([`bincode_config`]), published on
//!   `.../estimate/bincode` and `.../status/bincode`. The estimate's layout is fixed
//!   ([`ESTIMATE_BINCODE_LEN`] bytes, offsets in `docs/messages.md`).
//!
//! A client picks an encoding by the key it subscribes to (`emtrack/*/*/estimate` is JSON,
//! `emtrack/*/*/estimate/bincode` is bincode), and can always check `sample.encoding()`.

use serde::{Deserialize, Serialize};

use crate::{Estimate, Status, TrackerCommand, VERSION, command_kind, estimate_flags, str_of};

/// Version of the remote encodings (bincode layout and JSON fields), independent of the local
/// messages' [`VERSION`]: local messages may gain fields (as `frame_publish_ns` did) without
/// changing what remote clients decode.
pub const REMOTE_VERSION: u32 = 1;

/// Zenoh encoding of the JSON samples.
pub const JSON: &str = "application/json";
/// Schema (Zenoh `Encoding` suffix) of a bincode estimate.
pub const ESTIMATE_SCHEMA: &str = "emtrack.Estimate.v1";
/// Schema of a bincode status.
pub const STATUS_SCHEMA: &str = "emtrack.Status.v1";
/// Size of a bincode [`RemoteEstimate`].
pub const ESTIMATE_BINCODE_LEN: usize = 526;
/// Largest command payload the gateway reads; anything longer is refused unread.
pub const MAX_COMMAND_BYTES: usize = 1024;

/// bincode 2 with fixed-size little-endian integers: the documented wire layout.
pub fn bincode_config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
}

/// Track status, as a word in JSON and a `u32` in bincode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackState {
    /// No track.
    Lost,
    /// Range and power not yet resolved.
    Initializing,
    /// Converged and fusing.
    Tracking,
    /// Predicting through frames without a fused measurement.
    Coasting,
}

/// What the update did, as a word in JSON and a `u32` in bincode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Update {
    /// No update ran.
    None,
    /// Bearing and strength.
    Full,
    /// Bearing only.
    BearingOnly,
    /// Gated out.
    Rejected,
}

/// The estimate as remote clients see it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteEstimate {
    /// Layout version ([`REMOTE_VERSION`]).
    pub version: u32,
    /// Estimate counter.
    pub seq: u64,
    /// Stamp of the measurement answered (mid-exposure), ns, vehicle CLOCK_MONOTONIC.
    pub stamp_ns: u64,
    /// When the estimator published it, ns, vehicle CLOCK_MONOTONIC.
    pub publish_ns: u64,
    /// Frame sequence number answered (`u64::MAX` when coasting without a measurement).
    pub measurement_seq: u64,
    /// Track status.
    pub status: TrackState,
    /// Whether position, velocity, power and covariance hold a state.
    pub has_state: bool,
    /// Whether the live observability figure is above its threshold.
    pub observable: bool,
    /// Emitter position, world ENU, m.
    pub position: [f64; 3],
    /// Emitter velocity, world ENU, m/s.
    pub velocity: [f64; 3],
    /// `c = sqrt(n_e)`.
    pub sqrt_power: f64,
    /// `n_e = c²`: the strength the sensor would read at 1 m.
    pub power: f64,
    /// 7×7 covariance of `[position, velocity, sqrt_power]`, rows.
    pub covariance: [[f64; 7]; 7],
    /// NIS of the tested residual.
    pub nis: f64,
    /// Its degrees of freedom.
    pub nis_dof: u32,
    /// Live observability figure.
    pub observability: f64,
    /// What the update did.
    pub update: Update,
    /// Estimator code (0 bearing-only, 1 paper, 2 plkf, 3 bc-plkf, 4 ekf, 5 iekf).
    pub filter: u32,
}

impl From<&Estimate> for RemoteEstimate {
    fn from(e: &Estimate) -> Self {
        let mut covariance = [[0.0; 7]; 7];
        for (r, row) in covariance.iter_mut().enumerate() {
            row.copy_from_slice(&e.covariance[r * 7..r * 7 + 7]);
        }
        Self {
            version: REMOTE_VERSION,
            seq: e.seq,
            stamp_ns: e.stamp_ns,
            publish_ns: e.publish_ns,
            measurement_seq: e.measurement_seq,
            status: match e.status {
                crate::track_status::INITIALIZING => TrackState::Initializing,
                crate::track_status::TRACKING => TrackState::Tracking,
                crate::track_status::COASTING => TrackState::Coasting,
                _ => TrackState::Lost,
            },
            has_state: e.has(estimate_flags::HAS_STATE),
            observable: e.has(estimate_flags::OBSERVABLE),
            position: e.position,
            velocity: e.velocity,
            sqrt_power: e.sqrt_power,
            power: e.sqrt_power * e.sqrt_power,
            covariance,
            nis: e.nis,
            nis_dof: e.nis_dof,
            observability: e.observability,
            update: match e.update {
                crate::update_kind::FULL => Update::Full,
                crate::update_kind::BEARING_ONLY => Update::BearingOnly,
                crate::update_kind::REJECTED => Update::Rejected,
                _ => Update::None,
            },
            filter: e.filter,
        }
    }
}

impl From<&RemoteEstimate> for Estimate {
    /// Back to the local message (what a remote consumer feeds the same code a local one runs).
    fn from(r: &RemoteEstimate) -> Self {
        let mut covariance = [0.0; 49];
        for (row, chunk) in r.covariance.iter().zip(covariance.chunks_exact_mut(7)) {
            chunk.copy_from_slice(row);
        }
        let flag = |on: bool, f: u32| if on { f } else { 0 };
        Self {
            version: VERSION,
            status: match r.status {
                TrackState::Lost => crate::track_status::LOST,
                TrackState::Initializing => crate::track_status::INITIALIZING,
                TrackState::Tracking => crate::track_status::TRACKING,
                TrackState::Coasting => crate::track_status::COASTING,
            },
            seq: r.seq,
            stamp_ns: r.stamp_ns,
            measurement_seq: r.measurement_seq,
            position: r.position,
            velocity: r.velocity,
            sqrt_power: r.sqrt_power,
            covariance,
            nis: r.nis,
            observability: r.observability,
            nis_dof: r.nis_dof,
            update: match r.update {
                Update::None => crate::update_kind::NONE,
                Update::Full => crate::update_kind::FULL,
                Update::BearingOnly => crate::update_kind::BEARING_ONLY,
                Update::Rejected => crate::update_kind::REJECTED,
            },
            flags: flag(r.has_state, estimate_flags::HAS_STATE)
                | flag(r.observable, estimate_flags::OBSERVABLE),
            filter: r.filter,
            publish_ns: r.publish_ns,
            // The vehicle's frame clock means nothing off the vehicle: not sent remotely.
            frame_publish_ns: 0,
        }
    }
}

/// The sensor pose as remote clients see it (decimated by the gateway).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemotePose {
    /// Time of the pose, ns.
    pub stamp_ns: u64,
    /// Optical centre, world ENU, m.
    pub position: [f64; 3],
    /// Rotation optical → world, `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
}

/// Schema (Zenoh `Encoding` suffix) of a bincode simulation truth.
pub const TRUTH_SCHEMA: &str = "emtrack.Truth.v1";

/// A simulated flight's truth as remote clients see it (the gateway forwards it when the run
/// has one; a real flight has none): for scoring the live track, never for estimation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteTruth {
    /// `seq` of the frame rendered from it.
    pub frame_seq: u64,
    /// Its stamp, ns (the frame's, so the estimate answering that frame has the same).
    pub stamp_ns: u64,
    /// Emitter position, world ENU, m.
    pub emitter_position: [f64; 3],
    /// Emitter velocity, world ENU, m/s.
    pub emitter_velocity: [f64; 3],
    /// Sensor position, world ENU, m.
    pub sensor_position: [f64; 3],
}

impl From<&crate::Truth> for RemoteTruth {
    fn from(t: &crate::Truth) -> Self {
        Self {
            frame_seq: t.frame_seq,
            stamp_ns: t.stamp_ns,
            emitter_position: t.emitter_position,
            emitter_velocity: t.emitter_velocity,
            sensor_position: t.sensor_position,
        }
    }
}

/// Schema (Zenoh `Encoding` suffix) of a bincode image patch.
pub const PATCH_SCHEMA: &str = "emtrack.ImagePatch.v1";

/// An image patch as remote clients see it (bincode only, on `.../<sensor>/patch`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RemotePatch {
    /// Layout version ([`REMOTE_VERSION`]).
    pub version: u32,
    /// `crop` or `thumbnail`.
    pub kind: String,
    /// `seq` of the frame it was cut from.
    pub frame_seq: u64,
    /// That frame's stamp, ns, vehicle CLOCK_MONOTONIC.
    pub stamp_ns: u64,
    /// `mono8` or `mono16` (ROS / Foxglove encoding names).
    pub encoding: String,
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Frame pixel of the top-left corner, `[u, v]`.
    pub origin: [u32; 2],
    /// Frame pixels per patch pixel.
    pub scale: u32,
    /// Row-major pixels, `width` per row: one byte each (`mono8`) or two little-endian.
    pub data: Vec<u8>,
}

impl RemotePatch {
    /// The remote form of a local patch; `None` for a kind or pixel format it has no name for.
    pub fn from_patch(p: &crate::ImagePatch) -> Option<Self> {
        let kind = match p.kind {
            crate::patch_kind::CROP => "crop",
            crate::patch_kind::THUMBNAIL => "thumbnail",
            _ => return None,
        };
        let (encoding, data): (&str, Vec<u8>) = match p.pixel_format {
            crate::pixel_format::MONO8 => ("mono8", p.values().iter().map(|&v| v as u8).collect()),
            crate::pixel_format::MONO16 => (
                "mono16",
                p.values().iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            _ => return None,
        };
        Some(Self {
            version: REMOTE_VERSION,
            kind: kind.into(),
            frame_seq: p.frame_seq,
            stamp_ns: p.stamp_ns,
            encoding: encoding.into(),
            width: p.width,
            height: p.height,
            origin: p.origin,
            scale: p.scale,
            data,
        })
    }

    /// Bytes per row of `data`; `None` for an unknown encoding.
    pub fn step(&self) -> Option<u32> {
        match self.encoding.as_str() {
            "mono8" => Some(self.width),
            "mono16" => self.width.checked_mul(2),
            _ => None,
        }
    }

    /// Whether `data` holds exactly `height` rows of `step` bytes of a known encoding.
    pub fn is_consistent(&self) -> bool {
        self.step()
            .is_some_and(|s| s as usize * self.height as usize == self.data.len())
    }
}

/// A velocity command as remote clients see it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteVelocityCommand {
    /// Whether it may be flown.
    pub valid: bool,
    /// Stamp of the estimate answered, ns.
    pub stamp_ns: u64,
    /// Seq of that estimate.
    pub estimate_seq: u64,
    /// Commanded velocity, world ENU, m/s.
    pub velocity: [f64; 3],
    /// Predicted time to intercept, s (`null` when not closing).
    pub time_to_go_s: Option<f64>,
}

impl From<&crate::VelocityCommand> for RemoteVelocityCommand {
    fn from(c: &crate::VelocityCommand) -> Self {
        Self {
            valid: c.valid == 1,
            stamp_ns: c.stamp_ns,
            estimate_seq: c.estimate_seq,
            velocity: c.velocity,
            time_to_go_s: c.time_to_go_s.is_finite().then_some(c.time_to_go_s),
        }
    }
}

/// Process lifecycle, as a word in JSON.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProcessState {
    /// Ports open, loop not yet entered.
    Starting,
    /// Running.
    Ready,
    /// Running, an input past its deadline.
    Degraded,
    /// Left its loop.
    Stopped,
}

/// A process's health as remote clients see it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RemoteStatus {
    /// Layout version ([`REMOTE_VERSION`]).
    pub version: u32,
    /// Process name.
    pub process: String,
    /// Lifecycle state.
    pub state: ProcessState,
    /// Time of the status, ns.
    pub stamp_ns: u64,
    /// Process id.
    pub pid: u32,
    /// Named counters, in the order the process reports them.
    pub counters: Vec<(String, u64)>,
}

impl From<&Status> for RemoteStatus {
    fn from(s: &Status) -> Self {
        Self {
            version: REMOTE_VERSION,
            process: s.name(),
            state: match s.state {
                crate::process_state::STARTING => ProcessState::Starting,
                crate::process_state::DEGRADED => ProcessState::Degraded,
                crate::process_state::STOPPED => ProcessState::Stopped,
                _ => ProcessState::Ready,
            },
            stamp_ns: s.stamp_ns,
            pid: s.pid,
            counters: s
                .counters
                .iter()
                .take(s.counter_count as usize)
                .map(|c| (str_of(&c.name), c.value))
                .collect(),
        }
    }
}

/// The reply to a get on `emtrack/<vehicle>/health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Health {
    /// Vehicle name.
    pub vehicle: String,
    /// Each watched process: its last status and whether it is alive.
    pub processes: Vec<ProcessHealth>,
}

/// One process in [`Health`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessHealth {
    /// Process name.
    pub process: String,
    /// Whether its process runs (its liveliness token is declared).
    pub alive: bool,
    /// Its last status, if any.
    pub status: Option<RemoteStatus>,
}

/// A command from a remote operator (JSON), e.g. `"reset"`,
/// `{"set_prior_range": {"mean_m": 8.0, "sigma_m": 3.0}}` or
/// `{"set_noise": {"bearing_sigma": 0.001, "sqrt_strength_sigma": 0.5, "accel_sigma": 0.05,
/// "power_sigma": 0.01}}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum RemoteCommand {
    /// Drop the track.
    Reset,
    /// New range prior, applied with a reset.
    SetPriorRange {
        /// Prior range, m.
        mean_m: f64,
        /// Its std, m.
        sigma_m: f64,
    },
    /// New noise model, applied with a reset.
    SetNoise {
        /// σg, rad.
        bearing_sigma: f64,
        /// σn on sqrt(strength).
        sqrt_strength_sigma: f64,
        /// σa, m/s².
        accel_sigma: f64,
        /// σc per frame.
        power_sigma: f64,
    },
}

/// The reply to a command.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandReply {
    /// Whether the estimator applied it.
    pub applied: bool,
    /// What happened.
    pub message: String,
}

impl RemoteCommand {
    /// Parses and checks a command payload: at most [`MAX_COMMAND_BYTES`], UTF-8 JSON of this
    /// enum, finite and positive parameters. The error says what is wrong.
    pub fn parse(payload: &[u8]) -> Result<Self, String> {
        if payload.len() > MAX_COMMAND_BYTES {
            return Err(format!(
                "command of {} bytes refused: the limit is {MAX_COMMAND_BYTES}",
                payload.len()
            ));
        }
        let text = std::str::from_utf8(payload).map_err(|_| "command is not UTF-8".to_owned())?;
        let command: Self =
            serde_json::from_str(text).map_err(|e| format!("malformed command: {e}"))?;
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("`{name}` must be finite and > 0, got {v}"))
            }
        };
        match command {
            Self::Reset => {}
            Self::SetPriorRange { mean_m, sigma_m } => {
                positive("mean_m", mean_m)?;
                positive("sigma_m", sigma_m)?;
            }
            Self::SetNoise {
                bearing_sigma,
                sqrt_strength_sigma,
                accel_sigma,
                power_sigma,
            } => {
                positive("bearing_sigma", bearing_sigma)?;
                positive("sqrt_strength_sigma", sqrt_strength_sigma)?;
                positive("accel_sigma", accel_sigma)?;
                positive("power_sigma", power_sigma)?;
            }
        }
        Ok(command)
    }

    /// The estimator-side message for this command.
    pub fn to_tracker_command(&self, id: u64) -> TrackerCommand {
        let (kind, values) = match *self {
            Self::Reset => (command_kind::RESET, [0.0; 4]),
            Self::SetPriorRange { mean_m, sigma_m } => {
                (command_kind::SET_PRIOR_RANGE, [mean_m, sigma_m, 0.0, 0.0])
            }
            Self::SetNoise {
                bearing_sigma,
                sqrt_strength_sigma,
                accel_sigma,
                power_sigma,
            } => (
                command_kind::SET_NOISE,
                [bearing_sigma, sqrt_strength_sigma, accel_sigma, power_sigma],
            ),
        };
        TrackerCommand {
            version: VERSION,
            kind,
            id,
            values,
        }
    }
}

/// Encodes `value` in the documented bincode layout.
pub fn to_bincode<T: Serialize>(value: &T) -> Vec<u8> {
    bincode::serde::encode_to_vec(value, bincode_config()).unwrap_or_default()
}

/// Largest allocation a bincode decode may make, bytes. A length prefix is 8 bytes on the wire;
/// without a limit a hostile sample claiming a string of 2^62 bytes makes the decoder ask for
/// that much memory and the process aborts. Every emtrack message is far smaller.
pub const MAX_BINCODE_DECODE_BYTES: usize = 1 << 20;

/// Decodes the documented bincode layout; the error says why. Lengths are bounded by
/// [`MAX_BINCODE_DECODE_BYTES`], so a hostile length prefix is an error, never an allocation.
pub fn from_bincode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    let config = bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
        .with_limit::<MAX_BINCODE_DECODE_BYTES>();
    let (value, read) =
        bincode::serde::decode_from_slice(bytes, config).map_err(|e| format!("bincode: {e}"))?;
    if read != bytes.len() {
        return Err(format!("bincode: {} trailing bytes", bytes.len() - read));
    }
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn estimate() -> Estimate {
        let mut covariance = [0.0; 49];
        for (i, c) in covariance.iter_mut().enumerate() {
            *c = i as f64;
        }
        Estimate {
            version: VERSION,
            status: crate::track_status::TRACKING,
            seq: 7,
            stamp_ns: 100,
            measurement_seq: 6,
            position: [1.0, 2.0, 3.0],
            velocity: [0.1, 0.2, 0.3],
            sqrt_power: 3.0,
            covariance,
            nis: 2.5,
            observability: 40.0,
            nis_dof: 3,
            update: crate::update_kind::FULL,
            flags: estimate_flags::HAS_STATE | estimate_flags::OBSERVABLE,
            filter: 4,
            publish_ns: 120,
            frame_publish_ns: 0,
        }
    }

    #[test]
    fn the_bincode_estimate_has_its_documented_fixed_layout() {
        let r = RemoteEstimate::from(&estimate());
        let bytes = to_bincode(&r);
        assert_eq!(bytes.len(), ESTIMATE_BINCODE_LEN);
        // version u32 @0, seq u64 @4, stamp @12, publish @20, measurement_seq @28,
        // status u32 @36, has_state u8 @40, observable u8 @41, position @42.
        assert_eq!(&bytes[0..4], &1u32.to_le_bytes());
        assert_eq!(&bytes[4..12], &7u64.to_le_bytes());
        assert_eq!(&bytes[36..40], &2u32.to_le_bytes(), "tracking is variant 2");
        assert_eq!((bytes[40], bytes[41]), (1, 1));
        assert_eq!(&bytes[42..50], &1.0f64.to_le_bytes());
        // velocity @66, sqrt_power @90, power @98, covariance 49 f64 row-major @106,
        // nis @498, nis_dof u32 @506, observability @510, update u32 @518, filter u32 @522.
        let f64_at = |o: usize| f64::from_le_bytes(bytes[o..o + 8].try_into().expect("8 bytes"));
        let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
        assert_eq!(f64_at(66), 0.1);
        assert_eq!((f64_at(90), f64_at(98)), (3.0, 9.0));
        assert_eq!((f64_at(106), f64_at(106 + 8 * 48)), (0.0, 48.0));
        assert_eq!((f64_at(498), u32_at(506), f64_at(510)), (2.5, 3, 40.0));
        assert_eq!(
            (u32_at(518), u32_at(522)),
            (1, 4),
            "update full is variant 1"
        );
        assert_eq!(
            from_bincode::<RemoteEstimate>(&bytes).expect("round trip"),
            r
        );
        assert!(from_bincode::<RemoteEstimate>(&bytes[..100]).is_err());
        // A status whose process-name length claims 2^62 bytes: refused, not allocated.
        let mut hostile = to_bincode(&RemoteStatus {
            version: REMOTE_VERSION,
            process: "x".into(),
            state: ProcessState::Ready,
            stamp_ns: 0,
            pid: 0,
            counters: vec![],
        });
        hostile[4..12].copy_from_slice(&(1u64 << 62).to_le_bytes());
        let error = from_bincode::<RemoteStatus>(&hostile).expect_err("a 2^62-byte string");
        assert!(error.to_lowercase().contains("limit"), "{error}");
    }

    #[test]
    fn a_remote_estimate_converts_back_to_the_local_one() {
        let e = estimate();
        assert_eq!(Estimate::from(&RemoteEstimate::from(&e)), e);
    }

    #[test]
    fn the_json_estimate_has_the_documented_fields() {
        let v: serde_json::Value =
            serde_json::to_value(RemoteEstimate::from(&estimate())).expect("json");
        for key in [
            "stamp_ns",
            "position",
            "velocity",
            "covariance",
            "power",
            "status",
            "nis",
        ] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        assert_eq!(v["status"], "tracking");
        assert_eq!(v["power"], 9.0);
        assert_eq!(v["covariance"][1][0], 7.0, "row-major rows");
        assert_eq!(v["position"].as_array().map(Vec::len), Some(3));
    }

    #[test]
    fn commands_parse_strictly() {
        assert_eq!(
            RemoteCommand::parse(br#""reset""#),
            Ok(RemoteCommand::Reset)
        );
        assert_eq!(
            RemoteCommand::parse(br#"{"set_prior_range": {"mean_m": 8.0, "sigma_m": 3.0}}"#),
            Ok(RemoteCommand::SetPriorRange {
                mean_m: 8.0,
                sigma_m: 3.0
            })
        );
        for bad in [
            &br#"{"set_prior_range": {"mean_m": -1.0, "sigma_m": 3.0}}"#[..],
            br#"{"set_prior_range": {"mean_m": 8.0}}"#,
            br#"{"launch": {}}"#,
            br#"{"reset": {}, "extra": 1}"#,
            b"\xff\xfe",
            b"",
        ] {
            assert!(RemoteCommand::parse(bad).is_err(), "{bad:?} accepted");
        }
        let huge = vec![b' '; MAX_COMMAND_BYTES + 1];
        let refused = RemoteCommand::parse(&huge).expect_err("too big");
        assert!(refused.contains("limit"), "{refused}");
    }
}

//! Every track of a multi-target estimator, and every light of a simulated scene.
//!
//! [`TrackList`], on `<ns>/<target>/tracks`, is what the estimator's multi-target tracker holds
//! after one frame: each live track with its id, stage, motion class and filter state, and
//! which one the vehicle pursues (that one is also published as today's single
//! [`crate::Estimate`] on `<ns>/<target>/estimate`, so every consumer of one target keeps
//! working). A track id is unique in one tracker's life; with the list's `source` (the bus
//! namespace and the sensor) and `tracker_epoch_ns` (when that tracker started, on the
//! wall clock) it is unique across vehicles, sensors and restarts: what fusing the tracks of
//! several vehicles needs.
//!
//! [`SceneTruth`], on `<ns>/<sensor>/scene_truth`, is the simulator's truth of every light it
//! drew in one frame: for scoring only, never for estimation.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use crate::VERSION;

/// The most tracks one [`TrackList`] holds (the multi-target tracker's own limit).
pub const TRACK_CAPACITY: usize = 64;

/// The most lights one [`SceneTruth`] holds.
pub const LIGHT_CAPACITY: usize = 16;

/// Codes of [`TrackEntry::stage`].
pub mod track_stage {
    /// Started, not yet confirmed (M of N).
    pub const TENTATIVE: u32 = 0;
    /// Confirmed: what outlets show and a planner may pursue.
    pub const CONFIRMED: u32 = 1;
}

/// Codes of [`TrackEntry::motion`].
pub mod track_motion {
    /// Its speed's 2σ interval holds the configured `moving_speed_mps`.
    pub const UNDECIDED: u32 = 0;
    /// Slower than `moving_speed_mps` by more than 2σ.
    pub const STATIC: u32 = 1;
    /// Faster than `moving_speed_mps` by more than 2σ.
    pub const MOVING: u32 = 2;
}

/// Bits of [`TrackEntry::flags`].
pub mod track_flags {
    /// Its filter converged once (position σ small against its range).
    pub const CONVERGED: u32 = 1 << 0;
    /// The track the vehicle pursues (at most one per list).
    pub const CHOSEN: u32 = 1 << 1;
    /// This frame brought it a candidate (`candidate` says which).
    pub const UPDATED: u32 = 1 << 2;
    /// Nothing is chosen, and this track is approached along its bearing (the brightest
    /// confirmed one): the single estimate is its, `initializing` and not observable.
    pub const APPROACHED: u32 = 1 << 3;
}

/// One track after a frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::TrackEntry")]
pub struct TrackEntry {
    /// Id, from 1, never reused in one tracker's life.
    pub id: u32,
    /// [`track_stage`].
    pub stage: u32,
    /// [`track_motion`].
    pub motion: u32,
    /// Its filter's [`crate::track_status`].
    pub status: u32,
    /// [`track_flags`].
    pub flags: u32,
    /// Index in the frame's candidate list of the spot that updated it (`u32::MAX`: none).
    pub candidate: u32,
    /// Stamp of the frame that started it, ns.
    pub started_ns: u64,
    /// Stamp of the frame that confirmed it (0: tentative).
    pub confirmed_ns: u64,
    /// Stamp of its last candidate, ns.
    pub last_hit_ns: u64,
    /// Candidates it was updated with, its first included.
    pub hits: u64,
    /// Position, world frame, m.
    pub position: [f64; 3],
    /// Velocity, world frame, m/s.
    pub velocity: [f64; 3],
    /// `c = sqrt(n_e)`.
    pub sqrt_power: f64,
    /// 7×7 covariance of `[position, velocity, sqrt_power]`, row-major.
    pub covariance: [f64; 49],
}

/// Every live track after one frame, in the order they started, on `<ns>/<target>/tracks`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::TrackList")]
pub struct TrackList {
    /// [`VERSION`].
    pub version: u32,
    /// Tracks in `tracks` (the rest of the array is zero).
    pub count: u32,
    /// Counter of the lists, from 0 when the tracker starts.
    pub seq: u64,
    /// `frame_seq` of the frame whose candidates made it.
    pub frame_seq: u64,
    /// That frame's stamp, ns.
    pub stamp_ns: u64,
    /// `publish_ns` of the frame, for the latency downstream.
    pub frame_publish_ns: u64,
    /// When the estimator published it (CLOCK_MONOTONIC), ns.
    pub publish_ns: u64,
    /// When this tracker started, ns since the Unix epoch (CLOCK_REALTIME): with `source`, what
    /// makes a track id unique across restarts and vehicles.
    pub tracker_epoch_ns: u64,
    /// Id of the chosen track (0: none chosen; the vehicle holds).
    pub chosen: u32,
    /// Tracks that ended in this frame.
    pub ended: u32,
    /// `<namespace>/<sensor>` of the tracker, ASCII, NUL padded.
    pub source: [u8; 48],
    /// The tracks; `tracks[..count]` are meaningful.
    pub tracks: [TrackEntry; TRACK_CAPACITY],
}

impl TrackList {
    /// The live tracks.
    pub fn tracks(&self) -> &[TrackEntry] {
        &self.tracks[..(self.count as usize).min(TRACK_CAPACITY)]
    }

    /// The chosen track, if one is.
    pub fn chosen(&self) -> Option<&TrackEntry> {
        (self.chosen != 0)
            .then(|| self.tracks().iter().find(|t| t.id == self.chosen))
            .flatten()
    }

    /// Whether a consumer may use the list: this layout's version, a count within the
    /// capacity, finite numbers, no id twice, a chosen id that is listed.
    pub fn is_consistent(&self) -> bool {
        let tracks = self.tracks();
        self.version == VERSION
            && self.count as usize <= TRACK_CAPACITY
            && tracks.iter().enumerate().all(|(i, t)| {
                t.id != 0
                    && !tracks[..i].iter().any(|o| o.id == t.id)
                    && t.position
                        .iter()
                        .chain(&t.velocity)
                        .chain(&t.covariance)
                        .chain(std::iter::once(&t.sqrt_power))
                        .all(|v| v.is_finite())
            })
            && (self.chosen == 0 || self.chosen().is_some())
    }
}

/// One light of a simulated scene in one frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::LightTruth")]
pub struct LightTruth {
    /// Position, world, m.
    pub position: [f64; 3],
    /// Velocity, world, m/s.
    pub velocity: [f64; 3],
    /// Its `sqrt(n_e)` as the detector's strength sees it (flux at 1 m), sqrt(gray) · m.
    pub sqrt_power: f64,
    /// 1 when it exists and projects into the image, else 0: what a tracker is scored on.
    pub in_view: u32,
    /// 1 when it was drawn in this frame (in view, switched on, not missed), else 0.
    pub drawn: u32,
    /// 1 for the light the scene pursues (the scenario's emitter), else 0.
    pub pursued: u32,
    /// Zero (explicit padding to a multiple of 8 bytes).
    pub reserved: u32,
    /// Its name in the scene, ASCII, NUL padded.
    pub name: [u8; 16],
}

/// Every persistent light of a simulated scene (emitters and distractors, not glints) in one
/// frame, on `<ns>/<sensor>/scene_truth`: for scoring only.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::SceneTruth")]
pub struct SceneTruth {
    /// [`VERSION`].
    pub version: u32,
    /// Lights in `lights`.
    pub count: u32,
    /// `seq` of the frame rendered from it.
    pub frame_seq: u64,
    /// Its stamp, ns.
    pub stamp_ns: u64,
    /// Sensor position, world, m.
    pub sensor_position: [f64; 3],
    /// Glints drawn in the frame (clutter, not listed).
    pub glints: u32,
    /// 1 when the sun's glare was in the frame, else 0.
    pub sun: u32,
    /// The lights; `lights[..count]` are meaningful, the scenario's emitter first.
    pub lights: [LightTruth; LIGHT_CAPACITY],
}

impl SceneTruth {
    /// The lights.
    pub fn lights(&self) -> &[LightTruth] {
        &self.lights[..(self.count as usize).min(LIGHT_CAPACITY)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(id: u32) -> TrackEntry {
        TrackEntry {
            id,
            ..TrackEntry::zeroed()
        }
    }

    fn list(ids: &[u32], chosen: u32) -> TrackList {
        let mut l = TrackList {
            version: VERSION,
            count: ids.len() as u32,
            chosen,
            ..TrackList::zeroed()
        };
        for (slot, id) in l.tracks.iter_mut().zip(ids) {
            *slot = entry(*id);
        }
        l
    }

    #[test]
    fn a_list_with_its_chosen_track_listed_is_consistent() {
        let l = list(&[3, 5], 5);
        assert!(l.is_consistent());
        assert_eq!(l.chosen().map(|t| t.id), Some(5));
        assert!(list(&[3], 0).is_consistent());
    }

    #[test]
    fn bad_lists_are_not_consistent() {
        assert!(!list(&[3, 3], 0).is_consistent(), "an id twice");
        assert!(!list(&[3], 4).is_consistent(), "chosen not listed");
        assert!(!list(&[0], 0).is_consistent(), "id 0");
        let mut nan = list(&[1], 0);
        nan.tracks[0].covariance[8] = f64::NAN;
        assert!(!nan.is_consistent());
        let mut count = list(&[1], 0);
        count.count = TRACK_CAPACITY as u32 + 1;
        assert!(!count.is_consistent());
        let mut version = list(&[1], 0);
        version.version += 1;
        assert!(!version.is_consistent());
    }
}

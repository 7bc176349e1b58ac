//! The multi-target fusion stage: every candidate spot of each frame into the tracks of
//! `emtrack-multitarget`, one pursued track chosen among them.
//!
//! The measurement stream stays the frame clock: each measurement is answered by exactly one
//! [`Estimate`] (the chosen track's, or `lost` while none is chosen: what the planner, the
//! gateway and the recorder read as today), and one [`TrackList`] of every live track. The
//! detector publishes a frame's candidate list before its measurement, so when the measurement
//! arrives its list is waiting; a measurement whose list never came is counted
//! (`lists_missing`) and its frame steps the tracks with no candidate (they coast).

use std::collections::VecDeque;

use emtrack_core::filter::Measurement as CoreMeasurement;
use emtrack_core::filter::NoiseModel;
use emtrack_core::geometry::{Pose, Vec3};
use emtrack_core::observability::{NOT_OBSERVABLE_BELOW, ObservabilityWindow};
use emtrack_core::tracker::{TrackStatus, TrackerConfig};
use emtrack_msgs::candidates::{CandidateList, list_flags, spot_flags};
use emtrack_msgs::counters::estimator::{Estimator as Counters, Tracks};
use emtrack_msgs::tracks::{
    TRACK_CAPACITY, TrackEntry, TrackList, track_flags, track_motion, track_stage,
};
use emtrack_msgs::{
    CommandAck, Estimate, EstimatorInput, Failures, Measurement, SensorPose, TrackerCommand,
    VERSION, command_kind, estimate_flags as ef, fixed_str, measurement_flags as mf, track_status,
    update_kind,
};
use emtrack_multitarget::select::{SelectConfig, SelectPolicy, SelectionEvent, Selector};
use emtrack_multitarget::{
    Candidate, Frame, Motion, MultiTargetConfig, MultiTargetTracker, Stage, TrackId, TrackReport,
};
use serde::Deserialize;

use crate::inputs::{Inputs, state_fields};
use crate::{FusionConfig, filter_code, sqrt_strength_sigma, status_code};

/// Lists kept waiting for their measurement: a few frames (a list whose measurement was lost
/// is dropped once a later measurement comes).
const WAITING_LISTS: usize = 8;

/// The estimator's `[multitarget]` table: the lifecycle of a track and the choice of the
/// pursued one. Each track's filter is the estimator's `[tracker]` (its live observability
/// figure off: see [`MultiTargetConfig::track`]).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MultiTargetSection {
    /// M of the M-of-N confirmation.
    pub confirm_hits: u32,
    /// N of the M-of-N confirmation, frames.
    pub confirm_window: u32,
    /// A tentative track without a candidate for this long is deleted, s.
    pub tentative_max_coast_s: f64,
    /// A confirmed track without a candidate for this long is deleted, s.
    pub confirmed_max_coast_s: f64,
    /// Tracks held at once.
    pub max_tracks: usize,
    /// Speed that tells a moving light from a static one, m/s.
    pub moving_speed_mps: f64,
    /// Which track the vehicle pursues: `moving`, `brightest` or `nearest` (or by id, on an
    /// operator's command).
    pub select: SelectPolicy,
    /// Hold this long after the chosen track ended before choosing again, s.
    pub reselect_after_s: f64,
}

impl Default for MultiTargetSection {
    fn default() -> Self {
        let t = MultiTargetConfig::default();
        let s = SelectConfig::default();
        Self {
            confirm_hits: t.confirm_hits,
            confirm_window: t.confirm_window,
            tentative_max_coast_s: t.tentative_max_coast_s,
            confirmed_max_coast_s: t.confirmed_max_coast_s,
            max_tracks: t.max_tracks,
            moving_speed_mps: t.moving_speed_mps,
            select: s.select,
            reselect_after_s: s.reselect_after_s,
        }
    }
}

impl MultiTargetSection {
    /// The tracker's configuration with `track` as every track's filter.
    pub fn tracker(&self, track: TrackerConfig) -> MultiTargetConfig {
        MultiTargetConfig {
            track: TrackerConfig {
                observability_window_ns: 0,
                ..track
            },
            confirm_hits: self.confirm_hits,
            confirm_window: self.confirm_window,
            tentative_max_coast_s: self.tentative_max_coast_s,
            confirmed_max_coast_s: self.confirmed_max_coast_s,
            max_tracks: self.max_tracks,
            moving_speed_mps: self.moving_speed_mps,
        }
    }

    /// The selector's configuration.
    pub fn selector(&self) -> SelectConfig {
        SelectConfig {
            select: self.select,
            reselect_after_s: self.reselect_after_s,
        }
    }
}

/// What one frame (or one coast) made.
#[derive(Debug, Clone, Copy)]
pub struct MultiOutput {
    /// The chosen track as the single-target estimate.
    pub estimate: Estimate,
    /// Every live track.
    pub tracks: TrackList,
}

/// The stage. See the module's doc.
pub struct MultiFusion {
    inputs: Inputs,
    tracker: MultiTargetTracker,
    selector: Selector,
    filter: u32,
    waiting: VecDeque<CandidateList>,
    candidates: Vec<Candidate>,
    reports: Vec<TrackReport>,
    counters: Tracks,
    /// `(stamp, received)` of the last measurement: what coasting continues from.
    last_measurement: Option<(u64, u64)>,
    /// While nothing is chosen: the track approached along its bearing (`Selector::acquisition`).
    approached: Option<TrackId>,
    /// The live observability figure of the estimate's track (chosen or approached) alone: the
    /// frames that updated it since it became the estimate's, over the estimator's window. It
    /// is what sets `OBSERVABLE`, as for one target (the tracks themselves keep no window: the
    /// figure costs about 5 µs a track a frame).
    window: (Option<TrackId>, ObservabilityWindow),
    noise: NoiseModel,
    /// The figure of the last frame.
    observability: f64,
    list_seq: u64,
    epoch_ns: u64,
    source: [u8; 48],
}

impl MultiFusion {
    /// A stage without tracks. `source` is `<namespace>/<sensor>` and `epoch_ns` the wall-clock
    /// time it starts: with a track's id they name the track uniquely.
    pub fn new(
        fusion: &FusionConfig,
        section: &MultiTargetSection,
        source: &str,
        epoch_ns: u64,
    ) -> Result<Self, String> {
        if section.max_tracks > TRACK_CAPACITY {
            return Err(format!(
                "[multitarget] max_tracks = {} is beyond the tracks message's {TRACK_CAPACITY}",
                section.max_tracks
            ));
        }
        let tracker =
            MultiTargetTracker::new(section.tracker(fusion.tracker)).map_err(|e| e.to_string())?;
        let selector = Selector::new(section.selector()).map_err(|e| e.to_string())?;
        Ok(Self {
            inputs: Inputs::new(fusion),
            tracker,
            selector,
            filter: filter_code(fusion.tracker.filter),
            waiting: VecDeque::with_capacity(WAITING_LISTS),
            candidates: Vec::new(),
            reports: Vec::new(),
            counters: Tracks::default(),
            last_measurement: None,
            approached: None,
            window: (
                None,
                ObservabilityWindow::new(fusion.tracker.observability_window_ns),
            ),
            noise: fusion.tracker.noise,
            observability: 0.0,
            list_seq: 0,
            epoch_ns,
            source: fixed_str(source),
        })
    }

    /// Counts the measurements before the first one received as missed too.
    pub fn counting_from_measurement_zero(mut self, yes: bool) -> Self {
        self.inputs.counting_from_measurement_zero(yes);
        self
    }

    /// Adds a sensor pose; a bad one is counted and dropped.
    pub fn pose(&mut self, p: &SensorPose) {
        self.inputs.pose(p);
    }

    /// A frame's candidate list, kept until its measurement comes; a list that fails its
    /// checks is refused whole and counted.
    pub fn candidates(&mut self, list: &CandidateList) {
        if let Err(why) = list.check() {
            if Failures::first(&mut self.counters.lists_refused) {
                tracing::warn!(
                    frame_seq = list.frame_seq,
                    "candidate list refused ({why:?}); further refusals are counted (`lists_refused`)"
                );
            }
            return;
        }
        if self.waiting.len() == WAITING_LISTS {
            self.waiting.pop_front();
        }
        self.waiting.push_back(*list);
    }

    /// The list of frame `frame_seq`, if it came; older ones are dropped.
    fn take_list(&mut self, frame_seq: u64) -> Option<CandidateList> {
        while let Some(front) = self.waiting.front() {
            if front.frame_seq < frame_seq {
                self.waiting.pop_front();
            } else if front.frame_seq == frame_seq {
                return self.waiting.pop_front();
            } else {
                break;
            }
        }
        None
    }

    /// The estimate and the tracks answering one measurement.
    pub fn measurement(&mut self, m: &Measurement, received_ns: u64) -> MultiOutput {
        let pose = match self.inputs.accept(m) {
            Ok(pose) => pose,
            Err(_) => return self.output(m.frame_seq, m.stamp_ns, ef::MEASUREMENT_REFUSED),
        };
        self.last_measurement = Some((m.stamp_ns, received_ns));
        let list = self.take_list(m.frame_seq);
        if list.is_none() {
            self.counters.lists_missing += 1;
        }
        let blinded = list
            .as_ref()
            .is_some_and(|l| l.flags & list_flags::BLINDED != 0);
        self.candidates.clear();
        if let Some(l) = list.as_ref().filter(|_| !m.has(mf::FRAME_REJECTED)) {
            self.counters.candidate_lists += 1;
            self.fill_candidates(l, &pose, m.stamp_ns);
        }
        self.step(
            m.stamp_ns,
            pose.position,
            blinded,
            m.frame_seq,
            m.frame_publish_ns,
        )
    }

    /// The chosen track's estimate and the tracks, coasted to the wall time since the last
    /// measurement: what the estimator publishes while measurements have stopped.
    pub fn coast(&mut self, now_ns: u64) -> Option<MultiOutput> {
        let (stamp, received) = self.last_measurement?;
        let sensor = self.inputs.latest_position()?;
        if self.reports.is_empty() {
            return None;
        }
        self.inputs.counters.coasted += 1;
        self.candidates.clear();
        let stamp = stamp + now_ns.saturating_sub(received);
        Some(self.step(stamp, sensor, false, u64::MAX, 0))
    }

    fn fill_candidates(&mut self, list: &CandidateList, pose: &Pose, stamp_ns: u64) {
        let detected = list
            .spots()
            .iter()
            .filter(|s| s.flags & spot_flags::DETECTED != 0);
        self.candidates.extend(detected.map(|s| {
            let strength = (s.flags & spot_flags::STRENGTH_VALID != 0).then_some(s.strength);
            Candidate {
                measurement: CoreMeasurement {
                    stamp_ns,
                    sensor_position: pose.position,
                    bearing: pose.to_world(&Vec3::from(s.bearing)),
                    strength,
                    sqrt_strength_sigma: sqrt_strength_sigma(strength, s.strength_sigma),
                },
                extended: s.flags & spot_flags::EXTENDED != 0,
            }
        }));
    }

    fn step(
        &mut self,
        stamp_ns: u64,
        sensor: Vec3,
        blinded: bool,
        frame_seq: u64,
        frame_publish_ns: u64,
    ) -> MultiOutput {
        let frame = Frame {
            stamp_ns,
            sensor_position: sensor,
            candidates: &self.candidates,
            blinded,
        };
        let ended = match self.tracker.step(&frame) {
            Ok(out) => {
                self.reports.clear();
                self.reports.extend_from_slice(out.tracks);
                for (id, cause) in out.ended {
                    tracing::info!(track = %id, cause = ?cause, "track ended");
                }
                out.ended.len() as u32
            }
            Err(e) => {
                self.inputs.tracker_refused(frame_seq, &e);
                return self.output(frame_seq, stamp_ns, ef::MEASUREMENT_REFUSED);
            }
        };
        self.take_counts();
        if let Some(event) = self.selector.update(stamp_ns, &sensor, &self.reports) {
            self.selected(event);
        }
        self.approached = self.selector.acquisition(stamp_ns, &sensor, &self.reports);
        self.observe(stamp_ns, &sensor);
        let mut out = self.output(frame_seq, stamp_ns, 0);
        out.tracks.ended = ended;
        out.tracks.frame_publish_ns = frame_publish_ns;
        out
    }

    /// Adds this frame to the estimate's track's window (a new track starts it afresh), and
    /// keeps the figure.
    fn observe(&mut self, stamp_ns: u64, sensor: &Vec3) {
        let id = self.selector.chosen().or(self.approached);
        let (tracked, window) = &mut self.window;
        if *tracked != id {
            window.clear();
            *tracked = id;
        }
        let track = id.and_then(|id| self.reports.iter().find(|t| t.id == id));
        let Some(t) = track else {
            self.observability = 0.0;
            return;
        };
        if let Some(c) = t.candidate.and_then(|i| self.candidates.get(i)) {
            window.push(stamp_ns, *sensor, c.measurement.strength.is_some());
        }
        self.observability = window.figure(&t.state, stamp_ns, sensor, &self.noise);
    }

    fn selected(&mut self, event: SelectionEvent) {
        self.counters.selections += 1;
        tracing::info!(event = ?event, "pursued track changed");
    }

    fn take_counts(&mut self) {
        let t = self.tracker.counters();
        self.counters = Tracks {
            candidates: t.candidates,
            associated: t.associated,
            initiated: t.initiated,
            extended: t.extended,
            beside_track: t.beside_track,
            track_capacity: t.track_capacity,
            invalid_candidates: t.invalid_candidates,
            blinded_candidates: t.blinded_candidates,
            tracks_started: t.tracks_started,
            tracks_confirmed: t.tracks_confirmed,
            ended_not_confirmed: t.ended_not_confirmed,
            ended_coasted: t.ended_coasted,
            ended_failed: t.ended_diverged + t.ended_numerical,
            ..self.counters
        };
        self.inputs.counters.full_updates = t.full_updates;
        self.inputs.counters.bearing_only_updates = t.bearing_only_updates;
        self.inputs.counters.initializations = t.tracks_started;
        self.inputs.counters.losses =
            t.ended_not_confirmed + t.ended_coasted + t.ended_diverged + t.ended_numerical;
        self.inputs.counters.numerical_failures = t.ended_numerical;
    }

    /// The estimate of the chosen track (or, while nothing is chosen, of the track approached
    /// along its bearing: `initializing` and never observable, so a planner approaches it and
    /// intercepts nothing), and the list of every track.
    fn output(&mut self, frame_seq: u64, stamp_ns: u64, flags: u32) -> MultiOutput {
        let chosen = self.selector.chosen();
        let find = |id: TrackId| self.reports.iter().find(|t| t.id == id);
        let report = chosen.and_then(find);
        let approached = self.approached.filter(|_| report.is_none()).and_then(find);
        let status = match (report, approached) {
            (Some(t), _) => status_code(t.status),
            (None, Some(t)) if t.status == TrackStatus::Tracking => track_status::INITIALIZING,
            (None, Some(t)) => status_code(t.status),
            (None, None) => track_status::LOST,
        };
        let mut e = self.inputs.estimate(status, stamp_ns, frame_seq);
        e.flags = flags;
        e.filter = self.filter;
        if let Some(t) = report.or(approached) {
            e.flags |= ef::HAS_STATE | ef::INITIALIZED;
            e.observability = self.observability;
            if report.is_some() && self.observability >= NOT_OBSERVABLE_BELOW {
                e.flags |= ef::OBSERVABLE;
            }
            (e.position, e.velocity, e.sqrt_power, e.covariance) =
                state_fields(&t.state, &t.covariance);
            e.update = match t.candidate.and_then(|i| self.candidates.get(i)) {
                Some(c) if c.measurement.strength.is_some() => update_kind::FULL,
                Some(_) => update_kind::BEARING_ONLY,
                None => update_kind::NONE,
            };
        }
        let mut list = TrackList {
            version: VERSION,
            seq: self.list_seq,
            frame_seq,
            stamp_ns,
            tracker_epoch_ns: self.epoch_ns,
            chosen: report.map_or(0, |t| t.id.0),
            source: self.source,
            ..bytemuck::Zeroable::zeroed()
        };
        self.list_seq += 1;
        let approached = approached.map(|t| t.id);
        for (slot, t) in list.tracks.iter_mut().zip(&self.reports) {
            *slot = entry(t, chosen == Some(t.id), approached == Some(t.id));
            list.count += 1;
        }
        MultiOutput {
            estimate: e,
            tracks: list,
        }
    }

    /// What `estimate` was made from.
    pub fn input(&self, estimate: &Estimate, measurement: Option<&Measurement>) -> EstimatorInput {
        self.inputs.input(estimate, measurement)
    }

    /// An operator's command: `select` a confirmed track by id. The single-target commands
    /// (reset, a new prior or noise) are refused: they would restart every track's id.
    pub fn command(&mut self, c: &TrackerCommand) -> CommandAck {
        let outcome = if c.version != VERSION {
            Err(format!("command of layout version {}", c.version))
        } else if c.kind == command_kind::SELECT {
            let v = c.values[0];
            if !(v.is_finite() && v >= 1.0 && v <= f64::from(u32::MAX) && v.fract() == 0.0) {
                Err(format!("track id {v} is not a positive integer"))
            } else {
                let id = TrackId(v as u32);
                match self.selector.command(id, &self.reports) {
                    Ok(event) => {
                        self.selected(event);
                        Ok(format!("pursuing {id}"))
                    }
                    Err(e) => Err(e.to_string()),
                }
            }
        } else {
            Err(format!(
                "command kind {} is not for a multi-target estimator (select a track)",
                c.kind
            ))
        };
        self.inputs.answer(c, outcome)
    }

    /// The estimator's counters and the tracker's.
    pub fn counters(&self) -> (Counters, Tracks) {
        (self.inputs.counters, self.counters)
    }

    /// Counts a measurement found waiting on a coasting deadline (a lost wake-up).
    pub fn received_on_deadline(&mut self, n: u64) {
        self.inputs.counters.received_on_deadline += n;
    }

    /// Counts an estimate published while no consumer was subscribed.
    pub fn unread(&mut self) {
        self.inputs.counters.estimates_unread += 1;
    }
}

fn entry(t: &TrackReport, chosen: bool, approached: bool) -> TrackEntry {
    let mut e = TrackEntry {
        id: t.id.0,
        stage: match t.stage {
            Stage::Tentative => track_stage::TENTATIVE,
            Stage::Confirmed => track_stage::CONFIRMED,
        },
        motion: match t.motion {
            Motion::Undecided => track_motion::UNDECIDED,
            Motion::Static => track_motion::STATIC,
            Motion::Moving => track_motion::MOVING,
        },
        status: status_code(t.status),
        flags: 0,
        candidate: t.candidate.map_or(u32::MAX, |i| i as u32),
        started_ns: t.started_ns,
        confirmed_ns: t.confirmed_ns.unwrap_or(0),
        last_hit_ns: t.last_hit_ns,
        hits: t.hits,
        ..bytemuck::Zeroable::zeroed()
    };
    for (bit, on) in [
        (track_flags::CONVERGED, t.converged),
        (track_flags::CHOSEN, chosen),
        (track_flags::APPROACHED, approached),
        (track_flags::UPDATED, t.candidate.is_some()),
    ] {
        if on {
            e.flags |= bit;
        }
    }
    (e.position, e.velocity, e.sqrt_power, e.covariance) = state_fields(&t.state, &t.covariance);
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use emtrack_msgs::candidates::CandidateSpot;

    /// Two static lights, 6–7 m ahead; the lamp four times as bright as the emitter.
    const LIGHTS: [([f64; 3], f64); 2] = [([1.0, 11.0, 0.5], 1.0), ([-2.0, 12.0, 1.0], 4.0)];

    fn config() -> FusionConfig {
        toml::from_str(
            "[tracker]\ngate_probability = 0.999\n[tracker.init]\nvelocity_sigma = 0.5\n\
             prior = { range = { mean_m = 6.0, sigma_m = 3.0 } }",
        )
        .expect("valid")
    }

    fn section() -> MultiTargetSection {
        MultiTargetSection {
            select: SelectPolicy::Brightest,
            ..MultiTargetSection::default()
        }
    }

    /// The sensor weaving across at ≤ 1 m/s, looking along +y.
    fn sensor(t: f64) -> [f64; 3] {
        [2.0 * (0.5 * t).sin(), 5.0, 0.3 * (0.7 * t).sin()]
    }

    fn pose(seq: u64, stamp_ns: u64) -> SensorPose {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        SensorPose {
            version: VERSION,
            reserved: 0,
            seq,
            stamp_ns,
            position: sensor(stamp_ns as f64 * 1e-9),
            // Optical z = world y, x = x, y = −z.
            orientation_wxyz: [h, -h, 0.0, 0.0],
        }
    }

    /// Frame `k`'s list (both lights) and measurement (the lamp's, brightest).
    fn frame(k: u64) -> (CandidateList, Measurement) {
        let stamp = k * 20_000_000;
        let s = sensor(stamp as f64 * 1e-9);
        let mut list = CandidateList::empty(k, stamp, 0);
        for (i, (p, c)) in LIGHTS.iter().enumerate() {
            let d = [p[0] - s[0], p[1] - s[1], p[2] - s[2]];
            let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let strength = c * c / (r * r);
            list.push(CandidateSpot {
                bearing: [d[0] / r, -d[2] / r, d[1] / r],
                pixel: [100.0 * i as f64, 10.0],
                strength,
                strength_sigma: 0.01 * strength,
                flags: spot_flags::DETECTED | spot_flags::STRENGTH_VALID,
                ..CandidateSpot::zeroed()
            });
        }
        let m = Measurement {
            seq: k,
            frame_seq: k,
            flags: mf::DETECTED,
            ..Measurement::undetected(k, stamp)
        };
        (list, m)
    }

    fn feed(f: &mut MultiFusion, k: u64) -> MultiOutput {
        let (list, m) = frame(k);
        f.pose(&pose(2 * k, k * 20_000_000));
        f.pose(&pose(2 * k + 1, k * 20_000_000 + 5_000_000));
        f.candidates(&list);
        f.measurement(&m, 0)
    }

    #[test]
    fn every_light_is_a_track_the_brightest_is_chosen_and_every_candidate_is_fated() {
        let mut f = MultiFusion::new(&config(), &section(), "emtrack/cam0", 42).expect("valid");
        let mut out = None;
        for k in 0..400 {
            out = Some(feed(&mut f, k));
        }
        let out = out.expect("frames");
        let list = out.tracks;
        assert!(list.is_consistent());
        assert_eq!(list.count, 2, "{list:?}");
        assert!(
            list.tracks()
                .iter()
                .all(|t| t.stage == track_stage::CONFIRMED)
        );
        assert_eq!(emtrack_msgs::str_of(&list.source), "emtrack/cam0");
        assert_eq!(list.tracker_epoch_ns, 42);
        let chosen = list.chosen().expect("a chosen track");
        assert!(chosen.flags & track_flags::CHOSEN != 0);
        // The chosen track is the single estimate, on one of the lights (the brightest of
        // those converged when it was chosen, then kept while it lives), and each track sits
        // on a light of its own.
        let e = out.estimate;
        assert!(e.has(ef::HAS_STATE));
        assert_eq!(e.position, chosen.position);
        let distance =
            |p: &[f64; 3], q: &[f64; 3]| (0..3).map(|i| (p[i] - q[i]).powi(2)).sum::<f64>().sqrt();
        let nearest = |p: &[f64; 3]| {
            LIGHTS
                .iter()
                .map(|(l, _)| distance(p, l))
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("lights")
        };
        let on: Vec<usize> = list
            .tracks()
            .iter()
            .map(|t| {
                let (i, d) = nearest(&t.position);
                assert!(d < 0.05, "track {} is {d} m from light {i}", t.id);
                i
            })
            .collect();
        assert!(on.contains(&0) && on.contains(&1), "{on:?}");
        let (estimator, tracks) = f.counters();
        assert_eq!((estimator.measurements, estimator.estimates), (400, 400));
        assert_eq!(tracks.candidate_lists, 400);
        assert_eq!(tracks.candidates, 800);
        assert_eq!(tracks.fated(), tracks.candidates);
        assert_eq!((tracks.tracks_confirmed, tracks.selections), (2, 1));
    }

    #[test]
    fn before_a_track_can_be_chosen_the_brightest_confirmed_one_is_approached_never_intercepted() {
        let mut f = MultiFusion::new(&config(), &section(), "emtrack/cam0", 0).expect("valid");
        let mut approached = 0;
        for k in 0..400 {
            let out = feed(&mut f, k);
            let marked: Vec<&TrackEntry> = out
                .tracks
                .tracks()
                .iter()
                .filter(|t| t.flags & track_flags::APPROACHED != 0)
                .collect();
            if out.tracks.chosen != 0 {
                assert!(marked.is_empty(), "frame {k}: chosen and approached");
                continue;
            }
            let e = out.estimate;
            match marked.as_slice() {
                [] => assert!(!e.has(ef::HAS_STATE), "frame {k}: {e:?}"),
                [t] => {
                    approached += 1;
                    assert_eq!(t.stage, track_stage::CONFIRMED);
                    assert_eq!(e.position, t.position);
                    assert!(e.has(ef::HAS_STATE) && !e.has(ef::OBSERVABLE), "frame {k}");
                    assert_ne!(e.status, track_status::TRACKING, "frame {k}");
                }
                more => panic!("frame {k}: {} approached", more.len()),
            }
        }
        assert!(approached > 0, "no frame between confirmation and choice");
    }

    #[test]
    fn missing_and_bad_lists_are_counted_and_the_tracks_coast() {
        let mut f = MultiFusion::new(&config(), &section(), "emtrack/cam0", 0).expect("valid");
        for k in 0..50 {
            feed(&mut f, k);
        }
        // Frame 50: its list never comes.
        let (_, m) = frame(50);
        f.pose(&pose(100, 50 * 20_000_000));
        f.pose(&pose(101, 50 * 20_000_000 + 5_000_000));
        let out = f.measurement(&m, 0);
        assert_eq!(out.tracks.count, 2, "the tracks coast");
        assert!(
            out.tracks
                .tracks()
                .iter()
                .all(|t| t.flags & track_flags::UPDATED == 0)
        );
        // Frame 51: a list with a NaN is refused whole.
        let (mut list, m) = frame(51);
        list.spots[0].strength = f64::NAN;
        f.pose(&pose(102, 51 * 20_000_000));
        f.pose(&pose(103, 51 * 20_000_000 + 5_000_000));
        f.candidates(&list);
        f.measurement(&m, 0);
        let (_, tracks) = f.counters();
        assert_eq!((tracks.lists_missing, tracks.lists_refused), (2, 1));
        assert_eq!(tracks.candidate_lists, 50);
        assert_eq!(tracks.fated(), tracks.candidates);
    }

    #[test]
    fn an_operator_selects_a_confirmed_track_and_single_target_commands_are_refused() {
        let mut f = MultiFusion::new(&config(), &section(), "emtrack/cam0", 0).expect("valid");
        let mut last = None;
        for k in 0..400 {
            last = Some(feed(&mut f, k));
        }
        let list = last.expect("frames").tracks;
        let other = list
            .tracks()
            .iter()
            .find(|t| t.id != list.chosen)
            .expect("two tracks")
            .id;
        let command = |kind, value| TrackerCommand {
            version: VERSION,
            kind,
            id: 7,
            values: [value, 0.0, 0.0, 0.0],
        };
        assert_eq!(f.command(&command(command_kind::SELECT, 99.0)).applied, 0);
        assert_eq!(f.command(&command(command_kind::SELECT, 1.5)).applied, 0);
        assert_eq!(f.command(&command(command_kind::RESET, 0.0)).applied, 0);
        let ack = f.command(&command(command_kind::SELECT, f64::from(other)));
        assert_eq!(ack.applied, 1, "{}", emtrack_msgs::str_of(&ack.message));
        assert_eq!(feed(&mut f, 400).tracks.chosen, other);
        let (estimator, _) = f.counters();
        assert_eq!((estimator.commands, estimator.commands_refused), (1, 3));
    }

    #[test]
    fn a_section_beyond_the_message_is_refused() {
        let s = MultiTargetSection {
            max_tracks: TRACK_CAPACITY + 1,
            ..section()
        };
        let err = MultiFusion::new(&config(), &s, "x", 0)
            .err()
            .expect("refused");
        assert!(err.contains("max_tracks"), "{err}");
    }
}

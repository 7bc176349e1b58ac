//! The multi-target tracker: one [`Tracker`] per light, and the layer that decides which
//! candidate of a frame updates which track, which start a track, and which tracks end.
//!
//! One [`MultiTargetTracker::step`] per frame, in Stone Soup's order:
//! 1. **predict** every track to the frame's stamp;
//! 2. **hypothesise**: every (track, candidate) pair is tested with the track's predicted
//!    measurement ([`PredictedMeasurement`]): the bearing gate, and with a usable strength the
//!    full and strength gates. A pair the filter would update with its bearing only because the
//!    *strength* failed is not a hypothesis here: a lamp on the emitter's line of sight is
//!    refused by its strength, and must not steer the emitter's track;
//! 3. **associate** (global nearest neighbour): among the assignments of as many gated pairs as
//!    possible, the one with the least sum of `NIS + ln det S` (the generalized statistical
//!    distance: a wide tentative track does not take a candidate from a sharp confirmed one
//!    merely because its NIS is smaller), solved exactly (Kuhn–Munkres, [`crate::assign`]);
//! 4. **update** each track with its candidate, or let it coast;
//! 5. **initiate** a tentative track from each candidate no track took, unless the candidate
//!    lies in some track's gate (clutter beside a track, not a new light) or the tracker is
//!    full;
//! 6. **delete**: a tentative track that can no longer reach `confirm_hits` in its first
//!    `confirm_window` frames, or coasts beyond `tentative_max_coast_s`; a confirmed one that
//!    coasts beyond `confirmed_max_coast_s` or whose filter declares it lost (covariance
//!    beyond `max_position_sigma_m`).
//!
//! Every candidate ends with a [`Fate`] and every track with an [`EndCause`], both counted
//! ([`Counters`]). Track ids count up from 1 and are never reused in a tracker's life (a
//! restarted process starts again from 1: what is to make an id unique across vehicles and
//! restarts is the vehicle, the sensor and the tracker's start, carried beside it).
//!
//! The single-target tracker's strength lockout (a restart after a run of valid strengths its
//! gate refused) seldom fires here: a candidate whose strength fails is no hypothesis, so after
//! a long saturation stretch the emitter's candidates start a new track while the old one
//! coasts out (a break, counted by the metrics), where one track alone would restart in place.

use emtrack_core::filter::{
    Covariance, Degradation, Gate, Measurement, PredictedMeasurement, State, UpdateKind, VEL,
};
use emtrack_core::geometry::{Vec3, ns_from_seconds};
use emtrack_core::tracker::{Observation, TrackStatus, Tracker};
use serde::{Deserialize, Serialize};

use crate::assign::assign;
use crate::config::MultiTargetConfig;
use crate::error::{Error, Result};

/// A track's id: unique in a tracker's life, from 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TrackId(pub u32);

impl std::fmt::Display for TrackId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "T{}", self.0)
    }
}

/// One candidate spot of a frame, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// Its bearing and strength (`strength: None` when not usable, as from a saturated spot);
    /// stamp and sensor position those of the frame.
    pub measurement: Measurement,
    /// More pixels than a point source has (a glare, a lit window): never a track.
    pub extended: bool,
}

/// One frame's input.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Stamp, ns; not before the previous frame's.
    pub stamp_ns: u64,
    /// The sensor's position at the stamp, world frame.
    pub sensor_position: Vec3,
    /// Its candidates.
    pub candidates: &'a [Candidate],
    /// The front end saw nothing that could stand out (the sun in the lens): every track
    /// coasts and no track starts.
    pub blinded: bool,
}

/// What became of one candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "fate", content = "track")]
pub enum Fate {
    /// It updated this track.
    Associated(TrackId),
    /// It started this (tentative) track.
    Initiated(TrackId),
    /// An extended spot: clutter by its shape.
    Extended,
    /// Unassigned, but inside some track's gate: clutter beside a track.
    BesideTrack,
    /// Unassigned and outside every gate, but the tracker was full.
    TrackCapacity,
    /// Refused by its checks (NaN, a zero bearing, another frame's stamp or sensor position).
    Invalid,
    /// Part of a blinded frame.
    Blinded,
}

/// Where a track stands in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Started, not yet `confirm_hits` of `confirm_window`.
    Tentative,
    /// Confirmed: what outlets publish and a planner may pursue.
    Confirmed,
}

/// A track's motion, from its velocity and the velocity's covariance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// Its speed's 2σ interval holds `moving_speed_mps`.
    Undecided,
    /// Slower than `moving_speed_mps` by more than 2σ.
    Static,
    /// Faster than `moving_speed_mps` by more than 2σ.
    Moving,
}

/// Why a track ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EndCause {
    /// Tentative, and it could no longer reach `confirm_hits` in `confirm_window` frames.
    NotConfirmed,
    /// No candidate for longer than its stage's coasting time.
    Coasted,
    /// Its filter lost it: the position σ beyond `max_position_sigma_m`.
    Diverged,
    /// A prediction or update failed numerically; its state could not be trusted.
    Numerical,
}

/// Everything a tracker did, counted where it was done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Frames offered.
    pub frames: u64,
    /// Frames refused (stamp backwards, sensor position not finite).
    pub invalid_frames: u64,
    /// Blinded frames.
    pub blinded_frames: u64,
    /// Candidates offered (each ends in exactly one of the next seven).
    pub candidates: u64,
    /// … that updated a track.
    pub associated: u64,
    /// … that started a track.
    pub initiated: u64,
    /// … extended.
    pub extended: u64,
    /// … unassigned inside a track's gate.
    pub beside_track: u64,
    /// … unassigned with the tracker full.
    pub track_capacity: u64,
    /// … refused by their checks.
    pub invalid_candidates: u64,
    /// … of blinded frames.
    pub blinded_candidates: u64,
    /// Updates with bearing and strength.
    pub full_updates: u64,
    /// Updates with the bearing alone.
    pub bearing_only_updates: u64,
    /// Tracks started.
    pub tracks_started: u64,
    /// Tracks confirmed.
    pub tracks_confirmed: u64,
    /// Tracks ended, by cause.
    pub ended_not_confirmed: u64,
    /// See [`EndCause::Coasted`].
    pub ended_coasted: u64,
    /// See [`EndCause::Diverged`].
    pub ended_diverged: u64,
    /// See [`EndCause::Numerical`].
    pub ended_numerical: u64,
}

impl Counters {
    fn fate(&mut self, fate: Fate) {
        *match fate {
            Fate::Associated(_) => &mut self.associated,
            Fate::Initiated(_) => &mut self.initiated,
            Fate::Extended => &mut self.extended,
            Fate::BesideTrack => &mut self.beside_track,
            Fate::TrackCapacity => &mut self.track_capacity,
            Fate::Invalid => &mut self.invalid_candidates,
            Fate::Blinded => &mut self.blinded_candidates,
        } += 1;
    }

    fn end(&mut self, cause: EndCause) {
        *match cause {
            EndCause::NotConfirmed => &mut self.ended_not_confirmed,
            EndCause::Coasted => &mut self.ended_coasted,
            EndCause::Diverged => &mut self.ended_diverged,
            EndCause::Numerical => &mut self.ended_numerical,
        } += 1;
    }

    /// Candidates given a fate: the sum of the seven fate counters, which a correct tracker
    /// keeps equal to `candidates`.
    pub fn fated(&self) -> u64 {
        self.associated
            + self.initiated
            + self.extended
            + self.beside_track
            + self.track_capacity
            + self.invalid_candidates
            + self.blinded_candidates
    }

    /// Tracks alive: started less every ended one.
    pub fn tracks_alive(&self) -> u64 {
        self.tracks_started
            .saturating_sub(self.ended_not_confirmed)
            .saturating_sub(self.ended_coasted)
            .saturating_sub(self.ended_diverged)
            .saturating_sub(self.ended_numerical)
    }
}

/// Sums of runs: destructured, so that a new counter cannot be left out.
impl std::ops::AddAssign for Counters {
    fn add_assign(&mut self, other: Self) {
        let Counters {
            frames,
            invalid_frames,
            blinded_frames,
            candidates,
            associated,
            initiated,
            extended,
            beside_track,
            track_capacity,
            invalid_candidates,
            blinded_candidates,
            full_updates,
            bearing_only_updates,
            tracks_started,
            tracks_confirmed,
            ended_not_confirmed,
            ended_coasted,
            ended_diverged,
            ended_numerical,
        } = other;
        self.frames += frames;
        self.invalid_frames += invalid_frames;
        self.blinded_frames += blinded_frames;
        self.candidates += candidates;
        self.associated += associated;
        self.initiated += initiated;
        self.extended += extended;
        self.beside_track += beside_track;
        self.track_capacity += track_capacity;
        self.invalid_candidates += invalid_candidates;
        self.blinded_candidates += blinded_candidates;
        self.full_updates += full_updates;
        self.bearing_only_updates += bearing_only_updates;
        self.tracks_started += tracks_started;
        self.tracks_confirmed += tracks_confirmed;
        self.ended_not_confirmed += ended_not_confirmed;
        self.ended_coasted += ended_coasted;
        self.ended_diverged += ended_diverged;
        self.ended_numerical += ended_numerical;
    }
}

/// One live track after a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackReport {
    /// Its id.
    pub id: TrackId,
    /// Tentative or confirmed.
    pub stage: Stage,
    /// Static, moving or undecided.
    pub motion: Motion,
    /// Its filter's status.
    pub status: TrackStatus,
    /// Whether its filter converged once (position std below `converged_sigma_ratio` × range).
    pub converged: bool,
    /// Mean `[p, v, c]`.
    pub state: State,
    /// Its covariance.
    pub covariance: Covariance,
    /// Stamp of the frame that started it, ns.
    pub started_ns: u64,
    /// Stamp of the frame that confirmed it.
    pub confirmed_ns: Option<u64>,
    /// Stamp of its last candidate.
    pub last_hit_ns: u64,
    /// Candidates it was updated with (its first included).
    pub hits: u64,
    /// Whether this frame updated it, and with which candidate (index in the frame).
    pub candidate: Option<usize>,
}

impl TrackReport {
    /// Position of the mean.
    pub fn position(&self) -> Vec3 {
        self.state.fixed_rows::<3>(0).into_owned()
    }
}

/// What one frame did.
#[derive(Debug, Clone, Copy)]
pub struct StepOutput<'a> {
    /// The fate of each candidate, in the frame's order.
    pub fates: &'a [Fate],
    /// Every live track, in the order they started.
    pub tracks: &'a [TrackReport],
    /// Tracks that ended in this frame.
    pub ended: &'a [(TrackId, EndCause)],
}

#[derive(Debug)]
struct Track {
    id: TrackId,
    tracker: Tracker,
    stage: Stage,
    started_ns: u64,
    confirmed_ns: Option<u64>,
    last_hit_ns: u64,
    hits: u64,
    /// Bit k: whether the frame k frames ago brought a candidate (bit 0: this frame).
    history: u64,
    /// Frames of its life, the one that started it included.
    frames: u32,
    /// Its filter's status after the last frame.
    status: TrackStatus,
    /// The candidate (index in the frame) the last frame updated it with.
    candidate: Option<usize>,
}

/// Tracks every light of a scene. See the module's doc.
#[derive(Debug)]
pub struct MultiTargetTracker {
    config: MultiTargetConfig,
    gate: Gate,
    tracks: Vec<Track>,
    next_id: u32,
    last_stamp_ns: Option<u64>,
    counters: Counters,
    fates: Vec<Fate>,
    reports: Vec<TrackReport>,
    ended: Vec<(TrackId, EndCause)>,
    /// Per (track, candidate) pair of the current frame: the association cost, if a hypothesis.
    costs: Vec<Option<f64>>,
    /// The current frame's candidate bearings, normalized (zero for a refused candidate).
    units: Vec<Vec3>,
}

impl MultiTargetTracker {
    /// A tracker without tracks. Fails on an invalid configuration, naming the value.
    pub fn new(config: MultiTargetConfig) -> Result<Self> {
        let config = config.validated()?;
        Tracker::new(config.track)?;
        let gate = Gate::with_probability(config.track.gate_probability.unwrap_or(0.999))?;
        Ok(Self {
            config,
            gate,
            tracks: Vec::with_capacity(config.max_tracks),
            next_id: 1,
            last_stamp_ns: None,
            counters: Counters::default(),
            fates: Vec::new(),
            reports: Vec::with_capacity(config.max_tracks),
            ended: Vec::new(),
            costs: Vec::new(),
            units: Vec::new(),
        })
    }

    /// The configuration (after validation).
    pub fn config(&self) -> &MultiTargetConfig {
        &self.config
    }

    /// Counters so far.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Processes one frame. A refused frame (stamp backwards, non-finite sensor position) is an
    /// error, counted, and changes nothing else; a refused candidate is only its fate.
    pub fn step(&mut self, frame: &Frame<'_>) -> Result<StepOutput<'_>> {
        self.counters.frames += 1;
        if let Err(e) = self.check(frame) {
            self.counters.invalid_frames += 1;
            return Err(e);
        }
        self.last_stamp_ns = Some(frame.stamp_ns);
        self.fates.clear();
        self.ended.clear();
        self.classify_candidates(frame);
        self.predict(frame.stamp_ns);
        let rows = self.hypothesise(frame);
        let columns = frame.candidates.len();
        // Costs shifted to start at 0, and leaving a track without a candidate dearer than
        // the whole spread of any assignment's costs: one more pair always pays, so the
        // assignment takes as many gated pairs as it can, and among those the cheapest.
        let (best, worst) = self
            .costs
            .iter()
            .flatten()
            .fold((f64::MAX, f64::MIN), |(lo, hi), c| (lo.min(*c), hi.max(*c)));
        let unassigned = rows as f64 * (worst - best).max(0.0) + 1.0;
        let chosen = assign(columns, &vec![unassigned; rows], |i, j| {
            self.costs[i * columns + j].map(|c| c - best)
        });
        self.update(frame, &chosen);
        self.initiate(frame, rows, columns);
        self.report();
        Ok(StepOutput {
            fates: &self.fates,
            tracks: &self.reports,
            ended: &self.ended,
        })
    }

    fn check(&self, frame: &Frame<'_>) -> Result<()> {
        if let Some(last) = self.last_stamp_ns
            && frame.stamp_ns < last
        {
            return Err(Error::StampBackwards {
                stamp_ns: frame.stamp_ns,
                last_ns: last,
            });
        }
        if !frame.sensor_position.iter().all(|v| v.is_finite()) {
            return Err(Error::SensorNotFinite);
        }
        Ok(())
    }

    /// First fates: blinded, invalid and extended candidates take no part in the association
    /// (their fate is final); the others are marked `BesideTrack` until something better.
    fn classify_candidates(&mut self, frame: &Frame<'_>) {
        self.counters.candidates += frame.candidates.len() as u64;
        if frame.blinded {
            self.counters.blinded_frames += 1;
        }
        self.units.clear();
        for c in frame.candidates {
            let m = &c.measurement;
            self.units
                .push(m.bearing.try_normalize(0.0).unwrap_or_else(Vec3::zeros));
            let fate = if frame.blinded {
                Fate::Blinded
            } else if m.check().is_err()
                || m.stamp_ns != frame.stamp_ns
                || m.sensor_position != frame.sensor_position
            {
                Fate::Invalid
            } else if c.extended {
                Fate::Extended
            } else {
                Fate::BesideTrack
            };
            self.fates.push(fate);
        }
    }

    fn open(&self, j: usize) -> bool {
        self.fates[j] == Fate::BesideTrack
    }

    fn predict(&mut self, stamp_ns: u64) {
        let mut i = 0;
        while i < self.tracks.len() {
            if self.tracks[i].tracker.predict_to(stamp_ns).is_err()
                || self.tracks[i].tracker.belief().is_none()
            {
                self.end(i, EndCause::Numerical);
            } else {
                i += 1;
            }
        }
    }

    /// The cost of every (track, open candidate) pair that is a hypothesis, into
    /// `self.costs` (row-major, a row per track); returns the number of rows.
    fn hypothesise(&mut self, frame: &Frame<'_>) -> usize {
        let columns = frame.candidates.len();
        self.costs.clear();
        self.costs.resize(self.tracks.len() * columns, None);
        let with_strength = self.config.track.filter.uses_strength();
        let mut i = 0;
        while i < self.tracks.len() {
            let predicted = self.tracks[i].tracker.belief().map(|(x, p, _)| {
                PredictedMeasurement::new(
                    &x,
                    &p,
                    &frame.sensor_position,
                    &self.config.track.noise,
                    with_strength,
                )
            });
            match predicted {
                Some(Ok(pm)) => {
                    let g = pm.line_of_sight();
                    // The chord of the largest angle the bearing gate can pass (exact at any
                    // angle; a cosine rounds to 1 below about 1e-8 rad).
                    let half = 0.5 * pm.max_bearing_angle(&self.gate).min(std::f64::consts::PI);
                    let chord2 = (2.0 * half.sin()).powi(2);
                    for (j, c) in frame.candidates.iter().enumerate() {
                        // Outside the bearing gate by the angle alone: most of a cluttered frame.
                        if !self.open(j) || (self.units[j] - g).norm_squared() > chord2 {
                            continue;
                        }
                        self.costs[i * columns + j] = pm
                            .assess(&c.measurement, Some(&self.gate))
                            .ok()
                            .filter(|a| {
                                a.kind != UpdateKind::Rejected
                                    && a.degradation != Some(Degradation::StrengthGated)
                                    && a.cost.is_finite()
                            })
                            .map(|a| a.cost);
                    }
                    i += 1;
                }
                _ => self.end(i, EndCause::Numerical),
            }
        }
        self.costs.truncate(i * columns);
        i
    }

    fn update(&mut self, frame: &Frame<'_>, chosen: &[Option<usize>]) {
        let window_mask = low_bits(self.config.confirm_window);
        let (m, n) = (self.config.confirm_hits, self.config.confirm_window);
        let tentative_ns = ns_from_seconds(self.config.tentative_max_coast_s);
        let confirmed_ns = ns_from_seconds(self.config.confirmed_max_coast_s);
        // Rows of `chosen` are the tracks as they stood after `predict`; removal comes last.
        let mut ends: Vec<(usize, EndCause)> = Vec::new();
        for (i, track) in self.tracks.iter_mut().enumerate() {
            let candidate = chosen.get(i).copied().flatten();
            let obs = match candidate {
                Some(j) => Observation::Detected(frame.candidates[j].measurement),
                None => Observation::Missed {
                    stamp_ns: frame.stamp_ns,
                    sensor_position: frame.sensor_position,
                },
            };
            let out = match track.tracker.process(&obs) {
                Ok(out) => out,
                Err(_) => {
                    ends.push((i, EndCause::Numerical));
                    continue;
                }
            };
            let fused = out.update.filter(|u| u.kind != UpdateKind::Rejected);
            if let (Some(_), Some(u)) = (candidate, fused) {
                match u.kind {
                    UpdateKind::Full => self.counters.full_updates += 1,
                    _ => self.counters.bearing_only_updates += 1,
                }
            }
            // A track its filter restarted from the candidate (a strength lockout) took it too.
            let hit = candidate.is_some() && (fused.is_some() || out.initialized);
            if let (Some(j), true) = (candidate, hit) {
                self.fates[j] = Fate::Associated(track.id);
            }
            track.status = out.status;
            track.candidate = candidate.filter(|_| hit);
            track.history = (track.history << 1) | u64::from(hit);
            track.frames = track.frames.saturating_add(1);
            if hit {
                track.hits += 1;
                track.last_hit_ns = frame.stamp_ns;
            }
            let coast = frame.stamp_ns.saturating_sub(track.last_hit_ns);
            let cause = match track.stage {
                _ if out.status == TrackStatus::Lost => Some(if coast > confirmed_ns {
                    EndCause::Coasted
                } else {
                    EndCause::Diverged
                }),
                Stage::Tentative => {
                    let recent = (track.history & window_mask).count_ones();
                    if recent >= m {
                        track.stage = Stage::Confirmed;
                        track.confirmed_ns = Some(frame.stamp_ns);
                        self.counters.tracks_confirmed += 1;
                        None
                    } else if coast > tentative_ns {
                        Some(EndCause::Coasted)
                    } else if track
                        .hits
                        .saturating_add(u64::from(n.saturating_sub(track.frames)))
                        < u64::from(m)
                    {
                        Some(EndCause::NotConfirmed)
                    } else {
                        None
                    }
                }
                Stage::Confirmed => (coast > confirmed_ns).then_some(EndCause::Coasted),
            };
            if let Some(cause) = cause {
                ends.push((i, cause));
            }
        }
        for (i, cause) in ends.into_iter().rev() {
            self.end(i, cause);
        }
    }

    /// Starts a track from each open candidate no track's gate holds (a candidate a track
    /// took is in that track's gate: it has a cost in `rows` rows of `self.costs`).
    fn initiate(&mut self, frame: &Frame<'_>, rows: usize, columns: usize) {
        for j in 0..columns {
            if !self.open(j) {
                continue;
            }
            if (0..rows).any(|i| self.costs[i * columns + j].is_some()) {
                continue; // stays BesideTrack
            }
            if self.tracks.len() >= self.config.max_tracks {
                self.fates[j] = Fate::TrackCapacity;
                continue;
            }
            // The configuration was checked in `new`; the candidate by its fate.
            let started = Tracker::new(self.config.track).and_then(|mut tracker| {
                let first =
                    tracker.process(&Observation::Detected(frame.candidates[j].measurement))?;
                Ok((tracker, first))
            });
            let Ok((tracker, first)) = started else {
                self.fates[j] = Fate::Invalid;
                continue;
            };
            // Ids are never reused: after 2^32 − 1 tracks (decades of clutter) none starts.
            let Some(next) = self.next_id.checked_add(1) else {
                self.fates[j] = Fate::TrackCapacity;
                continue;
            };
            let id = TrackId(self.next_id);
            self.next_id = next;
            self.counters.tracks_started += 1;
            self.fates[j] = Fate::Initiated(id);
            let stage = if self.config.confirm_hits == 1 {
                self.counters.tracks_confirmed += 1;
                Stage::Confirmed
            } else {
                Stage::Tentative
            };
            self.tracks.push(Track {
                id,
                tracker,
                stage,
                started_ns: frame.stamp_ns,
                confirmed_ns: (stage == Stage::Confirmed).then_some(frame.stamp_ns),
                last_hit_ns: frame.stamp_ns,
                hits: 1,
                history: 1,
                frames: 1,
                status: first.status,
                candidate: Some(j),
            });
        }
        for fate in &self.fates {
            self.counters.fate(*fate);
        }
    }

    fn report(&mut self) {
        self.reports.clear();
        let speed = self.config.moving_speed_mps;
        for t in &self.tracks {
            let Some((state, covariance, _)) = t.tracker.belief() else {
                continue;
            };
            self.reports.push(TrackReport {
                id: t.id,
                stage: t.stage,
                motion: motion(&state, &covariance, speed),
                status: t.status,
                converged: t.tracker.converged(),
                state,
                covariance,
                started_ns: t.started_ns,
                confirmed_ns: t.confirmed_ns,
                last_hit_ns: t.last_hit_ns,
                hits: t.hits,
                candidate: t.candidate,
            });
        }
    }

    fn end(&mut self, i: usize, cause: EndCause) {
        let track = self.tracks.remove(i);
        self.counters.end(cause);
        self.ended.push((track.id, cause));
    }
}

/// The `n` low bits set.
fn low_bits(n: u32) -> u64 {
    if n >= 64 { u64::MAX } else { (1u64 << n) - 1 }
}

/// Static, moving or undecided: the speed against `speed` with twice the speed's σ (the square
/// root of the velocity covariance's trace, an upper bound on the σ of any direction).
pub fn motion(state: &State, covariance: &Covariance, speed: f64) -> Motion {
    let v = state.fixed_rows::<3>(VEL).norm();
    let sigma = covariance
        .fixed_view::<3, 3>(VEL, VEL)
        .trace()
        .max(0.0)
        .sqrt();
    if v - 2.0 * sigma > speed {
        Motion::Moving
    } else if v + 2.0 * sigma < speed {
        Motion::Static
    } else {
        Motion::Undecided
    }
}

#[cfg(test)]
mod tests;

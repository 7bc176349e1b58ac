//! The one interface the estimator process drives, whichever stage its configuration asks for:
//! one target ([`Fusion`]) or every light ([`MultiFusion`]). The process's ports and loop are
//! the same for both; only what a measurement makes differs (a multi-target stage also makes
//! the list of every track).

use emtrack_msgs::candidates::CandidateList;
use emtrack_msgs::counters::estimator::{Estimator as Counters, Tracks};
use emtrack_msgs::tracks::TrackList;
use emtrack_msgs::{CommandAck, Estimate, EstimatorInput, Measurement, SensorPose, TrackerCommand};

use crate::{Fusion, MultiFusion, MultiOutput};

/// What one measurement (or one coast) made: the estimate, and every track from a
/// multi-target stage.
pub type Answer = (Estimate, Option<TrackList>);

/// A fusion stage as the estimator process drives it.
pub trait Stage {
    /// Adds a sensor pose; a bad one is counted and dropped.
    fn pose(&mut self, p: &SensorPose);
    /// A frame's candidate list (published before its measurement); a single-target stage has
    /// no use for it.
    fn candidates(&mut self, _list: &CandidateList) {}
    /// What answers one measurement.
    fn measurement(&mut self, m: &Measurement, received_ns: u64) -> Answer;
    /// What coasts the track(s) when measurements have stopped, if there is a track.
    fn coast(&mut self, now_ns: u64) -> Option<Answer>;
    /// An operator's command (authenticated by the gateway).
    fn command(&mut self, c: &TrackerCommand) -> CommandAck;
    /// What `estimate` was made from.
    fn input(&self, estimate: &Estimate, measurement: Option<&Measurement>) -> EstimatorInput;
    /// Counts an estimate published while no consumer was subscribed.
    fn unread(&mut self);
    /// Counts measurements found waiting on a coasting deadline (a lost wake-up).
    fn received_on_deadline(&mut self, n: u64);
    /// The estimator's counters.
    fn counters(&self) -> Counters;
    /// The multi-target tracker's counters, for a stage that has one.
    fn track_counters(&self) -> Option<Tracks> {
        None
    }
}

impl Stage for Fusion {
    fn pose(&mut self, p: &SensorPose) {
        Fusion::pose(self, p);
    }
    fn measurement(&mut self, m: &Measurement, received_ns: u64) -> Answer {
        (Fusion::measurement(self, m, received_ns), None)
    }
    fn coast(&mut self, now_ns: u64) -> Option<Answer> {
        Fusion::coast(self, now_ns).map(|e| (e, None))
    }
    fn command(&mut self, c: &TrackerCommand) -> CommandAck {
        Fusion::command(self, c)
    }
    fn input(&self, estimate: &Estimate, measurement: Option<&Measurement>) -> EstimatorInput {
        Fusion::input(self, estimate, measurement)
    }
    fn unread(&mut self) {
        Fusion::unread(self);
    }
    fn received_on_deadline(&mut self, n: u64) {
        Fusion::received_on_deadline(self, n);
    }
    fn counters(&self) -> Counters {
        Fusion::counters(self)
    }
}

fn answer(out: MultiOutput) -> Answer {
    (out.estimate, Some(out.tracks))
}

impl Stage for MultiFusion {
    fn pose(&mut self, p: &SensorPose) {
        MultiFusion::pose(self, p);
    }
    fn candidates(&mut self, list: &CandidateList) {
        MultiFusion::candidates(self, list);
    }
    fn measurement(&mut self, m: &Measurement, received_ns: u64) -> Answer {
        answer(MultiFusion::measurement(self, m, received_ns))
    }
    fn coast(&mut self, now_ns: u64) -> Option<Answer> {
        MultiFusion::coast(self, now_ns).map(answer)
    }
    fn command(&mut self, c: &TrackerCommand) -> CommandAck {
        MultiFusion::command(self, c)
    }
    fn input(&self, estimate: &Estimate, measurement: Option<&Measurement>) -> EstimatorInput {
        MultiFusion::input(self, estimate, measurement)
    }
    fn unread(&mut self) {
        MultiFusion::unread(self);
    }
    fn received_on_deadline(&mut self, n: u64) {
        MultiFusion::received_on_deadline(self, n);
    }
    fn counters(&self) -> Counters {
        MultiFusion::counters(self).0
    }
    fn track_counters(&self) -> Option<Tracks> {
        Some(MultiFusion::counters(self).1)
    }
}

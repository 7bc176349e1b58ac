//! What the launcher observes of a run, beside it: the estimates' error against the truth (for
//! scoring only: no process sees the truth), the progress line, how fast tracking resumed after a
//! restart, and what its own samplers lost. It is an observer: nothing here counts the pipeline's
//! frames (that is `accounting`, from the processes' own counts).

use std::collections::{HashMap, VecDeque};

use emtrack_msgs::SequenceGaps;
use emtrack_msgs::{
    Estimate, Measurement, Truth, estimate_flags as ef, measurement_flags as mf, track_status,
};
use serde::Serialize;

/// Truth samples kept for matching estimates to frames (40 s at 50 Hz).
const TRUTH_KEPT: usize = 2048;

/// What the launcher's own samplers lost (their buffers overflowed while it was busy).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ObserverLosses {
    /// Measurements the launcher missed.
    pub measurements_missed: u64,
    /// Estimates the launcher missed.
    pub estimates_missed: u64,
    /// Truth samples the launcher missed.
    pub truth_missed: u64,
}

#[derive(Debug)]
/// The launcher's scoring of a run: what its samplers saw of the measurements, estimates and
/// truth, the errors against the truth, and the resumption after restarts.
pub struct Scoreboard {
    truth: FrameWindow<Truth>,
    /// What each of the launcher's samplers missed (it subscribes before anything starts).
    truth_gaps: SequenceGaps,
    measurement_gaps: SequenceGaps,
    estimate_gaps: SequenceGaps,
    /// Measurements seen.
    pub measurements: u64,
    /// Of which with a valid strength.
    pub strength_valid: u64,
    /// Estimates seen.
    pub estimates: u64,
    /// Of which with a state.
    pub estimates_with_state: u64,
    /// Estimates seen since the last restart of any process.
    pub estimates_since_mark: u64,
    /// `(stamp, position error)` of every estimate that has a state and a matching truth.
    pub errors: Vec<(u64, f64)>,
    /// The last estimate's track status.
    pub last_status: Option<u32>,
    /// The last estimate's observability figure.
    pub last_observability: f64,
    /// Measurements and detections since the last progress line.
    window: (u64, u64),
    /// Restarted processes awaiting their first measurement-answering estimate: `(name,
    /// restart CLOCK_MONOTONIC ns)`.
    awaiting_resume: Vec<(String, u64)>,
    /// Restart → first estimate answering a measurement published after it, s, by process.
    pub resumed: Vec<(String, f64)>,
}

impl Default for Scoreboard {
    fn default() -> Self {
        Self {
            truth: FrameWindow::new(TRUTH_KEPT),
            truth_gaps: SequenceGaps::new(true),
            measurement_gaps: SequenceGaps::new(true),
            estimate_gaps: SequenceGaps::new(true),
            measurements: 0,
            strength_valid: 0,
            estimates: 0,
            estimates_with_state: 0,
            estimates_since_mark: 0,
            errors: Vec::new(),
            last_status: None,
            last_observability: 0.0,
            window: (0, 0),
            awaiting_resume: Vec::new(),
            resumed: Vec::new(),
        }
    }
}

/// The last `capacity` items of a stream keyed by frame `seq` (truths kept until what answers
/// their frame comes), and the newest seq seen.
#[derive(Debug)]
pub(crate) struct FrameWindow<T> {
    items: HashMap<u64, T>,
    order: VecDeque<u64>,
    capacity: usize,
    newest: Option<u64>,
}

impl<T> FrameWindow<T> {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            items: HashMap::new(),
            order: VecDeque::new(),
            capacity,
            newest: None,
        }
    }

    /// Keeps `item` of frame `seq`, forgetting the oldest beyond the capacity.
    pub(crate) fn insert(&mut self, seq: u64, item: T) {
        if self.items.insert(seq, item).is_none() {
            self.order.push_back(seq);
        }
        while self.order.len() > self.capacity {
            if let Some(old) = self.order.pop_front() {
                self.items.remove(&old);
            }
        }
        self.newest = Some(self.newest.map_or(seq, |n| n.max(seq)));
    }

    pub(crate) fn get(&self, seq: u64) -> Option<&T> {
        self.items.get(&seq)
    }

    /// The highest seq inserted so far.
    pub(crate) fn newest(&self) -> Option<u64> {
        self.newest
    }
}

/// The word of a track status code.
pub fn status_name(code: u32) -> &'static str {
    match code {
        track_status::LOST => "lost",
        track_status::INITIALIZING => "initializing",
        track_status::TRACKING => "tracking",
        track_status::COASTING => "coasting",
        _ => "?",
    }
}

impl Scoreboard {
    /// Takes a frame's truth.
    pub fn truth(&mut self, t: &Truth) {
        self.truth_gaps.see(t.frame_seq);
        self.truth.insert(t.frame_seq, *t);
    }

    /// Takes a measurement.
    pub fn measurement(&mut self, m: &Measurement) {
        self.measurement_gaps.see(m.seq);
        self.measurements += 1;
        self.window.0 += 1;
        if m.has(mf::DETECTED) {
            self.window.1 += 1;
        }
        if m.has(mf::STRENGTH_VALID) {
            self.strength_valid += 1;
        }
    }

    /// Scores an estimate; returns the processes whose restart it shows resumed, with the
    /// time from the restart.
    pub fn estimate(&mut self, e: &Estimate) -> Vec<(String, f64)> {
        self.estimate_gaps.see(e.seq);
        self.estimates += 1;
        self.estimates_since_mark += 1;
        self.last_status = Some(e.status);
        self.last_observability = e.observability;
        let mut resumed = Vec::new();
        // Tracking resumed after a restart: the first estimate answering a measurement,
        // published after the restarted process was started.
        if e.measurement_seq != u64::MAX {
            self.awaiting_resume.retain(|(name, since)| {
                if e.publish_ns < *since {
                    return true;
                }
                resumed.push((name.clone(), (e.publish_ns - since) as f64 / 1e9));
                false
            });
            self.resumed.extend(resumed.iter().cloned());
        }
        if !e.has(ef::HAS_STATE) {
            return resumed;
        }
        self.estimates_with_state += 1;
        if let Some(t) = self.truth.get(e.measurement_seq) {
            let err = (0..3)
                .map(|i| (e.position[i] - t.emitter_position[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            self.errors.push((e.stamp_ns, err));
        }
        resumed
    }

    /// Process `name` was restarted at `now_ns` (CLOCK_MONOTONIC): restarts the count of
    /// estimates and times the resumption.
    pub fn restarted(&mut self, name: &str, now_ns: u64) {
        self.estimates_since_mark = 0;
        self.awaiting_resume.retain(|(n, _)| n != name);
        self.awaiting_resume.push((name.to_owned(), now_ns));
    }

    /// The longest resumption of process `name`, s.
    pub fn resume_s(&self, name: &str) -> Option<f64> {
        self.resumed
            .iter()
            .filter(|(n, _)| n == name)
            .map(|(_, s)| *s)
            .reduce(f64::max)
    }

    /// The last scored estimate's error, m.
    pub fn final_error(&self) -> Option<f64> {
        self.errors.last().map(|e| e.1)
    }

    /// RMSE of the errors stamped in the second half of the scored span.
    pub fn rmse_last_half(&self) -> Option<f64> {
        emtrack_core::stats::rmse_last_half(&self.errors)
    }

    /// Detection rate since the last call (for the progress line).
    pub fn take_window(&mut self) -> Option<f64> {
        let (m, d) = std::mem::take(&mut self.window);
        (m > 0).then(|| d as f64 / m as f64)
    }

    /// What the launcher's samplers missed.
    pub fn observer_losses(&self) -> ObserverLosses {
        ObserverLosses {
            measurements_missed: self.measurement_gaps.missed(),
            estimates_missed: self.estimate_gaps.missed(),
            truth_missed: self.truth_gaps.missed(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measured(seq: u64) -> Measurement {
        Measurement {
            seq,
            ..Measurement::undetected(seq, seq)
        }
    }

    #[test]
    fn the_observer_counts_what_its_own_samplers_missed() {
        let mut board = Scoreboard::default();
        // The detector's measurements 0..=9 with 4 never read by the launcher; then a restarted
        // detector counting from 0 again: no gap across the restart.
        (0..10)
            .filter(|s| *s != 4)
            .for_each(|s| board.measurement(&measured(s)));
        (0..6).for_each(|s| board.measurement(&measured(s)));
        assert_eq!(board.measurements, 15);
        assert_eq!(board.observer_losses().measurements_missed, 1);
    }
}

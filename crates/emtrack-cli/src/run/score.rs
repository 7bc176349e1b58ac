//! What the launcher observes of a run: every measurement and estimate, the truth, and the
//! error of the estimates against the truth (for scoring only: no process sees the truth).

use std::collections::{HashMap, VecDeque};

use emtrack_msgs::{
    Estimate, Measurement, Truth, estimate_flags as ef, measurement_flags as mf, track_status,
};

/// Truth samples kept for matching estimates to frames (40 s at 50 Hz).
const TRUTH_KEPT: usize = 2048;

#[derive(Debug, Default)]
pub struct Scoreboard {
    truth: HashMap<u64, Truth>,
    truth_order: VecDeque<u64>,
    last_measured: Option<u64>,
    first_measured: Option<u64>,
    /// Frames of the camera's earlier incarnations (a restarted camera counts from 0 again):
    /// up to the last one measured, since a killed camera reports no final count.
    pub earlier_frames: u64,
    /// Of which never measured (before the first measured one, and gaps).
    earlier_dropped: u64,
    pub measurements: u64,
    pub detections: u64,
    pub strength_valid: u64,
    pub rejected_frames: u64,
    pub measurement_gaps: u64,
    pub duplicate_measurements: u64,
    pub estimates: u64,
    pub estimates_with_state: u64,
    pub estimates_since_mark: u64,
    /// `(stamp, position error)` of every estimate that has a state and a matching truth.
    pub errors: Vec<(u64, f64)>,
    pub last_status: Option<u32>,
    pub last_observability: f64,
    /// Measurements and detections since the last progress line.
    window: (u64, u64),
}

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
    pub fn truth(&mut self, t: &Truth) {
        if self.truth.insert(t.frame_seq, *t).is_none() {
            self.truth_order.push_back(t.frame_seq);
        }
        while self.truth_order.len() > TRUTH_KEPT {
            if let Some(old) = self.truth_order.pop_front() {
                self.truth.remove(&old);
            }
        }
    }

    pub fn measurement(&mut self, m: &Measurement) {
        self.measurements += 1;
        self.window.0 += 1;
        if m.has(mf::DETECTED) {
            self.detections += 1;
            self.window.1 += 1;
        }
        if m.has(mf::STRENGTH_VALID) {
            self.strength_valid += 1;
        }
        if m.has(mf::FRAME_REJECTED) {
            self.rejected_frames += 1;
        }
        match self.last_measured {
            None => self.first_measured = Some(m.frame_seq),
            Some(last) if m.frame_seq > last => self.measurement_gaps += m.frame_seq - last - 1,
            Some(last) if m.frame_seq == last => self.duplicate_measurements += 1,
            // The camera restarted and counts from 0 again: close its earlier incarnation.
            Some(last) => {
                self.earlier_frames += last + 1;
                self.earlier_dropped += self.first_measured.unwrap_or(0) + self.measurement_gaps;
                self.measurement_gaps = 0;
                self.first_measured = Some(m.frame_seq);
            }
        }
        self.last_measured = Some(m.frame_seq);
    }

    pub fn estimate(&mut self, e: &Estimate) {
        self.estimates += 1;
        self.estimates_since_mark += 1;
        self.last_status = Some(e.status);
        self.last_observability = e.observability;
        if !e.has(ef::HAS_STATE) {
            return;
        }
        self.estimates_with_state += 1;
        if let Some(t) = self.truth.get(&e.measurement_seq) {
            let err = (0..3)
                .map(|i| (e.position[i] - t.emitter_position[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            self.errors.push((e.stamp_ns, err));
        }
    }

    /// Restarts the count of estimates (a process was restarted).
    pub fn mark(&mut self) {
        self.estimates_since_mark = 0;
    }

    /// Frames that were never measured, given how many the camera's current incarnation sent:
    /// gaps between measured sequence numbers, before the first and after the last, plus those
    /// of its earlier incarnations.
    pub fn frames_dropped(&self, frames: u64) -> u64 {
        let lead = self
            .first_measured
            .unwrap_or(frames.min(1).saturating_sub(1));
        let trail = match self.last_measured {
            Some(last) => frames.saturating_sub(last + 1),
            None => frames,
        };
        self.earlier_dropped + lead + self.measurement_gaps + trail
    }

    pub fn final_error(&self) -> Option<f64> {
        self.errors.last().map(|e| e.1)
    }

    /// RMSE of the errors stamped in the second half of the scored span.
    pub fn rmse_last_half(&self) -> Option<f64> {
        let (first, last) = (self.errors.first()?.0, self.errors.last()?.0);
        let mid = first + (last - first) / 2;
        let tail: Vec<f64> = self
            .errors
            .iter()
            .filter(|(t, _)| *t >= mid)
            .map(|e| e.1)
            .collect();
        (!tail.is_empty())
            .then(|| (tail.iter().map(|e| e * e).sum::<f64>() / tail.len() as f64).sqrt())
    }

    /// Detection rate since the last call (for the progress line).
    pub fn take_window(&mut self) -> Option<f64> {
        let (m, d) = std::mem::take(&mut self.window);
        (m > 0).then(|| d as f64 / m as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measured(seq: u64) -> Measurement {
        Measurement::undetected(seq, seq)
    }

    #[test]
    fn frames_are_accounted_across_a_camera_restart() {
        let mut board = Scoreboard::default();
        // First camera: frames 0..=9 with frame 4 lost; killed after frame 9.
        (0..10)
            .filter(|s| *s != 4)
            .for_each(|s| board.measurement(&measured(s)));
        // Its replacement counts from 0: frames 0..=5 measured, 6 sent and never measured.
        (0..6).for_each(|s| board.measurement(&measured(s)));
        assert_eq!(board.earlier_frames, 10);
        assert_eq!(board.measurements, 15);
        let frames = board.earlier_frames + 7;
        assert_eq!(board.frames_dropped(7), 2);
        assert_eq!(board.measurements + board.frames_dropped(7), frames);
    }
}

//! What the launcher observes of a multi-target run: every track list scored against the
//! simulator's truth of every light (GOSPA and its parts, swaps, breaks, false tracks, the time
//! to a track), whether the pursued track is the scene's emitter, and each light's final error.
//! For scoring only: no process sees the truth. The counts of what the tracker did (a fate for
//! every candidate) are the estimator's own, read from its board by the summary.

use std::collections::VecDeque;

use emtrack_core::geometry::Vec3;
use emtrack_msgs::SequenceGaps;
use emtrack_msgs::counters::estimator::Tracks;
use emtrack_msgs::tracks::{SceneTruth, TrackList, track_stage};
use emtrack_multitarget::TrackId;
use emtrack_multitarget::metrics::{GospaConfig, Score, Scorer};

use crate::score::FrameWindow;
use serde::Serialize;

/// Scene truths kept for matching (frames: 10 s at 50 Hz).
const KEPT: usize = 512;

/// Track lists kept waiting for their truth: the launcher drains the truths and then the lists,
/// and a frame's truth and list can both arrive between the two drains.
const WAITING: usize = 64;

/// The scoring of a multi-target run.
#[derive(Debug)]
pub struct TrackScoreboard {
    truth: FrameWindow<SceneTruth>,
    /// Lists whose truth has not come yet, oldest first.
    waiting: VecDeque<TrackList>,
    scorer: Option<Scorer>,
    names: Vec<String>,
    list_gaps: SequenceGaps,
    truth_gaps: SequenceGaps,
    lists: u64,
    /// Lists published while measurements had stopped: they answer no frame.
    coasted: u64,
    inconsistent: u64,
    unmatched: u64,
    /// Frames with a chosen track, and of which the chosen track was assigned to the pursued
    /// light.
    chosen: (u64, u64),
    /// Each light's error from its assigned track at the last scored frame.
    last_errors: Vec<Option<f64>>,
    /// Confirmed track ids seen, in order of first sight.
    confirmed: Vec<u32>,
}

impl Default for TrackScoreboard {
    fn default() -> Self {
        Self {
            truth: FrameWindow::new(KEPT),
            waiting: VecDeque::new(),
            scorer: None,
            names: Vec::new(),
            list_gaps: SequenceGaps::new(true),
            truth_gaps: SequenceGaps::new(true),
            lists: 0,
            coasted: 0,
            inconsistent: 0,
            unmatched: 0,
            chosen: (0, 0),
            last_errors: Vec::new(),
            confirmed: Vec::new(),
        }
    }
}

/// One light's figures.
#[derive(Debug, Clone, Serialize)]
pub struct LightScore {
    /// Its name in the scene.
    pub name: String,
    /// Whether the scene pursues it.
    pub pursued: bool,
    /// Distance from its assigned track at the last scored frame, m (`null`: no track then).
    pub final_error_m: Option<f64>,
    /// From its first frame in view to its first confirmed track, s (`null`: never).
    pub time_to_track_s: Option<f64>,
}

/// The multi-target part of a run's summary.
#[derive(Debug, Clone, Serialize)]
pub struct MultiTargetSummary {
    /// The estimator's own counts: candidate lists, every candidate's fate, every track's end.
    pub counts: Tracks,
    /// Every candidate the estimator was offered ended with a fate it counted.
    pub every_candidate_fated: bool,
    /// Track lists the launcher scored against the truth.
    pub lists_scored: u64,
    /// Track lists it missed (gaps in their `seq`), inconsistent ones, and ones without a
    /// matching truth.
    pub lists_missed: u64,
    /// See `lists_missed`.
    pub lists_inconsistent: u64,
    /// See `lists_missed`.
    pub lists_without_truth: u64,
    /// Lists published while measurements had stopped (coasts): not scored, they answer no
    /// frame.
    pub lists_coasted: u64,
    /// Truths it missed.
    pub truth_missed: u64,
    /// GOSPA (α = 2, c = 2 m, p = 1) over the scored frames and its parts, swaps, breaks,
    /// false tracks.
    pub score: Option<Score>,
    /// Every light of the scene.
    pub lights: Vec<LightScore>,
    /// Frames with a chosen track.
    pub chosen_frames: u64,
    /// Of which the chosen track was the pursued light's (`null` without a chosen frame).
    pub chosen_is_pursued: Option<f64>,
    /// Ids of every confirmed track seen, in order.
    pub confirmed_ids: Vec<u32>,
}

impl TrackScoreboard {
    /// Takes a frame's scene truth.
    pub fn truth(&mut self, t: &SceneTruth) {
        self.truth_gaps.see(t.frame_seq);
        if self.names.is_empty() {
            self.names = t
                .lights()
                .iter()
                .map(|l| emtrack_msgs::str_of(&l.name))
                .collect();
        }
        self.truth.insert(t.frame_seq, *t);
        self.score_waiting(false);
    }

    /// Takes one track list: scored against its frame's truth once that has come.
    pub fn tracks(&mut self, list: &TrackList) {
        self.list_gaps.see(list.seq);
        self.lists += 1;
        if !list.is_consistent() {
            self.inconsistent += 1;
            return;
        }
        // A coast (measurements stopped: a stalled detector) answers no frame: no truth to
        // score it against.
        if list.frame_seq == u64::MAX {
            self.coasted += 1;
            return;
        }
        // Its truth came already (the usual case): scored at once, never copied.
        if self.waiting.is_empty()
            && let Some(truth) = self.truth.get(list.frame_seq).copied()
        {
            self.score(list, &truth);
            return;
        }
        if self.waiting.len() == WAITING {
            self.waiting.pop_front();
            self.unmatched += 1;
        }
        self.waiting.push_back(*list);
        self.score_waiting(false);
    }

    /// Scores the waiting lists, oldest first, whose truth has come; a list whose truth can no
    /// longer come (a later frame's came, or `all` at the end) is counted without truth.
    fn score_waiting(&mut self, all: bool) {
        while let Some(front) = self.waiting.front() {
            let frame = front.frame_seq;
            let truth = self.truth.get(frame).copied();
            let hopeless = all || self.truth.newest().is_some_and(|n| n > frame);
            if truth.is_none() && !hopeless {
                break;
            }
            let Some(list) = self.waiting.pop_front() else {
                break;
            };
            match truth {
                Some(truth) => self.score(&list, &truth),
                None => self.unmatched += 1,
            }
        }
    }

    fn score(&mut self, list: &TrackList, truth: &SceneTruth) {
        let lights = truth.lights();
        if self.scorer.is_none() {
            self.scorer = Scorer::new(lights.len(), GospaConfig::default()).ok();
            self.last_errors = vec![None; lights.len()];
        }
        let truths: Vec<Option<Vec3>> = lights
            .iter()
            .map(|l| (l.in_view != 0).then(|| Vec3::from(l.position)))
            .collect();
        let confirmed: Vec<(TrackId, Vec3)> = list
            .tracks()
            .iter()
            .filter(|t| t.stage == track_stage::CONFIRMED)
            .map(|t| (TrackId(t.id), Vec3::from(t.position)))
            .collect();
        for (id, _) in &confirmed {
            if !self.confirmed.contains(&id.0) {
                self.confirmed.push(id.0);
            }
        }
        let Some(Ok(assigned)) = self
            .scorer
            .as_mut()
            .map(|s| s.step(list.stamp_ns, &truths, &confirmed))
        else {
            self.unmatched += 1;
            return;
        };
        for (i, id) in assigned.iter().enumerate() {
            self.last_errors[i] = id.and_then(|id| {
                let track = confirmed.iter().find(|(t, _)| *t == id)?;
                Some((track.1 - Vec3::from(lights[i].position)).norm())
            });
        }
        if list.chosen != 0 {
            self.chosen.0 += 1;
            let pursued = lights.iter().position(|l| l.pursued != 0);
            if pursued.and_then(|i| assigned[i]) == Some(TrackId(list.chosen)) {
                self.chosen.1 += 1;
            }
        }
    }

    /// The summary, with the estimator's counts.
    pub fn summary(mut self, counts: Tracks) -> MultiTargetSummary {
        self.score_waiting(true);
        let score = self.scorer.map(Scorer::finish);
        let lights = self
            .names
            .iter()
            .enumerate()
            .map(|(i, name)| LightScore {
                name: name.clone(),
                pursued: i == 0,
                final_error_m: self.last_errors.get(i).copied().flatten(),
                time_to_track_s: score
                    .as_ref()
                    .and_then(|s| s.time_to_track_s.get(i).copied().flatten()),
            })
            .collect();
        MultiTargetSummary {
            every_candidate_fated: counts.candidates == counts.fated(),
            counts,
            lists_scored: self.lists - self.coasted - self.inconsistent - self.unmatched,
            lists_missed: self.list_gaps.missed(),
            lists_inconsistent: self.inconsistent,
            lists_without_truth: self.unmatched,
            lists_coasted: self.coasted,
            truth_missed: self.truth_gaps.missed(),
            score,
            lights,
            chosen_frames: self.chosen.0,
            chosen_is_pursued: (self.chosen.0 > 0)
                .then(|| self.chosen.1 as f64 / self.chosen.0 as f64),
            confirmed_ids: self.confirmed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use emtrack_msgs::VERSION;
    use emtrack_msgs::tracks::{LightTruth, TrackEntry};

    fn truth(frame_seq: u64, lights: &[[f64; 3]]) -> SceneTruth {
        let mut t = SceneTruth {
            version: VERSION,
            frame_seq,
            stamp_ns: frame_seq * 20_000_000,
            ..SceneTruth::zeroed()
        };
        for (i, p) in lights.iter().enumerate() {
            t.lights[i] = LightTruth {
                position: *p,
                in_view: 1,
                drawn: 1,
                pursued: u32::from(i == 0),
                name: emtrack_msgs::fixed_str(if i == 0 { "emitter" } else { "lamp" }),
                ..LightTruth::zeroed()
            };
            t.count += 1;
        }
        t
    }

    fn list(seq: u64, tracks: &[(u32, [f64; 3])], chosen: u32) -> TrackList {
        let mut l = TrackList {
            version: VERSION,
            seq,
            frame_seq: seq,
            stamp_ns: seq * 20_000_000,
            chosen,
            ..TrackList::zeroed()
        };
        for (i, (id, p)) in tracks.iter().enumerate() {
            l.tracks[i] = TrackEntry {
                id: *id,
                stage: track_stage::CONFIRMED,
                position: *p,
                ..TrackEntry::zeroed()
            };
            l.count += 1;
        }
        l
    }

    #[test]
    fn a_chosen_lamp_and_a_swap_are_seen_and_the_errors_are_each_lights() {
        let mut b = TrackScoreboard::default();
        let (emitter, lamp) = ([0.0, 10.0, 0.0], [3.0, 12.0, 0.0]);
        for k in 0..10u64 {
            b.truth(&truth(k, &[emitter, lamp]));
            // Frames 0–4: track 1 on the emitter (chosen), 2 on the lamp; then the ids swap
            // and the chosen id 1 sits on the lamp.
            let (on_emitter, on_lamp) = if k < 5 { (1, 2) } else { (2, 1) };
            b.tracks(&list(
                k,
                &[(on_emitter, [0.1, 10.0, 0.0]), (on_lamp, [3.0, 12.3, 0.0])],
                1,
            ));
        }
        let s = b.summary(Tracks {
            candidates: 3,
            associated: 2,
            extended: 1,
            ..Tracks::default()
        });
        assert!(s.every_candidate_fated);
        assert_eq!(s.lists_scored, 10);
        assert_eq!(s.chosen_frames, 10);
        assert_eq!(s.chosen_is_pursued, Some(0.5));
        let score = s.score.expect("scored");
        assert_eq!(score.swaps, 2, "both lights changed track while both lived");
        assert!((s.lights[0].final_error_m.expect("tracked") - 0.1).abs() < 1e-9);
        assert!((s.lights[1].final_error_m.expect("tracked") - 0.3).abs() < 1e-9);
        assert_eq!(s.lights[1].name, "lamp");
        assert_eq!(s.confirmed_ids, vec![1, 2]);
    }

    #[test]
    fn a_coast_is_counted_and_never_scored() {
        let mut b = TrackScoreboard::default();
        b.truth(&truth(0, &[[0.0, 10.0, 0.0]]));
        b.tracks(&list(0, &[(1, [0.0, 10.0, 0.0])], 1));
        let mut coast = list(1, &[(1, [0.0, 10.0, 0.0])], 1);
        coast.frame_seq = u64::MAX;
        b.tracks(&coast);
        let s = b.summary(Tracks::default());
        assert_eq!(
            (
                s.lists_scored,
                s.lists_coasted,
                s.lists_without_truth,
                s.lists_missed
            ),
            (1, 1, 0, 0)
        );
    }

    #[test]
    fn a_list_drained_before_its_truth_is_scored_when_the_truth_comes() {
        let mut b = TrackScoreboard::default();
        b.tracks(&list(0, &[(1, [0.0, 10.0, 0.0])], 1));
        b.truth(&truth(0, &[[0.0, 10.0, 0.0]]));
        let s = b.summary(Tracks::default());
        assert_eq!((s.lists_scored, s.lists_without_truth), (1, 0));
        assert_eq!(s.chosen_is_pursued, Some(1.0));
    }

    #[test]
    fn unfated_candidates_lists_without_truth_and_bad_lists_are_counted() {
        let mut b = TrackScoreboard::default();
        b.tracks(&list(0, &[(1, [0.0; 3])], 0));
        let mut bad = list(1, &[(1, [0.0; 3]), (1, [1.0; 3])], 0);
        bad.frame_seq = 1;
        b.tracks(&bad);
        b.tracks(&list(3, &[], 0));
        let s = b.summary(Tracks {
            candidates: 3,
            associated: 2,
            ..Tracks::default()
        });
        assert!(!s.every_candidate_fated);
        assert_eq!(
            (s.lists_without_truth, s.lists_inconsistent, s.lists_missed),
            (2, 1, 1)
        );
        assert_eq!(s.chosen_is_pursued, None);
    }
}

//! How well a set of tracks covers a known truth, per frame and over a run.
//!
//! **GOSPA** (Rahmathullah, García-Fernández, Svensson 2017) with `α = 2`, cut-off `c` and order
//! `p`: `d = (min_γ Σ_{(i,j)∈γ} d(x_i, y_j)^p + c^p/2 · (|X| − |γ|) + c^p/2 · (|Y| − |γ|))^(1/p)`,
//! the minimum over assignments `γ` of truths to tracks with `d < c`. Its three parts are
//! reported as the terms of that sum (before the `1/p` power): **localisation** (the assigned
//! pairs' `d^p`), **missed** (`c^p/2` per truth without a track) and **false** (`c^p/2` per track
//! without a truth); Stone Soup's `GOSPAMetric` computes the same.
//!
//! Over a run ([`Scorer`]): the means of those per frame; a **swap** when a truth's assigned
//! track changes to another while its previous track still lives; a **break** when it changes
//! after its previous track ended; a **false track** is a confirmed track never assigned to
//! any truth in its life; the **time to confirm** of a truth runs from the first frame it is
//! present to the first frame a track is assigned to it.

use std::collections::BTreeSet;

use emtrack_core::geometry::Vec3;
use serde::Serialize;

use crate::assign::assign;
use crate::error::{Error, Result};
use crate::tracker::TrackId;

/// GOSPA's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GospaConfig {
    /// Cut-off distance `c`, m.
    pub c: f64,
    /// Order `p` (≥ 1).
    pub p: f64,
}

impl Default for GospaConfig {
    fn default() -> Self {
        Self { c: 2.0, p: 1.0 }
    }
}

impl GospaConfig {
    /// Checks `c > 0` and `1 ≤ p ≤ 10`, both finite.
    pub fn validated(self) -> Result<Self> {
        if !(self.c.is_finite()
            && self.c > 0.0
            && self.p.is_finite()
            && (1.0..=10.0).contains(&self.p))
        {
            return Err(Error::Config {
                name: "gospa",
                reason: format!(
                    "needs c > 0 and 1 ≤ p ≤ 10: got c = {}, p = {}",
                    self.c, self.p
                ),
            });
        }
        Ok(self)
    }
}

/// GOSPA of one frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Gospa {
    /// The distance, m.
    pub distance: f64,
    /// Σ `d^p` over assigned pairs.
    pub localisation: f64,
    /// `c^p/2` per truth without a track.
    pub missed: f64,
    /// `c^p/2` per track without a truth.
    pub false_tracks: f64,
    /// For each truth, the index of its track, if any.
    pub assignment: Vec<Option<usize>>,
}

/// GOSPA between `truths` and `tracks` (positions).
pub fn gospa(truths: &[Vec3], tracks: &[Vec3], config: &GospaConfig) -> Gospa {
    let (c, p) = (config.c, config.p);
    let cp = c.powf(p);
    // Leaving a truth and a track both unassigned costs c^p; a pair costs min(d, c)^p.
    let distance = |i: usize, j: usize| (truths[i] - tracks[j]).norm();
    let assignment = assign(tracks.len(), &vec![cp; truths.len()], |i, j| {
        let d = distance(i, j);
        (d < c).then(|| d.powf(p))
    });
    let assigned = assignment.iter().flatten().count();
    let localisation: f64 = assignment
        .iter()
        .enumerate()
        .filter_map(|(i, j)| j.map(|j| distance(i, j).powf(p)))
        .sum();
    let missed = 0.5 * cp * (truths.len() - assigned) as f64;
    let false_tracks = 0.5 * cp * (tracks.len() - assigned) as f64;
    Gospa {
        distance: (localisation + missed + false_tracks).powf(1.0 / p),
        localisation,
        missed,
        false_tracks,
        assignment,
    }
}

/// A run's figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Score {
    /// Frames scored.
    pub frames: u64,
    /// Mean GOSPA distance, m.
    pub gospa_mean: f64,
    /// Mean of its parts.
    pub localisation_mean: f64,
    /// See [`Gospa::missed`].
    pub missed_mean: f64,
    /// See [`Gospa::false_tracks`].
    pub false_mean: f64,
    /// Swaps (see the module's doc).
    pub swaps: u64,
    /// Breaks.
    pub breaks: u64,
    /// Confirmed tracks never assigned to a truth.
    pub false_tracks: u64,
    /// Tracks scored (confirmed tracks seen).
    pub tracks: u64,
    /// Per truth, from its first frame present to its first track, s (`None`: never).
    pub time_to_track_s: Vec<Option<f64>>,
}

/// Accumulates a run's figures frame by frame.
#[derive(Debug, Clone)]
pub struct Scorer {
    config: GospaConfig,
    score: Score,
    sums: [f64; 4],
    last_track: Vec<Option<TrackId>>,
    appeared_ns: Vec<Option<u64>>,
    seen: BTreeSet<TrackId>,
    assigned: BTreeSet<TrackId>,
}

impl Scorer {
    /// A scorer for `truths` truth objects.
    pub fn new(truths: usize, config: GospaConfig) -> Result<Self> {
        Ok(Self {
            config: config.validated()?,
            score: Score {
                time_to_track_s: vec![None; truths],
                ..Score::default()
            },
            sums: [0.0; 4],
            last_track: vec![None; truths],
            appeared_ns: vec![None; truths],
            seen: BTreeSet::new(),
            assigned: BTreeSet::new(),
        })
    }

    /// Scores one frame: `truths[i]` is truth `i`'s position when it is present, `tracks` the
    /// confirmed tracks. Returns, for each truth, the id of the track assigned to it; refuses a
    /// frame with another number of truths than the scorer was made for.
    pub fn step(
        &mut self,
        stamp_ns: u64,
        truths: &[Option<Vec3>],
        tracks: &[(TrackId, Vec3)],
    ) -> Result<Vec<Option<TrackId>>> {
        if truths.len() != self.last_track.len() {
            return Err(Error::Config {
                name: "truths",
                reason: format!(
                    "a frame of {} truths for a scorer of {}",
                    truths.len(),
                    self.last_track.len()
                ),
            });
        }
        let present: Vec<usize> = (0..truths.len()).filter(|i| truths[*i].is_some()).collect();
        let positions: Vec<Vec3> = present.iter().filter_map(|i| truths[*i]).collect();
        let track_positions: Vec<Vec3> = tracks.iter().map(|t| t.1).collect();
        let g = gospa(&positions, &track_positions, &self.config);
        self.score.frames += 1;
        for (sum, v) in
            self.sums
                .iter_mut()
                .zip([g.distance, g.localisation, g.missed, g.false_tracks])
        {
            *sum += v;
        }
        self.seen.extend(tracks.iter().map(|t| t.0));
        let live: BTreeSet<TrackId> = tracks.iter().map(|t| t.0).collect();
        let mut out = vec![None; truths.len()];
        for (k, &i) in present.iter().enumerate() {
            let appeared = *self.appeared_ns[i].get_or_insert(stamp_ns);
            let Some(j) = g.assignment[k] else {
                continue;
            };
            let id = tracks[j].0;
            out[i] = Some(id);
            self.assigned.insert(id);
            match self.last_track[i] {
                None => {
                    self.score.time_to_track_s[i]
                        .get_or_insert((stamp_ns.saturating_sub(appeared)) as f64 * 1e-9);
                }
                Some(previous) if previous != id => {
                    if live.contains(&previous) {
                        self.score.swaps += 1;
                    } else {
                        self.score.breaks += 1;
                    }
                }
                Some(_) => {}
            }
            self.last_track[i] = Some(id);
        }
        Ok(out)
    }

    /// The run's figures.
    pub fn finish(mut self) -> Score {
        let n = self.score.frames.max(1) as f64;
        self.score.gospa_mean = self.sums[0] / n;
        self.score.localisation_mean = self.sums[1] / n;
        self.score.missed_mean = self.sums[2] / n;
        self.score.false_mean = self.sums[3] / n;
        self.score.tracks = self.seen.len() as u64;
        self.score.false_tracks = self.seen.difference(&self.assigned).count() as u64;
        self.score
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn v(x: f64) -> Vec3 {
        Vec3::new(x, 0.0, 0.0)
    }

    #[test]
    fn gospa_has_its_three_parts() {
        let config = GospaConfig { c: 2.0, p: 2.0 };
        // Truth at 0 and 10; tracks at 0.5 (on the first), 5 (false: 5 m from both).
        let g = gospa(&[v(0.0), v(10.0)], &[v(0.5), v(5.0)], &config);
        assert_eq!(g.assignment, vec![Some(0), None]);
        assert_relative_eq!(g.localisation, 0.25);
        assert_relative_eq!(g.missed, 2.0); // c²/2, one truth without a track
        assert_relative_eq!(g.false_tracks, 2.0);
        assert_relative_eq!(g.distance, (0.25f64 + 4.0).sqrt());
        // Nothing against nothing is 0; n truths and no track is n · c^p / 2.
        assert_eq!(gospa(&[], &[], &config).distance, 0.0);
        assert_relative_eq!(gospa(&[v(0.0), v(3.0)], &[], &config).distance, 2.0);
        // The assignment is optimal, not greedy: the track at 1 goes to the truth at 0.5 only if
        // the other track cannot.
        let g = gospa(&[v(0.0), v(1.2)], &[v(0.6), v(-0.2)], &config);
        assert_eq!(g.assignment, vec![Some(1), Some(0)]);
        assert!(GospaConfig { c: 0.0, p: 1.0 }.validated().is_err());
        assert!(GospaConfig { c: 1.0, p: 0.5 }.validated().is_err());
    }

    fn s_wrong() -> Result<Vec<Option<TrackId>>> {
        Scorer::new(2, GospaConfig::default())
            .expect("valid")
            .step(0, &[None, None, None], &[])
    }

    #[test]
    fn the_scorer_counts_swaps_breaks_false_tracks_and_the_time_to_a_track() {
        let mut s = Scorer::new(2, GospaConfig::default()).expect("valid");
        let (a, b, c, d) = (TrackId(1), TrackId(2), TrackId(3), TrackId(4));
        let ms = 1_000_000;
        // Truth 0 appears at 0 and gets track a at 100 ms; truth 1 is absent until 200 ms.
        s.step(0, &[Some(v(0.0)), None], &[]).expect("two truths");
        s.step(100 * ms, &[Some(v(0.0)), None], &[(a, v(0.1))])
            .expect("two truths");
        s.step(
            200 * ms,
            &[Some(v(0.0)), Some(v(5.0))],
            &[(a, v(0.1)), (b, v(5.1))],
        )
        .expect("two truths");
        // The tracks trade places: two swaps (both still live).
        let out = s
            .step(
                300 * ms,
                &[Some(v(0.0)), Some(v(5.0))],
                &[(b, v(0.1)), (a, v(5.1))],
            )
            .expect("two truths");
        assert_eq!(out, vec![Some(b), Some(a)]);
        // Track a ends; c takes truth 1: a break. Track d is never near a truth: false.
        s.step(
            400 * ms,
            &[Some(v(0.0)), Some(v(5.0))],
            &[(b, v(0.1)), (c, v(5.1)), (d, v(20.0))],
        )
        .expect("two truths");
        let score = s.finish();
        assert_eq!((score.swaps, score.breaks), (2, 1));
        assert_eq!((score.tracks, score.false_tracks), (4, 1));
        assert_eq!(score.frames, 5);
        assert!(
            s_wrong().is_err(),
            "a frame of three truths for a scorer of two"
        );
        assert_relative_eq!(score.time_to_track_s[0].expect("tracked"), 0.1);
        assert_relative_eq!(score.time_to_track_s[1].expect("tracked"), 0.0);
        // Frame 0: one missed truth, c/2 = 1 m.
        assert!(score.gospa_mean > 0.2 && score.missed_mean > 0.0);
    }
}

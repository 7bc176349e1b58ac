//! The one track a planner pursues among many: chosen by a policy, or by id on an operator's
//! command, and kept while it lives. Every change is a [`SelectionEvent`]: a vehicle never
//! starts chasing another light silently.
//!
//! Only a confirmed track whose filter converged is chosen: a track a few frames old can read
//! a static lamp as moving (its range still wrong, its velocity absorbing the error), and the
//! pursuit would start after the wrong light. When the chosen track ends, or under the
//! `moving` policy is found `static`, the selector releases it and chooses nothing for
//! `reselect_after_s` (the vehicle holds, as on a loss with one target), then chooses again by
//! its policy. A commanded track stays chosen, whatever the policy would prefer, until it ends.

use emtrack_core::filter::POW;
use emtrack_core::geometry::{Vec3, ns_from_seconds};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::tracker::{Motion, Stage, TrackId, TrackReport};

/// How a track is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SelectPolicy {
    /// The brightest of the confirmed tracks classed `moving` (none while none moves).
    #[default]
    Moving,
    /// The confirmed track with the highest predicted received strength, `(c / r)²`.
    Brightest,
    /// The nearest confirmed track.
    Nearest,
}

/// The selector's settings (the planner's `select` and `reselect_after_s`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SelectConfig {
    /// The policy.
    pub select: SelectPolicy,
    /// Hold this long after the chosen track ended before choosing again, s.
    pub reselect_after_s: f64,
}

impl Default for SelectConfig {
    fn default() -> Self {
        Self {
            select: SelectPolicy::Moving,
            reselect_after_s: 1.0,
        }
    }
}

/// A change of the pursued track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "event")]
pub enum SelectionEvent {
    /// A track was chosen by the policy.
    Chosen {
        /// The new track.
        id: TrackId,
    },
    /// The chosen track was given up; nothing is chosen until `reselect_after_s` passed.
    Released {
        /// The track.
        id: TrackId,
        /// Why.
        why: Release,
    },
    /// An operator chose a track.
    Commanded {
        /// The track given up, if any.
        from: Option<TrackId>,
        /// The commanded track.
        to: TrackId,
    },
}

/// Why a chosen track was given up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Release {
    /// The track ended.
    Ended,
    /// The `moving` policy's track was found static.
    Static,
}

/// Chooses and keeps the pursued track.
#[derive(Debug, Clone)]
pub struct Selector {
    config: SelectConfig,
    reselect_ns: u64,
    chosen: Option<TrackId>,
    /// Whether the chosen track was commanded (kept whatever the policy says).
    commanded: bool,
    released_ns: Option<u64>,
}

impl Selector {
    /// A selector with nothing chosen. Fails on a negative or non-finite hold time.
    pub fn new(config: SelectConfig) -> Result<Self> {
        let s = config.reselect_after_s;
        if !(s.is_finite() && (0.0..=3600.0).contains(&s)) {
            return Err(Error::Config {
                name: "reselect_after_s",
                reason: format!("{s} must be finite and in 0..=3600"),
            });
        }
        Ok(Self {
            config,
            reselect_ns: ns_from_seconds(s),
            chosen: None,
            commanded: false,
            released_ns: None,
        })
    }

    /// The chosen track.
    pub fn chosen(&self) -> Option<TrackId> {
        self.chosen
    }

    /// After a tracker step: keeps the chosen track while it lives, releases it when it ended,
    /// and chooses one by the policy when nothing is chosen and the hold is over.
    pub fn update(
        &mut self,
        stamp_ns: u64,
        sensor: &Vec3,
        tracks: &[TrackReport],
    ) -> Option<SelectionEvent> {
        if let Some(id) = self.chosen {
            let why = match tracks.iter().find(|t| t.id == id) {
                None => Release::Ended,
                Some(t)
                    if !self.commanded
                        && self.config.select == SelectPolicy::Moving
                        && t.motion == Motion::Static =>
                {
                    Release::Static
                }
                Some(_) => return None,
            };
            self.chosen = None;
            self.commanded = false;
            self.released_ns = Some(stamp_ns);
            return Some(SelectionEvent::Released { id, why });
        }
        if self.holding(stamp_ns) {
            return None;
        }
        let id = self.pick(sensor, tracks)?;
        self.chosen = Some(id);
        self.released_ns = None;
        Some(SelectionEvent::Chosen { id })
    }

    /// An operator's choice: `id` must be a confirmed track among `tracks`.
    pub fn command(&mut self, id: TrackId, tracks: &[TrackReport]) -> Result<SelectionEvent> {
        if !tracks
            .iter()
            .any(|t| t.id == id && t.stage == Stage::Confirmed)
        {
            return Err(Error::Config {
                name: "track",
                reason: format!("{id} is not a confirmed track"),
            });
        }
        let from = self.chosen.replace(id);
        self.commanded = true;
        self.released_ns = None;
        Ok(SelectionEvent::Commanded { from, to: id })
    }

    /// Whether a release's hold runs at `stamp_ns` (nothing is chosen until it ends).
    fn holding(&self, stamp_ns: u64) -> bool {
        self.released_ns
            .is_some_and(|t| stamp_ns.saturating_sub(t) < self.reselect_ns)
    }

    /// While nothing is chosen and no hold runs: the track a vehicle may approach along its
    /// bearing until one can be chosen, the brightest confirmed track whether or not it
    /// converged. Convergence needs the sensor to move along the line of sight, and a vehicle
    /// that holds until a track converges may wait for ever; approached, no track is
    /// intercepted (its estimate says it is not observable) and the choice is still made by
    /// the policy among converged tracks.
    pub fn acquisition(
        &self,
        stamp_ns: u64,
        sensor: &Vec3,
        tracks: &[TrackReport],
    ) -> Option<TrackId> {
        if self.chosen.is_some() || self.holding(stamp_ns) {
            return None;
        }
        tracks
            .iter()
            .filter(|t| t.stage == Stage::Confirmed)
            .max_by(|a, b| brightness(a, sensor).total_cmp(&brightness(b, sensor)))
            .map(|t| t.id)
    }

    fn pick(&self, sensor: &Vec3, tracks: &[TrackReport]) -> Option<TrackId> {
        let range = |t: &TrackReport| range(t, sensor);
        let brightness = |t: &TrackReport| brightness(t, sensor);
        let confirmed = tracks
            .iter()
            .filter(|t| t.stage == Stage::Confirmed && t.converged);
        let best = match self.config.select {
            SelectPolicy::Moving => confirmed
                .filter(|t| t.motion == Motion::Moving)
                .max_by(|a, b| brightness(a).total_cmp(&brightness(b))),
            SelectPolicy::Brightest => {
                confirmed.max_by(|a, b| brightness(a).total_cmp(&brightness(b)))
            }
            SelectPolicy::Nearest => confirmed.min_by(|a, b| range(a).total_cmp(&range(b))),
        };
        best.map(|t| t.id)
    }
}

/// A track's distance from the sensor (at least 1 µm).
fn range(t: &TrackReport, sensor: &Vec3) -> f64 {
    (t.position() - sensor).norm().max(1e-6)
}

/// A track's predicted `sqrt(strength)` at the sensor, `c / r`.
fn brightness(t: &TrackReport, sensor: &Vec3) -> f64 {
    t.state[POW] / range(t, sensor)
}

#[cfg(test)]
mod tests_support {
    use super::*;
    use emtrack_core::filter::{Covariance, State};
    use emtrack_core::tracker::TrackStatus;

    pub(super) fn track(
        id: u32,
        position: [f64; 3],
        c: f64,
        motion: Motion,
        stage: Stage,
    ) -> TrackReport {
        TrackReport {
            id: TrackId(id),
            stage,
            motion,
            status: TrackStatus::Tracking,
            converged: true,
            state: State::from_column_slice(&[
                position[0],
                position[1],
                position[2],
                0.0,
                0.0,
                0.0,
                c,
            ]),
            covariance: Covariance::identity() * 0.01,
            started_ns: 0,
            confirmed_ns: Some(0),
            last_hit_ns: 0,
            hits: 10,
            candidate: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::track;
    use super::*;

    #[test]
    fn each_policy_chooses_its_track_and_keeps_it() {
        let sensor = Vec3::zeros();
        let tracks = [
            track(1, [0.0, 20.0, 0.0], 8.0, Motion::Static, Stage::Confirmed), // brightest
            track(2, [0.0, 5.0, 0.0], 1.0, Motion::Moving, Stage::Confirmed),
            track(3, [0.0, 3.0, 0.0], 1.0, Motion::Static, Stage::Confirmed), // nearest
            track(4, [0.0, 1.0, 0.0], 9.0, Motion::Moving, Stage::Tentative),
        ];
        for (policy, want) in [
            (SelectPolicy::Moving, 2),
            (SelectPolicy::Brightest, 1),
            (SelectPolicy::Nearest, 3),
        ] {
            let mut s = Selector::new(SelectConfig {
                select: policy,
                reselect_after_s: 1.0,
            })
            .expect("valid");
            let event = s.update(0, &sensor, &tracks);
            assert_eq!(event, Some(SelectionEvent::Chosen { id: TrackId(want) }));
            // Kept, silently, while it lives, even when the policy would now prefer another.
            let mut moved = tracks;
            moved[2].state[1] = 30.0;
            assert_eq!(s.update(1, &sensor, &moved), None);
            assert_eq!(s.chosen(), Some(TrackId(want)));
        }
    }

    #[test]
    fn a_lost_track_is_released_and_replaced_after_the_hold() {
        let sensor = Vec3::zeros();
        let mut s = Selector::new(SelectConfig::default()).expect("valid");
        let both = [
            track(1, [0.0, 5.0, 0.0], 1.0, Motion::Moving, Stage::Confirmed),
            track(2, [0.0, 9.0, 0.0], 1.0, Motion::Moving, Stage::Confirmed),
        ];
        assert_eq!(
            s.update(0, &sensor, &both),
            Some(SelectionEvent::Chosen { id: TrackId(1) })
        );
        let ms = 1_000_000;
        assert_eq!(
            s.update(10 * ms, &sensor, &both[1..]),
            Some(SelectionEvent::Released {
                id: TrackId(1),
                why: Release::Ended
            })
        );
        assert_eq!(s.update(500 * ms, &sensor, &both[1..]), None, "holding");
        assert_eq!(s.chosen(), None);
        assert_eq!(
            s.update(1010 * ms, &sensor, &both[1..]),
            Some(SelectionEvent::Chosen { id: TrackId(2) })
        );
        // An operator's choice must name a confirmed track.
        assert!(s.command(TrackId(7), &both).is_err());
        assert_eq!(
            s.command(TrackId(1), &both).expect("confirmed"),
            SelectionEvent::Commanded {
                from: Some(TrackId(2)),
                to: TrackId(1)
            }
        );
        assert!(
            Selector::new(SelectConfig {
                reselect_after_s: -1.0,
                ..SelectConfig::default()
            })
            .is_err()
        );
    }

    #[test]
    fn an_unconverged_track_is_not_chosen_and_a_static_one_is_given_up() {
        let sensor = Vec3::zeros();
        let mut s = Selector::new(SelectConfig {
            reselect_after_s: 0.0,
            ..SelectConfig::default()
        })
        .expect("valid");
        let mut young = track(1, [0.0, 5.0, 0.0], 5.0, Motion::Moving, Stage::Confirmed);
        young.converged = false;
        assert_eq!(s.update(0, &sensor, &[young]), None);
        let mut tracks = [
            young,
            track(2, [0.0, 9.0, 0.0], 1.0, Motion::Moving, Stage::Confirmed),
        ];
        assert_eq!(
            s.update(1, &sensor, &tracks),
            Some(SelectionEvent::Chosen { id: TrackId(2) })
        );
        // Track 2 turns out static: given up under `moving`, and track 1 (converged now) chosen.
        tracks[1].motion = Motion::Static;
        tracks[0].converged = true;
        assert_eq!(
            s.update(2, &sensor, &tracks),
            Some(SelectionEvent::Released {
                id: TrackId(2),
                why: Release::Static
            })
        );
        assert_eq!(
            s.update(3, &sensor, &tracks),
            Some(SelectionEvent::Chosen { id: TrackId(1) })
        );
        // An operator's static track is kept.
        s.command(TrackId(2), &tracks).expect("confirmed");
        assert_eq!(s.update(4, &sensor, &tracks), None);
        assert_eq!(s.chosen(), Some(TrackId(2)));
    }
}

#[cfg(test)]
mod acquisition_tests {
    use super::tests_support::track;
    use super::*;

    #[test]
    fn with_nothing_to_choose_the_brightest_confirmed_track_is_approached_but_not_during_a_hold() {
        let sensor = Vec3::zeros();
        let mut s = Selector::new(SelectConfig::default()).expect("valid");
        let mut lamp = track(
            1,
            [0.0, 20.0, 0.0],
            9.0,
            Motion::Undecided,
            Stage::Confirmed,
        );
        let mut emitter = track(2, [0.0, 5.0, 0.0], 1.0, Motion::Undecided, Stage::Confirmed);
        let young = track(3, [0.0, 2.0, 0.0], 9.0, Motion::Moving, Stage::Tentative);
        lamp.converged = false;
        emitter.converged = false;
        let tracks = [lamp, emitter, young];
        // Nothing converged: nothing chosen, the brightest confirmed one approached.
        assert_eq!(s.update(0, &sensor, &tracks), None);
        assert_eq!(s.acquisition(0, &sensor, &tracks), Some(TrackId(1)));
        // Once a track is chosen there is nothing to acquire.
        let mut converged = tracks;
        converged[1].converged = true;
        converged[1].motion = Motion::Moving;
        assert_eq!(
            s.update(1, &sensor, &converged),
            Some(SelectionEvent::Chosen { id: TrackId(2) })
        );
        assert_eq!(s.acquisition(1, &sensor, &converged), None);
        // Its end starts the hold: nothing approached until it is over.
        let ms = 1_000_000;
        assert!(s.update(10 * ms, &sensor, &tracks[..1]).is_some());
        assert_eq!(s.acquisition(10 * ms, &sensor, &tracks[..1]), None);
        assert_eq!(
            s.acquisition(1011 * ms, &sensor, &tracks[..1]),
            Some(TrackId(1))
        );
        assert_eq!(s.acquisition(1011 * ms, &sensor, &tracks[2..]), None);
    }
}

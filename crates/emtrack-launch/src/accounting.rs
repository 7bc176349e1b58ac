//! The frame accounting of a run: every frame the camera sent, reconciled from counts that each
//! process kept of its own work (its counter board, exact even when it was killed), never from
//! what the launcher happened to observe. `docs/accounting.md` explains it with an example.
//!
//! Two hops carry a frame to an estimate. For each, the producer's count must equal what the
//! consumer received, plus what the consumer counted as missed (sequence gaps), plus what the
//! producer sent while no consumer was subscribed:
//!
//! ```text
//! camera.frames          = detector.frames     + detector.dropped            + camera.frames_unread          + in flight (hop 1)
//! detector.measurements  = estimator.measurements + estimator.measurements_missed + detector.measurements_unread + in flight (hop 2)
//! ```
//!
//! and each process must answer what it received (`detector.frames = detector.measurements`,
//! `estimator.measurements + estimator.coasted = estimator.estimates`). A frame can be lost
//! without anyone counting it only in flight when a process dies: in a dead consumer's queue,
//! sent to its port before the launcher removed it, or received and not yet answered. So the
//! remainder "in flight" must be 0 in a run without kills; with kills, it must lie between 0
//! and what the kills can explain: for each kill, the producer's count when the launcher removed
//! the dead process's ports minus the last item its consumer received (both from the boards),
//! plus one for the item counted before it was sent. A detector that drops frames without
//! counting them leaves a remainder no kill explains, and the run is not reconciled.

use std::collections::BTreeMap;

use emtrack_bus::counters::BoardSnapshot;
use emtrack_msgs::counters::camera::Camera;
use emtrack_msgs::counters::detector::Detector;
use emtrack_msgs::counters::estimator::Estimator;
use emtrack_msgs::counters::front_end::FrontEnd;
use emtrack_msgs::counters::{CounterSet, Missing};
use emtrack_supervisor::Counts;
use serde::Serialize;

/// The frame path's boards at one moment (`None`: that process was not running).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Peers {
    /// The camera's board.
    pub camera: Option<BoardSnapshot>,
    /// The detector's board.
    pub detector: Option<BoardSnapshot>,
    /// The estimator's board.
    pub estimator: Option<BoardSnapshot>,
}

/// A process of the frame path that died unexpectedly, and what the boards said right after
/// the launcher removed its ports, and when its replacement became ready.
#[derive(Debug, Clone, PartialEq)]
pub struct Kill {
    /// Which process.
    pub role: Role,
    /// Its name.
    pub process: String,
    /// Seconds since the launcher started.
    pub t_s: f64,
    /// The signal that ended it, if one did.
    pub signal: Option<i32>,
    /// The victim's final counters (this incarnation's).
    pub victim: BTreeMap<String, u64>,
    /// The boards right after its ports were removed.
    pub at_kill: Peers,
    /// The boards when its replacement reported ready (or the run stopped first): what its
    /// producer sent while no replacement listened, and other consumers (the launcher's own
    /// samplers) made it reach someone, is lost to the kill too.
    pub at_replacement: Option<Peers>,
}

/// The part a process plays in the frame path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Sends the frames.
    Camera,
    /// Turns frames into measurements.
    Detector,
    /// Turns measurements into estimates.
    Estimator,
}

/// A board's counters as `T`, `None` when it has not been written with them (no process, or
/// one that has not counted yet).
fn typed<T: CounterSet>(board: &Option<BoardSnapshot>) -> Option<(u32, T)> {
    let b = board.as_ref()?;
    T::read(&b.counters).ok().map(|t| (b.pid, t))
}

/// What a producer sent from the kill to the replacement's readiness: the difference of its
/// count if it is the same incarnation, its whole new count if it was restarted meanwhile.
fn sent_during<T: CounterSet>(
    at_kill: &Option<BoardSnapshot>,
    later: Option<&Option<BoardSnapshot>>,
    count: fn(&T) -> u64,
) -> u64 {
    match (typed::<T>(at_kill), later.and_then(typed::<T>)) {
        (Some((pid_a, a)), Some((pid_b, b))) if pid_a == pid_b => {
            count(&b).saturating_sub(count(&a))
        }
        (_, Some((_, b))) => count(&b),
        (_, None) => 0,
    }
}

impl Kill {
    /// A count of the producer `pick` on the boards right after the kill (0: not running).
    fn at_kill<T: CounterSet>(
        &self,
        pick: fn(&Peers) -> &Option<BoardSnapshot>,
        count: fn(&T) -> u64,
    ) -> u64 {
        typed::<T>(pick(&self.at_kill)).map_or(0, |(_, t)| count(&t))
    }

    /// The victim's own final counters as `T`.
    fn victim<T: CounterSet>(&self) -> Result<T, Missing> {
        T::read(&self.victim)
    }

    /// What the producer `pick` sent between the kill and the replacement's readiness that it
    /// did not count as sent to no one.
    fn downtime<T: CounterSet>(
        &self,
        pick: fn(&Peers) -> &Option<BoardSnapshot>,
        sent: fn(&T) -> u64,
        unread: fn(&T) -> u64,
    ) -> u64 {
        let later = self.at_replacement.as_ref().map(pick);
        sent_during(pick(&self.at_kill), later, sent).saturating_sub(sent_during(
            pick(&self.at_kill),
            later,
            unread,
        ))
    }

    /// Frames of hop 1 (camera → detector) this kill can have lost uncounted.
    fn frames_bound(&self) -> u64 {
        match self.role {
            // Sent by the dead camera, not yet received by the detector.
            Role::Camera => self
                .victim::<Camera>()
                .map_or(0, |c| c.frames)
                .saturating_sub(self.at_kill(|p| &p.detector, |d: &FrontEnd| d.next_frame_seq))
                .saturating_add(1),
            // Sent after the last frame the dead detector received: into its queue, to its
            // port until that was removed, and (to anyone else) until a replacement listened.
            Role::Detector => self
                .at_kill(|p| &p.camera, |c: &Camera| c.frames)
                .saturating_sub(self.victim::<FrontEnd>().map_or(0, |d| d.next_frame_seq))
                .saturating_add(1)
                .saturating_add(self.downtime(
                    |p| &p.camera,
                    |c: &Camera| c.frames,
                    |c: &Camera| c.frames_unread,
                )),
            Role::Estimator => 0,
        }
    }

    /// Frames the dead detector received and did not answer (counted before the answer).
    fn unanswered_bound(&self) -> u64 {
        u64::from(self.role == Role::Detector)
    }

    /// Measurements of hop 2 (detector → estimator) this kill can have lost uncounted.
    fn measurements_bound(&self) -> u64 {
        match self.role {
            Role::Camera => 0,
            Role::Detector => self
                .victim::<FrontEnd>()
                .map_or(0, |d| d.measurements)
                .saturating_sub(
                    self.at_kill(|p| &p.estimator, |e: &Estimator| e.next_measurement_seq),
                )
                .saturating_add(1),
            Role::Estimator => self
                .at_kill(|p| &p.detector, |d: &FrontEnd| d.measurements)
                .saturating_sub(
                    self.victim::<Estimator>()
                        .map_or(0, |e| e.next_measurement_seq),
                )
                .saturating_add(1)
                .saturating_add(self.downtime(
                    |p| &p.detector,
                    |d: &FrontEnd| d.measurements,
                    |d: &FrontEnd| d.measurements_unread,
                )),
        }
    }

    /// Measurements the dead estimator received and did not answer.
    fn unestimated_bound(&self) -> u64 {
        u64::from(self.role == Role::Estimator)
    }

    /// Why its own counters cannot be read as its role's, if they cannot.
    fn unreadable(&self) -> Option<Missing> {
        match self.role {
            Role::Camera => self.victim::<Camera>().err(),
            Role::Detector => self.victim::<FrontEnd>().err(),
            Role::Estimator => self.victim::<Estimator>().err(),
        }
    }
}

/// What a kill is reported as.
#[derive(Debug, Clone, Serialize)]
pub struct KillReport {
    /// Which process.
    pub process: String,
    /// Its role.
    pub role: Role,
    /// Seconds since the launcher started.
    pub t_s: f64,
    /// The signal that ended it.
    pub signal: Option<i32>,
    /// Frames it can have lost in flight (the bound of hop 1, including the unanswered one).
    pub frames_bound: u64,
    /// Measurements it can have lost in flight (the bound of hop 2).
    pub measurements_bound: u64,
}

/// The summary's `accounting`.
#[derive(Debug, Clone, Serialize)]
pub struct Accounting {
    /// Every independent count agrees, and every lost frame has a cause.
    pub reconciled: bool,
    /// Why not, if not.
    pub why_not: Vec<String>,
    /// Frames the camera sent (its own count).
    pub sent: u64,
    /// Frames the detector answered with a measurement (its own count).
    pub measured: u64,
    /// Measurements the estimator received and answered (its own count).
    pub estimated: u64,
    /// Frames lost between the camera and the estimator, by cause; `sent = estimated + Σ lost`
    /// when reconciled.
    pub lost: BTreeMap<String, u64>,
    /// Σ lost / sent.
    pub loss_rate: f64,
    /// Frames due that the camera could not send (no shared-memory sample to loan); never
    /// numbered, so not part of `sent`.
    pub unsent: BTreeMap<String, u64>,
    /// Measured frames the detector refused, by reason (each still answered).
    pub rejected: BTreeMap<String, u64>,
    /// The processes of the frame path that died unexpectedly.
    pub kills: Vec<KillReport>,
}

/// The counts one hop is reconciled from.
struct Hop {
    name: &'static str,
    producer: u64,
    consumer: u64,
    missed: u64,
    unread: u64,
    bounds: Vec<(String, u64)>,
}

impl Hop {
    /// The remainder nobody counted (negative: the consumer counted more than was sent).
    fn remainder(&self) -> i128 {
        i128::from(self.producer)
            - i128::from(self.consumer)
            - i128::from(self.missed)
            - i128::from(self.unread)
    }
}

/// Spreads `remainder` over the kills that can explain it, in order, each up to its bound, into
/// `lost` as `killed:<process>`; complains into `why_not` if the kills cannot explain it.
fn attribute(hop: &Hop, lost: &mut BTreeMap<String, u64>, why_not: &mut Vec<String>) {
    let remainder = hop.remainder();
    if remainder < 0 {
        why_not.push(format!(
            "{}: the consumer counted {} more than the producer sent",
            hop.name, -remainder
        ));
        return;
    }
    let mut left = remainder as u64;
    for (process, bound) in &hop.bounds {
        let take = left.min(*bound);
        if take > 0 {
            *lost.entry(format!("killed:{process}")).or_default() += take;
            left -= take;
        }
    }
    if left > 0 {
        why_not.push(if hop.bounds.is_empty() {
            format!(
                "{}: {left} not counted by any process, and no process of the frame path was killed",
                hop.name
            )
        } else {
            format!(
                "{}: {left} more not counted than the kills can have lost in flight",
                hop.name
            )
        });
    }
}

/// The three processes of the frame path: each one's name and its counts (summed over its
/// incarnations).
#[derive(Debug, Clone, Copy)]
pub struct FramePath<'a> {
    /// The camera.
    pub camera: (&'a str, &'a Counts),
    /// The front end.
    pub detector: (&'a str, &'a Counts),
    /// The estimator.
    pub estimator: (&'a str, &'a Counts),
}

/// `counts` as `T`, or why not, naming the process.
fn read<T: CounterSet>(role: &str, (name, counts): (&str, &Counts)) -> Result<T, String> {
    T::read(&counts.counters).map_err(|m| {
        format!(
            "the {role} `{name}` publishes {m} (docs/messages.md lists every counter a {role} must publish)"
        )
    })
}

/// Reconciles the run from the camera's, detector's and estimator's own counts and the kills.
/// A counter the contract (`emtrack_msgs::counters`) asks for and a process did not publish
/// makes the run not reconciled, with the process and the counter named: never a zero.
pub fn reconcile(path: FramePath<'_>, kills: &[Kill]) -> Accounting {
    let mut why_not = Vec::new();
    for (role, (name, c)) in [
        ("camera", path.camera),
        ("front end", path.detector),
        ("estimator", path.estimator),
    ] {
        if !c.exact {
            why_not.push(format!(
                "the {role} `{name}`'s counts are not exact: an incarnation without a counter board was killed before its final status"
            ));
        }
    }
    for k in kills {
        if let Some(m) = k.unreadable() {
            why_not.push(format!("the board of the killed `{}` has {m}", k.process));
        }
    }
    let typed = (
        read::<Camera>("camera", path.camera),
        read::<FrontEnd>("front end", path.detector),
        read::<Estimator>("estimator", path.estimator),
    );
    let (camera, detector, estimator) = match typed {
        (Ok(c), Ok(d), Ok(e)) => (c, d, e),
        (c, d, e) => {
            why_not.extend([c.err(), d.err(), e.err()].into_iter().flatten());
            return Accounting::unreadable(why_not);
        }
    };
    let bounds = |f: fn(&Kill) -> u64| -> Vec<(String, u64)> {
        kills
            .iter()
            .map(|k| (k.process.clone(), f(k)))
            .filter(|(_, b)| *b > 0)
            .collect()
    };
    let hops = [
        Hop {
            name: "frames sent by the camera, not received by the detector",
            producer: camera.frames,
            consumer: detector.frames,
            missed: detector.dropped,
            unread: camera.frames_unread,
            bounds: bounds(Kill::frames_bound),
        },
        Hop {
            name: "frames received by the detector, not answered",
            producer: detector.frames,
            consumer: detector.measurements,
            missed: 0,
            unread: 0,
            bounds: bounds(Kill::unanswered_bound),
        },
        Hop {
            name: "measurements published by the detector, not received by the estimator",
            producer: detector.measurements,
            consumer: estimator.measurements,
            missed: estimator.measurements_missed,
            unread: detector.measurements_unread,
            bounds: bounds(Kill::measurements_bound),
        },
    ];
    let mut lost = BTreeMap::new();
    for (cause, n) in [
        ("no_detector", camera.frames_unread),
        ("detector_overflow", detector.dropped),
        ("no_estimator", detector.measurements_unread),
        ("estimator_overflow", estimator.measurements_missed),
    ] {
        if n > 0 {
            lost.insert(cause.to_owned(), n);
        }
    }
    for hop in &hops {
        attribute(hop, &mut lost, &mut why_not);
    }
    // Every measurement answered by an estimate (plus the coasting ones).
    let answered = Hop {
        name: "measurements received by the estimator, not answered by an estimate",
        producer: estimator.measurements + estimator.coasted,
        consumer: estimator.estimates,
        missed: 0,
        unread: 0,
        bounds: bounds(Kill::unestimated_bound),
    };
    let mut unestimated = BTreeMap::new();
    attribute(&answered, &mut unestimated, &mut why_not);
    let total: u64 = lost.values().sum();
    // The refusals by reason, from `emtrack-detector`'s own counters; a front end that does
    // not break them down has only its total (`front_end.rejected`).
    let rejected = Detector::read(&path.detector.1.counters)
        .map(|d| {
            [
                ("wrong_size", d.rejected_wrong_size),
                ("unknown_format", d.rejected_unknown_format),
                ("wrong_version", d.rejected_wrong_version),
                ("stamp_backwards", d.rejected_stamp_backwards),
            ]
            .into_iter()
            .filter(|(_, n)| *n > 0)
            .map(|(r, n)| (r.to_owned(), n))
            .collect()
        })
        .unwrap_or_default();
    Accounting {
        reconciled: why_not.is_empty(),
        why_not,
        sent: camera.frames,
        measured: detector.measurements,
        estimated: estimator.measurements,
        loss_rate: total as f64 / camera.frames.max(1) as f64,
        lost,
        unsent: [("loan_failure".to_owned(), camera.loan_failures)]
            .into_iter()
            .filter(|(_, n)| *n > 0)
            .collect(),
        rejected,
        kills: kills
            .iter()
            .map(|k| KillReport {
                process: k.process.clone(),
                role: k.role,
                t_s: k.t_s,
                signal: k.signal,
                frames_bound: k.frames_bound() + k.unanswered_bound(),
                measurements_bound: k.measurements_bound(),
            })
            .collect(),
    }
}

impl Accounting {
    /// A run whose counts could not be read: not reconciled, and why.
    fn unreadable(why_not: Vec<String>) -> Self {
        Self {
            reconciled: false,
            why_not,
            sent: 0,
            measured: 0,
            estimated: 0,
            lost: BTreeMap::new(),
            loss_rate: 0.0,
            unsent: BTreeMap::new(),
            rejected: BTreeMap::new(),
            kills: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(pairs: &[(&'static str, u64)]) -> BTreeMap<String, u64> {
        pairs.iter().map(|(k, v)| ((*k).to_owned(), *v)).collect()
    }

    fn counts(pairs: &[(&'static str, u64)]) -> Counts {
        Counts {
            counters: map(pairs),
            exact: true,
        }
    }

    fn camera(c: Camera) -> Counts {
        counts(&c.list())
    }

    fn front(d: FrontEnd) -> Counts {
        counts(&d.list())
    }

    fn estimator(e: Estimator) -> Counts {
        counts(&e.list())
    }

    fn board(pid: u32, pairs: &[(&'static str, u64)]) -> Option<BoardSnapshot> {
        Some(BoardSnapshot {
            pid,
            updated_ns: 1,
            counters: map(pairs),
        })
    }

    fn reconciled(c: &Counts, d: &Counts, e: &Counts, kills: &[Kill]) -> Accounting {
        reconcile(
            FramePath {
                camera: ("camera", c),
                detector: ("detector", d),
                estimator: ("estimator", e),
            },
            kills,
        )
    }

    /// A clean run: 1000 frames, 3 lost to the detector's overflow (it counted them).
    fn clean() -> (Counts, Counts, Counts) {
        (
            camera(Camera {
                frames: 1000,
                ..Camera::default()
            }),
            front(FrontEnd {
                frames: 997,
                dropped: 3,
                measurements: 997,
                ..FrontEnd::default()
            }),
            estimator(Estimator {
                measurements: 997,
                estimates: 1002,
                coasted: 5,
                ..Estimator::default()
            }),
        )
    }

    #[test]
    fn a_run_whose_counts_agree_is_reconciled_with_every_loss_explained() {
        let (c, d, e) = clean();
        let a = reconciled(&c, &d, &e, &[]);
        assert!(a.reconciled, "{:?}", a.why_not);
        assert_eq!((a.sent, a.measured, a.estimated), (1000, 997, 997));
        assert_eq!(a.lost, map(&[("detector_overflow", 3)]));
        assert_eq!(a.sent, a.estimated + a.lost.values().sum::<u64>());
        assert!((a.loss_rate - 0.003).abs() < 1e-12);
    }

    #[test]
    fn a_counter_a_process_does_not_publish_is_named_never_read_as_zero() {
        let (c, mut d, e) = clean();
        d.counters.remove("measurements_unread");
        let a = reconciled(&c, &d, &e, &[]);
        assert!(!a.reconciled);
        assert_eq!(a.why_not.len(), 1, "{:?}", a.why_not);
        assert!(
            a.why_not[0]
                .contains("front end `detector` publishes no counter `measurements_unread`"),
            "{:?}",
            a.why_not
        );
    }

    #[test]
    fn frames_a_detector_skipped_without_counting_are_not_reconciled() {
        let (c, _, _) = clean();
        // Ten frames received and neither counted nor answered: the detector's counts fall
        // short of what the camera sent, and nothing was killed.
        let d = front(FrontEnd {
            frames: 987,
            dropped: 3,
            measurements: 987,
            ..FrontEnd::default()
        });
        let e = estimator(Estimator {
            measurements: 987,
            estimates: 992,
            coasted: 5,
            ..Estimator::default()
        });
        let a = reconciled(&c, &d, &e, &[]);
        assert!(!a.reconciled);
        assert!(
            a.why_not[0].contains("10 not counted by any process"),
            "{:?}",
            a.why_not
        );
    }

    #[test]
    fn a_consumer_counting_more_than_was_sent_is_not_reconciled() {
        let (c, mut d, e) = clean();
        d.counters.insert("dropped".into(), 5);
        let a = reconciled(&c, &d, &e, &[]);
        assert!(!a.reconciled);
        assert!(
            a.why_not[0].contains("2 more than the producer sent"),
            "{:?}",
            a.why_not
        );
    }

    #[test]
    fn frames_in_flight_when_the_detector_is_killed_are_attributed_to_the_kill() {
        // The camera sent 1000. The first detector received 0..=399 and was killed while frames
        // 400..=404 were in its queue; when its port was removed the camera had sent 405; the
        // next 15 went to no subscriber; the second detector was ready when the camera had sent
        // 420 and received 420..=999.
        let c = camera(Camera {
            frames: 1000,
            frames_unread: 15,
            ..Camera::default()
        });
        let d = front(FrontEnd {
            frames: 980,
            measurements: 980,
            ..FrontEnd::default()
        });
        let e = estimator(Estimator {
            measurements: 980,
            estimates: 980,
            ..Estimator::default()
        });
        let kill = Kill {
            role: Role::Detector,
            process: "detector".into(),
            t_s: 8.0,
            signal: Some(9),
            victim: map(&FrontEnd {
                frames: 400,
                measurements: 400,
                next_frame_seq: 400,
                ..FrontEnd::default()
            }
            .list()),
            at_kill: Peers {
                camera: board(
                    7,
                    &Camera {
                        frames: 405,
                        ..Camera::default()
                    }
                    .list(),
                ),
                detector: None,
                estimator: board(
                    8,
                    &Estimator {
                        next_measurement_seq: 400,
                        ..Estimator::default()
                    }
                    .list(),
                ),
            },
            at_replacement: Some(Peers {
                camera: board(
                    7,
                    &Camera {
                        frames: 420,
                        frames_unread: 15,
                        ..Camera::default()
                    }
                    .list(),
                ),
                ..Peers::default()
            }),
        };
        let a = reconciled(&c, &d, &e, std::slice::from_ref(&kill));
        assert!(a.reconciled, "{:?}", a.why_not);
        assert_eq!(a.lost, map(&[("no_detector", 15), ("killed:detector", 5)]));
        assert_eq!(a.sent, a.estimated + a.lost.values().sum::<u64>());
        assert_eq!(
            a.kills[0].frames_bound, 7,
            "5 in flight, +1 counted unsent, +1 unanswered; the 15 until the replacement were counted"
        );
        // More lost than the kill can explain: 10 frames the detector never received were
        // neither in flight nor counted by anyone.
        let d_short = front(FrontEnd {
            frames: 970,
            measurements: 970,
            ..FrontEnd::default()
        });
        let e_short = estimator(Estimator {
            measurements: 970,
            estimates: 970,
            ..Estimator::default()
        });
        let a = reconciled(&c, &d_short, &e_short, &[kill]);
        assert!(!a.reconciled);
        assert!(
            a.why_not[0].contains("more not counted than the kills"),
            "{:?}",
            a.why_not
        );
    }

    #[test]
    fn measurements_in_flight_when_the_estimator_is_killed_are_attributed_to_it() {
        let c = camera(Camera {
            frames: 500,
            ..Camera::default()
        });
        let d = front(FrontEnd {
            frames: 500,
            measurements: 500,
            ..FrontEnd::default()
        });
        // The first estimator received 0..=199; the detector had published 202 when its port
        // went; the second one received the rest from 202 on (its first measurement is seq 202:
        // no gap counted across the restart).
        // Its replacement was ready when the detector had published 212 and received 212 on:
        // the 10 in between reached only the launcher's own sampler, and count for the kill.
        let e = estimator(Estimator {
            measurements: 488,
            estimates: 487,
            ..Estimator::default()
        });
        let kill = Kill {
            role: Role::Estimator,
            process: "estimator".into(),
            t_s: 4.0,
            signal: Some(9),
            victim: map(&Estimator {
                measurements: 200,
                estimates: 199,
                next_measurement_seq: 200,
                ..Estimator::default()
            }
            .list()),
            at_kill: Peers {
                camera: board(
                    3,
                    &Camera {
                        frames: 202,
                        ..Camera::default()
                    }
                    .list(),
                ),
                detector: board(
                    4,
                    &FrontEnd {
                        measurements: 202,
                        ..FrontEnd::default()
                    }
                    .list(),
                ),
                estimator: None,
            },
            at_replacement: Some(Peers {
                detector: board(
                    4,
                    &FrontEnd {
                        measurements: 212,
                        ..FrontEnd::default()
                    }
                    .list(),
                ),
                ..Peers::default()
            }),
        };
        let a = reconciled(&c, &d, &e, std::slice::from_ref(&kill));
        assert!(a.reconciled, "{:?}", a.why_not);
        assert_eq!(a.lost, map(&[("killed:estimator", 12)]));
        // Without the replacement's reading the 10 have no cause.
        let early = Kill {
            at_replacement: None,
            ..kill
        };
        assert!(!reconciled(&c, &d, &e, &[early]).reconciled);
    }

    #[test]
    fn counts_that_are_not_exact_are_never_reconciled() {
        let (c, mut d, e) = clean();
        d.exact = false;
        let a = reconciled(&c, &d, &e, &[]);
        assert!(!a.reconciled);
        assert!(
            a.why_not[0].contains("front end `detector`'s counts are not exact"),
            "{:?}",
            a.why_not
        );
    }
}

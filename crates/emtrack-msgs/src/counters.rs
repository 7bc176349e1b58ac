//! The counters each process publishes about its own work, as a contract: one module per
//! producer, one struct per set of counters, the board names made from the field names.
//!
//! A process keeps its counts in these structs and writes [`list`](camera::Camera::list) to its
//! counter board (`emtrack_bus::counters`); the launcher reads them back with
//! [`read`](camera::Camera::read), which refuses a board that lacks one of them by name. So a
//! counter renamed in a producer is renamed for every reader at compile time, and a front end
//! in another language that publishes the wrong name is told which one (docs/messages.md lists
//! them; a test holds that list and `examples/python/detector.py` against [`front_end`]).
//!
//! A board slot holds a name of at most [`NAME_BYTES`] bytes; every name here fits (tested).

use std::collections::BTreeMap;

/// The longest counter name a board slot holds, bytes.
pub const NAME_BYTES: usize = 24;

/// Counters one process's board holds (its own and `restarted`; a camera's source adds a few
/// of its own, checked where they are listed).
pub const BOARD_SLOTS: usize = 48;

/// The counter every process's board carries beside its own: 1 when this incarnation is a
/// restart (summed over a run's incarnations it counts the restarts).
pub const RESTARTED: &str = "restarted";

/// A counter a producer was expected to publish and did not.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Missing(pub &'static str);

impl std::fmt::Display for Missing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "no counter `{}`", self.0)
    }
}

impl std::error::Error for Missing {}

/// A set of counters one producer publishes ([`counters!`]'s structs): read back from a board.
pub trait CounterSet: Sized + Copy + Default {
    /// The counters from a board (name → value); the first one absent is the error.
    fn read(board: &BTreeMap<String, u64>) -> Result<Self, Missing>;
}

/// Declares a set of counters: the struct (every field a `u64` count), its board names and
/// the conversions to and from a board ([`CounterSet`]).
macro_rules! counters {
    ($(#[$meta:meta])* $name:ident { $($(#[$field_meta:meta])* $field:ident),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize)]
        pub struct $name {
            $($(#[$field_meta])* pub $field: u64,)+
        }

        impl $name {
            /// How many counters the set has.
            pub const COUNT: usize = [$(stringify!($field)),+].len();
            /// Their board names, in board order.
            pub const NAMES: [&'static str; Self::COUNT] = [$(stringify!($field)),+];

            /// The counters under their board names.
            pub fn list(&self) -> [(&'static str, u64); Self::COUNT] {
                [$((stringify!($field), self.$field)),+]
            }

            /// The counters from a board (name → value); the first one absent is the error.
            pub fn read(board: &BTreeMap<String, u64>) -> Result<Self, Missing> {
                Ok(Self {
                    $($field: *board
                        .get(stringify!($field))
                        .ok_or(Missing(stringify!($field)))?,)+
                })
            }
        }

        impl CounterSet for $name {
            fn read(board: &BTreeMap<String, u64>) -> Result<Self, Missing> {
                $name::read(board)
            }
        }
    };
}

/// The camera process.
pub mod camera {
    use super::*;

    counters! {
        /// What the camera sent. Its source adds counters of its own beside these (skipped
        /// poses, a pipe command's restarts, ...: see the source's docs).
        Camera {
            /// Frames sent: the next frame's `seq`, counted before it is sent.
            frames,
            /// Of which sent while no front end was subscribed.
            frames_unread,
            /// Frames that could not be sent for want of a shared-memory sample (never
            /// numbered).
            loan_failures,
            /// Sensor poses published (a scripted rig only).
            poses,
        }
    }
}

/// Every front end (`emtrack-detector`, `emtrack-peak-detector`, a detector in another
/// language): what the launcher reconciles a run's first two hops from.
pub mod front_end {
    use super::*;

    counters! {
        /// A front end's frames in and measurements out.
        FrontEnd {
            /// Frames received.
            frames,
            /// Measurements published: exactly one per frame received.
            measurements,
            /// Of which published while no estimator was subscribed.
            measurements_unread,
            /// Measurements with a detection.
            detections,
            /// Frames refused (each still answered by a measurement saying why).
            rejected,
            /// Frames the camera sent that this front end never received (gaps in the frames'
            /// `seq`).
            dropped,
            /// `seq + 1` of the last frame received (0: none yet).
            next_frame_seq,
        }
    }
}

/// `emtrack-detector`, beside its [`front_end`] counters.
pub mod detector {
    use super::*;

    counters! {
        /// Why frames were refused, and what the detector noticed about them.
        Detector {
            /// Refused: width, height or stride disagree with the camera model or the payload.
            rejected_wrong_size,
            /// Refused: a pixel format the detector does not read.
            rejected_unknown_format,
            /// Refused: a header of another layout version.
            rejected_wrong_version,
            /// Refused: a stamp not after the previous frame's.
            rejected_stamp_backwards,
            /// Frames whose pixels were read in place from a `/dev/shm` mapping.
            zero_copy_frames,
            /// Detections whose pixel had no bearing in the camera model.
            bearing_failures,
            /// Frames found waiting on the frame deadline, with no notification (a lost
            /// wake-up; 0 in a healthy run).
            received_on_deadline,
            /// MONO16 frames whose payload was not 2-byte aligned, read through a copy.
            frames_realigned,
            /// Strengths flagged invalid because the camera's exposure is not fixed.
            strength_auto_exposure,
            /// Image patches published (`[patch]`).
            patches,
            /// Candidate lists published (`[candidates]`: one per frame).
            candidate_lists,
            /// Candidates found beyond `max_candidates` (or the component limit), summed over
            /// the lists: counted in each list, not measured.
            candidates_overflow,
            /// Frames where no spot could stand out of the background (`blinded`).
            blinded_frames,
            /// Components inside a brighter candidate's photometry window (one spot broken by
            /// noise, or touching lights), summed over the lists: counted, not listed twice.
            candidates_merged,
        }
    }
}

/// `emtrack-estimator`.
pub mod estimator {
    use super::*;

    counters! {
        /// The estimator's measurements in, estimates out, and what the tracker did.
        Estimator {
            /// Measurements received.
            measurements,
            /// Estimates published: one per measurement received, plus the coasting ones.
            estimates,
            /// Of which published while no consumer was subscribed.
            estimates_unread,
            /// Coasting estimates published while no measurement arrived.
            coasted,
            /// Poses accepted.
            poses,
            /// Poses refused (NaN, non-unit quaternion, stamp not increasing, other version).
            poses_rejected,
            /// Measurements without a pose at their stamp.
            no_pose,
            /// Measurements refused by the tracker or of another version.
            invalid,
            /// Measurements the front end published that never arrived (gaps in their `seq`).
            measurements_missed,
            /// `seq + 1` of the last measurement received (0: none yet).
            next_measurement_seq,
            /// Updates with bearing and strength.
            full_updates,
            /// Updates with the bearing alone.
            bearing_only_updates,
            /// Measurements refused by the gate.
            gated,
            /// Track initializations.
            initializations,
            /// Tracks lost.
            losses,
            /// Strengths refused by the strength check.
            strength_rejected,
            /// Times the strength was locked out after repeated refusals.
            strength_lockouts,
            /// Measurements found waiting on a coasting deadline, with no notification.
            received_on_deadline,
            /// Operator commands applied.
            commands,
            /// Operator commands refused.
            commands_refused,
            /// Updates refused because the numbers failed (a covariance not positive definite).
            numerical_failures,
        }
    }

    counters! {
        /// The multi-target tracker's work (`[multitarget]`): candidate lists in, a fate for every
        /// candidate, a cause for every track's end. Beside [`Estimator`] on the same board.
        Tracks {
            /// Candidate lists used (one per measurement, matched by `frame_seq`).
            candidate_lists,
            /// Lists refused whole (another version, NaN, a spot twice, a count beyond capacity).
            lists_refused,
            /// Measurements whose frame's candidate list never arrived: the tracks coasted.
            lists_missing,
            /// Candidates offered to the tracker.
            candidates,
            /// Of which: updated a track.
            associated,
            /// Started a tentative track.
            initiated,
            /// Extended spots (a glare, a window): clutter by their shape.
            extended,
            /// Unassigned but inside a track's gate: clutter beside a track.
            beside_track,
            /// Unassigned, outside every gate, the tracker full.
            track_capacity,
            /// Refused by the candidate checks.
            invalid_candidates,
            /// Part of a blinded frame.
            blinded_candidates,
            /// Tracks started.
            tracks_started,
            /// Tracks confirmed.
            tracks_confirmed,
            /// Tracks ended, tentative, not confirmed in time.
            ended_not_confirmed,
            /// Tracks ended by coasting too long.
            ended_coasted,
            /// Tracks ended diverged or numerically failed.
            ended_failed,
            /// Changes of the pursued track (chosen, released, commanded): each is an event.
            selections,
        }
    }

    impl Tracks {
        /// Candidates that ended with some fate: equal to `candidates` when every candidate
        /// is accounted for.
        pub fn fated(&self) -> u64 {
            self.associated
                + self.initiated
                + self.extended
                + self.beside_track
                + self.track_capacity
                + self.invalid_candidates
                + self.blinded_candidates
        }
    }
}

/// `emtrack-planner` (on the vehicle).
pub mod planner {
    use super::*;

    counters! {
        /// Estimates in, commands out.
        Planner {
            /// Estimates received.
            estimates,
            /// Valid commands published (one command per estimate).
            commands_valid,
            /// Estimates the planner missed (gaps in their `seq`).
            estimates_missed,
        }
    }
}

/// `emtrack-vehicle`: its own counters, its command gate's, and its link's.
pub mod vehicle {
    use super::*;

    counters! {
        /// What every link of the vehicle counts.
        Vehicle {
            /// Sensor poses published (the next pose's `seq`).
            poses,
            /// Planner commands received.
            commands,
        }
    }

    counters! {
        /// What the command gate saw and did.
        Gate {
            /// Valid commands accepted.
            commands_accepted,
            /// Commands marked invalid by the planner (held).
            commands_invalid,
            /// Commands with a NaN or infinite velocity (refused).
            refused_nonfinite,
            /// Commands over `max_speed_mps` (refused).
            refused_overspeed,
            /// Times a valid command expired without a successor.
            command_timeouts,
            /// Times the gate released after holding.
            releases,
        }
    }

    counters! {
        /// The simulated links: a multirotor, a script, a recorded pose list.
        Simulated {
            /// Clock ticks spent flying a command.
            ticks_flying,
            /// Clock ticks spent holding.
            ticks_holding,
            /// Clock ticks spent released.
            ticks_released,
            /// Clock ticks on the script.
            ticks_scripted,
            /// 1 once a replayed recording has no more poses.
            recording_ended,
        }
    }

    counters! {
        /// The faults a simulated or replayed link injects into its poses (`faults`).
        Faults {
            /// Bad poses injected.
            faults_injected,
        }
    }

    counters! {
        /// The MAVLink link to an autopilot.
        Mavlink {
            /// Velocity setpoints sent.
            setpoints,
            /// Of which zero (holding).
            setpoints_zero,
            /// Autopilot heartbeats received.
            heartbeats,
            /// Times the autopilot's heartbeat was lost.
            heartbeat_losses,
            /// Pose messages from the autopilot.
            pose_messages,
            /// Messages from another system or component.
            rejected_foreign,
            /// Messages with a value not finite.
            rejected_nonfinite,
            /// Messages with a quaternion not of unit length.
            rejected_quaternion,
            /// Messages stamped before their predecessor.
            rejected_time_backwards,
            /// Messages the decoder cannot use.
            rejected_unusable,
            /// Poses while the heartbeat was lost.
            rejected_no_heartbeat,
            /// Poses before the clocks were synchronised.
            rejected_unsynced,
            /// Bytes that were no message of the common dialect.
            garbled,
            /// The autopilot's clock ahead of this one, µs (one of the two is 0).
            clock_ahead_us,
            /// The autopilot's clock behind this one, µs.
            clock_behind_us,
            /// The last TIMESYNC round trip, µs.
            timesync_rtt_us,
        }
    }

    counters! {
        /// The ROS 2 pose link.
        Ros2Pose {
            /// Samples received.
            ros2_samples,
            /// Refused: another type or type hash on the topic's key.
            ros2_refused_type_hash,
            /// Refused: no rmw_zenoh attachment.
            ros2_refused_attachment,
            /// Refused: not one `PoseStamped` in CDR.
            ros2_refused_cdr,
            /// Refused: another `header.frame_id`.
            ros2_refused_frame_id,
            /// Refused: not finite, or a quaternion not of unit length.
            ros2_refused_invalid,
            /// Refused: stamped too far from now.
            ros2_refused_stale,
            /// Refused: stamped at or before the previous pose.
            ros2_refused_backwards,
            /// Samples dropped because the loop's queue was full.
            ros2_queue_full,
        }
    }
}

/// `emtrack-gateway`.
pub mod gateway {
    use super::*;

    counters! {
        /// What the gateway forwarded, answered and refused.
        Gateway {
            /// Estimates published on Zenoh.
            estimates,
            /// Statuses published on Zenoh.
            statuses,
            /// Image patches published.
            patches,
            /// Truths published (a simulated run).
            truths,
            /// Patches of a kind or format with no remote name.
            patches_refused,
            /// Operator commands the estimator applied.
            commands_applied,
            /// Operator commands refused (malformed, or by the estimator).
            commands_refused,
            /// Operator commands over the rate limit.
            commands_rate_limited,
            /// Commands sent on the public (unauthenticated) session.
            commands_unauthenticated,
            /// Liveliness tokens declared.
            tokens_declared,
            /// Liveliness tokens withdrawn.
            tokens_withdrawn,
            /// Estimates published as ROS 2 pose and odometry.
            ros2_estimates,
            /// Estimates without a state (no ROS 2 form).
            ros2_no_state,
            /// Planner commands published as ROS 2 `cmd_vel`.
            ros2_commands,
            /// ROS 2 diagnostics published.
            ros2_diagnostics,
            /// Sensor poses published on ROS 2 `/tf`.
            ros2_transforms,
            /// Replies that failed.
            replies_failed,
            /// Puts that failed.
            puts_failed,
            /// Liveliness token declarations that failed.
            tokens_failed,
            /// Commands that could not be forwarded to the estimator.
            commands_not_forwarded,
            /// Reads of a local service that failed.
            reads_failed,
        }
    }
}

/// `emtrack-recorder`.
pub mod recorder {
    use super::*;

    counters! {
        /// What the recorder received, lost and wrote.
        Recorder {
            /// Frames recorded.
            frames,
            /// Frames lost to the recorder (gaps in their `seq`).
            frames_lost,
            /// Poses recorded.
            poses,
            /// Poses lost to the recorder.
            poses_lost,
            /// Measurements recorded.
            measurements,
            /// Measurements lost to the recorder.
            measurements_lost,
            /// Estimates recorded.
            estimates,
            /// Estimates lost to the recorder.
            estimates_lost,
            /// Estimator inputs recorded.
            estimator_inputs,
            /// Estimator inputs lost to the recorder.
            estimator_inputs_lost,
            /// Truths recorded.
            truths,
            /// Truths lost to the recorder.
            truths_lost,
            /// Velocity commands recorded.
            commands,
            /// Images written to the view.
            images,
            /// Messages written.
            messages,
            /// Of which in chunks handed to the kernel.
            messages_durable,
            /// Write failures (the first ends the recording).
            write_failures,
            /// Messages that arrived after the recording ended.
            unrecorded,
            /// Messages that could not be encoded.
            encode_failures,
            /// 1 when the file is written with `O_DIRECT`.
            direct_io,
            /// Chunks completed.
            flushes,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_fits_a_board_slot_and_none_repeats_within_a_board() {
        let boards: [(&str, Vec<&str>); 7] = [
            ("camera", camera::Camera::NAMES.to_vec()),
            (
                "detector",
                [
                    front_end::FrontEnd::NAMES.as_slice(),
                    &detector::Detector::NAMES,
                ]
                .concat(),
            ),
            (
                "estimator",
                [
                    estimator::Estimator::NAMES.as_slice(),
                    &estimator::Tracks::NAMES,
                ]
                .concat(),
            ),
            ("planner", planner::Planner::NAMES.to_vec()),
            (
                "vehicle",
                [
                    vehicle::Vehicle::NAMES.as_slice(),
                    &vehicle::Gate::NAMES,
                    &vehicle::Simulated::NAMES,
                    &vehicle::Faults::NAMES,
                    &vehicle::Mavlink::NAMES,
                    &vehicle::Ros2Pose::NAMES,
                ]
                .concat(),
            ),
            ("gateway", gateway::Gateway::NAMES.to_vec()),
            ("recorder", recorder::Recorder::NAMES.to_vec()),
        ];
        for (board, names) in boards {
            assert!(
                names.len() < BOARD_SLOTS,
                "{board}: {} counters and `restarted` overflow a board",
                names.len()
            );
            let mut seen = std::collections::BTreeSet::new();
            for name in names.iter().copied().chain([RESTARTED]) {
                assert!(name.len() <= NAME_BYTES, "{board}: `{name}` is too long");
                assert!(seen.insert(name), "{board}: `{name}` twice");
            }
        }
    }

    #[test]
    fn a_board_reads_back_and_a_missing_counter_is_named() {
        let c = planner::Planner {
            estimates: 7,
            commands_valid: 5,
            estimates_missed: 1,
        };
        let mut board: BTreeMap<String, u64> = c
            .list()
            .iter()
            .map(|(n, v)| ((*n).to_owned(), *v))
            .collect();
        assert_eq!(planner::Planner::read(&board), Ok(c));
        board.remove("commands_valid");
        assert_eq!(
            planner::Planner::read(&board),
            Err(Missing("commands_valid"))
        );
    }
}

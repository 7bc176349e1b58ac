//! The sources that make their poses here: `sim`, either a [`Multirotor`] flying the gate's
//! setpoints or a scripted path ([`ScriptedSensor`], the paper's open-loop scenarios), its pose
//! published at `pose_rate_hz` on this computer's clock; and `files`, a recorded pose list
//! ([`PoseReplay`]). One loop: commands are read and judged by the gate whatever moves the
//! vehicle, so its counters are true for every source.

use std::time::Duration;

use anyhow::Result;
use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{monotonic_ns, run_epoch_ns};
use emtrack_core::frames::CameraMount;
use emtrack_core::geometry::{Vec3, quaternion_to_wxyz};
use emtrack_msgs::SensorPose;
use emtrack_sim::ScriptedSensor;
use serde::Deserialize;

use crate::gate::{CommandGate, Setpoint};
use crate::multirotor::Multirotor;
use crate::replay::PoseReplay;
use crate::{Heading, Ports, SourceKind, VehicleConfig, YawMode, sensor_pose};

/// Bad poses to publish (simulation only), to prove that every consumer of the pose counts and
/// refuses them rather than tracking with them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseFaults {
    /// Every n-th pose is bad (cycling NaN position, non-unit quaternion, stamp going back);
    /// 0 never.
    pub bad_pose_every: u64,
}

/// Spoils every `bad_pose_every`-th pose.
#[derive(Debug, Default)]
struct FaultInjector {
    every: u64,
    poses: u64,
    last_good_stamp_ns: u64,
    injected: u64,
}

impl FaultInjector {
    fn apply(&mut self, pose: &mut SensorPose) {
        self.poses += 1;
        if self.every > 0 && self.poses.is_multiple_of(self.every) {
            self.injected += 1;
            match (self.poses / self.every) % 3 {
                0 => pose.position[1] = f64::NAN,
                1 => pose.orientation_wxyz[0] *= 1.5,
                _ => pose.stamp_ns = self.last_good_stamp_ns.saturating_sub(1_000_000),
            }
        } else {
            self.last_good_stamp_ns = pose.stamp_ns;
        }
    }
}

/// What the simulated vehicle did, for its counter board.
#[derive(Debug, Default)]
struct Tally {
    /// Poses published (the next pose's `seq`).
    poses: u64,
    /// Commands received.
    commands: u64,
    /// Clock ticks spent flying a command, holding, released, and on the script.
    flying: u64,
    holding: u64,
    released: u64,
    scripted: u64,
    /// 1 once a replayed recording has no more poses.
    recording_ended: u64,
}

impl Tally {
    fn counters(&self, gate: &CommandGate, faults: &FaultInjector) -> Vec<(&'static str, u64)> {
        let mut c = crate::base_counters(self.poses, self.commands, gate);
        c.extend([
            ("ticks_flying", self.flying),
            ("ticks_holding", self.holding),
            ("ticks_released", self.released),
            ("ticks_scripted", self.scripted),
            ("recording_ended", self.recording_ended),
            ("faults_injected", faults.injected),
        ]);
        c
    }
}

/// How the simulated vehicle moves.
enum Flight {
    /// A multirotor flying the gate's setpoints.
    Commanded {
        vehicle: Multirotor,
        heading: Heading,
        start_yaw: f64,
        last_step: u64,
    },
    /// The script's camera path, in time since `epoch_ns`: the commands are read and judged by
    /// the gate (its counters stay true) but never flown.
    Scripted {
        script: ScriptedSensor,
        epoch_ns: u64,
    },
    /// A recorded pose list: the commands are judged, never flown.
    Replayed(PoseReplay),
}

impl Flight {
    fn new(config: &VehicleConfig, mount: &CameraMount, now: u64) -> Result<Self> {
        if config.source == SourceKind::Files {
            let Some(files) = &config.files else {
                anyhow::bail!("checked: `source = \"files\"` has a [files] table");
            };
            return Ok(Flight::Replayed(PoseReplay::open(
                files,
                std::path::Path::new("."),
                mount,
            )?));
        }
        Ok(match (&config.script, config.start_enu) {
            (Some(script), _) => Flight::Scripted {
                script: ScriptedSensor::new(script)?,
                // The run's start: the camera's world counts from it too, and a restarted vehicle
                // continues the script rather than starting it over.
                epoch_ns: run_epoch_ns().unwrap_or(now),
            },
            (None, Some(start)) => {
                let start_yaw = config.start_yaw_deg.to_radians();
                Flight::Commanded {
                    vehicle: Multirotor::new(config.multirotor, Vec3::from(start), start_yaw),
                    heading: Heading::default(),
                    start_yaw,
                    last_step: now,
                }
            }
            (None, None) => anyhow::bail!("checked: a commanded flight has `start_enu`"),
        })
    }

    /// Moves to `now` and emits the sensor poses due (every field but `seq`): one for a flight,
    /// those the recording holds up to now for a replay.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        config: &VehicleConfig,
        ports: &Ports,
        mount: &CameraMount,
        gate: &mut CommandGate,
        tally: &mut Tally,
        now: u64,
        emit: &mut dyn FnMut(SensorPose),
    ) -> Result<()> {
        // Every flight keeps the gate's state and counters current; only a commanded one flies
        // what it says.
        let setpoint = gate.setpoint(now);
        match self {
            Flight::Commanded {
                vehicle,
                heading,
                start_yaw,
                last_step,
            } => {
                if config.yaw == YawMode::TowardEstimate {
                    heading.update(&ports.estimates, &vehicle.position);
                }
                let velocity = match setpoint {
                    Setpoint::Velocity(v) => {
                        tally.flying += 1;
                        Some(v)
                    }
                    // The simulated autopilot's failsafe is a hover, as holding is.
                    Setpoint::Hold => {
                        tally.holding += 1;
                        None
                    }
                    Setpoint::Release => {
                        tally.released += 1;
                        None
                    }
                };
                let dt = now.saturating_sub(*last_step) as f64 * 1e-9;
                *last_step = now;
                let want_yaw = match config.yaw {
                    YawMode::Fixed => Some(*start_yaw),
                    YawMode::TowardEstimate => heading.get(),
                };
                vehicle.step(dt, velocity, want_yaw);
                emit(sensor_pose(
                    mount,
                    0,
                    now,
                    &vehicle.position,
                    &vehicle.attitude(),
                ));
            }
            Flight::Scripted { script, epoch_ns } => {
                tally.scripted += 1;
                let t = now.saturating_sub(*epoch_ns) as f64 * 1e-9;
                // The script is the camera's own path (an ideal gimbal aims it): no mounting.
                let (position, attitude) = script.pose_at(t)?;
                emit(SensorPose::new(
                    now,
                    position.into(),
                    quaternion_to_wxyz(&attitude),
                ));
            }
            Flight::Replayed(replay) => {
                replay.due(now, emit);
                if replay.ended() && tally.recording_ended == 0 {
                    tally.recording_ended = 1;
                    tracing::info!("the recording has no more poses");
                }
            }
        }
        Ok(())
    }
}

/// The loop's sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Commands,
    Clock,
    Status,
}

/// Flies the simulated vehicle, or replays the recording, until SIGINT/SIGTERM.
pub(crate) fn fly(config: &VehicleConfig, ports: &Ports, mount: &CameraMount) -> Result<()> {
    let mut flight = Flight::new(config, mount, monotonic_ns())?;
    let mut gate = CommandGate::new(config.gate, monotonic_ns());
    let mut tally = Tally::default();
    let mut faults = FaultInjector {
        every: config.faults.bad_pose_every,
        ..FaultInjector::default()
    };
    let status = &ports.status;
    status.ready(&tally.counters(&gate, &faults))?;
    let mut failure = None;
    let mut events = EventLoop::new();
    events
        .input(Key::Commands, ports.commands.listener())
        .tick(
            Key::Clock,
            Duration::from_secs_f64(1.0 / config.pose_rate_hz),
        )?
        .tick(Key::Status, Duration::from_secs(1))?;
    events.run(|wake| {
        let now = monotonic_ns();
        match wake {
            Wake::Input(_) => {
                if let Err(e) = ports.offer_commands(&mut gate, now, &mut tally.commands) {
                    failure = Some(e.into());
                }
            }
            Wake::Tick(Key::Clock) => {
                let mut sent = tally.poses;
                let mut send_failed = None;
                let stepped = flight.step(
                    config,
                    ports,
                    mount,
                    &mut gate,
                    &mut tally,
                    now,
                    &mut |mut pose| {
                        pose.seq = sent;
                        faults.apply(&mut pose);
                        match ports.poses.send(pose) {
                            Ok(_) => sent += 1,
                            Err(e) => send_failed = Some(e),
                        }
                    },
                );
                tally.poses = sent;
                if let Err(e) = stepped {
                    failure = Some(e);
                } else if let Some(e) = send_failed {
                    failure = Some(e.into());
                }
                status.record(&tally.counters(&gate, &faults));
            }
            Wake::Tick(_) | Wake::Silent(_) | Wake::ChildExited(_) => {
                status.heartbeat(
                    emtrack_msgs::process_state::READY,
                    &tally.counters(&gate, &faults),
                );
            }
        }
        Flow::stop_if(failure.is_some())
    })?;
    status.stopped(&tally.counters(&gate, &faults))?;
    failure.map_or(Ok(()), Err)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(stamp_ns: u64) -> SensorPose {
        SensorPose::new(stamp_ns, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0])
    }

    #[test]
    fn every_nth_pose_is_spoiled_in_each_of_three_ways() {
        let mut faults = FaultInjector {
            every: 10,
            ..FaultInjector::default()
        };
        let poses: Vec<SensorPose> = (1..=300u64)
            .map(|k| {
                let mut p = pose(k * 5_000_000);
                faults.apply(&mut p);
                p
            })
            .collect();
        assert_eq!(faults.injected, 30);
        let (mut nan, mut not_unit, mut back) = (0, 0, 0);
        for w in poses.windows(2) {
            let q = w[1].orientation_wxyz;
            nan += usize::from(w[1].position.iter().any(|v| !v.is_finite()));
            not_unit +=
                usize::from((q.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).abs() > 1e-3);
            back += usize::from(w[1].stamp_ns <= w[0].stamp_ns);
        }
        assert_eq!((nan, not_unit, back), (10, 10, 10));
        // The good poses are untouched.
        assert_eq!(poses[0], pose(5_000_000));
    }
}

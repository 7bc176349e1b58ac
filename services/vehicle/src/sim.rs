//! The links that make their poses here, on the vehicle's clock tick at `pose_rate_hz`:
//!
//! - `sim`: a [`Multirotor`] flying the gate's setpoints ([`SimLink`]);
//! - `script`: a scenario's scripted camera path ([`ScriptLink`], the paper's open-loop
//!   scenarios), whose commands are judged by the gate but never flown;
//! - `files`: a recorded pose list ([`FilesLink`], [`crate::replay`]), likewise.
//!
//! Every one keeps the gate's state current on each tick, so its counters are true whatever
//! moves the vehicle. [`FaultInjector`] spoils every n-th of their poses for the tests.

use std::time::Duration;

use anyhow::Result;
use emtrack_bus::run_epoch_ns;
use emtrack_core::geometry::quaternion_to_wxyz;
use emtrack_msgs::SensorPose;
use emtrack_msgs::counters::vehicle::{Faults, Simulated};
use emtrack_pursuit::multirotor::SimVehicleConfig;
use emtrack_pursuit::{Multirotor, Setpoint, YawMode};
use emtrack_sim::ScriptedSensor;
use serde::Deserialize;

use crate::link::{Io, Link, LinkSources, LinkWake};
use crate::replay::PoseReplay;

/// Bad poses to publish (simulated and replayed links only), to prove that every consumer of
/// the pose counts and refuses them rather than tracking with them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseFaults {
    /// Every n-th pose is bad (cycling NaN position, non-unit quaternion, stamp going back);
    /// 0 never.
    pub bad_pose_every: u64,
}

/// Spoils every `bad_pose_every`-th pose.
#[derive(Debug, Default)]
pub(crate) struct FaultInjector {
    every: u64,
    poses: u64,
    last_good_stamp_ns: u64,
    injected: u64,
}

impl FaultInjector {
    /// Spoils every `faults.bad_pose_every`-th pose from now on.
    pub fn new(faults: PoseFaults) -> Self {
        Self {
            every: faults.bad_pose_every,
            ..Self::default()
        }
    }

    /// Spoils `pose` if its turn has come.
    pub fn apply(&mut self, pose: &mut SensorPose) {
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

    /// What it injected.
    pub fn counters(&self) -> Faults {
        Faults {
            faults_injected: self.injected,
        }
    }
}

/// The clock of the simulated links: one tick per pose.
fn clock(pose_rate_hz: f64) -> LinkSources {
    LinkSources {
        doorbell: None,
        ticks: vec![Duration::from_secs_f64(1.0 / pose_rate_hz)],
    }
}

/// A multirotor flying the gate's setpoints, from `[source.sim]`.
pub(crate) struct SimLink {
    vehicle: Multirotor,
    start_yaw: f64,
    last_step: u64,
    pose_rate_hz: f64,
    counters: Simulated,
}

impl SimLink {
    /// The multirotor at its configured start, its clock started at `now_ns`.
    pub fn new(config: &SimVehicleConfig, pose_rate_hz: f64, now_ns: u64) -> Self {
        Self {
            vehicle: config.multirotor(),
            start_yaw: config.start_yaw_deg.to_radians(),
            last_step: now_ns,
            pose_rate_hz,
            counters: Simulated::default(),
        }
    }
}

impl Link for SimLink {
    fn sources(&mut self) -> LinkSources {
        clock(self.pose_rate_hz)
    }

    fn wake(&mut self, _: LinkWake, io: &mut Io<'_>) -> Result<()> {
        let velocity = match io.gate.setpoint(io.now) {
            Setpoint::Velocity(v) => {
                self.counters.ticks_flying += 1;
                Some(v)
            }
            // The simulated autopilot's failsafe is a hover, as holding is.
            Setpoint::Hold => {
                self.counters.ticks_holding += 1;
                None
            }
            Setpoint::Release => {
                self.counters.ticks_released += 1;
                None
            }
        };
        let dt = io.now.saturating_sub(self.last_step) as f64 * 1e-9;
        self.last_step = io.now;
        let want_yaw = match io.yaw() {
            YawMode::Fixed => Some(self.start_yaw),
            YawMode::TowardEstimate => io.face(&self.vehicle.position),
        };
        self.vehicle.step(dt, velocity, want_yaw);
        let (position, attitude) = (self.vehicle.position, self.vehicle.attitude());
        io.body(io.now, &position, &attitude);
        Ok(())
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.counters.list().to_vec()
    }
}

/// A scenario's scripted camera path, in time since the run's start: the commands are read and
/// judged by the gate (its counters stay true) but never flown.
pub(crate) struct ScriptLink {
    script: ScriptedSensor,
    epoch_ns: u64,
    pose_rate_hz: f64,
    counters: Simulated,
}

impl ScriptLink {
    /// The script, from the run's start (the camera's world counts from it too, and a restarted
    /// vehicle continues the script rather than starting it over), or from `now_ns`.
    pub fn new(script: ScriptedSensor, pose_rate_hz: f64, now_ns: u64) -> Self {
        Self {
            script,
            epoch_ns: run_epoch_ns().unwrap_or(now_ns),
            pose_rate_hz,
            counters: Simulated::default(),
        }
    }
}

impl Link for ScriptLink {
    fn sources(&mut self) -> LinkSources {
        clock(self.pose_rate_hz)
    }

    fn wake(&mut self, _: LinkWake, io: &mut Io<'_>) -> Result<()> {
        io.gate.setpoint(io.now);
        self.counters.ticks_scripted += 1;
        let t = io.now.saturating_sub(self.epoch_ns) as f64 * 1e-9;
        // The script is the camera's own path (an ideal gimbal aims it): no mounting.
        let (position, attitude) = self.script.pose_at(t)?;
        io.sensor(SensorPose::new(
            io.now,
            position.into(),
            quaternion_to_wxyz(&attitude),
        ));
        Ok(())
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.counters.list().to_vec()
    }
}

/// A recorded pose list replayed at its rate: the commands are judged, never flown.
pub(crate) struct FilesLink {
    replay: PoseReplay,
    pose_rate_hz: f64,
    counters: Simulated,
}

impl FilesLink {
    /// Replays `replay`, looking for due poses `pose_rate_hz` times a second.
    pub fn new(replay: PoseReplay, pose_rate_hz: f64) -> Self {
        Self {
            replay,
            pose_rate_hz,
            counters: Simulated::default(),
        }
    }
}

impl Link for FilesLink {
    fn sources(&mut self) -> LinkSources {
        clock(self.pose_rate_hz)
    }

    fn wake(&mut self, _: LinkWake, io: &mut Io<'_>) -> Result<()> {
        io.gate.setpoint(io.now);
        let now = io.now;
        self.replay.due(now, |pose| io.sensor(pose));
        if self.replay.ended() && self.counters.recording_ended == 0 {
            self.counters.recording_ended = 1;
            tracing::info!("the recording has no more poses");
        }
        Ok(())
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.counters.list().to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(stamp_ns: u64) -> SensorPose {
        SensorPose::new(stamp_ns, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0])
    }

    #[test]
    fn every_nth_pose_is_spoiled_in_each_of_three_ways() {
        let mut faults = FaultInjector::new(PoseFaults { bad_pose_every: 10 });
        let poses: Vec<SensorPose> = (1..=300u64)
            .map(|k| {
                let mut p = pose(k * 5_000_000);
                faults.apply(&mut p);
                p
            })
            .collect();
        assert_eq!(faults.counters().faults_injected, 30);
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

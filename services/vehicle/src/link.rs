//! A vehicle link: where the vehicle's pose comes from and where the gate's setpoints go (a
//! simulated multirotor, a script, a recorded pose list, an autopilot over MAVLink, a
//! motion-capture topic over ROS 2). The vehicle's one loop ([`crate::Vehicle`]) owns what
//! every link shares — the command gate, the heading, the camera mounting, the sensor pose's
//! numbering and faults, the status — and hands a link an [`Io`] on each of its wakes.

use std::time::Duration;

use anyhow::Result;
use emtrack_bus::Sampler;
use emtrack_bus::event_loop::Doorbell;
use emtrack_core::frames::CameraMount;
use emtrack_core::geometry::{Vec3, quaternion_to_wxyz};
use emtrack_msgs::{Estimate, SensorPose};
use emtrack_pursuit::{CommandGate, YawMode, heading_to};
use nalgebra::UnitQuaternion;

/// What a link waits on besides the planner's commands: a doorbell its reader thread rings
/// (MAVLink, ROS 2) and ticks (the simulation's clock, MAVLink's setpoints).
#[derive(Debug, Default)]
pub(crate) struct LinkSources {
    /// Rung when the link has something to read.
    pub doorbell: Option<Doorbell>,
    /// Periodic ticks, by their index in [`Link::wake`]'s [`LinkWake::Tick`].
    pub ticks: Vec<Duration>,
}

/// Which of its sources woke a link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LinkWake {
    /// Its doorbell.
    Doorbell,
    /// Its tick `i` (of [`LinkSources::ticks`]).
    Tick(usize),
}

/// A vehicle link.
pub(crate) trait Link {
    /// Its sources (taken once, when the loop starts).
    fn sources(&mut self) -> LinkSources;
    /// One wake of one of its sources.
    fn wake(&mut self, wake: LinkWake, io: &mut Io<'_>) -> Result<()>;
    /// Its counters (`emtrack_msgs::counters::vehicle`).
    fn counters(&self) -> Vec<(&'static str, u64)>;
    /// Whether it is degraded at `now_ns` (the heartbeat's DEGRADED): while its autopilot or
    /// its pose stream is silent.
    fn degraded(&self, _now_ns: u64) -> bool {
        false
    }
}

/// The heading that faces the latest estimate, kept while there is no track.
#[derive(Debug, Default)]
pub(crate) struct Heading(Option<f64>);

impl Heading {
    /// Reads the estimates that arrived and faces the newest one from `position`.
    fn update(&mut self, estimates: &Sampler<Estimate>, position: &Vec3) {
        if let Err(e) = estimates.drain(|e| {
            if let Some(h) = heading_to(e, position) {
                self.0 = Some(h);
            }
        }) {
            tracing::warn!("reading estimates: {e}");
        }
    }
}

/// What the vehicle lends a link for one wake.
pub(crate) struct Io<'a> {
    /// Now, CLOCK_MONOTONIC, ns.
    pub now: u64,
    /// The one gate every link flies commands through.
    pub gate: &'a mut CommandGate,
    pub(crate) heading: &'a mut Heading,
    pub(crate) yaw: YawMode,
    pub(crate) estimates: &'a Sampler<Estimate>,
    pub(crate) mount: &'a CameraMount,
    /// Poses emitted on this wake, every field but `seq` (the vehicle numbers and sends them).
    pub(crate) emitted: &'a mut Vec<SensorPose>,
}

impl Io<'_> {
    /// How the vehicle turns.
    pub fn yaw(&self) -> YawMode {
        self.yaw
    }

    /// With `yaw = "toward_estimate"`, the heading (rad, counter-clockwise from east) that
    /// faces the newest estimate from `position`, or the last one while there is no track;
    /// `None` before any estimate, and with `yaw = "fixed"`.
    pub fn face(&mut self, position: &Vec3) -> Option<f64> {
        match self.yaw {
            YawMode::TowardEstimate => {
                self.heading.update(self.estimates, position);
                self.heading.0
            }
            YawMode::Fixed => None,
        }
    }

    /// Emits the pose of the vehicle body (FLU in ENU) at `stamp_ns`: through the camera's
    /// mounting, it is the sensor pose.
    pub fn body(&mut self, stamp_ns: u64, position: &Vec3, attitude: &UnitQuaternion<f64>) {
        self.emitted
            .push(sensor_pose(self.mount, stamp_ns, position, attitude));
    }

    /// Emits a sensor pose as it is (a script's camera path, a recorded or a motion-capture
    /// pose of the camera itself).
    pub fn sensor(&mut self, pose: SensorPose) {
        self.emitted.push(pose);
    }
}

/// The sensor pose message of vehicle pose `position`, `attitude` (ENU, `q_ENU←FLU`) through
/// `mount`, `seq` 0.
pub(crate) fn sensor_pose(
    mount: &CameraMount,
    stamp_ns: u64,
    position: &Vec3,
    attitude: &UnitQuaternion<f64>,
) -> SensorPose {
    let (position, attitude) = mount.sensor_pose(position, attitude);
    SensorPose::new(stamp_ns, position.into(), quaternion_to_wxyz(&attitude))
}

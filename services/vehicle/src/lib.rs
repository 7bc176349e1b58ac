//! The vehicle process: owns the sensor pose `<ns>/<sensor>/pose` and is the only process that
//! flies the planner's commands `<ns>/<vehicle>/cmd_vel` (docs/vehicle.md).
//!
//! The sensor pose is the vehicle pose composed with the camera's mounting
//! ([`emtrack_core::frames::CameraMount`], `camera_to_body` in the config), stamped on this
//! computer's CLOCK_MONOTONIC. Every command passes through one [`CommandGate`]: refused when
//! not finite or too fast, held when invalid or stale, released after `hold_timeout_s` of
//! holding (see the gate for why).
//!
//! Where the pose comes from is the vehicle's [`link`], exactly one `[source.*]` table:
//! - `sim`: a simulated multirotor under a velocity loop that flies the gate's setpoints
//!   ([`sim::SimLink`]), starting at `start_enu` facing `start_yaw_deg`;
//! - `script`: a scenario's scripted camera path ([`sim::ScriptLink`]: `radial`, `circle`, ...,
//!   what the demo flies), the commands read and judged by the gate but not flown; the camera
//!   in simulation renders from the pose published here (`pose = "vehicle"` in its `[sim]`
//!   table), so a commanded manoeuvre changes what the camera sees;
//! - `files`: a recorded pose list ([`replay`]), for replaying a recording with the camera's
//!   `files` source;
//! - `mavlink`: a PX4 or ArduPilot autopilot ([`autopilot`]): its pose in, stamped on this
//!   computer's clock through `TIMESYNC`; the gate's setpoints out as
//!   `SET_POSITION_TARGET_LOCAL_NED`. emtrack never arms, takes off, lands or changes the
//!   flight mode;
//! - `ros2`: a ROS 2 `PoseStamped` topic over rmw_zenoh ([`mocap`]): a motion-capture system's
//!   pose of the vehicle (or of the camera), the commands judged but not flown.
//!
//! One loop ([`Vehicle`]) owns what they share: the gate, the heading, the mounting, the
//! numbering of the sensor poses, the `[faults]` of the simulated links, and the status.

#![forbid(unsafe_code)]

pub mod autopilot;
pub mod link;
pub mod mocap;
pub mod replay;
pub mod sim;

use std::path::Path;

use anyhow::Result;
use emtrack_bus::event_loop::{Flow, Wake};
use emtrack_bus::service::{Context, Service, Sources};
use emtrack_bus::{BusConfig, Qos, Receiver, Sampler, Sender, StatusReporter, monotonic_ns};
use emtrack_core::frames::{CameraMount, MountConfig};
use emtrack_msgs::counters::vehicle::Vehicle as Counters;
use emtrack_msgs::{Estimate, SensorPose, VelocityCommand};
use emtrack_pursuit::multirotor::SimVehicleConfig;
use emtrack_pursuit::{CommandGate, GateConfig, YawMode};
use emtrack_sim::{ScriptConfig, ScriptedSensor};
use serde::Deserialize;

use link::{Heading, Io, Link, LinkWake};
use sim::{FaultInjector, PoseFaults};

/// Where the vehicle's pose comes from: exactly one of these tables (`[source.sim]`, ...), so
/// that a link's settings cannot be given to another.
#[derive(Debug, Clone, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// A simulated multirotor flying the planner's commands.
    Sim(SimVehicleConfig),
    /// A scenario's scripted camera path (the commands judged, not flown).
    Script(ScriptConfig),
    /// A recorded pose list (the commands judged, not flown).
    Files(replay::FilesConfig),
    /// An autopilot over MAVLink.
    Mavlink(autopilot::MavlinkConfig),
    /// A ROS 2 `PoseStamped` topic (the commands judged, not flown).
    Ros2(mocap::Ros2PoseConfig),
}

impl Source {
    /// The table's name.
    pub fn name(&self) -> &'static str {
        match self {
            Source::Sim(_) => "sim",
            Source::Script(_) => "script",
            Source::Files(_) => "files",
            Source::Mavlink(_) => "mavlink",
            Source::Ros2(_) => "ros2",
        }
    }

    /// Whether its poses may carry the `[faults]` of a test: simulated and replayed poses
    /// only, never an autopilot's or a motion-capture system's (a test must not spoil a real
    /// vehicle's pose).
    pub fn takes_faults(&self) -> bool {
        matches!(self, Source::Sim(_) | Source::Script(_) | Source::Files(_))
    }
}

/// The vehicle process's configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// Sensor whose pose this process publishes.
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// Vehicle name of the command service.
    #[serde(default = "emtrack_bus::names::defaults::vehicle")]
    pub vehicle: String,
    /// Target whose estimate the vehicle faces (`yaw = "toward_estimate"`).
    #[serde(default = "emtrack_bus::names::defaults::target")]
    pub target: String,
    /// The link.
    pub source: Source,
    /// How it turns.
    #[serde(default)]
    pub yaw: YawMode,
    /// The camera's mounting.
    #[serde(default)]
    pub camera_to_body: MountConfig,
    /// Poses per second: the simulation's clock (`sim`, `script`, `files`), or the rate asked
    /// of the autopilot for its pose messages (`mavlink`).
    #[serde(default = "default_pose_rate")]
    pub pose_rate_hz: f64,
    /// Command limits and timeouts.
    #[serde(default)]
    pub gate: GateConfig,
    /// Bad poses to publish (`sim`, `script` and `files` only).
    #[serde(default)]
    pub faults: PoseFaults,
}

fn default_pose_rate() -> f64 {
    200.0
}

/// Checks a configuration as the vehicle would use it, with relative paths resolved against
/// `dir` (for `emtrack run --check`): also that a recording opens.
pub fn check(config: &VehicleConfig, dir: &Path) -> Result<()> {
    config.gate.validated()?;
    let mount = config.camera_to_body.mount()?;
    match &config.source {
        Source::Sim(sim) => sim.validated()?,
        Source::Script(script) => {
            ScriptedSensor::new(script)?;
        }
        Source::Files(files) => {
            replay::PoseReplay::open(files, dir, &mount)?;
        }
        Source::Mavlink(link) => link.validated()?,
        Source::Ros2(ros2) => ros2.validated(dir)?,
    }
    anyhow::ensure!(
        config.source.takes_faults() || config.faults == PoseFaults::default(),
        "`[faults]` are injected into simulated and replayed poses only, never those of \
         `[source.{}]`",
        config.source.name()
    );
    anyhow::ensure!(
        (1.0..=2000.0).contains(&config.pose_rate_hz),
        "`pose_rate_hz` must be in [1, 2000]: got {}",
        config.pose_rate_hz
    );
    Ok(())
}

/// The vehicle's ports.
pub struct Ports {
    commands: Receiver<VelocityCommand>,
    estimates: Sampler<Estimate>,
    poses: Sender<SensorPose>,
    link: link::LinkSources,
}

/// The vehicle's loop sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// The planner's commands.
    Commands,
    /// The link's doorbell.
    LinkDoorbell,
    /// The link's tick `i`.
    LinkTick(usize),
}

/// The vehicle process: its link, and what every link shares.
pub struct Vehicle {
    link: Box<dyn Link>,
    gate: CommandGate,
    heading: Heading,
    yaw: YawMode,
    mount: CameraMount,
    faults: Option<FaultInjector>,
    emitted: Vec<SensorPose>,
    counters: Counters,
}

impl Vehicle {
    /// Numbers, spoils (the tests' `[faults]`) and sends the poses the link emitted.
    fn publish(&mut self, ports: &Ports) -> emtrack_bus::Result<()> {
        for mut pose in self.emitted.drain(..) {
            pose.seq = self.counters.poses;
            if let Some(f) = self.faults.as_mut() {
                f.apply(&mut pose);
            }
            ports.poses.send(pose)?;
            self.counters.poses += 1;
        }
        Ok(())
    }
}

impl Service for Vehicle {
    type Config = VehicleConfig;
    type Ports = Ports;
    type Key = Key;
    const NAME: &'static str = "vehicle";
    const ABOUT: &'static str =
        "emtrack vehicle process: the sensor pose, and the planner's commands flown";

    fn bus(config: &Self::Config) -> &BusConfig {
        &config.bus
    }

    fn check(config: &Self::Config, dir: &Path) -> Result<()> {
        check(config, dir)
    }

    fn open(config: Self::Config, cx: &Context<'_>) -> Result<(Ports, Self)> {
        let mount = config.camera_to_body.mount()?;
        let now = monotonic_ns();
        let mut link: Box<dyn Link> = match &config.source {
            Source::Sim(sim) => Box::new(sim::SimLink::new(sim, config.pose_rate_hz, now)),
            Source::Script(script) => Box::new(sim::ScriptLink::new(
                ScriptedSensor::new(script)?,
                config.pose_rate_hz,
                now,
            )),
            Source::Files(files) => Box::new(sim::FilesLink::new(
                replay::PoseReplay::open(files, Path::new("."), &mount)?,
                config.pose_rate_hz,
            )),
            Source::Mavlink(mav) => {
                Box::new(autopilot::MavlinkLink::open(mav, config.pose_rate_hz)?)
            }
            Source::Ros2(ros2) => Box::new(mocap::Ros2Link::open(ros2)?),
        };
        let (n, node) = (cx.names, cx.node);
        let ports = Ports {
            commands: Receiver::open(node, &n.cmd_vel(&config.vehicle)?, Qos::LATEST)?,
            estimates: Sampler::open(node, &n.estimate(&config.target)?, Qos::STREAM)?,
            poses: Sender::open(node, &n.pose(&config.sensor)?, Qos::POSE)?,
            link: link.sources(),
        };
        tracing::info!(
            sensor = %config.sensor,
            vehicle = %config.vehicle,
            source = config.source.name(),
            "vehicle up"
        );
        let faults = config
            .source
            .takes_faults()
            .then(|| FaultInjector::new(config.faults));
        Ok((
            ports,
            Self {
                link,
                gate: CommandGate::new(config.gate, now),
                heading: Heading::default(),
                yaw: config.yaw,
                mount,
                faults,
                emitted: Vec::new(),
                counters: Counters::default(),
            },
        ))
    }

    fn sources<'p>(
        ports: &'p Ports,
        sources: &mut Sources<'_, 'p, Key>,
    ) -> emtrack_bus::Result<()> {
        sources.input(Key::Commands, ports.commands.listener());
        if let Some(doorbell) = &ports.link.doorbell {
            sources.doorbell(Key::LinkDoorbell, doorbell.clone());
        }
        for (i, period) in ports.link.ticks.iter().enumerate() {
            sources.tick(Key::LinkTick(i), *period)?;
        }
        Ok(())
    }

    fn wake(&mut self, ports: &Ports, wake: Wake<Key>, status: &StatusReporter) -> Result<Flow> {
        let now = monotonic_ns();
        let link_wake = match wake {
            Wake::Input(Key::Commands) => {
                let (gate, counters) = (&mut self.gate, &mut self.counters);
                ports.commands.drain(|c| {
                    counters.commands += 1;
                    gate.offer(c, now);
                })?;
                None
            }
            Wake::Input(Key::LinkDoorbell) => Some(LinkWake::Doorbell),
            Wake::Tick(Key::LinkTick(i)) => Some(LinkWake::Tick(i)),
            _ => None,
        };
        if let Some(w) = link_wake {
            let mut io = Io {
                now,
                gate: &mut self.gate,
                heading: &mut self.heading,
                yaw: self.yaw,
                estimates: &ports.estimates,
                mount: &self.mount,
                emitted: &mut self.emitted,
            };
            let woke = self.link.wake(w, &mut io);
            // What the link emitted before an error is still published.
            let published = self.publish(ports);
            woke?;
            published?;
        }
        status.record(self.counters());
        Ok(Flow::Continue)
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        let mut c = self.counters.list().to_vec();
        c.extend(self.gate.counters().list());
        c.extend(self.link.counters());
        if let Some(f) = &self.faults {
            c.extend(f.counters().list());
        }
        c
    }

    fn degraded(&self) -> bool {
        self.link.degraded(monotonic_ns())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checked(text: &str) -> std::result::Result<(), String> {
        let config: VehicleConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        check(&config, Path::new(".")).map_err(|e| format!("{e:#}"))
    }

    #[test]
    fn each_source_gets_what_it_needs_and_nothing_another_would_read() {
        let flown = "[source.sim]\nstart_enu = [0.0, -16.0, 3.0]\n";
        let script = "[source.script]\nscenario = \"radial\"\n";
        assert_eq!(checked(flown), Ok(()));
        assert_eq!(checked(script), Ok(()));
        for (text, says) in [
            ("[source.sim]\n", "missing field `start_enu`"),
            (
                "[source.sim]\nstart_enu = [0.0, 0.0, 3.0]\n[source.script]\nscenario = \"radial\"\n",
                "wanted exactly 1 element",
            ),
            (
                "[source.script]\nscenario = \"spiral\"\n",
                "unknown scenario `spiral`",
            ),
            ("[source.files]\n", "missing field `poses_csv`"),
            ("[source.ros2]\n", "missing field `topic`"),
            (
                "[source.sim]\nstart_enu = [0.0, 0.0, 3.0]\ntopic = \"/p\"\n",
                "topic",
            ),
            ("[source.files]\nposes_csv = \"absent.csv\"\n", "absent.csv"),
            (
                "[source.mavlink]\nconnect = \"udpin:0.0.0.0:14540\"\n[faults]\nbad_pose_every = 3\n",
                "never those of `[source.mavlink]`",
            ),
            (
                "source = \"sim\"\n",
                "invalid type: unit variant, expected newtype variant",
            ),
            ("[source.helicopter]\n", "unknown variant `helicopter`"),
            (
                "[source.sim]\nstart_enu = [0.0, 0.0, nan]\n",
                "`source.sim.start_enu` must be finite",
            ),
        ] {
            let e = checked(text).expect_err(text);
            assert!(e.contains(says), "{text}: {e}");
        }
    }
}

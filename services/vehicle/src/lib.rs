//! The vehicle process: owns the sensor pose `<ns>/<sensor>/pose` and is the only process that
//! flies the planner's commands `<ns>/<vehicle>/cmd_vel` (DESIGN.md §3a).
//!
//! The sensor pose is the vehicle pose composed with the camera's mounting
//! ([`emtrack_core::frames::CameraMount`], `camera_to_body` in the config), published at
//! `pose_rate_hz` stamped on this computer's CLOCK_MONOTONIC. Every command passes through one
//! [`gate::CommandGate`]: refused when not finite or too fast, held when invalid or stale,
//! released after `hold_timeout_s` of holding (see the gate for why).
//!
//! Sources:
//! - `sim`: a [`multirotor::Multirotor`] under a velocity loop that flies the gate's setpoints,
//!   starting at `start_enu` facing `start_yaw_deg`; or, with a `[script]` table, a scenario's
//!   scripted camera path ([`emtrack_sim::ScriptedSensor`]: `radial`, `circle`, ..., what the
//!   demo flies), the commands then read and judged by the gate but not flown. The camera in
//!   simulation renders from the pose published here (`pose = "vehicle"` in its `[sim]` table),
//!   so a commanded manoeuvre changes what the camera sees. `[faults]` spoils every n-th pose.
//! - `mavlink`: a PX4 or ArduPilot autopilot ([`autopilot`]): its pose in, stamped on this
//!   computer's clock through `TIMESYNC`; the gate's setpoints out as
//!   `SET_POSITION_TARGET_LOCAL_NED`. emtrack never arms, takes off, lands or changes the
//!   flight mode.
//! - `files`: a recorded pose list ([`replay`]), for replaying a recording with the camera's
//!   `files` source.
//! - `ros2`: a ROS 2 `PoseStamped` topic over rmw_zenoh ([`mocap`]): a motion-capture system's
//!   pose of the vehicle (or of the camera), the commands judged but not flown.

#![forbid(unsafe_code)]

pub mod autopilot;
pub mod gate;
pub mod mocap;
pub mod multirotor;
pub mod replay;
pub mod sim;

use std::path::Path;

use anyhow::Result;
use emtrack_bus::{
    BusConfig, Names, Qos, Receiver, Sampler, Sender, StatusReporter, create_node, load_config,
};
use emtrack_core::frames::CameraMount;
use emtrack_core::geometry::{Vec3, quaternion_to_wxyz};
use emtrack_msgs::{Estimate, SensorPose, VelocityCommand, estimate_flags as ef};
use emtrack_sim::ScriptConfig;
use nalgebra::UnitQuaternion;
use serde::Deserialize;

use gate::{CommandGate, GateConfig};
use multirotor::MultirotorConfig;

/// Where the vehicle's pose comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// A simulated multirotor flying the planner's commands.
    Sim,
    /// An autopilot over MAVLink (the `[mavlink]` table).
    Mavlink,
    /// A recorded pose list (the `[files]` table).
    Files,
    /// A ROS 2 `PoseStamped` topic (the `[ros2]` table).
    Ros2,
}

/// How the vehicle turns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum YawMode {
    /// Keep `start_yaw_deg`.
    Fixed,
    /// Face the estimated emitter (horizontally), holding the heading while there is no track:
    /// a forward camera then keeps the flare in view while the vehicle moves around it.
    #[default]
    TowardEstimate,
}

/// The camera's place on the vehicle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MountConfig {
    /// Optical centre in the body frame (FLU: forward, left, up), m.
    pub translation_m: [f64; 3],
    /// Roll, pitch, yaw of the camera in the body frame relative to one looking straight
    /// forward, degrees (FLU: a positive pitch turns the camera down).
    pub rotation_rpy_deg: [f64; 3],
}

impl MountConfig {
    /// The mounting as a transform.
    pub fn mount(&self) -> Result<CameraMount> {
        Ok(CameraMount::new(
            self.translation_m,
            self.rotation_rpy_deg.map(f64::to_radians),
        )?)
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
    /// Which source.
    pub source: SourceKind,
    /// Where the vehicle starts (ENU, m): needed by a commanded `sim` flight (and read by the
    /// fake autopilot of the MAVLink tests); a script starts where its scenario does.
    #[serde(default)]
    pub start_enu: Option<[f64; 3]>,
    /// Its heading at the start, degrees counter-clockwise from east.
    #[serde(default)]
    pub start_yaw_deg: f64,
    /// How it turns.
    #[serde(default)]
    pub yaw: YawMode,
    /// The camera's mounting.
    #[serde(default)]
    pub camera_to_body: MountConfig,
    /// Poses per second: the simulation's clock (`sim`), or the rate asked of the autopilot
    /// for its pose messages (`mavlink`).
    #[serde(default = "default_pose_rate")]
    pub pose_rate_hz: f64,
    /// Command limits and timeouts.
    #[serde(default)]
    pub gate: GateConfig,
    /// The simulated airframe (`source = "sim"`).
    #[serde(default)]
    pub multirotor: MultirotorConfig,
    /// The autopilot link (`source = "mavlink"`).
    #[serde(default)]
    pub mavlink: Option<autopilot::MavlinkConfig>,
    /// The recording (`source = "files"`).
    #[serde(default)]
    pub files: Option<replay::FilesConfig>,
    /// The ROS 2 pose topic (`source = "ros2"`).
    #[serde(default)]
    pub ros2: Option<mocap::Ros2PoseConfig>,
    /// `source = "sim"`: fly this scripted path instead of the planner's commands.
    #[serde(default)]
    pub script: Option<ScriptConfig>,
    /// Bad poses to publish (`sim` and `files`).
    #[serde(default)]
    pub faults: sim::PoseFaults,
}

fn default_pose_rate() -> f64 {
    200.0
}

/// Checks a configuration as [`run`] would use it, with relative paths resolved against `dir`
/// (for `emtrack run --check`): also that a recording opens.
pub fn check(config: &VehicleConfig, dir: &Path) -> Result<()> {
    config.gate.validated()?;
    config.multirotor.validated()?;
    config.camera_to_body.mount()?;
    match (config.source, &config.mavlink) {
        (SourceKind::Mavlink, Some(link)) => link.validated()?,
        (SourceKind::Mavlink, None) => {
            anyhow::bail!("`source = \"mavlink\"` needs a `[mavlink]` table with `connect`")
        }
        (SourceKind::Sim, Some(_)) => anyhow::bail!(
            "a `[mavlink]` table is only read with `source = \"mavlink\"`: remove it or change the source"
        ),
        (_, Some(_)) => anyhow::bail!(
            "a `[mavlink]` table is only read with `source = \"mavlink\"`: remove it or change the source"
        ),
        (_, None) => {}
    }
    match (config.source, &config.files) {
        (SourceKind::Files, Some(files)) => {
            replay::PoseReplay::open(files, dir, &config.camera_to_body.mount()?)?;
        }
        (SourceKind::Files, None) => {
            anyhow::bail!("`source = \"files\"` needs a `[files]` table with `poses_csv`")
        }
        (_, Some(_)) => anyhow::bail!(
            "a `[files]` table is only read with `source = \"files\"`: remove it or change the source"
        ),
        (_, None) => {}
    }
    match (config.source, &config.ros2) {
        (SourceKind::Ros2, Some(ros2)) => ros2.validated(dir)?,
        (SourceKind::Ros2, None) => {
            anyhow::bail!("`source = \"ros2\"` needs a `[ros2]` table with `topic`")
        }
        (_, Some(_)) => anyhow::bail!(
            "a `[ros2]` table is only read with `source = \"ros2\"`: remove it or change the source"
        ),
        (_, None) => {}
    }
    match (config.source, &config.script, config.start_enu) {
        (SourceKind::Sim, Some(script), start) => {
            emtrack_sim::ScriptedSensor::new(script)?;
            anyhow::ensure!(
                start.is_none(),
                "a `[script]` starts where its scenario `{}` does: remove `start_enu`",
                script.scenario
            );
        }
        (SourceKind::Sim, None, None) => anyhow::bail!(
            "`source = \"sim\"` flying the planner's commands needs `start_enu = [x, y, z]` (or a `[script]` to fly)"
        ),
        (_, Some(_), _) => {
            anyhow::bail!("a `[script]` is only flown with `source = \"sim\"`")
        }
        _ => {}
    }
    anyhow::ensure!(
        matches!(config.source, SourceKind::Sim | SourceKind::Files)
            || config.faults == sim::PoseFaults::default(),
        "`[faults]` are injected into simulated and replayed poses only, never an autopilot's"
    );
    anyhow::ensure!(
        config
            .start_enu
            .is_none_or(|s| s.iter().all(|v| v.is_finite()))
            && config.start_yaw_deg.is_finite(),
        "`start_enu` and `start_yaw_deg` must be finite"
    );
    anyhow::ensure!(
        (1.0..=2000.0).contains(&config.pose_rate_hz),
        "`pose_rate_hz` must be in [1, 2000]: got {}",
        config.pose_rate_hz
    );
    Ok(())
}

/// The heading that faces `estimate` from `position`, if the estimate holds a state.
pub fn heading_to(estimate: &Estimate, position: &Vec3) -> Option<f64> {
    if !estimate.has(ef::HAS_STATE) {
        return None;
    }
    let d = Vec3::from(estimate.position) - position;
    (d.xy().norm() > 0.1 && d.iter().all(|v| v.is_finite())).then(|| d.y.atan2(d.x))
}

/// The ports every source uses.
pub(crate) struct Ports {
    pub status: StatusReporter,
    pub commands: Receiver<VelocityCommand>,
    pub estimates: Sampler<Estimate>,
    pub poses: Sender<SensorPose>,
}

impl Ports {
    /// Offers every command that arrived to `gate` at `now`, counting them in `received`.
    pub fn offer_commands(
        &self,
        gate: &mut CommandGate,
        now: u64,
        received: &mut u64,
    ) -> emtrack_bus::Result<usize> {
        self.commands.drain(|c| {
            *received += 1;
            gate.offer(c, now);
        })
    }
}

/// The heading that faces the latest estimate, kept while there is no track.
#[derive(Debug, Default)]
pub(crate) struct Heading(Option<f64>);

impl Heading {
    /// Reads the estimates that arrived and faces the newest one from `position`.
    pub fn update(&mut self, estimates: &Sampler<Estimate>, position: &Vec3) {
        if let Err(e) = estimates.drain(|e| {
            if let Some(h) = heading_to(e, position) {
                self.0 = Some(h);
            }
        }) {
            tracing::warn!("reading estimates: {e}");
        }
    }

    /// The heading, rad counter-clockwise from east, once an estimate was seen.
    pub fn get(&self) -> Option<f64> {
        self.0
    }
}

/// The counters every source starts its board with: poses published, commands received, and
/// the gate's.
pub(crate) fn base_counters(
    poses: u64,
    commands: u64,
    gate: &gate::CommandGate,
) -> Vec<(&'static str, u64)> {
    let mut c = vec![("poses", poses), ("commands", commands)];
    c.extend(gate.counters().named());
    c
}

/// The sensor pose message of vehicle pose `position`, `attitude` (ENU, `q_ENU←FLU`) through
/// `mount`.
pub(crate) fn sensor_pose(
    mount: &CameraMount,
    seq: u64,
    stamp_ns: u64,
    position: &Vec3,
    attitude: &UnitQuaternion<f64>,
) -> SensorPose {
    let (position, attitude) = mount.sensor_pose(position, attitude);
    SensorPose {
        seq,
        ..SensorPose::new(stamp_ns, position.into(), quaternion_to_wxyz(&attitude))
    }
}

/// Runs the vehicle process until SIGINT/SIGTERM.
pub fn run(config_path: &Path, name: &str) -> Result<()> {
    let config: VehicleConfig = load_config(config_path)?;
    check(&config, Path::new("."))
        .map_err(|e| anyhow::anyhow!("{}: {e:#}", config_path.display()))?;
    let mount = config.camera_to_body.mount()?;
    let names = Names::new(&config.bus.namespace);
    let node = create_node(&config.bus, name)?;
    let ports = Ports {
        status: StatusReporter::open(&node, &names, name)?,
        commands: Receiver::open(&node, &names.cmd_vel(&config.vehicle)?, Qos::LATEST)?,
        estimates: Sampler::open(&node, &names.estimate(&config.target)?, Qos::STREAM)?,
        poses: Sender::open(&node, &names.pose(&config.sensor)?, Qos::POSE)?,
    };
    tracing::info!(
        sensor = %config.sensor,
        vehicle = %config.vehicle,
        source = ?config.source,
        start = ?config.start_enu,
        script = config.script.as_ref().map(|s| s.scenario.as_str()),
        "vehicle up"
    );
    match (config.source, &config.mavlink) {
        (SourceKind::Sim | SourceKind::Files, _) => sim::fly(&config, &ports, &mount),
        (SourceKind::Mavlink, Some(link)) => autopilot::fly(&config, link, &ports, &mount),
        (SourceKind::Mavlink, None) => unreachable!("checked: source = \"mavlink\" has a table"),
        (SourceKind::Ros2, _) => match &config.ros2 {
            Some(ros2) => mocap::fly(&config, ros2, &ports, &mount),
            None => unreachable!("checked: source = \"ros2\" has a table"),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::VERSION;

    fn checked(text: &str) -> std::result::Result<(), String> {
        let config: VehicleConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        check(&config, Path::new(".")).map_err(|e| format!("{e:#}"))
    }

    #[test]
    fn each_source_gets_what_it_needs_and_nothing_it_would_ignore() {
        let flown = "source = \"sim\"\nstart_enu = [0.0, -16.0, 3.0]\n";
        let script = "source = \"sim\"\n[script]\nscenario = \"radial\"\n";
        assert_eq!(checked(flown), Ok(()));
        assert_eq!(checked(script), Ok(()));
        for (text, says) in [
            ("source = \"sim\"\n", "needs `start_enu"),
            (
                "source = \"sim\"\nstart_enu = [0.0, 0.0, 3.0]\n[script]\nscenario = \"radial\"\n",
                "remove `start_enu`",
            ),
            (
                "source = \"sim\"\n[script]\nscenario = \"spiral\"\n",
                "unknown scenario `spiral`",
            ),
            ("source = \"files\"\n", "needs a `[files]` table"),
            ("source = \"ros2\"\n", "needs a `[ros2]` table"),
            (
                "source = \"sim\"\nstart_enu = [0.0, 0.0, 3.0]\n[ros2]\ntopic = \"/p\"\n",
                "only read with `source = \"ros2\"`",
            ),
            (
                "source = \"files\"\n[files]\nposes_csv = \"absent.csv\"\n",
                "absent.csv",
            ),
            (
                "source = \"sim\"\nstart_enu = [0.0, 0.0, 3.0]\n[files]\nposes_csv = \"p.csv\"\n",
                "only read with `source = \"files\"`",
            ),
            (
                "source = \"mavlink\"\n[mavlink]\nconnect = \"udpin:0.0.0.0:14540\"\n[faults]\nbad_pose_every = 3\n",
                "never an autopilot's",
            ),
            (
                "source = \"mavlink\"\n[mavlink]\nconnect = \"udpin:0.0.0.0:14540\"\n[script]\n",
                "only flown with `source = \"sim\"`",
            ),
        ] {
            let e = checked(text).expect_err(text);
            assert!(e.contains(says), "{text}: {e}");
        }
    }

    #[test]
    fn the_heading_faces_the_estimate_and_none_without_a_track() {
        let mut e = Estimate {
            version: VERSION,
            status: 0,
            seq: 0,
            stamp_ns: 0,
            measurement_seq: 0,
            position: [0.0, 10.0, 0.0],
            velocity: [0.0; 3],
            sqrt_power: 1.0,
            covariance: [0.0; 49],
            nis: 0.0,
            observability: 0.0,
            nis_dof: 3,
            update: 1,
            flags: ef::HAS_STATE,
            filter: 4,
            publish_ns: 0,
            frame_publish_ns: 0,
        };
        let h = heading_to(&e, &Vec3::new(0.0, 0.0, 3.0)).expect("a heading");
        assert!((h - 90f64.to_radians()).abs() < 1e-12, "north");
        assert_eq!(heading_to(&e, &Vec3::new(0.0, 10.0, 3.0)), None, "overhead");
        e.flags = 0;
        assert_eq!(heading_to(&e, &Vec3::zeros()), None, "no track");
    }
}

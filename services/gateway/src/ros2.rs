//! emtrack as a ROS 2 node on the public Zenoh session, in rmw_zenoh's layout (see
//! `emtrack_ros2` and docs/ros2.md): each target's pose and odometry, the planner's command and
//! the processes' diagnostics, each with its liveliness token, so a ROS 2 machine running
//! rmw_zenoh discovers them with `ros2 topic list` and reads them with no bridge.
//!
//! Stamps: emtrack's are the vehicle's CLOCK_MONOTONIC; ROS time is the system clock, so each
//! stamp is moved by `CLOCK_REALTIME − CLOCK_MONOTONIC` read when the message is made (a step of
//! the system clock moves the ROS stamps of what follows, as it moves any ROS node's).

use anyhow::{Context, Result};
use emtrack_msgs::remote::Health;
use emtrack_msgs::{Estimate, SensorPose, VelocityCommand};
use emtrack_ros2::convert;
use emtrack_ros2::graph::{self, Attachment, Endpoint, Qos};
use emtrack_ros2::msgs::{
    DiagnosticArray, Message, Odometry, PoseWithCovarianceStamped, TfMessage, Time, TwistStamped,
};
use serde::Deserialize;
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

/// The `[ros2]` table of the gateway's config.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Config {
    /// Publish (default true when the table is present).
    #[serde(default = "yes")]
    pub enabled: bool,
    /// ROS domain id (`ROS_DOMAIN_ID`), 0–232.
    #[serde(default)]
    pub domain_id: u32,
    /// Node namespace; relative topic names are under it. One vehicle's gateway per namespace:
    /// give each vehicle its own (`/emtrack/uav1`).
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// Node name.
    #[serde(default = "default_node")]
    pub node: String,
    /// The vehicle (iceoryx2 name) whose planner commands go out as `cmd_vel`.
    #[serde(default = "emtrack_bus::names::defaults::vehicle")]
    pub vehicle: String,
}

fn yes() -> bool {
    true
}
fn default_namespace() -> String {
    "/emtrack".into()
}
fn default_node() -> String {
    "gateway".into()
}

/// The highest domain id ROS 2 allows.
pub const MAX_DOMAIN_ID: u32 = 232;

impl Ros2Config {
    /// Checks the domain id and every name, the topics of `target` included.
    pub fn check(&self, target: &str) -> Result<()> {
        anyhow::ensure!(
            self.domain_id <= MAX_DOMAIN_ID,
            "`ros2.domain_id` must be 0–{MAX_DOMAIN_ID}, got {}",
            self.domain_id
        );
        graph::namespace(&self.namespace).context("`ros2.namespace`")?;
        graph::node_name(&self.node).context("`ros2.node`")?;
        for (name, _) in topics(target, &self.vehicle) {
            graph::topic(&self.namespace, &name).with_context(|| {
                format!("`ros2.vehicle` `{}` or target `{target}`", self.vehicle)
            })?;
        }
        Ok(())
    }
}

/// The topics, relative to the namespace unless absolute.
pub fn topics(target: &str, vehicle: &str) -> [(String, &'static str); 5] {
    [
        (format!("{target}/pose"), PoseWithCovarianceStamped::TYPE),
        (format!("{target}/odom"), Odometry::TYPE),
        (format!("{vehicle}/cmd_vel"), TwistStamped::TYPE),
        // The diagnostics aggregator's standard topic.
        ("/diagnostics".into(), DiagnosticArray::TYPE),
        // The camera's optical frame in `map` (decimated as the Zenoh pose is: `pose_rate_hz`).
        ("/tf".into(), TfMessage::TYPE),
    ]
}

/// One publisher: its Zenoh publisher, its token and its sequence.
struct Topic {
    publisher: zenoh::pubsub::Publisher<'static>,
    endpoint: Endpoint,
    sequence: i64,
    _token: zenoh::liveliness::LivelinessToken,
}

impl Topic {
    fn put(&mut self, cdr: Vec<u8>) -> zenoh::Result<()> {
        self.sequence += 1;
        let attachment = Attachment {
            sequence: self.sequence,
            source_time_ns: realtime_ns(),
            gid: self.endpoint.gid,
        };
        self.publisher
            .put(cdr)
            .attachment(attachment.to_bytes().to_vec())
            .wait()
    }
}

/// The system clock, ns since the UNIX epoch (ROS time).
fn realtime_ns() -> i64 {
    i64::try_from(emtrack_bus::monotonic_ns())
        .unwrap_or(i64::MAX)
        .saturating_add(emtrack_bus::realtime_minus_monotonic_ns())
}

/// The ROS time of a CLOCK_MONOTONIC stamp.
pub fn ros_time(monotonic_ns: u64) -> Time {
    let offset = emtrack_bus::realtime_minus_monotonic_ns();
    Time::from_ns(
        i64::try_from(monotonic_ns)
            .unwrap_or(i64::MAX)
            .saturating_add(offset),
    )
}

/// emtrack's ROS 2 publishers on one session.
pub struct Ros2Out {
    pose: Topic,
    odom: Topic,
    cmd_vel: Topic,
    diagnostics: Topic,
    tf: Topic,
    child_frame: String,
    sensor: String,
    _node_token: zenoh::liveliness::LivelinessToken,
}

impl Ros2Out {
    /// Declares the node, its publishers and their tokens on `session`.
    pub fn declare(
        session: &zenoh::Session,
        config: &Ros2Config,
        target: &str,
        sensor: &str,
    ) -> Result<Self> {
        config.check(target)?;
        let (node, node_token) =
            emtrack_remote::ros2_node(session, config.domain_id, &config.namespace, &config.node)?;
        let mut declared = Vec::new();
        for (id, (name, type_name)) in (1..).zip(topics(target, &config.vehicle)) {
            let topic = graph::topic(&config.namespace, &name)?;
            let endpoint = node.publisher(id, &topic, type_name, Qos::SENSOR_DATA)?;
            // Best effort, as announced: dropped under congestion, never blocking the gateway.
            let publisher = session
                .declare_publisher(endpoint.key.clone())
                .priority(Priority::DataHigh)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(|e| anyhow::anyhow!("ROS 2 publisher {}: {e}", endpoint.key))?;
            let t = emtrack_remote::declare_token(session, &endpoint.token)?;
            tracing::info!(topic = %topic, key = %endpoint.key, "ROS 2 publisher");
            declared.push(Topic {
                publisher,
                endpoint,
                sequence: 0,
                _token: t,
            });
        }
        let [pose, odom, cmd_vel, diagnostics, tf]: [Topic; 5] = declared
            .try_into()
            .map_err(|_| anyhow::anyhow!("five ROS 2 topics"))?;
        Ok(Self {
            pose,
            odom,
            cmd_vel,
            diagnostics,
            tf,
            child_frame: target.to_owned(),
            sensor: sensor.to_owned(),
            _node_token: node_token,
        })
    }

    /// Publishes a target's pose and odometry; `Ok(false)` for an estimate without a state
    /// (nothing to say in ROS terms).
    pub fn estimate(&mut self, e: &Estimate) -> zenoh::Result<bool> {
        let stamp = ros_time(e.stamp_ns);
        let (Some(pose), Some(odom)) = (
            convert::target_pose(e, stamp),
            convert::target_odometry(e, stamp, &self.child_frame),
        ) else {
            return Ok(false);
        };
        self.pose.put(pose.to_cdr())?;
        self.odom.put(odom.to_cdr())?;
        Ok(true)
    }

    /// Publishes the planner's command.
    pub fn command(&mut self, c: &VelocityCommand) -> zenoh::Result<()> {
        self.cmd_vel
            .put(convert::command_twist(c, ros_time(c.stamp_ns)).to_cdr())
    }

    /// Publishes the camera's optical frame on `/tf`.
    pub fn sensor_pose(&mut self, p: &SensorPose) -> zenoh::Result<()> {
        self.tf
            .put(convert::sensor_transform(p, ros_time(p.stamp_ns), &self.sensor).to_cdr())
    }

    /// Publishes the processes' diagnostics, stamped now.
    pub fn diagnostics(&mut self, h: &Health) -> zenoh::Result<()> {
        let now = Time::from_ns(realtime_ns());
        self.diagnostics.put(convert::diagnostics(h, now).to_cdr())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(text: &str) -> Ros2Config {
        toml::from_str(text).expect("parses")
    }

    #[test]
    fn a_config_names_what_is_wrong() {
        assert!(config("").check("target0").is_ok());
        let bad_target = format!("{:#}", config("").check("target-0").expect_err("a dash"));
        assert!(bad_target.contains("target-0"), "{bad_target}");
        for (text, says) in [
            ("domain_id = 233", "0–232"),
            ("namespace = \"emtrack\"", "ros2.namespace"),
            ("node = \"my node\"", "ros2.node"),
            ("vehicle = \"uav-1\"", "ros2.vehicle"),
        ] {
            let e = format!("{:#}", config(text).check("target0").expect_err(text));
            assert!(e.contains(says), "{text}: {e}");
        }
    }

    #[test]
    fn ros_time_moves_a_monotonic_stamp_to_the_system_clock() {
        // The system clock as std reads it, independently of the offset under test.
        let real = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .expect("after 1970")
            .as_nanos() as i64;
        let t = ros_time(emtrack_bus::monotonic_ns());
        assert!(
            (t.as_ns() - real).abs() < 50_000_000,
            "{} vs {real}",
            t.as_ns()
        );
    }
}

//! The `ros2` source: the vehicle's pose from a ROS 2 `geometry_msgs/msg/PoseStamped` topic
//! over rmw_zenoh (a motion-capture system in a lab: Vicon, OptiTrack and Qualisys drivers
//! publish one per rigid body), read straight off Zenoh with no ROS install.
//!
//! Each sample must carry rmw_zenoh's attachment, arrive on the topic's key with
//! `PoseStamped`'s Jazzy type hash (or Humble's `TypeHashNotSupported`), decode as exactly one
//! `PoseStamped`, be finite with a unit quaternion, and be stamped within `max_age_ms` of now;
//! anything else is refused and counted by cause. The ROS stamp (system clock) is mapped to
//! CLOCK_MONOTONIC with the offset between the two clocks read when the sample is handled: the
//! mocap computer's clock must be synchronised with this one (chrony/PTP), which `max_age_ms`
//! checks. The pose is the vehicle body's (FLU in the mocap's z-up world, taken as emtrack's
//! ENU world; `frame = "body"`, composed with `camera_to_body`) or the camera's optical frame
//! (`frame = "sensor"`).
//!
//! Zenoh delivers samples on its own threads: they are queued (bounded, a full queue drops and
//! counts) and the event loop is woken through a [`Doorbell`]. The planner's commands are read
//! and judged by the gate, never flown: a motion-capture source has no autopilot to fly them.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver as Queue, SyncSender, TrySendError, sync_channel};

use anyhow::{Context, Result};
use emtrack_bus::event_loop::Doorbell;
use emtrack_core::geometry::{Vec3, quaternion_to_wxyz};
use emtrack_msgs::Failures;
use emtrack_msgs::SensorPose;
use emtrack_msgs::counters::vehicle::Ros2Pose as Ros2Counters;
use emtrack_remote::ZenohSession;
use emtrack_ros2::graph::{self, Attachment, Qos};
use emtrack_ros2::msgs::{Message, PoseStamped};
use emtrack_ros2::types::{self, HUMBLE_TYPE_HASH};
use nalgebra::{Quaternion, UnitQuaternion};
use serde::Deserialize;
use zenoh::Wait;

use crate::link::{Io, Link, LinkSources, LinkWake};
use crate::replay::RecordedFrame;

/// Settings of the `ros2` source (the `[ros2]` table).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2PoseConfig {
    /// The Zenoh session to the ROS 2 system: usually `connect` to its rmw_zenohd router
    /// (`tcp/<host>:7447`).
    #[serde(default)]
    pub zenoh: ZenohSession,
    /// ROS domain id, 0–232.
    #[serde(default)]
    pub domain_id: u32,
    /// The `PoseStamped` topic, e.g. `/vrpn_mocap/uav1/pose`.
    pub topic: String,
    /// Which frame the poses are of.
    #[serde(default = "body")]
    pub frame: RecordedFrame,
    /// The `header.frame_id` the poses must have (any when absent).
    #[serde(default)]
    pub frame_id: Option<String>,
    /// A pose stamped further than this from now is refused (unsynchronised clocks), ms.
    #[serde(default = "default_max_age")]
    pub max_age_ms: u64,
    /// No accepted pose for this long: the process reports DEGRADED, ms.
    #[serde(default = "default_timeout")]
    pub timeout_ms: u64,
    /// The node (namespace and name) whose subscription token ROS 2 tools list.
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// Its name.
    #[serde(default = "default_node")]
    pub node: String,
}

fn body() -> RecordedFrame {
    RecordedFrame::Body
}
fn default_max_age() -> u64 {
    500
}
fn default_timeout() -> u64 {
    250
}
fn default_namespace() -> String {
    "/emtrack".into()
}
fn default_node() -> String {
    "vehicle".into()
}

impl Ros2PoseConfig {
    /// Checks the names, the limits and that the Zenoh config loads (paths relative to `dir`).
    pub fn validated(&self, dir: &std::path::Path) -> Result<()> {
        anyhow::ensure!(
            self.domain_id <= 232,
            "`ros2.domain_id` must be 0–232, got {}",
            self.domain_id
        );
        graph::topic("/", &self.topic).context("`ros2.topic`")?;
        anyhow::ensure!(
            self.topic.starts_with('/'),
            "`ros2.topic` must be absolute (`/…`), got `{}`",
            self.topic
        );
        graph::namespace(&self.namespace).context("`ros2.namespace`")?;
        graph::node_name(&self.node).context("`ros2.node`")?;
        anyhow::ensure!(self.max_age_ms > 0, "`ros2.max_age_ms` must be > 0");
        anyhow::ensure!(self.timeout_ms > 0, "`ros2.timeout_ms` must be > 0");
        self.zenoh.config(dir).context("[ros2.zenoh]")?;
        Ok(())
    }
}

/// Why a sample was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Another type on the topic's key, or another version of `PoseStamped` (its hash).
    TypeHash,
    /// No attachment, or not rmw_zenoh's.
    Attachment,
    /// Not one `PoseStamped` in CDR.
    Cdr,
    /// Another `header.frame_id` than the configured one.
    FrameId,
    /// A position or quaternion not finite, or a quaternion not of unit length.
    Invalid,
    /// Stamped further than `max_age_ms` from now.
    Stale,
    /// Stamped at or before the previous accepted pose.
    Backwards,
}

/// The counters of the source's refusals, by cause.
fn refuse(c: &mut Ros2Counters, r: Refusal) {
    *match r {
        Refusal::TypeHash => &mut c.ros2_refused_type_hash,
        Refusal::Attachment => &mut c.ros2_refused_attachment,
        Refusal::Cdr => &mut c.ros2_refused_cdr,
        Refusal::FrameId => &mut c.ros2_refused_frame_id,
        Refusal::Invalid => &mut c.ros2_refused_invalid,
        Refusal::Stale => &mut c.ros2_refused_stale,
        Refusal::Backwards => &mut c.ros2_refused_backwards,
    } += 1;
}

/// A pose the source accepted: stamp (CLOCK_MONOTONIC), position and attitude in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accepted {
    /// Stamp, ns, this computer's CLOCK_MONOTONIC.
    pub stamp_ns: u64,
    /// Position, m.
    pub position: Vec3,
    /// Attitude (`q_world←frame`).
    pub attitude: UnitQuaternion<f64>,
}

/// The checks of one topic, independent of the transport.
#[derive(Debug)]
pub struct PoseFilter {
    /// `<domain>/<topic>`: the key's part before the type.
    topic_key: String,
    /// The keys a sample may arrive on (Jazzy's hash, Humble's placeholder).
    keys: [String; 2],
    frame_id: Option<String>,
    max_age_ns: i64,
    last_stamp: Option<u64>,
}

impl PoseFilter {
    /// For `config`'s topic and limits.
    pub fn new(config: &Ros2PoseConfig) -> Self {
        let dds = types::dds_name(PoseStamped::TYPE);
        let hash = types::type_hash(PoseStamped::TYPE).unwrap_or_default();
        let topic_key = format!(
            "{}/{}",
            config.domain_id,
            config.topic.trim_start_matches('/')
        );
        let base = format!("{topic_key}/{dds}");
        Self {
            topic_key,
            keys: [
                format!("{base}/{hash}"),
                format!("{base}/{HUMBLE_TYPE_HASH}"),
            ],
            frame_id: config.frame_id.clone(),
            max_age_ns: i64::try_from(config.max_age_ms)
                .unwrap_or(i64::MAX / 1_000_000)
                .saturating_mul(1_000_000),
            last_stamp: None,
        }
    }

    /// The key expression to subscribe to: the topic with any type and hash (so a wrong one is
    /// seen and counted rather than silently missed).
    pub fn subscription_key(&self) -> String {
        format!("{}/*/*", self.topic_key)
    }

    /// Checks one sample; `realtime_minus_monotonic_ns` maps its ROS stamp to CLOCK_MONOTONIC
    /// and `now_ns` (CLOCK_MONOTONIC) judges its age.
    pub fn check(
        &mut self,
        key: &str,
        payload: &[u8],
        attachment: Option<&[u8]>,
        realtime_minus_monotonic_ns: i64,
        now_ns: u64,
    ) -> Result<Accepted, Refusal> {
        if !self.keys.iter().any(|k| k == key) {
            return Err(Refusal::TypeHash);
        }
        attachment
            .ok_or(Refusal::Attachment)
            .and_then(|a| Attachment::parse(a).map_err(|_| Refusal::Attachment))?;
        let msg = PoseStamped::from_cdr(payload).map_err(|_| Refusal::Cdr)?;
        if self
            .frame_id
            .as_ref()
            .is_some_and(|f| *f != msg.header.frame_id)
        {
            return Err(Refusal::FrameId);
        }
        let p = msg.pose.position;
        let [x, y, z, w] = msg.pose.orientation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        if !p
            .iter()
            .chain(msg.pose.orientation_xyzw.iter())
            .all(|v| v.is_finite())
            || (q.norm() - 1.0).abs() > 1e-3
        {
            return Err(Refusal::Invalid);
        }
        let mono = msg
            .header
            .stamp
            .as_ns()
            .saturating_sub(realtime_minus_monotonic_ns);
        let now = i64::try_from(now_ns).unwrap_or(i64::MAX);
        if mono <= 0 || (mono - now).abs() > self.max_age_ns {
            return Err(Refusal::Stale);
        }
        let stamp_ns = mono as u64;
        if self.last_stamp.is_some_and(|l| stamp_ns <= l) {
            return Err(Refusal::Backwards);
        }
        self.last_stamp = Some(stamp_ns);
        Ok(Accepted {
            stamp_ns,
            position: Vec3::new(p[0], p[1], p[2]),
            attitude: UnitQuaternion::from_quaternion(q),
        })
    }
}

/// A sample as Zenoh delivered it: key, payload, attachment.
type Sample = (String, Vec<u8>, Option<Vec<u8>>);

/// How many samples may wait for the loop (a second of a 250 Hz mocap stream, ×4).
const QUEUE: usize = 1024;

/// Poses of a ROS 2 topic: the Zenoh session, its subscriber queuing samples for the loop.
pub(crate) struct Ros2Link {
    _session: zenoh::Session,
    _node_token: zenoh::liveliness::LivelinessToken,
    _subscription_token: zenoh::liveliness::LivelinessToken,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    queue: Queue<Sample>,
    doorbell: Doorbell,
    /// Counted by the Zenoh callback that could not queue them.
    dropped: Arc<AtomicU64>,
    filter: PoseFilter,
    frame: RecordedFrame,
    timeout_ns: u64,
    last_accepted: Option<u64>,
    refusals: Failures,
    /// Its counters but `ros2_queue_full` (the callback's, in `dropped`).
    counters: Ros2Counters,
}

impl Ros2Link {
    /// Opens the session of `ros2` and subscribes to its topic.
    pub fn open(ros2: &Ros2PoseConfig) -> Result<Self> {
        let session = ros2
            .zenoh
            .open()
            .context("opening the Zenoh session of the ROS 2 pose source")?;
        let filter = PoseFilter::new(ros2);
        let (node, node_token) =
            emtrack_remote::ros2_node(&session, ros2.domain_id, &ros2.namespace, &ros2.node)?;
        let subscription =
            node.subscription(1, &ros2.topic, PoseStamped::TYPE, Qos::SENSOR_DATA)?;
        let subscription_token = emtrack_remote::declare_token(&session, &subscription.token)?;
        let doorbell = Doorbell::new()?;
        let (tx, queue): (SyncSender<Sample>, Queue<Sample>) = sync_channel(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let (ring, lost) = (doorbell.clone(), dropped.clone());
        let key = filter.subscription_key();
        let subscriber = session
            .declare_subscriber(key.clone())
            .callback(move |s: zenoh::sample::Sample| {
                let item = (
                    s.key_expr().as_str().to_owned(),
                    s.payload().to_bytes().into_owned(),
                    s.attachment().map(|a| a.to_bytes().into_owned()),
                );
                match tx.try_send(item) {
                    Ok(()) => ring.ring(),
                    Err(TrySendError::Full(_)) => {
                        lost.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TrySendError::Disconnected(_)) => {}
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        tracing::info!(topic = %ros2.topic, key = %key, "ROS 2 pose source");
        Ok(Self {
            _session: session,
            _node_token: node_token,
            _subscription_token: subscription_token,
            _subscriber: subscriber,
            queue,
            doorbell,
            dropped,
            filter,
            frame: ros2.frame,
            timeout_ns: ros2.timeout_ms * 1_000_000,
            last_accepted: None,
            refusals: Failures::default(),
            counters: Ros2Counters::default(),
        })
    }
}

impl Link for Ros2Link {
    fn sources(&mut self) -> LinkSources {
        LinkSources {
            doorbell: Some(self.doorbell.clone()),
            ticks: Vec::new(),
        }
    }

    /// Every queued sample checked; the accepted ones emitted. The planner's commands are
    /// judged by the gate, never flown: a motion-capture source has no autopilot to fly them.
    fn wake(&mut self, _: LinkWake, io: &mut Io<'_>) -> Result<()> {
        while let Ok((key, payload, attachment)) = self.queue.try_recv() {
            self.counters.ros2_samples += 1;
            let offset = emtrack_bus::realtime_minus_monotonic_ns();
            match self
                .filter
                .check(&key, &payload, attachment.as_deref(), offset, io.now)
            {
                Ok(a) => {
                    match self.frame {
                        RecordedFrame::Body => io.body(a.stamp_ns, &a.position, &a.attitude),
                        RecordedFrame::Sensor => io.sensor(SensorPose::new(
                            a.stamp_ns,
                            a.position.into(),
                            quaternion_to_wxyz(&a.attitude),
                        )),
                    }
                    self.last_accepted = Some(io.now);
                }
                Err(r) => {
                    if self.refusals.count() {
                        tracing::warn!(key = %key, "ROS 2 pose refused: {r:?}; further refusals are counted");
                    }
                    refuse(&mut self.counters, r);
                }
            }
        }
        Ok(())
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        Ros2Counters {
            ros2_queue_full: self.dropped.load(Ordering::Relaxed),
            ..self.counters
        }
        .list()
        .to_vec()
    }

    /// Degraded when no pose was accepted for `timeout_ms`.
    fn degraded(&self, now_ns: u64) -> bool {
        let fresh = self
            .last_accepted
            .is_some_and(|t| now_ns.saturating_sub(t) <= self.timeout_ns);
        !fresh
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_ros2::msgs::{Header, Pose, Time};

    fn config() -> Ros2PoseConfig {
        toml::from_str("topic = \"/mocap/uav1/pose\"\nframe_id = \"world\"").expect("valid")
    }

    const OFFSET: i64 = 1_766_000_000_000_000_000;
    const NOW: u64 = 100_000_000_000;

    fn sample(stamp_mono: u64, frame: &str, q: [f64; 4]) -> Vec<u8> {
        PoseStamped {
            header: Header {
                stamp: Time::from_ns(stamp_mono as i64 + OFFSET),
                frame_id: frame.into(),
            },
            pose: Pose {
                position: [1.0, 2.0, 3.0],
                orientation_xyzw: q,
            },
        }
        .to_cdr()
    }

    #[test]
    fn a_good_sample_is_accepted_and_each_bad_one_refused_for_its_reason() {
        let mut f = PoseFilter::new(&config());
        let key = f.keys[0].clone();
        assert_eq!(f.subscription_key(), "0/mocap/uav1/pose/*/*");
        assert!(key.ends_with(&types::type_hash(PoseStamped::TYPE).expect("known")));
        let att = Attachment {
            sequence: 1,
            source_time_ns: 0,
            gid: [1; 16],
        }
        .to_bytes();
        let unit = [0.0, 0.0, 0.6, 0.8];
        let good = sample(NOW - 1_000_000, "world", unit);
        let a = f
            .check(&key, &good, Some(&att), OFFSET, NOW)
            .expect("accepted");
        assert_eq!(a.stamp_ns, NOW - 1_000_000);
        assert_eq!(a.position, Vec3::new(1.0, 2.0, 3.0));
        let check = |f: &mut PoseFilter, key: &str, payload: &[u8], att: Option<&[u8]>| {
            f.check(key, payload, att, OFFSET, NOW)
        };
        let next = sample(NOW, "world", unit);
        let wrong_hash = key.replace("RIHS01_1", "RIHS01_2");
        assert_eq!(
            check(&mut f, &wrong_hash, &next, Some(&att)),
            Err(Refusal::TypeHash)
        );
        let other_type = key.replace("PoseStamped_", "PointStamped_");
        assert_eq!(
            check(&mut f, &other_type, &next, Some(&att)),
            Err(Refusal::TypeHash)
        );
        assert_eq!(check(&mut f, &key, &next, None), Err(Refusal::Attachment));
        assert_eq!(
            check(&mut f, &key, &next, Some(&att[..20])),
            Err(Refusal::Attachment)
        );
        assert_eq!(
            check(&mut f, &key, &next[..40], Some(&att)),
            Err(Refusal::Cdr)
        );
        assert_eq!(
            check(&mut f, &key, &[0, 1, 0, 0], Some(&att)),
            Err(Refusal::Cdr)
        );
        let mocap = sample(NOW, "mocap", unit);
        assert_eq!(
            check(&mut f, &key, &mocap, Some(&att)),
            Err(Refusal::FrameId)
        );
        let not_unit = sample(NOW, "world", [0.0, 0.0, 0.6, 0.9]);
        assert_eq!(
            check(&mut f, &key, &not_unit, Some(&att)),
            Err(Refusal::Invalid)
        );
        let nan = sample(NOW, "world", [f64::NAN, 0.0, 0.0, 1.0]);
        assert_eq!(check(&mut f, &key, &nan, Some(&att)), Err(Refusal::Invalid));
        let old = sample(NOW - 600_000_000, "world", unit);
        assert_eq!(check(&mut f, &key, &old, Some(&att)), Err(Refusal::Stale));
        let future = sample(NOW + 600_000_000, "world", unit);
        assert_eq!(
            check(&mut f, &key, &future, Some(&att)),
            Err(Refusal::Stale)
        );
        assert_eq!(
            check(&mut f, &key, &good, Some(&att)),
            Err(Refusal::Backwards)
        );
        // Humble's publisher has no hash; the CDR is then the only check.
        let humble = f.keys[1].clone();
        assert!(humble.ends_with("TypeHashNotSupported"));
        assert!(check(&mut f, &humble, &next, Some(&att)).is_ok());
    }

    #[test]
    fn a_config_names_what_is_wrong() {
        let dir = std::path::Path::new(".");
        assert!(config().validated(dir).is_ok());
        for (text, says) in [
            ("topic = \"mocap/pose\"", "absolute"),
            ("topic = \"/mocap/uav-1\"", "ros2.topic"),
            ("topic = \"/p\"\ndomain_id = 300", "0–232"),
            ("topic = \"/p\"\nmax_age_ms = 0", "max_age_ms"),
            ("topic = \"/p\"\nnode = \"a b\"", "ros2.node"),
        ] {
            let c: Ros2PoseConfig = toml::from_str(text).expect(text);
            let e = format!("{:#}", c.validated(dir).expect_err(text));
            assert!(e.contains(says), "{text}: {e}");
        }
    }
}

//! What the gateway publishes on the public Zenoh session, in emtrack's own encodings (JSON and
//! bincode, `emtrack_msgs::remote`): the estimates, the decimated sensor pose, the simulated
//! truth, the image patches and every watched process's status. The ROS 2 topics are the other
//! outlet ([`crate::ros2`]).
//!
//! Estimates go out express, at real-time priority, dropped under congestion: a slow or lost
//! remote link must never hold up the vehicle. Patches are pictures for people: low priority,
//! dropped under congestion, never ahead of estimates.

use std::time::{Duration, Instant};

use anyhow::Result;
use emtrack_msgs::remote::{
    ESTIMATE_SCHEMA, PATCH_SCHEMA, RemoteEstimate, RemotePatch, RemotePose, RemoteStatus,
    RemoteTruth, STATUS_SCHEMA, TRUTH_SCHEMA,
};
use emtrack_msgs::{Estimate, ImagePatch, SensorPose, Status, Truth};
use emtrack_remote::{DualPublisher, Keys};
use zenoh::Wait;

/// The public session's publishers.
pub struct ZenohOut {
    estimate: DualPublisher,
    pose: DualPublisher,
    truth: DualPublisher,
    patch: zenoh::pubsub::Publisher<'static>,
    statuses: Vec<DualPublisher>,
    pose_period: Duration,
    last_pose: Option<Instant>,
}

impl ZenohOut {
    /// Declares them on `public`: the estimates of `target`, the pose and truth of `sensor`
    /// (the pose at `pose_rate_hz`), the patches, and the statuses of `processes`.
    pub fn declare(
        public: &zenoh::Session,
        keys: &Keys,
        target: &str,
        sensor: &str,
        pose_rate_hz: f64,
        processes: &[String],
    ) -> Result<Self> {
        let patch_key = keys.patch(sensor);
        Ok(Self {
            estimate: DualPublisher::declare(public, &keys.estimate(target), ESTIMATE_SCHEMA)?,
            pose: DualPublisher::declare(public, &keys.pose(sensor), "emtrack.Pose.v1")?,
            truth: DualPublisher::declare(public, &keys.truth(sensor), TRUTH_SCHEMA)?,
            patch: public
                .declare_publisher(patch_key.clone())
                .encoding(emtrack_remote::bincode_encoding(PATCH_SCHEMA))
                .priority(zenoh::qos::Priority::DataLow)
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .wait()
                .map_err(|e| anyhow::anyhow!("publisher on {patch_key}: {e}"))?,
            statuses: processes
                .iter()
                .map(|p| {
                    Ok(DualPublisher::declare(
                        public,
                        &keys.status(p),
                        STATUS_SCHEMA,
                    )?)
                })
                .collect::<Result<_>>()?,
            pose_period: Duration::from_secs_f64(1.0 / pose_rate_hz),
            last_pose: None,
        })
    }

    /// Whether a pose is due at `now` (the decimation for remote planners); takes the slot.
    pub fn pose_due(&mut self, now: Instant) -> bool {
        let due = self
            .last_pose
            .is_none_or(|t| now.duration_since(t) >= self.pose_period);
        if due {
            self.last_pose = Some(now);
        }
        due
    }

    /// Publishes a sensor pose.
    pub fn pose(&self, p: &SensorPose) -> Result<(), emtrack_remote::Error> {
        self.pose.put(&RemotePose {
            stamp_ns: p.stamp_ns,
            position: p.position,
            orientation_wxyz: p.orientation_wxyz,
        })
    }

    /// Publishes a truth.
    pub fn truth(&self, t: &Truth) -> Result<(), emtrack_remote::Error> {
        self.truth.put(&RemoteTruth::from(t))
    }

    /// Publishes an estimate; its JSON and bincode, for the latest-estimate queryables.
    pub fn estimate(&self, e: &Estimate) -> Result<(Vec<u8>, Vec<u8>), emtrack_remote::Error> {
        let remote = RemoteEstimate::from(e);
        let json = serde_json::to_vec(&remote)
            .map_err(|e| emtrack_remote::Error::zenoh("encoding JSON", e))?;
        let bincode = emtrack_msgs::remote::to_bincode(&remote);
        self.estimate.put_bytes(json.clone(), bincode.clone())?;
        Ok((json, bincode))
    }

    /// Publishes a patch; `Ok(false)` for a patch with no remote form (a kind or pixel format of
    /// a newer detector).
    pub fn patch(&self, p: &ImagePatch) -> zenoh::Result<bool> {
        let Some(remote) = RemotePatch::from_patch(p) else {
            return Ok(false);
        };
        self.patch
            .put(emtrack_msgs::remote::to_bincode(&remote))
            .wait()
            .map(|()| true)
    }

    /// Publishes the status of watched process `i`.
    pub fn status(&self, i: usize, s: &Status) -> Result<(), emtrack_remote::Error> {
        self.statuses[i].put(&RemoteStatus::from(s))
    }
}

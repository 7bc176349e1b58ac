//! The `files` source: a recorded pose list replayed in real time (scaled by `rate`) from the
//! vehicle's start, with its recorded stamps.
//!
//! ```text
//! <poses_csv>   #timestamp [ns],px,py,pz,qw,qx,qy,qz[,...]   (EuRoC's ground-truth column order;
//!                                                             extra columns ignored)
//! ```
//!
//! The poses are the camera's optical frame in the world (`frame = "sensor"`, what emtrack's
//! own recordings hold) or the vehicle body's, FLU in ENU (`frame = "body"`, a motion-capture or
//! autopilot log), then composed with `camera_to_body` like every live pose.
//!
//! The camera's `files` source replays the frames of the same recording and releases each one
//! once a pose at or after its stamp has come from here, so list the camera *before* the vehicle
//! in the run config: it is then listening when the first pose goes out. Values are passed on as
//! recorded, even if bad: every consumer validates poses and counts what it refuses. A restarted
//! vehicle starts the list over; its consumers refuse the stamps going back, counted.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use emtrack_bus::csv::ReplayClock;
use emtrack_core::frames::CameraMount;
use emtrack_core::geometry::{Vec3, quaternion_from_wxyz};
use emtrack_msgs::SensorPose;
use serde::Deserialize;

use crate::link::sensor_pose;

/// Which frame the recorded poses are of.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecordedFrame {
    /// The camera's optical frame in the world: published as recorded.
    #[default]
    Sensor,
    /// The vehicle body (FLU) in ENU: composed with `camera_to_body`.
    Body,
}

/// Settings of the `files` source.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilesConfig {
    /// The pose list (relative to the working directory).
    pub poses_csv: PathBuf,
    /// Which frame the poses are of.
    #[serde(default)]
    pub frame: RecordedFrame,
    /// Replay speed (1 = real time); the camera's `files.rate` must be the same.
    #[serde(default = "one")]
    pub rate: f64,
}

fn one() -> f64 {
    1.0
}

/// A loaded pose list being replayed.
#[derive(Debug)]
pub(crate) struct PoseReplay {
    poses: Vec<SensorPose>,
    next: usize,
    /// Started by the first tick, from the first pose.
    clock: ReplayClock,
}

impl PoseReplay {
    /// Reads and checks the list (`dir` resolves a relative path), composing body poses with
    /// `mount`.
    pub fn open(config: &FilesConfig, dir: &Path, mount: &CameraMount) -> Result<Self> {
        let clock = ReplayClock::new(config.rate)?;
        let path = dir.join(&config.poses_csv);
        let mut poses = Vec::new();
        for (line, fields) in emtrack_bus::csv::records(&path)? {
            if fields.len() < 8 {
                bail!(
                    "{}:{line}: expected `timestamp,px,py,pz,qw,qx,qy,qz`",
                    path.display()
                );
            }
            let stamp_ns: u64 = fields[0]
                .parse()
                .with_context(|| format!("{}:{line}: timestamp", path.display()))?;
            let mut v = [0.0; 7];
            for (k, f) in fields[1..8].iter().enumerate() {
                v[k] = f
                    .parse()
                    .with_context(|| format!("{}:{line}: field {} `{f}`", path.display(), k + 2))?;
            }
            let recorded = SensorPose::new(stamp_ns, [v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]]);
            poses.push(match config.frame {
                RecordedFrame::Sensor => recorded,
                // A body pose that is no pose (NaN, not a unit quaternion) is passed on as
                // recorded, for the consumers to refuse: composing it would hide what it was.
                RecordedFrame::Body => quaternion_from_wxyz(recorded.orientation_wxyz)
                    .ok()
                    .filter(|_| recorded.position.iter().all(|p| p.is_finite()))
                    .map_or(recorded, |attitude| {
                        sensor_pose(mount, stamp_ns, &Vec3::from(recorded.position), &attitude)
                    }),
            });
        }
        if poses.is_empty() {
            bail!("files: {} holds no poses", path.display());
        }
        // In stamp order (stable: equal stamps keep the list's order, for the consumers to
        // refuse the second).
        poses.sort_by_key(|p| p.stamp_ns);
        Ok(Self {
            poses,
            next: 0,
            clock,
        })
    }

    /// Every pose due by `now_ns` not yet replayed, in stamp order.
    pub fn due(&mut self, now_ns: u64, mut emit: impl FnMut(SensorPose)) {
        self.clock.start(now_ns, self.poses[0].stamp_ns);
        while let Some(pose) = self.poses.get(self.next) {
            if self.clock.due(pose.stamp_ns).is_none_or(|due| due > now_ns) {
                break;
            }
            self.next += 1;
            emit(*pose);
        }
    }

    /// Whether every pose was replayed.
    pub fn ended(&self) -> bool {
        self.next >= self.poses.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, text: &str) -> FilesConfig {
        std::fs::write(dir.join("pose.csv"), text).expect("written");
        FilesConfig {
            poses_csv: "pose.csv".into(),
            frame: RecordedFrame::Sensor,
            rate: 2.0,
        }
    }

    #[test]
    fn poses_are_replayed_in_stamp_order_at_their_rate() {
        let dir = emtrack_tests::TempDir::new("replay");
        let config = write(
            dir.path(),
            "#timestamp [ns],px,py,pz,qw,qx,qy,qz\n3000000000,3,0,0,1,0,0,0\n1000000000,1,0,0,1,0,0,0,9\n\n2000000000,2,0,0,1,0,0,0\n",
        );
        let mut r = PoseReplay::open(&config, dir.path(), &CameraMount::default()).expect("valid");
        let mut got = Vec::new();
        r.due(50, |p| got.push(p.position[0]));
        assert_eq!(got, [1.0], "the first at once");
        // At rate 2 the second is due 0.5 s later.
        r.due(50 + 499_999_999, |p| got.push(p.position[0]));
        assert_eq!(got, [1.0]);
        r.due(50 + 500_000_000, |p| got.push(p.position[0]));
        assert_eq!(got, [1.0, 2.0]);
        assert!(!r.ended());
        r.due(50 + 1_000_000_000, |p| got.push(p.position[0]));
        assert_eq!(got, [1.0, 2.0, 3.0]);
        assert!(r.ended());
    }

    #[test]
    fn body_poses_go_through_the_mount_and_bad_ones_pass_as_recorded() {
        let dir = emtrack_tests::TempDir::new("replay");
        let mut config = write(
            dir.path(),
            "1000,1,2,3,1,0,0,0\n2000,NaN,2,3,1,0,0,0\n3000,1,2,3,2,0,0,0\n",
        );
        config.frame = RecordedFrame::Body;
        let mount = CameraMount::new([0.1, 0.0, 0.0], [0.0; 3]).expect("valid");
        let mut r = PoseReplay::open(&config, dir.path(), &mount).expect("valid");
        let mut got = Vec::new();
        r.due(0, |p| got.push(p));
        r.due(10_000, |p| got.push(p));
        assert_eq!(got.len(), 3);
        // Body at (1, 2, 3) facing east: the camera 0.1 m ahead, looking east.
        assert!((got[0].position[0] - 1.1).abs() < 1e-12, "{:?}", got[0]);
        let forward = sensor_pose(&mount, 1000, &Vec3::new(1.0, 2.0, 3.0), &Default::default());
        assert_eq!(got[0].orientation_wxyz, forward.orientation_wxyz);
        assert!(got[1].position[0].is_nan());
        assert_eq!(got[2].orientation_wxyz, [2.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn broken_lists_are_refused_with_the_line() {
        let dir = emtrack_tests::TempDir::new("replay");
        for (text, says) in [
            ("1000,1,2,3,1,0,0\n", "pose.csv:1: expected"),
            (
                "1000,1,2,3,1,0,0,0\nsoon,1,2,3,1,0,0,0\n",
                "pose.csv:2: timestamp",
            ),
            ("1000,1,2,x,1,0,0,0\n", "field 4 `x`"),
            ("# only a header\n", "holds no poses"),
        ] {
            let config = write(dir.path(), text);
            let e = PoseReplay::open(&config, dir.path(), &CameraMount::default())
                .expect_err(text)
                .to_string();
            assert!(e.contains(says), "{text:?}: {e}");
        }
        let missing = FilesConfig {
            poses_csv: "absent.csv".into(),
            ..write(dir.path(), "1000,1,2,3,1,0,0,0\n")
        };
        let e =
            PoseReplay::open(&missing, dir.path(), &CameraMount::default()).expect_err("absent");
        assert!(format!("{e:#}").contains("absent.csv"), "{e:#}");
    }
}

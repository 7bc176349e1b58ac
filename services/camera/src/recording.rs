//! Replays a flight recording (the MCAP of `emtrack run --record`): its frames, with their
//! recorded stamps and pixels, and its poses, in the order the recorded estimator consumed
//! them, so that a detector and an estimator downstream make the same estimates again.
//!
//! The estimator interpolates each measurement's pose from the poses that had arrived when it
//! woke; live, that depends on timing. The recording holds, for every estimate, the newest pose
//! the estimator had drained (`EstimatorInput`), so the replay publishes exactly the poses up to
//! that one, then the frame, and then waits until the estimator has consumed that frame's
//! measurement (its own `EstimatorInput`, which this source is woken by) before any later pose
//! goes out. That lock-step is what makes the replay lossless and exact at any speed; at
//! `speed = "max"` it is also the only pacing. A frame the recorded estimator never consumed
//! (lost upstream of it live) is skipped, so the replay's estimator sees what the recorded one
//! saw; every skip and every mismatch is counted (`counters`), and `exact_plan` says whether the
//! recording had the consumption record at all (a recording without it is paced by the frame
//! stamps: each frame goes after the first pose past its stamp).

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::mpsc;

use anyhow::{Result, bail};
use emtrack_bus::csv::ReplayClock;
use emtrack_flight::FramePixels;
use emtrack_msgs::{EstimatorInput, FrameHeader, SensorPose, Truth, input_kind};
use serde::Deserialize;

use crate::{FrameSource, PoseRole, SourceOutput};

/// How fast a recording is replayed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Speed {
    /// As fast as the pipeline consumes the frames.
    Max,
    /// Recorded time divided by this factor (1: real time), never faster than the pipeline.
    Factor(f64),
}

impl<'de> Deserialize<'de> for Speed {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Name(String),
            Factor(f64),
        }
        match Repr::deserialize(d)? {
            Repr::Name(n) if n == "max" => Ok(Speed::Max),
            Repr::Name(n) => Err(serde::de::Error::custom(format!(
                "speed `{n}`: \"max\" or a factor > 0"
            ))),
            Repr::Factor(f) if f.is_finite() && f > 0.0 => Ok(Speed::Factor(f)),
            Repr::Factor(f) => Err(serde::de::Error::custom(format!(
                "speed {f}: a factor must be > 0"
            ))),
        }
    }
}

fn max_speed() -> Speed {
    Speed::Max
}

/// Settings of the recording source.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingConfig {
    /// The MCAP file (relative to the working directory).
    pub path: PathBuf,
    /// `"max"` (default) or a factor of real time.
    #[serde(default = "max_speed")]
    pub speed: Speed,
    /// The target whose estimator's consumption paces the replay.
    #[serde(default = "emtrack_bus::names::defaults::target")]
    pub target: String,
    /// How long a published frame waits for the estimator to consume it before the replay
    /// goes on without (counted as `consumption_timeouts`), ms.
    #[serde(default = "default_wait_ms")]
    pub wait_ms: u64,
}

fn default_wait_ms() -> u64 {
    2000
}

/// Frames in a row left unconsumed (each after `wait_ms`) before the replay gives up with an
/// error: the pipeline downstream is not there.
const MAX_UNANSWERED: u32 = 5;

/// A frame the recorded estimator consumed, and the poses it had drained by then.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Step {
    /// The frame's recorded stamp (its measurement's).
    stamp_ns: u64,
    /// Poses `0..poses_until` of the recording go out before the frame.
    poses_until: usize,
}

/// The order of a replay: which frames go, and after which poses.
#[derive(Debug, Default, PartialEq)]
struct Plan {
    steps: VecDeque<Step>,
    /// Consumption records whose newest pose is not in the recording (the recorder lost it):
    /// the poses up to its stamp go instead.
    poses_unmatched: u64,
    /// Whether the plan follows recorded consumption (false: frame stamps).
    exact: bool,
}

impl Plan {
    /// From the recorded consumption: every measurement the estimator answered, in its order,
    /// with the newest pose it had drained (matched by `seq` and stamp, searched forward, as
    /// the estimator drains in publish order).
    fn from_inputs(inputs: &[EstimatorInput], poses: &[SensorPose]) -> Self {
        let mut plan = Plan {
            exact: true,
            ..Plan::default()
        };
        let mut until: usize = 0;
        for i in inputs.iter().filter(|i| i.kind == input_kind::MEASUREMENT) {
            if i.pose_seq != u64::MAX {
                // From the newest pose already out: two measurements drained in one wake had
                // the same newest pose.
                let from = until.saturating_sub(1);
                let found = poses[from..]
                    .iter()
                    .position(|p| (p.seq, p.stamp_ns) == (i.pose_seq, i.pose_stamp_ns));
                until = match found {
                    Some(k) => from + k + 1,
                    None => {
                        plan.poses_unmatched += 1;
                        until.max(poses.partition_point(|p| p.stamp_ns <= i.pose_stamp_ns))
                    }
                };
            }
            plan.steps.push_back(Step {
                stamp_ns: i.stamp_ns,
                poses_until: until,
            });
        }
        plan
    }

    /// Without a consumption record: every frame, after the poses up to and including the
    /// first one past its stamp (so the estimator interpolates, never extrapolates).
    fn from_frame_stamps(stamps: &[u64], poses: &[SensorPose]) -> Self {
        let mut until = 0;
        let steps = stamps
            .iter()
            .map(|&stamp_ns| {
                let after = poses.partition_point(|p| p.stamp_ns <= stamp_ns);
                until = until.max((after + 1).min(poses.len()));
                Step {
                    stamp_ns,
                    poses_until: until,
                }
            })
            .collect();
        Plan {
            steps,
            poses_unmatched: 0,
            exact: false,
        }
    }
}

/// Frames the reading thread keeps decoded ahead of the replay (8 frames: 2.5 MB at 640×480).
const READ_AHEAD: usize = 8;

/// What the reading thread hands over.
enum Read {
    Frame(FrameHeader, FramePixels),
    /// The end of the file's frames: how many were skipped, and why it ended early if it did.
    End {
        unreadable: u64,
        truncated: Option<String>,
    },
}

/// Streams the frames of the recording from a thread of their own: decompressing a chunk
/// and copying the frames out of it overlaps the detector's and estimator's work on the frame
/// before, instead of adding to each lock-step round. The thread ends at the end of the file,
/// or when the source is dropped (its next send fails).
fn read_ahead(mut frames: emtrack_flight::Frames) -> mpsc::Receiver<Read> {
    let (tx, rx) = mpsc::sync_channel(READ_AHEAD);
    std::thread::spawn(move || {
        for (h, px) in frames.by_ref() {
            if tx.send(Read::Frame(h, px)).is_err() {
                return;
            }
        }
        let _ = tx.send(Read::End {
            unreadable: frames.rejected.values().sum(),
            truncated: frames.truncated.take(),
        });
    });
    rx
}

/// What the planning thread hands over.
struct Loaded {
    poses: Vec<SensorPose>,
    /// By stamp.
    truths: BTreeMap<u64, Truth>,
    plan: Plan,
}

/// Reads the recording's poses, truth and consumption record, and plans the replay, on a
/// thread of its own.
fn load(path: PathBuf) -> mpsc::Receiver<Result<Loaded>> {
    let (tx, rx) = mpsc::sync_channel(1);
    std::thread::spawn(move || {
        let _ = tx.send(plan_of(&path));
    });
    rx
}

fn plan_of(path: &std::path::Path) -> Result<Loaded> {
    let flight = emtrack_flight::read(path)?;
    if let Some(why) = &flight.truncated {
        tracing::warn!(path = %path.display(), "the recording ends early: {why}");
    }
    let plan = if flight.inputs.is_empty() {
        tracing::warn!(
            "recording: no estimator input channel: frames go by their stamps, and the replay \
             may not reproduce the recorded estimates"
        );
        let stamps: Vec<u64> = emtrack_flight::frames(path)?
            .map(|(h, _)| h.stamp_ns)
            .collect();
        Plan::from_frame_stamps(&stamps, &flight.poses)
    } else {
        Plan::from_inputs(&flight.inputs, &flight.poses)
    };
    Ok(Loaded {
        truths: flight.truths.iter().map(|t| (t.stamp_ns, *t)).collect(),
        poses: flight.poses,
        plan,
    })
}

/// A recording being replayed.
pub struct RecordingSource {
    config: RecordingConfig,
    width: u32,
    height: u32,
    frame_bytes: usize,
    frames: mpsc::Receiver<Read>,
    /// Frames the reader skipped (known at the end of the file).
    unreadable: u64,
    /// The next frame of the file, taken from the reader.
    pending: Option<(FrameHeader, FramePixels)>,
    /// The plan being read, until it is there.
    loading: Option<mpsc::Receiver<Result<Loaded>>>,
    poses: Vec<SensorPose>,
    next_pose: usize,
    truths: BTreeMap<u64, Truth>,
    plan: Plan,
    clock: Option<ReplayClock>,
    /// Stamp of the published frame whose consumption is awaited, and since when.
    awaiting: Option<(u64, u64)>,
    finished: bool,
    replayed: u64,
    not_consumed: u64,
    missing: u64,
    wrong_size: u64,
    timeouts: u64,
    unanswered_in_a_row: u32,
}

impl RecordingSource {
    /// Opens the recording: its first frame (the size of every frame), then two threads, one
    /// reading the poses, truth and consumption record into the plan, one streaming the frames.
    /// Reading the plan means decompressing the whole file (a minute of flight takes a couple
    /// of seconds here), so it happens after the camera reported ready, while the loop ticks;
    /// the first frame goes once the plan is there.
    pub fn open(config: &RecordingConfig) -> Result<Self> {
        let (frames, first) = emtrack_flight::first_frame(&config.path)?;
        let (h, _) = &first;
        let (width, height, frame_bytes) =
            (h.width, h.height, h.stride as usize * h.height as usize);
        let clock = match config.speed {
            Speed::Max => None,
            Speed::Factor(f) => Some(ReplayClock::new(f)?),
        };
        Ok(Self {
            config: config.clone(),
            width,
            height,
            frame_bytes,
            frames: read_ahead(frames),
            unreadable: 0,
            pending: Some(first),
            loading: Some(load(config.path.clone())),
            truths: BTreeMap::new(),
            poses: Vec::new(),
            next_pose: 0,
            plan: Plan::default(),
            clock,
            awaiting: None,
            finished: false,
            replayed: 0,
            not_consumed: 0,
            missing: 0,
            wrong_size: 0,
            timeouts: 0,
            unanswered_in_a_row: 0,
        })
    }

    /// Checks the recording as [`RecordingSource::open`] would open it (a readable MCAP file
    /// with a native frame), starting nothing.
    pub fn check(config: &RecordingConfig) -> Result<()> {
        emtrack_flight::first_frame(&config.path).map(|_| ())
    }

    /// Takes the plan once the reading thread has it; `false` while it is still reading.
    fn loaded(&mut self) -> Result<bool> {
        let Some(rx) = &self.loading else {
            return Ok(true);
        };
        let loaded = match rx.try_recv() {
            Ok(loaded) => loaded?,
            Err(mpsc::TryRecvError::Empty) => return Ok(false),
            Err(mpsc::TryRecvError::Disconnected) => bail!(
                "recording: the thread reading {} ended without a plan",
                self.config.path.display()
            ),
        };
        self.poses = loaded.poses;
        self.truths = loaded.truths;
        self.plan = loaded.plan;
        self.loading = None;
        Ok(true)
    }

    /// The next frame of the file, `None` at its end.
    fn next_frame(&mut self) -> Option<(FrameHeader, FramePixels)> {
        if let Some(f) = self.pending.take() {
            return Some(f);
        }
        match self.frames.recv() {
            Ok(Read::Frame(h, px)) => Some((h, px)),
            Ok(Read::End {
                unreadable,
                truncated,
            }) => {
                self.unreadable = unreadable;
                if let Some(why) = truncated {
                    tracing::warn!("the recording's frames end early: {why}");
                }
                None
            }
            // The reader is gone without an end: it panicked.
            Err(_) => None,
        }
    }

    fn publish_poses(&mut self, until: usize, out: &mut dyn SourceOutput) -> Result<()> {
        while self.next_pose < until.min(self.poses.len()) {
            out.pose(self.poses[self.next_pose])?;
            self.next_pose += 1;
        }
        Ok(())
    }
}

impl FrameSource for RecordingSource {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn frame_bytes(&self) -> usize {
        self.frame_bytes
    }

    fn advance(&mut self, now_ns: u64, out: &mut dyn SourceOutput) -> Result<()> {
        if !self.loaded()? {
            return Ok(());
        }
        loop {
            if let Some((_, since)) = self.awaiting {
                if now_ns.saturating_sub(since) < self.config.wait_ms.saturating_mul(1_000_000) {
                    return Ok(());
                }
                self.timeouts += 1;
                self.unanswered_in_a_row += 1;
                if self.unanswered_in_a_row >= MAX_UNANSWERED {
                    bail!(
                        "recording: the last {MAX_UNANSWERED} replayed frames were not consumed \
                         within {} ms each: is the detector or the estimator of target `{}` \
                         running?",
                        self.config.wait_ms,
                        self.config.target
                    );
                }
                tracing::warn!(
                    ms = self.config.wait_ms,
                    "no estimate for a replayed frame: going on without"
                );
                self.awaiting = None;
            }
            let Some((header, pixels)) = self.next_frame() else {
                // The file's frames are done: what the plan still holds never came.
                self.missing += self.plan.steps.len() as u64;
                self.plan.steps.clear();
                self.publish_poses(self.poses.len(), out)?;
                self.finished = true;
                return Ok(());
            };
            // Consumed frames the recorder lost: the replay cannot show them again.
            while self
                .plan
                .steps
                .front()
                .is_some_and(|s| s.stamp_ns < header.stamp_ns)
            {
                self.plan.steps.pop_front();
                self.missing += 1;
            }
            let Some(step) = self
                .plan
                .steps
                .front()
                .copied()
                .filter(|s| s.stamp_ns == header.stamp_ns)
            else {
                self.not_consumed += 1;
                continue;
            };
            if pixels.len() != self.frame_bytes
                || (header.width, header.height) != (self.width, self.height)
            {
                // A camera restarted in another mode mid-flight: the replay's frame service
                // has one size.
                self.plan.steps.pop_front();
                self.missing += 1;
                self.wrong_size += 1;
                continue;
            }
            if let Some(clock) = &mut self.clock {
                clock.start(now_ns, header.stamp_ns);
                if clock.due(header.stamp_ns).is_some_and(|due| now_ns < due) {
                    self.pending = Some((header, pixels));
                    return Ok(());
                }
            }
            self.plan.steps.pop_front();
            self.publish_poses(step.poses_until, out)?;
            let truth = self.truths.get(&header.stamp_ns).copied();
            out.frame(header, &mut |buf| buf.copy_from_slice(&pixels), truth)?;
            self.replayed += 1;
            self.awaiting = Some((header.stamp_ns, now_ns));
        }
    }

    fn finished(&self) -> bool {
        self.finished
    }

    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.clear();
        out.extend([
            ("frames_replayed", self.replayed),
            ("frames_not_consumed", self.not_consumed),
            ("consumed_frames_missing", self.missing),
            ("frames_of_another_size", self.wrong_size),
            ("poses_unmatched", self.plan.poses_unmatched),
            ("consumption_timeouts", self.timeouts),
            ("frames_unreadable", self.unreadable),
            ("exact_plan", u64::from(self.plan.exact)),
        ]);
    }

    fn poses(&self) -> PoseRole {
        PoseRole::Publishes
    }

    fn paced_by(&self) -> Option<&str> {
        Some(&self.config.target)
    }

    fn offer_consumed(&mut self, input: &EstimatorInput) {
        if input.kind == input_kind::MEASUREMENT
            && self
                .awaiting
                .is_some_and(|(stamp, _)| stamp == input.stamp_ns)
        {
            self.awaiting = None;
            self.unanswered_in_a_row = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(seq: u64, stamp_ns: u64) -> SensorPose {
        SensorPose {
            seq,
            ..SensorPose::new(stamp_ns, [0.0; 3], [1.0, 0.0, 0.0, 0.0])
        }
    }

    fn input(stamp_ns: u64, pose_seq: u64, pose_stamp_ns: u64) -> EstimatorInput {
        EstimatorInput {
            version: emtrack_msgs::VERSION,
            kind: input_kind::MEASUREMENT,
            estimate_seq: 0,
            measurement_seq: 0,
            frame_seq: 0,
            stamp_ns,
            pose_seq,
            pose_stamp_ns,
            poses_drained: 0,
        }
    }

    #[test]
    fn the_plan_puts_out_exactly_the_poses_the_estimator_had() {
        // Poses every 5 ms; a vehicle restart numbers from 0 again at 30 ms.
        let poses: Vec<_> = [
            (0, 0),
            (1, 5),
            (2, 10),
            (3, 15),
            (4, 20),
            (5, 25),
            (0, 30),
            (1, 35),
        ]
        .iter()
        .map(|&(s, t)| pose(s, t * 1_000_000))
        .collect();
        let ms = 1_000_000;
        let inputs = [
            // Live, the pose after the frame had not come: the estimator extrapolated.
            input(12 * ms, 2, 10 * ms),
            // Two measurements drained in one wake: the same poses.
            input(14 * ms, 3, 15 * ms),
            input(16 * ms, 3, 15 * ms),
            // After the restart: seq 1 again, told apart by its stamp.
            input(33 * ms, 1, 35 * ms),
            // A coast is not a frame.
            EstimatorInput {
                kind: input_kind::COAST,
                ..input(40 * ms, 1, 35 * ms)
            },
            // Its newest pose not recorded: the poses up to that stamp go.
            input(50 * ms, 9, 36 * ms),
        ];
        let plan = Plan::from_inputs(&inputs, &poses);
        let until: Vec<_> = plan.steps.iter().map(|s| s.poses_until).collect();
        assert_eq!(until, [3, 4, 4, 8, 8]);
        assert_eq!(plan.poses_unmatched, 1);
        assert!(plan.exact);
        let stamps: Vec<_> = plan.steps.iter().map(|s| s.stamp_ns / ms).collect();
        assert_eq!(stamps, [12, 14, 16, 33, 50]);
    }

    #[test]
    fn without_a_consumption_record_each_frame_waits_for_the_pose_after_it() {
        let ms = 1_000_000;
        let poses: Vec<_> = (0..5).map(|i| pose(i, i * 5 * ms)).collect();
        let plan = Plan::from_frame_stamps(&[2 * ms, 10 * ms, 30 * ms], &poses);
        let until: Vec<_> = plan.steps.iter().map(|s| s.poses_until).collect();
        // 2 ms: poses 0 and 1 (5 ms); 10 ms: up to 15 ms; 30 ms: every pose there is.
        assert_eq!(until, [2, 4, 5]);
        assert!(!plan.exact);
    }

    #[test]
    fn speed_is_max_or_a_positive_factor() {
        #[derive(Deserialize)]
        struct S {
            speed: Speed,
        }
        let parse = |t: &str| toml::from_str::<S>(t).map(|s| s.speed);
        assert_eq!(parse("speed = \"max\"").ok(), Some(Speed::Max));
        assert_eq!(parse("speed = 2.5").ok(), Some(Speed::Factor(2.5)));
        assert_eq!(parse("speed = 1").ok(), Some(Speed::Factor(1.0)));
        for bad in ["speed = 0.0", "speed = -1.0", "speed = \"fast\""] {
            assert!(parse(bad).is_err(), "{bad}");
        }
    }
}

//! The camera process: publishes frames on `<ns>/<sensor>/frame` (rendered or copied straight
//! into loaned shared memory), the sensor pose on `<ns>/<sensor>/pose` at its own rate, and in
//! simulation the truth on `<ns>/<sensor>/truth` (for scoring only).
//!
//! Frame sources sit behind [`FrameSource`]: [`sim::SimSource`] renders a scenario,
//! [`files::FilesSource`] replays an EuRoC-style recording, [`recording::RecordingSource`] a
//! flight recording (MCAP) in lock-step with the estimator; all are clock-driven, advanced by
//! the WaitSet tick. The live sources ([`live::LiveSource`] over `emtrack-capture`: a V4L2
//! camera, a command's raw output) are
//! read by a capture thread that rings the loop's doorbell for each frame, so a frame is
//! published the moment it is read.

#![forbid(unsafe_code)]

pub mod files;
pub mod live;
pub mod recording;
pub mod sim;
#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Result, bail};
use emtrack_bus::event_loop::{Doorbell, Flow, Wake};
use emtrack_bus::service::{Context, Service, Sources};
use emtrack_bus::{
    BusConfig, FrameSender, Qos, Receiver, Sender, StatusReporter, load_camera_info, monotonic_ns,
};
use emtrack_msgs::counters::camera::Camera as CameraCounters;
use emtrack_msgs::tracks::SceneTruth;
use emtrack_msgs::{
    EXPOSURE_AUTO, EstimatorInput, FrameHeader, SensorPose, Truth, VERSION, pixel_format,
};
use serde::Deserialize;

/// Where frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// Render a simulated scenario.
    Sim,
    /// Replay an EuRoC-style recording ([`files`]).
    Files,
    /// Replay a flight recording (MCAP), frames and poses, lossless ([`recording`]).
    Recording,
    /// A V4L2 camera ([`emtrack_capture::v4l2`]).
    V4l2,
    /// Raw frames from a command's standard output ([`emtrack_capture::pipe`]).
    Pipe,
}

/// The camera process's configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// Sensor name in the service names.
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// ROS camera_info YAML of the camera (relative to the working directory).
    pub camera_info: PathBuf,
    /// Which source.
    pub source: SourceKind,
    /// Settings of the simulated source.
    #[serde(default)]
    pub sim: emtrack_sim::camera::SimConfig,
    /// Settings of the file source.
    pub files: Option<files::FilesConfig>,
    /// Settings of the flight-recording source.
    pub recording: Option<recording::RecordingConfig>,
    /// Settings of the V4L2 source.
    pub v4l2: Option<emtrack_capture::v4l2::V4l2Config>,
    /// Settings of the pipe source.
    pub pipe: Option<emtrack_capture::pipe::PipeConfig>,
}

/// Who owns `<ns>/<sensor>/pose` from the camera's point of view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseRole {
    /// The source makes the poses and the camera publishes them (a scripted rig).
    Publishes,
    /// The vehicle publishes them and the source reads them (rendering from the vehicle's
    /// pose, or starting a replay's clock).
    Reads,
    /// The vehicle publishes them and the source has no use for them (a live camera).
    Neither,
}

/// What a source hands the camera process.
pub trait SourceOutput {
    /// Publishes a sensor pose (the source fills every field but `seq` and `version`).
    fn pose(&mut self, pose: SensorPose) -> Result<()>;
    /// Publishes a frame: `header` without `seq`/`version`, `draw` writes the pixels in place
    /// into loaned shared memory, `truth` (simulation only) is published with the frame's seq.
    fn frame(
        &mut self,
        header: FrameHeader,
        draw: &mut dyn FnMut(&mut [u8]),
        truth: Option<Truth>,
    ) -> Result<()>;
    /// Publishes the truth of every light of the next frame (simulation with `[sim.scene]`
    /// only), with the seq that frame will have. Sources without a scene never call it.
    fn scene_truth(&mut self, _truth: SceneTruth) -> Result<()> {
        Ok(())
    }
}

/// A source of frames and poses, advanced by the camera's clock.
pub trait FrameSource {
    /// Image width and height the source produces.
    fn size(&self) -> (u32, u32);
    /// Bytes of one frame (MONO8 unless the source says otherwise).
    fn frame_bytes(&self) -> usize {
        let (w, h) = self.size();
        w as usize * h as usize
    }
    /// Emits, in time order, every pose and frame due by `now_ns` (CLOCK_MONOTONIC).
    fn advance(&mut self, now_ns: u64, out: &mut dyn SourceOutput) -> Result<()>;
    /// Whether the source has nothing more to emit (a recording that ended).
    fn finished(&self) -> bool {
        false
    }
    /// Counters of the source itself (skipped frames, unreadable files, injected faults),
    /// written into `out` (cleared first): the camera reads them after every `advance`, into a
    /// buffer it keeps instead of a new `Vec` per tick.
    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.clear();
    }
    /// Whether it publishes the truth of several lights ([`SourceOutput::scene_truth`]).
    fn has_scene(&self) -> bool {
        false
    }
    /// Whether the camera publishes `<ns>/<sensor>/pose`, reads it, or neither.
    fn poses(&self) -> PoseRole {
        PoseRole::Publishes
    }
    /// A pose of the vehicle's, for a source that reads them ([`PoseRole::Reads`]).
    fn offer_pose(&mut self, _pose: &SensorPose) {}
    /// For a source paced by an estimator (a lossless replay): the target whose
    /// `estimator_input` wakes it ([`FrameSource::offer_consumed`]).
    fn paced_by(&self) -> Option<&str> {
        None
    }
    /// What that estimator consumed, as it reports it.
    fn offer_consumed(&mut self, _input: &EstimatorInput) {}
    /// For a source read by a thread: what it rings when a frame is ready (the loop then
    /// calls [`FrameSource::advance`]); clock-driven sources have none.
    fn doorbell(&self) -> Option<Doorbell> {
        None
    }
}

/// The camera's ports.
pub struct Ports {
    frames: FrameSender,
    /// None when the vehicle process owns the pose.
    poses: Option<Sender<SensorPose>>,
    truth: Sender<Truth>,
    /// The truth of every light, for a source with a scene.
    scene_truth: Option<Sender<SceneTruth>>,
    /// The vehicle's poses, for a source that reads them.
    vehicle_poses: Option<Receiver<SensorPose>>,
    /// What the estimator consumed, for a source it paces.
    consumed: Option<Receiver<EstimatorInput>>,
    /// What a capture thread rings when a frame is ready.
    doorbell: Option<Doorbell>,
    /// The clock of a clock-driven source.
    tick: Option<Duration>,
}

/// Publishes what a source emits, and counts it (`docs/accounting.md`).
struct Publish<'a> {
    ports: &'a Ports,
    status: &'a StatusReporter,
    counters: &'a mut CameraCounters,
    /// The source's own counters, as of its last `advance`.
    source_counters: &'a [(&'static str, u64)],
}

/// Every counter of the camera: its own and its source's.
fn all_counters(
    counters: &CameraCounters,
    source: &[(&'static str, u64)],
) -> impl Iterator<Item = (&'static str, u64)> {
    counters.list().into_iter().chain(source.iter().copied())
}

impl Publish<'_> {
    /// Writes the counters to the board with `frames` as given (the frame about to be sent is
    /// counted before it is sent).
    fn record(&self, frames: u64) {
        let counted = CameraCounters {
            frames,
            ..*self.counters
        };
        self.status
            .record(all_counters(&counted, self.source_counters));
    }
}

impl SourceOutput for Publish<'_> {
    fn pose(&mut self, mut pose: SensorPose) -> Result<()> {
        pose.version = VERSION;
        pose.seq = self.counters.poses;
        self.counters.poses += 1;
        if let Some(poses) = &self.ports.poses {
            poses.send(pose)?;
        }
        Ok(())
    }

    fn scene_truth(&mut self, mut truth: SceneTruth) -> Result<()> {
        if let Some(sender) = &self.ports.scene_truth {
            truth.version = VERSION;
            truth.frame_seq = self.counters.frames;
            sender.send(truth)?;
        }
        Ok(())
    }

    fn frame(
        &mut self,
        mut header: FrameHeader,
        draw: &mut dyn FnMut(&mut [u8]),
        truth: Option<Truth>,
    ) -> Result<()> {
        if header.version == 0 {
            header.version = VERSION;
        }
        let seq = self.counters.frames;
        header.seq = seq;
        if let Some(mut t) = truth {
            t.version = VERSION;
            t.frame_seq = seq;
            self.ports.truth.send(t)?;
        }
        // Counted before it is sent: a kill in between is a loss the launcher attributes to
        // the kill, never a frame the detector received that the camera did not count.
        self.record(seq + 1);
        match self.ports.frames.send_with(header, draw) {
            Ok(reached) => {
                if reached == 0 {
                    self.counters.frames_unread += 1;
                }
                self.counters.frames += 1;
            }
            Err(emtrack_bus::Error::LoanFailed(why)) => {
                self.counters.loan_failures += 1;
                // A loan failure repeats at the frame rate while the detector holds every
                // sample: logged at powers of two, counted every time.
                if self.counters.loan_failures.is_power_of_two() {
                    tracing::warn!(
                        loan_failures = self.counters.loan_failures,
                        "frame not sent, no shared-memory sample free: {why}"
                    );
                }
                self.record(seq);
            }
            Err(e) => return Err(e.into()),
        }
        Ok(())
    }
}

/// The camera's loop sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// The clock of a clock-driven source.
    Clock,
    /// The vehicle's poses.
    Poses,
    /// The estimator's consumption, pacing a lossless replay.
    Consumed,
    /// A capture thread's frame.
    Captured,
}

/// The configured source, its relative paths resolved against `dir` (the working directory).
/// A live source starts capturing here (the device opens, the command runs).
fn open_source(config: &CameraConfig, dir: &Path) -> Result<Box<dyn FrameSource>> {
    let camera = load_camera_info(&dir.join(&config.camera_info))?;
    Ok(match config.source {
        SourceKind::Sim => Box::new(sim::SimSource::new(&config.sim, camera)?),
        SourceKind::Files => {
            let files = files_config(config, dir)?;
            Box::new(files::FilesSource::open(
                &files,
                camera.width,
                camera.height,
            )?)
        }
        SourceKind::Recording => Box::new(recording::RecordingSource::open(&recording_config(
            config, dir,
        )?)?),
        SourceKind::V4l2 => {
            let v4l2 = v4l2_config(config)?;
            let opened = emtrack_capture::v4l2::open(v4l2, camera.width, camera.height)?;
            let exposure_us = match opened.mode {
                emtrack_capture::v4l2::ExposureMode::Fixed(us) => us,
                emtrack_capture::v4l2::ExposureMode::Automatic => EXPOSURE_AUTO,
            };
            let format = live_format(v4l2.format, camera.width, camera.height, exposure_us);
            Box::new(live::LiveSource::start(format, opened.capture)?)
        }
        SourceKind::Pipe => {
            let pipe = pipe_config(config)?;
            let capture = emtrack_capture::pipe::PipeCapture::new(
                pipe.clone(),
                camera.width as usize,
                camera.height as usize,
            )?;
            if pipe.exposure_us.is_none() {
                tracing::warn!(
                    "pipe: no `exposure_us`: the command's exposure is taken as automatic,                      every strength is flagged invalid and the estimator runs bearing-only"
                );
            }
            let exposure_us = pipe.exposure_us.unwrap_or(EXPOSURE_AUTO);
            let format = live_format(pipe.format, camera.width, camera.height, exposure_us);
            Box::new(live::LiveSource::start(format, capture)?)
        }
    })
}

fn files_config(config: &CameraConfig, dir: &Path) -> Result<files::FilesConfig> {
    let Some(files) = &config.files else {
        bail!("`source = \"files\"` needs a [files] table");
    };
    Ok(files::FilesConfig {
        dir: dir.join(&files.dir),
        ..files.clone()
    })
}

fn recording_config(config: &CameraConfig, dir: &Path) -> Result<recording::RecordingConfig> {
    let Some(r) = &config.recording else {
        bail!("`source = \"recording\"` needs a [recording] table");
    };
    Ok(recording::RecordingConfig {
        path: dir.join(&r.path),
        ..r.clone()
    })
}

fn v4l2_config(config: &CameraConfig) -> Result<&emtrack_capture::v4l2::V4l2Config> {
    config
        .v4l2
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("`source = \"v4l2\"` needs a [v4l2] table"))
}

fn pipe_config(config: &CameraConfig) -> Result<&emtrack_capture::pipe::PipeConfig> {
    config
        .pipe
        .as_ref()
        .ok_or_else(|| anyhow::anyhow!("`source = \"pipe\"` needs a [pipe] table"))
}

fn live_format(
    format: emtrack_capture::format::CaptureFormat,
    width: u32,
    height: u32,
    exposure_us: u32,
) -> live::LiveFormat {
    live::LiveFormat {
        width,
        height,
        pixel_format: format.pixel_format(),
        bytes_per_pixel: format.output_bytes_per_pixel() as u32,
        exposure_us,
    }
}

/// The camera process: its source and what it counted.
pub struct Camera {
    source: Box<dyn FrameSource>,
    counters: CameraCounters,
    source_counters: Vec<(&'static str, u64)>,
}

impl Service for Camera {
    type Config = CameraConfig;
    type Ports = Ports;
    type Key = Key;
    const NAME: &'static str = "camera";
    const ABOUT: &'static str =
        "emtrack camera process: frames into shared memory, sensor poses, simulation truth";

    fn bus(config: &Self::Config) -> &BusConfig {
        &config.bus
    }

    /// The camera model loads and the source can be opened. A live source is checked without
    /// starting it: its settings and geometry, and that the device exists.
    fn check(config: &Self::Config, dir: &Path) -> Result<()> {
        match config.source {
            SourceKind::Sim | SourceKind::Files => open_source(config, dir).map(|_| ()),
            SourceKind::Recording => {
                recording::RecordingSource::check(&recording_config(config, dir)?)
            }
            SourceKind::V4l2 => {
                let camera = load_camera_info(&dir.join(&config.camera_info))?;
                let v4l2 = v4l2_config(config)?;
                let (w, h) = (camera.width as usize, camera.height as usize);
                v4l2.format
                    .check(w, h, v4l2.format.min_bytes_per_line(w), usize::MAX)?;
                if !v4l2.device.exists() {
                    bail!("v4l2: no device {}", v4l2.device.display());
                }
                Ok(())
            }
            SourceKind::Pipe => {
                let camera = load_camera_info(&dir.join(&config.camera_info))?;
                emtrack_capture::pipe::PipeCapture::new(
                    pipe_config(config)?.clone(),
                    camera.width as usize,
                    camera.height as usize,
                )
                .map(|_| ())
            }
        }
    }

    fn open(config: Self::Config, cx: &Context<'_>) -> Result<(Ports, Self)> {
        // A live source starts capturing here (the device opens, the command runs).
        let source = open_source(&config, Path::new("."))?;
        let (width, height) = source.size();
        let (n, node) = (cx.names, cx.node);
        let tick = clock_tick(&config);
        let ports = Ports {
            frames: FrameSender::open(node, &n.frame(&config.sensor)?, source.frame_bytes())?,
            poses: if source.poses() == PoseRole::Publishes {
                Some(Sender::open(node, &n.pose(&config.sensor)?, Qos::POSE)?)
            } else {
                None
            },
            truth: Sender::open(node, &n.truth(&config.sensor)?, Qos::STREAM)?,
            scene_truth: if source.has_scene() {
                Some(Sender::open(
                    node,
                    &n.scene_truth(&config.sensor)?,
                    Qos::STREAM,
                )?)
            } else {
                None
            },
            vehicle_poses: if source.poses() == PoseRole::Reads {
                Some(Receiver::open(node, &n.pose(&config.sensor)?, Qos::POSE)?)
            } else {
                None
            },
            consumed: match source.paced_by() {
                Some(target) => Some(Receiver::open(
                    node,
                    &n.estimator_input(target)?,
                    Qos::STREAM,
                )?),
                None => None,
            },
            doorbell: source.doorbell(),
            tick,
        };
        tracing::info!(
            sensor = %config.sensor,
            source = ?config.source,
            width,
            height,
            tick_ms = tick.map(|t| t.as_secs_f64() * 1e3),
            "camera up"
        );
        let mut source_counters = Vec::new();
        source.counters(&mut source_counters);
        Ok((
            ports,
            Self {
                source_counters,
                source,
                counters: CameraCounters::default(),
            },
        ))
    }

    fn sources<'p>(
        ports: &'p Ports,
        sources: &mut Sources<'_, 'p, Key>,
    ) -> emtrack_bus::Result<()> {
        if let Some(tick) = ports.tick {
            sources.tick(Key::Clock, tick)?;
        }
        if let Some(poses) = &ports.vehicle_poses {
            sources.input(Key::Poses, poses.listener());
        }
        if let Some(consumed) = &ports.consumed {
            sources.input(Key::Consumed, consumed.listener());
        }
        if let Some(doorbell) = &ports.doorbell {
            sources.doorbell(Key::Captured, doorbell.clone());
        }
        Ok(())
    }

    fn wake(&mut self, ports: &Ports, _: Wake<Key>, status: &StatusReporter) -> Result<Flow> {
        if let Some(poses) = &ports.vehicle_poses {
            poses.drain(|p| self.source.offer_pose(p))?;
        }
        if let Some(consumed) = &ports.consumed {
            consumed.drain(|i| self.source.offer_consumed(i))?;
        }
        let mut out = Publish {
            ports,
            status,
            counters: &mut self.counters,
            source_counters: &self.source_counters,
        };
        let advanced = self.source.advance(monotonic_ns(), &mut out);
        self.source.counters(&mut self.source_counters);
        advanced?;
        if self.source.finished() {
            tracing::info!("source finished");
            return Ok(Flow::Stop);
        }
        Ok(Flow::Continue)
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        all_counters(&self.counters, &self.source_counters).collect()
    }
}

/// A source's counters as a list of their own (what the tests compare).
#[cfg(test)]
fn listed_counters(source: &dyn FrameSource) -> Vec<(&'static str, u64)> {
    let mut out = Vec::new();
    source.counters(&mut out);
    out
}

/// The clock tick: the frame period of the simulated source (each tick emits the poses due,
/// stamped on their own 200 Hz schedule, then the frame: one wake-up per frame instead of one per
/// pose), 5 ms for an EuRoC recording, 2 ms for a flight recording replayed in time (10 ms at
/// speed max, where the estimator's consumption wakes it: the tick starts it and bounds its
/// waits), none for a live source (its doorbell wakes the loop).
fn clock_tick(config: &CameraConfig) -> Option<Duration> {
    match config.source {
        SourceKind::Sim => Some(Duration::from_secs_f64(
            1.0 / config.sim.frame_rate_hz.max(1.0),
        )),
        SourceKind::Files => Some(Duration::from_millis(5)),
        // A lossless replay is woken by the estimator's consumption; the tick paces a replay
        // in real time and bounds the wait for a consumption that never comes.
        SourceKind::Recording => Some(Duration::from_millis(
            match config.recording.as_ref().map(|r| r.speed) {
                Some(recording::Speed::Factor(_)) => 2,
                _ => 10,
            },
        )),
        SourceKind::V4l2 | SourceKind::Pipe => None,
    }
}

/// A MONO8 frame header for a `width × height` image with no row padding.
pub fn mono8_header(width: u32, height: u32, stamp_ns: u64, exposure_us: u32) -> FrameHeader {
    FrameHeader {
        version: VERSION,
        pixel_format: pixel_format::MONO8,
        seq: 0,
        stamp_ns,
        width,
        height,
        stride: width,
        exposure_us,
        publish_ns: 0,
    }
}

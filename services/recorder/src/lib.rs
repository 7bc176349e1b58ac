//! The flight recorder: every stream of a run into one MCAP file.
//!
//! It subscribes (iceoryx2, like any consumer) to the frames, poses, measurements, estimates,
//! truth and velocity commands, and writes each twice over:
//!
//! - **native** channels (`/<ns>/<sensor>/frame`, `…/pose`, `…/measurement`,
//!   `/<ns>/<target>/estimate`, `…/estimator_input`, `…/truth`, `/<ns>/<vehicle>/cmd_vel`): each message's
//!   `#[repr(C)]` bytes as they were in shared memory, schema `emtrack.<Type>.v<VERSION>`,
//!   encoding [`recording::NATIVE_ENCODING`]; a frame is its `FrameHeader` followed by its
//!   pixels. This is what a replay reads.
//! - **view** channels in Foxglove's well-known schemas (`emtrack-foxglove`), so the Foxglove app shows
//!   the flight with no plugin: `/<sensor>/image` (`foxglove.RawImage`, every
//!   `image_decimation`-th frame), `/<sensor>/camera_info` (`foxglove.CameraCalibration`, with
//!   each image), `/<sensor>/detection` (`foxglove.ImageAnnotations`), `/tf`
//!   (`foxglove.FrameTransform`), `/<sensor>/pose` (`foxglove.PoseInFrame`) and
//!   `/<target>/scene` (`foxglove.SceneUpdate`: estimate, 3σ ellipsoid, velocity, truth).
//!
//! **It never slows the pipeline.** It is one more subscriber with safe overflow: a slow disk
//! or a stopped recorder loses the recorder's oldest samples, which it counts from the gaps in
//! each stream's numbering (`frames_lost`, `poses_lost`, ...); the camera and the detector do
//! not wait for it. A write error (a full disk) ends the recording, not the process: the file
//! keeps every complete chunk, the status turns degraded, and what arrives after is counted
//! (`unrecorded`). A chunk is completed at least every `flush_ms`, so a SIGKILL loses at most
//! that much, and the file opens in MCAP readers up to its last complete chunk.

#![forbid(unsafe_code)]

pub mod direct;
pub mod recording;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use emtrack_bus::event_loop::{Flow, Wake};
use emtrack_bus::service::{Context, Service, Sources};
use emtrack_bus::{
    BusConfig, FrameReceiver, Names, Qos, Sampler, StatusReporter, load_camera_info, monotonic_ns,
};
use emtrack_core::camera::CameraModel;
use emtrack_foxglove::FrameIds;
use emtrack_msgs::SequenceGaps;
use emtrack_msgs::counters::recorder::Recorder as Counters;
use emtrack_msgs::{
    Estimate, EstimatorInput, FrameHeader, Measurement, SensorPose, Truth, VelocityCommand,
};
use foxglove::messages::{
    CameraCalibration, FrameTransform, ImageAnnotations, PoseInFrame, RawImage, SceneUpdate,
};
use recording::{FileOptions, Recording};
use serde::Deserialize;

/// The recorder's configuration (`[process.config]` of its `[[process]]`, or made by
/// `emtrack run --record FILE`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderConfig {
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// The recording (relative to the working directory). `{utc}` in it is replaced by the
    /// UTC time the recorder started, `YYYYMMDDTHHMMSSZ`: a deployment's fixed config then
    /// makes a new file per flight (an existing file is never overwritten). A restarted
    /// recorder never overwrites what its predecessor wrote: restart `n` writes
    /// `<stem>.<n>.mcap` beside it.
    pub path: PathBuf,
    /// The sensor whose frames, poses, measurements and truth are recorded.
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// The target whose estimates are recorded.
    #[serde(default = "emtrack_bus::names::defaults::target")]
    pub target: String,
    /// The vehicle whose velocity commands are recorded.
    #[serde(default = "emtrack_bus::names::defaults::vehicle")]
    pub vehicle: String,
    /// The camera model (ROS camera_info YAML), recorded as `foxglove.CameraCalibration` with
    /// each image; none: no calibration channel.
    pub camera_info: Option<PathBuf>,
    /// Every n-th frame (by the camera's `seq`) also goes to the view as a
    /// `foxglove.RawImage`; 0: no images in the view. The native frames are all recorded.
    #[serde(default = "default_decimation")]
    pub image_decimation: u64,
    /// The most sensor poses a second the view shows (`/tf`, `/<sensor>/pose`); 0: every one.
    /// The native poses are all recorded (a replay needs them); the view's two messages per
    /// pose were, at the demo's 200 Hz, 40 % of the recorder's messages for no visible gain
    /// over the frame rate.
    #[serde(default = "default_view_pose_hz")]
    pub view_pose_hz: f64,
    /// Record the native frames (every frame's pixels, what a replay runs the detector on).
    /// Off, a recording holds the measurements and everything after them, and the view's
    /// images.
    #[serde(default = "yes")]
    pub frames: bool,
    /// Target uncompressed size of a chunk, KiB.
    #[serde(default = "default_chunk_kib")]
    pub chunk_kib: u64,
    /// A chunk is completed and handed to the kernel at least this often, ms: what a killed
    /// recorder can lose.
    #[serde(default = "default_flush_ms")]
    pub flush_ms: u64,
    /// Chunk compression: `"zstd"` (default, at `zstd_level`) or `"none"`: at 50 Hz with every
    /// frame, zstd costs about 5× the CPU for a third of the file (the bench measures both
    /// beside the pipeline: BENCHMARKS.md).
    #[serde(default = "default_compression")]
    pub compression: recording::Compression,
    /// zstd level, 1 (fast) to 19; 0 is zstd's default (3).
    #[serde(default = "default_zstd_level")]
    pub zstd_level: u32,
    /// Replace an existing file (default: refuse, a flight log is never overwritten).
    #[serde(default)]
    pub overwrite: bool,
    /// Write the file with `O_DIRECT`, past the page cache (default; a filesystem that does not
    /// take it is written through the page cache, counter `direct_io` 0): the kernel's copy
    /// of 15 MB/s of frames costs more than the rest of the recorder (docs/recording.md).
    #[serde(default = "yes")]
    pub direct_io: bool,
    /// The run's config file, kept in the recording (metadata `emtrack.run_config`: its path
    /// and text) so that `emtrack replay` can rerun the flight with it; `emtrack run --record`
    /// sets it.
    #[serde(default)]
    pub run_config: Option<PathBuf>,
}

fn default_decimation() -> u64 {
    5
}
fn default_view_pose_hz() -> f64 {
    50.0
}
fn yes() -> bool {
    true
}
fn default_chunk_kib() -> u64 {
    1024
}
fn default_flush_ms() -> u64 {
    1000
}
fn default_compression() -> recording::Compression {
    recording::Compression::Zstd
}
fn default_zstd_level() -> u32 {
    1
}

/// `secs` since the UNIX epoch as `YYYYMMDDTHHMMSSZ` (UTC; the proleptic Gregorian calendar).
pub fn utc_stamp(secs: u64) -> String {
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Howard Hinnant's days-to-civil, for days since 1970-01-01 ≥ 0.
    let z = days + 719_468;
    let era = z / 146_097;
    let doe = z % 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + u64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

impl RecorderConfig {
    /// The file restart `restart` of the recorder writes, started at `unix_secs`: `path` with
    /// `{utc}` replaced, then for a restart `<stem>.<restart>.<ext>`.
    pub fn incarnation_path(&self, restart: u64, unix_secs: u64) -> PathBuf {
        let text = self.path.to_string_lossy();
        let path = if text.contains("{utc}") {
            PathBuf::from(text.replace("{utc}", &utc_stamp(unix_secs)))
        } else {
            self.path.clone()
        };
        if restart == 0 {
            return path;
        }
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let name = match path.extension() {
            Some(ext) => format!("{stem}.{restart}.{}", ext.to_string_lossy()),
            None => format!("{stem}.{restart}"),
        };
        path.with_file_name(name)
    }
}

/// Checks a configuration as the recorder would use it, with relative paths resolved against
/// `dir` (for `emtrack run --check`, and before the recorder opens anything): the numbers are in
/// range, the camera model loads, the file this incarnation would write ([`RecorderConfig::
/// incarnation_path`]) does not exist (unless `overwrite`) and its directory takes a new file.
pub fn check(config: &RecorderConfig, dir: &Path) -> Result<()> {
    if config.flush_ms == 0 {
        bail!("`flush_ms` must be > 0");
    }
    if config.chunk_kib == 0 {
        bail!("`chunk_kib` must be > 0");
    }
    if !(config.view_pose_hz.is_finite() && config.view_pose_hz >= 0.0) {
        bail!(
            "`view_pose_hz` must be ≥ 0 (0: every pose), got {}",
            config.view_pose_hz
        );
    }
    if config.zstd_level > 19 {
        bail!("`zstd_level` must be 0 to 19, got {}", config.zstd_level);
    }
    if let Some(c) = &config.camera_info {
        load_camera_info(&dir.join(c))?;
    }
    if let Some(c) = &config.run_config {
        recorded_run_config(&dir.join(c))?;
    }
    let path = dir.join(config.incarnation_path(emtrack_bus::restart(), unix_now()));
    if path.file_name().is_none() {
        bail!("`path` {} names no file", path.display());
    }
    if path.exists() && !config.overwrite {
        bail!(
            "the recording {} exists: a flight log is never overwritten (another name, or \
             `overwrite = true`)",
            path.display()
        );
    }
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    };
    if !parent.is_dir() {
        bail!(
            "the recording's directory {} does not exist",
            parent.display()
        );
    }
    // Writable: a file made and removed (permissions, a read-only mount, quota).
    let probe = parent.join(format!(".emtrack-recorder-probe-{}", std::process::id()));
    std::fs::File::create(&probe).with_context(|| {
        format!(
            "the recording's directory {} does not take a new file",
            parent.display()
        )
    })?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Seconds since the UNIX epoch now (0 if the clock is before it).
fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// The metadata `emtrack.run_config` of the run config at `path`: its absolute path and text.
fn recorded_run_config(path: &Path) -> Result<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("`run_config`: reading {}", path.display()))?;
    let absolute = std::path::absolute(path).unwrap_or_else(|_| path.to_owned());
    Ok(BTreeMap::from([
        ("path".to_owned(), absolute.to_string_lossy().into_owned()),
        ("toml".to_owned(), text),
    ]))
}

/// One recorded stream: its native channel, how many were recorded and lost.
#[derive(Debug)]
struct Stream {
    channel: Option<u16>,
    recorded: u64,
    gaps: SequenceGaps,
}

impl Stream {
    fn new(channel: Option<u16>, from_zero: bool) -> Self {
        Self {
            channel,
            recorded: 0,
            gaps: SequenceGaps::new(from_zero),
        }
    }
}

/// The view channels (Foxglove schemas).
#[derive(Debug)]
struct ViewChannels {
    image: u16,
    calibration: Option<u16>,
    detection: u16,
    tf: u16,
    pose: u16,
    scene: u16,
}

/// The recorder's state: the file, its channels, and what each stream received.
#[derive(Debug)]
pub struct Recorder {
    file: Recording,
    ids: FrameIds,
    camera: Option<CameraModel>,
    decimation: u64,
    frames: Stream,
    poses: Stream,
    measurements: Stream,
    estimates: Stream,
    inputs: Stream,
    truths: Stream,
    commands: Stream,
    view: ViewChannels,
    images: u64,
    /// Shortest interval between two poses in the view, ns (0: every pose).
    view_pose_period_ns: u64,
    /// Stamp of the last pose the view showed.
    last_view_pose_ns: Option<u64>,
    /// The encoded image of the frame being recorded (kept: a frame's worth of memory).
    image: Vec<u8>,
    last_truth: Option<Truth>,
}

impl Recorder {
    /// Creates the file and its channels (named after the iceoryx2 services), and makes them
    /// durable before the first message. Only a file that cannot be created is an error: one
    /// that takes no data (a full disk) makes a recorder whose recording has ended
    /// ([`Recorder::failure`]), which counts what it could not record. `from_zero`: the
    /// recorder was started before the producers (as `emtrack run` starts it), so what it did
    /// not receive from their first item on was lost to it.
    pub fn create(
        path: &Path,
        config: &RecorderConfig,
        camera: Option<CameraModel>,
        from_zero: bool,
    ) -> Result<Self> {
        let names = Names::new(&config.bus.namespace);
        let mut file = Recording::create(
            path,
            &FileOptions {
                chunk_bytes: config.chunk_kib * 1024,
                compression: config.compression,
                zstd_level: config.zstd_level,
                overwrite: config.overwrite,
                direct_io: config.direct_io,
            },
        )?;
        fn topic(name: emtrack_bus::Result<impl std::fmt::Display>) -> Result<String> {
            Ok(format!("/{}", name?))
        }
        let frames = if config.frames {
            Some(file.native_channel::<FrameHeader>(
                &topic(names.frame(&config.sensor))?,
                "Frame",
                Some("the pixels: stride × height bytes (docs/messages.md, FrameHeader)"),
            ))
        } else {
            None
        };
        let poses = file.native_channel::<SensorPose>(
            &topic(names.pose(&config.sensor))?,
            "SensorPose",
            None,
        );
        let measurements = file.native_channel::<Measurement>(
            &topic(names.measurement(&config.sensor))?,
            "Measurement",
            None,
        );
        let estimates = file.native_channel::<Estimate>(
            &topic(names.estimate(&config.target))?,
            "Estimate",
            None,
        );
        let inputs = file.native_channel::<EstimatorInput>(
            &topic(names.estimator_input(&config.target))?,
            "EstimatorInput",
            None,
        );
        let truths =
            file.native_channel::<Truth>(&topic(names.truth(&config.sensor))?, "Truth", None);
        let commands = file.native_channel::<VelocityCommand>(
            &topic(names.cmd_vel(&config.vehicle))?,
            "VelocityCommand",
            None,
        );
        let s = &config.sensor;
        let view = ViewChannels {
            image: file.view_channel::<RawImage>(&format!("/{s}/image")),
            calibration: camera
                .as_ref()
                .map(|_| file.view_channel::<CameraCalibration>(&format!("/{s}/camera_info"))),
            detection: file.view_channel::<ImageAnnotations>(&format!("/{s}/detection")),
            tf: file.view_channel::<FrameTransform>("/tf"),
            pose: file.view_channel::<PoseInFrame>(&format!("/{s}/pose")),
            scene: file.view_channel::<SceneUpdate>(&format!("/{}/scene", config.target)),
        };
        // How to read the clock of every stamp in the file.
        let mut clock = BTreeMap::new();
        clock.insert("clock".into(), "CLOCK_MONOTONIC".into());
        clock.insert("monotonic_ns_at_start".into(), monotonic_ns().to_string());
        let realtime = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        clock.insert("realtime_ns_at_start".into(), realtime.to_string());
        clock.insert("namespace".into(), config.bus.namespace.clone());
        clock.insert("sensor".into(), config.sensor.clone());
        clock.insert("target".into(), config.target.clone());
        file.metadata(emtrack_flight::RUN_METADATA, clock);
        if let Some(c) = &config.run_config {
            file.metadata(emtrack_flight::RUN_CONFIG_METADATA, recorded_run_config(c)?);
        }
        file.flush();
        Ok(Self {
            file,
            ids: FrameIds::for_sensor(&config.sensor),
            camera,
            decimation: config.image_decimation,
            frames: Stream::new(frames, from_zero),
            poses: Stream::new(Some(poses), from_zero),
            measurements: Stream::new(Some(measurements), from_zero),
            estimates: Stream::new(Some(estimates), from_zero),
            // Numbered by the estimate it follows: gaps are the estimates' numbering's.
            inputs: Stream::new(Some(inputs), from_zero),
            truths: Stream::new(Some(truths), from_zero),
            commands: Stream::new(Some(commands), false),
            view,
            images: 0,
            view_pose_period_ns: if config.view_pose_hz > 0.0 {
                (1e9 / config.view_pose_hz) as u64
            } else {
                0
            },
            last_view_pose_ns: None,
            image: Vec::new(),
            last_truth: None,
        })
    }

    /// A frame: native (header and pixels) and, every `image_decimation`-th, as an image with
    /// its calibration.
    pub fn frame(&mut self, header: &FrameHeader, pixels: &[u8]) {
        let now = monotonic_ns();
        self.frames.gaps.see(header.seq);
        if let Some(channel) = self.frames.channel {
            self.file.write(
                channel,
                now,
                header.stamp_ns,
                &[bytemuck::bytes_of(header), pixels],
            );
            self.frames.recorded += 1;
        }
        if self.decimation > 0
            && header.seq.is_multiple_of(self.decimation)
            && emtrack_foxglove::encode_raw_image(header, pixels, &self.ids, &mut self.image)
        {
            self.file
                .write(self.view.image, now, header.stamp_ns, &[&self.image]);
            self.images += 1;
            if let (Some(channel), Some(camera)) = (self.view.calibration, &self.camera) {
                let c = emtrack_foxglove::calibration(camera, header.stamp_ns, &self.ids);
                self.file.write_view(channel, now, header.stamp_ns, &c);
            }
        }
    }

    /// A pose: native, and (at most `view_pose_hz`) as the camera's transform and as a pose
    /// in the world.
    pub fn pose(&mut self, pose: &SensorPose) {
        let now = monotonic_ns();
        self.poses.gaps.see(pose.seq);
        native(&mut self.file, &mut self.poses, now, pose.stamp_ns, pose);
        let shown = match self.last_view_pose_ns {
            // A stamp before the last one shown (a restarted pose source): shown, and the
            // interval counts from it.
            Some(last) => pose.stamp_ns < last || pose.stamp_ns - last >= self.view_pose_period_ns,
            None => true,
        };
        if !shown {
            return;
        }
        self.last_view_pose_ns = Some(pose.stamp_ns);
        self.file.write_view(
            self.view.tf,
            now,
            pose.stamp_ns,
            &emtrack_foxglove::transform(pose, &self.ids),
        );
        self.file.write_view(
            self.view.pose,
            now,
            pose.stamp_ns,
            &emtrack_foxglove::pose_in_frame(pose, &self.ids),
        );
    }

    /// A measurement: native, and its detection drawn on its frame.
    pub fn measurement(&mut self, m: &Measurement) {
        let now = monotonic_ns();
        self.measurements.gaps.see(m.seq);
        native(&mut self.file, &mut self.measurements, now, m.stamp_ns, m);
        self.file.write_view(
            self.view.detection,
            now,
            m.stamp_ns,
            &emtrack_foxglove::annotation(m),
        );
    }

    /// An estimate: native, and the scene (with the latest truth beside it).
    pub fn estimate(&mut self, e: &Estimate) {
        let now = monotonic_ns();
        self.estimates.gaps.see(e.seq);
        native(&mut self.file, &mut self.estimates, now, e.stamp_ns, e);
        let scene = emtrack_foxglove::scene(e, self.last_truth.as_ref(), &self.ids);
        self.file
            .write_view(self.view.scene, now, e.stamp_ns, &scene);
    }

    /// What the estimator consumed for an estimate: native only (it is for replay).
    pub fn input(&mut self, i: &EstimatorInput) {
        let now = monotonic_ns();
        self.inputs.gaps.see(i.estimate_seq);
        native(&mut self.file, &mut self.inputs, now, i.stamp_ns, i);
    }

    /// The simulation's truth (one per frame): native; the scene shows the latest.
    pub fn truth(&mut self, t: &Truth) {
        let now = monotonic_ns();
        self.truths.gaps.see(t.frame_seq);
        native(&mut self.file, &mut self.truths, now, t.stamp_ns, t);
        self.last_truth = Some(*t);
    }

    /// A velocity command (a latest-value topic, not numbered: losses are not counted).
    pub fn command(&mut self, c: &VelocityCommand) {
        let now = monotonic_ns();
        native(&mut self.file, &mut self.commands, now, c.stamp_ns, c);
    }

    /// Completes the open chunk (see [`Recording::flush`]).
    pub fn flush(&mut self) {
        self.file.flush();
    }

    /// Writes the summary and footer.
    pub fn finish(&mut self) -> Result<()> {
        self.file.finish()
    }

    /// Why the recording ended early, if it did.
    pub fn failure(&self) -> Option<&str> {
        self.file.failure()
    }

    /// The counters of its status and counter board.
    pub fn counters(&self) -> Counters {
        let f = self.file.counts();
        Counters {
            frames: self.frames.recorded,
            frames_lost: self.frames.gaps.missed(),
            poses: self.poses.recorded,
            poses_lost: self.poses.gaps.missed(),
            measurements: self.measurements.recorded,
            measurements_lost: self.measurements.gaps.missed(),
            estimates: self.estimates.recorded,
            estimates_lost: self.estimates.gaps.missed(),
            estimator_inputs: self.inputs.recorded,
            estimator_inputs_lost: self.inputs.gaps.missed(),
            truths: self.truths.recorded,
            truths_lost: self.truths.gaps.missed(),
            commands: self.commands.recorded,
            images: self.images,
            messages: f.messages,
            messages_durable: f.messages_durable,
            write_failures: f.write_failures,
            unrecorded: f.unrecorded,
            encode_failures: f.encode_failures,
            direct_io: f.direct_io,
            flushes: f.flushes,
        }
    }
}

/// One message of `stream`, native, in `file` (a free function: the caller lends two fields of
/// the recorder at once, the file and one of its streams).
fn native<T: bytemuck::NoUninit>(
    file: &mut Recording,
    stream: &mut Stream,
    now: u64,
    stamp_ns: u64,
    message: &T,
) {
    stream.recorded += 1;
    if let Some(channel) = stream.channel {
        file.write(channel, now, stamp_ns, &[bytemuck::bytes_of(message)]);
    }
}

/// The recorder's loop sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// A frame arrived: everything else is drained on that wake.
    Frames,
    /// Bounds the wait of the other streams when no frame comes, and paces the flushes.
    Tick,
}

/// The iceoryx2 ports the recorder reads.
pub struct Inputs {
    frames: FrameReceiver,
    estimates: Sampler<Estimate>,
    poses: Sampler<SensorPose>,
    measurements: Sampler<Measurement>,
    inputs: Sampler<EstimatorInput>,
    truth: Sampler<Truth>,
    commands: Sampler<VelocityCommand>,
}

impl Inputs {
    /// Everything waiting, into the file, upstream first (poses, frames, then what was made of
    /// them), so the file's order follows the data's. The counters go to the board after each
    /// pass, and at once after any message whose write made the file take data (a flush: the
    /// file takes nothing in between), so that the board never counts fewer messages than the
    /// file holds when the recorder is killed, without a board write for every message.
    fn drain(&self, rec: &mut Recorder, status: &StatusReporter) -> emtrack_bus::Result<()> {
        let one = |rec: &mut Recorder, record: &dyn Fn(&mut Recorder)| {
            let flushes = rec.file.counts().flushes;
            record(rec);
            if rec.file.counts().flushes != flushes {
                status.record(rec.counters().list());
            }
        };
        self.poses.drain(|p| one(rec, &|r| r.pose(p)))?;
        self.frames.drain(|h, px| one(rec, &|r| r.frame(h, px)))?;
        self.measurements
            .drain(|m| one(rec, &|r| r.measurement(m)))?;
        self.truth.drain(|t| one(rec, &|r| r.truth(t)))?;
        self.estimates.drain(|e| one(rec, &|r| r.estimate(e)))?;
        self.inputs.drain(|i| one(rec, &|r| r.input(i)))?;
        self.commands.drain(|c| one(rec, &|r| r.command(c)))?;
        status.record(rec.counters().list());
        Ok(())
    }
}

/// Blocks SIGXFSZ: a recording that reaches the file-size limit (`RLIMIT_FSIZE`) then gets
/// `EFBIG` from its write, an error it handles like a full disk, instead of being killed.
fn block_file_size_signal() -> Result<()> {
    let mut set = nix::sys::signal::SigSet::empty();
    set.add(nix::sys::signal::Signal::SIGXFSZ);
    nix::sys::signal::pthread_sigmask(nix::sys::signal::SigmaskHow::SIG_BLOCK, Some(&set), None)
        .context("blocking SIGXFSZ")
}

/// The recorder process.
pub struct RecorderService {
    rec: Recorder,
    path: PathBuf,
    flush_every: Duration,
    last_flush: Instant,
}

impl Service for RecorderService {
    type Config = RecorderConfig;
    type Ports = Inputs;
    type Key = Key;
    const NAME: &'static str = "recorder";
    const ABOUT: &'static str =
        "emtrack flight recorder: every stream of the run into an MCAP file";

    fn bus(config: &Self::Config) -> &BusConfig {
        &config.bus
    }

    fn check(config: &Self::Config, dir: &Path) -> Result<()> {
        check(config, dir)
    }

    fn open(config: Self::Config, cx: &Context<'_>) -> Result<(Inputs, Self)> {
        block_file_size_signal()?;
        let path = config.incarnation_path(cx.restart, unix_now());
        let camera = config
            .camera_info
            .as_ref()
            .map(|p| load_camera_info(p))
            .transpose()?;
        let (n, node) = (cx.names, cx.node);
        let inputs = Inputs {
            frames: FrameReceiver::open(node, &n.frame(&config.sensor)?)?,
            estimates: Sampler::open(node, &n.estimate(&config.target)?, Qos::STREAM)?,
            poses: Sampler::open(node, &n.pose(&config.sensor)?, Qos::POSE)?,
            measurements: Sampler::open(node, &n.measurement(&config.sensor)?, Qos::STREAM)?,
            inputs: Sampler::open(node, &n.estimator_input(&config.target)?, Qos::STREAM)?,
            truth: Sampler::open(node, &n.truth(&config.sensor)?, Qos::STREAM)?,
            commands: Sampler::open(node, &n.cmd_vel(&config.vehicle)?, Qos::LATEST)?,
        };
        let rec = Recorder::create(&path, &config, camera, cx.restart == 0)?;
        if rec.failure().is_none() {
            tracing::info!(path = %path.display(), "recording");
        }
        Ok((
            inputs,
            Self {
                rec,
                path,
                flush_every: Duration::from_millis(config.flush_ms),
                last_flush: Instant::now(),
            },
        ))
    }

    /// Only a frame wakes the recorder: everything else (poses, measurements, estimates, ...)
    /// is drained on that wake, the previous frame's estimate among it. One wake a frame instead
    /// of one per stream halves the recorder's wake-ups, a fifth of its CPU at 50 Hz; the
    /// samplers' queues (`Qos::STREAM` 512, `Qos::POSE` 64) hold far more than a frame period,
    /// and the tick bounds their wait when no frame comes.
    fn sources<'p>(
        ports: &'p Inputs,
        sources: &mut Sources<'_, 'p, Key>,
    ) -> emtrack_bus::Result<()> {
        sources.input(Key::Frames, ports.frames.listener());
        sources.tick(Key::Tick, Duration::from_millis(100))
    }

    fn wake(&mut self, ports: &Inputs, _: Wake<Key>, status: &StatusReporter) -> Result<Flow> {
        ports.drain(&mut self.rec, status)?;
        if self.last_flush.elapsed() >= self.flush_every {
            self.rec.flush();
            status.record(self.rec.counters().list());
            self.last_flush = Instant::now();
        }
        Ok(Flow::Continue)
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.rec.counters().list().to_vec()
    }

    fn degraded(&self) -> bool {
        self.rec.failure().is_some()
    }

    /// The producers stopped first: what they sent last is still queued; then the footer,
    /// whatever ended the loop.
    fn finish(&mut self, ports: &Inputs, status: &StatusReporter, failed: bool) -> Result<()> {
        let drained = if failed {
            Ok(())
        } else {
            ports.drain(&mut self.rec, status)
        };
        let finished = self.rec.finish();
        drained?;
        match finished {
            Ok(()) => {
                tracing::info!(path = %self.path.display(), "recording finished");
                Ok(())
            }
            // A recording that ended on a write error already said so; the flight was not
            // affected, so the process ends cleanly and the launcher does not restart it.
            Err(e) if self.rec.failure().is_some() => {
                tracing::warn!("{e:#}");
                Ok(())
            }
            Err(e) => Err(e),
        }
    }
}

#[cfg(test)]
mod tests;

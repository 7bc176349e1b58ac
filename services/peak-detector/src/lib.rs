//! `emtrack-peak-detector`: the paper's detector — the brightest pixel of each frame, its
//! bearing through the camera model, and its raw gray value as the strength (no centroid, no
//! background subtraction, no photometry). It is a separate program from `emtrack-detector`:
//! it shares emtrack's plumbing (`emtrack-bus`, the camera model of `emtrack-core`) but none of
//! the detector's code, and swapping it in by configuration, with the estimator untouched,
//! shows that another front end can take the detector's place. `examples/python/detector.py`
//! does the same from another language, with none of emtrack's code.

#![forbid(unsafe_code)]

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{
    BusConfig, FrameReceiver, Names, Qos, Sender, SequenceGaps, StatusReporter, create_node,
    load_camera_info, load_config,
};
use emtrack_core::camera::CameraModel;
use emtrack_msgs::{
    FrameHeader, Measurement, VERSION, measurement_flags as mf, pixel_format, reject_reason,
};
use serde::Deserialize;

/// The peak detector's configuration.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PeakDetectorConfig {
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// Sensor whose frames are read.
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// ROS camera_info YAML of that camera.
    pub camera_info: PathBuf,
    /// Gray value a pixel must exceed to count as a flare.
    #[serde(default = "default_threshold")]
    pub threshold: u8,
    /// 1σ of a pixel's gray value (read noise), for the strength's σ.
    #[serde(default = "default_noise")]
    pub gray_sigma: f64,
    /// Gray value of a dark pixel (the sensor's black level), subtracted from the peak.
    #[serde(default)]
    pub black_level: f64,
    /// Electrons per gray level, for the shot noise in the strength's σ.
    #[serde(default = "default_gain")]
    pub gain_e_per_gray: f64,
}

fn default_gain() -> f64 {
    f64::INFINITY
}

fn default_threshold() -> u8 {
    40
}
fn default_noise() -> f64 {
    2.0
}

fn measure(
    camera: &CameraModel,
    config: &PeakDetectorConfig,
    h: &FrameHeader,
    pixels: &[u8],
) -> Measurement {
    let mut m = Measurement {
        version: VERSION,
        flags: 0,
        seq: 0,
        frame_seq: h.seq,
        stamp_ns: h.stamp_ns,
        bearing: [0.0; 3],
        pixel: [0.0; 2],
        strength: 0.0,
        strength_sigma: config.gray_sigma,
        peak: 0.0,
        flux: 0.0,
        background: 0.0,
        saturated_pixels: 0,
        reject_reason: reject_reason::NONE,
        frames_missed_before: 0,
        frame_publish_ns: h.publish_ns,
    };
    let (w, ht, s) = (h.width as usize, h.height as usize, h.stride as usize);
    let fits = h.version == VERSION
        && h.pixel_format == pixel_format::MONO8
        && h.width == camera.width
        && h.height == camera.height
        && s >= w
        && ht > 0
        && s * (ht - 1) + w <= pixels.len();
    if !fits {
        m.flags = mf::FRAME_REJECTED;
        m.reject_reason = reject_reason::WRONG_SIZE;
        return m;
    }
    // The brightest pixel, first in row-major order.
    let (mut best, mut at) = (0u8, (0usize, 0usize));
    for y in 0..ht {
        for (x, v) in pixels[y * s..y * s + w].iter().enumerate() {
            if *v > best {
                best = *v;
                at = (x, y);
            }
        }
    }
    m.peak = best as f64;
    m.pixel = [at.0 as f64, at.1 as f64];
    if best > config.threshold
        && let Ok(g) = camera.pixel_to_bearing(at.0 as f64, at.1 as f64)
    {
        m.flags |= mf::DETECTED;
        m.bearing = g.into();
        m.strength = best as f64 - config.black_level;
        m.strength_sigma =
            (config.gray_sigma.powi(2) + m.strength.max(0.0) / config.gain_e_per_gray).sqrt();
        if best < 255 && m.strength > 0.0 {
            m.flags |= mf::STRENGTH_VALID;
        } else {
            m.flags |= mf::SATURATED;
            m.saturated_pixels = 1;
        }
    }
    m
}

/// What the peak detector counts of its own work (the launcher reconciles the run from these:
/// `docs/accounting.md`).
#[derive(Debug, Default)]
struct Counters {
    frames: u64,
    measurements: u64,
    measurements_unread: u64,
    detections: u64,
    rejected: u64,
    dropped: u64,
    next_frame_seq: u64,
}

impl Counters {
    fn list(&self) -> [(&'static str, u64); 7] {
        [
            ("frames", self.frames),
            ("measurements", self.measurements),
            ("measurements_unread", self.measurements_unread),
            ("detections", self.detections),
            ("rejected", self.rejected),
            ("dropped", self.dropped),
            ("next_frame_seq", self.next_frame_seq),
        ]
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Frames,
    Status,
}

/// Checks a configuration as [`run`] would use it, with relative paths resolved against `dir`:
/// the camera model loads (for `emtrack run --check`).
pub fn check(config: &PeakDetectorConfig, dir: &std::path::Path) -> Result<()> {
    load_camera_info(&dir.join(&config.camera_info))?;
    Ok(())
}

/// Runs the peak detector until SIGINT/SIGTERM.
pub fn run(config_path: &std::path::Path, name: &str) -> Result<()> {
    let config: PeakDetectorConfig = load_config(config_path)?;
    let camera = load_camera_info(&config.camera_info)?;
    let names = Names::new(&config.bus.namespace);
    let node = create_node(&config.bus, name)?;
    let status = StatusReporter::open(&node, &names, name)?;
    let frames = FrameReceiver::open(&node, &names.frame(&config.sensor)?)?;
    let out: Sender<Measurement> =
        Sender::open(&node, &names.measurement(&config.sensor)?, Qos::STREAM)?;
    let mut c = Counters::default();
    // Started before the camera (the first incarnation): its frames from 0 on were ours.
    let mut gaps = SequenceGaps::new(status.restart() == 0);
    status.ready(&c.list())?;
    let mut failure = None;
    let mut events = EventLoop::new();
    events
        .input(Key::Frames, frames.listener())
        .tick(Key::Status, Duration::from_secs(1))?;
    // Every frame waiting, answered: on each wake, and once more on the way out.
    let mut drain = |c: &mut Counters| -> Result<()> {
        let mut unsent = None;
        let drained = frames.drain(|h, pixels| {
            let mut m = measure(&camera, &config, h, pixels);
            m.frames_missed_before = gaps.see(h.seq);
            c.dropped = gaps.missed();
            c.next_frame_seq = gaps.next();
            c.frames += 1;
            m.seq = c.measurements;
            c.measurements += 1;
            c.detections += u64::from(m.flags & mf::DETECTED != 0);
            c.rejected += u64::from(m.flags & mf::FRAME_REJECTED != 0);
            status.record(&c.list());
            match out.send(m) {
                Ok(0) => c.measurements_unread += 1,
                Ok(_) => {}
                Err(e) => unsent = Some(e),
            }
        });
        status.record(&c.list());
        match unsent {
            Some(e) => Err(e.into()),
            None => Ok(drained.map(|_| ())?),
        }
    };
    events.run(|wake| {
        match wake {
            Wake::Input(_) => {
                if let Err(e) = drain(&mut c) {
                    failure = Some(e);
                    return Flow::Stop;
                }
            }
            _ => {
                status.heartbeat(emtrack_msgs::process_state::READY, &c.list());
            }
        }
        Flow::Continue
    })?;
    if failure.is_none()
        && let Err(e) = drain(&mut c)
    {
        failure = Some(e);
    }
    status.stopped(&c.list())?;
    failure.map_or(Ok(()), Err)
}

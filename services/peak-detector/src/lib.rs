//! `emtrack-peak-detector`: the paper's detector — the brightest pixel of each frame, its
//! bearing through the camera model, and its raw gray value as the strength (no centroid, no
//! background subtraction, no photometry). It is a separate program from `emtrack-detector`:
//! it shares emtrack's plumbing (`emtrack-bus`, the camera model of `emtrack-core`) but none of
//! the detector's code, and swapping it in by configuration, with the estimator untouched,
//! shows that another front end can take the detector's place. `examples/python/detector.py`
//! does the same from another language, with none of emtrack's code.

#![forbid(unsafe_code)]

use std::path::{Path, PathBuf};

use anyhow::Result;
use emtrack_bus::event_loop::{Flow, Wake};
use emtrack_bus::service::{Context, Service, Sources};
use emtrack_bus::{BusConfig, FrameReceiver, Qos, Sender, StatusReporter, load_camera_info};
use emtrack_core::camera::CameraModel;
use emtrack_msgs::counters::front_end::FrontEnd;
use emtrack_msgs::{
    FrameHeader, Measurement, SequenceGaps, VERSION, measurement_flags as mf, pixel_format,
    reject_reason,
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

/// The peak detector's ports.
pub struct Ports {
    frames: FrameReceiver,
    measurements: Sender<Measurement>,
}

/// The peak detector's loop source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// Frames arrived.
    Frames,
}

/// The peak detector process: what every front end counts (the launcher reconciles the run
/// from these: `docs/accounting.md`), and the frames' numbering.
pub struct PeakDetector {
    camera: CameraModel,
    config: PeakDetectorConfig,
    counters: FrontEnd,
    gaps: SequenceGaps,
}

impl PeakDetector {
    /// Every frame waiting, answered.
    fn drain(&mut self, ports: &Ports, status: &StatusReporter) -> Result<()> {
        let mut unsent = None;
        let c = &mut self.counters;
        let drained = ports.frames.drain(|h, pixels| {
            let mut m = measure(&self.camera, &self.config, h, pixels);
            m.frames_missed_before = self.gaps.see(h.seq);
            c.dropped = self.gaps.missed();
            c.next_frame_seq = self.gaps.next();
            c.frames += 1;
            m.seq = c.measurements;
            c.measurements += 1;
            c.detections += u64::from(m.flags & mf::DETECTED != 0);
            c.rejected += u64::from(m.flags & mf::FRAME_REJECTED != 0);
            status.record(c.list());
            match ports.measurements.send(m) {
                Ok(0) => c.measurements_unread += 1,
                Ok(_) => {}
                Err(e) => unsent = Some(e),
            }
        });
        status.record(self.counters.list());
        match unsent {
            Some(e) => Err(e.into()),
            None => Ok(drained.map(|_| ())?),
        }
    }
}

impl Service for PeakDetector {
    type Config = PeakDetectorConfig;
    type Ports = Ports;
    type Key = Key;
    const NAME: &'static str = "peak-detector";
    const ABOUT: &'static str =
        "emtrack brightest-pixel detector (the paper's): a drop-in replacement of emtrack-detector";

    fn bus(config: &Self::Config) -> &BusConfig {
        &config.bus
    }

    /// The camera model loads.
    fn check(config: &Self::Config, dir: &Path) -> Result<()> {
        load_camera_info(&dir.join(&config.camera_info))?;
        Ok(())
    }

    fn open(config: Self::Config, cx: &Context<'_>) -> Result<(Ports, Self)> {
        let ports = Ports {
            frames: FrameReceiver::open(cx.node, &cx.names.frame(&config.sensor)?)?,
            measurements: Sender::open(
                cx.node,
                &cx.names.measurement(&config.sensor)?,
                Qos::STREAM,
            )?,
        };
        Ok((
            ports,
            Self {
                camera: load_camera_info(&config.camera_info)?,
                config,
                counters: FrontEnd::default(),
                // Started before the camera (the first incarnation): its frames from 0 on were
                // ours.
                gaps: SequenceGaps::new(cx.restart == 0),
            },
        ))
    }

    fn sources<'p>(
        ports: &'p Ports,
        sources: &mut Sources<'_, 'p, Key>,
    ) -> emtrack_bus::Result<()> {
        sources.input(Key::Frames, ports.frames.listener());
        Ok(())
    }

    fn wake(&mut self, ports: &Ports, _: Wake<Key>, status: &StatusReporter) -> Result<Flow> {
        self.drain(ports, status)?;
        Ok(Flow::Continue)
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.counters.list().to_vec()
    }

    fn finish(&mut self, ports: &Ports, status: &StatusReporter, failed: bool) -> Result<()> {
        if failed {
            return Ok(());
        }
        self.drain(ports, status)
    }
}

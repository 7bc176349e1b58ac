//! `emtrack-peak-detector`: the paper's detector — the brightest pixel of each frame, its
//! bearing through the camera model, and its raw gray value as the strength (no centroid, no
//! background subtraction, no photometry). It is deliberately a separate program that shares
//! nothing with `emtrack-detector` but the message contract of `emtrack-msgs`: swapping it in
//! by configuration, with the estimator untouched, is what shows that a detector written in
//! another language or a radio front end can take the same place.

#![forbid(unsafe_code)]

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Result;
use emtrack_bus::event_loop::{self, Flow, Input, Wake};
use emtrack_bus::{
    BusConfig, FrameReceiver, Names, Qos, Sender, StatusReporter, create_node, load_camera_info,
    load_config,
};
use emtrack_core::camera::CameraModel;
use emtrack_msgs::{
    FrameHeader, Measurement, VERSION, measurement_flags as mf, pixel_format, reject_reason,
};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Config {
    #[serde(default)]
    bus: BusConfig,
    #[serde(default = "default_sensor")]
    sensor: String,
    camera_info: PathBuf,
    /// Gray value a pixel must exceed to count as a flare.
    #[serde(default = "default_threshold")]
    threshold: u8,
    /// 1σ of a pixel's gray value (read noise), for the strength's σ.
    #[serde(default = "default_noise")]
    gray_sigma: f64,
    /// Gray value of a dark pixel (the sensor's black level), subtracted from the peak.
    #[serde(default)]
    black_level: f64,
    /// Electrons per gray level, for the shot noise in the strength's σ.
    #[serde(default = "default_gain")]
    gain_e_per_gray: f64,
}

fn default_gain() -> f64 {
    f64::INFINITY
}

fn default_sensor() -> String {
    "cam0".into()
}
fn default_threshold() -> u8 {
    40
}
fn default_noise() -> f64 {
    2.0
}

fn measure(camera: &CameraModel, config: &Config, h: &FrameHeader, pixels: &[u8]) -> Measurement {
    let mut m = Measurement {
        version: VERSION,
        flags: 0,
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

fn run(config_path: &std::path::Path, name: &str) -> Result<()> {
    let config: Config = load_config(config_path)?;
    let camera = load_camera_info(&config.camera_info)?;
    let names = Names::new(&config.bus.namespace);
    let node = create_node(&config.bus, name)?;
    let status = StatusReporter::open(&node, &names, name)?;
    let frames = FrameReceiver::open(&node, &names.frame(&config.sensor)?)?;
    let out: Sender<Measurement> =
        Sender::open(&node, &names.measurement(&config.sensor)?, Qos::STREAM)?;
    let (mut n, mut detections) = (0u64, 0u64);
    let counters = |n: u64, d: u64| [("frames", n), ("measurements", n), ("detections", d)];
    status.ready(&counters(0, 0))?;
    let mut failure = None;
    event_loop::run(
        &[Input {
            listener: frames.listener(),
            deadline: None,
        }],
        &[Duration::from_secs(1)],
        |wake| {
            match wake {
                Wake::Input(_) => {
                    let drained = frames.drain(|h, pixels| {
                        let m = measure(&camera, &config, h, pixels);
                        n += 1;
                        detections += u64::from(m.flags & mf::DETECTED != 0);
                        if let Err(e) = out.send(m) {
                            failure = Some(anyhow::Error::from(e));
                        }
                    });
                    if let Err(e) = drained {
                        failure = Some(e.into());
                    }
                    if failure.is_some() {
                        return Flow::Stop;
                    }
                }
                _ => {
                    let _ =
                        status.report(emtrack_msgs::process_state::READY, &counters(n, detections));
                }
            }
            Flow::Continue
        },
    )?;
    status.stopped(&counters(n, detections))?;
    failure.map_or(Ok(()), Err)
}

fn main() -> std::process::ExitCode {
    emtrack_bus::service_main(
        "peak-detector",
        "emtrack brightest-pixel detector (the paper's): a drop-in replacement of emtrack-detector",
        |args, name| run(&args.config, name),
    )
}

//! `emtrack camera-check`: the paper's linearity test as a command. A static flare is measured
//! while the light reaching the sensor is stepped — the exposure time of a V4L2 camera, or in
//! simulation the emitter's power — and the detector's strength (what the estimator uses) is
//! fitted against it: slope, R², offset, the black level, and the knee where saturation starts.
//!
//! The strength is the method's range measurement only if it is proportional to the received
//! power; an RGB or "video" camera's ISP applies a gamma curve and automatic controls that
//! break this, and the estimator would then be confidently wrong. The command exits non-zero
//! when the response below the knee is not linear enough to trust (R² below `--min-r2`).

mod plot;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use emtrack_capture::{Capture, v4l2};
use emtrack_core::stats::{LineFit, fit_line};
use emtrack_detect::{Detection, DetectorConfig, Frame, detect};
use emtrack_msgs::pixel_format;
use emtrack_sim::render::{ImageModel, Renderer, Spot};
use serde::Serialize;

/// Where the frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CheckSource {
    /// emtrack's image model (`--gamma` sets its encoding): the power is stepped.
    Sim,
    /// The V4L2 camera of a camera process config (`--config`): the exposure is stepped.
    V4l2,
}

/// Arguments of `emtrack camera-check`.
#[derive(Debug, Args)]
pub struct CameraCheckArgs {
    /// Frame source.
    #[arg(long, value_enum, default_value = "sim")]
    source: CheckSource,
    /// Simulation: the camera's gamma encoding (1 linear; 2.2 what an RGB camera's ISP does).
    #[arg(long, default_value_t = 1.0)]
    gamma: f64,
    /// V4L2: a camera process config (TOML, as a `[process.config]` table of a run config)
    /// with `source = "v4l2"`, its `[v4l2]` table and `camera_info`.
    #[arg(long)]
    config: Option<PathBuf>,
    /// V4L2: the longest exposure stepped to, µs (the steps are equal fractions of it).
    #[arg(long, default_value_t = 10_000)]
    max_exposure_us: u32,
    /// Steps of the light level.
    #[arg(long, default_value_t = 16)]
    steps: usize,
    /// Frames measured (and averaged) per step.
    #[arg(long, default_value_t = 10)]
    frames_per_step: usize,
    /// The response is linear enough when R² of the fit below the knee is at least this.
    #[arg(long, default_value_t = 0.999)]
    min_r2: f64,
    /// Simulation seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Write the report as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Write a PNG plot of strength against the stepped quantity here.
    #[arg(long)]
    plot: Option<PathBuf>,
}

/// One light level.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Step {
    /// The stepped quantity: relative power (simulation) or exposure, µs (V4L2).
    pub x: f64,
    /// Mean strength over the step's frames (the detector's configured strength).
    pub strength: f64,
    /// Its standard deviation over the frames.
    pub strength_sd: f64,
    /// Mean peak gray value (not background-subtracted), 8-bit units.
    pub peak: f64,
    /// Mean background level, 8-bit units.
    pub background: f64,
    /// Frames in which a pixel of the flare saturated.
    pub saturated_frames: usize,
    /// Frames with a detection.
    pub detected_frames: usize,
}

/// What `camera-check` found.
#[derive(Debug, Clone, Serialize)]
pub struct LinearityReport {
    /// Frame source.
    pub source: CheckSource,
    /// What x is.
    pub quantity: &'static str,
    /// The simulated camera's gamma (simulation only).
    pub gamma: Option<f64>,
    /// Every step.
    pub steps: Vec<Step>,
    /// The straight line through the unsaturated steps.
    pub fit: LineFit,
    /// Gray level with no flare: the mean background of the unsaturated steps.
    pub black_level: f64,
    /// x of the first step with a saturated flare pixel (null: none saturated).
    pub knee: Option<f64>,
    /// The R² threshold.
    pub min_r2: f64,
    /// R² ≥ `min_r2`: strengths from this camera may be used.
    pub linear: bool,
}

/// The step of `detections` taken at `x`.
fn step(x: f64, detections: &[Detection]) -> Step {
    let n = detections.len().max(1) as f64;
    let mean = |f: &dyn Fn(&Detection) -> f64| detections.iter().map(f).sum::<f64>() / n;
    let strength = mean(&|d| d.strength);
    let var = detections
        .iter()
        .map(|d| (d.strength - strength).powi(2))
        .sum::<f64>()
        / (n - 1.0).max(1.0);
    Step {
        x,
        strength,
        strength_sd: var.sqrt(),
        peak: mean(&|d| d.peak),
        background: mean(&|d| d.background),
        saturated_frames: detections.iter().filter(|d| d.saturated_pixels > 0).count(),
        detected_frames: detections.iter().filter(|d| d.detected).count(),
    }
}

/// Fits the steps below the knee and judges them.
pub fn judge(
    source: CheckSource,
    quantity: &'static str,
    gamma: Option<f64>,
    steps: Vec<Step>,
    min_r2: f64,
) -> Result<LinearityReport> {
    let knee = steps.iter().find(|s| s.saturated_frames > 0).map(|s| s.x);
    let below: Vec<&Step> = steps
        .iter()
        .filter(|s| s.saturated_frames == 0 && s.detected_frames > 0)
        .filter(|s| knee.is_none_or(|k| s.x < k))
        .collect();
    let points: Vec<(f64, f64)> = below.iter().map(|s| (s.x, s.strength)).collect();
    let Some(fit) = fit_line(&points) else {
        bail!(
            "only {} steps with a detected, unsaturated flare: step a wider range or dim the \
             flare (at least 3 are needed, 8 or more to judge)",
            points.len()
        );
    };
    let black_level = below.iter().map(|s| s.background).sum::<f64>() / below.len() as f64;
    Ok(LinearityReport {
        source,
        quantity,
        gamma,
        steps,
        fit,
        black_level,
        knee,
        min_r2,
        linear: fit.r2 >= min_r2,
    })
}

/// The simulated check: a static flare at a stepped power, through emtrack's image model and
/// detector. The brightest step is 1.3× the power at which the flare's peak saturates (so the
/// knee shows).
pub fn simulate(args: &CameraCheckArgs) -> Result<LinearityReport> {
    if !(args.gamma.is_finite() && args.gamma > 0.0) {
        bail!("--gamma must be a positive number, not {}", args.gamma);
    }
    let model = ImageModel {
        gamma: args.gamma,
        ..ImageModel::default()
    };
    let (w, h) = (320, 240);
    let mut renderer = Renderer::new(model, w, h, args.seed);
    let full = 1.3 * (255.0 - model.background);
    let config = DetectorConfig::default();
    let mut image = vec![0u8; w * h];
    let steps = (1..=args.steps)
        .map(|k| {
            let x = k as f64 / args.steps as f64;
            let detections: Vec<Detection> = (0..args.frames_per_step)
                .map(|_| {
                    renderer.render(
                        &mut image,
                        Some(Spot {
                            u: 160.3,
                            v: 120.6,
                            amplitude: full * x,
                        }),
                    );
                    let frame = Frame::new(&image, w, h, w).expect("the renderer's geometry");
                    detect(&frame, &config)
                })
                .collect();
            step(x, &detections)
        })
        .collect();
    judge(
        CheckSource::Sim,
        "relative power",
        Some(args.gamma),
        steps,
        args.min_r2,
    )
}

/// What the V4L2 check reads of a camera process config: the camera model and the device (the
/// camera process refuses the rest of a broken config; here it is not read).
#[derive(Debug, serde::Deserialize)]
struct CameraView {
    camera_info: PathBuf,
    v4l2: Option<v4l2::V4l2Config>,
}

/// The V4L2 check: the camera of `args.config` opened at each exposure step (fixed exposure and
/// gain, as the camera process would run it), two frames discarded after each change, then
/// `frames_per_step` measured. Not run on hardware by emtrack's CI (docs/camera.md).
fn measure_v4l2(args: &CameraCheckArgs) -> Result<LinearityReport> {
    let path = args
        .config
        .as_deref()
        .context("--source v4l2 needs --config CAMERA.toml")?;
    let config: CameraView = emtrack_bus::load_config(path)?;
    let dir = path.parent().unwrap_or(Path::new("."));
    let camera = emtrack_bus::load_camera_info(&dir.join(&config.camera_info))?;
    let Some(base) = config.v4l2.clone() else {
        bail!("{}: no [v4l2] table", path.display());
    };
    let (w, h) = (camera.width as usize, camera.height as usize);
    let stop = std::sync::atomic::AtomicBool::new(false);
    let mut steps = Vec::new();
    for k in 1..=args.steps {
        let exposure_us = (args.max_exposure_us as usize * k / args.steps).max(1) as u32;
        let cfg = v4l2::V4l2Config {
            exposure_us: Some(exposure_us),
            allow_auto_exposure: false,
            ..base.clone()
        };
        let mut opened = v4l2::open(&cfg, camera.width, camera.height)?;
        let v4l2::ExposureMode::Fixed(actual_us) = opened.mode else {
            bail!("the camera did not fix its exposure");
        };
        let mut pixels = vec![0u8; w * h * cfg.format.output_bytes_per_pixel()];
        let mut detections = Vec::new();
        for i in 0..args.frames_per_step + 2 {
            opened
                .capture
                .next(&mut pixels, &stop)?
                .context("the capture stopped")?;
            if i >= 2 {
                detections.push(detect_bytes(cfg.format.pixel_format(), &pixels, w, h));
            }
        }
        steps.push(step(f64::from(actual_us), &detections));
    }
    judge(CheckSource::V4l2, "exposure (µs)", None, steps, args.min_r2)
}

/// Detects on a dense frame of either depth.
fn detect_bytes(format: u32, pixels: &[u8], w: usize, h: usize) -> Detection {
    let config = DetectorConfig::default();
    if format == pixel_format::MONO16 {
        let words: Vec<u16> = pixels
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        let frame = Frame::new(&words, w, h, w).expect("a dense frame");
        detect(&frame, &config)
    } else {
        let frame = Frame::new(pixels, w, h, w).expect("a dense frame");
        detect(&frame, &config)
    }
}

/// Runs the check, writes its outputs, and fails when the response is not linear.
pub fn run(args: &CameraCheckArgs) -> Result<()> {
    if args.steps < 4 || args.frames_per_step == 0 {
        bail!("--steps must be at least 4 and --frames-per-step at least 1");
    }
    let report = match args.source {
        CheckSource::Sim => simulate(args)?,
        CheckSource::V4l2 => measure_v4l2(args)?,
    };
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if let Some(path) = &args.plot {
        plot::linearity(path, &report)?;
    }
    println!(
        "camera-check ({:?}{}): slope {:.4} per unit of {}, offset {:.2}, R² {:.5} over {} \
         steps, black level {:.2}, knee {}",
        report.source,
        report
            .gamma
            .map(|g| format!(", gamma {g}"))
            .unwrap_or_default(),
        report.fit.slope,
        report.quantity,
        report.fit.offset,
        report.fit.r2,
        report.fit.points,
        report.black_level,
        report
            .knee
            .map(|k| format!("at {k:.3}"))
            .unwrap_or_else(|| "not reached".into())
    );
    if !report.linear {
        bail!(
            "the response is not linear enough to trust strength: R² {:.5} < {} (a gamma curve \
             or an automatic control; emtrack needs a linear, fixed-exposure camera)",
            report.fit.r2,
            report.min_r2
        );
    }
    println!("linear: strengths from this camera may be used");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_fits_exactly_and_a_curve_does_not() {
        let line: Vec<(f64, f64)> = (1..=10).map(|k| (k as f64, 3.0 * k as f64 + 2.0)).collect();
        let fit = fit_line(&line).expect("fits");
        assert!((fit.slope - 3.0).abs() < 1e-12 && (fit.offset - 2.0).abs() < 1e-12);
        assert!((fit.r2 - 1.0).abs() < 1e-12);
        let curve: Vec<(f64, f64)> = (1..=10)
            .map(|k| (k as f64, (k as f64).powf(1.0 / 2.2)))
            .collect();
        assert!(fit_line(&curve).expect("fits").r2 < 0.99);
        assert!(fit_line(&line[..2]).is_none(), "two points prove nothing");
    }
}

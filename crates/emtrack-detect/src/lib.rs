//! Flare detection on a borrowed 8-bit grayscale frame: the brightest spot, its sub-pixel
//! centroid and its photometry. Pure computation on `&[u8]`: the detector service hands it the
//! frame in place in shared memory.
//!
//! 1. **Brightest pixel at memory speed.** The maximum is a `fold` over each row, which the
//!    compiler vectorizes; its first occurrence (row-major, the tie rule of OpenCV's
//!    `minMaxLoc`) is then found with `memchr`. The idiomatic
//!    `iter().enumerate().max_by_key()` is hundreds of times slower and returns the *last* tie.
//! 2. **Background** is the median of the border of a small window around that pixel, and its
//!    noise the MAD of the same ring (robust to the spot's own wings).
//! 3. **Centroid** is intensity-weighted over the window's pixels above background + 3σ; a
//!    saturated plateau of 255s therefore yields its centre, not its first corner.
//! 4. **Strength** is the background-subtracted window sum (flux: follows 1/r² whatever the
//!    PSF) or the peak above background (what the paper uses), with its 1σ from read and shot
//!    noise. It is flagged invalid when a pixel saturated or its SNR is too low, so the
//!    estimator falls back to a bearing-only update for that frame.

#![forbid(unsafe_code)]

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a frame cannot be read.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum Error {
    /// Width, height and stride do not describe the buffer.
    #[error("frame {width}×{height} with stride {stride} needs {needed} bytes, buffer has {len}")]
    Size {
        /// Width, pixels.
        width: usize,
        /// Height, pixels.
        height: usize,
        /// Stride, bytes.
        stride: usize,
        /// Bytes the geometry needs.
        needed: usize,
        /// Bytes present.
        len: usize,
    },
}

/// A borrowed mono8 frame.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
}

impl<'a> Frame<'a> {
    /// Checks that `data` holds `height` rows of `width` pixels, `stride` bytes apart.
    pub fn new(data: &'a [u8], width: usize, height: usize, stride: usize) -> Result<Self, Error> {
        let needed = if height == 0 {
            0
        } else {
            stride * (height - 1) + width
        };
        if width == 0 || height == 0 || stride < width || data.len() < needed {
            return Err(Error::Size {
                width,
                height,
                stride,
                needed,
                len: data.len(),
            });
        }
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// Width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    fn row(&self, y: usize) -> &'a [u8] {
        &self.data[y * self.stride..y * self.stride + self.width]
    }

    fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.stride + x]
    }

    /// The memory floor: one plain read pass computing the maximum. The detector's cost is
    /// measured against this.
    pub fn max_value(&self) -> u8 {
        if self.stride == self.width {
            return fold_max(&self.data[..self.width * self.height]);
        }
        (0..self.height)
            .map(|y| fold_max(self.row(y)))
            .max()
            .unwrap_or(0)
    }

    /// The brightest pixel `(x, y, value)`, first in row-major order among ties.
    pub fn argmax(&self) -> (usize, usize, u8) {
        let max = self.max_value();
        if self.stride == self.width {
            let i = memchr::memchr(max, &self.data[..self.width * self.height]).unwrap_or(0);
            return (i % self.width, i / self.width, max);
        }
        for y in 0..self.height {
            if let Some(x) = memchr::memchr(max, self.row(y)) {
                return (x, y, max);
            }
        }
        (0, 0, max)
    }
}

/// Maximum of a byte slice: the per-lane maximum over 32-byte chunks, which vectorizes to
/// `pmaxub`, then the remainder.
fn fold_max(bytes: &[u8]) -> u8 {
    let chunks = bytes.chunks_exact(32);
    let rest = chunks.remainder().iter().copied().fold(0, u8::max);
    let mut lanes = [0u8; 32];
    for chunk in chunks {
        for (l, v) in lanes.iter_mut().zip(chunk) {
            *l = (*l).max(*v);
        }
    }
    lanes.iter().copied().fold(rest, u8::max)
}

/// Which number is reported as the strength.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StrengthKind {
    /// Background-subtracted sum over the window: ∝ 1/r² as long as the source is unresolved
    /// and no pixel saturates.
    Flux,
    /// Peak above background: the paper's gray value; only ∝ 1/r² for a fixed PSF.
    Peak,
}

/// Detector settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// Half size of the square window around the brightest pixel (5 → 11×11 px).
    pub window_radius: usize,
    /// A flare needs its peak at least this far above the background, gray levels...
    pub min_peak_above_background: f64,
    /// ...and at least this many background σ above it.
    pub min_peak_sigmas: f64,
    /// Pixel value at which the sensor saturates.
    pub saturation_level: u8,
    /// Electrons per gray level, for the shot noise in the strength's σ (∞ ignores it).
    pub gain_e_per_gray: f64,
    /// The strength is valid only with at least this signal-to-noise ratio.
    pub min_strength_snr: f64,
    /// Flux or peak.
    pub strength: StrengthKind,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            window_radius: 5,
            min_peak_above_background: 12.0,
            min_peak_sigmas: 6.0,
            saturation_level: 255,
            gain_e_per_gray: 4.0,
            min_strength_snr: 10.0,
            strength: StrengthKind::Flux,
        }
    }
}

/// What one frame shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// A flare stands out of the background.
    pub detected: bool,
    /// Brightest pixel (first in row-major order), `(x, y)`.
    pub argmax: (usize, usize),
    /// Its value.
    pub peak: u8,
    /// Intensity-weighted centroid `(u, v)`, pixels (integer = pixel centre).
    pub centroid: (f64, f64),
    /// Background level (median of the window border).
    pub background: f64,
    /// Background noise σ (MAD of the border × 1.4826, at least 0.5 for quantization).
    pub background_sigma: f64,
    /// Background-subtracted window sum.
    pub flux: f64,
    /// Window pixels at the saturation level.
    pub saturated_pixels: u32,
    /// The configured strength (flux or peak above background).
    pub strength: f64,
    /// Its 1σ.
    pub strength_sigma: f64,
    /// The strength may be used: detected, nothing saturated, SNR high enough.
    pub strength_valid: bool,
}

fn median(values: &mut [u8]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_unstable();
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2] as f64
    } else {
        0.5 * (values[n / 2 - 1] as f64 + values[n / 2] as f64)
    }
}

/// Detects the brightest flare of `frame`.
pub fn detect(frame: &Frame<'_>, config: &DetectorConfig) -> Detection {
    let (ax, ay, peak) = frame.argmax();
    let r = config.window_radius.max(1);
    let (x0, x1) = (ax.saturating_sub(r), (ax + r).min(frame.width - 1));
    let (y0, y1) = (ay.saturating_sub(r), (ay + r).min(frame.height - 1));

    // Background from the window's border ring.
    let mut ring: Vec<u8> = Vec::with_capacity(8 * r + 4);
    for y in y0..=y1 {
        for x in x0..=x1 {
            if y == y0 || y == y1 || x == x0 || x == x1 {
                ring.push(frame.at(x, y));
            }
        }
    }
    let background = median(&mut ring.clone());
    let mut deviations: Vec<u8> = ring
        .iter()
        .map(|v| (*v as f64 - background).abs().round().min(255.0) as u8)
        .collect();
    let background_sigma = (1.4826 * median(&mut deviations)).max(0.5);

    let cut = background + 3.0 * background_sigma;
    let (mut sw, mut su, mut sv, mut flux, mut saturated) = (0.0, 0.0, 0.0, 0.0, 0u32);
    let mut pixels = 0usize;
    for y in y0..=y1 {
        for x in x0..=x1 {
            let v = frame.at(x, y);
            let above = v as f64 - background;
            flux += above;
            pixels += 1;
            if v >= config.saturation_level {
                saturated += 1;
            }
            if v as f64 > cut {
                sw += above;
                su += above * x as f64;
                sv += above * y as f64;
            }
        }
    }
    let peak_above = peak as f64 - background;
    let detected = peak_above >= config.min_peak_above_background
        && peak_above >= config.min_peak_sigmas * background_sigma;
    let centroid = if sw > 0.0 {
        (su / sw, sv / sw)
    } else {
        (ax as f64, ay as f64)
    };
    let shot = |signal: f64| {
        if config.gain_e_per_gray.is_finite() && config.gain_e_per_gray > 0.0 {
            signal.max(0.0) / config.gain_e_per_gray
        } else {
            0.0
        }
    };
    let (strength, strength_sigma) = match config.strength {
        StrengthKind::Flux => (
            flux,
            (pixels as f64 * background_sigma.powi(2) + shot(flux)).sqrt(),
        ),
        StrengthKind::Peak => (
            peak_above,
            (background_sigma.powi(2) + shot(peak_above)).sqrt(),
        ),
    };
    let strength_valid = detected
        && saturated == 0
        && strength > 0.0
        && strength >= config.min_strength_snr * strength_sigma;
    Detection {
        detected,
        argmax: (ax, ay),
        peak,
        centroid,
        background,
        background_sigma,
        flux,
        saturated_pixels: saturated,
        strength,
        strength_sigma,
        strength_valid,
    }
}

#[cfg(test)]
mod tests;

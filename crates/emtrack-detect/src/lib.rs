//! Flare detection on a borrowed 8-bit grayscale frame: the brightest spot, its sub-pixel
//! centroid and its photometry. Pure computation on `&[u8]`: the detector service hands it the
//! frame in place in shared memory.
//!
//! 1. **Brightest pixel at memory speed.** One pass over the frame in 4 KiB blocks: each
//!    block's maximum is a lane-wise `fold` the compiler vectorizes, and the first block that
//!    holds the frame's maximum is remembered; its first occurrence (row-major, the tie rule of
//!    OpenCV's `minMaxLoc`) is then found with `memchr` inside that block, still in L1. A second
//!    pass over the frame for the position would cost a quarter of the frame's read time on
//!    average. The idiomatic `iter().enumerate().max_by_key()` is hundreds of times slower and
//!    returns the *last* tie.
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
        if self.stride == self.width {
            let (i, max) = first_max(&self.data[..self.width * self.height]);
            return (i % self.width, i / self.width, max);
        }
        let (mut best, mut at) = (0u8, (0, 0));
        for y in 0..self.height {
            let (x, max) = first_max(self.row(y));
            if max > best || y == 0 {
                (best, at) = (max, (x, y));
            }
        }
        (at.0, at.1, best)
    }
}

/// Bytes per block of [`first_max`]: small enough to be re-read from L1, large enough that the
/// per-block horizontal reduction is noise.
const BLOCK: usize = 4096;

/// Index and value of the first maximum of `bytes` (index 0 for an empty slice), in one pass.
fn first_max(bytes: &[u8]) -> (usize, u8) {
    let (mut best, mut best_block) = (0u8, 0usize);
    for (k, block) in bytes.chunks(BLOCK).enumerate() {
        let m = fold_max(block);
        // Strictly greater: the first block reaching the maximum holds its first occurrence.
        if m > best {
            (best, best_block) = (m, k);
            if m == u8::MAX {
                break;
            }
        }
    }
    let start = best_block * BLOCK;
    let end = (start + BLOCK).min(bytes.len());
    let offset = memchr::memchr(best, &bytes[start..end]).unwrap_or(0);
    (start + offset, best)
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

/// Counts of byte values: the median of a few dozen pixels without sorting them.
struct Histogram {
    counts: [u32; 256],
    n: u32,
}

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: [0; 256],
            n: 0,
        }
    }
}

impl Histogram {
    fn add(&mut self, v: u8) {
        self.add_n(v, 1);
    }

    fn add_n(&mut self, v: u8, n: u32) {
        self.counts[v as usize] += n;
        self.n += n;
    }

    /// The `k`-th smallest value (0-based); `k < n`.
    fn nth(&self, k: u32) -> u8 {
        let mut seen = 0;
        for (v, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen > k {
                return v as u8;
            }
        }
        u8::MAX
    }

    /// Median (mean of the two middle values for an even count); 0 when empty.
    fn median(&self) -> f64 {
        match self.n {
            0 => 0.0,
            n if n % 2 == 1 => self.nth(n / 2) as f64,
            n => 0.5 * (self.nth(n / 2 - 1) as f64 + self.nth(n / 2) as f64),
        }
    }
}

/// Detects the brightest flare of `frame`.
///
/// # Example
///
/// ```
/// use emtrack_detect::{DetectorConfig, Frame, detect};
///
/// // A 64×48 frame at gray 12 with a 3×3 spot centred on (40.0, 20.0).
/// let mut pixels = vec![12u8; 64 * 48];
/// for (dx, dy, v) in [(0, 0, 200u8), (-1, 0, 120), (1, 0, 120), (0, -1, 120), (0, 1, 120)] {
///     pixels[(20 + dy) as usize * 64 + (40 + dx) as usize] = v;
/// }
/// let frame = Frame::new(&pixels, 64, 48, 64)?;
/// let d = detect(&frame, &DetectorConfig::default());
/// assert!(d.detected && d.strength_valid);
/// assert!((d.centroid.0 - 40.0).abs() < 1e-9 && (d.centroid.1 - 20.0).abs() < 1e-9);
/// assert_eq!(d.background, 12.0);
/// # Ok::<(), emtrack_detect::Error>(())
/// ```
pub fn detect(frame: &Frame<'_>, config: &DetectorConfig) -> Detection {
    let (ax, ay, peak) = frame.argmax();
    let r = config.window_radius.max(1);
    let (x0, x1) = (
        ax.saturating_sub(r),
        ax.saturating_add(r).min(frame.width - 1),
    );
    let (y0, y1) = (
        ay.saturating_sub(r),
        ay.saturating_add(r).min(frame.height - 1),
    );

    // Background from the window's border ring, as a histogram: medians of bytes in O(n)
    // without sorting or allocating.
    let mut ring = Histogram::default();
    for y in y0..=y1 {
        let row = &frame.row(y)[x0..=x1];
        if y == y0 || y == y1 {
            row.iter().for_each(|v| ring.add(*v));
        } else {
            ring.add(row[0]);
            ring.add(row[row.len() - 1]);
        }
    }
    let background = ring.median();
    // |v − median| rounded half up, in integers: the median is a multiple of ½ (and a
    // libm `round` per histogram bin would cost more than the whole window).
    let twice_background = (2.0 * background) as i32;
    let mut deviations = Histogram::default();
    for (value, count) in ring.counts.iter().enumerate().filter(|(_, c)| **c > 0) {
        let twice = (2 * value as i32 - twice_background).unsigned_abs();
        deviations.add_n(twice.div_ceil(2).min(255) as u8, *count);
    }
    let background_sigma = (1.4826 * deviations.median()).max(0.5);

    let cut = background + 3.0 * background_sigma;
    let (mut sw, mut su, mut sv, mut flux, mut saturated) = (0.0, 0.0, 0.0, 0.0, 0u32);
    let mut pixels = 0usize;
    for y in y0..=y1 {
        for (x, v) in (x0..=x1).zip(frame.row(y)[x0..=x1].iter().copied()) {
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

/// A deterministic `width × height` frame: one Gaussian spot (σ 1.2 px, 150 gray above a
/// background of ~12) at (401.3, 233.7) on uniform noise. The input of every detector speed
/// figure (criterion's bench and `emtrack bench`), so they time the same work.
pub fn benchmark_frame(width: usize, height: usize) -> Vec<u8> {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    (0..width * height)
        .map(|i| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let (x, y) = ((i % width) as f64, (i / width) as f64);
            let spot = 150.0 * (-((x - 401.3).powi(2) + (y - 233.7).powi(2)) / 2.88).exp();
            (10.0 + spot + (state % 5) as f64).min(255.0) as u8
        })
        .collect()
}

#[cfg(test)]
mod tests;

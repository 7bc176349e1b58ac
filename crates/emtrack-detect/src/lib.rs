//! Flare detection on a borrowed 8-bit or 16-bit grayscale frame: the brightest spot, its
//! sub-pixel centroid and its photometry. Pure computation on `&[u8]` or `&[u16]`: the detector
//! service hands it the frame in place in shared memory. Levels are reported in 8-bit units
//! for both depths ([`Pixel::TO_8BIT`]).
//!
//! 1. **Brightest pixel at memory speed.** One pass over the frame in 4 KiB blocks: each
//!    block's maximum is a lane-wise `fold` the compiler vectorizes, and the first block that
//!    holds the frame's maximum is remembered; its first occurrence (row-major, the tie rule of
//!    OpenCV's `minMaxLoc`) is then found with `memchr` inside that block, still in L1. A second
//!    pass over the frame for the position would cost a quarter of the frame's read time on
//!    average. The idiomatic `iter().enumerate().max_by_key()` is hundreds of times slower and
//!    returns the *last* tie.
//! 2. **Background** is the median of the border of a small window around that pixel, and its
//!    noise the MAD of the same ring (robust to the spot's own wings): through a histogram for
//!    8-bit pixels, by sorting the few dozen values for 16-bit ones.
//! 3. **Centroid** is intensity-weighted over the window's pixels above background + 3σ; a
//!    saturated plateau therefore yields its centre, not its first corner.
//! 4. **Strength** is the background-subtracted window sum (flux: follows 1/r² whatever the
//!    PSF) or the peak above background (what the paper uses), with its 1σ from read and shot
//!    noise. It is flagged invalid when a pixel saturated or its SNR is too low, so the
//!    estimator falls back to a bearing-only update for that frame.
//!
//! [`CandidateDetector`] finds every spot of a frame, not only the brightest, each measured
//! with the same photometry and described by its shape (`candidates.rs`).

#![forbid(unsafe_code)]

mod candidates;

pub use candidates::{
    Candidate, CandidateConfig, CandidateDetector, Candidates, MAX_CANDIDATES, MAX_WINDOW_RADIUS,
    Mask, Shape,
};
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

/// A pixel type the detector reads: 8-bit or 16-bit gray.
pub trait Pixel: Copy + Ord + Default + Into<u32> + 'static {
    /// The largest value.
    const MAX: Self;
    /// 8-bit gray levels per unit of this type: every level the detector reports (peak,
    /// background, flux, strength) is in 8-bit units whatever the frame's depth, so thresholds,
    /// the shot-noise gain and the estimator's priors mean the same for a 16-bit camera.
    const TO_8BIT: f64;
    /// This type's level for an 8-bit level (255 → full scale).
    fn from_8bit(level: u8) -> Self;
    /// Index of the first `value` in `pixels`.
    fn find(pixels: &[Self], value: Self) -> Option<usize>;
    /// Twice the median of the window border's pixels and twice their median absolute
    /// deviation (each |v − median| rounded half up), in this type's units: integers, because
    /// the median is a multiple of ½.
    fn ring_statistics(ring: &Ring<'_, Self>) -> (u32, u32);
    /// The same of every `step`-th pixel of every `step`-th row of `frame` (the candidate
    /// search's background).
    fn grid_statistics(frame: &Frame<'_, Self>, step: usize) -> (u32, u32);
}

impl Pixel for u8 {
    const MAX: Self = u8::MAX;
    const TO_8BIT: f64 = 1.0;
    fn from_8bit(level: u8) -> Self {
        level
    }
    fn find(pixels: &[Self], value: Self) -> Option<usize> {
        memchr::memchr(value, pixels)
    }
    /// Through a 256-bin histogram on the stack: no allocation, no sort, and the deviations in
    /// integers (a libm `round` per bin would cost more than the whole window).
    fn ring_statistics(ring: &Ring<'_, Self>) -> (u32, u32) {
        let mut values = Histogram::default();
        ring.for_each(|v| values.add_n(v, 1));
        values.median_and_mad()
    }
    fn grid_statistics(frame: &Frame<'_, Self>, step: usize) -> (u32, u32) {
        let mut values = Histogram::default();
        for y in (0..frame.height).step_by(step) {
            frame
                .row(y)
                .iter()
                .step_by(step)
                .for_each(|v| values.add_n(*v, 1));
        }
        values.median_and_mad()
    }
}

impl Pixel for u16 {
    const MAX: Self = u16::MAX;
    /// 65535 / 255 = 257: full scale maps to full scale.
    const TO_8BIT: f64 = 1.0 / 257.0;
    fn from_8bit(level: u8) -> Self {
        u16::from(level) * 257
    }
    fn find(pixels: &[Self], value: Self) -> Option<usize> {
        pixels.iter().position(|v| *v == value)
    }
    /// By sorting: a 65 536-bin histogram would cost more to clear than the frame's window.
    fn ring_statistics(ring: &Ring<'_, Self>) -> (u32, u32) {
        let mut values = Vec::with_capacity(ring.len());
        ring.for_each(|v| values.push(u32::from(v)));
        sorted_median_and_mad(values)
    }
    /// Into a list of the samples (one allocation per frame, for 16-bit frames only).
    fn grid_statistics(frame: &Frame<'_, Self>, step: usize) -> (u32, u32) {
        let mut values =
            Vec::with_capacity(frame.width.div_ceil(step) * frame.height.div_ceil(step));
        for y in (0..frame.height).step_by(step) {
            values.extend(frame.row(y).iter().step_by(step).map(|v| u32::from(*v)));
        }
        sorted_median_and_mad(values)
    }
}

/// The border of the detection window: where the background is measured.
pub struct Ring<'a, P: Pixel> {
    frame: &'a Frame<'a, P>,
    x: (usize, usize),
    y: (usize, usize),
}

impl<P: Pixel> Ring<'_, P> {
    /// Pixels on the border.
    pub fn len(&self) -> usize {
        let (w, h) = (self.x.1 - self.x.0 + 1, self.y.1 - self.y.0 + 1);
        match (w, h) {
            (_, 1) => w,
            (1, _) => h,
            _ => 2 * w + 2 * (h - 2),
        }
    }

    /// Whether the ring is empty (never: a window holds at least its brightest pixel).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Calls `f` on every border pixel once, row by row.
    pub fn for_each(&self, mut f: impl FnMut(P)) {
        let (x0, x1) = self.x;
        for y in self.y.0..=self.y.1 {
            let row = &self.frame.row(y)[x0..=x1];
            if y == self.y.0 || y == self.y.1 {
                row.iter().for_each(|v| f(*v));
            } else {
                f(row[0]);
                if row.len() > 1 {
                    f(row[row.len() - 1]);
                }
            }
        }
    }
}

/// A borrowed mono8 (`Frame<u8>`) or mono16 (`Frame<u16>`) frame.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a, P: Pixel = u8> {
    data: &'a [P],
    width: usize,
    height: usize,
    stride: usize,
}

impl<'a, P: Pixel> Frame<'a, P> {
    /// Checks that `data` holds `height` rows of `width` pixels, `stride` pixels apart.
    pub fn new(data: &'a [P], width: usize, height: usize, stride: usize) -> Result<Self, Error> {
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

    fn row(&self, y: usize) -> &'a [P] {
        &self.data[y * self.stride..y * self.stride + self.width]
    }

    /// The memory floor: one plain read pass computing the maximum. The detector's cost is
    /// measured against this.
    pub fn max_value(&self) -> P {
        if self.stride == self.width {
            return fold_max(&self.data[..self.width * self.height]);
        }
        (0..self.height)
            .map(|y| fold_max(self.row(y)))
            .max()
            .unwrap_or_default()
    }

    /// The brightest pixel `(x, y, value)`, first in row-major order among ties.
    pub fn argmax(&self) -> (usize, usize, P) {
        if self.stride == self.width {
            let (i, max) = first_max(&self.data[..self.width * self.height]);
            return (i % self.width, i / self.width, max);
        }
        let (mut best, mut at) = (P::default(), (0, 0));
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
const BLOCK_BYTES: usize = 4096;

/// Index and value of the first maximum of `pixels` (index 0 for an empty slice), in one pass.
fn first_max<P: Pixel>(pixels: &[P]) -> (usize, P) {
    let block = BLOCK_BYTES / std::mem::size_of::<P>();
    let (mut best, mut best_block) = (P::default(), 0usize);
    for (k, chunk) in pixels.chunks(block).enumerate() {
        let m = fold_max(chunk);
        // Strictly greater: the first block reaching the maximum holds its first occurrence.
        if m > best {
            (best, best_block) = (m, k);
            if m == P::MAX {
                break;
            }
        }
    }
    let start = best_block * block;
    let end = (start + block).min(pixels.len());
    let offset = P::find(&pixels[start..end], best).unwrap_or(0);
    (start + offset, best)
}

/// Maximum of a slice: the per-lane maximum over 32-element chunks, which vectorizes to
/// `pmaxub`/`pmaxuw`, then the remainder.
fn fold_max<P: Pixel>(pixels: &[P]) -> P {
    let chunks = pixels.chunks_exact(32);
    let rest = chunks
        .remainder()
        .iter()
        .copied()
        .fold(P::default(), P::max);
    let mut lanes = [P::default(); 32];
    for chunk in chunks {
        for (l, v) in lanes.iter_mut().zip(chunk) {
            *l = (*l).max(*v);
        }
    }
    lanes.iter().copied().fold(rest, P::max)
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
    /// Its value, 8-bit gray levels (a 16-bit frame's divided by 257).
    pub peak: f64,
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
    fn add_n(&mut self, v: u8, n: u32) {
        self.counts[v as usize] += n;
        self.n += n;
    }

    /// The `k`-th smallest value (0-based); `k < n`.
    fn nth(&self, k: u32) -> u32 {
        let mut seen = 0;
        for (v, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen > k {
                return v as u32;
            }
        }
        255
    }

    /// Twice the median of the values counted and twice their median absolute deviation
    /// (each |v − median| rounded half up).
    fn median_and_mad(&self) -> (u32, u32) {
        let twice_median = self.twice_median();
        let mut deviations = Histogram::default();
        for (value, count) in self.counts.iter().enumerate().filter(|(_, c)| **c > 0) {
            let twice = (2 * value as u32).abs_diff(twice_median);
            deviations.add_n(twice.div_ceil(2).min(255) as u8, *count);
        }
        (twice_median, deviations.twice_median())
    }

    /// Twice the median (the sum of the two middle values for an even count); 0 when empty.
    fn twice_median(&self) -> u32 {
        match self.n {
            0 => 0,
            n if n % 2 == 1 => 2 * self.nth(n / 2),
            n => self.nth(n / 2 - 1) + self.nth(n / 2),
        }
    }
}

/// [`Histogram::median_and_mad`] by sorting `values`.
fn sorted_median_and_mad(mut values: Vec<u32>) -> (u32, u32) {
    let center = twice_median(&mut values);
    let mut deviations: Vec<u32> = values
        .iter()
        .map(|v| (2 * v).abs_diff(center).div_ceil(2))
        .collect();
    (center, twice_median(&mut deviations))
}

/// Median of `values` (mean of the two middle ones for an even count), sorting them; 0 when
/// empty. In twice the value, an integer.
fn twice_median(values: &mut [u32]) -> u32 {
    values.sort_unstable();
    match values.len() {
        0 => 0,
        n if n % 2 == 1 => 2 * values[n / 2],
        n => values[n / 2 - 1] + values[n / 2],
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
pub fn detect<P: Pixel>(frame: &Frame<'_, P>, config: &DetectorConfig) -> Detection {
    measure(frame, frame.argmax(), config.window_radius, config)
}

/// The photometry of the spot whose brightest pixel is `(ax, ay)`, of value `peak`, in the
/// square window of half size `radius` (at least 1) around it: what [`detect`] reports of the
/// frame's brightest pixel, and [`candidates`] of each candidate's.
#[inline]
pub(crate) fn measure<P: Pixel>(
    frame: &Frame<'_, P>,
    (ax, ay, peak): (usize, usize, P),
    radius: usize,
    config: &DetectorConfig,
) -> Detection {
    let r = radius.max(1);
    let (x0, x1) = (
        ax.saturating_sub(r),
        ax.saturating_add(r).min(frame.width - 1),
    );
    let (y0, y1) = (
        ay.saturating_sub(r),
        ay.saturating_add(r).min(frame.height - 1),
    );

    // Background from the window's border ring: median and MAD in raw units, then 8-bit units.
    let ring = Ring {
        frame,
        x: (x0, x1),
        y: (y0, y1),
    };
    let (twice_background, twice_mad) = P::ring_statistics(&ring);
    let to_8bit = P::TO_8BIT;
    let background = 0.5 * f64::from(twice_background) * to_8bit;
    let background_sigma = (1.4826 * 0.5 * f64::from(twice_mad)).max(0.5) * to_8bit;

    let saturation = P::from_8bit(config.saturation_level);
    let cut = background + 3.0 * background_sigma;
    let (mut sw, mut su, mut sv, mut flux, mut saturated) = (0.0, 0.0, 0.0, 0.0, 0u32);
    let mut pixels = 0usize;
    for y in y0..=y1 {
        for (x, v) in (x0..=x1).zip(frame.row(y)[x0..=x1].iter().copied()) {
            let level = f64::from(v.into()) * to_8bit;
            let above = level - background;
            flux += above;
            pixels += 1;
            if v >= saturation {
                saturated += 1;
            }
            if level > cut {
                sw += above;
                su += above * x as f64;
                sv += above * y as f64;
            }
        }
    }
    let peak = f64::from(peak.into()) * to_8bit;
    let peak_above = peak - background;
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
    benchmark_image(width, height, &[(401.3, 233.7, 150.0)])
}

/// [`benchmark_frame`]'s noise with `count` spots of 40–230 gray (σ 1.2 px) on a regular grid,
/// none touching another: the input of the candidate search's speed figure.
pub fn benchmark_scene(width: usize, height: usize, count: usize) -> Vec<u8> {
    let columns = (count as f64).sqrt().ceil().max(1.0) as usize;
    let rows = count.div_ceil(columns).max(1);
    let spots: Vec<(f64, f64, f64)> = (0..count)
        .map(|i| {
            let (c, r) = (i % columns, i / columns);
            (
                (c as f64 + 0.5) * width as f64 / columns as f64 + 0.3,
                (r as f64 + 0.5) * height as f64 / rows as f64 + 0.6,
                40.0 + 190.0 * i as f64 / count.max(2).saturating_sub(1) as f64,
            )
        })
        .collect();
    benchmark_image(width, height, &spots)
}

/// Uniform noise of 10–14 gray (xorshift, fixed seed) with Gaussian spots `(u, v, amplitude)`.
fn benchmark_image(width: usize, height: usize, spots: &[(f64, f64, f64)]) -> Vec<u8> {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    (0..width * height)
        .map(|i| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let (x, y) = ((i % width) as f64, (i / width) as f64);
            let light: f64 = spots
                .iter()
                .map(|(u, v, a)| a * (-((x - u).powi(2) + (y - v).powi(2)) / 2.88).exp())
                .sum();
            (10.0 + light + (state % 5) as f64).min(255.0) as u8
        })
        .collect()
}

#[cfg(test)]
mod tests;

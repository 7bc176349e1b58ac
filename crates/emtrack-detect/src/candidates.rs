//! Every candidate spot of a frame, not only the brightest: a lamp, a lit window or a glint
//! brighter than the emitter no longer hides it, and an extended glare (the sun or its
//! reflection) is told from a point by its shape.
//!
//! 1. **Background** of the whole frame from a sparse grid (every `background_step`-th pixel
//!    of every `background_step`-th row: 4 800 pixels of a 640×480 frame at step 8): its median
//!    and MAD, as the single-spot detector measures a window's border ([`Pixel::statistics`]).
//! 2. **One pass** over the rows finds the runs of pixels above the segmentation threshold,
//!    background + max(`min_peak_above_background`, `min_peak_sigmas` σ): a 32-pixel chunk
//!    whose (vectorized) maximum is at or below it is skipped whole, so a dark frame is read at
//!    about memory speed. A run touching a run of the row above (8-connected) joins its
//!    component; two components a run bridges are merged (union–find over labels); each
//!    component sums its area, its intensity moments, its peak and its saturated pixels.
//! 3. **Photometry**: the components, brightest peak first, are measured with the single-spot
//!    photometry ([`crate::detect`]'s window around the peak, grown to hold the component with
//!    its border ring outside it, up to [`MAX_WINDOW_RADIUS`]), up to `max_candidates`; the
//!    others are counted, never dropped unsaid. An isolated spot that fits the configured
//!    window gets exactly what `detect` reports for it; a larger one is measured on a larger
//!    window than `detect`'s, whose border would lie on the spot's own wings.
//!
//! All buffers live in [`CandidateDetector`] and are reused: after the first frames, no
//! allocation per frame.

use serde::{Deserialize, Serialize};

use crate::{Detection, DetectorConfig, Frame, Pixel, fold_max, measure};

/// The most candidates one frame may report: the capacity of the candidates message.
pub const MAX_CANDIDATES: usize = 64;

/// The largest half size of a candidate's photometry window (81×81 px): a glare larger than
/// that is measured on the window around its peak, which lies inside the glare, and is told
/// by its area and its flags, not by its photometry.
pub const MAX_WINDOW_RADIUS: usize = 40;

/// Pixels per chunk skipped whole when its maximum is below the threshold.
const CHUNK: usize = 32;

/// Settings of the candidate search (beside the photometry's [`DetectorConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CandidateConfig {
    /// At most this many candidates are measured and reported, brightest peak first
    /// (1 ..= [`MAX_CANDIDATES`]); the others are counted.
    pub max_candidates: usize,
    /// A component with more pixels above the threshold than this is `extended` (a glare, a
    /// lit window), not a point source. A point spot of σ 1.2 px peaking 150 gray above the
    /// background has about 25.
    pub max_point_area: u32,
    /// The background grid's spacing, pixels (1 ..= 64).
    pub background_step: usize,
    /// Components the pass can hold per frame (labels); the runs of any further ones are
    /// counted in [`Candidates::runs_unlabelled`]. Bounds the work and the memory on a frame
    /// of noise.
    pub max_components: usize,
    /// Rectangles `[x0, y0, x1, y1]` (pixels, inclusive) left out: the vehicle's own body in
    /// view, a part of the lens known to flare ([`CandidateConfig::mask`]).
    pub mask: Vec<[usize; 4]>,
}

impl Default for CandidateConfig {
    fn default() -> Self {
        Self {
            max_candidates: 32,
            max_point_area: 64,
            background_step: 8,
            max_components: 4096,
            mask: Vec::new(),
        }
    }
}

impl CandidateConfig {
    /// The configuration, or what is wrong with it (the key and why).
    pub fn validated(self) -> Result<Self, String> {
        if !(1..=MAX_CANDIDATES).contains(&self.max_candidates) {
            return Err(format!(
                "max_candidates = {}: must be 1 ..= {MAX_CANDIDATES} (the candidates message's capacity)",
                self.max_candidates
            ));
        }
        if !(1..=64).contains(&self.background_step) {
            return Err(format!(
                "background_step = {}: must be 1 ..= 64",
                self.background_step
            ));
        }
        if self.max_components < self.max_candidates {
            return Err(format!(
                "max_components = {}: must be at least max_candidates ({})",
                self.max_components, self.max_candidates
            ));
        }
        if let Some(r) = self.mask.iter().find(|r| r[0] > r[2] || r[1] > r[3]) {
            return Err(format!("mask {r:?}: not a rectangle [x0, y0, x1, y1]"));
        }
        Ok(self)
    }

    /// The mask of `mask`'s rectangles for frames of `width × height` (none without
    /// rectangles), or the rectangle that does not lie inside such a frame.
    pub fn mask(&self, width: usize, height: usize) -> Result<Option<Mask>, String> {
        if let Some(r) = self.mask.iter().find(|r| r[2] >= width || r[3] >= height) {
            return Err(format!("mask {r:?}: not inside the {width}×{height} frame"));
        }
        let rects: Vec<_> = self.mask.iter().map(|r| (r[0], r[1], r[2], r[3])).collect();
        Ok((!rects.is_empty()).then(|| Mask::rectangles(width, height, &rects)))
    }
}

/// Pixels the search leaves out: the vehicle's own body in view, a part of the lens known to
/// flare. `true` = left out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    width: usize,
    height: usize,
    excluded: Vec<bool>,
}

impl Mask {
    /// A mask of `width × height` pixels, row-major, `true` where a pixel is left out.
    pub fn new(width: usize, height: usize, excluded: Vec<bool>) -> Result<Self, String> {
        if excluded.len() != width * height {
            return Err(format!(
                "a {width}×{height} mask needs {} pixels, it has {}",
                width * height,
                excluded.len()
            ));
        }
        Ok(Self {
            width,
            height,
            excluded,
        })
    }

    /// A mask leaving out the rectangles `(x0, y0, x1, y1)` (inclusive, clipped to the frame).
    pub fn rectangles(width: usize, height: usize, rects: &[(usize, usize, usize, usize)]) -> Self {
        let mut excluded = vec![false; width * height];
        for &(x0, y0, x1, y1) in rects {
            for y in y0..=y1.min(height.saturating_sub(1)) {
                for x in x0..=x1.min(width.saturating_sub(1)) {
                    excluded[y * width + x] = true;
                }
            }
        }
        Self {
            width,
            height,
            excluded,
        }
    }

    /// Its size `(width, height)`, pixels.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    fn excludes(&self, x: usize, y: usize) -> bool {
        self.excluded[y * self.width + x]
    }
}

/// The shape of a candidate's component: the pixels above the segmentation threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    /// Pixels above the threshold.
    pub area: u32,
    /// Intensity-weighted centroid of those pixels `(u, v)`, pixels.
    pub centroid: (f64, f64),
    /// Their intensity-weighted second central moments `(uu, vv, uv)`, px²: about σ² of the
    /// spot's profile for a point source; large for a glare.
    pub moments: (f64, f64, f64),
    /// Bounding box `(x0, y0, x1, y1)`, inclusive.
    pub bbox: (usize, usize, usize, usize),
    /// Of its pixels, at the saturation level.
    pub saturated: u32,
    /// More pixels than `max_point_area`: not a point source.
    pub extended: bool,
}

/// One candidate: its photometry (what a measurement carries) and its shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    /// The single-spot photometry around its brightest pixel.
    pub detection: Detection,
    /// Its component's shape.
    pub shape: Shape,
}

/// What one frame shows: every candidate up to the capacity, and what was left out, counted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Candidates {
    /// The candidates, brightest peak first (ties: first in row-major order).
    pub list: Vec<Candidate>,
    /// Components found beyond `max_candidates`: not measured, counted.
    pub beyond_capacity: u32,
    /// Components whose peak lies in the photometry window of a brighter candidate: the same
    /// spot broken into pieces by noise (a faint one), or a light that touches a brighter one.
    /// Their light is in that candidate's photometry; listed, they would be measured on the
    /// same pixels again (the same centroid twice). Counted, not listed.
    pub merged: u32,
    /// Runs above the threshold found once `max_components` were labelled: counted.
    pub runs_unlabelled: u32,
    /// Pixels above the threshold that the mask left out.
    pub masked_pixels: u32,
    /// The frame's background level and noise σ (8-bit units), from the grid.
    pub background: f64,
    /// See `background`.
    pub background_sigma: f64,
    /// No spot can stand out: the background is so high that the threshold is beyond the
    /// pixel range (the sun in the lens, a frame all white).
    pub blinded: bool,
}

/// A horizontal run of pixels above the threshold in one row.
#[derive(Debug, Clone, Copy)]
struct Run {
    x0: usize,
    x1: usize,
    label: u32,
}

/// What a component sums while the pass runs.
#[derive(Debug, Clone, Copy, Default)]
struct Blob {
    area: u32,
    saturated: u32,
    /// Σw, Σw·x, Σw·y, Σw·x², Σw·y², Σw·x·y with w the level above the background.
    sums: [f64; 6],
    /// Peak (raw units) and where: first in row-major order.
    peak: u32,
    peak_at: (usize, usize),
    bbox: (usize, usize, usize, usize),
}

impl Blob {
    fn merge(&mut self, o: &Blob) {
        self.area += o.area;
        self.saturated += o.saturated;
        for (a, b) in self.sums.iter_mut().zip(o.sums) {
            *a += b;
        }
        let first = |p: (usize, usize)| (p.1, p.0);
        if o.peak > self.peak || (o.peak == self.peak && first(o.peak_at) < first(self.peak_at)) {
            (self.peak, self.peak_at) = (o.peak, o.peak_at);
        }
        self.bbox = (
            self.bbox.0.min(o.bbox.0),
            self.bbox.1.min(o.bbox.1),
            self.bbox.2.max(o.bbox.2),
            self.bbox.3.max(o.bbox.3),
        );
    }
}

/// The candidate search with its buffers, reused from frame to frame.
#[derive(Debug, Default)]
pub struct CandidateDetector {
    config: CandidateConfig,
    parent: Vec<u32>,
    blobs: Vec<Blob>,
    above: Vec<Run>,
    current: Vec<Run>,
    roots: Vec<u32>,
    /// Photometry windows `(x, y, radius)` of the candidates listed so far in this frame.
    windows: Vec<(usize, usize, usize)>,
}

impl CandidateDetector {
    /// A search with `config` (checked).
    pub fn new(config: CandidateConfig) -> Result<Self, String> {
        Ok(Self {
            config: config.validated()?,
            ..Self::default()
        })
    }

    /// The search's settings.
    pub fn config(&self) -> &CandidateConfig {
        &self.config
    }

    /// The areas of every component of the last frame, sorted: the labelling, before the
    /// capacity and the merging choose what is listed.
    #[cfg(test)]
    fn component_areas(&self) -> Vec<u32> {
        let mut areas: Vec<u32> = self
            .roots
            .iter()
            .map(|l| self.blobs[*l as usize].area)
            .collect();
        areas.sort_unstable();
        areas
    }

    /// Every candidate of `frame` into `out` (its list cleared first), with the photometry of
    /// `detector`; pixels `mask` excludes are left out (a mask of another size than the frame
    /// is an error: the caller checks it once, when it learns the frame size).
    pub fn find<P: Pixel>(
        &mut self,
        frame: &Frame<'_, P>,
        detector: &DetectorConfig,
        mask: Option<&Mask>,
        out: &mut Candidates,
    ) -> Result<(), String> {
        if let Some(m) = mask
            && (m.width, m.height) != (frame.width(), frame.height())
        {
            return Err(format!(
                "the mask is {}×{}, the frame {}×{}",
                m.width,
                m.height,
                frame.width(),
                frame.height()
            ));
        }
        out.list.clear();
        (
            out.beyond_capacity,
            out.merged,
            out.runs_unlabelled,
            out.masked_pixels,
        ) = (0, 0, 0, 0);
        let (background, sigma) = grid_background(frame, self.config.background_step);
        (out.background, out.background_sigma) = (background, sigma);
        let level = background
            + detector
                .min_peak_above_background
                .max(detector.min_peak_sigmas * sigma);
        // In raw units: a pixel is above when its value exceeds `threshold`.
        let threshold = (level / P::TO_8BIT).floor();
        out.blinded = threshold >= f64::from(P::MAX.into());
        if out.blinded {
            return Ok(());
        }
        self.label(
            frame,
            threshold as u32,
            background / P::TO_8BIT,
            detector,
            mask,
            out,
        );
        self.measure_all(frame, detector, out);
        Ok(())
    }

    /// The pass: runs, components and their sums.
    fn label<P: Pixel>(
        &mut self,
        frame: &Frame<'_, P>,
        threshold: u32,
        background_raw: f64,
        detector: &DetectorConfig,
        mask: Option<&Mask>,
        out: &mut Candidates,
    ) {
        self.parent.clear();
        self.blobs.clear();
        self.above.clear();
        let saturation: u32 = P::from_8bit(detector.saturation_level).into();
        for y in 0..frame.height() {
            let row = frame.row(y);
            self.current.clear();
            // Most rows of a frame hold no spot: one vectorized max over the row says so, and
            // no run of the row above continues through it.
            if fold_max(row).into() <= threshold {
                self.above.clear();
                continue;
            }
            let mut x = 0;
            while x < row.len() {
                if x % CHUNK == 0
                    && x + CHUNK <= row.len()
                    && fold_max(&row[x..x + CHUNK]).into() <= threshold
                {
                    x += CHUNK;
                    continue;
                }
                let inside =
                    |x: usize| row[x].into() > threshold && !mask.is_some_and(|m| m.excludes(x, y));
                if !inside(x) {
                    if row[x].into() > threshold {
                        out.masked_pixels += 1;
                    }
                    x += 1;
                    continue;
                }
                let x0 = x;
                while x < row.len() && inside(x) {
                    x += 1;
                }
                self.current.push(Run {
                    x0,
                    x1: x - 1,
                    label: u32::MAX,
                });
            }
            self.join_row(row, y, background_raw, saturation, out);
            std::mem::swap(&mut self.above, &mut self.current);
        }
    }

    /// Labels this row's runs against the row above's and adds their pixels to their
    /// components.
    fn join_row<P: Pixel>(
        &mut self,
        row: &[P],
        y: usize,
        background_raw: f64,
        saturation: u32,
        out: &mut Candidates,
    ) {
        let mut first = 0;
        for i in 0..self.current.len() {
            let Run { x0, x1, .. } = self.current[i];
            // The runs above end in order: skip those that end before this one can touch.
            while first < self.above.len() && self.above[first].x1 + 1 < x0 {
                first += 1;
            }
            let mut label = None;
            let mut k = first;
            while k < self.above.len() && self.above[k].x0 <= x1 + 1 {
                let other = self.above[k].label;
                if other != u32::MAX {
                    label = Some(match label {
                        None => self.find_root(other),
                        Some(l) => self.union(l, other),
                    });
                }
                k += 1;
            }
            let label = match label {
                Some(l) => l,
                None if self.blobs.len() < self.config.max_components => {
                    let l = self.blobs.len() as u32;
                    self.parent.push(l);
                    self.blobs.push(Blob {
                        bbox: (x0, y, x1, y),
                        ..Blob::default()
                    });
                    l
                }
                None => {
                    out.runs_unlabelled += 1;
                    continue;
                }
            };
            self.current[i].label = label;
            let blob = &mut self.blobs[label as usize];
            blob.bbox = (
                blob.bbox.0.min(x0),
                blob.bbox.1.min(y),
                blob.bbox.2.max(x1),
                blob.bbox.3.max(y),
            );
            let yf = y as f64;
            for (x, v) in (x0..=x1).zip(&row[x0..=x1]) {
                let v: u32 = (*v).into();
                let w = f64::from(v) - background_raw;
                let xf = x as f64;
                let s = &mut blob.sums;
                s[0] += w;
                s[1] += w * xf;
                s[2] += w * yf;
                s[3] += w * xf * xf;
                s[4] += w * yf * yf;
                s[5] += w * xf * yf;
                blob.area += 1;
                if v >= saturation {
                    blob.saturated += 1;
                }
                // Rows come in order and x rises: strictly greater keeps the first.
                if v > blob.peak || blob.area == 1 {
                    (blob.peak, blob.peak_at) = (v, (x, y));
                }
            }
        }
    }

    /// The root of `label`'s component, halving the path on the way.
    fn find_root(&mut self, mut label: u32) -> u32 {
        while self.parent[label as usize] != label {
            let up = self.parent[self.parent[label as usize] as usize];
            self.parent[label as usize] = up;
            label = up;
        }
        label
    }

    /// Merges the components of roots-or-labels `a` and `b`; the surviving root.
    fn union(&mut self, a: u32, b: u32) -> u32 {
        let (a, b) = (self.find_root(a), self.find_root(b));
        if a == b {
            return a;
        }
        // The older label survives: its blob absorbs the younger.
        let (keep, gone) = if a < b { (a, b) } else { (b, a) };
        self.parent[gone as usize] = keep;
        let absorbed = self.blobs[gone as usize];
        self.blobs[keep as usize].merge(&absorbed);
        keep
    }

    /// The photometry of the brightest components, in order; the rest counted.
    fn measure_all<P: Pixel>(
        &mut self,
        frame: &Frame<'_, P>,
        detector: &DetectorConfig,
        out: &mut Candidates,
    ) {
        self.roots.clear();
        for l in 0..self.blobs.len() as u32 {
            if self.parent[l as usize] == l {
                self.roots.push(l);
            }
        }
        let blobs = &self.blobs;
        let key = |l: &u32| {
            let b = &blobs[*l as usize];
            (std::cmp::Reverse(b.peak), b.peak_at.1, b.peak_at.0)
        };
        self.roots.sort_unstable_by_key(key);
        self.windows.clear();
        for &l in &self.roots {
            let b = &blobs[l as usize];
            let (x0, y0, x1, y1) = b.bbox;
            let (px, py) = b.peak_at;
            if self
                .windows
                .iter()
                .any(|&(x, y, r)| px.abs_diff(x) <= r && py.abs_diff(y) <= r)
            {
                out.merged += 1;
                continue;
            }
            if out.list.len() == self.config.max_candidates {
                out.beyond_capacity += 1;
                continue;
            }
            // The window around the peak holds the whole component, its border ring just
            // outside it (the background is measured there), and is never smaller than the
            // configured one: a spot that fits gets exactly `detect`'s photometry.
            let reach = (px - x0).max(x1 - px).max(py - y0).max(y1 - py);
            let radius = detector.window_radius.max(reach + 1).min(MAX_WINDOW_RADIUS);
            self.windows.push((px, py, radius));
            let detection = measure(frame, (px, py, frame.row(py)[px]), radius, detector);
            let [sw, sx, sy, sxx, syy, sxy] = b.sums;
            let (u, v) = (sx / sw, sy / sw);
            out.list.push(Candidate {
                detection,
                shape: Shape {
                    area: b.area,
                    centroid: (u, v),
                    moments: (sxx / sw - u * u, syy / sw - v * v, sxy / sw - u * v),
                    bbox: b.bbox,
                    saturated: b.saturated,
                    extended: b.area > self.config.max_point_area,
                },
            });
        }
    }
}

/// The frame's background level and noise σ (8-bit units) from every `step`-th pixel of every
/// `step`-th row: median, and MAD × 1.4826 (at least 0.5 for quantization), as a window's ring.
fn grid_background<P: Pixel>(frame: &Frame<'_, P>, step: usize) -> (f64, f64) {
    let (twice_median, twice_mad) = P::grid_statistics(frame, step);
    let to_8bit = P::TO_8BIT;
    (
        0.5 * f64::from(twice_median) * to_8bit,
        (1.4826 * 0.5 * f64::from(twice_mad)).max(0.5) * to_8bit,
    )
}

#[cfg(test)]
mod tests;

//! Small pictures of the frames for people watching remotely: a crop around the flare or a
//! thumbnail of the whole frame, at a low rate. Cut here because the detector already holds
//! every frame in place and knows where the flare is; another subscriber on the frame service
//! would cost 6 frames of shared memory for a picture a second. The gateway forwards them.

use emtrack_msgs::{FrameHeader, ImagePatch, Measurement, PATCH_SIDE, VERSION, patch_kind};
use serde::Deserialize;

/// What is cut.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatchKind {
    /// `side × side` pixels at full resolution, centred on the latest detection (the frame's
    /// centre before the first one).
    Crop,
    /// The whole frame, block-averaged by the smallest integer factor that fits `side`.
    Thumbnail,
}

/// The `[patch]` table of the detector's configuration.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatchConfig {
    /// Crop or thumbnail.
    #[serde(default = "default_kind")]
    pub kind: PatchKind,
    /// Patches per second of frame time (by the frames' stamps, so a replay at any speed
    /// cuts the same ones).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Largest side, pixels: 8 to [`PATCH_SIDE`].
    #[serde(default = "default_side")]
    pub side: u32,
}

fn default_kind() -> PatchKind {
    PatchKind::Crop
}
fn default_rate() -> f64 {
    2.0
}
fn default_side() -> u32 {
    PATCH_SIDE as u32
}

impl PatchConfig {
    /// Refuses a rate that is not positive and finite and a side outside 8..=64.
    pub fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.rate_hz.is_finite() && self.rate_hz > 0.0,
            "`patch.rate_hz` must be > 0, got {}",
            self.rate_hz
        );
        anyhow::ensure!(
            (8..=PATCH_SIDE as u32).contains(&self.side),
            "`patch.side` must be 8 to {PATCH_SIDE}, got {}",
            self.side
        );
        Ok(())
    }
}

/// Decides which frames get a patch and cuts it.
#[derive(Debug, Clone)]
pub struct PatchCutter {
    config: PatchConfig,
    period_ns: u64,
    /// Stamp from which the next patch is due.
    due_ns: Option<u64>,
    /// The latest detected flare, `[u, v]`.
    flare: Option<[f64; 2]>,
}

impl PatchCutter {
    /// A cutter for a checked `config`.
    pub fn new(config: PatchConfig) -> Self {
        Self {
            config,
            period_ns: (1e9 / config.rate_hz).round().max(1.0) as u64,
            due_ns: None,
            flare: None,
        }
    }

    /// The patch of an accepted frame (header and payload already checked by the detector)
    /// and its measurement, when one is due.
    pub fn cut(&mut self, h: &FrameHeader, pixels: &[u8], m: &Measurement) -> Option<ImagePatch> {
        if m.has(emtrack_msgs::measurement_flags::DETECTED) {
            self.flare = Some(m.pixel);
        }
        if self.due_ns.is_some_and(|due| h.stamp_ns < due) {
            return None;
        }
        let frame = Pixels::new(h, pixels)?;
        self.due_ns = Some(h.stamp_ns.saturating_add(self.period_ns));
        let side = self.config.side;
        let mut patch = ImagePatch {
            version: VERSION,
            kind: 0,
            frame_seq: h.seq,
            stamp_ns: h.stamp_ns,
            pixel_format: h.pixel_format,
            width: 0,
            height: 0,
            origin: [0, 0],
            scale: 1,
            pixels: [0; PATCH_SIDE * PATCH_SIDE],
        };
        match self.config.kind {
            PatchKind::Crop => {
                let (w, ht) = (side.min(h.width), side.min(h.height));
                let centre = self
                    .flare
                    .unwrap_or([f64::from(h.width) / 2.0, f64::from(h.height) / 2.0]);
                // The window's corner, clamped so the window stays inside the frame.
                let corner = |c: f64, len: u32, full: u32| {
                    let start = (c.round() - f64::from(len / 2)).max(0.0) as u32;
                    start.min(full - len)
                };
                let (u0, v0) = (
                    corner(centre[0], w, h.width),
                    corner(centre[1], ht, h.height),
                );
                for y in 0..ht {
                    for x in 0..w {
                        patch.pixels[(y * w + x) as usize] = frame.at(u0 + x, v0 + y);
                    }
                }
                patch.kind = patch_kind::CROP;
                (patch.width, patch.height, patch.origin) = (w, ht, [u0, v0]);
            }
            PatchKind::Thumbnail => {
                let scale = h.width.max(h.height).div_ceil(side).max(1);
                let (w, ht) = (h.width / scale, h.height / scale);
                let area = u64::from(scale) * u64::from(scale);
                for y in 0..ht {
                    for x in 0..w {
                        let mut sum = 0u64;
                        for dy in 0..scale {
                            for dx in 0..scale {
                                sum += u64::from(frame.at(x * scale + dx, y * scale + dy));
                            }
                        }
                        // Rounded mean of the block: at most the block's largest value.
                        patch.pixels[(y * w + x) as usize] = ((sum + area / 2) / area) as u16;
                    }
                }
                patch.kind = patch_kind::THUMBNAIL;
                (patch.width, patch.height, patch.scale) = (w, ht, scale);
            }
        }
        Some(patch)
    }
}

/// A checked frame's pixel values, read in place.
struct Pixels<'a> {
    bytes: &'a [u8],
    stride: usize,
    wide: bool,
}

impl<'a> Pixels<'a> {
    /// `None` for a format the cutter does not read or a payload shorter than the header says
    /// (the detector refuses those frames before they get here).
    fn new(h: &FrameHeader, bytes: &'a [u8]) -> Option<Self> {
        let wide = match h.pixel_format {
            emtrack_msgs::pixel_format::MONO8 => false,
            emtrack_msgs::pixel_format::MONO16 => true,
            _ => return None,
        };
        let bpp = if wide { 2 } else { 1 };
        let (w, ht, stride) = (h.width as usize, h.height as usize, h.stride as usize);
        (w > 0 && ht > 0 && stride >= w * bpp && stride * (ht - 1) + w * bpp <= bytes.len())
            .then_some(Self {
                bytes,
                stride,
                wide,
            })
    }

    fn at(&self, u: u32, v: u32) -> u16 {
        let row = v as usize * self.stride;
        if self.wide {
            let i = row + 2 * u as usize;
            u16::from_le_bytes([self.bytes[i], self.bytes[i + 1]])
        } else {
            u16::from(self.bytes[row + u as usize])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::{measurement_flags, pixel_format};

    fn header(seq: u64, stamp_ns: u64, format: u32, width: u32, height: u32) -> FrameHeader {
        let bpp = if format == pixel_format::MONO16 { 2 } else { 1 };
        FrameHeader {
            version: VERSION,
            pixel_format: format,
            seq,
            stamp_ns,
            width,
            height,
            stride: width * bpp,
            exposure_us: 0,
            publish_ns: 0,
        }
    }

    fn detected_at(u: f64, v: f64) -> Measurement {
        Measurement {
            flags: measurement_flags::DETECTED,
            pixel: [u, v],
            ..Measurement::undetected(0, 0)
        }
    }

    /// A mono8 frame whose pixel (u, v) is `(u + 3 v) mod 251`.
    fn ramp(width: u32, height: u32) -> Vec<u8> {
        (0..height)
            .flat_map(|v| (0..width).map(move |u| ((u + 3 * v) % 251) as u8))
            .collect()
    }

    fn config(kind: PatchKind, side: u32) -> PatchConfig {
        PatchConfig {
            kind,
            rate_hz: 2.0,
            side,
        }
    }

    #[test]
    fn a_crop_is_the_window_around_the_flare_clamped_into_the_frame() {
        let (w, h) = (100, 80);
        let pixels = ramp(w, h);
        let mut cutter = PatchCutter::new(config(PatchKind::Crop, 16));
        let p = cutter
            .cut(
                &header(0, 0, pixel_format::MONO8, w, h),
                &pixels,
                &detected_at(40.2, 30.7),
            )
            .expect("first frame gets a patch");
        assert_eq!(
            (p.kind, p.width, p.height, p.scale),
            (patch_kind::CROP, 16, 16, 1)
        );
        assert_eq!(p.origin, [32, 23]);
        for (i, &value) in p.values().iter().enumerate() {
            let (x, y) = (i as u32 % 16, i as u32 / 16);
            assert_eq!(u32::from(value), (32 + x + 3 * (23 + y)) % 251);
        }
        // A flare in the corner: the window stays inside the frame.
        let mut cutter = PatchCutter::new(config(PatchKind::Crop, 16));
        let p = cutter
            .cut(
                &header(0, 0, pixel_format::MONO8, w, h),
                &pixels,
                &detected_at(99.0, 79.0),
            )
            .expect("patch");
        assert_eq!(p.origin, [84, 64]);
        assert_eq!(
            u32::from(*p.values().last().expect("pixels")),
            (99 + 3 * 79) % 251
        );
    }

    #[test]
    fn the_rate_is_kept_by_frame_stamps_and_an_undetected_frame_keeps_the_last_flare() {
        let (w, h) = (64, 48);
        let pixels = ramp(w, h);
        let mut cutter = PatchCutter::new(config(PatchKind::Crop, 8));
        let ms = 1_000_000u64;
        let cut = |c: &mut PatchCutter, seq: u64, m: &Measurement| {
            c.cut(
                &header(seq, seq * 20 * ms, pixel_format::MONO8, w, h),
                &pixels,
                m,
            )
        };
        // 50 Hz frames at 2 Hz: frames 0, 25, 50.
        let mut cut_seqs = Vec::new();
        for seq in 0..60 {
            let m = if seq == 10 {
                detected_at(10.0, 10.0)
            } else {
                Measurement::undetected(seq, 0)
            };
            if let Some(p) = cut(&mut cutter, seq, &m) {
                cut_seqs.push((p.frame_seq, p.origin));
            }
        }
        // Before the detection the frame's centre; after it, the flare it saw last.
        assert_eq!(cut_seqs, vec![(0, [28, 20]), (25, [6, 6]), (50, [6, 6])]);
    }

    #[test]
    fn a_thumbnail_is_the_block_mean_of_the_whole_frame_in_either_depth() {
        let (w, h) = (640u32, 480u32);
        let mut cutter = PatchCutter::new(config(PatchKind::Thumbnail, 64));
        let mono8 = ramp(w, h);
        let p = cutter
            .cut(
                &header(0, 0, pixel_format::MONO8, w, h),
                &mono8,
                &Measurement::undetected(0, 0),
            )
            .expect("patch");
        assert_eq!(
            (p.kind, p.width, p.height, p.scale),
            (patch_kind::THUMBNAIL, 64, 48, 10)
        );
        let mean = |x: u32, y: u32| -> u16 {
            let mut sum = 0u32;
            for dy in 0..10 {
                for dx in 0..10 {
                    sum += (x * 10 + dx + 3 * (y * 10 + dy)) % 251;
                }
            }
            ((sum + 50) / 100) as u16
        };
        assert_eq!(p.values()[0], mean(0, 0));
        assert_eq!(p.values()[64 * 47 + 63], mean(63, 47));
        // MONO16, little-endian, values above 8 bits kept.
        let mono16: Vec<u8> = (0..w * h).flat_map(|_| 4000u16.to_le_bytes()).collect();
        let mut cutter = PatchCutter::new(config(PatchKind::Thumbnail, 64));
        let p = cutter
            .cut(
                &header(0, 0, pixel_format::MONO16, w, h),
                &mono16,
                &Measurement::undetected(0, 0),
            )
            .expect("patch");
        assert_eq!(p.pixel_format, pixel_format::MONO16);
        assert!(p.values().iter().all(|&v| v == 4000));
        assert_eq!(p.values().len(), 64 * 48);
    }

    #[test]
    fn a_short_payload_or_an_unknown_format_gets_no_patch_and_a_bad_config_is_refused() {
        let mut cutter = PatchCutter::new(config(PatchKind::Crop, 16));
        let m = Measurement::undetected(0, 0);
        assert!(
            cutter
                .cut(&header(0, 0, pixel_format::MONO8, 64, 48), &[0; 100], &m)
                .is_none()
        );
        assert!(
            cutter
                .cut(&header(0, 0, 99, 64, 48), &[0; 64 * 48], &m)
                .is_none()
        );
        // Nothing was cut, so the next good frame still gets one.
        assert!(
            cutter
                .cut(
                    &header(1, 0, pixel_format::MONO8, 64, 48),
                    &ramp(64, 48),
                    &m
                )
                .is_some()
        );
        for (rate_hz, side) in [(0.0, 64), (f64::NAN, 64), (2.0, 4), (2.0, 65)] {
            let c = PatchConfig {
                kind: PatchKind::Crop,
                rate_hz,
                side,
            };
            assert!(c.check().is_err(), "{rate_hz} {side}");
        }
        assert!(config(PatchKind::Thumbnail, 64).check().is_ok());
    }
}

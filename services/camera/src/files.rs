//! Replays a recording laid out like an EuRoC MAV dataset camera folder:
//!
//! ```text
//! <dir>/cam0/data.csv       #timestamp [ns],filename      (one line per frame)
//! <dir>/cam0/data/<file>    8-bit grayscale PNG or binary PGM (P5), all of the camera's size
//! <dir>/pose.csv            #timestamp [ns],px,py,pz,qw,qx,qy,qz[,...]   camera optical frame
//!                           in the world (EuRoC's ground-truth column order; extra columns ignored)
//! ```
//!
//! Frames and poses are emitted in stamp order, paced in real time (scaled by `rate`) from the
//! first stamp, with their recorded stamps. Lossy formats are refused by design: they destroy the
//! photometric linearity the strength measurement relies on.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use emtrack_msgs::{SensorPose, VERSION};
use serde::Deserialize;

use crate::{FrameSource, SourceOutput, mono8_header};

/// Settings of the file source.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilesConfig {
    /// Recording directory.
    pub dir: PathBuf,
    /// Frame list, relative to `dir`.
    #[serde(default = "default_frames_csv")]
    pub frames_csv: PathBuf,
    /// Directory of the frame files, relative to `dir`.
    #[serde(default = "default_frames_dir")]
    pub frames_dir: PathBuf,
    /// Pose list, relative to `dir`.
    #[serde(default = "default_poses_csv")]
    pub poses_csv: PathBuf,
    /// Replay speed (1 = real time).
    #[serde(default = "one")]
    pub rate: f64,
    /// Exposure to put in the headers, µs.
    #[serde(default)]
    pub exposure_us: u32,
}

fn default_frames_csv() -> PathBuf {
    "cam0/data.csv".into()
}
fn default_frames_dir() -> PathBuf {
    "cam0/data".into()
}
fn default_poses_csv() -> PathBuf {
    "pose.csv".into()
}
fn one() -> f64 {
    1.0
}

enum Item {
    Pose(SensorPose),
    Frame { stamp_ns: u64, file: PathBuf },
}

/// A loaded recording being replayed.
pub struct FilesSource {
    width: u32,
    height: u32,
    exposure_us: u32,
    rate: f64,
    items: Vec<(u64, Item)>,
    next: usize,
    start: Option<(u64, u64)>,
    unreadable: u64,
    pixels: Vec<u8>,
}

fn csv_lines(path: &Path) -> Result<Vec<(usize, Vec<String>)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l.split(',').map(|f| f.trim().to_owned()).collect()))
        .collect())
}

impl FilesSource {
    /// Reads both lists (frames are decoded when replayed).
    pub fn open(config: &FilesConfig, width: u32, height: u32) -> Result<Self> {
        if !(config.rate.is_finite() && config.rate > 0.0) {
            bail!("files: rate must be > 0, got {}", config.rate);
        }
        let mut items = Vec::new();
        let frames_csv = config.dir.join(&config.frames_csv);
        for (line, fields) in csv_lines(&frames_csv)? {
            let (Some(stamp), Some(file)) = (fields.first(), fields.get(1)) else {
                bail!(
                    "{}:{line}: expected `timestamp,filename`",
                    frames_csv.display()
                );
            };
            let stamp_ns: u64 = stamp
                .parse()
                .with_context(|| format!("{}:{line}: timestamp `{stamp}`", frames_csv.display()))?;
            let file = config.dir.join(&config.frames_dir).join(file);
            items.push((stamp_ns, Item::Frame { stamp_ns, file }));
        }
        let poses_csv = config.dir.join(&config.poses_csv);
        for (line, fields) in csv_lines(&poses_csv)? {
            if fields.len() < 8 {
                bail!(
                    "{}:{line}: expected `timestamp,px,py,pz,qw,qx,qy,qz`",
                    poses_csv.display()
                );
            }
            let stamp_ns: u64 = fields[0]
                .parse()
                .with_context(|| format!("{}:{line}: timestamp", poses_csv.display()))?;
            let mut v = [0.0; 7];
            for (k, f) in fields[1..8].iter().enumerate() {
                v[k] = f.parse().with_context(|| {
                    format!("{}:{line}: field {} `{f}`", poses_csv.display(), k + 2)
                })?;
            }
            // Values are passed on as recorded, even if bad: the estimator validates poses.
            items.push((
                stamp_ns,
                Item::Pose(SensorPose {
                    version: VERSION,
                    reserved: 0,
                    seq: 0,
                    stamp_ns,
                    position: [v[0], v[1], v[2]],
                    orientation_wxyz: [v[3], v[4], v[5], v[6]],
                }),
            ));
        }
        if items.is_empty() {
            bail!(
                "files: {} holds no frames and no poses",
                config.dir.display()
            );
        }
        // Stable sort: at equal stamps the pose (listed after the frames) comes after the frame;
        // put poses first so a frame's own pose is already known.
        items.sort_by_key(|(t, item)| (*t, matches!(item, Item::Frame { .. })));
        Ok(Self {
            width,
            height,
            exposure_us: config.exposure_us,
            rate: config.rate,
            items,
            next: 0,
            start: None,
            unreadable: 0,
            pixels: vec![0; width as usize * height as usize],
        })
    }

    fn load(&mut self, file: &Path) -> Result<()> {
        let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
        let (w, h, data) = if bytes.starts_with(b"P5") {
            decode_pgm(&bytes)?
        } else if bytes.starts_with(b"\x89PNG") {
            decode_png(&bytes)?
        } else {
            bail!("{}: neither a PNG nor a binary PGM", file.display());
        };
        if (w, h) != (self.width, self.height) {
            bail!(
                "{}: {w}×{h}, the camera is {}×{}",
                file.display(),
                self.width,
                self.height
            );
        }
        self.pixels.copy_from_slice(&data);
        Ok(())
    }
}

fn decode_png(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>)> {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info()?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf)?;
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Eight {
        bail!(
            "PNG is {:?} {:?}, need 8-bit grayscale",
            info.color_type,
            info.bit_depth
        );
    }
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}

/// Binary PGM (`P5`), maxval ≤ 255, `#` comments in the header.
pub fn decode_pgm(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>)> {
    let mut fields = Vec::new();
    let mut i = 2;
    while fields.len() < 3 {
        while i < bytes.len() && bytes[i].is_ascii_whitespace() {
            i += 1;
        }
        if i < bytes.len() && bytes[i] == b'#' {
            while i < bytes.len() && bytes[i] != b'\n' {
                i += 1;
            }
            continue;
        }
        let start = i;
        while i < bytes.len() && bytes[i].is_ascii_digit() {
            i += 1;
        }
        if start == i {
            bail!("PGM header is malformed");
        }
        fields.push(std::str::from_utf8(&bytes[start..i])?.parse::<u32>()?);
    }
    let (w, h, max) = (fields[0], fields[1], fields[2]);
    if max == 0 || max > 255 {
        bail!("PGM maxval {max}: only 8-bit PGM is read");
    }
    let data = bytes.get(i + 1..).unwrap_or(&[]);
    let n = w as usize * h as usize;
    if data.len() < n {
        bail!("PGM {w}×{h} needs {n} bytes of pixels, has {}", data.len());
    }
    Ok((w, h, data[..n].to_vec()))
}

/// Encodes a binary PGM (the format tests and tools write recordings in).
pub fn encode_pgm(width: u32, height: u32, pixels: &[u8]) -> Vec<u8> {
    let mut out = format!("P5\n{width} {height}\n255\n").into_bytes();
    out.extend_from_slice(pixels);
    out
}

impl FrameSource for FilesSource {
    fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    fn advance(&mut self, now_ns: u64, out: &mut dyn SourceOutput) -> Result<()> {
        let first = self.items.first().map_or(0, |(t, _)| *t);
        let (wall0, rec0) = *self.start.get_or_insert((now_ns, first));
        while self.next < self.items.len() {
            let stamp = self.items[self.next].0;
            let due = wall0 + (stamp.saturating_sub(rec0) as f64 / self.rate) as u64;
            if due > now_ns {
                break;
            }
            self.next += 1;
            match &self.items[self.next - 1].1 {
                Item::Pose(p) => out.pose(*p)?,
                Item::Frame { stamp_ns, file } => {
                    let (stamp_ns, file) = (*stamp_ns, file.clone());
                    if let Err(e) = self.load(&file) {
                        self.unreadable += 1;
                        tracing::warn!("skipping frame: {e:#}");
                        continue;
                    }
                    let header = mono8_header(self.width, self.height, stamp_ns, self.exposure_us);
                    let pixels = &self.pixels;
                    out.frame(header, &mut |buf| buf.copy_from_slice(pixels), None)?;
                }
            }
        }
        Ok(())
    }

    fn finished(&self) -> bool {
        self.next >= self.items.len()
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        vec![("frames_unreadable", self.unreadable)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pgm_round_trips_and_comments_are_skipped() {
        let pixels: Vec<u8> = (0..12).collect();
        let encoded = encode_pgm(4, 3, &pixels);
        assert_eq!(decode_pgm(&encoded).expect("valid"), (4, 3, pixels.clone()));
        let mut commented = b"P5\n# made by a test\n4 3\n255\n".to_vec();
        commented.extend_from_slice(&pixels);
        assert_eq!(decode_pgm(&commented).expect("valid").2, pixels);
        assert!(decode_pgm(b"P5\n4 3\n65535\n").is_err());
        assert!(decode_pgm(b"P5\n4 3\n255\n\x01\x02").is_err());
        assert!(decode_pgm(b"P5\nfour three\n").is_err());
    }
}

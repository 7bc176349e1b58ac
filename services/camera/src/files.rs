//! Replays the frames of a recording laid out like an EuRoC MAV dataset camera folder:
//!
//! ```text
//! <dir>/cam0/data.csv       #timestamp [ns],filename      (one line per frame)
//! <dir>/cam0/data/<file>    8-bit grayscale PNG or binary PGM (P5), all of the camera's size
//! ```
//!
//! The recording's poses are the vehicle process's (`source = "files"` there, reading the pose
//! list): the camera publishes none. The replay is paced by them: the first pose that arrives
//! starts the clock (its recorded stamp is "now"), frames are due in real time (scaled by `rate`)
//! from there with their recorded stamps, and a due frame waits until a pose at or after its
//! stamp has come, so the estimator always holds the two poses that bracket it. A frame the poses
//! never reach (the list ended, the vehicle stopped) goes out `POSE_WAIT_NS` after it was due,
//! counted as `frames_ahead_of_poses`: the estimator then refuses it or extrapolates, by its
//! own limits. Lossy formats are refused by design: they destroy the photometric linearity the
//! strength measurement relies on.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use emtrack_bus::csv::ReplayClock;
use emtrack_msgs::SensorPose;
use serde::Deserialize;

use crate::{FrameSource, PoseRole, SourceOutput, mono8_header};

/// How long (ns of this computer's clock) a due frame waits for a pose at or after its stamp.
pub const POSE_WAIT_NS: u64 = 200_000_000;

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
    /// Replay speed (1 = real time); the vehicle's `files.rate` must be the same.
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
fn one() -> f64 {
    1.0
}

/// A loaded frame list being replayed.
pub struct FilesSource {
    width: u32,
    height: u32,
    exposure_us: u32,
    /// Started by the first pose.
    clock: ReplayClock,
    /// Recorded stamp and file of every frame, in stamp order.
    frames: Vec<(u64, PathBuf)>,
    next: usize,
    /// The first pose's recorded stamp, once one came.
    first_pose_ns: Option<u64>,
    /// The newest pose's recorded stamp.
    latest_pose_ns: u64,
    unreadable: u64,
    ahead_of_poses: u64,
    pixels: Vec<u8>,
}

impl FilesSource {
    /// Reads the frame list (frames are decoded when replayed).
    pub fn open(config: &FilesConfig, width: u32, height: u32) -> Result<Self> {
        let clock = ReplayClock::new(config.rate)?;
        let mut frames = Vec::new();
        let frames_csv = config.dir.join(&config.frames_csv);
        for (line, fields) in emtrack_bus::csv::records(&frames_csv)? {
            let (Some(stamp), Some(file)) = (fields.first(), fields.get(1)) else {
                bail!(
                    "{}:{line}: expected `timestamp,filename`",
                    frames_csv.display()
                );
            };
            let stamp_ns: u64 = stamp
                .parse()
                .with_context(|| format!("{}:{line}: timestamp `{stamp}`", frames_csv.display()))?;
            frames.push((stamp_ns, config.dir.join(&config.frames_dir).join(file)));
        }
        if frames.is_empty() {
            bail!("files: {} lists no frames", frames_csv.display());
        }
        frames.sort_by_key(|(t, _)| *t);
        Ok(Self {
            width,
            height,
            exposure_us: config.exposure_us,
            clock,
            frames,
            next: 0,
            first_pose_ns: None,
            latest_pose_ns: 0,
            unreadable: 0,
            ahead_of_poses: 0,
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
        if let Some(first_pose) = self.first_pose_ns {
            self.clock.start(now_ns, first_pose);
        }
        while let Some((stamp_ns, file)) = self.frames.get(self.next) {
            let stamp_ns = *stamp_ns;
            let Some(due) = self.clock.due(stamp_ns).filter(|due| *due <= now_ns) else {
                break;
            };
            if self.latest_pose_ns < stamp_ns {
                if now_ns < due + POSE_WAIT_NS {
                    break;
                }
                self.ahead_of_poses += 1;
            }
            let file = file.clone();
            self.next += 1;
            if let Err(e) = self.load(&file) {
                self.unreadable += 1;
                tracing::warn!("skipping frame: {e:#}");
                continue;
            }
            let header = mono8_header(self.width, self.height, stamp_ns, self.exposure_us);
            let pixels = &self.pixels;
            out.frame(header, &mut |buf| buf.copy_from_slice(pixels), None)?;
        }
        Ok(())
    }

    fn finished(&self) -> bool {
        self.next >= self.frames.len()
    }

    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.clear();
        out.extend([
            ("frames_unreadable", self.unreadable),
            ("frames_ahead_of_poses", self.ahead_of_poses),
        ]);
    }

    fn poses(&self) -> PoseRole {
        PoseRole::Reads
    }

    fn offer_pose(&mut self, pose: &SensorPose) {
        self.first_pose_ns.get_or_insert(pose.stamp_ns);
        self.latest_pose_ns = self.latest_pose_ns.max(pose.stamp_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::{FrameHeader, Truth};

    /// The stamps of the frames a source sent.
    #[derive(Default)]
    struct Sent(Vec<u64>);

    impl SourceOutput for Sent {
        fn pose(&mut self, _: SensorPose) -> Result<()> {
            panic!("the file source publishes no poses")
        }
        fn frame(
            &mut self,
            header: FrameHeader,
            draw: &mut dyn FnMut(&mut [u8]),
            _: Option<Truth>,
        ) -> Result<()> {
            let mut px = vec![0; 6];
            draw(&mut px);
            assert_eq!(px, [7; 6]);
            self.0.push(header.stamp_ns);
            Ok(())
        }
    }

    fn pose(stamp_ns: u64) -> SensorPose {
        SensorPose::new(stamp_ns, [0.0; 3], [1.0, 0.0, 0.0, 0.0])
    }

    #[test]
    fn frames_start_with_the_first_pose_and_wait_for_one_at_their_stamp() {
        let dir = emtrack_tests::TempDir::new("files");
        std::fs::create_dir_all(dir.path().join("cam0/data")).expect("dirs");
        let mut list = String::from("#timestamp [ns],filename\n");
        for k in 0..3u64 {
            let stamp = 10_000_000_000 + k * 20_000_000;
            std::fs::write(
                dir.path().join(format!("cam0/data/{k}.pgm")),
                encode_pgm(3, 2, &[7; 6]),
            )
            .expect("frame");
            list.push_str(&format!("{stamp},{k}.pgm\n"));
        }
        std::fs::write(dir.path().join("cam0/data.csv"), list).expect("list");
        let config = FilesConfig {
            dir: dir.path().to_owned(),
            frames_csv: default_frames_csv(),
            frames_dir: default_frames_dir(),
            rate: 1.0,
            exposure_us: 0,
        };
        let mut s = FilesSource::open(&config, 3, 2).expect("valid");
        assert_eq!(s.poses(), PoseRole::Reads);
        let mut out = Sent::default();
        // No pose yet: the clock has not started.
        s.advance(1_000, &mut out).expect("ok");
        assert!(out.0.is_empty());
        // The first pose, 5 ms before the first frame, starts it at t = 2 s on this clock.
        let t = 2_000_000_000;
        s.offer_pose(&pose(9_995_000_000));
        s.advance(t, &mut out).expect("ok");
        assert!(out.0.is_empty(), "frame 0 is due 5 ms later");
        // Due, but no pose at its stamp yet: it waits.
        s.advance(t + 5_000_000, &mut out).expect("ok");
        assert!(out.0.is_empty());
        s.offer_pose(&pose(10_000_000_000));
        s.advance(t + 6_000_000, &mut out).expect("ok");
        assert_eq!(out.0, [10_000_000_000]);
        // The poses stop: frame 1 goes out POSE_WAIT_NS after it was due, counted.
        s.advance(t + 25_000_000 + POSE_WAIT_NS - 1, &mut out)
            .expect("ok");
        assert_eq!(out.0.len(), 1);
        s.advance(t + 25_000_000 + POSE_WAIT_NS, &mut out)
            .expect("ok");
        assert_eq!(out.0, [10_000_000_000, 10_020_000_000]);
        // A pose past the last frame releases it at once when due.
        s.offer_pose(&pose(10_100_000_000));
        s.advance(t + 45_000_000 + POSE_WAIT_NS, &mut out)
            .expect("ok");
        assert_eq!(out.0.len(), 3);
        assert!(s.finished());
        assert_eq!(
            crate::listed_counters(&s),
            [("frames_unreadable", 0), ("frames_ahead_of_poses", 1)]
        );
    }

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

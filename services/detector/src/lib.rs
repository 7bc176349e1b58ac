//! The detector process: for every frame on `<ns>/<sensor>/frame`, exactly one `Measurement` on
//! `<ns>/<sensor>/measurement` — a bearing in the camera's optical frame (through the camera
//! model of a ROS camera_info file) and a strength, or `detected = false`, or the reason the
//! frame was refused — so every frame is accounted for downstream.
//!
//! Frames are read in place: the detector runs on the `&[u8]` borrowed from the shared-memory
//! sample, never a copy. It proves it by checking, through `/proc/self/maps`, that the pixels it
//! reads lie in a `/dev/shm` mapping, and counts those frames (`zero_copy_frames`).

#![forbid(unsafe_code)]

pub mod patch;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Result;
use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::{
    BusConfig, FrameReceiver, Names, Qos, Sender, SequenceGaps, StatusReporter, create_node,
    load_camera_info, load_config,
};
use emtrack_core::camera::CameraModel;
use emtrack_detect::{Detection, DetectorConfig, Frame, detect};
use emtrack_msgs::{
    EXPOSURE_AUTO, FrameHeader, ImagePatch, Measurement, VERSION, measurement_flags as mf,
    pixel_format, process_state, reject_reason,
};
use serde::Deserialize;

/// The detector process's configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorServiceConfig {
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// Sensor whose frames are read.
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// ROS camera_info YAML of that camera.
    pub camera_info: PathBuf,
    /// Detection settings.
    #[serde(default)]
    pub detector: DetectorConfig,
    /// Report the process degraded when no frame arrived for this long, ms.
    #[serde(default = "default_deadline")]
    pub frame_deadline_ms: u64,
    /// Low-rate image patches for remote viewers (`<ns>/<sensor>/patch`); none without.
    pub patch: Option<patch::PatchConfig>,
    /// Faults for tests of the accounting; never set in a real configuration.
    #[serde(default)]
    pub test_faults: TestFaults,
}

/// Faults a test injects to prove that the launcher's accounting can fail.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TestFaults {
    /// Every n-th frame received is dropped silently: its sequence number is taken (so no gap
    /// shows) but it is neither counted nor answered, a detector bug the accounting must
    /// catch; 0 never.
    pub skip_uncounted_every: u64,
}

fn default_deadline() -> u64 {
    500
}

/// Counters of the detector, each counted by the detector itself (the launcher reconciles the
/// run from them: `docs/accounting.md`).
#[derive(Debug, Default, Clone, Copy)]
pub struct Counters {
    /// Frames received.
    pub frames: u64,
    /// Measurements published (one per frame received).
    pub measurements: u64,
    /// Of which published while no consumer was subscribed.
    pub measurements_unread: u64,
    /// Measurements with a detection.
    pub detections: u64,
    /// Frames refused, each still answered by a measurement saying why; by reason below.
    pub rejected: u64,
    /// Refused: width, height or stride disagree with the camera model or the payload.
    pub rejected_wrong_size: u64,
    /// Refused: a pixel format the detector does not read.
    pub rejected_unknown_format: u64,
    /// Refused: a header of another layout version.
    pub rejected_wrong_version: u64,
    /// Refused: a stamp not after the previous frame's.
    pub rejected_stamp_backwards: u64,
    /// Frames the camera sent that this detector never received (sequence gaps within one
    /// camera's numbering: its buffer overflowed).
    pub dropped: u64,
    /// `seq + 1` of the last frame received (0: none yet); the launcher's bound on the frames
    /// in flight when this process or the camera is killed.
    pub next_frame_seq: u64,
    /// Frames whose pixels were read in place from a `/dev/shm` mapping.
    pub zero_copy_frames: u64,
    /// Detections whose pixel had no bearing in the camera model.
    pub bearing_failures: u64,
    /// Frames found waiting on the frame deadline, with no notification: a wake-up that was
    /// lost (0 in a healthy run).
    pub received_on_deadline: u64,
    /// MONO16 frames whose payload was not 2-byte aligned in memory, read through a copy.
    pub frames_realigned: u64,
    /// Detections whose strength was flagged invalid because the camera's exposure is not
    /// fixed ([`emtrack_msgs::EXPOSURE_AUTO`]).
    pub strength_auto_exposure: u64,
    /// Image patches published (`[patch]`).
    pub patches: u64,
}

impl Counters {
    /// The counters by name, as published.
    pub fn list(&self) -> [(&'static str, u64); 17] {
        [
            ("frames", self.frames),
            ("measurements", self.measurements),
            ("measurements_unread", self.measurements_unread),
            ("detections", self.detections),
            ("rejected", self.rejected),
            ("rejected_wrong_size", self.rejected_wrong_size),
            ("rejected_unknown_format", self.rejected_unknown_format),
            ("rejected_wrong_version", self.rejected_wrong_version),
            ("rejected_stamp_backwards", self.rejected_stamp_backwards),
            ("dropped", self.dropped),
            ("next_frame_seq", self.next_frame_seq),
            ("zero_copy_frames", self.zero_copy_frames),
            ("bearing_failures", self.bearing_failures),
            ("received_on_deadline", self.received_on_deadline),
            ("frames_realigned", self.frames_realigned),
            ("strength_auto_exposure", self.strength_auto_exposure),
            ("patches", self.patches),
        ]
    }

    fn reject(&mut self, reason: u32) {
        self.rejected += 1;
        match reason {
            reject_reason::WRONG_SIZE => self.rejected_wrong_size += 1,
            reject_reason::UNKNOWN_FORMAT => self.rejected_unknown_format += 1,
            reject_reason::WRONG_VERSION => self.rejected_wrong_version += 1,
            _ => self.rejected_stamp_backwards += 1,
        }
    }
}

/// The per-frame logic, separate from the ports so tests can drive it.
pub struct FrameDetector {
    camera: CameraModel,
    config: DetectorConfig,
    /// `(seq, stamp)` of the last frame received and of the last one accepted.
    last: Option<(u64, u64)>,
    /// The frames the camera sent that never arrived.
    gaps: SequenceGaps,
    shm_range: Option<(usize, usize)>,
    /// A MONO16 frame's pixels, when its payload cannot be read in place as `u16`.
    realigned: Vec<u16>,
    /// Counters so far.
    pub counters: Counters,
}

fn rejected(header: &FrameHeader, reason: u32, missed: u64) -> Measurement {
    Measurement {
        flags: mf::FRAME_REJECTED,
        reject_reason: reason,
        frames_missed_before: missed,
        frame_publish_ns: header.publish_ns,
        ..Measurement::undetected(header.seq, header.stamp_ns)
    }
}

impl FrameDetector {
    /// A detector for `camera`.
    pub fn new(camera: CameraModel, config: DetectorConfig) -> Self {
        Self {
            camera,
            config,
            last: None,
            gaps: SequenceGaps::new(false),
            shm_range: None,
            realigned: Vec::new(),
            counters: Counters::default(),
        }
    }

    /// Counts the frames before the first one received as dropped too: for a detector started
    /// before its camera (the first incarnation, as `emtrack run` starts them), whose camera's
    /// frames from 0 on were all sent to it.
    pub fn counting_from_frame_zero(mut self, yes: bool) -> Self {
        self.gaps = SequenceGaps::new(yes);
        self
    }

    /// The measurement answering one frame (always exactly one), counted as received and
    /// published, with the next measurement `seq` of this detector.
    pub fn measure(&mut self, header: &FrameHeader, pixels: &[u8]) -> Measurement {
        let mut m = self.detect(header, pixels);
        m.seq = self.counters.measurements;
        self.counters.measurements += 1;
        m
    }

    /// The test fault of [`TestFaults::skip_uncounted_every`]: the frame moves the sequence on
    /// as if it had been handled, and nothing counts it.
    pub fn skip_uncounted(&mut self, header: &FrameHeader) {
        self.last = Some((header.seq, header.stamp_ns));
        self.gaps.see(header.seq);
        self.counters.next_frame_seq = self.gaps.next();
    }

    fn detect(&mut self, header: &FrameHeader, pixels: &[u8]) -> Measurement {
        self.counters.frames += 1;
        if self.in_shared_memory(pixels) {
            self.counters.zero_copy_frames += 1;
        }
        let missed = self.gaps.see(header.seq);
        self.counters.dropped = self.gaps.missed();
        self.counters.next_frame_seq = self.gaps.next();
        let reason = self.check(header, pixels.len());
        let detection = (reason == reject_reason::NONE)
            .then(|| self.detect_pixels(header, pixels))
            .flatten();
        let Some(mut d) = detection else {
            let reason = if reason == reject_reason::NONE {
                reject_reason::WRONG_SIZE
            } else {
                reason
            };
            self.counters.reject(reason);
            tracing::warn!(seq = header.seq, reason, ?header, "frame refused");
            // The sequence moves on; the stamp to beat stays the last accepted frame's.
            self.last = Some((header.seq, self.last.map_or(0, |l| l.1)));
            return rejected(header, reason, missed);
        };
        self.last = Some((header.seq, header.stamp_ns));
        if header.exposure_us == EXPOSURE_AUTO && d.strength_valid {
            d.strength_valid = false;
            self.counters.strength_auto_exposure += 1;
        }
        let mut flags = 0;
        let mut bearing = [0.0; 3];
        if d.detected {
            match self.camera.pixel_to_bearing(d.centroid.0, d.centroid.1) {
                Ok(g) => {
                    flags |= mf::DETECTED;
                    bearing = g.into();
                    self.counters.detections += 1;
                }
                Err(e) => {
                    self.counters.bearing_failures += 1;
                    tracing::warn!(seq = header.seq, "no bearing: {e}");
                }
            }
        }
        if flags & mf::DETECTED != 0 && d.strength_valid {
            flags |= mf::STRENGTH_VALID;
        }
        if d.saturated_pixels > 0 {
            flags |= mf::SATURATED;
        }
        Measurement {
            version: VERSION,
            flags,
            seq: 0,
            frame_seq: header.seq,
            stamp_ns: header.stamp_ns,
            bearing,
            pixel: [d.centroid.0, d.centroid.1],
            strength: d.strength,
            strength_sigma: d.strength_sigma,
            peak: d.peak,
            flux: d.flux,
            background: d.background,
            saturated_pixels: d.saturated_pixels,
            reject_reason: reject_reason::NONE,
            frames_missed_before: missed,
            frame_publish_ns: header.publish_ns,
        }
    }

    /// Detects on a checked frame of either depth; `None` if its geometry does not hold.
    fn detect_pixels(&mut self, h: &FrameHeader, pixels: &[u8]) -> Option<Detection> {
        let (w, ht, stride) = (h.width as usize, h.height as usize, h.stride as usize);
        if h.pixel_format != pixel_format::MONO16 {
            let frame = Frame::new(pixels, w, ht, stride).ok()?;
            return Some(detect(&frame, &self.config));
        }
        // An even number of bytes: the geometry check asked for whole 16-bit pixels.
        let bytes = &pixels[..pixels.len() & !1];
        let words: &[u16] = match in_place_u16(bytes) {
            Some(words) => words,
            None => {
                self.counters.frames_realigned += 1;
                self.realigned.clear();
                self.realigned.extend(
                    bytes
                        .chunks_exact(2)
                        .map(|b| u16::from_le_bytes([b[0], b[1]])),
                );
                &self.realigned
            }
        };
        let frame = Frame::new(words, w, ht, stride / 2).ok()?;
        Some(detect(&frame, &self.config))
    }

    fn check(&self, h: &FrameHeader, len: usize) -> u32 {
        if h.version != VERSION {
            return reject_reason::WRONG_VERSION;
        }
        let Some(bpp) = pixel_format::bytes_per_pixel(h.pixel_format) else {
            return reject_reason::UNKNOWN_FORMAT;
        };
        let (w, ht, s) = (h.width as usize, h.height as usize, h.stride as usize);
        if h.width != self.camera.width
            || h.height != self.camera.height
            || s < w * bpp
            || !s.is_multiple_of(bpp)
            || ht == 0
            || s * (ht - 1) + w * bpp > len
        {
            return reject_reason::WRONG_SIZE;
        }
        if self
            .last
            .is_some_and(|(seq, stamp)| h.seq > seq && h.stamp_ns <= stamp)
        {
            return reject_reason::STAMP_BACKWARDS;
        }
        reject_reason::NONE
    }

    /// Whether `pixels` lies in a `/dev/shm` mapping of this process (the zero-copy check).
    /// The mapping found is cached; `/proc/self/maps` is read again only on a miss.
    fn in_shared_memory(&mut self, pixels: &[u8]) -> bool {
        let (start, end) = (
            pixels.as_ptr() as usize,
            pixels.as_ptr() as usize + pixels.len(),
        );
        if let Some((lo, hi)) = self.shm_range
            && start >= lo
            && end <= hi
        {
            return true;
        }
        self.shm_range = shm_mapping_containing(start, end);
        self.shm_range.is_some()
    }
}

/// A little-endian MONO16 payload read in place as `u16`: `None` when it is not 2-byte aligned
/// in memory, or on a big-endian host (where the bytes must be swapped).
fn in_place_u16(bytes: &[u8]) -> Option<&[u16]> {
    if cfg!(target_endian = "little") {
        bytemuck::try_cast_slice(bytes).ok()
    } else {
        None
    }
}

/// The `/dev/shm` mapping of this process that holds `[start, end)`, from `/proc/self/maps`.
pub fn shm_mapping_containing(start: usize, end: usize) -> Option<(usize, usize)> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines().find_map(|line| {
        let mut fields = line.split_whitespace();
        let range = fields.next()?;
        let path = fields.nth(4)?;
        let (lo, hi) = range.split_once('-')?;
        let (lo, hi) = (
            usize::from_str_radix(lo, 16).ok()?,
            usize::from_str_radix(hi, 16).ok()?,
        );
        (path.starts_with("/dev/shm/") && start >= lo && end <= hi).then_some((lo, hi))
    })
}

/// The inputs and ticks of the detector's loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Frames,
    Status,
}

/// Checks a configuration as [`run`] would use it, with relative paths resolved against `dir`:
/// the camera model loads (for `emtrack run --check`).
pub fn check(config: &DetectorServiceConfig, dir: &Path) -> Result<()> {
    load_camera_info(&dir.join(&config.camera_info))?;
    if let Some(p) = &config.patch {
        p.check()?;
    }
    Ok(())
}

/// Runs the detector process until SIGINT/SIGTERM.
pub fn run(config_path: &Path, name: &str) -> Result<()> {
    let config: DetectorServiceConfig = load_config(config_path)?;
    if let Some(p) = &config.patch {
        p.check()?;
    }
    let camera = load_camera_info(&config.camera_info)?;
    let names = Names::new(&config.bus.namespace);
    let node = create_node(&config.bus, name)?;
    let status = StatusReporter::open(&node, &names, name)?;
    let frames = FrameReceiver::open(&node, &names.frame(&config.sensor)?)?;
    let out: Sender<Measurement> =
        Sender::open(&node, &names.measurement(&config.sensor)?, Qos::STREAM)?;
    let mut patches = match config.patch {
        Some(p) => Some((
            patch::PatchCutter::new(p),
            Sender::<ImagePatch>::open(&node, &names.patch(&config.sensor)?, Qos::PATCH)?,
        )),
        None => None,
    };
    let mut detector =
        FrameDetector::new(camera, config.detector).counting_from_frame_zero(status.restart() == 0);
    let skip_every = config.test_faults.skip_uncounted_every;
    if skip_every > 0 {
        tracing::warn!(
            every = skip_every,
            "test fault: frames dropped without being counted"
        );
    }
    let mut received = 0u64;
    status.ready(&detector.counters.list())?;
    let mut degraded = false;
    let mut failure = None;
    let mut events = EventLoop::new();
    events
        .input_with_deadline(
            Key::Frames,
            frames.listener(),
            Duration::from_millis(config.frame_deadline_ms),
        )
        .tick(Key::Status, Duration::from_secs(1))?;
    // Every frame waiting, measured and answered: on each wake, and once more on the way out
    // (the camera stops first, so what it sent last is still in the queue).
    let mut drain = |detector: &mut FrameDetector| -> emtrack_bus::Result<usize> {
        let mut unsent = None;
        let drained = frames.drain(|header, pixels| {
            received += 1;
            if skip_every > 0 && received.is_multiple_of(skip_every) {
                detector.skip_uncounted(header);
                return;
            }
            let m = detector.measure(header, pixels);
            if m.reject_reason == reject_reason::NONE
                && let Some((cutter, sender)) = &mut patches
                && let Some(p) = cutter.cut(header, pixels, &m)
            {
                // A picture for people: a failed send is logged, never a failed frame.
                match sender.send(p) {
                    Ok(_) => detector.counters.patches += 1,
                    Err(e) => tracing::warn!("image patch not sent: {e}"),
                }
            }
            // Counted before it is sent: a kill in between is a loss the launcher
            // attributes to the kill.
            status.record(&detector.counters.list());
            match out.send(m) {
                Ok(0) => detector.counters.measurements_unread += 1,
                Ok(_) => {}
                Err(e) => unsent = Some(e),
            }
        });
        status.record(&detector.counters.list());
        unsent.map_or(drained, Err)
    };
    events.run(|wake| {
        match wake {
            Wake::Input(_) => {
                degraded = false;
                if let Err(e) = drain(&mut detector) {
                    failure = Some(e);
                }
                if failure.is_some() {
                    return Flow::Stop;
                }
            }
            Wake::Silent(_) => {
                // No notification within the deadline: drain anyway, so a lost wake-up costs
                // latency, not frames (and is counted).
                match drain(&mut detector) {
                    Ok(0) => {}
                    Ok(n) => {
                        detector.counters.received_on_deadline += n as u64;
                        if detector.counters.received_on_deadline == n as u64 {
                            tracing::warn!(n, "frames waiting without a notification");
                        }
                        return Flow::Continue;
                    }
                    Err(e) => {
                        failure = Some(e);
                        return Flow::Stop;
                    }
                }
                if !degraded {
                    tracing::warn!(
                        ms = config.frame_deadline_ms,
                        "no frame within the deadline"
                    );
                }
                degraded = true;
            }
            Wake::Tick(_) | Wake::ChildExited(_) => {
                let state = if degraded {
                    process_state::DEGRADED
                } else {
                    process_state::READY
                };
                status.heartbeat(state, &detector.counters.list());
            }
        }
        Flow::Continue
    })?;
    if failure.is_none()
        && let Err(e) = drain(&mut detector)
    {
        failure = Some(e);
    }
    status.stopped(&detector.counters.list())?;
    match failure {
        Some(e) => Err(e.into()),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> CameraModel {
        CameraModel::pinhole_from_fov("t", 64, 48, 90f64.to_radians()).expect("valid")
    }

    fn header(seq: u64, stamp_ns: u64) -> FrameHeader {
        FrameHeader {
            version: VERSION,
            pixel_format: pixel_format::MONO8,
            seq,
            stamp_ns,
            width: 64,
            height: 48,
            stride: 64,
            exposure_us: 0,
            publish_ns: 0,
        }
    }

    fn frame_with_spot(x: usize, y: usize) -> Vec<u8> {
        let mut px = vec![10u8; 64 * 48];
        px[y * 64 + x] = 200;
        px[y * 64 + x + 1] = 120;
        px
    }

    #[test]
    fn every_frame_gets_one_measurement_and_bad_ones_say_why() {
        let mut d = FrameDetector::new(camera(), DetectorConfig::default());
        let good = frame_with_spot(40, 20);
        let m = d.measure(&header(0, 100), &good);
        assert!(m.has(mf::DETECTED) && !m.has(mf::FRAME_REJECTED));
        assert!((norm(m.bearing) - 1.0).abs() < 1e-12);
        assert!(
            m.bearing[0] > 0.0 && m.bearing[1] < 0.0,
            "right of and above the centre"
        );
        let cases = [
            (
                FrameHeader {
                    width: 65,
                    ..header(1, 200)
                },
                reject_reason::WRONG_SIZE,
            ),
            (
                FrameHeader {
                    stride: 63,
                    ..header(2, 300)
                },
                reject_reason::WRONG_SIZE,
            ),
            (
                FrameHeader {
                    pixel_format: 99,
                    ..header(3, 400)
                },
                reject_reason::UNKNOWN_FORMAT,
            ),
            (
                FrameHeader {
                    version: 7,
                    ..header(4, 500)
                },
                reject_reason::WRONG_VERSION,
            ),
            (header(5, 50), reject_reason::STAMP_BACKWARDS),
        ];
        for (h, why) in cases {
            let m = d.measure(&h, &good);
            assert!(m.has(mf::FRAME_REJECTED), "{h:?}");
            assert_eq!(m.reject_reason, why, "{h:?}");
            assert_eq!(m.frame_seq, h.seq);
        }
        // A short payload is refused, not read out of bounds.
        let m = d.measure(&header(6, 600), &good[..100]);
        assert_eq!(m.reject_reason, reject_reason::WRONG_SIZE);
        assert_eq!(d.counters.measurements, 7);
        assert_eq!(d.counters.frames, 7);
        assert_eq!(d.counters.rejected, 6);
        assert_eq!(
            (
                d.counters.rejected_wrong_size,
                d.counters.rejected_unknown_format,
                d.counters.rejected_wrong_version,
                d.counters.rejected_stamp_backwards
            ),
            (3, 1, 1, 1)
        );
        assert_eq!(d.counters.next_frame_seq, 7);
        // A heap buffer is not shared memory.
        assert_eq!(d.counters.zero_copy_frames, 0);
    }

    #[test]
    fn sequence_gaps_are_counted_as_dropped_frames() {
        let mut d = FrameDetector::new(camera(), DetectorConfig::default());
        let px = frame_with_spot(10, 10);
        d.measure(&header(0, 1), &px);
        let m = d.measure(&header(4, 5), &px);
        assert_eq!(m.frames_missed_before, 3);
        assert_eq!(d.counters.dropped, 3);
        // The camera restarted: seq back to 0 is no gap, and back to 2 is its frames 0 and 1
        // this detector was listening for and never got.
        let m = d.measure(&header(0, 10), &px);
        assert_eq!(m.frames_missed_before, 0);
        assert_eq!(d.counters.dropped, 3);
        let mut fresh = FrameDetector::new(camera(), DetectorConfig::default());
        fresh.measure(&header(5, 1), &px);
        fresh.measure(&header(2, 2), &px);
        assert_eq!(
            fresh.counters.dropped, 2,
            "not the 5 before its first frame: it joined late"
        );
        // A detector started before its camera: what came before its first frame was lost to it.
        let mut first =
            FrameDetector::new(camera(), DetectorConfig::default()).counting_from_frame_zero(true);
        first.measure(&header(3, 1), &px);
        assert_eq!(first.counters.dropped, 3);
        // Measurements are numbered by the detector, whatever the frames' numbering did.
        assert_eq!(m.seq, 2);
        assert_eq!(d.counters.next_frame_seq, 1);
    }

    fn norm(v: [f64; 3]) -> f64 {
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    }
}

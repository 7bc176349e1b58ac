//! A front end's per-frame logic in the wire types: a [`FrameHeader`] and its pixels in,
//! exactly one [`Measurement`] out — a bearing in the camera's optical frame (through the
//! camera model) and a strength, or `detected = false`, or the reason the frame was refused —
//! so every frame is accounted for downstream.
//!
//! Frames are read in place: [`FrameDetector::measure`] takes the `&[u8]` borrowed from the
//! shared-memory sample, never a copy, and proves it by checking, through `/proc/self/maps`,
//! that the pixels lie in a `/dev/shm` mapping (counted as `zero_copy_frames`).
//!
//! `emtrack-detector` runs this above its ports; the fuzz targets run it on hostile frames.

#![forbid(unsafe_code)]

use emtrack_core::camera::CameraModel;
use emtrack_detect::{
    CandidateConfig, CandidateDetector, Candidates, Detection, DetectorConfig, Frame, Mask, Pixel,
    detect,
};
use emtrack_msgs::candidates::{CandidateList, CandidateSpot, list_flags, spot_flags};
use emtrack_msgs::counters::detector::Detector;
use emtrack_msgs::counters::front_end::FrontEnd;
use emtrack_msgs::{
    EXPOSURE_AUTO, Failures, FrameHeader, Measurement, SequenceGaps, VERSION,
    measurement_flags as mf, pixel_format, reject_reason,
};

/// What a [`FrameDetector`] counts: every front end's counters and the detector's own.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Counters {
    /// Frames in, measurements out (what the launcher reconciles).
    pub front_end: FrontEnd,
    /// Refusals by cause, and what the detector noticed.
    pub detector: Detector,
}

impl Counters {
    /// Every counter under its board name.
    pub fn list(&self) -> impl Iterator<Item = (&'static str, u64)> {
        self.front_end
            .list()
            .into_iter()
            .chain(self.detector.list())
    }

    /// Counts a refused frame, in all and by cause; returns whether it is the first refused
    /// (the one to log: [`Failures::first`] on `rejected`, counted here and nowhere else).
    fn reject(&mut self, reason: u32) -> bool {
        match reason {
            reject_reason::WRONG_SIZE => self.detector.rejected_wrong_size += 1,
            reject_reason::UNKNOWN_FORMAT => self.detector.rejected_unknown_format += 1,
            reject_reason::WRONG_VERSION => self.detector.rejected_wrong_version += 1,
            _ => self.detector.rejected_stamp_backwards += 1,
        }
        Failures::first(&mut self.front_end.rejected)
    }
}

/// Turns each frame into its one measurement, and counts what it did.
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
    /// Counters so far. The first refused frame and the first pixel without a bearing are
    /// logged, all counted: `rejected` and `bearing_failures` say which is the first
    /// ([`Failures::first`]).
    pub counters: Counters,
    /// Every candidate of each frame too, when asked ([`FrameDetector::with_candidates`]).
    candidates: Option<CandidateSearch>,
}

/// The candidate search of a [`FrameDetector`], its last result and its list counter.
struct CandidateSearch {
    search: CandidateDetector,
    mask: Option<Mask>,
    found: Candidates,
    /// Whether `found` is this frame's (the search ran: the frame was not refused).
    fresh: bool,
    /// `seq` of the next list.
    seq: u64,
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
            candidates: None,
        }
    }

    /// Finds every candidate of each frame too, with `config` ([`FrameDetector::measure_all`]);
    /// an error names what is wrong with it (a mask rectangle outside the camera's frames, a
    /// `max_candidates` beyond the message's capacity).
    pub fn with_candidates(mut self, config: CandidateConfig) -> Result<Self, String> {
        if config.max_candidates > emtrack_msgs::candidates::CAPACITY {
            return Err(format!(
                "max_candidates = {}: the candidates message holds {}",
                config.max_candidates,
                emtrack_msgs::candidates::CAPACITY
            ));
        }
        let mask = config.mask(self.camera.width as usize, self.camera.height as usize)?;
        self.candidates = Some(CandidateSearch {
            search: CandidateDetector::new(config)?,
            mask,
            found: Candidates::default(),
            fresh: false,
            seq: 0,
        });
        Ok(self)
    }

    /// The measurement of one frame ([`FrameDetector::measure`]) and, with candidates on, its
    /// list of every candidate (always one per frame too: a refused frame's says why), with
    /// the next list `seq`.
    pub fn measure_all(
        &mut self,
        header: &FrameHeader,
        pixels: &[u8],
    ) -> (Measurement, Option<CandidateList>) {
        if let Some(c) = self.candidates.as_mut() {
            c.fresh = false;
        }
        let m = self.measure(header, pixels);
        let list = self.candidate_list(header, &m);
        (m, list)
    }

    /// The list of this frame's candidates, from the search that ran beside its measurement.
    fn candidate_list(&mut self, header: &FrameHeader, m: &Measurement) -> Option<CandidateList> {
        let c = self.candidates.as_mut()?;
        let mut list = CandidateList::empty(header.seq, header.stamp_ns, header.publish_ns);
        list.seq = c.seq;
        c.seq += 1;
        self.counters.detector.candidate_lists += 1;
        if m.reject_reason != reject_reason::NONE || !c.fresh {
            list.flags |= list_flags::FRAME_REJECTED;
            list.reject_reason = if m.reject_reason == reject_reason::NONE {
                reject_reason::WRONG_SIZE
            } else {
                m.reject_reason
            };
            return Some(list);
        }
        let found = &c.found;
        (list.background, list.background_sigma) = (found.background, found.background_sigma);
        list.masked_pixels = found.masked_pixels;
        list.beyond_capacity = found.beyond_capacity + found.runs_unlabelled;
        self.counters.detector.candidates_overflow += u64::from(list.beyond_capacity);
        self.counters.detector.candidates_merged += u64::from(found.merged);
        if found.blinded {
            list.flags |= list_flags::BLINDED;
            self.counters.detector.blinded_frames += 1;
        }
        let auto_exposure = header.exposure_us == EXPOSURE_AUTO;
        for candidate in &found.list {
            let d = &candidate.detection;
            let seen = Sighting::of(
                d,
                !auto_exposure,
                &self.camera,
                &mut self.counters.detector.bearing_failures,
                header.seq,
            );
            let mut flags = seen.flags(
                spot_flags::DETECTED,
                spot_flags::STRENGTH_VALID,
                spot_flags::SATURATED,
            );
            let s = &candidate.shape;
            if s.extended {
                flags |= spot_flags::EXTENDED;
            }
            // The search keeps at most `max_candidates` ≤ the message's capacity: it fits.
            let pushed = list.push(CandidateSpot {
                bearing: seen.bearing.unwrap_or_default(),
                pixel: [d.centroid.0, d.centroid.1],
                strength: d.strength,
                strength_sigma: d.strength_sigma,
                peak: d.peak,
                flux: d.flux,
                background: d.background,
                moments: [s.moments.0, s.moments.1, s.moments.2],
                area: s.area,
                saturated_pixels: d.saturated_pixels,
                flags,
                reserved: 0,
            });
            debug_assert!(pushed, "max_candidates is checked against the capacity");
        }
        Some(list)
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
        m.seq = self.counters.front_end.measurements;
        self.counters.front_end.measurements += 1;
        m
    }

    /// The test fault of [`TestFaults::skip_uncounted_every`]: the frame moves the sequence on
    /// as if it had been handled, and nothing counts it.
    pub fn skip_uncounted(&mut self, header: &FrameHeader) {
        self.last = Some((header.seq, header.stamp_ns));
        self.gaps.see(header.seq);
        self.counters.front_end.next_frame_seq = self.gaps.next();
    }

    fn detect(&mut self, header: &FrameHeader, pixels: &[u8]) -> Measurement {
        self.counters.front_end.frames += 1;
        if self.in_shared_memory(pixels) {
            self.counters.detector.zero_copy_frames += 1;
        }
        let missed = self.gaps.see(header.seq);
        self.counters.front_end.dropped = self.gaps.missed();
        self.counters.front_end.next_frame_seq = self.gaps.next();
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
            if self.counters.reject(reason) {
                tracing::warn!(
                    seq = header.seq,
                    reason,
                    ?header,
                    "frame refused; further refusals are counted (`rejected`)"
                );
            }
            // The sequence moves on; the stamp to beat stays the last accepted frame's.
            self.last = Some((header.seq, self.last.map_or(0, |l| l.1)));
            return rejected(header, reason, missed);
        };
        self.last = Some((header.seq, header.stamp_ns));
        if header.exposure_us == EXPOSURE_AUTO && d.strength_valid {
            d.strength_valid = false;
            self.counters.detector.strength_auto_exposure += 1;
        }
        let seen = Sighting::of(
            &d,
            true,
            &self.camera,
            &mut self.counters.detector.bearing_failures,
            header.seq,
        );
        self.counters.front_end.detections += u64::from(seen.bearing.is_some());
        Measurement {
            version: VERSION,
            flags: seen.flags(mf::DETECTED, mf::STRENGTH_VALID, mf::SATURATED),
            seq: 0,
            frame_seq: header.seq,
            stamp_ns: header.stamp_ns,
            bearing: seen.bearing.unwrap_or_default(),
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

    /// Detects on a checked frame of either depth (and finds its candidates, with them on);
    /// `None` if its geometry does not hold.
    fn detect_pixels(&mut self, h: &FrameHeader, pixels: &[u8]) -> Option<Detection> {
        let (w, ht, stride) = (h.width as usize, h.height as usize, h.stride as usize);
        if h.pixel_format != pixel_format::MONO16 {
            let frame = Frame::new(pixels, w, ht, stride).ok()?;
            return Some(detect_on(&frame, &self.config, self.candidates.as_mut()));
        }
        // An even number of bytes: the geometry check asked for whole 16-bit pixels.
        let bytes = &pixels[..pixels.len() & !1];
        let words: &[u16] = match in_place_u16(bytes) {
            Some(words) => words,
            None => {
                self.counters.detector.frames_realigned += 1;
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
        Some(detect_on(&frame, &self.config, self.candidates.as_mut()))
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

/// What the single measurement and a candidate spot both say of a detection: its bearing (when
/// it stands out and the camera model gives one), whether its strength may be used, whether
/// it saturated. Each message spells these in its own flag bits.
struct Sighting {
    bearing: Option<[f64; 3]>,
    strength_usable: bool,
    saturated: bool,
}

impl Sighting {
    /// `d` seen through `camera`; `strength_allowed` is false when the frame's exposure makes
    /// every strength unusable. A bearing the model refuses is counted in `failures`.
    fn of(
        d: &Detection,
        strength_allowed: bool,
        camera: &CameraModel,
        failures: &mut u64,
        seq: u64,
    ) -> Self {
        let bearing = if d.detected {
            bearing_of(camera, failures, seq, d.centroid)
        } else {
            None
        };
        Self {
            bearing,
            strength_usable: bearing.is_some() && d.strength_valid && strength_allowed,
            saturated: d.saturated_pixels > 0,
        }
    }

    /// The message's flags for it, given that message's bits.
    fn flags(&self, detected: u32, strength_valid: u32, saturated: u32) -> u32 {
        let bit = |on: bool, b: u32| if on { b } else { 0 };
        bit(self.bearing.is_some(), detected)
            | bit(self.strength_usable, strength_valid)
            | bit(self.saturated, saturated)
    }
}

/// The unit bearing of pixel `(u, v)` of frame `seq` through `camera`, or `None`: counted in
/// `failures` (`bearing_failures`), the first one logged. A free function so that the caller
/// lends two of its fields at once.
fn bearing_of(
    camera: &CameraModel,
    failures: &mut u64,
    seq: u64,
    (u, v): (f64, f64),
) -> Option<[f64; 3]> {
    match camera.pixel_to_bearing(u, v) {
        Ok(g) => Some(g.into()),
        Err(e) => {
            if Failures::first(failures) {
                tracing::warn!(
                    seq,
                    "no bearing: {e}; further ones are counted (`bearing_failures`)"
                );
            }
            None
        }
    }
}

/// The brightest spot of `frame`, and every candidate into `search` when there is one.
fn detect_on<P: Pixel>(
    frame: &Frame<'_, P>,
    config: &DetectorConfig,
    search: Option<&mut CandidateSearch>,
) -> Detection {
    if let Some(c) = search {
        // The mask's size was checked against the camera's, and a frame of another size is
        // refused before it gets here: the search cannot fail.
        c.fresh = c
            .search
            .find(frame, config, c.mask.as_ref(), &mut c.found)
            .is_ok();
    }
    detect(frame, config)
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
        assert_eq!(d.counters.front_end.measurements, 7);
        assert_eq!(d.counters.front_end.frames, 7);
        assert_eq!(d.counters.front_end.rejected, 6);
        assert_eq!(
            (
                d.counters.detector.rejected_wrong_size,
                d.counters.detector.rejected_unknown_format,
                d.counters.detector.rejected_wrong_version,
                d.counters.detector.rejected_stamp_backwards
            ),
            (3, 1, 1, 1)
        );
        assert_eq!(d.counters.front_end.next_frame_seq, 7);
        // A heap buffer is not shared memory.
        assert_eq!(d.counters.detector.zero_copy_frames, 0);
    }

    #[test]
    fn sequence_gaps_are_counted_as_dropped_frames() {
        let mut d = FrameDetector::new(camera(), DetectorConfig::default());
        let px = frame_with_spot(10, 10);
        d.measure(&header(0, 1), &px);
        let m = d.measure(&header(4, 5), &px);
        assert_eq!(m.frames_missed_before, 3);
        assert_eq!(d.counters.front_end.dropped, 3);
        // The camera restarted: seq back to 0 is no gap, and back to 2 is its frames 0 and 1
        // this detector was listening for and never got.
        let m = d.measure(&header(0, 10), &px);
        assert_eq!(m.frames_missed_before, 0);
        assert_eq!(d.counters.front_end.dropped, 3);
        let mut fresh = FrameDetector::new(camera(), DetectorConfig::default());
        fresh.measure(&header(5, 1), &px);
        fresh.measure(&header(2, 2), &px);
        assert_eq!(
            fresh.counters.front_end.dropped, 2,
            "not the 5 before its first frame: it joined late"
        );
        // A detector started before its camera: what came before its first frame was lost to it.
        let mut first =
            FrameDetector::new(camera(), DetectorConfig::default()).counting_from_frame_zero(true);
        first.measure(&header(3, 1), &px);
        assert_eq!(first.counters.front_end.dropped, 3);
        // Measurements are numbered by the detector, whatever the frames' numbering did.
        assert_eq!(m.seq, 2);
        assert_eq!(d.counters.front_end.next_frame_seq, 1);
    }

    fn norm(v: [f64; 3]) -> f64 {
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    }

    #[test]
    fn with_candidates_every_frame_gets_a_list_of_every_spot_too() {
        let mut d = FrameDetector::new(camera(), DetectorConfig::default())
            .with_candidates(CandidateConfig::default())
            .expect("valid");
        // Two spots; the brighter one is the measurement, both are candidates.
        let mut px = frame_with_spot(40, 20);
        px[30 * 64 + 10] = 150;
        let (m, list) = d.measure_all(&header(0, 100), &px);
        let list = list.expect("a list");
        assert_eq!(list.check(), Ok(()));
        assert_eq!((list.seq, list.frame_seq, list.stamp_ns), (0, 0, 100));
        assert_eq!(list.count, 2, "{list:?}");
        let spots = list.spots();
        assert_eq!(
            spots[0].pixel, m.pixel,
            "the brightest first: the measurement's spot"
        );
        assert_eq!(spots[0].bearing, m.bearing);
        assert_eq!(spots[1].pixel, [10.0, 30.0]);
        assert!(spots.iter().all(|s| s.flags & spot_flags::DETECTED != 0));
        // A refused frame's list says so, and the lists stay one per frame.
        let (_, refused) = d.measure_all(&header(1, 50), &px);
        let refused = refused.expect("a list");
        assert_eq!(
            refused.flags & list_flags::FRAME_REJECTED,
            list_flags::FRAME_REJECTED
        );
        assert_eq!(refused.reject_reason, reject_reason::STAMP_BACKWARDS);
        assert_eq!((refused.seq, refused.count), (1, 0));
        assert_eq!(d.counters.detector.candidate_lists, 2);
        // Without candidates, no list.
        let mut plain = FrameDetector::new(camera(), DetectorConfig::default());
        assert!(plain.measure_all(&header(0, 100), &px).1.is_none());
    }

    #[test]
    fn a_mask_outside_the_frame_or_too_many_candidates_are_refused() {
        let config = CandidateConfig {
            mask: vec![[0, 0, 64, 10]],
            ..CandidateConfig::default()
        };
        let e = FrameDetector::new(camera(), DetectorConfig::default())
            .with_candidates(config)
            .err()
            .expect("refused");
        assert!(e.contains("mask"), "{e}");
        assert_eq!(
            emtrack_detect::MAX_CANDIDATES,
            emtrack_msgs::candidates::CAPACITY,
            "the search's limit is the message's capacity"
        );
    }

    #[test]
    fn the_detectors_counters_fit_a_status() {
        // `restarted` is appended to every process's list.
        let n = Counters::default().list().count() + 1;
        assert!(
            n <= emtrack_msgs::STATUS_COUNTERS,
            "{n} counters, a Status holds {}",
            emtrack_msgs::STATUS_COUNTERS
        );
    }
}

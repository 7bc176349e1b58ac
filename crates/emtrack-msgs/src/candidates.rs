//! Every candidate spot of one frame, on `<ns>/<sensor>/candidates`: what a multi-target
//! tracker associates with its tracks, beside the single [`crate::Measurement`] (the brightest
//! spot) that today's estimator reads. Fixed capacity, so it is one shared-memory sample like
//! every other message; what did not fit is counted in the message itself.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use crate::VERSION;

/// The most spots one [`CandidateList`] holds.
pub const CAPACITY: usize = 64;

/// Bits of [`CandidateSpot::flags`].
pub mod spot_flags {
    /// The spot stands out of the background and has a bearing.
    pub const DETECTED: u32 = 1 << 0;
    /// Its `strength` may be used (not saturated, above the noise floor, fixed exposure).
    pub const STRENGTH_VALID: u32 = 1 << 1;
    /// At least one of its pixels reached the sensor's maximum.
    pub const SATURATED: u32 = 1 << 2;
    /// More pixels than a point source has (`max_point_area`): a glare, a lit window.
    pub const EXTENDED: u32 = 1 << 3;
}

/// Bits of [`CandidateList::flags`].
pub mod list_flags {
    /// The frame itself was refused (see `reject_reason`); no spot is meaningful.
    pub const FRAME_REJECTED: u32 = 1 << 0;
    /// No spot can stand out: the frame's background leaves no level above the threshold
    /// (the sun in the lens, a frame all white).
    pub const BLINDED: u32 = 1 << 1;
}

/// One candidate spot: what a [`crate::Measurement`] carries of its flare, and its shape.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::CandidateSpot")]
pub struct CandidateSpot {
    /// Unit bearing in the sensor (optical) frame; zero without [`spot_flags::DETECTED`].
    pub bearing: [f64; 3],
    /// Centroid `[u, v]`, pixels (integer = pixel centre).
    pub pixel: [f64; 2],
    /// Background-subtracted strength (flux or peak, per the detector's config), gray levels.
    pub strength: f64,
    /// Its 1σ, gray levels.
    pub strength_sigma: f64,
    /// Brightest pixel value, gray levels.
    pub peak: f64,
    /// Background-subtracted sum over the spot's window, gray levels.
    pub flux: f64,
    /// Background around the spot (median of its window's border), gray levels.
    pub background: f64,
    /// Intensity-weighted second central moments of its pixels above the threshold
    /// `[uu, vv, uv]`, px².
    pub moments: [f64; 3],
    /// Its pixels above the threshold.
    pub area: u32,
    /// Pixels of its window at the sensor's maximum.
    pub saturated_pixels: u32,
    /// [`spot_flags`].
    pub flags: u32,
    /// Zero (explicit padding to a multiple of 8 bytes).
    pub reserved: u32,
}

/// Every candidate of one frame, brightest peak first, on `<ns>/<sensor>/candidates`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, Pod, Zeroable)]
#[type_name("emtrack::CandidateList")]
pub struct CandidateList {
    /// [`VERSION`].
    pub version: u32,
    /// [`list_flags`].
    pub flags: u32,
    /// Counter of the front end's candidate lists, from 0 when it starts (gaps are losses in
    /// the stream, as for measurements).
    pub seq: u64,
    /// `seq` of the frame.
    pub frame_seq: u64,
    /// Stamp of the frame, ns.
    pub stamp_ns: u64,
    /// `publish_ns` of the frame (CLOCK_MONOTONIC, ns), for the latency downstream.
    pub frame_publish_ns: u64,
    /// `crate::reject_reason` of a refused frame.
    pub reject_reason: u32,
    /// Spots in `spots` (the rest of the array is zero).
    pub count: u32,
    /// Candidates the detector found beyond its `max_candidates`: not measured, counted.
    pub beyond_capacity: u32,
    /// Pixels above the threshold that the detector's mask left out.
    pub masked_pixels: u32,
    /// The frame's background level, gray levels (its sparse grid's median).
    pub background: f64,
    /// Its noise σ, gray levels.
    pub background_sigma: f64,
    /// The spots; `spots[..count]` are meaningful.
    pub spots: [CandidateSpot; CAPACITY],
}

/// Why a [`CandidateList`] is refused ([`CandidateList::check`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Another layout version.
    Version,
    /// `count` beyond [`CAPACITY`].
    Count,
    /// A spot with a NaN or infinite number, or a bearing that is not a unit vector.
    NotFinite,
    /// Two spots at the same pixel: a front end that listed one twice.
    Duplicate,
}

impl CandidateList {
    /// An empty list of frame `frame_seq`: no spot, every count zero.
    pub fn empty(frame_seq: u64, stamp_ns: u64, frame_publish_ns: u64) -> Self {
        Self {
            version: VERSION,
            frame_seq,
            stamp_ns,
            frame_publish_ns,
            ..Self::zeroed()
        }
    }

    /// The meaningful spots.
    pub fn spots(&self) -> &[CandidateSpot] {
        &self.spots[..(self.count as usize).min(CAPACITY)]
    }

    /// Appends `spot`; `false` (and nothing changed) when the list is full.
    pub fn push(&mut self, spot: CandidateSpot) -> bool {
        let Some(slot) = self.spots.get_mut(self.count as usize) else {
            return false;
        };
        *slot = spot;
        self.count += 1;
        true
    }

    /// Whether a consumer may use the list: this layout's version, a count within the
    /// capacity, finite numbers, unit bearings where detected, no spot listed twice. A
    /// consumer counts a refusal by its cause and drops the list whole: one bad entry says
    /// the front end is wrong about the others too.
    pub fn check(&self) -> Result<(), Refusal> {
        if self.version != VERSION {
            return Err(Refusal::Version);
        }
        if self.count as usize > CAPACITY {
            return Err(Refusal::Count);
        }
        let spots = self.spots();
        for (i, s) in spots.iter().enumerate() {
            let scalars = [s.strength, s.strength_sigma, s.peak, s.flux, s.background];
            let mut numbers = s
                .bearing
                .iter()
                .chain(&s.pixel)
                .chain(&s.moments)
                .chain(&scalars);
            if numbers.any(|v| !v.is_finite()) {
                return Err(Refusal::NotFinite);
            }
            let norm = s.bearing.iter().map(|v| v * v).sum::<f64>().sqrt();
            if s.flags & spot_flags::DETECTED != 0 && (norm - 1.0).abs() > 1e-6 {
                return Err(Refusal::NotFinite);
            }
            if spots[..i].iter().any(|o| o.pixel == s.pixel) {
                return Err(Refusal::Duplicate);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spot(u: f64) -> CandidateSpot {
        CandidateSpot {
            bearing: [0.0, 0.0, 1.0],
            pixel: [u, 10.0],
            flags: spot_flags::DETECTED,
            ..CandidateSpot::zeroed()
        }
    }

    #[test]
    fn a_list_fills_to_its_capacity_and_no_further() {
        let mut list = CandidateList::empty(3, 4, 5);
        for i in 0..CAPACITY {
            assert!(list.push(spot(i as f64)));
        }
        assert!(!list.push(spot(-1.0)), "full");
        assert_eq!(list.spots().len(), CAPACITY);
        assert_eq!(list.check(), Ok(()));
    }

    #[test]
    fn a_list_with_nan_a_duplicate_a_wrong_count_or_version_is_refused() {
        let mut list = CandidateList::empty(0, 0, 0);
        list.push(spot(1.0));
        list.push(spot(2.0));
        assert_eq!(list.check(), Ok(()));
        let mut nan = list;
        nan.spots[1].strength = f64::NAN;
        assert_eq!(nan.check(), Err(Refusal::NotFinite));
        let mut long = list;
        long.spots[0].bearing = [0.0, 0.0, 2.0];
        assert_eq!(long.check(), Err(Refusal::NotFinite));
        let mut twice = list;
        twice.push(spot(1.0));
        assert_eq!(twice.check(), Err(Refusal::Duplicate));
        let mut count = list;
        count.count = CAPACITY as u32 + 1;
        assert_eq!(count.check(), Err(Refusal::Count));
        assert_eq!(count.spots().len(), CAPACITY, "never read past the array");
        let mut version = list;
        version.version = VERSION + 1;
        assert_eq!(version.check(), Err(Refusal::Version));
        // A NaN beyond `count` is not a spot: not read.
        let mut beyond = list;
        beyond.spots[5].strength = f64::NAN;
        assert_eq!(beyond.check(), Ok(()));
    }
}

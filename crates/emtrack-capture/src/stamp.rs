//! A captured frame's time: the kernel's buffer timestamp turned into the mid-exposure instant
//! every emtrack frame carries, and the driver's sequence number turned into counted drops.
//! Pure functions of the V4L2 buffer flags (`videodev2.h`), so they are tested without a device.
//!
//! Why it matters: at 90°/s of camera rotation a 10 ms stamp error is a 0.9° bearing error, far
//! above the 0.001 rad the estimator assumes, because the estimator interpolates the pose at
//! the frame's stamp.

/// `V4L2_BUF_FLAG_*` bits that say which clock stamped a buffer and at which instant.
pub mod buf_flags {
    /// `V4L2_BUF_FLAG_TIMESTAMP_MASK`.
    pub const TIMESTAMP_MASK: u32 = 0x0000_e000;
    /// `V4L2_BUF_FLAG_TIMESTAMP_UNKNOWN`.
    pub const TIMESTAMP_UNKNOWN: u32 = 0x0000_0000;
    /// `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC`: CLOCK_MONOTONIC, emtrack's clock.
    pub const TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
    /// `V4L2_BUF_FLAG_TIMESTAMP_COPY`: copied from an output buffer, not a capture time.
    pub const TIMESTAMP_COPY: u32 = 0x0000_4000;
    /// `V4L2_BUF_FLAG_TSTAMP_SRC_MASK`.
    pub const TSTAMP_SRC_MASK: u32 = 0x0007_0000;
    /// `V4L2_BUF_FLAG_TSTAMP_SRC_EOF`: stamped when the last row was read out (most CSI drivers).
    pub const TSTAMP_SRC_EOF: u32 = 0x0000_0000;
    /// `V4L2_BUF_FLAG_TSTAMP_SRC_SOE`: stamped at the start of exposure (uvcvideo).
    pub const TSTAMP_SRC_SOE: u32 = 0x0001_0000;
    /// `V4L2_BUF_FLAG_ERROR`: the driver filled the buffer but the data may be corrupt.
    pub const ERROR: u32 = 0x0000_0040;
}

/// Which instant the kernel stamped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampInstant {
    /// Start of exposure of the first row.
    StartOfExposure,
    /// End of frame: the last row read out.
    EndOfFrame,
}

/// What a buffer's flags say about its timestamp: `Some` when it is CLOCK_MONOTONIC (usable as
/// is), `None` when it is of another or unknown clock (the source then stamps on dequeue).
pub fn kernel_stamp(flags: u32) -> Option<StampInstant> {
    if flags & buf_flags::TIMESTAMP_MASK != buf_flags::TIMESTAMP_MONOTONIC {
        return None;
    }
    Some(match flags & buf_flags::TSTAMP_SRC_MASK {
        buf_flags::TSTAMP_SRC_SOE => StampInstant::StartOfExposure,
        _ => StampInstant::EndOfFrame,
    })
}

/// Exposure and readout of the sensor: what separates the stamped instant from mid-exposure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ExposureTiming {
    /// Exposure time of a row, µs.
    pub exposure_us: u32,
    /// Time from the first row's readout to the last's, µs (0 for a global shutter).
    pub readout_us: u32,
}

impl ExposureTiming {
    /// The mid-exposure instant of the frame's middle row for a kernel stamp `stamp_ns` of
    /// `instant`. A rolling shutter exposes row `i` from `SOE + i·line` to `SOE + i·line + exposure`
    /// and reads it out then; the middle row's mid-exposure is `SOE + readout/2 + exposure/2`,
    /// which is `EOF − readout/2 − exposure/2`.
    pub fn mid_exposure_ns(&self, stamp_ns: u64, instant: StampInstant) -> u64 {
        let half = (u64::from(self.exposure_us) + u64::from(self.readout_us)) * 500;
        match instant {
            StampInstant::StartOfExposure => stamp_ns.saturating_add(half),
            StampInstant::EndOfFrame => stamp_ns.saturating_sub(half),
        }
    }
}

/// A `struct timeval` from the kernel, in ns (negative fields are clamped to 0: never stamped).
pub fn timeval_ns(sec: i64, usec: i64) -> u64 {
    (sec.max(0) as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(usec.max(0) as u64 * 1_000)
}

/// The driver's frame sequence numbers, turned into frames the driver dropped (its queue was
/// full: a gap in `sequence`) — counted by the camera process, not inferred downstream.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct DriverSequence {
    last: Option<u32>,
    /// Frames the driver dropped so far.
    pub dropped: u64,
    /// Times the sequence went backwards or repeated (a restarted stream): not counted as drops.
    pub resets: u64,
}

impl DriverSequence {
    /// Takes the next buffer's sequence number; returns how many were dropped before it.
    pub fn see(&mut self, sequence: u32) -> u64 {
        let missed = match self.last {
            Some(last) if sequence > last => u64::from(sequence - last - 1),
            Some(_) => {
                self.resets += 1;
                0
            }
            None => 0,
        };
        self.last = Some(sequence);
        self.dropped += missed;
        missed
    }
}

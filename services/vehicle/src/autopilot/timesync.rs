//! The autopilot's clock on this computer's CLOCK_MONOTONIC, from MAVLink `TIMESYNC`.
//!
//! Every pose the autopilot sends is stamped on its own clock (time since its boot); every
//! process here stamps on CLOCK_MONOTONIC, and the camera interpolates poses to a frame's
//! mid-exposure, so a pose stamped 10 ms wrong at 90°/s is a 0.9° bearing error. The offset
//! is measured the way PX4 and ArduPilot do it: we send `TIMESYNC {tc1: 0, ts1: our time}`,
//! the autopilot answers `{tc1: its time, ts1: ours echoed}`, and
//!
//! ```text
//! offset = tc1 − (ts1 + t_reply) / 2        round trip = t_reply − ts1
//! ```
//!
//! assuming the two legs took equally long. The error of one sample is at most half its
//! round trip (an asymmetric link, a reply delayed by a busy autopilot), so of the last
//! [`WINDOW`] samples the one with the lowest round trip wins: a filter that cannot be pulled
//! by a late reply, unlike a mean.

/// Samples kept: at one request per second, the best of the last 16 s.
pub const WINDOW: usize = 16;

/// Round trips longer than this are not used at all: the reply of a request that waited in a
/// queue (or answered a request of an earlier run).
pub const MAX_ROUND_TRIP_NS: u64 = 200_000_000;

/// One answered request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Sample {
    /// Autopilot clock − local clock, ns.
    offset_ns: i64,
    round_trip_ns: u64,
}

/// The filtered clock offset.
#[derive(Debug, Clone, Default)]
pub struct TimeSync {
    samples: std::collections::VecDeque<Sample>,
}

/// What one `TIMESYNC` reply did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reply {
    /// Used: its offset and round trip.
    Used {
        /// Autopilot clock − local clock of this sample, ns.
        offset_ns: i64,
        /// Its round trip, ns.
        round_trip_ns: u64,
    },
    /// Not ours, from the future, or too slow to be useful.
    Ignored,
}

impl TimeSync {
    /// No samples yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets every sample (the autopilot rebooted: its clock started again).
    pub fn reset(&mut self) {
        self.samples.clear();
    }

    /// Takes the reply `{tc1, ts1}` received at `received_ns` (local clock).
    pub fn reply(&mut self, tc1_ns: i64, ts1_ns: i64, received_ns: u64) -> Reply {
        let Ok(sent_ns) = u64::try_from(ts1_ns) else {
            return Reply::Ignored;
        };
        let Some(round_trip_ns) = received_ns.checked_sub(sent_ns) else {
            return Reply::Ignored;
        };
        if tc1_ns <= 0 || round_trip_ns > MAX_ROUND_TRIP_NS {
            return Reply::Ignored;
        }
        // (ts1 + t_reply) / 2 without overflow.
        let midpoint = sent_ns + round_trip_ns / 2;
        let offset_ns = (i128::from(tc1_ns) - i128::from(midpoint)) as i64;
        if self.samples.len() == WINDOW {
            self.samples.pop_front();
        }
        self.samples.push_back(Sample {
            offset_ns,
            round_trip_ns,
        });
        Reply::Used {
            offset_ns,
            round_trip_ns,
        }
    }

    /// The sample with the lowest round trip: (offset, round trip), ns.
    fn best(&self) -> Option<Sample> {
        self.samples.iter().min_by_key(|s| s.round_trip_ns).copied()
    }

    /// Autopilot clock − local clock, ns, once a reply arrived.
    pub fn offset_ns(&self) -> Option<i64> {
        self.best().map(|s| s.offset_ns)
    }

    /// The round trip of the sample in use, ns.
    pub fn round_trip_ns(&self) -> Option<u64> {
        self.best().map(|s| s.round_trip_ns)
    }

    /// An autopilot time as local CLOCK_MONOTONIC, if synchronised and representable.
    pub fn to_local(&self, autopilot_ns: u64) -> Option<u64> {
        let offset = self.offset_ns()?;
        u64::try_from(i128::from(autopilot_ns) - i128::from(offset)).ok()
    }

    /// A local time on the autopilot's clock, if synchronised and representable.
    pub fn to_autopilot(&self, local_ns: u64) -> Option<u64> {
        let offset = self.offset_ns()?;
        u64::try_from(i128::from(local_ns) + i128::from(offset)).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An autopilot `ahead` ns ahead of us answering after `outbound` and `inbound` ns.
    fn exchange(sync: &mut TimeSync, at: u64, ahead: i64, outbound: u64, inbound: u64) -> Reply {
        let tc1 = (at + outbound) as i64 + ahead;
        sync.reply(tc1, at as i64, at + outbound + inbound)
    }

    #[test]
    fn a_symmetric_exchange_recovers_the_offset_exactly() {
        let mut sync = TimeSync::new();
        assert_eq!(sync.to_local(5), None, "unsynchronised");
        let r = exchange(&mut sync, 1_000_000_000, 7_000_000_123, 300_000, 300_000);
        assert_eq!(
            r,
            Reply::Used {
                offset_ns: 7_000_000_123,
                round_trip_ns: 600_000
            }
        );
        assert_eq!(sync.to_local(8_000_000_123), Some(1_000_000_000));
        assert_eq!(sync.to_autopilot(1_000_000_000), Some(8_000_000_123));
    }

    #[test]
    fn the_lowest_round_trip_wins_over_late_replies() {
        let mut sync = TimeSync::new();
        let ahead = -2_500_000_000;
        // A fast, symmetric exchange, then replies delayed on the way back by up to 40 ms:
        // each of those alone would be off by half its delay.
        exchange(&mut sync, 10_000_000_000, ahead, 200_000, 200_000);
        for (i, delay) in [40_000_000u64, 15_000_000, 30_000_000].iter().enumerate() {
            let at = 11_000_000_000 + i as u64 * 1_000_000_000;
            let Reply::Used { offset_ns, .. } = exchange(&mut sync, at, ahead, 200_000, *delay)
            else {
                panic!("used")
            };
            assert!(
                (offset_ns - ahead).abs() > 5_000_000,
                "a late reply alone is off"
            );
        }
        assert_eq!(sync.offset_ns(), Some(ahead));
        assert_eq!(sync.round_trip_ns(), Some(400_000));
    }

    #[test]
    fn the_window_forgets_old_samples() {
        let mut sync = TimeSync::new();
        exchange(&mut sync, 1_000_000_000, 1_000, 100, 100);
        for i in 0..WINDOW as u64 {
            exchange(&mut sync, 2_000_000_000 + i, 5_000, 1_000, 1_000);
        }
        assert_eq!(sync.offset_ns(), Some(5_000), "the fast sample fell out");
        sync.reset();
        assert_eq!(sync.offset_ns(), None);
    }

    #[test]
    fn replies_that_cannot_be_ours_are_ignored() {
        let mut sync = TimeSync::new();
        assert_eq!(
            sync.reply(5, 2_000, 1_000),
            Reply::Ignored,
            "from the future"
        );
        assert_eq!(sync.reply(5, -1, 1_000), Reply::Ignored, "negative ts1");
        assert_eq!(
            sync.reply(0, 500, 1_000),
            Reply::Ignored,
            "a request, not a reply"
        );
        assert_eq!(
            sync.reply(5, 0, MAX_ROUND_TRIP_NS + 1),
            Reply::Ignored,
            "too slow"
        );
        assert_eq!(sync.offset_ns(), None);
    }
}

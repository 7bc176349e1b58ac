//! The comma-separated lists of a recording (EuRoC's layout, shared by the camera's frame list
//! and the vehicle's pose list): the lines that hold data, with their line numbers for errors,
//! and the clock both replay on.

use std::path::Path;

use anyhow::{Context, Result};

/// The fields of every line of `path` that is neither blank nor a `#` comment, trimmed, with
/// its 1-based line number.
pub fn records(path: &Path) -> Result<Vec<(usize, Vec<String>)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l.split(',').map(|f| f.trim().to_owned()).collect()))
        .collect())
}

/// The pace of a replayed recording (the camera's frames, the vehicle's poses): the recorded
/// stamp a replay starts from is due the moment it starts, and every later one
/// `(stamp − start) / rate` after it, on this computer's clock. One clock for both lists, so
/// frames and poses of one recording replayed at one `rate` stay in step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayClock {
    rate: f64,
    /// This computer's time at the start, and the recorded stamp it started from.
    origin: Option<(u64, u64)>,
}

impl ReplayClock {
    /// A clock replaying at `rate` (1 = real time), not yet started.
    pub fn new(rate: f64) -> Result<Self> {
        anyhow::ensure!(
            rate.is_finite() && rate > 0.0,
            "files: rate must be > 0, got {rate}"
        );
        Ok(Self { rate, origin: None })
    }

    /// Starts the replay at this computer's `now_ns` from recorded stamp `recorded_ns`; once
    /// started, later calls change nothing.
    pub fn start(&mut self, now_ns: u64, recorded_ns: u64) {
        self.origin.get_or_insert((now_ns, recorded_ns));
    }

    /// When recorded stamp `recorded_ns` is due on this computer's clock (a stamp before the
    /// start is due at once); `None` before the start.
    pub fn due(&self, recorded_ns: u64) -> Option<u64> {
        let (wall0, rec0) = self.origin?;
        Some(wall0 + (recorded_ns.saturating_sub(rec0) as f64 / self.rate) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replay_is_due_from_its_start_at_its_rate() {
        assert!(ReplayClock::new(0.0).is_err());
        assert!(ReplayClock::new(f64::NAN).is_err());
        let mut clock = ReplayClock::new(2.0).expect("a valid rate");
        assert_eq!(clock.due(5_000), None, "not started");
        clock.start(100, 1_000);
        clock.start(900, 4_000);
        assert_eq!(clock.due(1_000), Some(100), "the first call started it");
        assert_eq!(clock.due(3_000), Some(1_100), "twice as fast");
        assert_eq!(clock.due(10), Some(100), "before the start: at once");
    }
}

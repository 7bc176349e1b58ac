//! "Count always, log once": a failure that can repeat at the data's rate (a put on a dead
//! link, a refused sample, a full queue) is counted every time and logged the first time, so a
//! failing link or a hostile peer costs a counter increment, not a log line per sample.

use std::sync::atomic::{AtomicU64, Ordering};

/// Failures of one kind, owned by one thread.
#[derive(Debug, Default, Clone, Copy)]
pub struct Failures {
    /// How many so far.
    pub count: u64,
}

impl Failures {
    /// Counts one in `count`; returns whether it is the first (the one to log).
    ///
    /// For a failure that already has a counter of its own (a published one, say), incremented
    /// at this one site: that counter says whether this is the first, so no [`Failures`] has to
    /// count the same event beside it. A counter that two log sites share needs a [`Failures`]
    /// per site instead, or only one of them would ever log. An associated function so that it
    /// is reached through the `Failures` the crate exports.
    pub fn first(count: &mut u64) -> bool {
        *count += 1;
        *count == 1
    }

    /// Counts one; returns whether this is the first (the one to log).
    pub fn count(&mut self) -> bool {
        Self::first(&mut self.count)
    }

    /// `result`'s value; its error counted, and logged with `what` only the first time.
    ///
    /// `what` is anything displayable, so a caller on a hot path can pass `format_args!(..)`:
    /// the message is formatted only when it is logged, not for every result checked.
    pub fn check<T, E: std::fmt::Display>(
        &mut self,
        what: impl std::fmt::Display,
        result: Result<T, E>,
    ) -> Option<T> {
        match result {
            Ok(v) => Some(v),
            Err(e) => {
                if self.count() {
                    tracing::warn!("{what}: {e}; further failures are counted");
                }
                None
            }
        }
    }
}

/// Failures of one kind counted from several threads (Zenoh's callbacks and the loop).
#[derive(Debug, Default)]
pub struct SharedFailures {
    count: AtomicU64,
}

impl SharedFailures {
    /// Counts one, logging `what` and `e` if it is the first.
    pub fn record(&self, what: &str, e: impl std::fmt::Display) {
        if self.count.fetch_add(1, Ordering::Relaxed) == 0 {
            tracing::warn!("{what}: {e}; further failures are only counted");
        }
    }

    /// How many so far.
    pub fn get(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_failure_is_counted_and_only_the_first_is_the_one_to_log() {
        let mut f = Failures::default();
        assert!(f.count());
        assert!(!f.count());
        assert_eq!(f.check("x", Ok::<u8, &str>(3)), Some(3));
        assert_eq!(f.check("x", Err::<u8, &str>("down")), None);
        assert_eq!(f.count, 3);
        let s = SharedFailures::default();
        s.record("x", "down");
        s.record("x", "down");
        assert_eq!(s.get(), 2);
    }

    #[test]
    fn a_counter_of_its_own_says_which_failure_is_the_first() {
        let mut count = 0;
        assert!(Failures::first(&mut count));
        assert!(!Failures::first(&mut count));
        assert_eq!(count, 2);
    }
}

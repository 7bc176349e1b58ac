//! Losses of a numbered stream, counted by its consumer from the numbers themselves.

/// What a consumer of a numbered stream (frames, measurements, estimates) missed, from the
/// `seq` of each item it receives: a gap in the numbering is items lost to it (its buffer
/// overflowed), and a `seq` that goes back is a restarted producer counting from 0 again, whose
/// items before that `seq` the consumer was listening for and never got.
///
/// ```
/// use emtrack_msgs::SequenceGaps;
///
/// let mut gaps = SequenceGaps::new(true);
/// assert_eq!(gaps.see(2), 2, "items 0 and 1 of a producer started after us");
/// assert_eq!(gaps.see(3), 0);
/// assert_eq!(gaps.see(7), 3, "4, 5 and 6");
/// assert_eq!(gaps.see(1), 1, "a restarted producer's item 0");
/// assert_eq!(gaps.missed(), 6);
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SequenceGaps {
    last: Option<u64>,
    from_zero: bool,
    missed: u64,
}

impl SequenceGaps {
    /// A consumer that has received nothing yet. `from_zero`: its producer started numbering
    /// after it listened (a consumer started before its producer, as `emtrack run` starts
    /// them), so the items before the first one it receives were lost to it too. A consumer
    /// restarted into a running stream cannot know what it missed before its first item (the
    /// launcher puts that down to the restart): `false`.
    pub fn new(from_zero: bool) -> Self {
        Self {
            from_zero,
            ..Self::default()
        }
    }

    /// Items missed just before the one numbered `seq` (counted, saturating).
    pub fn see(&mut self, seq: u64) -> u64 {
        let missed = match self.last {
            Some(last) if seq > last => seq - last - 1,
            Some(last) if seq < last => seq,
            Some(_) => 0,
            None if self.from_zero => seq,
            None => 0,
        };
        self.last = Some(seq);
        self.missed = self.missed.saturating_add(missed);
        missed
    }

    /// Items missed so far.
    pub fn missed(&self) -> u64 {
        self.missed
    }

    /// `seq + 1` of the last item received (0: none yet).
    pub fn next(&self) -> u64 {
        self.last.map_or(0, |l| l.saturating_add(1))
    }
}

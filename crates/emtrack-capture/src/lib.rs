//! Live cameras, without the camera process: a V4L2 device ([`v4l2`], feature `v4l2`) or a
//! command's raw output ([`pipe`]), each a [`Capture`] that a thread of the camera (or `emtrack
//! camera-check`) reads one frame at a time. What the device hands over is turned into emtrack
//! frames by pure functions ([`format`], [`stamp`]), tested without a camera.

#![forbid(unsafe_code)]

use std::sync::atomic::AtomicBool;

use anyhow::Result;

pub mod format;
pub mod pipe;
pub mod stamp;
pub mod v4l2;

#[cfg(test)]
mod tests;

/// A device or pipe that yields converted frames, one blocking call at a time.
pub trait Capture: Send + 'static {
    /// Blocks until the next frame, writes it (dense, in the published pixel format) into
    /// `pixels` and returns its mid-exposure stamp (CLOCK_MONOTONIC, ns). `Ok(None)` when
    /// `stop` was raised while waiting. An error ends the capture (and the camera process,
    /// which the launcher restarts).
    fn next(&mut self, pixels: &mut [u8], stop: &AtomicBool) -> Result<Option<u64>>;
    /// The capture's own counters (driver drops, restarts, stamps taken on read), written into
    /// `out` (cleared first): the camera reads them after every frame, under the lock of the
    /// frame's slot, so the list is written into a buffer it keeps instead of a new `Vec`.
    fn counters(&self, out: &mut Vec<(&'static str, u64)>);
    /// What ends a [`Capture::next`] blocked in a read, called from another thread when the
    /// source stops (a pipe's command is terminated); `None` when `next` wakes by itself
    /// often enough to see `stop`.
    fn interrupter(&self) -> Option<Box<dyn Fn() + Send>> {
        None
    }
}

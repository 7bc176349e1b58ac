//! A live frame source: a device or a pipe read by a thread of its own, which converts each
//! frame and leaves the newest in a one-frame slot, then rings the camera loop's [`Doorbell`].
//! The loop copies the slot into loaned shared memory and publishes it.
//!
//! Why a thread: a pipe read and a V4L2 dequeue block, and the camera loop must stay free for
//! its status. Why one slot: a frame that waits is a frame whose bearing is late; when the loop
//! falls behind, the older frame is replaced by the newer and counted (`frames_replaced`), so
//! the published frame is always the newest, never a backlog.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use anyhow::{Result, anyhow};
use emtrack_bus::event_loop::Doorbell;
use emtrack_msgs::{FrameHeader, VERSION};

use emtrack_capture::Capture;

use crate::{FrameSource, PoseRole, SourceOutput};

/// What the published frames are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LiveFormat {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// [`emtrack_msgs::pixel_format`].
    pub pixel_format: u32,
    /// Bytes a pixel.
    pub bytes_per_pixel: u32,
    /// Exposure in the headers, µs, or [`emtrack_msgs::EXPOSURE_AUTO`].
    pub exposure_us: u32,
}

impl LiveFormat {
    /// Bytes of one published frame.
    pub fn frame_bytes(&self) -> usize {
        self.width as usize * self.height as usize * self.bytes_per_pixel as usize
    }
}

/// The slot the capture thread fills and the loop empties.
#[derive(Default)]
struct Slot {
    pixels: Vec<u8>,
    stamp_ns: u64,
    /// A frame is waiting.
    fresh: bool,
    /// Frames the thread put in the slot.
    captured: u64,
    /// Waiting frames replaced by a newer one before the loop took them.
    replaced: u64,
    /// The capture's counters as of its last frame.
    counters: Vec<(&'static str, u64)>,
    /// Why the capture ended, once it did.
    failure: Option<String>,
}

/// A [`FrameSource`] fed by a capture thread.
pub struct LiveSource {
    format: LiveFormat,
    slot: Arc<Mutex<Slot>>,
    doorbell: Doorbell,
    stop: Arc<AtomicBool>,
    interrupt: Option<Box<dyn Fn() + Send>>,
    /// Disconnected when the capture thread has ended (its sender is dropped with it).
    ended: std::sync::mpsc::Receiver<()>,
}

/// How long dropping a live source waits for its capture thread to release the device (or to
/// stop and reap a pipe's command).
const CAPTURE_STOP_WAIT: std::time::Duration = std::time::Duration::from_secs(2);

/// Reports a panicking capture thread as the capture's end, so the camera process fails (and
/// is restarted by the launcher) instead of living on without frames.
struct PanicReport {
    slot: Arc<Mutex<Slot>>,
    doorbell: Doorbell,
}

impl Drop for PanicReport {
    fn drop(&mut self) {
        if std::thread::panicking() {
            lock(&self.slot).failure = Some("the capture thread panicked".into());
            self.doorbell.ring();
        }
    }
}

fn lock(slot: &Mutex<Slot>) -> MutexGuard<'_, Slot> {
    // A panic in the capture thread leaves the slot consistent (each field is written whole).
    slot.lock().unwrap_or_else(|e| e.into_inner())
}

impl LiveSource {
    /// Starts the thread that runs `capture`.
    pub fn start(format: LiveFormat, capture: impl Capture) -> Result<Self> {
        let mut counters = Vec::new();
        capture.counters(&mut counters);
        let slot = Arc::new(Mutex::new(Slot {
            pixels: vec![0; format.frame_bytes()],
            counters,
            ..Slot::default()
        }));
        let doorbell = Doorbell::new()?;
        let stop = Arc::new(AtomicBool::new(false));
        let interrupt = capture.interrupter();
        let (ended_tx, ended) = std::sync::mpsc::channel::<()>();
        {
            let (slot, doorbell, stop) = (slot.clone(), doorbell.clone(), stop.clone());
            std::thread::Builder::new()
                .name("capture".into())
                .spawn(move || {
                    // Dropped last (locals drop in reverse order): after the capture, whose
                    // drop releases the device or reaps the command.
                    let _ended = ended_tx;
                    let mut capture = capture;
                    let _report = PanicReport {
                        slot: slot.clone(),
                        doorbell: doorbell.clone(),
                    };
                    let mut pixels = vec![0; format.frame_bytes()];
                    loop {
                        let next = capture.next(&mut pixels, &stop);
                        let mut s = lock(&slot);
                        // Into the slot's own list: no allocation per frame under the lock.
                        capture.counters(&mut s.counters);
                        match next {
                            Ok(Some(stamp_ns)) => {
                                std::mem::swap(&mut s.pixels, &mut pixels);
                                s.stamp_ns = stamp_ns;
                                s.replaced += u64::from(s.fresh);
                                s.fresh = true;
                                s.captured += 1;
                            }
                            Ok(None) => break,
                            Err(e) => {
                                s.failure = Some(format!("{e:#}"));
                                drop(s);
                                doorbell.ring();
                                break;
                            }
                        }
                        drop(s);
                        doorbell.ring();
                    }
                })?;
        }
        Ok(Self {
            format,
            slot,
            doorbell,
            stop,
            interrupt,
            ended,
        })
    }
}

impl Drop for LiveSource {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(interrupt) = &self.interrupt {
            interrupt();
        }
        // A bounded wait for the thread's end (its sender dropping), so the device is released
        // and a pipe's command reaped before the camera process exits; a capture stuck in the
        // kernel past the bound ends with the process.
        if let Err(std::sync::mpsc::RecvTimeoutError::Timeout) =
            self.ended.recv_timeout(CAPTURE_STOP_WAIT)
        {
            tracing::warn!(
                "the capture thread did not end within {CAPTURE_STOP_WAIT:?}; leaving it to the \
                 process exit"
            );
        }
    }
}

impl FrameSource for LiveSource {
    fn size(&self) -> (u32, u32) {
        (self.format.width, self.format.height)
    }

    fn frame_bytes(&self) -> usize {
        self.format.frame_bytes()
    }

    fn advance(&mut self, _now_ns: u64, out: &mut dyn SourceOutput) -> Result<()> {
        let mut s = lock(&self.slot);
        if let Some(why) = &s.failure {
            return Err(anyhow!("capture ended: {why}"));
        }
        if !s.fresh {
            return Ok(());
        }
        s.fresh = false;
        let header = FrameHeader {
            version: VERSION,
            pixel_format: self.format.pixel_format,
            seq: 0,
            stamp_ns: s.stamp_ns,
            width: self.format.width,
            height: self.format.height,
            stride: self.format.width * self.format.bytes_per_pixel,
            exposure_us: self.format.exposure_us,
            publish_ns: 0,
        };
        // Copied under the lock (tens of µs): the thread's next frame waits, never the loop.
        let pixels = &s.pixels;
        out.frame(header, &mut |dst| dst.copy_from_slice(pixels), None)
    }

    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        let s = lock(&self.slot);
        out.clear();
        out.extend([
            ("frames_captured", s.captured),
            ("frames_replaced", s.replaced),
        ]);
        out.extend(s.counters.iter().copied());
    }

    fn poses(&self) -> PoseRole {
        PoseRole::Neither
    }

    fn doorbell(&self) -> Option<Doorbell> {
        Some(self.doorbell.clone())
    }
}

//! `source = "v4l2"`: a UVC or CSI camera behind Video4Linux2, memory-mapped streaming.
//!
//! The device layer is thin on purpose: there is no camera on the machines that build and test
//! emtrack, so everything a device call returns is handed to pure, tested functions — the
//! format ([`super::format`]), the buffer flags and timestamp ([`super::stamp`]) and the
//! control read-back ([`exposure_mode`]). What was and was not run on hardware is in
//! `docs/camera.md`.
//!
//! The device calls are behind the crate feature `v4l2` ([`device`]): the `v4l` crate (0.14)
//! generates its kernel bindings with bindgen at build time, which needs libclang (Debian's
//! `libclang-dev`), and a camera binary for a vehicle is built with it
//! (`cargo build --release --features emtrack-camera/v4l2`; `.ci/run` builds and lints it). The
//! default build, the demo's, has no such system requirement and refuses `source = "v4l2"` with
//! that instruction. `v4l` was chosen over the bindgen-free crates because they either hide the
//! kernel's buffer timestamp (`linuxvideo`) or are a weeks-old fork (`moq-v4l`); an unsafe
//! ioctl layer of emtrack's own would be untestable here.

use std::path::PathBuf;

use anyhow::{Result, bail};
use serde::Deserialize;

use super::format::CaptureFormat;
use super::stamp::{ExposureTiming, kernel_stamp};

#[cfg(feature = "v4l2")]
mod device;
#[cfg(feature = "v4l2")]
pub use device::{V4l2Capture, open};

/// V4L2 control ids (`linux/v4l2-controls.h`).
pub mod cid {
    /// `V4L2_CID_AUTO_WHITE_BALANCE` (boolean).
    pub const AUTO_WHITE_BALANCE: u32 = 0x0098_090c;
    /// `V4L2_CID_EXPOSURE`: exposure in driver units (CSI sensor drivers: lines).
    pub const EXPOSURE: u32 = 0x0098_0911;
    /// `V4L2_CID_AUTOGAIN` (boolean).
    pub const AUTOGAIN: u32 = 0x0098_0912;
    /// `V4L2_CID_GAIN`.
    pub const GAIN: u32 = 0x0098_0913;
    /// `V4L2_CID_BACKLIGHT_COMPENSATION`.
    pub const BACKLIGHT_COMPENSATION: u32 = 0x0098_091c;
    /// `V4L2_CID_EXPOSURE_AUTO` (menu, [`super::EXPOSURE_MANUAL`] = manual).
    pub const EXPOSURE_AUTO: u32 = 0x009a_0901;
    /// `V4L2_CID_EXPOSURE_ABSOLUTE`: exposure in units of 100 µs (UVC).
    pub const EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
    /// `V4L2_CID_EXPOSURE_AUTO_PRIORITY` (boolean): may the frame rate drop for exposure.
    pub const EXPOSURE_AUTO_PRIORITY: u32 = 0x009a_0903;
}

/// `V4L2_EXPOSURE_MANUAL`, the value of [`cid::EXPOSURE_AUTO`] with every automatic exposure
/// mode off (`V4L2_EXPOSURE_AUTO` = 0, shutter priority 2 and aperture priority 3 keep one on).
pub const EXPOSURE_MANUAL: i64 = 1;

/// Settings of the V4L2 source.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct V4l2Config {
    /// The device, e.g. `/dev/video0` (a `/dev/v4l/by-id/…` link survives replugging).
    pub device: PathBuf,
    /// The capture format; width and height come from the camera model.
    pub format: CaptureFormat,
    /// Frame rate to ask for, Hz.
    pub frame_rate_hz: u32,
    /// Memory-mapped buffers (the driver's queue): enough that the driver never waits for us,
    /// few enough that none goes stale.
    #[serde(default = "default_buffers")]
    pub buffers: u32,
    /// Exposure time, µs: set through `EXPOSURE_ABSOLUTE` (100 µs units) when the camera has
    /// it; required unless `allow_auto_exposure`.
    pub exposure_us: Option<u32>,
    /// Exposure in the driver's own units (`V4L2_CID_EXPOSURE`, CSI drivers: lines), for a
    /// camera without `EXPOSURE_ABSOLUTE`; `exposure_us` still says how long that is.
    pub exposure_raw: Option<i64>,
    /// Analogue gain in the driver's units (`V4L2_CID_GAIN`); unset leaves the driver's value.
    pub gain: Option<i64>,
    /// Rolling-shutter readout, first row to last, µs (0: global shutter): moves a start-of-
    /// exposure or end-of-frame stamp to mid-exposure of the middle row.
    #[serde(default)]
    pub readout_us: u32,
    /// Run even if the camera keeps an automatic exposure or gain on: every strength is then
    /// flagged invalid and the estimator runs bearing-only.
    #[serde(default)]
    pub allow_auto_exposure: bool,
    /// For a driver whose buffers are not CLOCK_MONOTONIC: from mid-exposure to dequeue, ms,
    /// subtracted from the dequeue time.
    #[serde(default)]
    pub dequeue_latency_ms: f64,
}

fn default_buffers() -> u32 {
    4
}

/// The controls as the camera reports them after configuration (`None`: it has no such
/// control).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControlReadback {
    /// [`cid::EXPOSURE_AUTO`].
    pub exposure_auto: Option<i64>,
    /// [`cid::EXPOSURE_ABSOLUTE`], 100 µs units.
    pub exposure_absolute: Option<i64>,
    /// [`cid::AUTOGAIN`].
    pub autogain: Option<i64>,
    /// [`cid::AUTO_WHITE_BALANCE`].
    pub auto_white_balance: Option<i64>,
    /// [`cid::BACKLIGHT_COMPENSATION`].
    pub backlight_compensation: Option<i64>,
}

/// Whether the strength may be trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExposureMode {
    /// Exposure and gain fixed: frames carry this exposure, µs.
    Fixed(u32),
    /// An automatic control stays on and the config allows it: strengths invalid.
    Automatic,
}

/// The automatic controls `readback` shows still on.
pub fn automatic_controls(readback: &ControlReadback) -> Vec<&'static str> {
    let mut on = Vec::new();
    if readback.exposure_auto.is_some_and(|v| v != EXPOSURE_MANUAL) {
        on.push("exposure_auto");
    }
    if readback.autogain.is_some_and(|v| v != 0) {
        on.push("autogain");
    }
    if readback.backlight_compensation.is_some_and(|v| v != 0) {
        on.push("backlight_compensation");
    }
    on
}

/// Decides from the read-back controls whether the camera may run: refuses one that keeps
/// any automatic exposure control on (or whose exposure is unknown) unless
/// `allow_auto_exposure`. White balance does not touch a mono sensor's gray value, but a
/// UVC colour camera's luma depends on it: it is refused too.
pub fn exposure_mode(
    readback: &ControlReadback,
    exposure_us: Option<u32>,
    allow_auto_exposure: bool,
) -> Result<ExposureMode> {
    let mut on = automatic_controls(readback);
    if readback.auto_white_balance.is_some_and(|v| v != 0) {
        on.push("auto_white_balance");
    }
    let exposure = readback
        .exposure_absolute
        .map(|units| (units.clamp(0, u32::MAX as i64 / 100) * 100) as u32)
        .or(exposure_us);
    match (on.is_empty(), exposure) {
        (true, Some(us)) if us > 0 && us != emtrack_msgs::EXPOSURE_AUTO => {
            Ok(ExposureMode::Fixed(us))
        }
        _ if allow_auto_exposure => Ok(ExposureMode::Automatic),
        (true, _) => bail!(
            "v4l2: the exposure time is unknown: set `exposure_us` (and `exposure_raw` for a \
             camera without EXPOSURE_ABSOLUTE), or `allow_auto_exposure = true` to run \
             bearing-only"
        ),
        (false, _) => bail!(
            "v4l2: the camera keeps {} on, so its gray value is not proportional to the \
             received power; emtrack refuses to start (set `allow_auto_exposure = true` to run \
             bearing-only, every strength flagged invalid)",
            on.join(", ")
        ),
    }
}

/// The mid-exposure stamp of a buffer with `flags` and kernel time `stamp_ns`, dequeued at
/// `dequeued_ns`: the kernel's own when it is CLOCK_MONOTONIC, else the dequeue time minus the
/// configured latency (the `bool` says which).
pub fn buffer_stamp(
    flags: u32,
    stamp_ns: u64,
    dequeued_ns: u64,
    timing: &ExposureTiming,
    dequeue_latency_ns: u64,
) -> (u64, bool) {
    match kernel_stamp(flags) {
        Some(instant) => (timing.mid_exposure_ns(stamp_ns, instant), true),
        None => (dequeued_ns.saturating_sub(dequeue_latency_ns), false),
    }
}

/// What [`open`] found and set.
pub struct Opened {
    /// The streaming capture.
    pub capture: V4l2Capture,
    /// Exposure mode from the read-back controls.
    pub mode: ExposureMode,
}

/// The V4L2 capture of a build without the `v4l2` feature: there is none.
#[cfg(not(feature = "v4l2"))]
pub enum V4l2Capture {}

#[cfg(not(feature = "v4l2"))]
impl crate::Capture for V4l2Capture {
    fn next(
        &mut self,
        _pixels: &mut [u8],
        _stop: &std::sync::atomic::AtomicBool,
    ) -> Result<Option<u64>> {
        match *self {}
    }

    fn counters(&self, _out: &mut Vec<(&'static str, u64)>) {
        match *self {}
    }
}

/// Refuses, saying how to build a camera that can open a V4L2 device.
#[cfg(not(feature = "v4l2"))]
pub fn open(config: &V4l2Config, _width: u32, _height: u32) -> Result<Opened> {
    bail!(
        "v4l2: this emtrack-camera was built without V4L2 support, so it cannot open {}: build \
         it with `cargo build --release --features emtrack-camera/v4l2` (needs libclang: \
         apt-get install libclang-dev)",
        config.device.display()
    )
}

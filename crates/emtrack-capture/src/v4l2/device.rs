//! The V4L2 device calls (crate feature `v4l2`): open, format, rate, controls and read-back,
//! memory-mapped streaming. Everything a call returns goes through the pure functions of
//! [`super`] and [`crate::stamp`].

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use emtrack_bus::monotonic_ns;
use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture as _;
use v4l::{Device, FourCC};

use super::{
    ControlReadback, EXPOSURE_MANUAL, ExposureMode, Opened, V4l2Config, automatic_controls,
    buffer_stamp, cid, exposure_mode,
};
use crate::Capture;
use crate::format::CaptureFormat;
use crate::stamp::{DriverSequence, ExposureTiming, buf_flags, timeval_ns};

/// A configured, streaming V4L2 camera.
pub struct V4l2Capture {
    stream: Stream<'static>,
    format: CaptureFormat,
    width: usize,
    height: usize,
    bytes_per_line: usize,
    timing: ExposureTiming,
    dequeue_latency_ns: u64,
    sequence: DriverSequence,
    /// Buffers the driver flagged `V4L2_BUF_FLAG_ERROR` (skipped).
    error_buffers: u64,
    /// Frames stamped on dequeue because the driver's stamp was not CLOCK_MONOTONIC.
    stamped_on_dequeue: u64,
    /// Buffers whose contents could not be converted (short or mis-sized).
    convert_failures: u64,
}

fn read(dev: &Device, id: u32) -> Option<i64> {
    match dev.control(id).ok()?.value {
        v4l::control::Value::Integer(v) => Some(v),
        v4l::control::Value::Boolean(b) => Some(i64::from(b)),
        _ => None,
    }
}

fn set(dev: &Device, id: u32, name: &str, value: i64) -> Result<()> {
    dev.set_control(v4l::control::Control {
        id,
        value: v4l::control::Value::Integer(value),
    })
    .with_context(|| format!("v4l2: setting {name} = {value}"))
}

/// Opens `config.device` for `width × height`, sets the format, rate and controls, reads them
/// back and decides the exposure mode.
pub fn open(config: &V4l2Config, width: u32, height: u32) -> Result<Opened> {
    let dev = Device::with_path(&config.device)
        .with_context(|| format!("v4l2: opening {}", config.device.display()))?;
    let caps = dev.query_caps().context("v4l2: VIDIOC_QUERYCAP")?;
    let need = v4l::capability::Flags::VIDEO_CAPTURE | v4l::capability::Flags::STREAMING;
    if !caps.capabilities.contains(need) {
        bail!(
            "v4l2: {} ({}) is not a streaming single-planar capture device: {}",
            config.device.display(),
            caps.card,
            caps.capabilities
        );
    }
    let mut fmt = dev.format().context("v4l2: VIDIOC_G_FMT")?;
    fmt.width = width;
    fmt.height = height;
    fmt.fourcc = FourCC::new(&config.format.fourcc());
    let got = dev.set_format(&fmt).context("v4l2: VIDIOC_S_FMT")?;
    if got.width != width || got.height != height || got.fourcc.repr != config.format.fourcc() {
        bail!(
            "v4l2: asked {}×{} {:?}, the driver chose {}×{} {}: the camera model and the \
             format must be one the camera offers (`v4l2-ctl --list-formats-ext`)",
            width,
            height,
            String::from_utf8_lossy(&config.format.fourcc()),
            got.width,
            got.height,
            got.fourcc
        );
    }
    let bytes_per_line = got.stride as usize;
    config.format.check(
        width as usize,
        height as usize,
        bytes_per_line,
        got.size as usize,
    )?;
    dev.set_params(&v4l::video::capture::Parameters::with_fps(
        config.frame_rate_hz,
    ))
    .context("v4l2: VIDIOC_S_PARM (frame rate)")?;

    let has = |id| read(&dev, id).is_some();
    if has(cid::EXPOSURE_AUTO) {
        set(&dev, cid::EXPOSURE_AUTO, "exposure_auto", EXPOSURE_MANUAL)?;
    }
    if has(cid::EXPOSURE_AUTO_PRIORITY) {
        set(
            &dev,
            cid::EXPOSURE_AUTO_PRIORITY,
            "exposure_auto_priority",
            0,
        )?;
    }
    if has(cid::AUTOGAIN) {
        set(&dev, cid::AUTOGAIN, "autogain", 0)?;
    }
    if has(cid::AUTO_WHITE_BALANCE) {
        set(&dev, cid::AUTO_WHITE_BALANCE, "auto_white_balance", 0)?;
    }
    if has(cid::BACKLIGHT_COMPENSATION) {
        set(
            &dev,
            cid::BACKLIGHT_COMPENSATION,
            "backlight_compensation",
            0,
        )?;
    }
    if let Some(us) = config.exposure_us
        && has(cid::EXPOSURE_ABSOLUTE)
    {
        set(
            &dev,
            cid::EXPOSURE_ABSOLUTE,
            "exposure_absolute",
            i64::from(us.div_ceil(100)),
        )?;
    }
    if let Some(raw) = config.exposure_raw {
        set(&dev, cid::EXPOSURE, "exposure", raw)?;
    }
    if let Some(gain) = config.gain {
        set(&dev, cid::GAIN, "gain", gain)?;
    }
    let readback = ControlReadback {
        exposure_auto: read(&dev, cid::EXPOSURE_AUTO),
        exposure_absolute: read(&dev, cid::EXPOSURE_ABSOLUTE),
        autogain: read(&dev, cid::AUTOGAIN),
        auto_white_balance: read(&dev, cid::AUTO_WHITE_BALANCE),
        backlight_compensation: read(&dev, cid::BACKLIGHT_COMPENSATION),
    };
    tracing::info!(
        ?readback,
        gain = read(&dev, cid::GAIN),
        "v4l2 controls read back"
    );
    let mode = exposure_mode(&readback, config.exposure_us, config.allow_auto_exposure)?;
    let exposure_us = match mode {
        ExposureMode::Fixed(us) => us,
        ExposureMode::Automatic => {
            tracing::warn!(
                on = ?automatic_controls(&readback),
                "v4l2: automatic exposure allowed: every strength is flagged invalid, the \
                 estimator runs bearing-only"
            );
            config.exposure_us.unwrap_or(0)
        }
    };
    // The stream holds the device's handle (an `Arc`): the descriptor stays open with it.
    let mut stream = Stream::with_buffers(&dev, Type::VideoCapture, config.buffers.max(2))
        .context("v4l2: VIDIOC_REQBUFS / mmap")?;
    // Wakes at least every 200 ms to see the stop flag.
    stream.set_timeout(Duration::from_millis(200));
    Ok(Opened {
        capture: V4l2Capture {
            stream,
            format: config.format,
            width: width as usize,
            height: height as usize,
            bytes_per_line,
            timing: ExposureTiming {
                exposure_us,
                readout_us: config.readout_us,
            },
            dequeue_latency_ns: (config.dequeue_latency_ms.max(0.0) * 1e6) as u64,
            sequence: DriverSequence::default(),
            error_buffers: 0,
            stamped_on_dequeue: 0,
            convert_failures: 0,
        },
        mode,
    })
}

impl Capture for V4l2Capture {
    fn next(&mut self, pixels: &mut [u8], stop: &AtomicBool) -> Result<Option<u64>> {
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
            let (data, meta) = match self.stream.next() {
                Ok(next) => next,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(e).context("v4l2: VIDIOC_DQBUF"),
            };
            let dequeued_ns = monotonic_ns();
            let flags: u32 = meta.flags.into();
            self.sequence.see(meta.sequence);
            if flags & buf_flags::ERROR != 0 {
                self.error_buffers += 1;
                continue;
            }
            let used = (meta.bytesused as usize).min(data.len());
            if let Err(e) = self.format.convert(
                &data[..used],
                self.width,
                self.height,
                self.bytes_per_line,
                pixels,
            ) {
                self.convert_failures += 1;
                tracing::warn!("v4l2: {e}");
                continue;
            }
            let kernel_ns = timeval_ns(meta.timestamp.sec, meta.timestamp.usec);
            let (stamp, from_kernel) = buffer_stamp(
                flags,
                kernel_ns,
                dequeued_ns,
                &self.timing,
                self.dequeue_latency_ns,
            );
            if !from_kernel {
                self.stamped_on_dequeue += 1;
                if self.stamped_on_dequeue == 1 {
                    tracing::warn!(
                        flags = format!("{flags:#x}"),
                        "v4l2: the driver's timestamps are not CLOCK_MONOTONIC: stamping on \
                         dequeue minus dequeue_latency_ms"
                    );
                }
            }
            return Ok(Some(stamp));
        }
    }

    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.clear();
        out.extend([
            ("dropped_at_driver", self.sequence.dropped),
            ("driver_sequence_resets", self.sequence.resets),
            ("driver_error_buffers", self.error_buffers),
            ("stamped_on_dequeue", self.stamped_on_dequeue),
            ("convert_failures", self.convert_failures),
        ]);
    }
}

//! `source = "pipe"`: raw frames from the standard output of a command, for cameras whose
//! driver is not plain V4L2 (`rpicam-vid --codec yuv420 -o -`, `gst-launch-1.0 … ! fdsink`,
//! `ffmpeg … -f rawvideo -`). A pipe carries no timestamps, so a frame is stamped when its last
//! byte is read, minus the configured latency from mid-exposure to that read. A command that
//! exits is started again after a back-off, and counted.

use std::io::Read;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use emtrack_bus::monotonic_ns;
use serde::Deserialize;

use super::format::CaptureFormat;
use crate::Capture;

/// Settings of the pipe source.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipeConfig {
    /// The command and its arguments, run without a shell, in the camera's working directory.
    pub command: Vec<String>,
    /// What it writes: frames of the camera model's size, rows packed.
    pub format: CaptureFormat,
    /// From mid-exposure to the frame's last byte read, ms: subtracted from the read time.
    /// Measure it once per camera (a flashing LED filmed beside a monotonic clock).
    #[serde(default)]
    pub latency_ms: f64,
    /// The exposure the command fixes, µs. Absent: the command's camera runs automatic
    /// exposure, so its strengths are flagged invalid ([`emtrack_msgs::EXPOSURE_AUTO`]).
    pub exposure_us: Option<u32>,
    /// First wait before restarting a command that exited, ms; doubles up to 5 s while the
    /// command keeps exiting before its first frame.
    #[serde(default = "default_backoff")]
    pub restart_backoff_ms: u64,
}

fn default_backoff() -> u64 {
    500
}

impl PipeConfig {
    /// Checks the settings.
    pub fn validated(self) -> Result<Self> {
        if self.command.is_empty() || self.command[0].is_empty() {
            bail!("pipe: `command` needs at least the program to run");
        }
        if !self.latency_ms.is_finite() || !(0.0..=1000.0).contains(&self.latency_ms) {
            bail!(
                "pipe: latency_ms must be within 0..=1000, not {}",
                self.latency_ms
            );
        }
        if self.exposure_us == Some(0) || self.exposure_us == Some(emtrack_msgs::EXPOSURE_AUTO) {
            bail!(
                "pipe: exposure_us must be a fixed exposure time in µs (leave it out for automatic exposure)"
            );
        }
        Ok(self)
    }
}

/// The running command.
struct Running {
    child: Child,
    stdout: ChildStdout,
}

/// A command whose standard output is read frame by frame.
pub struct PipeCapture {
    config: PipeConfig,
    width: usize,
    height: usize,
    raw: Vec<u8>,
    running: Option<Running>,
    /// The running command's pid (0: none), for [`Capture::interrupter`] on another thread.
    pid: Arc<AtomicU32>,
    backoff: Duration,
    /// Times the command was started.
    starts: u64,
    /// Times it exited (or closed its output) and was started again.
    restarts: u64,
    /// Bytes of a frame the command had written when it exited (that frame is lost).
    partial_bytes: u64,
    /// Frames that could not be converted (never expected: the geometry is checked up front).
    convert_failures: u64,
}

impl PipeCapture {
    /// A capture of `width × height` frames; the command starts on the first [`Capture::next`].
    pub fn new(config: PipeConfig, width: usize, height: usize) -> Result<Self> {
        let config = config.validated()?;
        let bpl = config.format.min_bytes_per_line(width);
        config.format.check(width, height, bpl, usize::MAX)?;
        Ok(Self {
            raw: vec![0; config.format.frame_bytes(height, bpl)],
            backoff: Duration::from_millis(config.restart_backoff_ms),
            config,
            width,
            height,
            running: None,
            pid: Arc::new(AtomicU32::new(0)),
            starts: 0,
            restarts: 0,
            partial_bytes: 0,
            convert_failures: 0,
        })
    }

    fn start(&mut self) -> Result<()> {
        let mut child = Command::new(&self.config.command[0])
            .args(&self.config.command[1..])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("pipe: starting {:?}", self.config.command))?;
        let stdout = child.stdout.take().context("pipe: no standard output")?;
        self.starts += 1;
        self.pid.store(child.id(), Ordering::Relaxed);
        tracing::info!(pid = child.id(), command = ?self.config.command, "pipe command started");
        self.running = Some(Running { child, stdout });
        Ok(())
    }

    /// Stops and reaps the command, if it runs.
    fn stop_child(&mut self) -> Option<std::process::ExitStatus> {
        let mut r = self.running.take()?;
        // SIGKILL: the command holds nothing that needs a clean shutdown, it only writes to
        // our pipe (and exits on SIGPIPE once we are gone).
        let _ = r.child.kill();
        let status = r.child.wait().ok();
        self.pid.store(0, Ordering::Relaxed);
        status
    }

    /// Reads one whole frame into `self.raw`: `Ok(false)` when the command's output ended.
    fn read_frame(&mut self) -> Result<bool> {
        let Some(r) = self.running.as_mut() else {
            return Ok(false);
        };
        let mut got = 0;
        while got < self.raw.len() {
            match r.stdout.read(&mut self.raw[got..]) {
                Ok(0) => {
                    self.partial_bytes += got as u64;
                    return Ok(false);
                }
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    tracing::warn!("pipe: reading the command's output: {e}");
                    self.partial_bytes += got as u64;
                    return Ok(false);
                }
            }
        }
        Ok(true)
    }
}

impl Drop for PipeCapture {
    fn drop(&mut self) {
        self.stop_child();
    }
}

impl Capture for PipeCapture {
    fn next(&mut self, pixels: &mut [u8], stop: &AtomicBool) -> Result<Option<u64>> {
        loop {
            if stop.load(Ordering::Relaxed) {
                self.stop_child();
                return Ok(None);
            }
            if self.running.is_none() {
                self.start()?;
            }
            if self.read_frame()? {
                let stamp = monotonic_ns().saturating_sub((self.config.latency_ms * 1e6) as u64);
                let bpl = self.config.format.min_bytes_per_line(self.width);
                if let Err(e) =
                    self.config
                        .format
                        .convert(&self.raw, self.width, self.height, bpl, pixels)
                {
                    self.convert_failures += 1;
                    tracing::warn!("pipe: {e}");
                    continue;
                }
                self.backoff = Duration::from_millis(self.config.restart_backoff_ms);
                return Ok(Some(stamp));
            }
            let status = self.stop_child();
            if stop.load(Ordering::Relaxed) {
                return Ok(None);
            }
            self.restarts += 1;
            tracing::warn!(
                ?status,
                restarts = self.restarts,
                backoff_ms = self.backoff.as_millis() as u64,
                "pipe command ended; starting it again"
            );
            // A back-off, not a synchronization: it only spaces the restarts of a command
            // that keeps failing.
            std::thread::sleep(self.backoff);
            self.backoff = (self.backoff * 2).min(Duration::from_secs(5));
        }
    }

    fn interrupter(&self) -> Option<Box<dyn Fn() + Send>> {
        let pid = self.pid.clone();
        Some(Box::new(move || {
            let pid = pid.load(Ordering::Relaxed);
            if pid != 0 {
                // The reader then sees the end of the output and the stop flag.
                let _ = nix::sys::signal::kill(
                    nix::unistd::Pid::from_raw(pid as i32),
                    nix::sys::signal::Signal::SIGTERM,
                );
            }
        }))
    }

    fn counters(&self, out: &mut Vec<(&'static str, u64)>) {
        out.clear();
        out.extend([
            ("pipe_starts", self.starts),
            ("pipe_restarts", self.restarts),
            ("pipe_partial_bytes", self.partial_bytes),
            ("pipe_convert_failures", self.convert_failures),
        ]);
    }
}

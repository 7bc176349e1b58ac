//! The detector process: for every frame on `<ns>/<sensor>/frame`, exactly one `Measurement` on
//! `<ns>/<sensor>/measurement` (the per-frame logic is `emtrack-frontend`'s
//! [`FrameDetector`]), read in place from shared memory; with `[candidates]`, also one list of
//! every candidate spot on `<ns>/<sensor>/candidates`; with `[patch]`, a low-rate image patch
//! on `<ns>/<sensor>/patch` for remote viewers ([`patch`]).

#![forbid(unsafe_code)]

pub mod patch;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Result;
use emtrack_bus::event_loop::{Flow, Wake};
use emtrack_bus::service::{Context, Service, Sources};
use emtrack_bus::{BusConfig, FrameReceiver, Qos, Sender, StatusReporter, load_camera_info};
use emtrack_detect::{CandidateConfig, DetectorConfig};
use emtrack_frontend::FrameDetector;
use emtrack_msgs::candidates::CandidateList;
use emtrack_msgs::{ImagePatch, Measurement, reject_reason};
use serde::Deserialize;

/// The detector process's configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorServiceConfig {
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// Sensor whose frames are read.
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// ROS camera_info YAML of that camera.
    pub camera_info: PathBuf,
    /// Detection settings.
    #[serde(default)]
    pub detector: DetectorConfig,
    /// Report the process degraded when no frame arrived for this long, ms.
    #[serde(default = "default_deadline")]
    pub frame_deadline_ms: u64,
    /// Every candidate spot of each frame on `<ns>/<sensor>/candidates`; none without
    /// (`emtrack_detect::CandidateConfig`: `max_candidates`, `max_point_area`,
    /// `background_step`, `max_components`, `mask`).
    pub candidates: Option<CandidateConfig>,
    /// Low-rate image patches for remote viewers (`<ns>/<sensor>/patch`); none without.
    pub patch: Option<patch::PatchConfig>,
    /// Faults for tests of the accounting; never set in a real configuration.
    #[serde(default)]
    pub test_faults: TestFaults,
}

/// Faults a test injects to prove that the launcher's accounting can fail.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TestFaults {
    /// Every n-th frame received is dropped silently: its sequence number is taken (so no gap
    /// shows) but it is neither counted nor answered, a detector bug the accounting must
    /// catch; 0 never.
    pub skip_uncounted_every: u64,
}

fn default_deadline() -> u64 {
    500
}

/// `detector` with the candidate search of `[candidates]` on, or what is wrong with the table.
fn with_candidates(detector: FrameDetector, config: &CandidateConfig) -> Result<FrameDetector> {
    detector
        .with_candidates(config.clone())
        .map_err(|e| anyhow::anyhow!("[candidates] {e}"))
}

/// The detector's ports.
pub struct Ports {
    frames: FrameReceiver,
    measurements: Sender<Measurement>,
    candidates: Option<Sender<CandidateList>>,
    patches: Option<Sender<ImagePatch>>,
    deadline: Duration,
}

/// The detector's loop sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// Frames arrived (or none within the deadline).
    Frames,
}

/// The detector process.
pub struct Detector {
    detector: FrameDetector,
    patches: Option<patch::PatchCutter>,
    skip_every: u64,
    received: u64,
    degraded: bool,
}

impl Detector {
    /// Every frame waiting, measured and answered; the number drained.
    fn drain(&mut self, ports: &Ports, status: &StatusReporter) -> emtrack_bus::Result<usize> {
        let mut unsent = None;
        let drained = ports.frames.drain(|header, pixels| {
            self.received += 1;
            if self.skip_every > 0 && self.received.is_multiple_of(self.skip_every) {
                self.detector.skip_uncounted(header);
                return;
            }
            let (m, list) = self.detector.measure_all(header, pixels);
            if m.reject_reason == reject_reason::NONE
                && let (Some(cutter), Some(sender)) = (&mut self.patches, &ports.patches)
                && let Some(p) = cutter.cut(header, pixels, &m)
            {
                // A picture for people: a failed send is logged, never a failed frame.
                match sender.send(p) {
                    Ok(_) => self.detector.counters.detector.patches += 1,
                    Err(e) => tracing::warn!("image patch not sent: {e}"),
                }
            }
            // Counted before it is sent: a kill in between is a loss the launcher attributes
            // to the kill.
            status.record(self.detector.counters.list());
            // The candidates before the measurement: a multi-target estimator woken by the
            // measurement finds its frame's list already there.
            if let (Some(list), Some(sender)) = (list, &ports.candidates)
                && let Err(e) = sender.send(list)
            {
                unsent = Some(e);
            }
            match ports.measurements.send(m) {
                Ok(0) => self.detector.counters.front_end.measurements_unread += 1,
                Ok(_) => {}
                Err(e) => unsent = Some(e),
            }
        });
        status.record(self.detector.counters.list());
        unsent.map_or(drained, Err)
    }
}

impl Service for Detector {
    type Config = DetectorServiceConfig;
    type Ports = Ports;
    type Key = Key;
    const NAME: &'static str = "detector";
    const ABOUT: &'static str =
        "emtrack detector process: flare detection, one measurement per frame";

    fn bus(config: &Self::Config) -> &BusConfig {
        &config.bus
    }

    /// The camera model loads, and the candidate search and the patch settings hold.
    fn check(config: &Self::Config, dir: &Path) -> Result<()> {
        let camera = load_camera_info(&dir.join(&config.camera_info))?;
        if let Some(c) = &config.candidates {
            with_candidates(FrameDetector::new(camera, config.detector), c)?;
        }
        if let Some(p) = &config.patch {
            p.check()?;
        }
        Ok(())
    }

    fn open(config: Self::Config, cx: &Context<'_>) -> Result<(Ports, Self)> {
        let camera = load_camera_info(&config.camera_info)?;
        let ports = Ports {
            frames: FrameReceiver::open(cx.node, &cx.names.frame(&config.sensor)?)?,
            measurements: Sender::open(
                cx.node,
                &cx.names.measurement(&config.sensor)?,
                Qos::STREAM,
            )?,
            candidates: match config.candidates {
                Some(_) => Some(Sender::open(
                    cx.node,
                    &cx.names.candidates(&config.sensor)?,
                    Qos::STREAM,
                )?),
                None => None,
            },
            patches: match config.patch {
                Some(_) => Some(Sender::open(
                    cx.node,
                    &cx.names.patch(&config.sensor)?,
                    Qos::PATCH,
                )?),
                None => None,
            },
            deadline: Duration::from_millis(config.frame_deadline_ms),
        };
        let mut detector =
            FrameDetector::new(camera, config.detector).counting_from_frame_zero(cx.restart == 0);
        if let Some(c) = &config.candidates {
            detector = with_candidates(detector, c)?;
        }
        let skip_every = config.test_faults.skip_uncounted_every;
        if skip_every > 0 {
            tracing::warn!(
                every = skip_every,
                "test fault: frames dropped without being counted"
            );
        }
        Ok((
            ports,
            Self {
                // Started before its camera (the first incarnation): frames from 0 on were ours.
                detector,
                patches: config.patch.map(patch::PatchCutter::new),
                skip_every,
                received: 0,
                degraded: false,
            },
        ))
    }

    fn sources<'p>(
        ports: &'p Ports,
        sources: &mut Sources<'_, 'p, Key>,
    ) -> emtrack_bus::Result<()> {
        sources.input_with_deadline(Key::Frames, ports.frames.listener(), ports.deadline);
        Ok(())
    }

    fn wake(&mut self, ports: &Ports, wake: Wake<Key>, status: &StatusReporter) -> Result<Flow> {
        match wake {
            Wake::Input(_) => {
                self.degraded = false;
                self.drain(ports, status)?;
            }
            Wake::Silent(_) => {
                // No notification within the deadline: drain anyway, so a lost wake-up costs
                // latency, not frames (and is counted).
                let n = self.drain(ports, status)? as u64;
                if n > 0 {
                    let counted = &mut self.detector.counters.detector.received_on_deadline;
                    *counted += n;
                    if *counted == n {
                        tracing::warn!(n, "frames waiting without a notification");
                    }
                    return Ok(Flow::Continue);
                }
                if !self.degraded {
                    let ms = ports.deadline.as_millis() as u64;
                    tracing::warn!(ms, "no frame within the deadline");
                }
                self.degraded = true;
            }
            Wake::Tick(_) | Wake::ChildExited(_) => {}
        }
        Ok(Flow::Continue)
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.detector.counters.list().collect()
    }

    fn degraded(&self) -> bool {
        self.degraded
    }

    /// What the camera sent last before it stopped (it stops first) is still in the queue.
    fn finish(&mut self, ports: &Ports, status: &StatusReporter, failed: bool) -> Result<()> {
        if failed {
            return Ok(());
        }
        self.drain(ports, status)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(candidates: &str) -> Result<DetectorServiceConfig, toml::de::Error> {
        toml::from_str(&format!(
            "camera_info = \"camera.yaml\"\n[candidates]\n{candidates}"
        ))
    }

    fn checked(candidates: &str) -> Result<()> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        check(&config(candidates)?, &dir)
    }

    fn check(config: &DetectorServiceConfig, dir: &Path) -> Result<()> {
        <Detector as Service>::check(config, dir)
    }

    #[test]
    fn a_candidates_table_is_checked_key_by_key() {
        assert!(checked("max_candidates = 16\nmask = [[0, 400, 639, 479]]").is_ok());
        let typo = config("max_candidatez = 3").expect_err("a typo");
        assert!(typo.to_string().contains("max_candidatez"), "{typo}");
        for (table, says) in [
            ("max_candidates = 0", "max_candidates"),
            ("max_candidates = 65", "max_candidates"),
            ("mask = [[0, 0, 640, 10]]", "mask"),
            ("mask = [[10, 0, 5, 10]]", "mask"),
        ] {
            let e = checked(table).expect_err(table);
            assert!(format!("{e:#}").contains(says), "{table}: {e:#}");
        }
    }
}

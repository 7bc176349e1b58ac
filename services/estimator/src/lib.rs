//! The estimator process: subscribes to the sensor pose stream and the measurements, runs the
//! fusion stage of `emtrack-fusion` ([`Fusion`]: pose interpolation, the tracker, one
//! `Estimate` per measurement) and publishes each estimate on `<ns>/<target>/estimate`, with
//! what it was made from on `<ns>/<target>/estimator_input`.
//!
//! With `[multitarget]` it tracks every light instead of one: it reads each frame's candidate
//! list (`<ns>/<sensor>/candidates`) beside the measurement, runs the multi-target stage
//! ([`MultiFusion`]: gating, optimal assignment, M-of-N, deletion, a chosen track), publishes
//! every track on `<ns>/<target>/tracks`, and the chosen one as the single estimate, so every
//! consumer of one target follows the track the vehicle pursues.
//!
//! When measurements stop (the detector died, the camera stalled), the measurement input's
//! deadline fires and the track coasts: a predicted estimate with status `coasting` every
//! `coast_period_ms`, until the tracker declares it lost. Operator commands (forwarded by the
//! gateway) arrive on `<ns>/<target>/command` and are answered on `…/command_ack`.

#![forbid(unsafe_code)]

use std::path::Path;
use std::time::Duration;

use anyhow::Result;
use emtrack_bus::event_loop::{Flow, Wake};
use emtrack_bus::service::{Context, Service, Sources};
use emtrack_bus::{BusConfig, Qos, Receiver, Sampler, Sender, StatusReporter, monotonic_ns};
use emtrack_core::tracker::TrackerConfig;
use emtrack_fusion::{Answer, Fusion, FusionConfig, MultiFusion, MultiTargetSection, Stage};
use emtrack_msgs::candidates::CandidateList;
use emtrack_msgs::tracks::TrackList;
use emtrack_msgs::{CommandAck, Estimate, EstimatorInput, Measurement, SensorPose, TrackerCommand};
use serde::Deserialize;

/// The estimator process's configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// Sensor whose poses and measurements are fused.
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// Target name of the estimate service.
    #[serde(default = "emtrack_bus::names::defaults::target")]
    pub target: String,
    /// Tracker: estimator, noise model, initialization, gating, lifecycle.
    #[serde(default)]
    pub tracker: TrackerConfig,
    /// Poses kept for interpolation.
    #[serde(default = "default_history")]
    pub pose_history: usize,
    /// Largest extrapolation of the pose history allowed, ms.
    #[serde(default = "default_extrapolation")]
    pub max_pose_extrapolation_ms: f64,
    /// Largest gap between two poses that is still interpolated, ms.
    #[serde(default = "default_gap")]
    pub max_pose_gap_ms: f64,
    /// Without measurements, publish a coasting estimate this often, ms.
    #[serde(default = "default_coast")]
    pub coast_period_ms: u64,
    /// Track every light of the detector's candidate lists (the detector needs its
    /// `[candidates]`); one light, the measurement's, without.
    pub multitarget: Option<MultiTargetSection>,
}

// The fusion stage's own defaults: one definition, in `emtrack-fusion`.
fn default_history() -> usize {
    FusionConfig::default().pose_history
}
fn default_extrapolation() -> f64 {
    FusionConfig::default().max_pose_extrapolation_ms
}
fn default_gap() -> f64 {
    FusionConfig::default().max_pose_gap_ms
}
fn default_coast() -> u64 {
    100
}

impl EstimatorConfig {
    /// What the fusion stage is made from.
    pub fn fusion(&self) -> FusionConfig {
        FusionConfig {
            tracker: self.tracker,
            pose_history: self.pose_history,
            max_pose_extrapolation_ms: self.max_pose_extrapolation_ms,
            max_pose_gap_ms: self.max_pose_gap_ms,
        }
    }
}

/// The estimator's ports.
pub struct Ports {
    /// The pose stream, sampled when a measurement wakes the loop, not woken for: at 200 Hz
    /// that would be four context switches per frame for nothing.
    poses: Sampler<SensorPose>,
    measurements: Receiver<Measurement>,
    estimates: Sender<Estimate>,
    inputs: Sender<EstimatorInput>,
    commands: Receiver<TrackerCommand>,
    acks: Sender<CommandAck>,
    coast_period: Duration,
    /// `[multitarget]`: the candidate lists in (sampled when a measurement wakes the loop, as
    /// the poses are), every track out.
    multi: Option<(Sampler<CandidateList>, Sender<TrackList>)>,
}

/// The estimator's loop sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// Measurements arrived (or none for a coasting period).
    Measurements,
    /// Operator commands arrived.
    Commands,
}

/// The estimator process.
pub struct Estimator {
    /// One target, or every light (`[multitarget]`).
    stage: Box<dyn Stage>,
    /// No measurement for a coasting period: coasting, reported degraded.
    silent: bool,
}

impl Estimator {
    /// Publishes `e` (counted before it is sent: a kill in between is a loss the launcher
    /// attributes to the kill), then what it was made from; with `tracks`, every track first.
    fn send(
        &mut self,
        ports: &Ports,
        status: &StatusReporter,
        (mut e, tracks): Answer,
        m: Option<&Measurement>,
    ) -> emtrack_bus::Result<()> {
        let tracked = self.stage.track_counters();
        status.record(
            self.stage
                .counters()
                .list()
                .into_iter()
                .chain(tracked.iter().flat_map(|t| t.list())),
        );
        let now = monotonic_ns();
        if let (Some(mut list), Some((_, sender))) = (tracks, &ports.multi) {
            list.publish_ns = now;
            sender.send(list)?;
        }
        e.publish_ns = now;
        if ports.estimates.send(e)? == 0 {
            self.stage.unread();
        }
        ports.inputs.send(self.stage.input(&e, m))?;
        Ok(())
    }

    fn drain_poses(&mut self, ports: &Ports) {
        let stage = &mut self.stage;
        if let Err(e) = ports.poses.drain(|p| stage.pose(p)) {
            tracing::warn!("reading poses: {e}");
        }
    }

    fn drain_candidates(&mut self, ports: &Ports) {
        let stage = &mut self.stage;
        if let Some((lists, _)) = &ports.multi
            && let Err(e) = lists.drain(|l| stage.candidates(l))
        {
            tracing::warn!("reading candidate lists: {e}");
        }
    }

    /// Every measurement waiting, answered; the number answered.
    fn answer(&mut self, ports: &Ports, status: &StatusReporter) -> emtrack_bus::Result<usize> {
        self.drain_poses(ports);
        let now = monotonic_ns();
        let mut unsent = None;
        let drained = ports.measurements.drain(|m| {
            // Poses first, before every measurement: the newest then bracket it, and what it
            // was fused with is exactly what had arrived just before it, as its
            // `EstimatorInput` says (a replay that publishes those poses and then the frame
            // reproduces it, even when the next frame's measurement arrives during this drain).
            self.drain_poses(ports);
            // The frame's candidate list was published before its measurement.
            self.drain_candidates(ports);
            let (mut e, tracks) = self.stage.measurement(m, now);
            e.frame_publish_ns = m.frame_publish_ns;
            if let Err(err) = self.send(ports, status, (e, tracks), Some(m)) {
                unsent = Some(err);
            }
        });
        unsent.map_or(drained, Err)
    }
}

impl Service for Estimator {
    type Config = EstimatorConfig;
    type Ports = Ports;
    type Key = Key;
    const NAME: &'static str = "estimator";
    const ABOUT: &'static str =
        "emtrack estimator process: bearing-strength tracking, one estimate per measurement";

    fn bus(config: &Self::Config) -> &BusConfig {
        &config.bus
    }

    /// The tracker accepts the configuration.
    fn check(config: &Self::Config, _dir: &Path) -> Result<()> {
        Fusion::new(&config.fusion())?;
        if let Some(section) = &config.multitarget {
            MultiFusion::new(&config.fusion(), section, "check", 0)
                .map_err(|e| anyhow::anyhow!("[multitarget] {e}"))?;
        }
        Ok(())
    }

    fn open(config: Self::Config, cx: &Context<'_>) -> Result<(Ports, Self)> {
        let (n, node) = (cx.names, cx.node);
        let ports = Ports {
            poses: Sampler::open(node, &n.pose(&config.sensor)?, Qos::POSE)?,
            measurements: Receiver::open(node, &n.measurement(&config.sensor)?, Qos::STREAM)?,
            estimates: Sender::open(node, &n.estimate(&config.target)?, Qos::STREAM)?,
            inputs: Sender::open(node, &n.estimator_input(&config.target)?, Qos::STREAM)?,
            commands: Receiver::open(node, &n.command(&config.target)?, Qos::LATEST)?,
            acks: Sender::open(node, &n.command_ack(&config.target)?, Qos::LATEST)?,
            coast_period: Duration::from_millis(config.coast_period_ms),
            multi: match config.multitarget {
                Some(_) => Some((
                    Sampler::open(node, &n.candidates(&config.sensor)?, Qos::STREAM)?,
                    Sender::open(node, &n.tracks(&config.target)?, Qos::TRACKS)?,
                )),
                None => None,
            },
        };
        // Started before its front end (the first incarnation): measurements from 0 on were ours.
        let first = cx.restart == 0;
        let stage: Box<dyn Stage> = match &config.multitarget {
            None => Box::new(Fusion::new(&config.fusion())?.counting_from_measurement_zero(first)),
            Some(section) => {
                let source = format!("{}/{}", config.bus.namespace, config.sensor);
                let epoch_ns = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_nanos() as u64);
                let multi = MultiFusion::new(&config.fusion(), section, &source, epoch_ns)
                    .map_err(|e| anyhow::anyhow!("[multitarget] {e}"))?;
                Box::new(multi.counting_from_measurement_zero(first))
            }
        };
        tracing::info!(
            filter = %config.tracker.filter,
            sensor = %config.sensor,
            target = %config.target,
            multitarget = config.multitarget.is_some(),
            "estimator up"
        );
        Ok((
            ports,
            Self {
                stage,
                silent: false,
            },
        ))
    }

    fn sources<'p>(
        ports: &'p Ports,
        sources: &mut Sources<'_, 'p, Key>,
    ) -> emtrack_bus::Result<()> {
        sources.input_with_deadline(
            Key::Measurements,
            ports.measurements.listener(),
            ports.coast_period,
        );
        sources.input(Key::Commands, ports.commands.listener());
        Ok(())
    }

    fn wake(&mut self, ports: &Ports, wake: Wake<Key>, status: &StatusReporter) -> Result<Flow> {
        match wake {
            Wake::Input(Key::Commands) => {
                let stage = &mut self.stage;
                let drained = ports.commands.drain(|c| {
                    let ack = stage.command(c);
                    if let Err(e) = ports.acks.send(ack) {
                        tracing::warn!(id = c.id, "command answer not sent: {e}");
                    }
                });
                if let Err(e) = drained {
                    tracing::warn!("reading commands: {e}");
                }
            }
            Wake::Input(Key::Measurements) => {
                self.silent = false;
                self.answer(ports, status)?;
            }
            Wake::Silent(_) => {
                // No notification for a coasting period: drain anyway before coasting, so a
                // lost wake-up costs latency, not measurements (and is counted).
                let n = self.answer(ports, status)? as u64;
                if n > 0 {
                    self.stage.received_on_deadline(n);
                    if self.stage.counters().received_on_deadline == n {
                        tracing::warn!(n, "measurements waiting without a notification");
                    }
                    return Ok(Flow::Continue);
                }
                // Before the first measurement there is no track to coast, and the estimator
                // starts before the camera: that silence is the run starting, not a warning.
                if !self.silent && self.stage.counters().measurements > 0 {
                    let ms = ports.coast_period.as_millis() as u64;
                    tracing::warn!(ms, "no measurement: coasting");
                }
                self.silent = true;
                if let Some(answer) = self.stage.coast(monotonic_ns()) {
                    self.send(ports, status, answer, None)?;
                }
            }
            Wake::Tick(_) | Wake::ChildExited(_) => {}
        }
        Ok(Flow::Continue)
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        let tracked = self.stage.track_counters();
        let own = self.stage.counters().list();
        own.into_iter()
            .chain(tracked.iter().flat_map(|t| t.list()))
            .collect()
    }

    fn degraded(&self) -> bool {
        self.silent
    }

    /// The front end stops first: what it sent last is still in the queue.
    fn finish(&mut self, ports: &Ports, status: &StatusReporter, failed: bool) -> Result<()> {
        if failed {
            return Ok(());
        }
        self.answer(ports, status)?;
        Ok(())
    }
}

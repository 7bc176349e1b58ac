//! The planner process, an example consumer of the estimates: the pursuit guidance of
//! `emtrack-pursuit` ([`Guidance`]) turned into a velocity command on `<ns>/<vehicle>/cmd_vel`
//! for every estimate.
//!
//! The same guidance runs above either transport (`source = "iceoryx2"`, the default, on the
//! vehicle; `source = "zenoh"` on another machine): over Zenoh the planner reads the gateway's
//! bincode estimates and decimated pose, turns them back into the local [`Estimate`], and
//! publishes its command as JSON on `emtrack/<vehicle>/cmd_vel` on its own session (the
//! ground's): the vehicle's public endpoint is read-only, so ground tools read the commands
//! where the planner listens (`remote.listen`). A remote planner started before the vehicle
//! waits for it, and rides through a restart of the vehicle's gateway.

#![forbid(unsafe_code)]

use std::path::Path;

use anyhow::Result;
use emtrack_bus::event_loop::{Flow, Wake};
use emtrack_bus::service::{Context, Service, Sources};
use emtrack_bus::{BusConfig, Qos, Receiver, Sampler, Sender, StatusReporter};
use emtrack_msgs::counters::planner::Planner as Counters;
use emtrack_msgs::{Estimate, SensorPose, SequenceGaps, VelocityCommand};
use emtrack_pursuit::Guidance;
use serde::Deserialize;

/// Where the estimates come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The local iceoryx2 services (on the vehicle).
    #[default]
    Iceoryx2,
    /// A vehicle's gateway over Zenoh (anywhere).
    Zenoh,
}

/// How a remote planner reaches the vehicle.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RemoteSource {
    /// The vehicle's name in the Zenoh keys.
    pub vehicle: String,
    /// Endpoints to connect to (client mode, no scouting), e.g. `["tcp/127.0.0.1:7447"]`.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints the planner's own session listens on (then it is a peer, not a client), where
    /// ground tools read its commands: the vehicle's public endpoint is read-only and drops
    /// whatever a connecting peer puts on it, the planner's commands included.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Or a Zenoh JSON5 config.
    pub zenoh_config: Option<std::path::PathBuf>,
    /// How long to wait for the vehicle at the start, s; none: until it comes.
    pub wait_s: Option<f64>,
}

/// The planner process's configuration.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    /// Where the estimates come from.
    #[serde(default)]
    pub source: Source,
    /// The vehicle to follow when `source = "zenoh"`.
    pub remote: Option<RemoteSource>,
    /// iceoryx2 prefix and namespace.
    #[serde(default)]
    pub bus: BusConfig,
    /// Target whose estimates are followed.
    #[serde(default = "emtrack_bus::names::defaults::target")]
    pub target: String,
    /// Sensor whose pose is the vehicle's.
    #[serde(default = "emtrack_bus::names::defaults::sensor")]
    pub sensor: String,
    /// Vehicle name of the command service.
    #[serde(default = "emtrack_bus::names::defaults::vehicle")]
    pub vehicle: String,
    /// Guidance parameters.
    #[serde(default)]
    pub guidance: Guidance,
}

/// The local planner's ports.
pub struct Ports {
    estimates: Receiver<Estimate>,
    poses: Sampler<SensorPose>,
    commands: Sender<VelocityCommand>,
}

/// The local planner's loop source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// Estimates arrived.
    Estimates,
}

/// The planner on the vehicle: estimates and pose from iceoryx2, commands to iceoryx2.
pub struct Planner {
    guidance: Guidance,
    sensor: Option<[f64; 3]>,
    /// A planner that fell more than the stream's buffer behind (stopped, starved) loses the
    /// oldest estimates: counted from the gaps in their `seq`.
    gaps: SequenceGaps,
    counters: Counters,
}

impl Service for Planner {
    type Config = PlannerConfig;
    type Ports = Ports;
    type Key = Key;
    const NAME: &'static str = "planner";
    const ABOUT: &'static str =
        "emtrack planner: pursuit guidance from the estimates, one velocity command per estimate";

    fn bus(config: &Self::Config) -> &BusConfig {
        &config.bus
    }

    /// The guidance can fly, and a remote planner says where its vehicle is.
    fn check(config: &Self::Config, _dir: &Path) -> Result<()> {
        config.guidance.validated()?;
        if config.source == Source::Zenoh && config.remote.is_none() {
            anyhow::bail!("`source = \"zenoh\"` needs a [remote] table");
        }
        if let Some(w) = config.remote.as_ref().and_then(|r| r.wait_s) {
            anyhow::ensure!(
                w.is_finite() && w > 0.0 && w < 1e9,
                "`remote.wait_s` must be > 0 s, got {w}"
            );
        }
        Ok(())
    }

    fn open(config: Self::Config, cx: &Context<'_>) -> Result<(Ports, Self)> {
        let ports = Ports {
            estimates: Receiver::open(cx.node, &cx.names.estimate(&config.target)?, Qos::STREAM)?,
            poses: Sampler::open(cx.node, &cx.names.pose(&config.sensor)?, Qos::POSE)?,
            commands: Sender::open(cx.node, &cx.names.cmd_vel(&config.vehicle)?, Qos::LATEST)?,
        };
        Ok((
            ports,
            Self {
                guidance: config.guidance,
                sensor: None,
                gaps: SequenceGaps::new(false),
                counters: Counters::default(),
            },
        ))
    }

    fn sources<'p>(
        ports: &'p Ports,
        sources: &mut Sources<'_, 'p, Key>,
    ) -> emtrack_bus::Result<()> {
        sources.input(Key::Estimates, ports.estimates.listener());
        Ok(())
    }

    fn wake(&mut self, ports: &Ports, _: Wake<Key>, status: &StatusReporter) -> Result<Flow> {
        if let Err(e) = ports.poses.drain(|p| self.sensor = Some(p.position)) {
            tracing::warn!("reading poses: {e}");
        }
        let mut failure = None;
        let drained = ports.estimates.drain(|e| {
            self.counters.estimates += 1;
            self.gaps.see(e.seq);
            let cmd = self.guidance.command(e, self.sensor);
            self.counters.commands_valid += u64::from(cmd.valid);
            if let Err(err) = ports.commands.send(cmd) {
                failure = Some(err);
            }
        });
        self.counters.estimates_missed = self.gaps.missed();
        status.record(self.counters.list());
        drained?;
        failure.map_or(Ok(Flow::Continue), |e| Err(e.into()))
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        self.counters.list().to_vec()
    }
}

/// The remote planner: the same guidance over a vehicle's gateway, waiting for the vehicle
/// (bounded by `remote.wait_s`) and riding through a restart of its gateway.
pub fn run_remote(config: &PlannerConfig, remote: &RemoteSource) -> Result<()> {
    use emtrack_msgs::remote::{RemoteEstimate, RemotePose, RemoteVelocityCommand, from_bincode};
    let zenoh_config = emtrack_remote::client_config(
        remote.zenoh_config.as_deref(),
        &remote.connect,
        &remote.listen,
    )?;
    let keys = emtrack_remote::Keys::new(&remote.vehicle);
    emtrack_remote::runtime()?.block_on(async {
        let wait = remote.wait_s.map(std::time::Duration::from_secs_f64);
        let what = format!("vehicle `{}` at {:?}", remote.vehicle, remote.connect);
        let session = emtrack_remote::open_waiting(zenoh_config, &what, wait).await?;
        let zerr = |what: &'static str| move |e: zenoh::Error| anyhow::anyhow!("{what}: {e}");
        let estimates = session
            .declare_subscriber(keys.estimate_bincode(&config.target))
            .await
            .map_err(zerr("estimate subscriber"))?;
        let poses = session
            .declare_subscriber(keys.pose(&config.sensor))
            .await
            .map_err(zerr("pose subscriber"))?;
        let out = session
            .declare_publisher(keys.cmd_vel())
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .await
            .map_err(zerr("command publisher"))?;
        tracing::info!(vehicle = %remote.vehicle, "remote planner up");
        let stop = emtrack_remote::stop_signal();
        tokio::pin!(stop);
        let (mut sensor, mut n_est, mut n_valid, mut bad) = (None, 0u64, 0u64, 0u64);
        loop {
            tokio::select! {
                sample = poses.recv_async() => {
                    let Ok(sample) = sample else { break };
                    match serde_json::from_slice::<RemotePose>(&sample.payload().to_bytes()) {
                        Ok(p) => sensor = Some(p.position),
                        Err(_) => bad += 1,
                    }
                }
                sample = estimates.recv_async() => {
                    let Ok(sample) = sample else { break };
                    let Ok(remote_estimate) =
                        from_bincode::<RemoteEstimate>(&sample.payload().to_bytes())
                    else {
                        bad += 1;
                        continue;
                    };
                    n_est += 1;
                    let cmd = config.guidance.command(&Estimate::from(&remote_estimate), sensor);
                    n_valid += u64::from(cmd.valid);
                    let json = serde_json::to_vec(&RemoteVelocityCommand::from(&cmd))?;
                    out.put(json).await.map_err(zerr("command put"))?;
                }
                _ = &mut stop => break,
            }
        }
        tracing::info!(
            estimates = n_est,
            commands_valid = n_valid,
            undecodable = bad,
            "stopped"
        );
        session.close().await.map_err(zerr("closing the session"))?;
        Ok(())
    })
}

//! The `sim` source: a [`Multirotor`] flying the gate's setpoints, its pose published at
//! `pose_rate_hz` on this computer's clock.

use std::time::Duration;

use anyhow::Result;
use emtrack_bus::event_loop::{EventLoop, Flow, Wake};
use emtrack_bus::monotonic_ns;
use emtrack_core::frames::CameraMount;
use emtrack_core::geometry::Vec3;

use crate::gate::{CommandGate, Setpoint};
use crate::multirotor::Multirotor;
use crate::{Heading, Ports, VehicleConfig, YawMode, sensor_pose};

/// What the simulated vehicle did, for its counter board.
#[derive(Debug, Default)]
struct Tally {
    /// Poses published (the next pose's `seq`).
    poses: u64,
    /// Commands received.
    commands: u64,
    /// Clock ticks spent flying a command, holding, and released.
    flying: u64,
    holding: u64,
    released: u64,
}

impl Tally {
    fn counters(&self, gate: &CommandGate) -> Vec<(&'static str, u64)> {
        let mut c = crate::base_counters(self.poses, self.commands, gate);
        c.extend([
            ("ticks_flying", self.flying),
            ("ticks_holding", self.holding),
            ("ticks_released", self.released),
        ]);
        c
    }
}

/// The loop's sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Commands,
    Clock,
    Status,
}

/// Flies the simulated vehicle until SIGINT/SIGTERM.
pub(crate) fn fly(config: &VehicleConfig, ports: &Ports, mount: &CameraMount) -> Result<()> {
    let Ports {
        status,
        commands,
        estimates,
        poses,
    } = ports;
    let start_yaw = config.start_yaw_deg.to_radians();
    let mut vehicle = Multirotor::new(config.multirotor, Vec3::from(config.start_enu), start_yaw);
    let mut gate = CommandGate::new(config.gate, monotonic_ns());
    let mut tally = Tally::default();
    let mut heading = Heading::default();
    let mut last_step = monotonic_ns();
    status.ready(&tally.counters(&gate))?;
    let mut failure = None;
    let mut events = EventLoop::new();
    events
        .input(Key::Commands, commands.listener())
        .tick(
            Key::Clock,
            Duration::from_secs_f64(1.0 / config.pose_rate_hz),
        )?
        .tick(Key::Status, Duration::from_secs(1))?;
    events.run(|wake| {
        let now = monotonic_ns();
        match wake {
            Wake::Input(_) => {
                if let Err(e) = ports.offer_commands(&mut gate, now, &mut tally.commands) {
                    failure = Some(e);
                }
            }
            Wake::Tick(Key::Clock) => {
                if config.yaw == YawMode::TowardEstimate {
                    heading.update(estimates, &vehicle.position);
                }
                let velocity = match gate.setpoint(now) {
                    Setpoint::Velocity(v) => {
                        tally.flying += 1;
                        Some(v)
                    }
                    // The simulated autopilot's failsafe is a hover, as holding is.
                    Setpoint::Hold => {
                        tally.holding += 1;
                        None
                    }
                    Setpoint::Release => {
                        tally.released += 1;
                        None
                    }
                };
                let dt = now.saturating_sub(last_step) as f64 * 1e-9;
                last_step = now;
                let want_yaw = match config.yaw {
                    YawMode::Fixed => Some(start_yaw),
                    YawMode::TowardEstimate => heading.get(),
                };
                vehicle.step(dt, velocity, want_yaw);
                let pose = sensor_pose(
                    mount,
                    tally.poses,
                    now,
                    &vehicle.position,
                    &vehicle.attitude(),
                );
                match poses.send(pose) {
                    Ok(_) => tally.poses += 1,
                    Err(e) => failure = Some(e),
                }
                status.record(&tally.counters(&gate));
            }
            Wake::Tick(_) | Wake::Silent(_) | Wake::ChildExited(_) => {
                status.heartbeat(emtrack_msgs::process_state::READY, &tally.counters(&gate));
            }
        }
        Flow::stop_if(failure.is_some())
    })?;
    status.stopped(&tally.counters(&gate))?;
    failure.map_or(Ok(()), |e| Err(e.into()))
}

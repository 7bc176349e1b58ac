//! The `mavlink` source: a PX4 or ArduPilot autopilot flies the vehicle; emtrack reads its
//! pose and streams velocity setpoints to it as an onboard controller.
//!
//! - **Pose in**: `ODOMETRY` (PX4) or `ATTITUDE_QUATERNION` + `LOCAL_POSITION_NED`
//!   (ArduPilot), asked for at `pose_rate_hz` with `MAV_CMD_SET_MESSAGE_INTERVAL` whenever the
//!   autopilot's heartbeat appears, checked by [`decode::Decoder`], stamped on this computer's
//!   CLOCK_MONOTONIC through [`timesync::TimeSync`], composed with the camera mounting and
//!   published as the sensor pose.
//! - **Setpoints out**: while the [`crate::gate::CommandGate`] flies a command,
//!   `SET_POSITION_TARGET_LOCAL_NED` (`MAV_FRAME_LOCAL_NED`, type mask 0x0DC7: velocity only;
//!   0x09C7 adds the heading with `yaw = "toward_estimate"`) at `setpoint_rate_hz`; while it
//!   holds, zero velocity (still with the heading); once it releases, nothing, so the autopilot's own offboard-loss
//!   failsafe takes over (PX4: `COM_OF_LOSS_T`, then `COM_OBL_RC_ACT`; ArduPilot Guided: a
//!   velocity setpoint older than 3 s stops the vehicle).
//! - **Liveness**: a 1 Hz `HEARTBEAT` as `MAV_TYPE_ONBOARD_CONTROLLER`. When the autopilot's
//!   heartbeat has been silent for `heartbeat_timeout_s` the status is DEGRADED and no
//!   setpoint and no pose goes out until it is back; when it comes back (perhaps after a
//!   reboot) the clock offset and the last message times are measured afresh.
//!
//! emtrack never arms, takes off, lands or changes the flight mode: the only commands it
//! sends are `MAV_CMD_SET_MESSAGE_INTERVAL`. Putting the vehicle into Offboard (PX4) or Guided
//! (ArduPilot) is the pilot's decision.

pub mod decode;
pub mod link;
pub mod timesync;

use std::time::Duration;

use anyhow::Result;
use emtrack_bus::event_loop::{Doorbell, EventLoop, Flow, Wake};
use emtrack_bus::monotonic_ns;
use emtrack_core::frames::CameraMount;
use emtrack_core::geometry::Vec3;
use emtrack_msgs::process_state;
use mavlink::dialects::common::{MavMessage, MavResult};
use serde::Deserialize;

use crate::gate::{CommandGate, Setpoint};
use crate::{Heading, Ports, VehicleConfig, YawMode, sensor_pose};
use decode::{AutopilotKind, Decoded, Decoder, Rejection};
use link::{Link, Received};
use timesync::{Reply, TimeSync};

/// `[mavlink]`: the autopilot link.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MavlinkConfig {
    /// `udpin:0.0.0.0:14540` (PX4's onboard port; the autopilot sends first), `udpout:HOST:PORT`,
    /// `tcpout:HOST:PORT` (SITL), or `serial:/dev/ttyTHS1:921600`.
    pub connect: String,
    /// Which pose messages the autopilot sends.
    #[serde(default)]
    pub autopilot: AutopilotKind,
    /// The autopilot's system id: messages from any other system are counted and dropped.
    #[serde(default = "one")]
    pub system_id: u8,
    /// The autopilot's component id (`MAV_COMP_ID_AUTOPILOT1`): the same for other components.
    #[serde(default = "one")]
    pub component_id: u8,
    /// Our component id: `MAV_COMP_ID_ONBOARD_COMPUTER` (191). Our system id is the
    /// autopilot's, as for every component on one vehicle.
    #[serde(default = "onboard_computer")]
    pub own_component_id: u8,
    /// Setpoints per second while a command is flown (PX4 needs more than 2; 10–20 is usual).
    #[serde(default = "default_setpoint_rate")]
    pub setpoint_rate_hz: f64,
    /// Autopilot heartbeat silence after which the link counts as lost, s.
    #[serde(default = "default_heartbeat_timeout")]
    pub heartbeat_timeout_s: f64,
    /// Seconds between `TIMESYNC` requests.
    #[serde(default = "default_timesync_period")]
    pub timesync_period_s: f64,
    /// ArduPilot: the largest time between a position and the attitude it is paired with, ms.
    #[serde(default = "default_pair_gap")]
    pub max_pair_gap_ms: u32,
}

fn one() -> u8 {
    1
}
fn onboard_computer() -> u8 {
    191
}
fn default_setpoint_rate() -> f64 {
    20.0
}
fn default_heartbeat_timeout() -> f64 {
    3.0
}
fn default_timesync_period() -> f64 {
    1.0
}
fn default_pair_gap() -> u32 {
    50
}

impl MavlinkConfig {
    /// Refuses what cannot work, with the key that says so.
    pub fn validated(&self) -> Result<()> {
        mavlink::ConnectionAddress::parse_address(&self.connect).map_err(|e| {
            anyhow::anyhow!(
                "`mavlink.connect` = {:?}: {e} (udpin:, udpout:, tcpout:, tcpin:, serial:PORT:BAUD)",
                self.connect
            )
        })?;
        for (key, value, lo, hi) in [
            ("mavlink.setpoint_rate_hz", self.setpoint_rate_hz, 2.0, 50.0),
            (
                "mavlink.heartbeat_timeout_s",
                self.heartbeat_timeout_s,
                0.5,
                30.0,
            ),
            (
                "mavlink.timesync_period_s",
                self.timesync_period_s,
                0.1,
                60.0,
            ),
        ] {
            anyhow::ensure!(
                (lo..=hi).contains(&value),
                "`{key}` must be in [{lo}, {hi}]: got {value}"
            );
        }
        anyhow::ensure!(
            (1..=1000).contains(&self.max_pair_gap_ms),
            "`mavlink.max_pair_gap_ms` must be in [1, 1000]: got {}",
            self.max_pair_gap_ms
        );
        anyhow::ensure!(
            self.system_id != 0,
            "`mavlink.system_id` 0 is the broadcast id"
        );
        Ok(())
    }
}

/// What the link did, for the counter board (every name ≤ 23 characters).
#[derive(Debug, Default)]
struct Tally {
    /// Sensor poses published.
    poses: u64,
    /// Planner commands received.
    commands: u64,
    /// Velocity setpoints sent, and those of them that were zero (holding).
    setpoints: u64,
    setpoints_zero: u64,
    /// Autopilot heartbeats received, and times the heartbeat was lost.
    heartbeats: u64,
    heartbeat_losses: u64,
    /// Pose messages (ODOMETRY, ATTITUDE_QUATERNION, LOCAL_POSITION_NED) from the autopilot.
    pose_messages: u64,
    /// Messages rejected, by cause (see [`decode`]); poses while the heartbeat was lost and
    /// before the clocks were synchronised.
    foreign: u64,
    nonfinite: u64,
    quaternion: u64,
    time_backwards: u64,
    unusable: u64,
    no_heartbeat: u64,
    unsynced: u64,
    /// Bytes that were no message of the common dialect.
    garbled: u64,
}

impl Tally {
    fn reject(&mut self, r: Rejection) {
        *match r {
            Rejection::ForeignSource => &mut self.foreign,
            Rejection::NonFinite => &mut self.nonfinite,
            Rejection::Quaternion => &mut self.quaternion,
            Rejection::TimeBackwards => &mut self.time_backwards,
            Rejection::Unusable => &mut self.unusable,
        } += 1;
    }

    fn counters(&self, gate: &CommandGate, sync: &TimeSync) -> Vec<(&'static str, u64)> {
        let offset = sync.offset_ns().unwrap_or(0) / 1_000;
        let mut c = crate::base_counters(self.poses, self.commands, gate);
        c.extend([
            ("setpoints", self.setpoints),
            ("setpoints_zero", self.setpoints_zero),
            ("heartbeats", self.heartbeats),
            ("heartbeat_losses", self.heartbeat_losses),
            ("pose_messages", self.pose_messages),
            ("rejected_foreign", self.foreign),
            ("rejected_nonfinite", self.nonfinite),
            ("rejected_quaternion", self.quaternion),
            ("rejected_time_backwards", self.time_backwards),
            ("rejected_unusable", self.unusable),
            ("rejected_no_heartbeat", self.no_heartbeat),
            ("rejected_unsynced", self.unsynced),
            ("garbled", self.garbled),
            // Counters are unsigned: the offset's sign is in which of the two is set.
            ("clock_ahead_us", offset.max(0) as u64),
            ("clock_behind_us", (-offset).max(0) as u64),
            (
                "timesync_rtt_us",
                sync.round_trip_ns().map_or(0, |r| r / 1_000),
            ),
        ]);
        c
    }
}

/// Whether the autopilot's heartbeat is current, and the edges of that.
#[derive(Debug)]
struct Liveness {
    timeout_ns: u64,
    last: Option<u64>,
    up: bool,
}

impl Liveness {
    /// A heartbeat at `at`: true when it (re)establishes the link.
    fn beat(&mut self, at: u64) -> bool {
        self.last = Some(at);
        !std::mem::replace(&mut self.up, true)
    }

    /// Whether the link is up at `now`: true on the edge where it is lost.
    fn check(&mut self, now: u64) -> bool {
        let current = self
            .last
            .is_some_and(|t| now.saturating_sub(t) <= self.timeout_ns);
        std::mem::replace(&mut self.up, current) && !current
    }
}

/// The loop's sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Key {
    Link,
    Commands,
    Setpoint,
    TimeSync,
    Second,
}

/// Flies through the autopilot until SIGINT/SIGTERM or a broken link.
pub(crate) fn fly(
    config: &VehicleConfig,
    mav: &MavlinkConfig,
    ports: &Ports,
    mount: &CameraMount,
) -> Result<()> {
    let Ports {
        status,
        commands,
        estimates,
        poses,
    } = ports;
    let doorbell = Doorbell::new()?;
    let link = Link::open(
        &mav.connect,
        mav.system_id,
        mav.own_component_id,
        doorbell.clone(),
    )?;
    let target = (mav.system_id, mav.component_id);
    let mut decoder = Decoder::new(
        mav.autopilot,
        mav.system_id,
        mav.component_id,
        mav.max_pair_gap_ms,
    );
    let mut sync = TimeSync::new();
    let mut gate = CommandGate::new(config.gate, monotonic_ns());
    let mut tally = Tally::default();
    let mut liveness = Liveness {
        timeout_ns: (mav.heartbeat_timeout_s * 1e9) as u64,
        last: None,
        up: false,
    };
    let mut heading = Heading::default();
    let mut position: Option<Vec3> = None;
    let mut last_stamp = 0;
    tracing::info!(connect = %mav.connect, autopilot = ?mav.autopilot, "MAVLink link open");
    // Ready: the ports are open and the loop runs. Until the autopilot's heartbeat and the
    // first TIMESYNC reply arrive, the 1 Hz status says DEGRADED.
    status.ready(&tally.counters(&gate, &sync))?;
    let mut failure: Option<anyhow::Error> = None;
    let mut events = EventLoop::new();
    events
        .doorbell(Key::Link, &doorbell)
        .input(Key::Commands, commands.listener())
        .tick(
            Key::Setpoint,
            Duration::from_secs_f64(1.0 / mav.setpoint_rate_hz),
        )?
        .tick(
            Key::TimeSync,
            Duration::from_secs_f64(mav.timesync_period_s),
        )?
        .tick(Key::Second, Duration::from_secs(1))?;
    // A send that fails (a full socket buffer, a serial port gone) is logged and counted in
    // the status; only a broken link ends the process.
    let warn = |what: &str, r: Result<()>| {
        if let Err(e) = r {
            tracing::warn!("{what}: {e:#}");
        }
    };
    events.run(|wake| {
        let now = monotonic_ns();
        if liveness.check(now) {
            tally.heartbeat_losses += 1;
            tracing::warn!("autopilot heartbeat lost: no setpoints and no poses until it is back");
        }
        match wake {
            Wake::Input(Key::Link) => {
                for item in link.drain() {
                    let (header, message, at) = match item {
                        Received::Message(h, m, at) => (h, m, at),
                        Received::Garbled => {
                            tally.garbled += 1;
                            continue;
                        }
                        Received::Closed(why) => {
                            failure = Some(anyhow::anyhow!("MAVLink link closed: {why}"));
                            break;
                        }
                    };
                    match decoder.offer(&header, &message) {
                        Decoded::Heartbeat => {
                            tally.heartbeats += 1;
                            if liveness.beat(at) {
                                if tally.heartbeats > 1 {
                                    // Back after a loss: perhaps rebooted, its clock restarted.
                                    decoder.reset();
                                    sync.reset();
                                }
                                tracing::info!("autopilot heartbeat: asking for the pose streams");
                                for id in mav.autopilot.pose_message_ids() {
                                    warn(
                                        "asking for a pose stream",
                                        link.request_interval(target, *id, config.pose_rate_hz),
                                    );
                                }
                                warn("TIMESYNC", link.timesync_request(monotonic_ns()));
                            }
                        }
                        Decoded::TimeSync { tc1: 0, ts1 } => {
                            warn("answering TIMESYNC", link.timesync_answer(ts1, at));
                        }
                        Decoded::TimeSync { tc1, ts1 } => {
                            if let Reply::Used { .. } = sync.reply(tc1, ts1, at) {
                                status.record(&tally.counters(&gate, &sync));
                            }
                        }
                        Decoded::Attitude => tally.pose_messages += 1,
                        Decoded::Pose(p) => {
                            tally.pose_messages += 1;
                            if !liveness.up {
                                tally.no_heartbeat += 1;
                                continue;
                            }
                            let Some(stamp) = sync.to_local(p.autopilot_ns) else {
                                tally.unsynced += 1;
                                continue;
                            };
                            if stamp <= last_stamp {
                                // A new clock offset moved this pose before the last one.
                                tally.time_backwards += 1;
                                continue;
                            }
                            last_stamp = stamp;
                            position = Some(p.position);
                            let pose =
                                sensor_pose(mount, tally.poses, stamp, &p.position, &p.attitude);
                            match poses.send(pose) {
                                Ok(_) => tally.poses += 1,
                                Err(e) => failure = Some(e.into()),
                            }
                        }
                        Decoded::Rejected(r) => tally.reject(r),
                        Decoded::Other => {
                            if let MavMessage::COMMAND_ACK(ack) = &*message
                                && ack.result != MavResult::MAV_RESULT_ACCEPTED
                            {
                                tracing::warn!(
                                    "the autopilot refused {:?}: {:?}",
                                    ack.command,
                                    ack.result
                                );
                            }
                        }
                    }
                }
                status.record(&tally.counters(&gate, &sync));
            }
            Wake::Input(_) => {
                if let Err(e) = ports.offer_commands(&mut gate, now, &mut tally.commands) {
                    failure = Some(e.into());
                }
            }
            Wake::Tick(Key::Setpoint) => {
                if let Some(p) = &position
                    && config.yaw == YawMode::TowardEstimate
                {
                    heading.update(estimates, p);
                }
                // No heartbeat, no setpoints: nothing is listening, or something is wrong.
                if liveness.up {
                    let time_boot_ms = sync.to_autopilot(now).map_or(0, |t| (t / 1_000_000) as u32);
                    let yaw = match config.yaw {
                        YawMode::TowardEstimate => heading.get(),
                        YawMode::Fixed => None,
                    };
                    let sent = match gate.setpoint(now) {
                        Setpoint::Velocity(v) => {
                            Some(link.velocity_setpoint(target, time_boot_ms, &v, yaw))
                        }
                        Setpoint::Hold => {
                            tally.setpoints_zero += 1;
                            // Still facing the last estimate, as the sim's hover does: the
                            // camera keeps the emitter in view for the track to come back.
                            Some(link.velocity_setpoint(target, time_boot_ms, &Vec3::zeros(), yaw))
                        }
                        Setpoint::Release => None,
                    };
                    if let Some(r) = sent {
                        tally.setpoints += 1;
                        warn("sending a setpoint", r);
                    }
                }
                status.record(&tally.counters(&gate, &sync));
            }
            Wake::Tick(Key::TimeSync) => {
                if liveness.up {
                    warn("TIMESYNC", link.timesync_request(monotonic_ns()));
                }
            }
            Wake::Tick(_) | Wake::Silent(_) | Wake::ChildExited(_) => {
                warn("sending our heartbeat", link.heartbeat());
                let state = if liveness.up && sync.offset_ns().is_some() {
                    process_state::READY
                } else {
                    process_state::DEGRADED
                };
                status.heartbeat(state, &tally.counters(&gate, &sync));
            }
        }
        Flow::stop_if(failure.is_some())
    })?;
    status.stopped(&tally.counters(&gate, &sync))?;
    failure.map_or(Ok(()), Err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_heartbeat_is_lost_once_per_silence_and_regained_once() {
        let s = 1_000_000_000;
        let mut l = Liveness {
            timeout_ns: 3 * s,
            last: None,
            up: false,
        };
        assert!(!l.check(0), "never up: nothing to lose");
        assert!(l.beat(s), "first heartbeat");
        assert!(!l.beat(2 * s), "already up");
        assert!(!l.check(5 * s), "3 s after the last beat: still up");
        assert!(l.check(5 * s + 1), "lost");
        assert!(!l.check(9 * s), "lost once");
        assert!(!l.up);
        assert!(l.beat(10 * s), "regained");
    }

    #[test]
    fn a_config_that_cannot_work_is_refused_by_key() {
        let good: MavlinkConfig =
            toml::from_str("connect = \"udpin:0.0.0.0:14540\"").expect("parses");
        good.validated().expect("a working config");
        assert_eq!(good.own_component_id, 191);
        for (text, key) in [
            ("connect = \"udp:1.2.3.4\"", "mavlink.connect"),
            (
                "connect = \"udpin:0.0.0.0:1\"\nsetpoint_rate_hz = 1.0",
                "mavlink.setpoint_rate_hz",
            ),
            (
                "connect = \"udpin:0.0.0.0:1\"\nheartbeat_timeout_s = 0.0",
                "mavlink.heartbeat_timeout_s",
            ),
            (
                "connect = \"udpin:0.0.0.0:1\"\nsystem_id = 0",
                "mavlink.system_id",
            ),
        ] {
            let c: MavlinkConfig = toml::from_str(text).expect(text);
            let e = c.validated().expect_err(text).to_string();
            assert!(e.contains(key), "{e}");
        }
        assert!(
            toml::from_str::<MavlinkConfig>("connect = \"udpin:0.0.0.0:1\"\nautopilot = \"inav\"")
                .is_err()
        );
    }
}

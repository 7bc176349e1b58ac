//! The `mavlink` source: a PX4 or ArduPilot autopilot flies the vehicle; emtrack reads its
//! pose and streams velocity setpoints to it as an onboard controller.
//!
//! - **Pose in**: `ODOMETRY` (PX4) or `ATTITUDE_QUATERNION` + `LOCAL_POSITION_NED`
//!   (ArduPilot), asked for at `pose_rate_hz` with `MAV_CMD_SET_MESSAGE_INTERVAL` whenever the
//!   autopilot's heartbeat appears, checked by [`decode::Decoder`], stamped on this computer's
//!   CLOCK_MONOTONIC through [`timesync::TimeSync`], composed with the camera mounting and
//!   published as the sensor pose.
//! - **Setpoints out**: while the vehicle's [`emtrack_pursuit::CommandGate`] flies a command,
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
use emtrack_bus::event_loop::Doorbell;
use emtrack_bus::monotonic_ns;
use emtrack_core::geometry::Vec3;
use emtrack_msgs::counters::vehicle::Mavlink as Counters;
use emtrack_pursuit::Setpoint;
use mavlink::dialects::common::{MavMessage, MavResult};
use serde::Deserialize;

use crate::link::{Io, LinkSources, LinkWake};
use decode::{AutopilotKind, Decoded, Decoder, Rejection};
use link::{Link, Received};
use timesync::TimeSync;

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

/// The counters of the link's rejections, by cause.
fn reject(c: &mut Counters, r: Rejection) {
    *match r {
        Rejection::ForeignSource => &mut c.rejected_foreign,
        Rejection::NonFinite => &mut c.rejected_nonfinite,
        Rejection::Quaternion => &mut c.rejected_quaternion,
        Rejection::TimeBackwards => &mut c.rejected_time_backwards,
        Rejection::Unusable => &mut c.rejected_unusable,
    } += 1;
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

/// The link's ticks, by their index in [`LinkSources::ticks`].
const SETPOINT: usize = 0;
const TIMESYNC: usize = 1;
const SECOND: usize = 2;

/// An autopilot flying the vehicle: its pose in, the gate's setpoints out.
pub(crate) struct MavlinkLink {
    link: Link,
    doorbell: Doorbell,
    config: MavlinkConfig,
    pose_rate_hz: f64,
    decoder: Decoder,
    sync: TimeSync,
    liveness: Liveness,
    /// The vehicle's last position (for the heading), and the last pose's stamp.
    position: Option<Vec3>,
    last_stamp: u64,
    counters: Counters,
}

/// A send that fails (a full socket buffer, a serial port gone) is logged, and counted in
/// the status; only a broken link ends the process.
fn warn(what: &str, r: Result<()>) {
    if let Err(e) = r {
        tracing::warn!("{what}: {e:#}");
    }
}

impl MavlinkLink {
    /// Opens the link of `mav`, asking the autopilot for its pose at `pose_rate_hz`.
    pub fn open(mav: &MavlinkConfig, pose_rate_hz: f64) -> Result<Self> {
        let doorbell = Doorbell::new()?;
        let link = Link::open(
            &mav.connect,
            mav.system_id,
            mav.own_component_id,
            doorbell.clone(),
        )?;
        tracing::info!(connect = %mav.connect, autopilot = ?mav.autopilot, "MAVLink link open");
        Ok(Self {
            link,
            doorbell,
            decoder: Decoder::new(
                mav.autopilot,
                mav.system_id,
                mav.component_id,
                mav.max_pair_gap_ms,
            ),
            sync: TimeSync::new(),
            liveness: Liveness {
                timeout_ns: (mav.heartbeat_timeout_s * 1e9) as u64,
                last: None,
                up: false,
            },
            position: None,
            last_stamp: 0,
            counters: Counters::default(),
            config: mav.clone(),
            pose_rate_hz,
        })
    }

    fn target(&self) -> (u8, u8) {
        (self.config.system_id, self.config.component_id)
    }

    /// Everything the reader thread queued.
    fn received(&mut self, io: &mut Io<'_>) -> Result<()> {
        let items: Vec<Received> = self.link.drain().collect();
        for item in items {
            let (header, message, at) = match item {
                Received::Message(h, m, at) => (h, m, at),
                Received::Garbled => {
                    self.counters.garbled += 1;
                    continue;
                }
                Received::Closed(why) => anyhow::bail!("MAVLink link closed: {why}"),
            };
            match self.decoder.offer(&header, &message) {
                Decoded::Heartbeat => self.heartbeat(at),
                Decoded::TimeSync { tc1: 0, ts1 } => {
                    warn("answering TIMESYNC", self.link.timesync_answer(ts1, at));
                }
                Decoded::TimeSync { tc1, ts1 } => {
                    self.sync.reply(tc1, ts1, at);
                }
                Decoded::Attitude => self.counters.pose_messages += 1,
                Decoded::Pose(p) => {
                    self.counters.pose_messages += 1;
                    if !self.liveness.up {
                        self.counters.rejected_no_heartbeat += 1;
                        continue;
                    }
                    let Some(stamp) = self.sync.to_local(p.autopilot_ns) else {
                        self.counters.rejected_unsynced += 1;
                        continue;
                    };
                    if stamp <= self.last_stamp {
                        // A new clock offset moved this pose before the last one.
                        self.counters.rejected_time_backwards += 1;
                        continue;
                    }
                    self.last_stamp = stamp;
                    self.position = Some(p.position);
                    io.body(stamp, &p.position, &p.attitude);
                }
                Decoded::Rejected(r) => reject(&mut self.counters, r),
                Decoded::Other => {
                    if let MavMessage::COMMAND_ACK(ack) = &*message
                        && ack.result != MavResult::MAV_RESULT_ACCEPTED
                    {
                        tracing::warn!("the autopilot refused {:?}: {:?}", ack.command, ack.result);
                    }
                }
            }
        }
        Ok(())
    }

    /// The autopilot's heartbeat at `at`: on the edge where it (re)appears, the pose streams
    /// are asked for and the clocks synchronised afresh.
    fn heartbeat(&mut self, at: u64) {
        self.counters.heartbeats += 1;
        if !self.liveness.beat(at) {
            return;
        }
        if self.counters.heartbeats > 1 {
            // Back after a loss: perhaps rebooted, its clock restarted.
            self.decoder.reset();
            self.sync.reset();
        }
        tracing::info!("autopilot heartbeat: asking for the pose streams");
        for id in self.config.autopilot.pose_message_ids() {
            warn(
                "asking for a pose stream",
                self.link
                    .request_interval(self.target(), *id, self.pose_rate_hz),
            );
        }
        warn("TIMESYNC", self.link.timesync_request(monotonic_ns()));
    }

    /// The gate's setpoint, sent while the autopilot's heartbeat is current (no heartbeat: no
    /// setpoint, nothing is listening or something is wrong).
    fn setpoint(&mut self, io: &mut Io<'_>) {
        let yaw = match self.position {
            Some(p) => io.face(&p),
            None => None,
        };
        if !self.liveness.up {
            return;
        }
        let time_boot_ms = self
            .sync
            .to_autopilot(io.now)
            .map_or(0, |t| (t / 1_000_000) as u32);
        let target = self.target();
        let sent = match io.gate.setpoint(io.now) {
            Setpoint::Velocity(v) => {
                Some(self.link.velocity_setpoint(target, time_boot_ms, &v, yaw))
            }
            Setpoint::Hold => {
                self.counters.setpoints_zero += 1;
                // Still facing the last estimate, as the sim's hover does: the camera keeps the
                // emitter in view for the track to come back.
                Some(
                    self.link
                        .velocity_setpoint(target, time_boot_ms, &Vec3::zeros(), yaw),
                )
            }
            Setpoint::Release => None,
        };
        if let Some(r) = sent {
            self.counters.setpoints += 1;
            warn("sending a setpoint", r);
        }
    }
}

impl crate::link::Link for MavlinkLink {
    fn sources(&mut self) -> LinkSources {
        let mut ticks = vec![Duration::ZERO; 3];
        ticks[SETPOINT] = Duration::from_secs_f64(1.0 / self.config.setpoint_rate_hz);
        ticks[TIMESYNC] = Duration::from_secs_f64(self.config.timesync_period_s);
        ticks[SECOND] = Duration::from_secs(1);
        LinkSources {
            doorbell: Some(self.doorbell.clone()),
            ticks,
        }
    }

    fn wake(&mut self, wake: LinkWake, io: &mut Io<'_>) -> Result<()> {
        if self.liveness.check(io.now) {
            self.counters.heartbeat_losses += 1;
            tracing::warn!("autopilot heartbeat lost: no setpoints and no poses until it is back");
        }
        match wake {
            LinkWake::Doorbell => self.received(io)?,
            LinkWake::Tick(SETPOINT) => self.setpoint(io),
            LinkWake::Tick(TIMESYNC) => {
                if self.liveness.up {
                    warn("TIMESYNC", self.link.timesync_request(monotonic_ns()));
                }
            }
            LinkWake::Tick(_) => warn("sending our heartbeat", self.link.heartbeat()),
        }
        Ok(())
    }

    fn counters(&self) -> Vec<(&'static str, u64)> {
        let offset = self.sync.offset_ns().unwrap_or(0) / 1_000;
        Counters {
            // Counters are unsigned: the offset's sign is in which of the two is set.
            clock_ahead_us: offset.max(0) as u64,
            clock_behind_us: (-offset).max(0) as u64,
            timesync_rtt_us: self.sync.round_trip_ns().map_or(0, |r| r / 1_000),
            ..self.counters
        }
        .list()
        .to_vec()
    }

    /// Until the autopilot's heartbeat and the first TIMESYNC reply arrive, degraded.
    fn degraded(&self, _now_ns: u64) -> bool {
        !(self.liveness.up && self.sync.offset_ns().is_some())
    }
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

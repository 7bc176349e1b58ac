//! The MAVLink connection: a reader thread for the blocking `recv`, and the messages the
//! vehicle process sends.
//!
//! `mavlink`'s connections block in `recv` and expose no descriptor a WaitSet could attach, so
//! one thread does nothing but receive: it stamps each message on CLOCK_MONOTONIC the moment it
//! arrives (the `TIMESYNC` round trip is measured from that stamp), queues it and rings the
//! process loop's [`Doorbell`]. Sending happens on the loop's thread: the connection's reader
//! and writer hold separate locks, so a send never waits for a receive.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, Sender, channel};

use anyhow::{Context, Result};
use emtrack_bus::event_loop::Doorbell;
use emtrack_bus::monotonic_ns;
use emtrack_core::frames::{enu_to_ned, yaw_enu_to_ned};
use emtrack_core::geometry::Vec3;
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag,
    MavState, MavType, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA, TIMESYNC_DATA,
};
use mavlink::{MavConnection, MavHeader, MavlinkVersion, error::MessageReadError};

/// Velocity only: position, acceleration, yaw and yaw rate ignored (PX4's and ArduPilot's
/// documented velocity-control mask).
pub const VELOCITY_ONLY: u16 = 0x0DC7;
/// Velocity and a yaw angle: [`VELOCITY_ONLY`] with the yaw-ignore bit (0x400) cleared, for
/// `yaw = "toward_estimate"` (a forward camera must be turned toward a moving emitter).
pub const VELOCITY_AND_YAW: u16 = VELOCITY_ONLY & !0x0400;

/// Consecutive I/O errors after which the link counts as broken (the reader thread would
/// otherwise spin on a descriptor that errors at once).
const MAX_CONSECUTIVE_IO_ERRORS: u32 = 100;

/// What the reader thread saw.
#[derive(Debug)]
pub enum Received {
    /// A message, and when it arrived (CLOCK_MONOTONIC, ns).
    Message(MavHeader, Box<MavMessage>, u64),
    /// Bytes that were not a message of the common dialect (bad CRC, unknown id): counted.
    Garbled,
    /// The link is gone (TCP closed, serial port unplugged): the process exits and the
    /// launcher restarts it.
    Closed(String),
}

/// One MAVLink connection.
pub struct Link {
    connection: Arc<mavlink::Connection<MavMessage>>,
    own: MavHeader,
    received: Receiver<Received>,
}

impl Link {
    /// Connects to `address` (`udpin:`, `udpout:`, `tcpout:`, `serial:`), sending as
    /// `system_id`/`component_id`, and starts the reader thread that rings `doorbell`.
    pub fn open(
        address: &str,
        system_id: u8,
        component_id: u8,
        doorbell: Doorbell,
    ) -> Result<Self> {
        let mut connection = mavlink::connect::<MavMessage>(address)
            .with_context(|| format!("connecting MAVLink `{address}`"))?;
        connection.set_protocol_version(MavlinkVersion::V2);
        connection.set_allow_recv_any_version(true);
        let connection = Arc::new(connection);
        let (tx, rx) = channel();
        let reader = Arc::clone(&connection);
        std::thread::Builder::new()
            .name("mavlink-recv".into())
            .spawn(move || receive(&reader, &tx, &doorbell))
            .context("starting the MAVLink reader thread")?;
        Ok(Self {
            connection,
            own: MavHeader {
                system_id: u32::from(system_id),
                component_id,
                sequence: 0,
            },
            received: rx,
        })
    }

    /// Everything received since the last call.
    pub fn drain(&self) -> impl Iterator<Item = Received> + '_ {
        self.received.try_iter()
    }

    fn send(&self, message: &MavMessage) -> Result<()> {
        // A `udpin:` link has nowhere to send until the autopilot's first datagram: the
        // connection then sends nothing and returns 0, which is not an error.
        self.connection
            .send(&self.own, message)
            .map(drop)
            .map_err(|e| anyhow::anyhow!("sending MAVLink {}: {e}", message_name(message)))
    }

    /// Our 1 Hz heartbeat, as an onboard controller (not an autopilot, not a GCS).
    pub fn heartbeat(&self) -> Result<()> {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }))
    }

    /// A `TIMESYNC` request stamped `now_ns`.
    pub fn timesync_request(&self, now_ns: u64) -> Result<()> {
        self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: now_ns as i64,
        }))
    }

    /// The answer to the autopilot's own `TIMESYNC` request `ts1`.
    pub fn timesync_answer(&self, ts1: i64, now_ns: u64) -> Result<()> {
        self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: now_ns as i64,
            ts1,
        }))
    }

    /// `MAV_CMD_SET_MESSAGE_INTERVAL` for message `id` at `rate_hz`, to the autopilot.
    pub fn request_interval(&self, target: (u8, u8), id: u32, rate_hz: f64) -> Result<()> {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: id as f32,
            param2: (1e6 / rate_hz) as f32,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: target.0,
            target_component: target.1,
            ..Default::default()
        }))
    }

    /// A velocity setpoint (ENU, m/s) in `MAV_FRAME_LOCAL_NED`, with a heading (rad,
    /// counter-clockwise from east) if one is given.
    pub fn velocity_setpoint(
        &self,
        target: (u8, u8),
        time_boot_ms: u32,
        velocity_enu: &Vec3,
        yaw_enu: Option<f64>,
    ) -> Result<()> {
        self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            velocity_setpoint(target, time_boot_ms, velocity_enu, yaw_enu),
        ))
    }
}

/// The `SET_POSITION_TARGET_LOCAL_NED` of [`Link::velocity_setpoint`].
pub fn velocity_setpoint(
    target: (u8, u8),
    time_boot_ms: u32,
    velocity_enu: &Vec3,
    yaw_enu: Option<f64>,
) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    let v = enu_to_ned(velocity_enu);
    let (mask, yaw) = match yaw_enu {
        Some(y) => (VELOCITY_AND_YAW, yaw_enu_to_ned(y)),
        None => (VELOCITY_ONLY, 0.0),
    };
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        vx: v.x as f32,
        vy: v.y as f32,
        vz: v.z as f32,
        yaw: yaw as f32,
        type_mask: PositionTargetTypemask::from_bits_truncate(mask),
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    }
}

fn message_name(message: &MavMessage) -> &'static str {
    use mavlink::Message;
    message.message_name()
}

/// The reader thread: until the link breaks or the process loop is gone.
fn receive(
    connection: &mavlink::Connection<MavMessage>,
    tx: &Sender<Received>,
    doorbell: &Doorbell,
) {
    let mut io_errors = 0;
    loop {
        let item = match connection.recv() {
            Ok((header, message)) => {
                io_errors = 0;
                Received::Message(header, Box::new(message), monotonic_ns())
            }
            Err(MessageReadError::Parse(_)) => Received::Garbled,
            Err(MessageReadError::Io(e)) => {
                use std::io::ErrorKind::*;
                io_errors += 1;
                match e.kind() {
                    Interrupted | WouldBlock | TimedOut => continue,
                    // An ICMP "port unreachable" for an earlier datagram (`udpout:` before the
                    // autopilot listens): the next one may arrive.
                    ConnectionRefused if io_errors < MAX_CONSECUTIVE_IO_ERRORS => Received::Garbled,
                    _ => Received::Closed(e.to_string()),
                }
            }
        };
        let closed = matches!(item, Received::Closed(_));
        if tx.send(item).is_err() {
            return;
        }
        doorbell.ring();
        if closed {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_setpoint_is_ned_velocity_in_local_ned_with_the_velocity_mask() {
        let s = velocity_setpoint((1, 1), 42, &Vec3::new(1.0, 2.0, 3.0), None);
        assert_eq!((s.vx, s.vy, s.vz), (2.0, 1.0, -3.0), "north, east, down");
        assert_eq!(s.type_mask.bits(), 0x0DC7);
        assert_eq!(s.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert_eq!(
            (s.target_system, s.target_component, s.time_boot_ms),
            (1, 1, 42)
        );
        assert_eq!(
            (s.x, s.y, s.z, s.afx, s.yaw_rate),
            (0.0, 0.0, 0.0, 0.0, 0.0)
        );
    }

    #[test]
    fn a_heading_becomes_a_ned_yaw_with_the_yaw_bit_cleared() {
        for (enu_deg, ned_deg) in [(90.0, 0.0), (0.0, 90.0), (180.0, -90.0), (-90.0, 180.0)] {
            let s = velocity_setpoint((1, 1), 0, &Vec3::zeros(), Some(f64::to_radians(enu_deg)));
            assert_eq!(s.type_mask.bits(), 0x09C7);
            assert!(
                (f64::from(s.yaw) - f64::to_radians(ned_deg)).abs() < 1e-6,
                "ENU {enu_deg}° → NED {}°",
                f64::from(s.yaw).to_degrees()
            );
        }
    }
}

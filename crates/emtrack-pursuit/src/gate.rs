//! What the vehicle flies, decided from the planner's commands and the clock alone.
//!
//! Every command source (the simulated multirotor here, an autopilot link) goes through one
//! [`CommandGate`], so the safety rules are the same for each and are tested once:
//!
//! - a command that is not finite or faster than `max_speed_mps` is refused, counted, and the
//!   vehicle holds (a planner that sends garbage is not trusted with its previous command either);
//! - a command marked invalid (no track, nothing observable to fly at) holds;
//! - a valid command is flown for at most `command_timeout_s` after it arrived: a planner that
//!   stopped, hung or lost its link leaves the vehicle holding, not flying its last command;
//! - after holding for `hold_timeout_s` the gate releases: no setpoints at all, so an autopilot's
//!   own offboard-loss failsafe takes over (PX4 `COM_OF_LOSS_T`, ArduPilot Guided's 3 s timeout).
//!
//! emtrack never arms, takes off, lands or changes the flight mode: the gate only decides
//! between a velocity, zero velocity and silence.

use emtrack_core::geometry::Vec3;
use emtrack_msgs::VelocityCommand;
use emtrack_msgs::counters::vehicle::Gate as GateCounters;
use serde::Deserialize;

use crate::{Error, Result};

/// The gate's limits.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GateConfig {
    /// Commands faster than this are refused, m/s.
    pub max_speed_mps: f64,
    /// A valid command is flown this long after it arrived, s.
    pub command_timeout_s: f64,
    /// Zero velocity is sent this long before the gate releases, s.
    pub hold_timeout_s: f64,
}

impl Default for GateConfig {
    fn default() -> Self {
        Self {
            max_speed_mps: 5.0,
            command_timeout_s: 0.5,
            hold_timeout_s: 2.0,
        }
    }
}

impl GateConfig {
    /// The limits if they make sense: a speed in (0, 100] m/s, timeouts in (0, 60] s.
    pub fn validated(self) -> Result<Self> {
        for (key, value, ok) in [
            (
                "gate.max_speed_mps",
                self.max_speed_mps,
                self.max_speed_mps > 0.0 && self.max_speed_mps <= 100.0,
            ),
            (
                "gate.command_timeout_s",
                self.command_timeout_s,
                self.command_timeout_s > 0.0 && self.command_timeout_s <= 60.0,
            ),
            (
                "gate.hold_timeout_s",
                self.hold_timeout_s,
                self.hold_timeout_s > 0.0 && self.hold_timeout_s <= 60.0,
            ),
        ] {
            if !ok {
                return Err(Error::OutOfRange {
                    key,
                    expected: "out of range (speed (0, 100] m/s, timeouts (0, 60] s)".into(),
                    value,
                });
            }
        }
        Ok(self)
    }
}

/// What to send the vehicle now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// Fly this velocity (world ENU, m/s).
    Velocity(Vec3),
    /// Hold: zero velocity.
    Hold,
    /// Send nothing: the autopilot's own failsafe decides.
    Release,
}

/// Decides the setpoint from the commands and the clock.
#[derive(Debug, Clone)]
pub struct CommandGate {
    config: GateConfig,
    /// The valid command being flown and when it arrived.
    current: Option<(Vec3, u64)>,
    /// When the gate started holding (a zero setpoint), if it is.
    holding_since: Option<u64>,
    released: bool,
    counters: GateCounters,
}

impl CommandGate {
    /// A gate holding (no command yet) from `now_ns`.
    pub fn new(config: GateConfig, now_ns: u64) -> Self {
        Self {
            config,
            current: None,
            holding_since: Some(now_ns),
            released: false,
            counters: GateCounters::default(),
        }
    }

    /// Takes a command received at `now_ns`.
    pub fn offer(&mut self, cmd: &VelocityCommand, now_ns: u64) {
        let v = Vec3::from(cmd.velocity);
        if !v.iter().all(|x| x.is_finite()) {
            self.counters.refused_nonfinite += 1;
            self.current = None;
        } else if v.norm() > self.config.max_speed_mps {
            self.counters.refused_overspeed += 1;
            self.current = None;
        } else if cmd.valid == 0 {
            self.counters.commands_invalid += 1;
            self.current = None;
        } else {
            self.counters.commands_accepted += 1;
            self.current = Some((v, now_ns));
        }
    }

    /// What to send at `now_ns`.
    pub fn setpoint(&mut self, now_ns: u64) -> Setpoint {
        let timeout = (self.config.command_timeout_s * 1e9) as u64;
        if let Some((v, at)) = self.current {
            if now_ns.saturating_sub(at) <= timeout {
                self.holding_since = None;
                self.released = false;
                return Setpoint::Velocity(v);
            }
            self.counters.command_timeouts += 1;
            self.current = None;
        }
        let since = *self.holding_since.get_or_insert(now_ns);
        if now_ns.saturating_sub(since) <= (self.config.hold_timeout_s * 1e9) as u64 {
            Setpoint::Hold
        } else {
            if !self.released {
                self.released = true;
                self.counters.releases += 1;
            }
            Setpoint::Release
        }
    }

    /// What the gate saw and did, under its board names.
    pub fn counters(&self) -> GateCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use emtrack_msgs::VERSION;

    const MS: u64 = 1_000_000;

    fn cmd(valid: u32, velocity: [f64; 3]) -> VelocityCommand {
        VelocityCommand {
            version: VERSION,
            valid,
            stamp_ns: 0,
            estimate_seq: 0,
            velocity,
            time_to_go_s: 1.0,
        }
    }

    fn gate() -> CommandGate {
        CommandGate::new(GateConfig::default(), 0)
    }

    #[test]
    fn a_valid_command_is_flown_until_it_times_out_then_held_then_released() {
        let mut g = gate();
        g.offer(&cmd(1, [1.0, 2.0, 0.0]), 10 * MS);
        assert_eq!(
            g.setpoint(10 * MS),
            Setpoint::Velocity(Vec3::new(1.0, 2.0, 0.0))
        );
        assert_eq!(
            g.setpoint(510 * MS),
            Setpoint::Velocity(Vec3::new(1.0, 2.0, 0.0))
        );
        assert_eq!(g.setpoint(511 * MS), Setpoint::Hold, "stale after 0.5 s");
        assert_eq!(g.counters().command_timeouts, 1);
        assert_eq!(g.setpoint(2_511 * MS), Setpoint::Hold);
        assert_eq!(g.setpoint(2_512 * MS), Setpoint::Release, "2 s of hold");
        assert_eq!(g.setpoint(3_000 * MS), Setpoint::Release);
        assert_eq!(g.counters().releases, 1, "released once");
        // A new valid command takes over again.
        g.offer(&cmd(1, [0.0, 0.0, 1.0]), 3_100 * MS);
        assert_eq!(
            g.setpoint(3_100 * MS),
            Setpoint::Velocity(Vec3::new(0.0, 0.0, 1.0))
        );
    }

    #[test]
    fn nothing_is_flown_before_the_first_command() {
        let mut g = gate();
        assert_eq!(g.setpoint(0), Setpoint::Hold);
        assert_eq!(g.setpoint(2_001 * MS), Setpoint::Release);
    }

    #[test]
    fn bad_commands_are_refused_counted_and_stop_the_previous_one() {
        let mut g = gate();
        for (c, what) in [
            (cmd(1, [f64::NAN, 0.0, 0.0]), "NaN"),
            (cmd(1, [f64::INFINITY, 0.0, 0.0]), "infinite"),
            (cmd(1, [5.1, 0.0, 0.0]), "over 5 m/s"),
            (cmd(0, [1.0, 0.0, 0.0]), "marked invalid"),
        ] {
            g.offer(&cmd(1, [1.0, 0.0, 0.0]), 0);
            assert!(matches!(g.setpoint(0), Setpoint::Velocity(_)));
            g.offer(&c, MS);
            assert_eq!(g.setpoint(MS), Setpoint::Hold, "{what}");
        }
        let c = g.counters();
        assert_eq!(
            (
                c.refused_nonfinite,
                c.refused_overspeed,
                c.commands_invalid,
                c.commands_accepted
            ),
            (2, 1, 1, 4)
        );
        // A command exactly at the limit is flown.
        g.offer(&cmd(1, [3.0, 4.0, 0.0]), 2 * MS);
        assert!(matches!(g.setpoint(2 * MS), Setpoint::Velocity(_)));
    }

    #[test]
    fn limits_that_cannot_fly_are_refused() {
        for bad in [
            GateConfig {
                max_speed_mps: f64::NAN,
                ..GateConfig::default()
            },
            GateConfig {
                command_timeout_s: 0.0,
                ..GateConfig::default()
            },
            GateConfig {
                hold_timeout_s: 1e9,
                ..GateConfig::default()
            },
        ] {
            assert!(bad.validated().is_err(), "{bad:?}");
        }
        assert!(GateConfig::default().validated().is_ok());
    }
}

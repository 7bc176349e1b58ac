//! A simulated multirotor under an autopilot's velocity loop: what the planner's commands do
//! to the vehicle, and so to what the camera sees.
//!
//! The autopilot's velocity controller is modelled as a first-order lag (`τ`) toward the
//! commanded velocity, its output bounded by the vehicle's acceleration, the command by its
//! speed limit; with no command the vehicle brakes to a hover. Yaw turns toward a target
//! heading at a bounded rate. The attitude is level at that heading: the camera is taken to sit
//! on a gimbal that removes the tilt a multirotor needs to accelerate (without one, the image
//! would pitch with every manoeuvre; the pose would then carry that pitch and nothing else
//! would change).

use emtrack_core::frames::{attitude_from_yaw, wrap_angle};
use emtrack_core::geometry::Vec3;
use nalgebra::UnitQuaternion;
use serde::Deserialize;

use crate::{Error, Result};

/// The airframe and its velocity loop.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MultirotorConfig {
    /// Time constant of the velocity loop, s.
    pub velocity_tau_s: f64,
    /// Largest acceleration, m/s².
    pub max_accel_mps2: f64,
    /// Largest speed, m/s (faster commands are flown at this speed).
    pub max_speed_mps: f64,
    /// Largest yaw rate, °/s.
    pub max_yaw_rate_dps: f64,
}

impl Default for MultirotorConfig {
    fn default() -> Self {
        Self {
            velocity_tau_s: 0.4,
            max_accel_mps2: 4.0,
            max_speed_mps: 6.0,
            max_yaw_rate_dps: 90.0,
        }
    }
}

impl MultirotorConfig {
    /// The airframe if it can fly: τ in (0, 10] s, acceleration in (0, 50] m/s², speed in
    /// (0, 100] m/s, yaw rate in (0, 1000] °/s.
    pub fn validated(self) -> Result<Self> {
        for (key, value, lo, hi) in [
            ("multirotor.velocity_tau_s", self.velocity_tau_s, 0.0, 10.0),
            ("multirotor.max_accel_mps2", self.max_accel_mps2, 0.0, 50.0),
            ("multirotor.max_speed_mps", self.max_speed_mps, 0.0, 100.0),
            (
                "multirotor.max_yaw_rate_dps",
                self.max_yaw_rate_dps,
                0.0,
                1000.0,
            ),
        ] {
            if !(value > lo && value <= hi) {
                return Err(Error::OutOfRange {
                    key,
                    expected: format!("must be in ({lo}, {hi}]"),
                    value,
                });
            }
        }
        Ok(self)
    }
}

/// A simulated vehicle: where its multirotor starts and its airframe (the vehicle process's
/// `[source.sim]` table, also read by the closed-loop Monte Carlo).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimVehicleConfig {
    /// Where the vehicle starts (ENU), m.
    pub start_enu: [f64; 3],
    /// Its heading at the start, degrees counter-clockwise from east (kept with `yaw =
    /// "fixed"`).
    #[serde(default)]
    pub start_yaw_deg: f64,
    /// The airframe.
    #[serde(default)]
    pub multirotor: MultirotorConfig,
}

impl SimVehicleConfig {
    /// Checks that the start is finite and the airframe can fly.
    pub fn validated(&self) -> Result<()> {
        for (key, value) in [
            ("source.sim.start_enu", self.start_enu[0]),
            ("source.sim.start_enu", self.start_enu[1]),
            ("source.sim.start_enu", self.start_enu[2]),
            ("source.sim.start_yaw_deg", self.start_yaw_deg),
        ] {
            if !value.is_finite() {
                return Err(Error::OutOfRange {
                    key,
                    expected: "must be finite".into(),
                    value,
                });
            }
        }
        self.multirotor.validated().map(|_| ())
    }

    /// The multirotor at its start.
    pub fn multirotor(&self) -> Multirotor {
        Multirotor::new(
            self.multirotor,
            Vec3::from(self.start_enu),
            self.start_yaw_deg.to_radians(),
        )
    }
}

/// The vehicle's state: position and velocity (ENU), heading (rad, counter-clockwise from east).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Multirotor {
    config: MultirotorConfig,
    /// Position, m.
    pub position: Vec3,
    /// Velocity, m/s.
    pub velocity: Vec3,
    /// Heading, rad.
    pub yaw: f64,
}

/// Integration step: the lag is integrated in steps of at most this, so a late tick cannot
/// make the discrete loop overshoot (stable for τ ≫ 5 ms).
const MAX_STEP_S: f64 = 0.005;

fn clamp_norm(v: Vec3, max: f64) -> Vec3 {
    let n = v.norm();
    if n > max { v * (max / n) } else { v }
}

/// `a − b` wrapped into (−π, π] ([`wrap_angle`], the wrap of the vehicle's frames).
pub fn angle_difference(a: f64, b: f64) -> f64 {
    wrap_angle(a - b)
}

impl Multirotor {
    /// Hovering at `position` facing `yaw`.
    pub fn new(config: MultirotorConfig, position: Vec3, yaw: f64) -> Self {
        Self {
            config,
            position,
            velocity: Vec3::zeros(),
            yaw,
        }
    }

    /// Advances `dt_s` flying toward `velocity` (`None`: hover) and turning toward `yaw`
    /// (`None`: keep the heading).
    pub fn step(&mut self, dt_s: f64, velocity: Option<Vec3>, yaw: Option<f64>) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let target = clamp_norm(
            velocity
                .filter(|v| v.iter().all(|x| x.is_finite()))
                .unwrap_or_else(Vec3::zeros),
            self.config.max_speed_mps,
        );
        let steps = (dt_s / MAX_STEP_S).ceil().max(1.0);
        let h = dt_s / steps;
        for _ in 0..steps as usize {
            let accel = clamp_norm(
                (target - self.velocity) / self.config.velocity_tau_s,
                self.config.max_accel_mps2,
            );
            self.velocity += accel * h;
            self.position += self.velocity * h;
        }
        if let Some(want) = yaw.filter(|y| y.is_finite()) {
            let max_turn = self.config.max_yaw_rate_dps.to_radians() * dt_s;
            let turn = angle_difference(want, self.yaw).clamp(-max_turn, max_turn);
            self.yaw = angle_difference(self.yaw + turn, 0.0);
        }
    }

    /// The body attitude `q_ENU←FLU` (level, at the current heading).
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        attitude_from_yaw(self.yaw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicle() -> Multirotor {
        Multirotor::new(MultirotorConfig::default(), Vec3::zeros(), 0.0)
    }

    #[test]
    fn a_small_command_is_followed_with_the_loops_lag() {
        let mut m = vehicle();
        // 0.4 m/s is reached by the lag alone (0.4 / τ = 1 m/s² < 4 m/s²): after one τ the
        // first-order response is at 1 − 1/e of the command.
        let cmd = Vec3::new(0.4, 0.0, 0.0);
        for _ in 0..40 {
            m.step(0.01, Some(cmd), None);
        }
        let expected = 0.4 * (1.0 - (-1.0f64).exp());
        assert!(
            (m.velocity.x - expected).abs() < 2e-3,
            "{} vs {expected}",
            m.velocity.x
        );
        for _ in 0..400 {
            m.step(0.01, Some(cmd), None);
        }
        assert!((m.velocity - cmd).norm() < 1e-3);
    }

    #[test]
    fn acceleration_and_speed_are_bounded() {
        let mut m = vehicle();
        let mut last = m.velocity;
        for _ in 0..500 {
            m.step(0.01, Some(Vec3::new(0.0, 50.0, 0.0)), None);
            let accel = (m.velocity - last).norm() / 0.01;
            assert!(accel <= 4.0 + 1e-9, "{accel} m/s²");
            last = m.velocity;
        }
        assert!((m.velocity.norm() - 6.0).abs() < 1e-3, "speed limit");
    }

    #[test]
    fn without_a_command_it_brakes_to_a_hover() {
        let mut m = vehicle();
        for _ in 0..300 {
            m.step(0.01, Some(Vec3::new(3.0, 0.0, 0.0)), None);
        }
        let (x, v0) = (m.position.x, m.velocity.norm());
        for _ in 0..500 {
            m.step(0.01, None, None);
        }
        assert!(m.velocity.norm() < 1e-3);
        // At ≤ 4 m/s² it needs at least v0² / 8 to stop.
        assert!(m.position.x - x >= v0 * v0 / 8.0, "{}", m.position.x - x);
        // A NaN command is a hover too.
        m.step(0.5, Some(Vec3::new(f64::NAN, 0.0, 0.0)), None);
        assert!(m.velocity.iter().all(|v| v.is_finite()) && m.velocity.norm() < 1e-3);
    }

    #[test]
    fn yaw_turns_the_short_way_at_the_rate_limit() {
        let mut m = vehicle();
        m.yaw = 170f64.to_radians();
        // Toward −170°: 20° the short way, through ±180°, at 90 °/s.
        m.step(0.1, None, Some(-170f64.to_radians()));
        assert!(
            (m.yaw.to_degrees() - 179.0).abs() < 1e-9,
            "{}",
            m.yaw.to_degrees()
        );
        m.step(0.2, None, Some(-170f64.to_radians()));
        assert!(
            (m.yaw.to_degrees() + 170.0).abs() < 1e-9,
            "{}",
            m.yaw.to_degrees()
        );
    }

    #[test]
    fn airframes_that_cannot_fly_are_refused() {
        let bad = MultirotorConfig {
            velocity_tau_s: 0.0,
            ..MultirotorConfig::default()
        };
        assert!(bad.validated().is_err());
        let bad = MultirotorConfig {
            max_speed_mps: f64::NAN,
            ..MultirotorConfig::default()
        };
        assert!(bad.validated().is_err());
    }
}

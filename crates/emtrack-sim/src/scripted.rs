//! A scripted sensor: a scenario's sensor path with the camera aimed at the emitter, as a gimbal
//! that tracks it would, plus a constant aim offset and a slow pan/tilt oscillation that move the
//! flare across the image and exercise the pose interpolation downstream.
//!
//! This is the open-loop flight of the paper's scenarios (`radial`, `circle`, ...): the vehicle
//! process flies it when its `sim` source has a `[script]` table, and a camera that scripts its
//! own pose (`pose = "scenario"`, a rig without a vehicle) renders from the same function, so the
//! two give the same pose at the same time.

use emtrack_core::geometry::{Vec3, look_at};
use nalgebra::UnitQuaternion;
use serde::Deserialize;

use crate::emitter::EmitterPath;
use crate::error::{Error, Result};
use crate::scenario::{Scenario, ScenarioKind};

/// Which path, and how the camera is aimed along it.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScriptConfig {
    /// Scenario whose sensor path is flown (circle, radial, approach, pursuit-3d).
    pub scenario: String,
    /// The emitter the camera is aimed at (the scenario's by default).
    pub emitter: EmitterPath,
    /// Constant aim offset `[pan, tilt]`, degrees.
    pub aim_offset_deg: [f64; 2],
    /// Amplitude of the pan/tilt oscillation, degrees.
    pub pointing_jitter_deg: f64,
    /// Its frequency, Hz.
    pub pointing_jitter_hz: f64,
}

impl Default for ScriptConfig {
    fn default() -> Self {
        Self {
            scenario: "radial".into(),
            emitter: EmitterPath::Scenario,
            aim_offset_deg: [4.0, -3.0],
            pointing_jitter_deg: 2.0,
            pointing_jitter_hz: 0.25,
        }
    }
}

/// The scripted camera path of one scenario.
#[derive(Debug, Clone)]
pub struct ScriptedSensor {
    scenario: Scenario,
    emitter: EmitterPath,
    aim_offset_rad: [f64; 2],
    jitter_rad: f64,
    jitter_hz: f64,
}

impl ScriptedSensor {
    /// The script if its names exist and its numbers are finite (the aim offset and jitter
    /// within ±90°, the jitter at most 100 Hz).
    pub fn new(config: &ScriptConfig) -> Result<Self> {
        let kind = ScenarioKind::parse(&config.scenario)?;
        let emitter = config.emitter.validated()?;
        let angles_ok = config
            .aim_offset_deg
            .iter()
            .chain([&config.pointing_jitter_deg])
            .all(|a| a.is_finite() && a.abs() <= 90.0);
        if !(angles_ok && (0.0..=100.0).contains(&config.pointing_jitter_hz)) {
            return Err(Error::Config(format!(
                "script: aim_offset_deg and pointing_jitter_deg need |a| ≤ 90, pointing_jitter_hz 0 … 100: got {:?}, {}, {}",
                config.aim_offset_deg, config.pointing_jitter_deg, config.pointing_jitter_hz
            )));
        }
        Ok(Self {
            scenario: Scenario::new(kind),
            emitter,
            aim_offset_rad: config.aim_offset_deg.map(f64::to_radians),
            jitter_rad: config.pointing_jitter_deg.to_radians(),
            jitter_hz: config.pointing_jitter_hz,
        })
    }

    /// The scenario flown.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Emitter position and velocity at time `t`, s.
    pub fn emitter(&self, t: f64) -> (Vec3, Vec3) {
        self.emitter.at(&self.scenario, t)
    }

    /// Camera position and attitude (`q_world←optical`) at time `t`, s.
    pub fn pose_at(&self, t: f64) -> Result<(Vec3, UnitQuaternion<f64>)> {
        let (sensor, _) = self.scenario.sensor(t);
        let (emitter, _) = self.emitter(t);
        let aim = look_at(&sensor, &emitter, &Vec3::z())?;
        let w = std::f64::consts::TAU * self.jitter_hz * t;
        let a = self.jitter_rad;
        let pan = self.aim_offset_rad[0] + a * w.sin();
        let tilt = self.aim_offset_rad[1] + 0.6 * a * (0.7 * w + 1.0).sin();
        // Pan about the optical y axis (down), tilt about the optical x axis (right).
        let jitter = UnitQuaternion::from_axis_angle(&Vec3::y_axis(), pan)
            * UnitQuaternion::from_axis_angle(&Vec3::x_axis(), tilt);
        Ok((sensor, aim * jitter))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_camera_looks_at_the_emitter_within_its_aim_offset_and_jitter() {
        let config = ScriptConfig::default();
        let s = ScriptedSensor::new(&config).expect("valid");
        let bound = (5f64.hypot(3.0) + 2.0 * 1.6).to_radians();
        let mut widest: f64 = 0.0;
        for k in 0..200 {
            let t = f64::from(k) * 0.1;
            let (position, attitude) = s.pose_at(t).expect("a pose");
            let (emitter, _) = s.emitter(t);
            let optical_z = attitude * Vec3::z();
            let off = optical_z.angle(&(emitter - position));
            widest = widest.max(off);
            assert!(off < bound, "t = {t}: {:.2}°", off.to_degrees());
            assert_eq!(position, s.scenario().sensor(t).0);
        }
        // The offset and jitter are there: the flare is not simply centred.
        assert!(widest > 4f64.to_radians(), "{:.2}°", widest.to_degrees());
        let centred = ScriptedSensor::new(&ScriptConfig {
            aim_offset_deg: [0.0, 0.0],
            pointing_jitter_deg: 0.0,
            ..config
        })
        .expect("valid");
        let (position, attitude) = centred.pose_at(3.0).expect("a pose");
        let to_emitter = centred.emitter(3.0).0 - position;
        assert!((attitude * Vec3::z()).angle(&to_emitter) < 1e-9);
    }

    #[test]
    fn bad_scripts_are_refused() {
        for bad in [
            ScriptConfig {
                scenario: "loop".into(),
                ..ScriptConfig::default()
            },
            ScriptConfig {
                aim_offset_deg: [f64::NAN, 0.0],
                ..ScriptConfig::default()
            },
            ScriptConfig {
                pointing_jitter_hz: -1.0,
                ..ScriptConfig::default()
            },
        ] {
            assert!(ScriptedSensor::new(&bad).is_err(), "{bad:?}");
        }
    }
}

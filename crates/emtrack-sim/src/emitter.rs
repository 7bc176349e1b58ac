//! How a simulated emitter moves, independent of the sensor: for the closed loop, where the
//! sensor's path is not scripted but flown.
//!
//! - `scenario`: the scenario's own emitter (static, or constant velocity in `pursuit-3d`);
//! - `figure-eight`: a ground robot driving a lemniscate of Gerono around `centre`,
//!   `x = a sin ωt`, `y = (a/2) sin 2ωt`, at `z = centre.z`: turns both ways, ≈ 1 m/s for
//!   `a = 6 m` and a 30 s lap, like the paper's mobile robot.

use emtrack_core::geometry::Vec3;
use serde::Deserialize;

use crate::error::{Error, Result};
use crate::scenario::Scenario;

/// Which emitter motion, as configured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(tag = "path", rename_all = "kebab-case", deny_unknown_fields)]
pub enum EmitterPath {
    /// The scenario's emitter.
    #[default]
    Scenario,
    /// A lemniscate on the ground.
    FigureEight {
        /// Centre of the figure (ENU, m).
        centre: [f64; 3],
        /// Half the figure's length along x (`a`), m.
        half_length_m: f64,
        /// Time of one lap, s.
        lap_s: f64,
    },
}

impl EmitterPath {
    /// The path if its numbers make one: finite centre, `0 < a ≤ 1 km`, `1 s ≤ lap ≤ 1 h`.
    pub fn validated(self) -> Result<Self> {
        if let EmitterPath::FigureEight {
            centre,
            half_length_m,
            lap_s,
        } = self
            && !(centre.iter().all(|v| v.is_finite())
                && half_length_m > 0.0
                && half_length_m <= 1000.0
                && (1.0..=3600.0).contains(&lap_s))
        {
            return Err(Error::Config(format!(
                "emitter figure-eight needs a finite centre, 0 < half_length_m ≤ 1000 and 1 ≤ lap_s ≤ 3600: got {centre:?}, {half_length_m}, {lap_s}"
            )));
        }
        Ok(self)
    }

    /// Emitter position and velocity at time `t` (s) of `scenario`.
    pub fn at(&self, scenario: &Scenario, t: f64) -> (Vec3, Vec3) {
        match *self {
            EmitterPath::Scenario => {
                let x0 = scenario.emitter_initial();
                let (p, v) = (
                    x0.fixed_rows::<3>(0).into_owned(),
                    x0.fixed_rows::<3>(3).into_owned(),
                );
                (p + v * t, v)
            }
            EmitterPath::FigureEight {
                centre,
                half_length_m: a,
                lap_s,
            } => {
                let w = std::f64::consts::TAU / lap_s;
                let (s, c) = (w * t).sin_cos();
                let (s2, c2) = (2.0 * w * t).sin_cos();
                (
                    Vec3::from(centre) + Vec3::new(a * s, 0.5 * a * s2, 0.0),
                    Vec3::new(a * w * c, a * w * c2, 0.0),
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::ScenarioKind;

    #[test]
    fn the_figure_eight_velocity_is_the_derivative_of_its_position() {
        let path = EmitterPath::FigureEight {
            centre: [1.0, 2.0, 0.0],
            half_length_m: 6.0,
            lap_s: 30.0,
        };
        let s = Scenario::new(ScenarioKind::Radial);
        let mut speeds = Vec::new();
        for k in 0..300 {
            let t = k as f64 * 0.1;
            let (p0, v) = path.at(&s, t);
            let (p1, _) = path.at(&s, t + 1e-6);
            assert!(((p1 - p0) / 1e-6 - v).norm() < 1e-4, "at {t} s");
            assert_eq!(p0.z, 0.0);
            speeds.push(v.norm());
        }
        let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
        assert!((0.8..1.3).contains(&mean), "≈ 1 m/s: {mean}");
        // It starts at the centre and comes back there after a lap.
        assert!((path.at(&s, 30.0).0 - Vec3::new(1.0, 2.0, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn the_scenario_path_is_the_scenarios_emitter() {
        let s = Scenario::new(ScenarioKind::Pursuit3d);
        let (p, v) = EmitterPath::Scenario.at(&s, 2.0);
        let x0 = s.emitter_initial();
        assert_eq!(v, x0.fixed_rows::<3>(3).into_owned());
        assert_eq!(p, x0.fixed_rows::<3>(0).into_owned() + v * 2.0);
    }

    #[test]
    fn a_figure_that_cannot_be_driven_is_refused() {
        let bad = EmitterPath::FigureEight {
            centre: [0.0, f64::NAN, 0.0],
            half_length_m: 6.0,
            lap_s: 30.0,
        };
        assert!(bad.validated().is_err());
        let bad = EmitterPath::FigureEight {
            centre: [0.0; 3],
            half_length_m: 6.0,
            lap_s: 0.0,
        };
        assert!(bad.validated().is_err());
    }
}

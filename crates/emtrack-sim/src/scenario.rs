//! Sensor and emitter motion of the simulated scenarios.
//!
//! The paper's two (2-D, in the plane z = 0 here; stationary emitter at (0, 10, 0), 50 Hz):
//! - `circle`: the sensor circles the emitter at 5 m radius and 3 m/s, starting at (0, 5, 0);
//! - `radial`: the sensor moves only along the line of sight, starting at (0, 5, 0) with
//!   (0, 4, 0) m/s and ±2 m/s² (decelerating while y ≥ 5, accelerating below), so it oscillates
//!   between y = 1 and y = 9 with an 8 s period, exactly as the authors' simulation does;
//!
//! and two more:
//! - `approach`: the paper text's straight approach at 2 m/s²: from (0, 5, 0) at 4 m/s the sensor
//!   brakes at 2 m/s² and stops at (0, 9, 0), 1 m before the emitter, then hovers;
//! - `pursuit-3d`: a moving emitter (constant velocity, climbing) chased by a sensor that weaves
//!   laterally and vertically while closing in, all three axes in play.
//!
//! Sensor trajectories are closed-form functions of time so that any rate (frames, poses) can be
//! sampled from them.

use emtrack_core::filter::State;
use emtrack_core::geometry::Vec3;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Which scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScenarioKind {
    /// Paper scenario 1.
    Circle,
    /// Paper scenario 2 (as simulated by the authors).
    Radial,
    /// Straight approach that stops short of the emitter.
    Approach,
    /// 3-D pursuit of a moving emitter.
    #[serde(rename = "pursuit-3d")]
    Pursuit3d,
}

impl ScenarioKind {
    /// Every scenario.
    pub const ALL: [ScenarioKind; 4] = [
        ScenarioKind::Circle,
        ScenarioKind::Radial,
        ScenarioKind::Approach,
        ScenarioKind::Pursuit3d,
    ];

    /// Command-line name.
    pub fn name(self) -> &'static str {
        match self {
            ScenarioKind::Circle => "circle",
            ScenarioKind::Radial => "radial",
            ScenarioKind::Approach => "approach",
            ScenarioKind::Pursuit3d => "pursuit-3d",
        }
    }

    /// Parses a command-line name.
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| Error::UnknownName {
                what: "scenario",
                name: name.to_owned(),
                expected: Self::ALL.map(ScenarioKind::name).join(", "),
            })
    }
}

impl std::fmt::Display for ScenarioKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A scenario with its timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenario {
    /// Which motion.
    pub kind: ScenarioKind,
    /// Frame period, s (the paper: 0.02).
    pub dt_s: f64,
    /// Length of a run, s.
    pub duration_s: f64,
}

const PAPER_EMITTER: Vec3 = Vec3::new(0.0, 10.0, 0.0);

impl Scenario {
    /// The scenario at the paper's 50 Hz with its default duration (circle 10 s, radial 12 s,
    /// approach 6 s, pursuit-3d 20 s; the first two as in the authors' code).
    pub fn new(kind: ScenarioKind) -> Self {
        let duration_s = match kind {
            ScenarioKind::Circle => 10.0,
            ScenarioKind::Radial => 12.0,
            ScenarioKind::Approach => 6.0,
            ScenarioKind::Pursuit3d => 20.0,
        };
        Self {
            kind,
            dt_s: 0.02,
            duration_s,
        }
    }

    /// Number of frames in a run (the first at `dt`, the last at `duration`).
    pub fn steps(&self) -> usize {
        (self.duration_s / self.dt_s).round() as usize
    }

    /// Time of frame `k` (1-based; frame 0 is the prior's time).
    pub fn time(&self, k: usize) -> f64 {
        k as f64 * self.dt_s
    }

    /// Sensor position and velocity at time `t`.
    pub fn sensor(&self, t: f64) -> (Vec3, Vec3) {
        match self.kind {
            ScenarioKind::Circle => {
                let (radius, speed) = (5.0, 3.0);
                let w = speed / radius;
                let (s, c) = (w * t).sin_cos();
                (
                    PAPER_EMITTER + Vec3::new(radius * s, -radius * c, 0.0),
                    Vec3::new(speed * c, speed * s, 0.0),
                )
            }
            ScenarioKind::Radial => {
                // Period 8 s: 0–4 s above y = 5 (a = −2), 4–8 s below (a = +2).
                let tau = t.rem_euclid(8.0);
                let (y, v) = if tau < 4.0 {
                    (5.0 + 4.0 * tau - tau * tau, 4.0 - 2.0 * tau)
                } else {
                    let u = tau - 4.0;
                    (5.0 - 4.0 * u + u * u, -4.0 + 2.0 * u)
                };
                (Vec3::new(0.0, y, 0.0), Vec3::new(0.0, v, 0.0))
            }
            ScenarioKind::Approach => {
                let u = t.min(2.0);
                (
                    Vec3::new(0.0, 5.0 + 4.0 * u - u * u, 0.0),
                    Vec3::new(0.0, 4.0 - 2.0 * u, 0.0),
                )
            }
            ScenarioKind::Pursuit3d => {
                // Closing at ~1.1 m/s forward while weaving ±3 m sideways (0.6 rad/s) and ±1.5 m
                // vertically (0.9 rad/s).
                let p = Vec3::new(3.0 * (0.6 * t).sin(), 1.1 * t, 2.0 + 1.5 * (0.9 * t).sin());
                let v = Vec3::new(1.8 * (0.6 * t).cos(), 1.1, 1.35 * (0.9 * t).cos());
                (p, v)
            }
        }
    }

    /// The emitter's initial state `[p, v, c]` (`c = sqrt(n_e) = 1`, the paper's normalized
    /// power).
    pub fn emitter_initial(&self) -> State {
        let (p, v) = match self.kind {
            ScenarioKind::Pursuit3d => (Vec3::new(-4.0, 18.0, 6.0), Vec3::new(0.6, 0.5, 0.15)),
            _ => (PAPER_EMITTER, Vec3::zeros()),
        };
        State::from_column_slice(&[p.x, p.y, p.z, v.x, v.y, v.z, 1.0])
    }

    /// The paper's fixed initial estimate: 3 m beyond the emitter along the first line of sight
    /// ((0, 13, 0) in the paper's scenarios), zero velocity, `c = sqrt(1.6)`.
    pub fn paper_initial_estimate(&self) -> State {
        let truth = self.emitter_initial();
        let p = truth.fixed_rows::<3>(0).into_owned();
        let (sensor, _) = self.sensor(0.0);
        let p = p + (p - sensor).normalize() * 3.0;
        State::from_column_slice(&[p.x, p.y, p.z, 0.0, 0.0, 0.0, 1.6f64.sqrt()])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn radial_oscillates_between_one_and_nine_metres() {
        let s = Scenario::new(ScenarioKind::Radial);
        let ys: Vec<f64> = (0..=s.steps()).map(|k| s.sensor(s.time(k)).0.y).collect();
        let (lo, hi) = ys
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(*y), b.max(*y)));
        assert_relative_eq!(lo, 1.0, epsilon = 1e-9);
        assert_relative_eq!(hi, 9.0, epsilon = 1e-9);
        // Pure line-of-sight motion: x and z never change.
        assert!((0..=s.steps()).all(|k| {
            let p = s.sensor(s.time(k)).0;
            p.x == 0.0 && p.z == 0.0
        }));
    }

    #[test]
    fn velocities_are_the_derivatives_of_positions() {
        for kind in ScenarioKind::ALL {
            let s = Scenario::new(kind);
            for t in [0.3, 1.7, 3.1, 5.9, 7.3] {
                let h = 1e-6;
                let fd = (s.sensor(t + h).0 - s.sensor(t - h).0) / (2.0 * h);
                assert!((fd - s.sensor(t).1).norm() < 1e-5, "{kind} at {t}");
            }
        }
    }

    #[test]
    fn circle_keeps_its_radius_and_speed() {
        let s = Scenario::new(ScenarioKind::Circle);
        for k in 0..s.steps() {
            let (p, v) = s.sensor(s.time(k));
            assert_relative_eq!((p - PAPER_EMITTER).norm(), 5.0, epsilon = 1e-12);
            assert_relative_eq!(v.norm(), 3.0, epsilon = 1e-12);
        }
    }

    #[test]
    fn approach_stops_one_metre_short() {
        let s = Scenario::new(ScenarioKind::Approach);
        let (p, v) = s.sensor(2.0);
        assert_relative_eq!(p.y, 9.0, epsilon = 1e-12);
        assert_eq!(v.norm(), 0.0);
        assert_eq!(s.sensor(5.0).0, p);
    }

    #[test]
    fn paper_initial_estimate_is_the_papers() {
        let e = Scenario::new(ScenarioKind::Radial).paper_initial_estimate();
        assert_relative_eq!(
            e.fixed_rows::<3>(0).into_owned(),
            Vec3::new(0.0, 13.0, 0.0),
            epsilon = 1e-12
        );
        assert_relative_eq!(e[6], 1.6f64.sqrt());
    }

    #[test]
    fn pursuit_keeps_its_distance() {
        let s = Scenario::new(ScenarioKind::Pursuit3d);
        let e0 = s.emitter_initial();
        for k in 0..=s.steps() {
            let t = s.time(k);
            let emitter = e0.fixed_rows::<3>(0) + e0.fixed_rows::<3>(3) * t;
            let r = (emitter - s.sensor(t).0).norm();
            assert!((3.0..25.0).contains(&r), "range {r} at {t}");
        }
    }

    #[test]
    fn names_round_trip() {
        for k in ScenarioKind::ALL {
            assert_eq!(ScenarioKind::parse(k.name()).expect("known"), k);
        }
        assert!(ScenarioKind::parse("spiral").is_err());
    }
}

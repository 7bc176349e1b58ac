//! Truth trajectories, initial estimates and noisy measurements for one Monte Carlo run.
//!
//! Two ways to draw the truth (`--truth`):
//! - `paper`: the scenario's deterministic emitter (stationary in the paper's scenarios) and the
//!   paper's fixed initial estimate, 3 m off along the line of sight with `c = sqrt(1.6)` and
//!   `P0 = 0.1 I`: a reproduction of the paper's figures. The initial error is ~9σ of `P0`, so
//!   NEES and efficiency early on say more about that prior than about the filter.
//! - `consistent`: the truth is drawn from the filter's own process model (`x_{k+1} = F x_k +
//!   B q_k`) and the initial estimate from `N(x_0, P_0)`: the setting in which NEES has its
//!   chi-square distribution and the Cramér–Rao bound is the right yardstick.
//!
//! Measurements follow the paper's noise model: `g̃ = normalize(g + μ_g)`, `μ_g ~ N(0, σg² I)`
//! (a unit vector, as any real sensor delivers: its noise is tangential), and
//! `sqrt(ñ) = c / r + μ_n`, `μ_n ~ N(0, σn²)`; a non-positive `sqrt(ñ)` is reported as "no usable
//! strength", as a detector below its noise floor would.

use emtrack_core::filter::{Belief, Covariance, Measurement, NoiseModel, POS, POW, State, VEL};
use emtrack_core::geometry::Vec3;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::scenario::Scenario;

/// How the truth and the initial estimate are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TruthMode {
    /// The scenario's deterministic truth and the paper's fixed initial estimate.
    Paper,
    /// Truth from the process model, initial estimate from `N(x0, P0)`.
    Consistent,
}

impl TruthMode {
    /// Command-line name.
    pub fn name(self) -> &'static str {
        match self {
            TruthMode::Paper => "paper",
            TruthMode::Consistent => "consistent",
        }
    }

    /// Parses a command-line name.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(TruthMode::Paper),
            "consistent" => Ok(TruthMode::Consistent),
            _ => Err(Error::UnknownName {
                what: "truth",
                name: name.to_owned(),
                expected: "paper, consistent".into(),
            }),
        }
    }
}

/// The paper's initial covariance `0.1 I`.
pub fn paper_p0() -> Covariance {
    Covariance::identity() * 0.1
}

fn normal3<R: Rng + ?Sized>(rng: &mut R) -> Vec3 {
    Vec3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

/// One run's truth: the emitter state at frames `0..=steps` and the prior at frame 0.
#[derive(Debug, Clone)]
pub struct RunTruth {
    /// Emitter state at each frame; index 0 is the prior's time.
    pub states: Vec<State>,
    /// The estimators' common prior at time 0.
    pub prior: Belief<7>,
}

/// Draws a run's truth and prior.
pub fn draw_truth<R: Rng + ?Sized>(
    scenario: &Scenario,
    mode: TruthMode,
    noise: &NoiseModel,
    p0: &Covariance,
    rng: &mut R,
) -> Result<RunTruth> {
    let x0 = scenario.emitter_initial();
    let steps = scenario.steps();
    let dt = scenario.dt_s;
    let mut states = Vec::with_capacity(steps + 1);
    states.push(x0);
    let mut x = x0;
    for _ in 0..steps {
        let mut next = x;
        let v = x.fixed_rows::<3>(VEL).into_owned();
        let mut p = x.fixed_rows::<3>(POS) + v * dt;
        let mut v = v;
        if mode == TruthMode::Consistent {
            let a = normal3(rng) * noise.accel_sigma;
            p += a * (0.5 * dt * dt);
            v += a * dt;
            let dc: f64 = StandardNormal.sample(rng);
            next[POW] += dc * noise.power_sigma;
        }
        next.fixed_rows_mut::<3>(POS).copy_from(&p);
        next.fixed_rows_mut::<3>(VEL).copy_from(&v);
        states.push(next);
        x = next;
    }
    let mean = match mode {
        TruthMode::Paper => scenario.paper_initial_estimate(),
        TruthMode::Consistent => {
            let l = p0
                .cholesky()
                .ok_or(Error::Core(emtrack_core::Error::InvalidParameter {
                    name: "P0",
                    reason: "not positive definite".into(),
                }))?;
            let z = State::from_fn(|_, _| StandardNormal.sample(rng));
            x0 + l.l() * z
        }
    };
    Ok(RunTruth {
        states,
        prior: Belief {
            x: mean,
            p: *p0,
            stamp_ns: 0,
        },
    })
}

/// Frame stamps are simulation time in nanoseconds.
pub fn stamp_ns(t_s: f64) -> u64 {
    emtrack_core::geometry::ns_from_seconds(t_s)
}

/// A noisy measurement of emitter state `x` from `sensor` at time `t_s`, under the paper's noise
/// model.
pub fn measure<R: Rng + ?Sized>(
    x: &State,
    sensor: &Vec3,
    t_s: f64,
    noise: &NoiseModel,
    rng: &mut R,
) -> Measurement {
    let d = x.fixed_rows::<3>(POS) - sensor;
    let r = d.norm();
    let g = d / r;
    let bearing = (g + normal3(rng) * noise.bearing_sigma).normalize();
    let mu_n: f64 = StandardNormal.sample(rng);
    let sqrt_n = x[POW] / r + mu_n * noise.sqrt_strength_sigma;
    Measurement {
        stamp_ns: stamp_ns(t_s),
        sensor_position: *sensor,
        bearing,
        strength: (sqrt_n > 0.0).then_some(sqrt_n * sqrt_n),
        sqrt_strength_sigma: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::ScenarioKind;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn paper_truth_is_static_and_its_prior_fixed() {
        let s = Scenario::new(ScenarioKind::Circle);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let t = draw_truth(
            &s,
            TruthMode::Paper,
            &NoiseModel::paper(),
            &paper_p0(),
            &mut rng,
        )
        .expect("valid");
        assert_eq!(t.states.len(), s.steps() + 1);
        assert!(t.states.iter().all(|x| *x == t.states[0]));
        assert_eq!(t.prior.x, s.paper_initial_estimate());
    }

    #[test]
    fn consistent_prior_errors_have_the_prior_covariance() {
        let s = Scenario::new(ScenarioKind::Radial);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let n = 4000;
        let mut second = 0.0;
        for _ in 0..n {
            let t = draw_truth(
                &s,
                TruthMode::Consistent,
                &NoiseModel::paper(),
                &paper_p0(),
                &mut rng,
            )
            .expect("valid");
            let e = t.prior.x - t.states[0];
            second += e.norm_squared();
        }
        // E‖e‖² = tr P0 = 0.7; the sample mean of 4000 has a std of ~0.6 %.
        let mean = second / n as f64;
        assert!((mean - 0.7).abs() < 0.03, "{mean}");
    }

    #[test]
    fn bearings_are_unit_and_their_noise_has_the_configured_spread() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let x = State::from_column_slice(&[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let sensor = Vec3::new(0.0, 5.0, 0.0);
        let noise = NoiseModel::paper();
        let n = 20_000;
        let (mut sx, mut sn) = (0.0, 0.0);
        for _ in 0..n {
            let m = measure(&x, &sensor, 0.1, &noise, &mut rng);
            assert!((m.bearing.norm() - 1.0).abs() < 1e-12);
            sx += m.bearing.x * m.bearing.x;
            let s = m.strength.expect("bright").sqrt() - 0.2;
            sn += s * s;
        }
        let (bx, bn) = ((sx / n as f64).sqrt(), (sn / n as f64).sqrt());
        assert!((bx - 0.01).abs() < 3e-4, "bearing std {bx}");
        assert!((bn - 0.01).abs() < 3e-4, "sqrt strength std {bn}");
    }
}

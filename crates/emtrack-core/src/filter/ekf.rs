//! EKF and iterated EKF on the tangent-plane bearing and the square-root strength.
//!
//! Measurement at a linearization point `x_l` with `d = p_l − p_s`, `r = ‖d‖`, `g = d / r` and
//! `T` an orthonormal basis of the plane ⟂ `g`:
//! - bearing (2 rows): the measured `g̃` in the tangent plane of `g`, through the logarithm map
//!   of the sphere, `y_b = θ · Tᵀg̃ / ‖Tᵀg̃‖` with `θ = ∠(g, g̃)`; it is linear in the angle, so
//!   a large transient residual is not squashed by a sine. Jacobian `Tᵀ / r` on position.
//! - strength (1 row): `y_n = sqrt(ñ) − c_l / r`, Jacobian `[−c_l gᵀ / r², 0, 1 / r]`.
//! - noise `diag(σg², σg², σn²)`: no range scaling and no measured quantity in `H`, which is
//!   why this family is free of the pseudo-linear bias.
//!
//! With more than one iteration this is the iterated EKF (Bell & Cathey 1993): Gauss–Newton on
//! the MAP cost, relinearizing at each new estimate,
//! `x_{i+1} = x⁻ + K_i (y(x_i) − H_i (x⁻ − x_i))`, stopping when the step is a small fraction
//! of the prior standard deviation. The covariance is the Joseph form at the last iterate.

use nalgebra::{SMatrix, SVector, Vector3};

use super::belief::{Belief, LinearStep, POS, POW, bearing_nis, joseph, kalman_gain, strength_nis};
use super::{
    CheckedMeasurement, Covariance, Estimator, FilterKind, FilterOptions, Measurement, State,
    UpdateKind, UpdateReport, check_stamp, commit, gate_decision, predict_belief,
};
use crate::error::{Error, Result};
use crate::geometry::tangent_basis;

/// Closest an iterate may come to the sensor when linearizing, metres.
const MIN_RANGE: f64 = 1e-3;
/// Iterations stop when no state component moved by more than this fraction of its prior std.
const STEP_TOLERANCE: f64 = 1e-3;

/// EKF (`iterations == 1`) or iterated EKF on tangent bearing + sqrt strength.
#[derive(Debug, Clone)]
pub struct TangentEkf {
    belief: Belief<7>,
    options: FilterOptions,
    iterations: usize,
}

/// Jacobian and residual of the 3-row measurement at one linearization point.
struct Linearization {
    h: SMatrix<f64, 3, 7>,
    y: SVector<f64, 3>,
}

fn linearize(x: &State, m: &CheckedMeasurement) -> Linearization {
    let d = x.fixed_rows::<3>(POS) - m.sensor;
    let r = d.norm().max(MIN_RANGE);
    let g = d / r;
    let t = tangent_basis(&g);
    let v = t.transpose() * m.bearing;
    let sin = v.norm();
    let cos = g.dot(&m.bearing);
    let y_b = if sin > 1e-12 {
        v * (sin.atan2(cos) / sin)
    } else {
        v
    };
    let c = x[POW];
    let mut h = SMatrix::<f64, 3, 7>::zeros();
    h.fixed_view_mut::<2, 3>(0, POS)
        .copy_from(&(t.transpose() / r));
    h.fixed_view_mut::<1, 3>(2, POS)
        .copy_from(&(g.transpose() * (-c / (r * r))));
    h[(2, POW)] = 1.0 / r;
    let y_n = m.sqrt_strength.map_or(0.0, |s| s - c / r);
    Linearization {
        h,
        y: SVector::<f64, 3>::new(y_b.x, y_b.y, y_n),
    }
}

impl TangentEkf {
    /// Iterations the `iekf` runs at most (it usually stops after two or three).
    pub const ITERATIONS: usize = 6;

    /// An EKF (`iterations = 1`) or an iterated EKF.
    pub fn new(prior: Belief<7>, options: FilterOptions, iterations: usize) -> Self {
        Self {
            belief: prior,
            options,
            iterations: iterations.max(1),
        }
    }

    /// Gauss–Newton iterations on the first `M` rows (3: full, 2: bearing only), starting from
    /// the step already computed at the prior (which is the whole EKF update).
    fn iterate<const M: usize>(
        &self,
        m: &CheckedMeasurement,
        r: &SMatrix<f64, M, M>,
        first: &LinearStep<7, M>,
        y0: &SVector<f64, M>,
    ) -> Belief<7> {
        let prior = &self.belief;
        let mut x = prior.x + first.gain * y0;
        let mut step = *first;
        if self.iterations > 1 {
            let scale = prior.p.diagonal().map(|v| 1.0 / v.sqrt());
            let mut moved = (x - prior.x).component_mul(&scale).amax();
            for _ in 1..self.iterations {
                if moved < STEP_TOLERANCE {
                    break;
                }
                let lin = linearize(&x, m);
                let h = lin.h.fixed_rows::<M>(0).into_owned();
                let y = lin.y.fixed_rows::<M>(0).into_owned() - h * (prior.x - x);
                let Ok(next_step) = kalman_gain(&prior.p, &h, r, &y) else {
                    break; // keep the last good iterate
                };
                let next = prior.x + next_step.gain * y;
                moved = (next - x).component_mul(&scale).amax();
                x = next;
                step = next_step;
            }
        }
        Belief {
            x,
            p: joseph(&prior.p, &step),
            stamp_ns: prior.stamp_ns,
        }
    }
}

impl Estimator for TangentEkf {
    fn kind(&self) -> FilterKind {
        if self.iterations > 1 {
            FilterKind::Iekf
        } else {
            FilterKind::Ekf
        }
    }
    fn stamp_ns(&self) -> u64 {
        self.belief.stamp_ns
    }
    fn state(&self) -> State {
        self.belief.x
    }
    fn covariance(&self) -> Covariance {
        self.belief.p
    }
    fn clone_box(&self) -> Box<dyn Estimator> {
        Box::new(self.clone())
    }
    fn predict(&mut self, stamp_ns: u64) -> Result<()> {
        predict_belief(&mut self.belief, &self.options.noise, stamp_ns)
    }

    fn update(&mut self, measurement: &Measurement) -> Result<UpdateReport> {
        check_stamp(self.belief.stamp_ns, measurement)?;
        let m = measurement.checked()?;
        let noise = &self.options.noise;
        let sg2 = noise.bearing_sigma.powi(2);
        let r3 = SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(
            sg2,
            sg2,
            noise.sqrt_strength_sigma.powi(2),
        ));
        // The EKF step at the prior; its NIS gates the measurement.
        let lin = linearize(&self.belief.x, &m);
        let full = kalman_gain(&self.belief.p, &lin.h, &r3, &lin.y)?;
        let nis_bearing = bearing_nis(&full.s, &lin.y)
            .ok_or(Error::Numerical("bearing innovation covariance"))?;
        let strength_usable = m.sqrt_strength.is_some();
        let (kind, degradation) = gate_decision(
            self.options.gate.as_ref(),
            &m,
            strength_usable.then_some(full.nis),
            nis_bearing,
            strength_usable
                .then(|| strength_nis(&full.s, &lin.y))
                .flatten(),
        );
        let mut report = UpdateReport {
            kind,
            degradation,
            nis: if kind == UpdateKind::Full {
                full.nis
            } else {
                nis_bearing
            },
            nis_dof: if kind == UpdateKind::Full { 3 } else { 2 },
            power_clamped: false,
        };
        let mut candidate = match kind {
            UpdateKind::Rejected => return Ok(report),
            UpdateKind::Full => self.iterate::<3>(&m, &r3, &full, &lin.y),
            UpdateKind::BearingOnly => {
                let h = lin.h.fixed_rows::<2>(0).into_owned();
                let y = lin.y.fixed_rows::<2>(0).into_owned();
                let r2 = r3.fixed_view::<2, 2>(0, 0).into_owned();
                let first = kalman_gain(&self.belief.p, &h, &r2, &y)?;
                self.iterate::<2>(&m, &r2, &first, &y)
            }
        };
        report.power_clamped = candidate.clamp_power(self.options.min_sqrt_power);
        commit(&mut self.belief, candidate)?;
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec3;

    #[test]
    fn the_jacobian_matches_finite_differences() {
        let x = State::from_column_slice(&[0.3, 9.0, -0.4, 0.1, 0.0, 0.2, 1.2]);
        let sensor = Vec3::new(0.0, 4.0, 0.5);
        let m = CheckedMeasurement {
            sensor,
            bearing: (x.fixed_rows::<3>(0) - sensor).normalize(),
            sqrt_strength: Some(0.25),
            strength_refused: false,
        };
        let lin = linearize(&x, &m);
        // y(x_l + δ) ≈ y(x_l) − H δ when the chart is held at x_l; here the bearing equals the
        // prediction, so y_b(x) is the chart coordinate of g(x_l) seen from g(x): compare
        // against the strength row and the bearing row numerically.
        for j in 0..7 {
            let mut xp = x;
            xp[j] += 1e-6;
            let mut xm = x;
            xm[j] -= 1e-6;
            let dn = (linearize(&xp, &m).y[2] - linearize(&xm, &m).y[2]) / 2e-6;
            assert!((dn + lin.h[(2, j)]).abs() < 1e-6, "strength column {j}");
            let db = (linearize(&xp, &m).y.fixed_rows::<2>(0)
                - linearize(&xm, &m).y.fixed_rows::<2>(0))
                / 2e-6;
            // The basis T moves with x, but at y_b = 0 its motion only rotates a zero vector.
            assert!(
                (db + lin.h.fixed_view::<2, 1>(0, j)).norm() < 1e-6,
                "bearing column {j}"
            );
        }
    }
}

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
//! [`BearingOnlyEkf`] is the same two bearing rows on the 6 position/velocity states, without
//! `c`: the fair bearing-only baseline (the pseudo-linear bearing-only filter is biased by its
//! measured `H` and does far worse on the same runs).
//!
//! With more than one iteration this is the iterated EKF (Bell & Cathey 1993): Gauss–Newton on
//! the MAP cost, relinearizing at each new estimate,
//! `x_{i+1} = x⁻ + K_i (y(x_i) − H_i (x⁻ − x_i))`, stopping when the step is a small fraction
//! of the prior standard deviation. The covariance is the Joseph form at the last iterate.

use nalgebra::{Matrix3x2, SMatrix, SVector, Vector3};

use super::belief::{Belief, LinearStep, POS, POW, joseph, kalman_gain};
use super::{
    CheckedMeasurement, FilterKind, FilterOptions, State, UpdateKind, UpdateReport, UpdateRule,
    gate_three_rows, gated_bearing_update,
};
use crate::error::Result;
use crate::geometry::tangent_basis;

/// Closest an iterate may come to the sensor when linearizing, metres.
pub(crate) const MIN_RANGE: f64 = 1e-3;
/// Iterations stop when no state component moved by more than this fraction of its prior std.
const STEP_TOLERANCE: f64 = 1e-3;

/// EKF (`iterations == 1`) or iterated EKF on tangent bearing + sqrt strength.
#[derive(Debug, Clone, Copy)]
pub struct TangentEkf {
    iterations: usize,
}

/// Jacobian and residual of the 3-row measurement at one linearization point.
struct Linearization {
    h: SMatrix<f64, 3, 7>,
    y: SVector<f64, 3>,
}

/// The bearing rows at a predicted position: the predicted range `r`, unit line of sight `g`,
/// the Jacobian `Tᵀ / r` on position and the residual `y_b` (log map of the sphere at `g`).
struct BearingRows {
    jacobian: SMatrix<f64, 2, 3>,
    y: SVector<f64, 2>,
}

/// The geometry of a predicted position seen from `sensor`: the range `r` (at least
/// [`MIN_RANGE`]), the unit line of sight `g` and an orthonormal basis `T` of the plane ⟂ `g`.
pub(crate) struct LineOfSight {
    pub r: f64,
    pub g: Vector3<f64>,
    pub basis: Matrix3x2<f64>,
}

pub(crate) fn line_of_sight(position: &Vector3<f64>, sensor: &Vector3<f64>) -> LineOfSight {
    let d = position - sensor;
    let r = d.norm().max(MIN_RANGE);
    let g = d / r;
    LineOfSight {
        r,
        g,
        basis: tangent_basis(&g),
    }
}

fn bearing_rows(position: &Vector3<f64>, m: &CheckedMeasurement) -> BearingRows {
    let los = line_of_sight(position, &m.sensor);
    BearingRows {
        jacobian: los.basis.transpose() / los.r,
        y: tangent_residual(&los.g, &los.basis, &m.bearing),
    }
}

/// The measured unit bearing in the tangent plane of the predicted line of sight `g` (basis
/// `t`), through the sphere's logarithm map: `θ · Tᵀg̃ / ‖Tᵀg̃‖` with `θ = ∠(g, g̃)`. A bearing
/// opposite `g` (its tangent part vanishes, θ = π) gets a residual of length π along `T`'s
/// first axis, so that it fails every gate instead of looking like a perfect fit.
pub(crate) fn tangent_residual(
    g: &Vector3<f64>,
    t: &Matrix3x2<f64>,
    bearing: &Vector3<f64>,
) -> SVector<f64, 2> {
    let v = t.transpose() * bearing;
    let sin = v.norm();
    let cos = g.dot(bearing);
    if sin > 1e-12 {
        v * (sin.atan2(cos) / sin)
    } else if cos < 0.0 {
        SVector::<f64, 2>::new(std::f64::consts::PI, 0.0)
    } else {
        v
    }
}

/// The 3-row measurement's Jacobian at `x` seen from `sensor`: bearing rows `Tᵀ / r` on
/// position; strength row `[−c gᵀ / r², 0, 1 / r]`. With the line of sight it was built from.
pub(crate) fn measurement_jacobian(
    x: &State,
    sensor: &Vector3<f64>,
) -> (LineOfSight, SMatrix<f64, 3, 7>) {
    let los = line_of_sight(&x.fixed_rows::<3>(POS).into_owned(), sensor);
    let (r, c) = (los.r, x[POW]);
    let mut h = SMatrix::<f64, 3, 7>::zeros();
    h.fixed_view_mut::<2, 3>(0, POS)
        .copy_from(&(los.basis.transpose() / r));
    h.fixed_view_mut::<1, 3>(2, POS)
        .copy_from(&(los.g.transpose() * (-c / (r * r))));
    h[(2, POW)] = 1.0 / r;
    (los, h)
}

fn linearize(x: &State, m: &CheckedMeasurement) -> Linearization {
    let (los, h) = measurement_jacobian(x, &m.sensor);
    let y_b = tangent_residual(&los.g, &los.basis, &m.bearing);
    let y_n = m.sqrt_strength.map_or(0.0, |s| s - x[POW] / los.r);
    Linearization {
        h,
        y: SVector::<f64, 3>::new(y_b.x, y_b.y, y_n),
    }
}

impl TangentEkf {
    /// Iterations the `iekf` runs at most (it usually stops after two or three).
    pub const ITERATIONS: usize = 6;

    /// The EKF: one linearization, at the prediction.
    pub fn ekf() -> Self {
        Self { iterations: 1 }
    }

    /// The iterated EKF.
    pub fn iekf() -> Self {
        Self {
            iterations: Self::ITERATIONS,
        }
    }

    /// Gauss–Newton iterations on the first `M` rows (3: full, 2: bearing only), starting from
    /// the step already computed at the prior (which is the whole EKF update).
    fn iterate<const M: usize>(
        &self,
        prior: &Belief<7>,
        m: &CheckedMeasurement,
        r: &SMatrix<f64, M, M>,
        first: &LinearStep<7, M>,
        y0: &SVector<f64, M>,
    ) -> Belief<7> {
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

impl UpdateRule<7> for TangentEkf {
    fn kind(&self) -> FilterKind {
        if self.iterations > 1 {
            FilterKind::Iekf
        } else {
            FilterKind::Ekf
        }
    }

    fn update(
        &self,
        b: &Belief<7>,
        m: &CheckedMeasurement,
        options: &FilterOptions,
    ) -> Result<(Option<Belief<7>>, UpdateReport)> {
        let sg2 = options.noise.bearing_sigma.powi(2);
        let r3 = SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(
            sg2,
            sg2,
            m.sqrt_strength_sigma.powi(2),
        ));
        // The EKF step at the prior; its NIS gates the measurement.
        let lin = linearize(&b.x, m);
        let full = kalman_gain(&b.p, &lin.h, &r3, &lin.y)?;
        let report = gate_three_rows(options.gate.as_ref(), m, &full, &lin.y)?;
        let candidate = match report.kind {
            UpdateKind::Rejected => return Ok((None, report)),
            UpdateKind::Full => self.iterate::<3>(b, m, &r3, &full, &lin.y),
            UpdateKind::BearingOnly => {
                let h = lin.h.fixed_rows::<2>(0).into_owned();
                let y = lin.y.fixed_rows::<2>(0).into_owned();
                let r2 = r3.fixed_view::<2, 2>(0, 0).into_owned();
                let first = kalman_gain(&b.p, &h, &r2, &y)?;
                self.iterate::<2>(b, m, &r2, &first, &y)
            }
        };
        Ok((Some(candidate), report))
    }
}

/// Bearing-only EKF: the tangent-plane bearing rows on position and velocity.
#[derive(Debug, Clone, Copy)]
pub struct BearingOnlyEkf;

impl UpdateRule<6> for BearingOnlyEkf {
    fn kind(&self) -> FilterKind {
        FilterKind::BearingOnlyEkf
    }

    fn update(
        &self,
        b: &Belief<6>,
        m: &CheckedMeasurement,
        options: &FilterOptions,
    ) -> Result<(Option<Belief<6>>, UpdateReport)> {
        let rows = bearing_rows(&b.position(), m);
        let mut h = SMatrix::<f64, 2, 6>::zeros();
        h.fixed_view_mut::<2, 3>(0, POS).copy_from(&rows.jacobian);
        let r = SMatrix::<f64, 2, 2>::identity() * options.noise.bearing_sigma.powi(2);
        gated_bearing_update(b, &h, &r, &rows.y, options)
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
            sqrt_strength_sigma: 0.01,
            strength_refused: false,
        };
        let lin = linearize(&x, &m);
        // y = z − h(x), so dy/dx = −H. The basis T moves with x, but at y_b = 0 (the bearing
        // equals the prediction here) its motion only rotates a zero vector.
        for j in 0..7 {
            let mut xp = x;
            xp[j] += 1e-6;
            let mut xm = x;
            xm[j] -= 1e-6;
            let (yp, ym) = (linearize(&xp, &m).y, linearize(&xm, &m).y);
            let dy = (yp - ym) / 2e-6;
            assert!(
                (dy + lin.h.column(j)).norm() < 1e-6,
                "column {j}: {dy} vs {}",
                lin.h.column(j)
            );
        }
    }
}

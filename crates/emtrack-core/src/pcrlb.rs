//! The posterior Cramér–Rao lower bound (Tichavský, Muravchik & Nehorai 1998) for the
//! bearing-strength and the bearing-only models.
//!
//! For the linear-Gaussian motion model `x_{k+1} = F x_k + w`, `w ~ N(0, Q)`, the Fisher
//! information of the state obeys
//! `J_{k+1} = (Q + F J_k⁻¹ Fᵀ)⁻¹ + E[J_z(x_{k+1})]`, `J_0 = P_0⁻¹`, and any estimator's
//! mean-square error satisfies `MSE_k ⪰ J_k⁻¹`. The per-measurement information is
//! - bearing (unit vector, tangential noise σg per axis): `P_g / (σg² r²)` on position;
//! - sqrt strength `h = c / r` with noise σn: `∇h ∇hᵀ / σn²`, `∇h = [−c gᵀ / r², 0, 1 / r]`.
//!
//! A single frame's information has rank 3 on `(p, c)`: its null vector is `(g, c / r)`, the
//! same as the pseudo-linear `H`'s. Only the change of the geometry over time (the sensor's
//! own higher-order motion) fills that direction; [`crate::observability`] turns that into a
//! number.

use nalgebra::SMatrix;

use crate::error::{Error, Result};
use crate::filter::{Belief, Covariance, NoiseModel, POS, POW, State};
use crate::geometry::{Vec3, projector};

/// Fisher information (7×7) of one measurement taken from `sensor` of an emitter in state `x`;
/// `with_strength = false` gives the bearing-only information (zero on `c`).
pub fn measurement_information(
    x: &State,
    sensor: &Vec3,
    noise: &NoiseModel,
    with_strength: bool,
) -> Covariance {
    let d = x.fixed_rows::<3>(POS) - sensor;
    let r = d.norm();
    let mut j = Covariance::zeros();
    if r <= 0.0 || !r.is_finite() {
        return j;
    }
    let g = d / r;
    let bearing = projector(&g) / (noise.bearing_sigma * r).powi(2);
    j.fixed_view_mut::<3, 3>(POS, POS).copy_from(&bearing);
    if with_strength {
        let c = x[POW];
        let mut grad = State::zeros();
        grad.fixed_rows_mut::<3>(POS)
            .copy_from(&(g * (-c / (r * r))));
        grad[POW] = 1.0 / r;
        j += grad * grad.transpose() / noise.sqrt_strength_sigma.powi(2);
    }
    j
}

/// The Tichavský recursion for an `N`-state model (7: bearing-strength, 6: bearing-only).
#[derive(Debug, Clone)]
pub struct Pcrlb<const N: usize> {
    information: SMatrix<f64, N, N>,
    bound: SMatrix<f64, N, N>,
    noise: NoiseModel,
}

impl<const N: usize> Pcrlb<N> {
    /// Starts from the prior covariance `P_0` (`J_0 = P_0⁻¹`).
    pub fn new(p0: &SMatrix<f64, N, N>, noise: NoiseModel) -> Result<Self> {
        let information = p0
            .cholesky()
            .ok_or(Error::InvalidParameter {
                name: "P0",
                reason: "prior covariance is not positive definite".into(),
            })?
            .inverse();
        Ok(Self {
            information,
            bound: *p0,
            noise,
        })
    }

    /// Advances by `dt` seconds and adds the (expected) information of the measurement there.
    pub fn step(&mut self, dt: f64, measurement_info: &SMatrix<f64, N, N>) -> Result<()> {
        let prior = Belief {
            x: nalgebra::SVector::<f64, N>::zeros(),
            p: self.bound,
            stamp_ns: 0,
        }
        .predicted(dt, &self.noise, 0)?;
        let predicted_information = prior
            .p
            .cholesky()
            .ok_or(Error::Numerical("PCRLB prediction"))?
            .inverse();
        let information = predicted_information + measurement_info;
        let bound = information
            .cholesky()
            .ok_or(Error::Numerical("PCRLB information"))?
            .inverse();
        self.information = information;
        self.bound = 0.5 * (bound + bound.transpose());
        Ok(())
    }

    /// The bound `J⁻¹` on the state error covariance.
    pub fn bound(&self) -> &SMatrix<f64, N, N> {
        &self.bound
    }

    /// The information matrix `J`.
    pub fn information(&self) -> &SMatrix<f64, N, N> {
        &self.information
    }

    /// Lower bound on the position mean-square error, m² (trace of the position block).
    pub fn position_mse(&self) -> f64 {
        (0..3).map(|i| self.bound[(POS + i, POS + i)]).sum()
    }
}

/// The top-left `N×N` block of a 7×7 information matrix (6: drop `c` for bearing-only).
pub fn leading_block<const N: usize>(m: &Covariance) -> SMatrix<f64, N, N> {
    m.fixed_view::<N, N>(0, 0).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn single_frame_information_has_the_range_power_null_vector() {
        let x = State::from_column_slice(&[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.3]);
        let sensor = Vec3::new(1.0, 2.0, -1.0);
        let j = measurement_information(&x, &sensor, &NoiseModel::paper(), true);
        let d = x.fixed_rows::<3>(0) - sensor;
        let r = d.norm();
        let mut null = State::zeros();
        null.fixed_rows_mut::<3>(0).copy_from(&(d / r));
        null[POW] = 1.3 / r;
        assert!((j * null).norm() < 1e-9 * j.norm());
        // Rank 3 on (p, c): three non-negligible eigenvalues.
        let eig = j.symmetric_eigen().eigenvalues;
        let big = eig.iter().filter(|v| **v > 1e-9 * j.norm()).count();
        assert_eq!(big, 3);
    }

    /// Along the paper's radial trajectory the summed bearing-only information is singular
    /// exactly along the line of sight, while the bearing-strength information on `(p, c)` has
    /// full rank: the strength row, seen from changing ranges, fills the missing direction.
    #[test]
    fn radial_information_is_singular_along_the_line_of_sight_only_without_strength() {
        let noise = NoiseModel::paper();
        let x = State::from_column_slice(&[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let (mut bo, mut bs) = (Covariance::zeros(), Covariance::zeros());
        for k in 1..=400 {
            let tau = (k as f64 * 0.02) % 8.0;
            let y = if tau < 4.0 {
                5.0 + 4.0 * tau - tau * tau
            } else {
                5.0 - 4.0 * (tau - 4.0) + (tau - 4.0).powi(2)
            };
            let sensor = Vec3::new(0.0, y, 0.0);
            bo += measurement_information(&x, &sensor, &noise, false);
            bs += measurement_information(&x, &sensor, &noise, true);
        }
        let pos = bo.fixed_view::<3, 3>(0, 0).into_owned();
        let eig = pos.symmetric_eigen();
        let i = eig.eigenvalues.imin();
        assert!(
            eig.eigenvalues[i] < 1e-9 * eig.eigenvalues.max(),
            "{}",
            eig.eigenvalues
        );
        assert!(
            eig.eigenvectors.column(i).y.abs() > 1.0 - 1e-12,
            "null direction is the line of sight"
        );
        let idx = [0, 1, 2, POW];
        let pc = nalgebra::Matrix4::from_fn(|a, b| bs[(idx[a], idx[b])]);
        let ev = pc.symmetric_eigen().eigenvalues;
        assert!(
            ev.min() > 1e-6 * ev.max(),
            "bearing-strength information {ev}"
        );
        assert!(ev.min() > 1e3, "and not marginally: λ_min = {}", ev.min());
    }

    #[test]
    fn with_no_process_noise_and_a_static_sensor_the_bound_only_shrinks_across_the_ray() {
        let noise = NoiseModel {
            accel_sigma: 0.0,
            power_sigma: 0.0,
            ..NoiseModel::paper()
        };
        let x = State::from_column_slice(&[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let sensor = Vec3::zeros();
        let p0 = SMatrix::<f64, 6, 6>::identity() * 0.1;
        let mut bo = Pcrlb::<6>::new(&p0, noise).expect("pd");
        let info = leading_block::<6>(&measurement_information(&x, &sensor, &noise, false));
        for _ in 0..200 {
            bo.step(0.02, &info).expect("step");
        }
        // Range (y) stays at its prior share, cross-range collapses.
        assert!(bo.bound()[(1, 1)] > 0.05, "{}", bo.bound()[(1, 1)]);
        assert!(bo.bound()[(0, 0)] < 1e-3);
    }
}

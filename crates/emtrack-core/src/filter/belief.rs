//! The Gaussian belief every estimator carries, the paper's motion model, and the linear
//! update steps they share.
//!
//! State layout (`N = 7` for bearing-strength, `N = 6` for bearing-only):
//! `[p_e (0..3), v_e (3..6), c = sqrt(n_e) (6)]`.
//!
//! Every step computes a candidate belief and returns it; the caller commits it only if it is
//! finite. That is how a bad measurement can never leave a half-updated, NaN-poisoned filter.

use nalgebra::{SMatrix, SVector};

use super::NoiseModel;
use crate::error::{Error, Result};

/// Index of the first position component.
pub const POS: usize = 0;
/// Index of the first velocity component.
pub const VEL: usize = 3;
/// Index of `c = sqrt(n_e)` in the bearing-strength state.
pub const POW: usize = 6;

/// Mean, covariance and stamp of an `N`-state estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Belief<const N: usize> {
    /// State mean.
    pub x: SVector<f64, N>,
    /// State covariance (kept symmetric).
    pub p: SMatrix<f64, N, N>,
    /// Stamp of the belief, nanoseconds.
    pub stamp_ns: u64,
}

impl<const N: usize> Belief<N> {
    /// Whether mean and covariance are all finite.
    ///
    pub fn is_finite(&self) -> bool {
        all_finite(self.x.as_slice()) && all_finite(self.p.as_slice())
    }

    /// Checks a prior handed in from outside: finite, symmetric (to rounding) and positive
    /// definite.
    pub fn validated(self) -> Result<Self> {
        if !self.is_finite() {
            return Err(Error::InvalidParameter {
                name: "prior",
                reason: "mean or covariance is not finite".into(),
            });
        }
        let asym = (self.p - self.p.transpose()).abs().max();
        if asym > 1e-9 * self.p.abs().max().max(1.0) {
            return Err(Error::InvalidParameter {
                name: "prior",
                reason: format!("covariance is not symmetric (max asymmetry {asym})"),
            });
        }
        if self.p.cholesky().is_none() {
            return Err(Error::InvalidParameter {
                name: "prior",
                reason: "covariance is not positive definite".into(),
            });
        }
        Ok(self)
    }

    /// Position part of the mean.
    pub fn position(&self) -> SVector<f64, 3> {
        self.x.fixed_rows::<3>(POS).into_owned()
    }

    /// The paper's discrete double integrator over `dt` seconds:
    /// `x ← F x`, `P ← F P Fᵀ + B Σq Bᵀ` with `Σq = diag(σa², σa², σa², σc²)`.
    ///
    /// `F P Fᵀ` is formed in place from the structure of `F` (add `dt` × velocity rows to the
    /// position rows, then the same for columns) rather than by two dense 7×7 products.
    pub fn predicted(&self, dt: f64, noise: &NoiseModel, stamp_ns: u64) -> Result<Self> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(Error::BadTimeStep { dt_s: dt });
        }
        let mut next = *self;
        for i in 0..3 {
            next.x[POS + i] += dt * next.x[VEL + i];
        }
        let p = &mut next.p;
        for i in 0..3 {
            for j in 0..N {
                p[(POS + i, j)] += dt * p[(VEL + i, j)];
            }
        }
        for j in 0..3 {
            for i in 0..N {
                p[(i, POS + j)] += dt * p[(i, VEL + j)];
            }
        }
        let qa = noise.accel_sigma * noise.accel_sigma;
        let (q_pp, q_pv, q_vv) = (0.25 * dt.powi(4) * qa, 0.5 * dt.powi(3) * qa, dt * dt * qa);
        for i in 0..3 {
            p[(POS + i, POS + i)] += q_pp;
            p[(POS + i, VEL + i)] += q_pv;
            p[(VEL + i, POS + i)] += q_pv;
            p[(VEL + i, VEL + i)] += q_vv;
        }
        if N > POW {
            p[(POW, POW)] += noise.power_sigma * noise.power_sigma;
        }
        next.stamp_ns = stamp_ns;
        Ok(next)
    }

    /// Keeps `c = sqrt(n_e)` at or above `floor` (a negative power has no meaning and would flip
    /// the strength row's geometry). Returns whether it had to.
    pub fn clamp_power(&mut self, floor: f64) -> bool {
        if N > POW && self.x[POW] < floor {
            self.x[POW] = floor;
            true
        } else {
            false
        }
    }
}

/// Whether every value is finite. `v * 0` is 0 for finite `v` and NaN otherwise; summing it into
/// eight independent accumulators has no early exit and no long dependency chain, so it
/// vectorizes (this runs twice per frame, on 56 values).
fn all_finite(values: &[f64]) -> bool {
    let mut acc = [0.0f64; 8];
    let chunks = values.chunks_exact(8);
    for v in chunks.remainder() {
        acc[0] += v * 0.0;
    }
    for chunk in chunks {
        for (a, v) in acc.iter_mut().zip(chunk) {
            *a += v * 0.0;
        }
    }
    acc.iter().sum::<f64>() == 0.0
}

/// The Joseph-form covariance update `(I − K H) P (I − K H)ᵀ + K R Kᵀ`, valid for any gain `K`
/// (optimal, bias-compensated, pseudo-inverse, or from another iterate's linearization).
///
/// Expanded as `P − K(HP) − (K(HP))ᵀ + K S Kᵀ` with `S = H P Hᵀ + R`, which is the same
/// polynomial in `K` (so it keeps Joseph's validity for a non-optimal gain) but costs three
/// `N×M×N` products instead of two `N×N×N` ones, reusing `HP` and `S` from the gain. The result
/// is symmetrized; [`joseph_product`] is the textbook product form it is tested against.
pub fn joseph<const N: usize, const M: usize>(
    p: &SMatrix<f64, N, N>,
    step: &LinearStep<N, M>,
) -> SMatrix<f64, N, N> {
    let khp = step.gain * step.hp;
    let out = p - khp - khp.transpose() + step.gain * step.s * step.gain.transpose();
    0.5 * (out + out.transpose())
}

/// The textbook product form `(I − K H) P (I − K H)ᵀ + K R Kᵀ` (reference for tests).
#[cfg(test)]
pub fn joseph_product<const N: usize, const M: usize>(
    p: &SMatrix<f64, N, N>,
    k: &SMatrix<f64, N, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
) -> SMatrix<f64, N, N> {
    let a = SMatrix::<f64, N, N>::identity() - k * h;
    a * p * a.transpose() + k * r * k.transpose()
}

/// One linear(ized) Kalman step: the gain and the pieces the covariance update reuses.
#[derive(Debug, Clone, Copy)]
pub struct LinearStep<const N: usize, const M: usize> {
    /// Gain (`P Hᵀ S⁻¹` unless replaced).
    pub gain: SMatrix<f64, N, M>,
    /// `H P`.
    pub hp: SMatrix<f64, M, N>,
    /// Innovation covariance `S = H P Hᵀ + R`.
    pub s: SMatrix<f64, M, M>,
    /// Normalized innovation squared `yᵀ S⁻¹ y`.
    pub nis: f64,
}

/// Gain and NIS of the measurement `y = H δx + noise(R)` for the prior covariance `p`, with `S`
/// solved by Cholesky. Fails (instead of producing garbage) when `S` is not positive definite.
pub fn kalman_gain<const N: usize, const M: usize>(
    p: &SMatrix<f64, N, N>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
    y: &SVector<f64, M>,
) -> Result<LinearStep<N, M>> {
    let hp = h * p;
    let s = hp * h.transpose() + r;
    // Cholesky proves S positive definite; the explicit inverse (closed form for the 1–3 rows
    // used here) is then cheaper than triangular solves against the 7 columns of HP.
    if s.cholesky().is_none() {
        return Err(Error::Numerical(
            "innovation covariance is not positive definite",
        ));
    }
    let s_inv = s
        .try_inverse()
        .ok_or(Error::Numerical("innovation covariance is singular"))?;
    let gain = hp.transpose() * s_inv;
    let nis = y.dot(&(s_inv * y));
    Ok(LinearStep { gain, hp, s, nis })
}

/// The chi-square statistic `yᵀ S⁻¹ y` of the bearing rows (0, 1) of a 3-row residual,
/// marginalized from the full `S` (to gate the bearing apart from the strength). `None` if that
/// 2×2 block is not positive definite.
pub fn bearing_nis(s: &SMatrix<f64, 3, 3>, y: &SVector<f64, 3>) -> Option<f64> {
    let (a, b, d) = (s[(0, 0)], s[(0, 1)], s[(1, 1)]);
    let det = a * d - b * b;
    (a > 0.0 && det > 0.0)
        .then(|| (y[0] * y[0] * d - 2.0 * y[0] * y[1] * b + y[1] * y[1] * a) / det)
}

/// The chi-square statistic of the strength row (2) alone, marginalized from the full `S`.
pub fn strength_nis(s: &SMatrix<f64, 3, 3>, y: &SVector<f64, 3>) -> Option<f64> {
    (s[(2, 2)] > 0.0).then(|| y[2] * y[2] / s[(2, 2)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn noise() -> NoiseModel {
        NoiseModel::paper()
    }

    #[test]
    fn prediction_matches_dense_f_p_ft_plus_b_q_bt() {
        let dt = 0.037;
        let mut p = SMatrix::<f64, 7, 7>::from_fn(|i, j| ((i * 7 + j) as f64 * 0.37).sin());
        p = p * p.transpose() + SMatrix::identity();
        let b = Belief {
            x: SVector::<f64, 7>::from_fn(|i, _| i as f64 - 2.0),
            p,
            stamp_ns: 0,
        };
        let out = b.predicted(dt, &noise(), 37).expect("valid dt");
        let mut f = SMatrix::<f64, 7, 7>::identity();
        let mut bm = SMatrix::<f64, 7, 4>::zeros();
        for i in 0..3 {
            f[(i, i + 3)] = dt;
            bm[(i, i)] = 0.5 * dt * dt;
            bm[(i + 3, i)] = dt;
        }
        bm[(6, 3)] = 1.0;
        let n = noise();
        let sq = SMatrix::<f64, 4, 4>::from_diagonal(&nalgebra::Vector4::new(
            n.accel_sigma.powi(2),
            n.accel_sigma.powi(2),
            n.accel_sigma.powi(2),
            n.power_sigma.powi(2),
        ));
        assert_relative_eq!(out.x, f * b.x, epsilon = 1e-14);
        assert_relative_eq!(
            out.p,
            f * b.p * f.transpose() + bm * sq * bm.transpose(),
            epsilon = 1e-13
        );
        assert_eq!(out.stamp_ns, 37);
    }

    #[test]
    fn prediction_refuses_bad_steps() {
        let b = Belief::<6> {
            x: SVector::zeros(),
            p: SMatrix::identity(),
            stamp_ns: 0,
        };
        for dt in [0.0, -0.01, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                b.predicted(dt, &noise(), 1),
                Err(Error::BadTimeStep { .. })
            ));
        }
    }

    #[test]
    fn joseph_equals_standard_form_for_the_optimal_gain() {
        let p = SMatrix::<f64, 7, 7>::identity() * 0.3;
        let h = SMatrix::<f64, 3, 7>::from_fn(|i, j| ((i + 2 * j) as f64).cos());
        let r = SMatrix::<f64, 3, 3>::identity() * 0.01;
        let step = kalman_gain(&p, &h, &r, &SVector::zeros()).expect("pd");
        let standard = (SMatrix::<f64, 7, 7>::identity() - step.gain * h) * p;
        assert_relative_eq!(joseph(&p, &step), standard, epsilon = 1e-12);
    }

    #[test]
    fn expanded_joseph_equals_the_product_form_for_any_gain() {
        let mut p = SMatrix::<f64, 7, 7>::from_fn(|i, j| ((3 * i + j) as f64 * 0.7).sin());
        p = p * p.transpose() + SMatrix::identity() * 0.1;
        let h = SMatrix::<f64, 3, 7>::from_fn(|i, j| ((i + 2 * j) as f64).cos());
        let r = SMatrix::<f64, 3, 3>::identity() * 0.01;
        let mut step = kalman_gain(&p, &h, &r, &SVector::zeros()).expect("pd");
        // A deliberately wrong gain: Joseph must still give (I-KH)P(I-KH)' + KRK'.
        step.gain = step.gain * 0.7 + SMatrix::<f64, 7, 3>::from_fn(|i, j| 0.01 * (i + j) as f64);
        assert_relative_eq!(
            joseph(&p, &step),
            joseph_product(&p, &step.gain, &h, &r),
            epsilon = 1e-12
        );
    }

    #[test]
    fn validated_refuses_bad_priors() {
        let good = Belief::<6> {
            x: SVector::zeros(),
            p: SMatrix::identity(),
            stamp_ns: 0,
        };
        assert!(good.validated().is_ok());
        let mut bad = good;
        bad.p[(0, 1)] = 0.5;
        assert!(bad.validated().is_err(), "asymmetric");
        let mut bad = good;
        bad.p[(2, 2)] = -1.0;
        assert!(bad.validated().is_err(), "indefinite");
        let mut bad = good;
        bad.x[0] = f64::NAN;
        assert!(bad.validated().is_err(), "nan");
    }
}

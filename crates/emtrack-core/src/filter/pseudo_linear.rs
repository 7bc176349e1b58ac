//! The pseudo-linear update rules: the bearing-only baseline, the paper's 6-row form and the
//! equivalent minimal 3-row form (optionally bias-compensated).
//!
//! All of them multiply the nonlinear measurement equations through by the measured bearing
//! `g̃` and strength `ñ` so the emitter state appears linearly (paper §III-C):
//!
//! - bearing rows `Tᵀ p_s = Tᵀ p_e + r Tᵀ μ_g` (`T` an orthonormal basis of the plane ⟂ `g̃`);
//! - strength row `sqrt(ñ) g̃ᵀ p_s = sqrt(ñ) g̃ᵀ p_e − c + r (sqrt(ñ) g̃ᵀ μ_g − μ_n)`.
//!
//! The paper stacks `P_g̃ p_s` and `sqrt(ñ) p_s` into 6 rows; those have rank 3 (the tangential
//! part of the second block is `sqrt(ñ)` times the first), so its `S` is singular and the gain
//! needs a pseudo-inverse. The 3 rows above carry exactly the same information with a positive
//! definite `S`; a test checks that both give the same posterior.
//!
//! The pseudo-noise is scaled by the unknown true range `r`; like the authors we use the range
//! of the predicted estimate (never `c / sqrt(ñ)`, which is correlated with the current noise).

use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector3};

use super::belief::{Belief, LinearStep, POS, POW, joseph, kalman_gain};
use super::{
    CheckedMeasurement, FilterKind, FilterOptions, UpdateKind, UpdateReport, UpdateRule,
    gate_decision, gate_three_rows, gated_bearing_update,
};
use crate::error::{Error, Result};
use crate::geometry::{Vec3, projector, tangent_basis};

/// Ranges below this (metres) are treated as this when scaling the pseudo-noise, so an estimate
/// that wandered onto the sensor cannot make `R` vanish.
const MIN_RANGE: f64 = 1e-3;

fn predicted_range(position: &Vec3, sensor: &Vec3) -> f64 {
    (position - sensor).norm().max(MIN_RANGE)
}

/// The Kalman step of the leading `M` rows of a measurement, applied to `b`.
fn linear_update<const N: usize, const M: usize, const K: usize>(
    b: &Belief<N>,
    h: &SMatrix<f64, K, N>,
    r: &SMatrix<f64, K, K>,
    y: &SVector<f64, K>,
) -> Result<Belief<N>> {
    let h = h.fixed_rows::<M>(0).into_owned();
    let y = y.fixed_rows::<M>(0).into_owned();
    let r = r.fixed_view::<M, M>(0, 0).into_owned();
    let step = kalman_gain(&b.p, &h, &r, &y)?;
    Ok(Belief {
        x: b.x + step.gain * y,
        p: joseph(&b.p, &step),
        stamp_ns: b.stamp_ns,
    })
}

/// The bearing-only pseudo-linear KF on `[p_e, v_e]`: two tangent-plane rows per frame.
/// Equivalent to the classic `P_g̃ p_s = P_g̃ p_e` form with a pseudo-inverse.
#[derive(Debug, Clone, Copy, Default)]
pub struct BearingOnlyPlkf;

impl UpdateRule<6> for BearingOnlyPlkf {
    fn kind(&self) -> FilterKind {
        FilterKind::BearingOnly
    }

    fn update(
        &self,
        b: &Belief<6>,
        m: &CheckedMeasurement,
        options: &FilterOptions,
    ) -> Result<(Option<Belief<6>>, UpdateReport)> {
        let t = tangent_basis(&m.bearing);
        let mut h = SMatrix::<f64, 2, 6>::zeros();
        h.fixed_view_mut::<2, 3>(0, POS).copy_from(&t.transpose());
        let y = t.transpose() * (m.sensor - b.position());
        let r_hat = predicted_range(&b.position(), &m.sensor);
        let r = SMatrix::<f64, 2, 2>::identity() * (r_hat * options.noise.bearing_sigma).powi(2);
        gated_bearing_update(b, &h, &r, &y, options)
    }
}

/// The rows of the minimal pseudo-linear measurement at one frame.
struct MinimalRows {
    h: SMatrix<f64, 3, 7>,
    r: SMatrix<f64, 3, 3>,
    y: SVector<f64, 3>,
}

/// The minimal 3-row pseudo-linear measurement: two tangent-plane bearing rows and the radial
/// strength row (its values are unused when there is no usable strength).
///
/// `radial_bearing_sigma` is the std of the bearing noise along `g̃` that enters the strength
/// row through `sqrt(ñ) g̃ᵀ μ_g`: zero for a unit-vector bearing (its noise is tangential), and
/// σg under the paper's isotropic additive `μ_g`.
fn minimal_rows(
    b: &Belief<7>,
    m: &CheckedMeasurement,
    options: &FilterOptions,
    radial_bearing_sigma: f64,
) -> MinimalRows {
    let t = tangent_basis(&m.bearing);
    let d = m.sensor - b.position();
    let r_hat = predicted_range(&b.position(), &m.sensor);
    let sg2 = options.noise.bearing_sigma.powi(2);
    let mut h = SMatrix::<f64, 3, 7>::zeros();
    h.fixed_view_mut::<2, 3>(0, POS).copy_from(&t.transpose());
    let tb = t.transpose() * d;
    let s = m.sqrt_strength.unwrap_or(0.0);
    h.fixed_view_mut::<1, 3>(2, POS)
        .copy_from(&(s * m.bearing.transpose()));
    h[(2, POW)] = -1.0;
    let y = SVector::<f64, 3>::new(tb.x, tb.y, s * m.bearing.dot(&d) + b.x[POW]);
    let r_strength = m.sqrt_strength_sigma.powi(2) + s * s * radial_bearing_sigma.powi(2);
    MinimalRows {
        h,
        r: SMatrix::from_diagonal(&(Vector3::new(sg2, sg2, r_strength) * r_hat * r_hat)),
        y,
    }
}

/// The minimal 3-row pseudo-linear KF, optionally with first-order bias compensation.
#[derive(Debug, Clone, Copy, Default)]
pub struct MinimalPlkf {
    /// Apply the bias compensation after each update (`bc-plkf`).
    pub bias_compensation: bool,
    /// Std of a radial component of the bearing noise (0 for a unit-vector bearing; σg models
    /// the paper's isotropic additive noise, to show the equivalence with [`PaperPlkf`]).
    pub radial_bearing_sigma: f64,
}

impl MinimalPlkf {
    /// The bias compensation of the pseudo-linear estimator (Aidala–Nardone; recursive form of
    /// Nguyen & Doğançay 2017, extended here with the strength row):
    /// `x ← x⁺ + k P⁺ Mᵀ (M x⁺ − p_s) / ‖M x⁺ − p_s‖²`, where `k` counts the rows whose noise
    /// is correlated with `H`: 2 tangent bearing rows in 3-D, plus the strength row weighted by
    /// the share of `μ_n` in its noise.
    fn compensate(&self, b: &mut Belief<7>, m: &CheckedMeasurement, with_strength: bool) {
        let d = b.position() - m.sensor;
        let d2 = d.norm_squared().max(MIN_RANGE * MIN_RANGE);
        let mut k = 2.0;
        if with_strength {
            let sn2 = m.sqrt_strength_sigma.powi(2);
            let s2 = m.sqrt_strength.unwrap_or(0.0).powi(2);
            k += sn2 / (sn2 + s2 * self.radial_bearing_sigma.powi(2));
        }
        let correction = b.p.fixed_columns::<3>(POS) * d * (k / d2);
        b.x += correction;
    }
}

impl UpdateRule<7> for MinimalPlkf {
    fn kind(&self) -> FilterKind {
        if self.bias_compensation {
            FilterKind::BcPlkf
        } else {
            FilterKind::Plkf
        }
    }

    fn update(
        &self,
        b: &Belief<7>,
        m: &CheckedMeasurement,
        options: &FilterOptions,
    ) -> Result<(Option<Belief<7>>, UpdateReport)> {
        let rows = minimal_rows(b, m, options, self.radial_bearing_sigma);
        let full = kalman_gain(&b.p, &rows.h, &rows.r, &rows.y)?;
        let report = gate_three_rows(options.gate.as_ref(), m, &full, &rows.y)?;
        let mut candidate = match report.kind {
            UpdateKind::Rejected => return Ok((None, report)),
            UpdateKind::Full => Belief {
                x: b.x + full.gain * rows.y,
                p: joseph(&b.p, &full),
                stamp_ns: b.stamp_ns,
            },
            UpdateKind::BearingOnly => linear_update::<7, 2, 3>(b, &rows.h, &rows.r, &rows.y)?,
        };
        if self.bias_compensation {
            self.compensate(&mut candidate, m, report.kind == UpdateKind::Full);
        }
        Ok((Some(candidate), report))
    }
}

/// The paper's 6-row pseudo-linear measurement at one frame: `(H, z − H x, Σν)`.
pub(crate) fn paper_rows(
    b: &Belief<7>,
    m: &CheckedMeasurement,
    options: &FilterOptions,
    radial_bearing_sigma: f64,
) -> (SMatrix<f64, 6, 7>, SVector<f64, 6>, SMatrix<f64, 6, 6>) {
    let g = m.bearing;
    let s = m.sqrt_strength.unwrap_or(0.0);
    let pg = projector(&g);
    let d = m.sensor - b.position();
    let r_hat = predicted_range(&b.position(), &m.sensor);
    let sigma_mu: Matrix3<f64> =
        pg * options.noise.bearing_sigma.powi(2) + g * g.transpose() * radial_bearing_sigma.powi(2);
    let mut h = SMatrix::<f64, 6, 7>::zeros();
    h.fixed_view_mut::<3, 3>(0, POS).copy_from(&pg);
    h.fixed_view_mut::<3, 3>(3, POS)
        .copy_from(&(Matrix3::identity() * s));
    h.fixed_view_mut::<3, 1>(3, POW).copy_from(&(-g));
    let mut y = SVector::<f64, 6>::zeros();
    y.fixed_rows_mut::<3>(0).copy_from(&(pg * d));
    y.fixed_rows_mut::<3>(3).copy_from(&(d * s + g * b.x[POW]));
    // E = [[P_g, 0], [sqrt(ñ) I, −g̃]] (the paper prints `P_g μ_g` in the first block: a typo).
    let mut e = SMatrix::<f64, 6, 4>::zeros();
    e.fixed_view_mut::<3, 3>(0, 0).copy_from(&pg);
    e.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(Matrix3::identity() * s));
    e.fixed_view_mut::<3, 1>(3, 3).copy_from(&(-g));
    let mut sigma = SMatrix::<f64, 4, 4>::zeros();
    sigma.fixed_view_mut::<3, 3>(0, 0).copy_from(&sigma_mu);
    sigma[(3, 3)] = m.sqrt_strength_sigma.powi(2);
    (h, y, e * sigma * e.transpose() * (r_hat * r_hat))
}

/// Moore–Penrose pseudo-inverse by SVD, singular values below `1e-10 σ_max` treated as zero.
///
/// The SVD's iteration count is bounded and its input checked finite first: nalgebra's plain
/// `svd` loops forever on a matrix holding infinities (found by the garbage property test).
fn pinv<const M: usize>(s: &SMatrix<f64, M, M>) -> Result<SMatrix<f64, M, M>> {
    if !s.iter().all(|v| v.is_finite()) {
        return Err(Error::Numerical("S is not finite"));
    }
    let dynamic = DMatrix::from_column_slice(M, M, s.as_slice());
    let svd = dynamic
        .try_svd(true, true, f64::EPSILON, 200)
        .ok_or(Error::Numerical("SVD of S did not converge"))?;
    let eps = svd.singular_values.max() * 1e-10;
    let inv = svd
        .pseudo_inverse(eps)
        .map_err(|_| Error::Numerical("pseudo-inverse of S"))?;
    Ok(SMatrix::<f64, M, M>::from_column_slice(inv.as_slice()))
}

/// One pseudo-inverse Kalman step: returns the candidate belief and the NIS `yᵀ S⁺ y`.
fn pinv_update<const M: usize>(
    b: &Belief<7>,
    h: &SMatrix<f64, M, 7>,
    r: &SMatrix<f64, M, M>,
    y: &SVector<f64, M>,
) -> Result<(Belief<7>, f64)> {
    let hp = h * b.p;
    let s = hp * h.transpose() + r;
    let s_pinv = pinv(&s)?;
    let step = LinearStep {
        gain: hp.transpose() * s_pinv,
        hp,
        s,
        nis: y.dot(&(s_pinv * y)),
    };
    let candidate = Belief {
        x: b.x + step.gain * y,
        p: joseph(&b.p, &step),
        stamp_ns: b.stamp_ns,
    };
    Ok((candidate, step.nis))
}

/// The paper's bearing-strength PLKF exactly as written (§III-C, with `E`'s typo fixed): the
/// 6-row measurement `z = [P_g̃ p_s; sqrt(ñ) p_s]`, `H = [[P_g̃, 0, 0], [sqrt(ñ) I, 0, −g̃]]`,
/// `Σν = r̂² E diag(σg² I, σn²) Eᵀ` with `E = [[P_g̃, 0], [sqrt(ñ) I, −g̃]]`, and the gain
/// `K = P Hᵀ S⁺` by SVD pseudo-inverse because `S` has rank 3.
#[derive(Debug, Clone, Copy)]
pub struct PaperPlkf {
    /// Std of the bearing noise along `g̃`: `None` is the paper's isotropic `μ_g` (σg), `Some(0)`
    /// a unit-vector bearing with tangential-only noise.
    pub radial_bearing_sigma: Option<f64>,
}

impl UpdateRule<7> for PaperPlkf {
    fn kind(&self) -> FilterKind {
        FilterKind::Paper
    }

    fn update(
        &self,
        b: &Belief<7>,
        m: &CheckedMeasurement,
        options: &FilterOptions,
    ) -> Result<(Option<Belief<7>>, UpdateReport)> {
        let radial = self
            .radial_bearing_sigma
            .unwrap_or(options.noise.bearing_sigma);
        let (h, y, r) = paper_rows(b, m, options, radial);
        // The bearing block alone, P_g̃ p_s = P_g̃ p_e + r P_g̃ μ_g (rank 2), for frames whose
        // strength cannot be used.
        let bearing_step = pinv_update(
            b,
            &h.fixed_rows::<3>(0).into_owned(),
            &r.fixed_view::<3, 3>(0, 0).into_owned(),
            &y.fixed_rows::<3>(0).into_owned(),
        )?;
        let full_step = match m.sqrt_strength {
            Some(_) => Some(pinv_update(b, &h, &r, &y)?),
            None => None,
        };
        let (kind, degradation) = gate_decision(
            options.gate.as_ref(),
            m,
            full_step.map(|s| s.1),
            bearing_step.1,
            None,
        );
        let (candidate, nis, nis_dof) = match (kind, full_step) {
            (UpdateKind::Full, Some((c, nis))) => (c, nis, 3),
            _ => (bearing_step.0, bearing_step.1, 2),
        };
        let report = UpdateReport {
            kind,
            degradation,
            nis,
            nis_dof,
            power_clamped: false,
        };
        Ok(((kind != UpdateKind::Rejected).then_some(candidate), report))
    }
}

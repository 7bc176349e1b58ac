//! The pseudo-linear Kalman filters: the bearing-only baseline, the paper's 6-row form and the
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

use super::belief::{Belief, LinearStep, POS, POW, bearing_nis, joseph, kalman_gain, strength_nis};
use super::{
    CheckedMeasurement, Covariance, Estimator, FilterKind, FilterOptions, Measurement, State,
    UpdateKind, UpdateReport, check_stamp, commit, gate_decision, pad6, predict_belief,
};
use crate::error::{Error, Result};
use crate::geometry::{Vec3, projector, tangent_basis};

/// Ranges below this (metres) are treated as this when scaling the pseudo-noise, so an estimate
/// that wandered onto the sensor cannot make `R` vanish.
const MIN_RANGE: f64 = 1e-3;

fn predicted_range(position: &Vec3, sensor: &Vec3) -> f64 {
    (position - sensor).norm().max(MIN_RANGE)
}

/// The bearing-only pseudo-linear KF on `[p_e, v_e]`: two tangent-plane rows per frame.
/// Equivalent to the classic `P_g̃ p_s = P_g̃ p_e` form with a pseudo-inverse.
#[derive(Debug, Clone)]
pub struct BearingOnlyPlkf {
    belief: Belief<6>,
    options: FilterOptions,
}

impl BearingOnlyPlkf {
    /// From the position/velocity part of a 7-state prior.
    pub fn new(prior: &Belief<7>, options: FilterOptions) -> Self {
        Self {
            belief: Belief {
                x: prior.x.fixed_rows::<6>(0).into_owned(),
                p: prior.p.fixed_view::<6, 6>(0, 0).into_owned(),
                stamp_ns: prior.stamp_ns,
            },
            options,
        }
    }
}

impl Estimator for BearingOnlyPlkf {
    fn kind(&self) -> FilterKind {
        FilterKind::BearingOnly
    }
    fn stamp_ns(&self) -> u64 {
        self.belief.stamp_ns
    }
    fn state(&self) -> State {
        pad6(&self.belief).0
    }
    fn covariance(&self) -> Covariance {
        pad6(&self.belief).1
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
        let b = &self.belief;
        let t = tangent_basis(&m.bearing);
        let mut h = SMatrix::<f64, 2, 6>::zeros();
        h.fixed_view_mut::<2, 3>(0, POS).copy_from(&t.transpose());
        let y = t.transpose() * (m.sensor - b.position());
        let r_hat = predicted_range(&b.position(), &m.sensor);
        let r =
            SMatrix::<f64, 2, 2>::identity() * (r_hat * self.options.noise.bearing_sigma).powi(2);
        let step = kalman_gain(&b.p, &h, &r, &y)?;
        let report = |kind| UpdateReport {
            kind,
            degradation: None,
            nis: step.nis,
            nis_dof: 2,
            power_clamped: false,
        };
        if self.options.gate.is_some_and(|g| step.nis > g.bearing) {
            return Ok(UpdateReport {
                degradation: Some(super::Degradation::BearingGated),
                ..report(UpdateKind::Rejected)
            });
        }
        let candidate = Belief {
            x: b.x + step.gain * y,
            p: joseph(&b.p, &step),
            stamp_ns: b.stamp_ns,
        };
        commit(&mut self.belief, candidate)?;
        Ok(report(UpdateKind::BearingOnly))
    }
}

/// The rows of the minimal pseudo-linear measurement at one frame.
struct MinimalRows {
    h: SMatrix<f64, 3, 7>,
    /// Diagonal of the pseudo-noise covariance.
    r: Vector3<f64>,
    y: SVector<f64, 3>,
}

/// The minimal 3-row pseudo-linear measurement: two tangent-plane bearing rows and the radial
/// strength row (the bearing rows alone when there is no usable strength).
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
    let r_strength =
        options.noise.sqrt_strength_sigma.powi(2) + s * s * radial_bearing_sigma.powi(2);
    MinimalRows {
        h,
        r: Vector3::new(sg2, sg2, r_strength) * r_hat * r_hat,
        y,
    }
}

/// The minimal 3-row pseudo-linear KF, optionally with first-order bias compensation.
#[derive(Debug, Clone)]
pub struct MinimalPlkf {
    belief: Belief<7>,
    options: FilterOptions,
    bias_compensation: bool,
    radial_bearing_sigma: f64,
}

impl MinimalPlkf {
    /// A plain (`bias_compensation = false`) or bias-compensated minimal PLKF; the bearing is
    /// taken as a unit vector (no radial bearing noise).
    pub fn new(prior: Belief<7>, options: FilterOptions, bias_compensation: bool) -> Self {
        Self {
            belief: prior,
            options,
            bias_compensation,
            radial_bearing_sigma: 0.0,
        }
    }

    /// Models a radial component of the bearing noise with std `sigma` (the paper's isotropic
    /// additive noise is `sigma = σg`); used to show the equivalence with [`PaperPlkf`].
    pub fn with_radial_bearing_sigma(mut self, sigma: f64) -> Self {
        self.radial_bearing_sigma = sigma;
        self
    }

    /// The bias compensation of the pseudo-linear estimator (Aidala–Nardone; recursive form of
    /// Nguyen & Doğançay 2017, extended here with the strength row):
    /// `x ← x⁺ + k P⁺ Mᵀ (M x⁺ − p_s) / ‖M x⁺ − p_s‖²`, where `k` counts the rows whose noise
    /// is correlated with `H`: 2 tangent bearing rows in 3-D, plus the strength row weighted by
    /// the share of `μ_n` in its noise.
    fn compensate(&self, b: &mut Belief<7>, m: &CheckedMeasurement, rows_used: usize) {
        let d = b.position() - m.sensor;
        let d2 = d.norm_squared().max(MIN_RANGE * MIN_RANGE);
        let mut k = 2.0;
        if rows_used == 3 {
            let sn2 = self.options.noise.sqrt_strength_sigma.powi(2);
            let s2 = m.sqrt_strength.unwrap_or(0.0).powi(2);
            k += sn2 / (sn2 + s2 * self.radial_bearing_sigma.powi(2));
        }
        let correction = b.p.fixed_columns::<3>(POS) * d * (k / d2);
        b.x += correction;
    }
}

impl Estimator for MinimalPlkf {
    fn kind(&self) -> FilterKind {
        if self.bias_compensation {
            FilterKind::BcPlkf
        } else {
            FilterKind::Plkf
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
        let b = &self.belief;
        let rows = minimal_rows(b, &m, &self.options, self.radial_bearing_sigma);
        let r = SMatrix::<f64, 3, 3>::from_diagonal(&rows.r);
        let full = kalman_gain(&b.p, &rows.h, &r, &rows.y)?;
        let nis_bearing = bearing_nis(&full.s, &rows.y)
            .ok_or(Error::Numerical("bearing innovation covariance"))?;
        let strength_usable = m.sqrt_strength.is_some();
        let (kind, degradation) = gate_decision(
            self.options.gate.as_ref(),
            &m,
            strength_usable.then_some(full.nis),
            nis_bearing,
            strength_usable
                .then(|| strength_nis(&full.s, &rows.y))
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
            UpdateKind::Full => Belief {
                x: b.x + full.gain * rows.y,
                p: joseph(&b.p, &full),
                stamp_ns: b.stamp_ns,
            },
            UpdateKind::BearingOnly => {
                let h = rows.h.fixed_rows::<2>(0).into_owned();
                let y = rows.y.fixed_rows::<2>(0).into_owned();
                let r2 = r.fixed_view::<2, 2>(0, 0).into_owned();
                let step = kalman_gain(&b.p, &h, &r2, &y)?;
                Belief {
                    x: b.x + step.gain * y,
                    p: joseph(&b.p, &step),
                    stamp_ns: b.stamp_ns,
                }
            }
        };
        if self.bias_compensation {
            let rows_used = if kind == UpdateKind::Full { 3 } else { 2 };
            self.compensate(&mut candidate, &m, rows_used);
        }
        report.power_clamped = candidate.clamp_power(self.options.min_sqrt_power);
        commit(&mut self.belief, candidate)?;
        Ok(report)
    }
}

/// The paper's bearing-strength PLKF exactly as written (§III-C, with `E`'s typo fixed): the
/// 6-row measurement `z = [P_g̃ p_s; sqrt(ñ) p_s]`, `H = [[P_g̃, 0, 0], [sqrt(ñ) I, 0, −g̃]]`,
/// `Σν = r̂² E diag(σg² I, σn²) Eᵀ` with `E = [[P_g̃, 0], [sqrt(ñ) I, −g̃]]`, and the gain
/// `K = P Hᵀ S⁺` by SVD pseudo-inverse because `S` has rank 3.
#[derive(Debug, Clone)]
pub struct PaperPlkf {
    belief: Belief<7>,
    options: FilterOptions,
    radial_bearing_sigma: f64,
}

impl PaperPlkf {
    /// The paper's filter, with its isotropic bearing noise (radial std = σg).
    pub fn new(prior: Belief<7>, options: FilterOptions) -> Self {
        Self {
            belief: prior,
            radial_bearing_sigma: options.noise.bearing_sigma,
            options,
        }
    }

    /// Replaces the radial std of `μ_g` (0 models a unit-vector bearing with tangential-only
    /// noise); used to show the equivalence with [`MinimalPlkf`].
    pub fn with_radial_bearing_sigma(mut self, sigma: f64) -> Self {
        self.radial_bearing_sigma = sigma;
        self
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
    sigma[(3, 3)] = options.noise.sqrt_strength_sigma.powi(2);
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

impl Estimator for PaperPlkf {
    fn kind(&self) -> FilterKind {
        FilterKind::Paper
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
        let b = &self.belief;
        let (h, y, r) = paper_rows(b, &m, &self.options, self.radial_bearing_sigma);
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
            self.options.gate.as_ref(),
            &m,
            full_step.map(|s| s.1),
            bearing_step.1,
            None,
        );
        let (mut candidate, nis, nis_dof) = match (kind, full_step) {
            (UpdateKind::Full, Some((c, nis))) => (c, nis, 3),
            _ => (bearing_step.0, bearing_step.1, 2),
        };
        let mut report = UpdateReport {
            kind,
            degradation,
            nis,
            nis_dof,
            power_clamped: false,
        };
        if kind == UpdateKind::Rejected {
            return Ok(report);
        }
        report.power_clamped = candidate.clamp_power(self.options.min_sqrt_power);
        commit(&mut self.belief, candidate)?;
        Ok(report)
    }
}

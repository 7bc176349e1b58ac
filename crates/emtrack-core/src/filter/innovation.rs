//! What a track expects to see in a frame, and how well one candidate fits it: the predicted
//! bearing and `sqrt(strength)`, their innovation covariance `S = H P Hᵀ + R`, and the
//! chi-square tests of the filters' own gate.
//!
//! A multi-target tracker needs the fit of every (track, candidate) pair *before* it decides
//! which candidate updates which track, and cannot afford an update per pair (10 tracks and 30
//! candidates are 300 pairs a frame). So the part that depends on the track alone (`H`, `H P
//! Hᵀ`, the predicted line of sight) is computed once per track and frame, and a candidate
//! costs its residual and a 3×3 solve. The linearization is the EKF's (at the prediction, the
//! tangent-plane bearing through the sphere's logarithm map and `sqrt(ñ) = c / r`), whatever
//! estimator the track runs: for `ekf` the NIS is the one its update gates with, to rounding
//! (tested); for the pseudo-linear estimators it is the consistent yardstick they lack.
//!
//! The association cost is the generalized statistical distance `NIS + ln det S` (−2 ln of the
//! Gaussian likelihood, without its constant): a wide, uncertain track does not attract
//! candidates merely because its NIS is small. A candidate without a usable strength is scored
//! on its bearing rows and the strength row's expected NIS, 1, so that its cost is comparable
//! with a full candidate's: `NIS_b + 1 + ln det S`.

use nalgebra::{Matrix3, Matrix3x2, SVector, Vector3};

use super::belief::{POW, bearing_nis, strength_nis};
use super::ekf::{measurement_jacobian, tangent_residual};
use super::{
    Covariance, Degradation, Gate, Measurement, NoiseModel, State, UpdateKind, gate_decision,
};
use crate::error::{Error, Result, ensure_finite};
use crate::geometry::Vec3;

/// A track's expected measurement at one frame (one sensor position).
#[derive(Debug, Clone, Copy)]
pub struct PredictedMeasurement {
    noise: NoiseModel,
    line_of_sight: Vec3,
    basis: Matrix3x2<f64>,
    /// `c / r`, when the track estimates `c`.
    sqrt_strength: Option<f64>,
    /// `H P Hᵀ` of the three rows (the strength row is unused without `c`).
    hph: Matrix3<f64>,
}

/// How one candidate fits a [`PredictedMeasurement`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assessment {
    /// What the filter's update would use: `Rejected` when the bearing fails its gate.
    pub kind: UpdateKind,
    /// Why less than everything (as in [`super::UpdateReport`]).
    pub degradation: Option<Degradation>,
    /// NIS of the rows `kind` uses (3-dof full, 2-dof bearing).
    pub nis: f64,
    /// Its degrees of freedom.
    pub nis_dof: u8,
    /// `NIS + ln det S` (see the module's doc); infinite when rejected.
    pub cost: f64,
}

impl PredictedMeasurement {
    /// The expectation of a track with mean `state` and covariance `covariance` (both already
    /// predicted to the frame's stamp) seen from `sensor`; `with_strength` for estimators
    /// that carry `c` (row and column 6 of `covariance` are ignored otherwise).
    pub fn new(
        state: &State,
        covariance: &Covariance,
        sensor: &Vec3,
        noise: &NoiseModel,
        with_strength: bool,
    ) -> Result<Self> {
        ensure_finite("sensor position", sensor.as_slice())?;
        ensure_finite("track state", state.as_slice())?;
        ensure_finite("track covariance", covariance.as_slice())?;
        let (los, mut h) = measurement_jacobian(state, sensor);
        if !with_strength {
            h.fixed_rows_mut::<1>(2).fill(0.0);
        }
        let hph = h * covariance * h.transpose();
        Ok(Self {
            noise: noise.validated()?,
            line_of_sight: los.g,
            basis: los.basis,
            sqrt_strength: with_strength.then_some(state[POW] / los.r),
            hph: 0.5 * (hph + hph.transpose()),
        })
    }

    /// The unit line of sight to the predicted position.
    pub fn line_of_sight(&self) -> Vec3 {
        self.line_of_sight
    }

    /// The largest angle between a candidate's bearing and [`Self::line_of_sight`] that can
    /// pass `gate`'s bearing test, rad: `NIS_b = yᵀ S_b⁻¹ y ≥ ‖y‖² / λ_max(S_b)` and `‖y‖` is
    /// that angle, so a candidate farther off is refused without its residual. What lets a
    /// tracker skip most pairs of a cluttered frame with a dot product.
    pub fn max_bearing_angle(&self, gate: &Gate) -> f64 {
        let sg2 = self.noise.bearing_sigma.powi(2);
        let (a, b, d) = (
            self.hph[(0, 0)] + sg2,
            self.hph[(0, 1)],
            self.hph[(1, 1)] + sg2,
        );
        let lambda_max = 0.5 * (a + d) + (0.25 * (a - d).powi(2) + b * b).sqrt();
        (gate.bearing * lambda_max).sqrt()
    }

    /// The innovation covariance with the strength σ `sigma_n`.
    fn s(&self, sigma_n: f64) -> Matrix3<f64> {
        let sg2 = self.noise.bearing_sigma.powi(2);
        self.hph + Matrix3::from_diagonal(&Vector3::new(sg2, sg2, sigma_n * sigma_n))
    }

    /// `ln det` of the rows a track is scored on, from the Cholesky factor `l` of the 3×3 `S`:
    /// all three rows with `c`, the bearing's two without (the leading 2×2 block of `l` is the
    /// factor of the leading block of `S`).
    fn ln_det(&self, l: &Matrix3<f64>) -> f64 {
        let rows = if self.sqrt_strength.is_some() { 3 } else { 2 };
        2.0 * (0..rows).map(|i| l[(i, i)].ln()).sum::<f64>()
    }

    /// How `m` fits, under `gate` (`None`: only the measurement's own checks). `m`'s stamp and
    /// sensor position are not compared with the prediction's: the caller predicts every
    /// track to the frame of its candidates. An invalid measurement (NaN, a bearing of zero
    /// length) is an error, as in an update.
    pub fn assess(&self, m: &Measurement, gate: Option<&Gate>) -> Result<Assessment> {
        let mut checked = m.checked(&self.noise)?;
        let y_b = tangent_residual(&self.line_of_sight, &self.basis, &checked.bearing);
        let s = self.s(checked.sqrt_strength_sigma);
        let y_n = match (self.sqrt_strength, checked.sqrt_strength) {
            (Some(predicted), Some(measured)) => measured - predicted,
            _ => {
                checked.sqrt_strength = None;
                0.0
            }
        };
        let y = SVector::<f64, 3>::new(y_b.x, y_b.y, y_n);
        let nis_bearing = bearing_nis(&s, &y).ok_or(Error::Numerical(
            "bearing innovation covariance is not positive definite",
        ))?;
        let cholesky = s.cholesky().ok_or(Error::Numerical(
            "innovation covariance is not positive definite",
        ))?;
        let nis_full = checked.sqrt_strength.map(|_| cholesky.solve(&y).dot(&y));
        let nis_strength = nis_full.and_then(|_| strength_nis(&s, &y));
        let (kind, mut degradation) =
            gate_decision(gate, &checked, nis_full, nis_bearing, nis_strength);
        if self.sqrt_strength.is_none() && kind == UpdateKind::BearingOnly {
            degradation = None; // a bearing-only estimator misses nothing it could use
        }
        let ln_det = self.ln_det(&cholesky.l());
        let expected_strength_row = if self.sqrt_strength.is_some() {
            1.0
        } else {
            0.0
        };
        let (nis, nis_dof, cost) = match (kind, nis_full) {
            (UpdateKind::Rejected, _) => (nis_bearing, 2, f64::INFINITY),
            (UpdateKind::Full, Some(full)) => (full, 3, full + ln_det),
            _ => (nis_bearing, 2, nis_bearing + expected_strength_row + ln_det),
        };
        Ok(Assessment {
            kind,
            degradation,
            nis,
            nis_dof,
            cost,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::{Belief, FilterKind, FilterOptions, new_estimator};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn prior() -> Belief<7> {
        let mut p = Covariance::identity() * 0.2;
        p[(0, 1)] = 0.05;
        p[(1, 0)] = 0.05;
        p[(6, 6)] = 0.04;
        Belief {
            x: State::from_column_slice(&[0.5, 9.0, 0.3, 0.2, -0.1, 0.0, 1.1]),
            p,
            stamp_ns: 0,
        }
    }

    /// Measurements scattered around the prediction, some far enough to fail a gate, some
    /// without a strength.
    fn measurements(sensor: Vec3, n: usize) -> Vec<Measurement> {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut normal = move || -> f64 { StandardNormal.sample(&mut rng) };
        let truth = Vec3::new(0.5, 9.0, 0.3);
        (0..n)
            .map(|k| {
                let spread = if k % 3 == 0 { 0.3 } else { 0.05 };
                let d =
                    (truth - sensor).normalize() + Vec3::new(normal(), normal(), normal()) * spread;
                let sqrt_n = 1.1 / (truth - sensor).norm() + normal() * spread * 0.5;
                Measurement {
                    stamp_ns: 20_000_000,
                    sensor_position: sensor,
                    bearing: d.normalize(),
                    strength: (k % 5 != 0 && sqrt_n > 0.0).then_some(sqrt_n * sqrt_n),
                    sqrt_strength_sigma: None,
                }
            })
            .collect()
    }

    #[test]
    fn the_ekf_update_gates_with_the_same_nis_and_decision() {
        let sensor = Vec3::new(0.0, 4.0, 0.5);
        let options = FilterOptions {
            gate: Some(Gate::with_probability(0.999).expect("valid")),
            ..FilterOptions::paper()
        };
        for kind in [FilterKind::Ekf, FilterKind::BearingOnlyEkf] {
            let (mut full, mut bearing, mut rejected) = (0, 0, 0);
            for m in measurements(sensor, 60) {
                let mut filter = new_estimator(kind, &prior(), options).expect("valid");
                filter.predict(m.stamp_ns).expect("predicts");
                let predicted = PredictedMeasurement::new(
                    &filter.state(),
                    &filter.covariance(),
                    &sensor,
                    &options.noise,
                    kind.uses_strength(),
                )
                .expect("valid");
                let a = predicted.assess(&m, options.gate.as_ref()).expect("valid");
                let report = filter.update(&m).expect("valid");
                assert_eq!(a.kind, report.kind, "{kind}: {m:?}");
                assert_eq!(a.degradation, report.degradation, "{kind}: {m:?}");
                assert_eq!(a.nis_dof, report.nis_dof);
                approx::assert_relative_eq!(a.nis, report.nis, max_relative = 1e-9);
                // The coarse bound never refuses what the gate passes.
                if a.kind != UpdateKind::Rejected {
                    let angle = predicted.line_of_sight().angle(&m.bearing);
                    assert!(
                        angle <= predicted.max_bearing_angle(options.gate.as_ref().expect("set"))
                    );
                }
                match a.kind {
                    UpdateKind::Full => full += 1,
                    UpdateKind::BearingOnly => bearing += 1,
                    UpdateKind::Rejected => rejected += 1,
                }
            }
            // Every branch was exercised (the strength rows only with `c`).
            assert!(
                rejected > 0 && bearing > 0,
                "{kind}: {full} {bearing} {rejected}"
            );
            assert_eq!(full > 0, kind.uses_strength(), "{kind}");
        }
    }

    #[test]
    fn the_cost_is_the_negative_log_likelihood_up_to_a_constant() {
        let sensor = Vec3::new(0.0, 4.0, 0.5);
        let noise = NoiseModel::paper();
        let b = prior();
        let predicted = PredictedMeasurement::new(&b.x, &b.p, &sensor, &noise, true).expect("ok");
        let m = measurements(sensor, 2)[1];
        let a = predicted.assess(&m, None).expect("valid");
        assert_eq!(a.kind, UpdateKind::Full);
        // A wider track (the same mean, four times the covariance) fits the same candidate
        // with a smaller NIS but a larger ln det S: the cost is not the NIS alone.
        let wide = PredictedMeasurement::new(&b.x, &(b.p * 4.0), &sensor, &noise, true)
            .expect("ok")
            .assess(&m, None)
            .expect("valid");
        assert!(wide.nis < a.nis);
        let s = predicted.s(noise.sqrt_strength_sigma);
        approx::assert_relative_eq!(a.cost - a.nis, s.determinant().ln(), max_relative = 1e-9);
        assert!(wide.cost > a.cost, "{} vs {}", wide.cost, a.cost);
    }

    #[test]
    fn a_bearing_opposite_the_prediction_fails_the_gate() {
        let sensor = Vec3::new(0.0, 4.0, 0.5);
        let b = prior();
        let p =
            PredictedMeasurement::new(&b.x, &b.p, &sensor, &NoiseModel::paper(), true).expect("ok");
        let gate = Gate::with_probability(0.999).expect("valid");
        let m = Measurement {
            bearing: -p.line_of_sight(),
            ..measurements(sensor, 1)[0]
        };
        assert_eq!(
            p.assess(&m, Some(&gate)).expect("valid").kind,
            UpdateKind::Rejected
        );
    }

    #[test]
    fn an_invalid_candidate_is_an_error_and_a_bad_track_is_refused() {
        let sensor = Vec3::new(0.0, 4.0, 0.5);
        let noise = NoiseModel::paper();
        let b = prior();
        let predicted = PredictedMeasurement::new(&b.x, &b.p, &sensor, &noise, true).expect("ok");
        let mut m = measurements(sensor, 1)[0];
        m.bearing = Vec3::new(f64::NAN, 1.0, 0.0);
        assert!(predicted.assess(&m, None).is_err());
        let mut x = b.x;
        x[3] = f64::INFINITY;
        assert!(PredictedMeasurement::new(&x, &b.p, &sensor, &noise, true).is_err());
    }
}

//! Starting a track from its first measurement.
//!
//! One frame fixes the direction to the emitter and the ratio `c / r = sqrt(ñ)`, but not the
//! range and the power separately: along `(δp, δc) ∝ (g̃, sqrt(ñ))` a single frame carries no
//! information (that is the null vector of both `H` and the Fisher information). So the mean is
//! put along `g̃` at a prior range (or the range a prior power implies) and the covariance is
//! made large exactly along that direction and small across it, consistent with the frame.

use serde::{Deserialize, Serialize};

use super::belief::{Belief, POS, POW, VEL};
use super::{Covariance, Measurement, NoiseModel, State};
use crate::error::{Error, Result};
use crate::geometry::tangent_basis;

/// What is known about the emitter before the first frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum RangePrior {
    /// A guess of the range, with its std (metres).
    Range {
        /// Prior range, m.
        mean_m: f64,
        /// Its std, m.
        sigma_m: f64,
    },
    /// A guess of `c = sqrt(n_e)` (e.g. from the emitter class or a calibration), with its std.
    SqrtPower {
        /// Prior `c`.
        mean: f64,
        /// Its std.
        sigma: f64,
    },
}

/// Initialization settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitConfig {
    /// Prior on range or power.
    pub prior: RangePrior,
    /// Std of each velocity component of the emitter, m/s.
    pub velocity_sigma: f64,
}

impl Default for InitConfig {
    /// 10 m ± 5 m, emitter speed up to a few m/s.
    fn default() -> Self {
        Self {
            prior: RangePrior::Range {
                mean_m: 10.0,
                sigma_m: 5.0,
            },
            velocity_sigma: 2.0,
        }
    }
}

fn positive(name: &'static str, v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(Error::InvalidParameter {
            name,
            reason: format!("{v} must be finite and > 0"),
        })
    }
}

/// The 7-state belief at the first measurement's stamp.
///
/// With a range prior `(r0, σr)` and a usable strength: `p = p_s + r0 g̃`, `c = r0 sqrt(ñ)`, and
/// `P = σr² u uᵀ + r0² σg² T Tᵀ + r0² σn² e_c e_cᵀ + σv² I_v` with `u = (g̃, sqrt(ñ))`.
/// With a power prior `(c0, σc)`: `r0 = c0 / sqrt(ñ)` and the range uncertainty follows from
/// `σc` and the strength noise. Without a usable strength a range prior is required and `c`
/// starts at `r0 · sqrt(ñ)` of nothing, i.e. it stays at 1 with a std covering four decades;
/// the filter then learns it once strengths arrive.
pub fn initial_belief(
    m: &Measurement,
    config: &InitConfig,
    noise: &NoiseModel,
) -> Result<Belief<7>> {
    let cm = m.checked(noise)?;
    let g = cm.bearing;
    let t = tangent_basis(&g);
    let vel = positive("velocity_sigma", config.velocity_sigma)?;
    let mut x = State::zeros();
    let mut p = Covariance::zeros();
    let (r0, var_r, cov_rc, c0, var_c) = match (config.prior, cm.sqrt_strength) {
        (RangePrior::Range { mean_m, sigma_m }, Some(s)) => {
            let (r0, sr) = (positive("mean_m", mean_m)?, positive("sigma_m", sigma_m)?);
            // c = r s: δc = s δr + r δs, with δs the strength noise.
            let var_c = s * s * sr * sr + r0 * r0 * cm.sqrt_strength_sigma.powi(2);
            (r0, sr * sr, s * sr * sr, r0 * s, var_c)
        }
        (RangePrior::Range { mean_m, sigma_m }, None) => {
            let (r0, sr) = (positive("mean_m", mean_m)?, positive("sigma_m", sigma_m)?);
            (r0, sr * sr, 0.0, 1.0, 1e4)
        }
        (RangePrior::SqrtPower { mean, sigma }, Some(s)) => {
            let (c0, sc) = (positive("mean", mean)?, positive("sigma", sigma)?);
            let r0 = c0 / s;
            // r = c / s: δr = (δc − r δs) / s.
            let var_r = (sc * sc + r0 * r0 * cm.sqrt_strength_sigma.powi(2)) / (s * s);
            (r0, var_r, sc * sc / s, c0, sc * sc)
        }
        (RangePrior::SqrtPower { .. }, None) => {
            return Err(Error::InvalidParameter {
                name: "prior",
                reason: "a power prior needs a usable strength in the first measurement".into(),
            });
        }
    };
    x.fixed_rows_mut::<3>(POS).copy_from(&(cm.sensor + g * r0));
    x[POW] = c0;
    let cross = t * t.transpose() * (r0 * noise.bearing_sigma).powi(2);
    p.fixed_view_mut::<3, 3>(POS, POS)
        .copy_from(&(g * g.transpose() * var_r + cross));
    p.fixed_view_mut::<3, 1>(POS, POW).copy_from(&(g * cov_rc));
    p.fixed_view_mut::<1, 3>(POW, POS)
        .copy_from(&(g.transpose() * cov_rc));
    p[(POW, POW)] = var_c;
    p.fixed_view_mut::<3, 3>(VEL, VEL)
        .copy_from(&(nalgebra::Matrix3::identity() * vel * vel));
    Belief {
        x,
        p,
        stamp_ns: m.stamp_ns,
    }
    .validated()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec3;

    fn first() -> Measurement {
        Measurement {
            stamp_ns: 5,
            sensor_position: Vec3::new(0.0, 5.0, 0.0),
            bearing: Vec3::new(0.0, 1.0, 0.0),
            strength: Some(0.04), // c = 1 at r = 5
            sqrt_strength_sigma: None,
        }
    }

    #[test]
    fn range_prior_puts_the_mean_on_the_ray_and_the_doubt_along_it() {
        let cfg = InitConfig {
            prior: RangePrior::Range {
                mean_m: 8.0,
                sigma_m: 3.0,
            },
            velocity_sigma: 1.0,
        };
        let b = initial_belief(&first(), &cfg, &NoiseModel::paper()).expect("valid");
        assert!((b.x[1] - 13.0).abs() < 1e-12 && b.x[0] == 0.0);
        assert!((b.x[POW] - 8.0 * 0.2).abs() < 1e-12);
        assert_eq!(b.stamp_ns, 5);
        // The largest eigenvector of the (p, c) block is (g, sqrt(ñ)) normalized.
        let mut pc = nalgebra::Matrix4::<f64>::zeros();
        for (i, a) in [0, 1, 2, 6].iter().enumerate() {
            for (j, c) in [0, 1, 2, 6].iter().enumerate() {
                pc[(i, j)] = b.p[(*a, *c)];
            }
        }
        let eig = pc.symmetric_eigen();
        let imax = eig.eigenvalues.imax();
        let v = eig.eigenvectors.column(imax);
        let u = nalgebra::Vector4::new(0.0, 1.0, 0.0, 0.2).normalize();
        assert!(v.dot(&u).abs() > 0.999, "principal direction {v}");
    }

    #[test]
    fn power_prior_sets_the_range_from_the_strength() {
        let cfg = InitConfig {
            prior: RangePrior::SqrtPower {
                mean: 1.0,
                sigma: 0.1,
            },
            velocity_sigma: 1.0,
        };
        let b = initial_belief(&first(), &cfg, &NoiseModel::paper()).expect("valid");
        assert!(
            (b.x[1] - 10.0).abs() < 1e-9,
            "r0 = 1 / 0.2 = 5 m beyond the sensor"
        );
        assert!(b.p[(1, 1)] > 0.2, "range doubt from the power doubt");
    }

    #[test]
    fn bad_priors_and_measurements_are_refused() {
        let noise = NoiseModel::paper();
        let cfg = InitConfig {
            velocity_sigma: 0.0,
            ..InitConfig::default()
        };
        assert!(initial_belief(&first(), &cfg, &noise).is_err());
        let cfg = InitConfig {
            prior: RangePrior::SqrtPower {
                mean: 1.0,
                sigma: 0.1,
            },
            velocity_sigma: 1.0,
        };
        let mut m = first();
        m.strength = None;
        assert!(initial_belief(&m, &cfg, &noise).is_err());
        let mut m = first();
        m.bearing = Vec3::new(f64::NAN, 0.0, 1.0);
        assert!(initial_belief(&m, &InitConfig::default(), &noise).is_err());
        let mut m = first();
        m.strength = None;
        assert!(initial_belief(&m, &InitConfig::default(), &noise).is_ok());
    }
}

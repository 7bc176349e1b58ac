//! Estimators of the emitter state `[p_e, v_e, c = sqrt(n_e)]` from bearings and strengths,
//! behind one trait, [`Estimator`].
//!
//! | name | what it is |
//! |---|---|
//! | `bearing-only` | pseudo-linear KF on the two tangent-plane bearing rows, 6 states: the baseline the paper beats |
//! | `paper` | the paper's 6-row pseudo-linear measurement (§III-C, `E` typo fixed), gain by SVD pseudo-inverse |
//! | `plkf` | the equivalent minimal 3-row pseudo-linear form, Cholesky + Joseph |
//! | `bc-plkf` | `plkf` plus the first-order bias compensation of the pseudo-linear estimator |
//! | `ekf` | EKF on the tangent-plane bearing (2 rows) and `sqrt(strength)` (1 row), Joseph: the **default** |
//! | `iekf` | the same measurement with an iterated (Gauss–Newton) update |
//!
//! Why `ekf` is the default is measured, not argued (README, `emtrack sim`, and the tests):
//! - every pseudo-linear form puts the noisy measured bearing and strength into `H`, which biases
//!   it: range under-estimated, covariance over-confident, the bias growing with `P`. With the
//!   paper's narrow prior that costs accuracy (NEES ~23 instead of 7); started from one frame
//!   with a wide range prior, `paper` and `plkf` diverge in every run of the radial scenario;
//! - the EKF linearizes at the prediction, so its `H` holds no measurement noise; it is
//!   consistent (NEES in the 95 % band) and efficient (RMSE within 5 % of the Cramér–Rao bound),
//!   and converges from a single-frame start in every run;
//! - `bc-plkf` removes most of the pseudo-linear bias and comes close, but is not unbiased on
//!   noise-free data by construction;
//! - `iekf` recovers faster from the paper's far-off prior, but its Gauss–Newton iterate is the
//!   posterior *mode*, pulled toward the sensor when the range is uncertain: over-confident in the
//!   transient and lost in about half the single-frame starts.

mod belief;
mod ekf;
pub mod fixture;
mod init;
mod innovation;
mod pseudo_linear;

pub use belief::{Belief, POS, POW, VEL};
use belief::{LinearStep, bearing_nis, strength_nis};
pub use ekf::{BearingOnlyEkf, TangentEkf};
pub use init::{InitConfig, RangePrior, initial_belief};
pub use innovation::{Assessment, PredictedMeasurement};
pub use pseudo_linear::{BearingOnlyPlkf, MinimalPlkf, PaperPlkf};

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, ensure_finite};
use crate::geometry::{Vec3, seconds_between, unit_bearing};
use crate::stats::chi2_quantile;

/// The 7-state vector `[p_e, v_e, c]` every estimator reports.
pub type State = SVector<f64, 7>;
/// Its 7×7 covariance (row and column 6 are zero for `bearing-only`, which has no `c`).
pub type Covariance = SMatrix<f64, 7, 7>;

/// Measurement and process noise, in the paper's parametrization.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseModel {
    /// σg: bearing noise, radians, per tangent-plane axis (std of each component of the
    /// additive noise `μ_g` on the unit bearing).
    pub bearing_sigma: f64,
    /// σn: noise on `sqrt(strength)`, in sqrt of the strength's unit (the paper's `μ_n`).
    pub sqrt_strength_sigma: f64,
    /// σa: emitter acceleration noise, m/s² (driving the double integrator through `B`).
    pub accel_sigma: f64,
    /// σc: random walk of `c = sqrt(n_e)` per prediction step (the paper's `B` maps it with 1).
    pub power_sigma: f64,
}

impl NoiseModel {
    /// The values of the paper's simulations (§VI, matching the authors' code): σg = σn = 0.01,
    /// velocity noise 1e-3 m/s per 20 ms step (σa = 0.05 m/s²), σc = 1e-4 per step.
    pub fn paper() -> Self {
        Self {
            bearing_sigma: 0.01,
            sqrt_strength_sigma: 0.01,
            accel_sigma: 0.05,
            power_sigma: 1e-4,
        }
    }

    /// Checks every σ is finite and positive (σa, σc may be zero).
    pub fn validated(self) -> Result<Self> {
        for (name, v, allow_zero) in [
            ("bearing_sigma", self.bearing_sigma, false),
            ("sqrt_strength_sigma", self.sqrt_strength_sigma, false),
            ("accel_sigma", self.accel_sigma, true),
            ("power_sigma", self.power_sigma, true),
        ] {
            if !(v.is_finite() && (v > 0.0 || (allow_zero && v == 0.0))) {
                return Err(Error::InvalidParameter {
                    name,
                    reason: format!(
                        "{v} must be finite and {}",
                        if allow_zero { "≥ 0" } else { "> 0" }
                    ),
                });
            }
        }
        Ok(self)
    }
}

/// One bearing(-strength) observation of the emitter, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Stamp of the observation (mid-exposure), nanoseconds.
    pub stamp_ns: u64,
    /// Sensor position in the world frame, metres.
    pub sensor_position: Vec3,
    /// Unit bearing from the sensor to the emitter, world frame.
    pub bearing: Vec3,
    /// Received strength `ñ` (gray value, or any unit linear in received power), when the front
    /// end trusts it; `None` when it is saturated, below the noise, or not measured.
    pub strength: Option<f64>,
    /// 1σ of `sqrt(strength)` for this measurement, when the front end knows it (read and shot
    /// noise make it vary with the signal); `None` uses the noise model's σn.
    pub sqrt_strength_sigma: Option<f64>,
}

/// A measurement after its checks: unit bearing, finite sensor position, and the strength's
/// square root if it is usable. What an [`UpdateRule`] receives.
#[derive(Debug, Clone, Copy)]
pub struct CheckedMeasurement {
    /// Sensor position, world frame.
    pub sensor: Vec3,
    /// Unit bearing, world frame (renormalized).
    pub bearing: Vec3,
    /// `sqrt(ñ)` when the strength is usable.
    pub sqrt_strength: Option<f64>,
    /// 1σ of `sqrt(ñ)`: the measurement's own, or the noise model's σn.
    pub sqrt_strength_sigma: f64,
    /// A strength was offered but refused (non-finite, zero or negative).
    pub strength_refused: bool,
}

impl Measurement {
    /// Checks the measurement as an update would (a finite sensor position, a bearing that
    /// can be normalized), without a filter: what a tracker that holds no track yet refuses.
    pub fn check(&self) -> Result<()> {
        ensure_finite("sensor position", self.sensor_position.as_slice())?;
        unit_bearing("bearing", &self.bearing).map(|_| ())
    }

    /// Validates the measurement; an unusable strength (non-finite, ≤ 0, or with a non-finite or
    /// non-positive σ) is dropped and flagged, not an error.
    pub(crate) fn checked(&self, noise: &NoiseModel) -> Result<CheckedMeasurement> {
        ensure_finite("sensor position", self.sensor_position.as_slice())?;
        let bearing = unit_bearing("bearing", &self.bearing)?;
        let sigma_ok = self
            .sqrt_strength_sigma
            .is_none_or(|s| s.is_finite() && s > 0.0);
        let sqrt_strength = self
            .strength
            .filter(|n| n.is_finite() && *n > 0.0 && sigma_ok)
            .map(f64::sqrt);
        Ok(CheckedMeasurement {
            sensor: self.sensor_position,
            bearing,
            sqrt_strength,
            sqrt_strength_sigma: self
                .sqrt_strength_sigma
                .filter(|_| sigma_ok)
                .unwrap_or(noise.sqrt_strength_sigma),
            strength_refused: self.strength.is_some() && sqrt_strength.is_none(),
        })
    }
}

/// Which estimator. In configuration files it is its [`FilterKind::name`], or `default`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum FilterKind {
    /// Bearing-only pseudo-linear KF (6 states).
    BearingOnly,
    /// The paper's 6-row pseudo-linear KF with an SVD pseudo-inverse.
    Paper,
    /// Minimal 3-row pseudo-linear KF, Joseph update.
    Plkf,
    /// Minimal 3-row pseudo-linear KF with bias compensation.
    BcPlkf,
    /// EKF on tangent-plane bearing and sqrt strength (the default).
    Ekf,
    /// Iterated EKF on the same measurement.
    Iekf,
    /// EKF on the tangent-plane bearing alone (6 states): the bearing-only baseline.
    BearingOnlyEkf,
}

impl FilterKind {
    /// The estimator emtrack recommends and runs unless told otherwise.
    pub const DEFAULT: FilterKind = FilterKind::Ekf;

    /// Every estimator, in the order reports list them (new ones at the end: the position is
    /// the estimate's `filter` code on the wire).
    pub const ALL: [FilterKind; 7] = [
        FilterKind::BearingOnly,
        FilterKind::Paper,
        FilterKind::Plkf,
        FilterKind::BcPlkf,
        FilterKind::Ekf,
        FilterKind::Iekf,
        FilterKind::BearingOnlyEkf,
    ];

    /// The name used on the command line, in configs and in reports.
    pub fn name(self) -> &'static str {
        match self {
            FilterKind::BearingOnly => "bearing-only",
            FilterKind::Paper => "paper",
            FilterKind::Plkf => "plkf",
            FilterKind::BcPlkf => "bc-plkf",
            FilterKind::Ekf => "ekf",
            FilterKind::Iekf => "iekf",
            FilterKind::BearingOnlyEkf => "bearing-only-ekf",
        }
    }

    /// Parses a name; `default` means [`FilterKind::DEFAULT`].
    pub fn parse(name: &str) -> Result<Self> {
        if name == "default" {
            return Ok(Self::DEFAULT);
        }
        Self::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| Error::InvalidParameter {
                name: "filter",
                reason: format!(
                    "unknown filter `{name}`; expected default or one of {}",
                    Self::ALL.map(FilterKind::name).join(", ")
                ),
            })
    }

    /// Whether the estimator uses strength (and so carries `c`).
    pub fn uses_strength(self) -> bool {
        !matches!(self, FilterKind::BearingOnly | FilterKind::BearingOnlyEkf)
    }

    /// Number of estimated states (degrees of freedom of its NEES).
    pub fn dim(self) -> usize {
        if self.uses_strength() { 7 } else { 6 }
    }
}

impl TryFrom<String> for FilterKind {
    type Error = Error;
    fn try_from(name: String) -> Result<Self> {
        Self::parse(&name)
    }
}

impl From<FilterKind> for String {
    fn from(kind: FilterKind) -> String {
        kind.name().to_owned()
    }
}

impl std::fmt::Display for FilterKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Chi-square gates on the innovation, as thresholds on the NIS.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gate {
    /// Threshold for the full 3-dof bearing-strength residual.
    pub full: f64,
    /// Threshold for the 2-dof bearing residual alone.
    pub bearing: f64,
    /// Threshold for the 1-dof strength residual alone.
    pub strength: f64,
}

impl Gate {
    /// Gates that a consistent filter passes with probability `p` (e.g. 0.999) per test.
    pub fn with_probability(p: f64) -> Result<Self> {
        if !(p > 0.0 && p < 1.0) {
            return Err(Error::InvalidParameter {
                name: "gate_probability",
                reason: format!("{p} is not in (0, 1)"),
            });
        }
        Ok(Self {
            full: chi2_quantile(p, 3.0),
            bearing: chi2_quantile(p, 2.0),
            strength: chi2_quantile(p, 1.0),
        })
    }
}

/// What an update did with a measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UpdateKind {
    /// Bearing and strength were used.
    Full,
    /// Only the bearing was used (bearing-only filter, or the strength was not usable).
    BearingOnly,
    /// The measurement was not used; the filter stays at its prediction.
    Rejected,
}

/// Why an update used less than the whole measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Degradation {
    /// The front end flagged the strength as unusable (saturated, too faint) or sent none.
    StrengthMissing,
    /// The strength was non-finite, zero or negative.
    StrengthInvalid,
    /// The strength residual failed its chi-square gate.
    StrengthGated,
    /// The bearing residual failed its chi-square gate: the measurement was rejected.
    BearingGated,
}

/// The outcome of one update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateReport {
    /// What was used.
    pub kind: UpdateKind,
    /// Why not everything, if so.
    pub degradation: Option<Degradation>,
    /// NIS of the residual that was tested (3-dof full, 2-dof bearing), before the update.
    pub nis: f64,
    /// Degrees of freedom of `nis`.
    pub nis_dof: u8,
    /// Whether `c` had to be held at its floor after the update.
    pub power_clamped: bool,
}

/// Knobs every estimator shares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterOptions {
    /// Noise model.
    pub noise: NoiseModel,
    /// Innovation gates; `None` accepts every finite measurement (as the paper does).
    pub gate: Option<Gate>,
    /// Floor for `c = sqrt(n_e)`, in sqrt strength units × metres.
    pub min_sqrt_power: f64,
}

impl FilterOptions {
    /// The paper's noise, no gating.
    pub fn paper() -> Self {
        Self {
            noise: NoiseModel::paper(),
            gate: None,
            min_sqrt_power: 1e-6,
        }
    }
}

/// One estimator of the emitter state.
///
/// Contract for every implementation:
/// - [`Estimator::predict`] moves the belief forward to a strictly later stamp;
/// - [`Estimator::update`] takes a measurement at exactly the current stamp;
/// - anything invalid (NaN, a non-unit bearing, stamps out of order, a numerical failure) is an
///   `Err` and leaves the belief exactly as it was; an unusable strength is not an error but a
///   bearing-only update, reported in [`UpdateReport::degradation`].
pub trait Estimator: Send + std::fmt::Debug {
    /// Which estimator this is.
    fn kind(&self) -> FilterKind;
    /// Stamp of the current belief.
    fn stamp_ns(&self) -> u64;
    /// Current mean, as 7 states (`c` is 0 for `bearing-only`).
    fn state(&self) -> State;
    /// Current covariance, 7×7 (row/column 6 zero for `bearing-only`).
    fn covariance(&self) -> Covariance;
    /// Predicts to `stamp_ns`, which must be later than [`Estimator::stamp_ns`].
    fn predict(&mut self, stamp_ns: u64) -> Result<()>;
    /// Fuses a measurement taken at the current stamp.
    fn update(&mut self, measurement: &Measurement) -> Result<UpdateReport>;
    /// A boxed copy (for what-if runs and benchmarks).
    fn clone_box(&self) -> Box<dyn Estimator>;

    /// Number of states (6 or 7).
    fn dim(&self) -> usize {
        self.kind().dim()
    }
}

/// How one estimator turns a measurement into a new belief. Everything around it (stamps,
/// input checks, the motion model, keeping `c` positive, committing only finite results) is
/// [`Filter`]'s, so each rule is only its algebra.
pub trait UpdateRule<const N: usize>: Clone + std::fmt::Debug + Send + 'static {
    /// Which estimator this rule makes.
    fn kind(&self) -> FilterKind;
    /// The candidate belief after `m` (`None` if the measurement is rejected) and the report.
    fn update(
        &self,
        belief: &Belief<N>,
        m: &CheckedMeasurement,
        options: &FilterOptions,
    ) -> Result<(Option<Belief<N>>, UpdateReport)>;
}

/// An estimator: a belief moved by the paper's motion model and updated by a rule.
#[derive(Debug, Clone)]
pub struct Filter<const N: usize, U> {
    belief: Belief<N>,
    options: FilterOptions,
    rule: U,
}

impl<U: UpdateRule<7>> Filter<7, U> {
    /// A bearing-strength estimator from a 7-state prior.
    pub fn new(prior: Belief<7>, options: FilterOptions, rule: U) -> Self {
        Self {
            belief: prior,
            options,
            rule,
        }
    }
}

impl<U: UpdateRule<6>> Filter<6, U> {
    /// A bearing-only estimator from the position/velocity part of a 7-state prior.
    pub fn bearing_only(prior: &Belief<7>, options: FilterOptions, rule: U) -> Self {
        Self {
            belief: Belief {
                x: prior.x.fixed_rows::<6>(0).into_owned(),
                p: prior.p.fixed_view::<6, 6>(0, 0).into_owned(),
                stamp_ns: prior.stamp_ns,
            },
            options,
            rule,
        }
    }
}

/// The update of a bearing-only filter from its two rows `h`, noise `r` and residual `y`: the
/// bearing gate, then the Joseph-form step.
pub(crate) fn gated_bearing_update(
    b: &Belief<6>,
    h: &SMatrix<f64, 2, 6>,
    r: &SMatrix<f64, 2, 2>,
    y: &SVector<f64, 2>,
    options: &FilterOptions,
) -> Result<(Option<Belief<6>>, UpdateReport)> {
    let step = belief::kalman_gain(&b.p, h, r, y)?;
    let rejected = options.gate.is_some_and(|g| step.nis > g.bearing);
    let report = UpdateReport {
        kind: if rejected {
            UpdateKind::Rejected
        } else {
            UpdateKind::BearingOnly
        },
        degradation: rejected.then_some(Degradation::BearingGated),
        nis: step.nis,
        nis_dof: 2,
        power_clamped: false,
    };
    let candidate = (!rejected).then(|| Belief {
        x: b.x + step.gain * y,
        p: belief::joseph(&b.p, &step),
        stamp_ns: b.stamp_ns,
    });
    Ok((candidate, report))
}

impl<const N: usize, U: UpdateRule<N>> Estimator for Filter<N, U> {
    fn kind(&self) -> FilterKind {
        self.rule.kind()
    }
    fn stamp_ns(&self) -> u64 {
        self.belief.stamp_ns
    }
    fn state(&self) -> State {
        let mut x = State::zeros();
        x.fixed_rows_mut::<N>(0).copy_from(&self.belief.x);
        x
    }
    fn covariance(&self) -> Covariance {
        let mut p = Covariance::zeros();
        p.fixed_view_mut::<N, N>(0, 0).copy_from(&self.belief.p);
        p
    }
    fn clone_box(&self) -> Box<dyn Estimator> {
        Box::new(self.clone())
    }
    fn predict(&mut self, stamp_ns: u64) -> Result<()> {
        predict_belief(&mut self.belief, &self.options.noise, stamp_ns)
    }
    fn update(&mut self, measurement: &Measurement) -> Result<UpdateReport> {
        check_stamp(self.belief.stamp_ns, measurement)?;
        let m = measurement.checked(&self.options.noise)?;
        let (candidate, mut report) = self.rule.update(&self.belief, &m, &self.options)?;
        if let Some(mut candidate) = candidate {
            report.power_clamped = candidate.clamp_power(self.options.min_sqrt_power);
            commit(&mut self.belief, candidate)?;
        }
        Ok(report)
    }
}

/// Builds an estimator of `kind` from a 7-state prior (its `c` entries are ignored by
/// `bearing-only`).
///
/// # Example
///
/// An emitter at (0, 10, 0) of unit power, approached straight along the line of sight from
/// (0, 2, 0) at 2 m/s² (the sensor's motion must be of higher order than the constant-velocity
/// emitter's, paper §IV): the case bearing-only tracking cannot range, but the strength,
/// `1 / r²` as the range shrinks, does.
///
/// ```
/// use emtrack_core::filter::{Belief, FilterKind, FilterOptions, Measurement, new_estimator};
/// use emtrack_core::geometry::Vec3;
/// use nalgebra::{SMatrix, SVector};
///
/// let prior = Belief {
///     x: SVector::<f64, 7>::from_column_slice(&[0.0, 12.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
///     p: SMatrix::<f64, 7, 7>::identity() * 4.0,
///     stamp_ns: 0,
/// };
/// let run = |kind| -> Result<f64, emtrack_core::Error> {
///     let mut filter = new_estimator(kind, &prior, FilterOptions::paper())?;
///     for k in 1..=100u64 {
///         let (stamp_ns, t) = (k * 20_000_000, k as f64 * 0.02);
///         let sensor_y = 2.0 + t * t;
///         filter.predict(stamp_ns)?;
///         filter.update(&Measurement {
///             stamp_ns,
///             sensor_position: Vec3::new(0.0, sensor_y, 0.0),
///             bearing: Vec3::new(0.0, 1.0, 0.0),
///             strength: Some((10.0 - sensor_y).powi(-2)),
///             sqrt_strength_sigma: None,
///         })?;
///     }
///     Ok(filter.state()[1])
/// };
/// let (with_strength, bearing_only) = (run(FilterKind::DEFAULT)?, run(FilterKind::BearingOnly)?);
/// assert!((with_strength - 10.0).abs() < 0.5, "emitter at y = {with_strength} m");
/// assert!((bearing_only - 12.0).abs() < 0.5, "bearing-only stays at its prior: {bearing_only} m");
/// # Ok::<(), emtrack_core::Error>(())
/// ```
pub fn new_estimator(
    kind: FilterKind,
    prior: &Belief<7>,
    options: FilterOptions,
) -> Result<Box<dyn Estimator>> {
    let options = FilterOptions {
        noise: options.noise.validated()?,
        ..options
    };
    let prior = prior.validated()?;
    let minimal = |bias_compensation| MinimalPlkf {
        bias_compensation,
        radial_bearing_sigma: 0.0,
    };
    Ok(match kind {
        FilterKind::BearingOnly => Box::new(Filter::bearing_only(&prior, options, BearingOnlyPlkf)),
        FilterKind::BearingOnlyEkf => {
            Box::new(Filter::bearing_only(&prior, options, BearingOnlyEkf))
        }
        FilterKind::Paper => Box::new(Filter::new(
            prior,
            options,
            PaperPlkf {
                radial_bearing_sigma: None,
            },
        )),
        FilterKind::Plkf => Box::new(Filter::new(prior, options, minimal(false))),
        FilterKind::BcPlkf => Box::new(Filter::new(prior, options, minimal(true))),
        FilterKind::Ekf => Box::new(Filter::new(prior, options, TangentEkf::ekf())),
        FilterKind::Iekf => Box::new(Filter::new(prior, options, TangentEkf::iekf())),
    })
}

/// Shared predict: stamp checks and the motion model.
pub(crate) fn predict_belief<const N: usize>(
    belief: &mut Belief<N>,
    noise: &NoiseModel,
    stamp_ns: u64,
) -> Result<()> {
    if stamp_ns <= belief.stamp_ns {
        return Err(Error::StampNotIncreasing {
            stamp_ns,
            current_ns: belief.stamp_ns,
        });
    }
    let next = belief.predicted(seconds_between(belief.stamp_ns, stamp_ns), noise, stamp_ns)?;
    commit(belief, next)
}

/// Replaces `belief` by `candidate` only if the candidate is entirely finite.
pub(crate) fn commit<const N: usize>(belief: &mut Belief<N>, candidate: Belief<N>) -> Result<()> {
    if candidate.is_finite() {
        *belief = candidate;
        Ok(())
    } else {
        Err(Error::Numerical("update produced a non-finite state"))
    }
}

/// Checks that a measurement is at the belief's stamp.
pub(crate) fn check_stamp(belief_stamp: u64, m: &Measurement) -> Result<()> {
    if m.stamp_ns != belief_stamp {
        return Err(Error::StampMismatch {
            stamp_ns: m.stamp_ns,
            filter_ns: belief_stamp,
        });
    }
    Ok(())
}

/// The gating decision shared by every bearing-strength estimator, from the full residual's NIS
/// and its bearing and strength marginals. `None` NIS values mean "not available".
pub(crate) fn gate_decision(
    gate: Option<&Gate>,
    m: &CheckedMeasurement,
    nis_full: Option<f64>,
    nis_bearing: f64,
    nis_strength: Option<f64>,
) -> (UpdateKind, Option<Degradation>) {
    if gate.is_some_and(|g| nis_bearing > g.bearing) {
        return (UpdateKind::Rejected, Some(Degradation::BearingGated));
    }
    if m.sqrt_strength.is_none() {
        let why = if m.strength_refused {
            Degradation::StrengthInvalid
        } else {
            Degradation::StrengthMissing
        };
        return (UpdateKind::BearingOnly, Some(why));
    }
    if let Some(g) = gate {
        let full_fails = nis_full.is_some_and(|n| n > g.full);
        let strength_fails = nis_strength.is_some_and(|n| n > g.strength);
        if full_fails || strength_fails {
            return (UpdateKind::BearingOnly, Some(Degradation::StrengthGated));
        }
    }
    (UpdateKind::Full, None)
}

/// Gates a 3-row (bearing, bearing, strength) residual `y` whose Kalman step at the prior is
/// `full`, and reports what the update will use.
pub(crate) fn gate_three_rows(
    gate: Option<&Gate>,
    m: &CheckedMeasurement,
    full: &LinearStep<7, 3>,
    y: &SVector<f64, 3>,
) -> Result<UpdateReport> {
    let nis_bearing =
        bearing_nis(&full.s, y).ok_or(Error::Numerical("bearing innovation covariance"))?;
    let strength_usable = m.sqrt_strength.is_some();
    let (kind, degradation) = gate_decision(
        gate,
        m,
        strength_usable.then_some(full.nis),
        nis_bearing,
        strength_usable.then(|| strength_nis(&full.s, y)).flatten(),
    );
    let full_used = kind == UpdateKind::Full;
    Ok(UpdateReport {
        kind,
        degradation,
        nis: if full_used { full.nis } else { nis_bearing },
        nis_dof: if full_used { 3 } else { 2 },
        power_clamped: false,
    })
}

#[cfg(test)]
mod tests;

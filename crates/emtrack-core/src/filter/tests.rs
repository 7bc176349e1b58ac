//! Tests of the estimators' algebra and of their refusal of bad input. The statistical claims
//! (NEES, efficiency against the PCRLB) are Monte Carlo tests in `emtrack-sim`.

use super::pseudo_linear::paper_rows;
use super::*;
use crate::geometry::Vec3;
use approx::assert_relative_eq;
use nalgebra::DMatrix;
use proptest::prelude::*;

/// A prior with every correlation present, emitter near (0.2, 10, -0.1), c ≈ 1.1.
fn prior() -> Belief<7> {
    let a = Covariance::from_fn(|i, j| ((2 * i + 5 * j) as f64 * 0.61).sin() * 0.1);
    Belief {
        x: State::from_column_slice(&[0.2, 10.3, -0.1, 0.05, -0.02, 0.01, 1.1]),
        p: a * a.transpose() + Covariance::identity() * 0.02,
        stamp_ns: 1_000,
    }
}

/// A measurement from (0.5, 4.8, 0.3) of an emitter at (0, 10, 0) with c = 1, the bearing
/// rotated by a small tangential error (so it stays a unit vector), strength perturbed.
fn measurement(stamp_ns: u64) -> Measurement {
    let sensor = Vec3::new(0.5, 4.8, 0.3);
    let d = Vec3::new(0.0, 10.0, 0.0) - sensor;
    let g = d.normalize();
    let t = crate::geometry::tangent_basis(&g);
    let bearing = (g + t * nalgebra::Vector2::new(0.012, -0.007)).normalize();
    let s = 1.0 / d.norm() + 0.004;
    Measurement {
        stamp_ns,
        sensor_position: sensor,
        bearing,
        strength: Some(s * s),
        sqrt_strength_sigma: None,
    }
}

fn numerical_rank(m: DMatrix<f64>) -> usize {
    let sv = m.singular_values();
    let max = sv.max();
    sv.iter().filter(|v| **v > 1e-10 * max).count()
}

#[test]
fn the_papers_six_rows_have_rank_three() {
    let b = prior();
    let m = measurement(b.stamp_ns)
        .checked(&NoiseModel::paper())
        .expect("valid");
    let options = FilterOptions::paper();
    let (h, _, sigma_nu) = paper_rows(&b, &m, &options, options.noise.bearing_sigma);
    let s = h * b.p * h.transpose() + sigma_nu;
    assert_eq!(
        numerical_rank(DMatrix::from_column_slice(6, 7, h.as_slice())),
        3
    );
    assert_eq!(
        numerical_rank(DMatrix::from_column_slice(6, 6, sigma_nu.as_slice())),
        3
    );
    assert_eq!(
        numerical_rank(DMatrix::from_column_slice(6, 6, s.as_slice())),
        3
    );
    // So a Cholesky solve of S fails, which is why the paper needs a pseudo-inverse...
    assert!(s.cholesky().is_none());
    // ...and why H's null vector is (g̃, sqrt(ñ)) in (p, c): one frame cannot split range/power.
    let mut null = State::zeros();
    null.fixed_rows_mut::<3>(0).copy_from(&m.bearing);
    null[POW] = m.sqrt_strength.expect("strength");
    assert!((h * null).norm() < 1e-12);
}

fn assert_same_belief(a: &dyn Estimator, b: &dyn Estimator) {
    assert_relative_eq!(a.state(), b.state(), epsilon = 1e-9, max_relative = 1e-9);
    assert_relative_eq!(
        a.covariance(),
        b.covariance(),
        epsilon = 1e-12,
        max_relative = 1e-7
    );
}

#[test]
fn paper_and_minimal_form_agree_for_tangential_noise() {
    // A unit-vector bearing has tangential noise only: the paper's 6 rows with that noise and
    // the minimal 3 rows are the same measurement.
    let options = FilterOptions::paper();
    let mut paper = Filter::new(
        prior(),
        options,
        PaperPlkf {
            radial_bearing_sigma: Some(0.0),
        },
    );
    let mut minimal = Filter::new(prior(), options, MinimalPlkf::default());
    let m = measurement(prior().stamp_ns);
    let ra = paper.update(&m).expect("paper");
    let rb = minimal.update(&m).expect("minimal");
    assert_same_belief(&paper, &minimal);
    assert_relative_eq!(ra.nis, rb.nis, max_relative = 1e-8);
    assert_eq!((ra.nis_dof, rb.nis_dof), (3, 3));
}

#[test]
fn paper_as_written_equals_minimal_form_with_radial_bearing_noise() {
    let options = FilterOptions::paper();
    let sigma = options.noise.bearing_sigma;
    let mut paper = Filter::new(
        prior(),
        options,
        PaperPlkf {
            radial_bearing_sigma: None,
        },
    );
    let mut minimal = Filter::new(
        prior(),
        options,
        MinimalPlkf {
            bias_compensation: false,
            radial_bearing_sigma: sigma,
        },
    );
    let m = measurement(prior().stamp_ns);
    paper.update(&m).expect("paper");
    minimal.update(&m).expect("minimal");
    assert_same_belief(&paper, &minimal);
    // Without a strength, both fall back to the same bearing-only update.
    let mut paper = Filter::new(
        prior(),
        options,
        PaperPlkf {
            radial_bearing_sigma: None,
        },
    );
    let mut minimal = Filter::new(prior(), options, MinimalPlkf::default());
    let m = Measurement {
        strength: None,
        ..measurement(prior().stamp_ns)
    };
    assert_eq!(
        paper.update(&m).expect("paper").kind,
        UpdateKind::BearingOnly
    );
    assert_eq!(
        minimal.update(&m).expect("minimal").kind,
        UpdateKind::BearingOnly
    );
    assert_same_belief(&paper, &minimal);
}

#[test]
fn the_default_ekf_is_the_same_three_rows_linearized_at_the_prediction() {
    // The EKF's rows are the minimal form's, taken at the predicted bearing and strength instead
    // of the measured ones (scaled by r̂). For a measurement that agrees with the prediction the
    // two coincide, so paper, plkf and the default give the same posterior; for any other
    // measurement the default differs exactly by not carrying the measurement noise in H.
    let b = prior();
    let sensor = Vec3::new(0.5, 4.8, 0.3);
    let d = b.position() - sensor;
    let at_prediction = Measurement {
        stamp_ns: b.stamp_ns,
        sensor_position: sensor,
        bearing: d.normalize(),
        strength: Some((b.x[POW] / d.norm()).powi(2)),
        sqrt_strength_sigma: None,
    };
    let options = FilterOptions::paper();
    let mut paper = Filter::new(
        b,
        options,
        PaperPlkf {
            radial_bearing_sigma: Some(0.0),
        },
    );
    let mut minimal = Filter::new(b, options, MinimalPlkf::default());
    let mut default = new_estimator(FilterKind::DEFAULT, &b, options).expect("valid");
    for f in [
        &mut paper as &mut dyn Estimator,
        &mut minimal,
        default.as_mut(),
    ] {
        let r = f.update(&at_prediction).expect("valid");
        assert!(
            r.nis < 1e-18,
            "{}: zero innovation, nis {}",
            f.kind(),
            r.nis
        );
    }
    assert_same_belief(&paper, default.as_ref());
    assert_same_belief(&minimal, default.as_ref());
}

#[test]
fn bearing_only_filter_matches_the_bearing_rows_of_the_minimal_form() {
    let options = FilterOptions::paper();
    let m = Measurement {
        strength: None,
        ..measurement(prior().stamp_ns)
    };
    let mut bo = new_estimator(FilterKind::BearingOnly, &prior(), options).expect("valid");
    let mut minimal = Filter::new(prior(), options, MinimalPlkf::default());
    bo.update(&m).expect("bo");
    minimal.update(&m).expect("min");
    // Same position/velocity update; bearing-only has no c.
    let (a, b) = (bo.state(), minimal.state());
    assert_relative_eq!(
        a.fixed_rows::<6>(0).into_owned(),
        b.fixed_rows::<6>(0).into_owned(),
        epsilon = 1e-12
    );
    assert_eq!(a[POW], 0.0);
    assert_eq!(bo.covariance().row(POW).norm(), 0.0);
    assert_eq!(bo.dim(), 6);
}

#[test]
fn noise_free_measurements_converge_every_estimator_to_the_truth() {
    let truth = Vec3::new(0.0, 10.0, 0.0);
    for kind in FilterKind::ALL {
        let start = Belief {
            x: State::from_column_slice(&[0.4, 12.0, -0.3, 0.0, 0.0, 0.0, 1.3]),
            p: Covariance::identity() * 1.0,
            stamp_ns: 0,
        };
        let noise = NoiseModel {
            accel_sigma: 1e-3,
            power_sigma: 1e-6,
            ..NoiseModel::paper()
        };
        let options = FilterOptions {
            noise,
            ..FilterOptions::paper()
        };
        let mut f = new_estimator(kind, &start, options).expect("valid");
        for k in 1..=500u64 {
            let t = k as f64 * 0.02;
            let a = 0.6 * t;
            let sensor = truth + Vec3::new(5.0 * a.sin(), -5.0 * a.cos(), 0.5 * (2.0 * a).sin());
            let d = truth - sensor;
            let m = Measurement {
                stamp_ns: k * 20_000_000,
                sensor_position: sensor,
                bearing: d.normalize(),
                strength: Some(1.0 / d.norm_squared()),
                sqrt_strength_sigma: None,
            };
            f.predict(m.stamp_ns).expect("forward");
            f.update(&m).expect("valid");
        }
        let err = (f.state().fixed_rows::<3>(0) - truth).norm();
        let p = f.covariance();
        let sigma = (p[(0, 0)] + p[(1, 1)] + p[(2, 2)]).sqrt();
        // Bias compensation removes the bias that noise *of the configured σ* would cause, so on
        // noise-free data it shifts the estimate by about that bias (≈ 0.45σ here).
        let share = if kind == FilterKind::BcPlkf { 0.5 } else { 0.2 };
        assert!(err < share * sigma, "{kind}: error {err} m, σ {sigma} m");
        if kind.uses_strength() {
            assert!(
                (f.state()[POW] - 1.0).abs() < 1e-3,
                "{kind}: c = {}",
                f.state()[POW]
            );
        }
    }
}

fn all_estimators() -> Vec<Box<dyn Estimator>> {
    FilterKind::ALL
        .iter()
        .map(|k| new_estimator(*k, &prior(), FilterOptions::paper()).expect("valid"))
        .collect()
}

#[test]
fn bad_measurements_are_errors_and_leave_the_belief_alone() {
    let good = measurement(prior().stamp_ns);
    let bad = [
        Measurement {
            bearing: Vec3::new(f64::NAN, 1.0, 0.0),
            ..good
        },
        Measurement {
            bearing: Vec3::new(0.0, 2.0, 0.0),
            ..good
        },
        Measurement {
            bearing: Vec3::zeros(),
            ..good
        },
        Measurement {
            sensor_position: Vec3::new(0.0, f64::INFINITY, 0.0),
            ..good
        },
        Measurement {
            stamp_ns: good.stamp_ns + 1,
            ..good
        },
    ];
    for mut f in all_estimators() {
        let (x, p) = (f.state(), f.covariance());
        for m in &bad {
            assert!(f.update(m).is_err(), "{} accepted {m:?}", f.kind());
            assert_eq!((f.state(), f.covariance()), (x, p));
        }
    }
}

#[test]
fn unusable_strengths_fall_back_to_a_bearing_only_update() {
    let good = measurement(prior().stamp_ns);
    for (strength, why) in [
        (None, Degradation::StrengthMissing),
        (Some(0.0), Degradation::StrengthInvalid),
        (Some(-0.04), Degradation::StrengthInvalid),
        (Some(f64::NAN), Degradation::StrengthInvalid),
        (Some(f64::INFINITY), Degradation::StrengthInvalid),
    ] {
        for mut f in all_estimators() {
            let r = f
                .update(&Measurement { strength, ..good })
                .expect("bearing is fine");
            assert_eq!(
                r.kind,
                UpdateKind::BearingOnly,
                "{} with {strength:?}",
                f.kind()
            );
            if f.kind().uses_strength() {
                assert_eq!(r.degradation, Some(why));
            }
            assert!(f.state().iter().all(|v| v.is_finite()));
        }
    }
}

#[test]
fn stamps_must_move_forward() {
    for mut f in all_estimators() {
        let t = f.stamp_ns();
        assert!(matches!(
            f.predict(t),
            Err(Error::StampNotIncreasing { .. })
        ));
        assert!(matches!(
            f.predict(t - 1),
            Err(Error::StampNotIncreasing { .. })
        ));
        f.predict(t + 20_000_000).expect("forward");
        assert_eq!(f.stamp_ns(), t + 20_000_000);
        assert!(matches!(
            f.update(&measurement(t)),
            Err(Error::StampMismatch { .. })
        ));
    }
}

#[test]
fn gates_reject_outlier_bearings_and_drop_outlier_strengths() {
    let options = FilterOptions {
        gate: Some(Gate::with_probability(0.999).expect("valid")),
        ..FilterOptions::paper()
    };
    let good = measurement(prior().stamp_ns);
    let tight = Belief {
        p: Covariance::identity() * 1e-4,
        x: State::from_column_slice(&[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        ..prior()
    };
    // A bearing 20° off.
    let off = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 0.35) * good.bearing;
    // A strength four times too bright (a reflection, a second source).
    let bright = good.strength.map(|s| 4.0 * s);
    for kind in FilterKind::ALL {
        let mut f = new_estimator(kind, &tight, options).expect("valid");
        let before = f.state();
        let r = f
            .update(&Measurement {
                bearing: off,
                ..good
            })
            .expect("refused, not an error");
        assert_eq!(r.kind, UpdateKind::Rejected, "{kind}");
        assert_eq!(r.degradation, Some(Degradation::BearingGated));
        assert_eq!(
            f.state(),
            before,
            "{kind}: a rejected measurement changed the state"
        );
        if kind.uses_strength() {
            let r = f
                .update(&Measurement {
                    strength: bright,
                    ..good
                })
                .expect("ok");
            assert_eq!(r.kind, UpdateKind::BearingOnly, "{kind}");
            assert_eq!(r.degradation, Some(Degradation::StrengthGated));
            let r = f.update(&good).expect("ok");
            assert_eq!(r.kind, UpdateKind::Full, "{kind}: nis {}", r.nis);
        }
    }
}

#[test]
fn power_stays_positive() {
    // A strength far too faint for the prior drags c down hard; it must stay above its floor.
    let options = FilterOptions {
        min_sqrt_power: 0.05,
        ..FilterOptions::paper()
    };
    let mut m = measurement(prior().stamp_ns);
    m.strength = Some(1e-12);
    for kind in FilterKind::ALL.into_iter().filter(|k| k.uses_strength()) {
        let mut f = new_estimator(kind, &prior(), options).expect("valid");
        let r = f.update(&m).expect("valid");
        assert!(f.state()[POW] >= 0.05, "{kind}: c = {}", f.state()[POW]);
        assert!(r.power_clamped || f.state()[POW] > 0.05);
    }
}

#[test]
fn invalid_construction_is_refused() {
    let mut bad = prior();
    bad.p[(0, 0)] = -1.0;
    assert!(new_estimator(FilterKind::DEFAULT, &bad, FilterOptions::paper()).is_err());
    let options = FilterOptions {
        noise: NoiseModel {
            bearing_sigma: 0.0,
            ..NoiseModel::paper()
        },
        ..FilterOptions::paper()
    };
    assert!(new_estimator(FilterKind::DEFAULT, &prior(), options).is_err());
    assert!(Gate::with_probability(1.0).is_err());
    assert!(FilterKind::parse("kalman").is_err());
    assert_eq!(
        FilterKind::parse("default").expect("alias"),
        FilterKind::DEFAULT
    );
    for k in FilterKind::ALL {
        assert_eq!(FilterKind::parse(k.name()).expect("round trip"), k);
    }
}

fn finite_or_garbage() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -50.0f64..50.0,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(1e300),
        1 => Just(-1e-300),
    ]
}

#[derive(Debug, Clone)]
enum Op {
    Predict(i64),
    Update {
        dt: i64,
        sensor: [f64; 3],
        bearing: [f64; 3],
        normalize: bool,
        strength: Option<f64>,
    },
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (-30_000_000i64..60_000_000).prop_map(Op::Predict),
        (
            -30_000_000i64..60_000_000,
            [
                finite_or_garbage(),
                finite_or_garbage(),
                finite_or_garbage()
            ],
            [
                finite_or_garbage(),
                finite_or_garbage(),
                finite_or_garbage()
            ],
            any::<bool>(),
            proptest::option::of(finite_or_garbage()),
        )
            .prop_map(|(dt, sensor, bearing, normalize, strength)| Op::Update {
                dt,
                sensor,
                bearing,
                normalize,
                strength,
            }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]
    /// Random garbage in any order: every call either works or errs, the belief stays finite and
    /// its covariance symmetric, and the stamp never goes backwards.
    #[test]
    fn garbage_never_poisons_the_state(ops in proptest::collection::vec(op(), 1..60)) {
        let gate = Some(Gate::with_probability(0.999).expect("valid"));
        for gated in [None, gate] {
            let options = FilterOptions { gate: gated, ..FilterOptions::paper() };
            for kind in FilterKind::ALL {
                let mut f = new_estimator(kind, &prior(), options).expect("valid");
                for op in &ops {
                    let before = f.stamp_ns();
                    match op {
                        Op::Predict(dt) => {
                            let _ = f.predict(before.saturating_add_signed(*dt));
                        }
                        Op::Update { dt, sensor, bearing, normalize, strength } => {
                            let target = before.saturating_add_signed(*dt);
                            if target > before {
                                let _ = f.predict(target);
                            }
                            let mut b = Vec3::from(*bearing);
                            if *normalize && b.norm() > 0.0 {
                                b = b.normalize();
                            }
                            let _ = f.update(&Measurement {
                                stamp_ns: f.stamp_ns(),
                                sensor_position: Vec3::from(*sensor),
                                bearing: b,
                                strength: *strength,
                                sqrt_strength_sigma: None,
                            });
                        }
                    }
                    prop_assert!(f.stamp_ns() >= before);
                    let (x, p) = (f.state(), f.covariance());
                    prop_assert!(x.iter().chain(p.iter()).all(|v| v.is_finite()), "{kind}: {x}");
                    prop_assert!((p - p.transpose()).abs().max() <= 1e-9 * p.abs().max().max(1.0));
                }
            }
        }
    }
}

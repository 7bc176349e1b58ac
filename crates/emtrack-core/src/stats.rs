//! Consistency statistics: NEES, NIS and their chi-square bands.
//!
//! Convention (stated because two are in use): NEES is *not* divided by the state dimension, so
//! a consistent 7-state filter has mean NEES 7. The Monte Carlo band for the mean of `N` runs is
//! `[χ²_{α/2}(N n) / N, χ²_{1−α/2}(N n) / N]` (Bar-Shalom, Li & Kirubarajan, §5.4).
//!
//! The chi-square quantile is computed here (regularized incomplete gamma, Numerical Recipes
//! §6.2, inverted by safeguarded Newton) rather than pulled from a statistics crate.

use nalgebra::{SMatrix, SVector};

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, 9 terms; relative error < 1e-14).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const COEF: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = COEF[0];
    let t = x + G + 0.5;
    for (i, c) in COEF.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularized lower incomplete gamma `P(a, x)`.
pub fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let ln_pre = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        // Series.
        let (mut sum, mut term, mut n) = (1.0 / a, 1.0 / a, a);
        for _ in 0..10_000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (sum.ln() + ln_pre).exp()
    } else {
        // Continued fraction for Q (modified Lentz).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        1.0 - (ln_pre.exp() * h)
    }
}

/// CDF of the chi-square distribution with `dof` degrees of freedom.
pub fn chi2_cdf(x: f64, dof: f64) -> f64 {
    gamma_p(0.5 * dof, 0.5 * x)
}

/// Quantile of the chi-square distribution: the `x` with `chi2_cdf(x, dof) = p`.
pub fn chi2_quantile(p: f64, dof: f64) -> f64 {
    assert!(p > 0.0 && p < 1.0 && dof > 0.0, "chi2_quantile({p}, {dof})");
    // Wilson–Hilferty start, then Newton on the CDF kept inside a bisection bracket.
    let z = normal_quantile(p);
    let k = dof;
    let wh = k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3);
    let (mut lo, mut hi) = (0.0, k + 100.0 * (2.0 * k).sqrt() + 100.0);
    let mut x = if wh > 0.0 { wh } else { 0.5 * k.max(0.1) };
    for _ in 0..200 {
        let f = chi2_cdf(x, k) - p;
        if f.abs() < 1e-15 {
            break;
        }
        if f > 0.0 {
            hi = x;
        } else {
            lo = x;
        }
        let ln_pdf = (0.5 * k - 1.0) * x.ln() - 0.5 * x - 0.5 * k * 2f64.ln() - ln_gamma(0.5 * k);
        let newton = x - f / ln_pdf.exp();
        x = if newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if hi - lo < 1e-13 * x.max(1.0) {
            break;
        }
    }
    x
}

/// Quantile of the standard normal (Acklam's rational approximation, relative error < 1.2e-9;
/// only the starting point of [`chi2_quantile`]'s Newton iteration).
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let plow = 0.02425;
    if p < plow {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - plow {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        let q = (-2.0 * (1.0 - p).ln()).sqrt();
        -(((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    }
}

/// Two-sided band for the mean NEES (or NIS) of `runs` independent runs with `dof` degrees of
/// freedom each, at `confidence` (e.g. 0.95).
pub fn mean_chi2_band(dof: usize, runs: usize, confidence: f64) -> (f64, f64) {
    let n = (dof * runs) as f64;
    let alpha = 1.0 - confidence;
    (
        chi2_quantile(alpha / 2.0, n) / runs as f64,
        chi2_quantile(1.0 - alpha / 2.0, n) / runs as f64,
    )
}

/// `eᵀ P⁻¹ e` over the first `dof` states (`None` if that block is not positive definite).
pub fn nees<const N: usize>(
    error: &SVector<f64, N>,
    covariance: &SMatrix<f64, N, N>,
    dof: usize,
) -> Option<f64> {
    if dof == N {
        return covariance.cholesky().map(|c| error.dot(&c.solve(error)));
    }
    let e = nalgebra::DVector::from_iterator(dof, error.iter().copied().take(dof));
    let p = nalgebra::DMatrix::from_fn(dof, dof, |i, j| covariance[(i, j)]);
    p.cholesky().map(|c| e.dot(&c.solve(&e)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_tables() {
        // Single-run gates (chi-square tables).
        for (p, k, want) in [
            (0.95, 1.0, 3.841_458_820_694_124),
            (0.95, 3.0, 7.814_727_903_251_178),
            (0.999, 3.0, 16.266_236_196_238_13),
            (0.99, 2.0, 9.210_340_371_976_184),
            (0.025, 3.0, 0.215_795_282_623_898_1),
            (0.5, 700.0, 699.333_446_325_881),
        ] {
            let got = chi2_quantile(p, k);
            assert!(
                (got - want).abs() < 1e-9 * want.max(1.0),
                "χ²({p}, {k}) = {got}, want {want}"
            );
        }
    }

    #[test]
    fn monte_carlo_bands_match_design_md() {
        for (dof, lo, hi) in [(6, 5.340, 6.698), (7, 6.286, 7.752), (4, 3.465, 4.573)] {
            let (a, b) = mean_chi2_band(dof, 100, 0.95);
            assert!(
                (a - lo).abs() < 5e-4 && (b - hi).abs() < 5e-4,
                "dof {dof}: [{a}, {b}]"
            );
        }
    }

    #[test]
    fn cdf_and_quantile_are_inverse() {
        for k in [1.0, 2.0, 3.0, 7.0, 50.0, 1400.0] {
            for p in [1e-6, 0.01, 0.3, 0.5, 0.9, 0.999_999] {
                let x = chi2_quantile(p, k);
                assert!((chi2_cdf(x, k) - p).abs() < 1e-10, "k {k} p {p}");
            }
        }
    }

    #[test]
    fn normal_quantile_is_accurate() {
        assert!((normal_quantile(0.975) - 1.959_963_984_540_054).abs() < 1e-8);
        assert!((normal_quantile(1e-10) + 6.361_340_902_404_056).abs() < 1e-7);
    }

    #[test]
    fn nees_of_a_known_case() {
        let p = SMatrix::<f64, 3, 3>::from_diagonal(&nalgebra::Vector3::new(4.0, 1.0, 9.0));
        let e = SVector::<f64, 3>::new(2.0, 1.0, 3.0);
        assert!((nees(&e, &p, 3).expect("pd") - 3.0).abs() < 1e-12);
        assert!((nees(&e, &p, 2).expect("pd") - 2.0).abs() < 1e-12);
    }
}

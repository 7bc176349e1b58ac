//! Consistency statistics (NEES, NIS and their chi-square bands) and the few sample
//! statistics every report of emtrack is made of: nearest-rank quantiles, the median, a
//! least-squares line and the RMSE over the second half of a run. One definition each, so a
//! figure means the same in `emtrack sim`, `emtrack run`, `emtrack report` and `emtrack bench`.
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

/// The `q`-quantile (0..=1) of `sorted` (ascending), nearest rank; NaN when empty.
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize]
}

/// The `q`-quantile of `samples` in any order (nearest rank, see [`quantile_sorted`]).
pub fn quantile(samples: &[f64], q: f64) -> f64 {
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    quantile_sorted(&sorted, q)
}

/// The median of `samples` in any order (nearest rank); NaN when empty.
pub fn median(samples: &[f64]) -> f64 {
    quantile(samples, 0.5)
}

/// A least-squares line `y = offset + slope·x` and how well it explains the points.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LineFit {
    /// `dy/dx`.
    pub slope: f64,
    /// `y` at `x = 0`.
    pub offset: f64,
    /// Coefficient of determination, `1 − SS_res / SS_tot`.
    pub r2: f64,
    /// Points fitted.
    pub points: usize,
}

/// The least-squares line through `points`; `None` for fewer than 3 points or when `x` or `y`
/// does not vary (no line, or no spread for R² to explain).
pub fn fit_line(points: &[(f64, f64)]) -> Option<LineFit> {
    if points.len() < 3 {
        return None;
    }
    let n = points.len() as f64;
    let (sx, sy) = points
        .iter()
        .fold((0.0, 0.0), |(sx, sy), (x, y)| (sx + x, sy + y));
    let (mx, my) = (sx / n, sy / n);
    let (sxx, sxy, syy) = points.iter().fold((0.0, 0.0, 0.0), |(a, b, c), (x, y)| {
        (
            a + (x - mx).powi(2),
            b + (x - mx) * (y - my),
            c + (y - my).powi(2),
        )
    });
    if sxx <= 0.0 || syy <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    // For a least-squares line SS_res = SS_tot − sxy²/sxx, so R² = sxy² / (sxx·syy).
    Some(LineFit {
        slope,
        offset: my - slope * mx,
        r2: sxy * sxy / (sxx * syy),
        points: points.len(),
    })
}

/// The RMSE of the errors stamped in the second half of their span: `(stamp_ns, error)` in
/// stamp order, the second half starting halfway between the first and the last stamp
/// (`emtrack run`'s and `emtrack report`'s figure); `None` without errors.
pub fn rmse_last_half(errors: &[(u64, f64)]) -> Option<f64> {
    let (first, last) = (errors.first()?.0, errors.last()?.0);
    let mid = first + last.saturating_sub(first) / 2;
    let (sum, n) = errors
        .iter()
        .filter(|(t, _)| *t >= mid)
        .fold((0.0, 0usize), |(s, n), (_, e)| (s + e * e, n + 1));
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// The spread of measured samples (latencies, per-iteration times): what every figure of
/// `emtrack bench` and `emtrack watch --latency` is made of.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Spread {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest sample.
    pub max: f64,
    /// Number of samples.
    pub samples: usize,
}

impl Spread {
    /// The spread of `samples` (any order).
    pub fn of(samples: &[f64]) -> Self {
        let mut sorted = samples.to_vec();
        sorted.sort_by(f64::total_cmp);
        Self {
            p50: quantile_sorted(&sorted, 0.5),
            p90: quantile_sorted(&sorted, 0.9),
            p99: quantile_sorted(&sorted, 0.99),
            max: sorted.last().copied().unwrap_or(f64::NAN),
            samples: sorted.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spread_of_a_known_sample() {
        let v: Vec<f64> = (1..=101).rev().map(f64::from).collect();
        let s = Spread::of(&v);
        assert_eq!(
            (s.p50, s.p90, s.p99, s.max, s.samples),
            (51.0, 91.0, 100.0, 101.0, 101)
        );
    }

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

    #[test]
    fn quantiles_and_the_median_of_a_known_sample() {
        let v: Vec<f64> = (1..=101).rev().map(f64::from).collect();
        assert_eq!(
            (quantile(&v, 0.5), quantile(&v, 0.9), quantile(&v, 0.99)),
            (51.0, 91.0, 100.0)
        );
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn a_line_through_points_on_a_line_and_through_noise() {
        let exact: Vec<(f64, f64)> = (0..10)
            .map(|i| (f64::from(i), 3.0 - 2.0 * f64::from(i)))
            .collect();
        let f = fit_line(&exact).expect("a line");
        assert!((f.slope + 2.0).abs() < 1e-12 && (f.offset - 3.0).abs() < 1e-12);
        assert!((f.r2 - 1.0).abs() < 1e-12 && f.points == 10);
        // Alternating residuals of ±1 around y = x: R² = 1 − SS_res/SS_tot, computed directly.
        let noisy: Vec<(f64, f64)> = (0..10)
            .map(|i| {
                (
                    f64::from(i),
                    f64::from(i) + if i % 2 == 0 { 1.0 } else { -1.0 },
                )
            })
            .collect();
        let f = fit_line(&noisy).expect("a line");
        let residual: f64 = noisy
            .iter()
            .map(|(x, y)| (y - f.offset - f.slope * x).powi(2))
            .sum();
        let my = noisy.iter().map(|p| p.1).sum::<f64>() / 10.0;
        let total: f64 = noisy.iter().map(|p| (p.1 - my).powi(2)).sum();
        assert!((f.r2 - (1.0 - residual / total)).abs() < 1e-12, "{f:?}");
        assert!(fit_line(&exact[..2]).is_none());
        assert!(
            fit_line(&[(1.0, 2.0), (1.0, 3.0), (1.0, 4.0)]).is_none(),
            "x does not vary"
        );
    }

    #[test]
    fn the_rmse_of_the_second_half() {
        // Stamps 0..=10 s; the second half starts at 5 s: errors 5..=10.
        let errors: Vec<(u64, f64)> = (0..=10u64).map(|k| (k * 1_000_000_000, k as f64)).collect();
        let want = ((5..=10).map(|k| (k * k) as f64).sum::<f64>() / 6.0).sqrt();
        assert!((rmse_last_half(&errors).expect("errors") - want).abs() < 1e-12);
        assert_eq!(rmse_last_half(&[]), None);
    }
}

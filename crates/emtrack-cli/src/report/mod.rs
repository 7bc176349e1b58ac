//! `emtrack report FILE.mcap --out DIR`: a recorded flight as plots and one JSON summary,
//! computed from the recording's native channels alone (`emtrack_recorder::read`).
//!
//! - `path.png`: top-down (east/north) path of the sensor, the estimate with its 3σ horizontal
//!   covariance ellipse once a second, and the truth when the recording has it;
//! - `error.png`: the position error per axis with its ±3σ band (needs the truth);
//! - `nis.png`: each update's NIS against the two-sided 95 % χ² bounds of its degrees of freedom;
//! - `observability.png`: the estimator's live observability figure (< 1: not observable);
//! - `strength.png`: strength against range, log-log, with the fitted power law and the
//!   inverse-square law `sqrt(s) = c / r` fitted with its slope held at −2 (the paper's
//!   calibration, checked on the flight's own data);
//! - `report.json`: the figures below.

mod plot;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use emtrack_core::stats::{chi2_quantile, fit_line, median};
use emtrack_flight::Flight;
use emtrack_msgs::{
    Estimate, Measurement, SensorPose, Truth, estimate_flags as ef, measurement_flags as mf,
};
use serde::Serialize;

/// Arguments of `emtrack report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The recording (`emtrack run --record FILE.mcap`).
    file: PathBuf,
    /// Directory for the PNGs and report.json (created if needed).
    #[arg(long)]
    out: PathBuf,
}

/// Consistency of the NIS for one number of degrees of freedom.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NisFigures {
    /// Degrees of freedom.
    pub dof: u32,
    /// Updates with this many.
    pub updates: usize,
    /// Mean NIS (its expectation is `dof` for a consistent filter).
    pub mean: f64,
    /// The two-sided 95 % χ² bounds of one NIS.
    pub bounds: [f64; 2],
    /// Fraction of the NIS within them (0.95 for a consistent filter).
    pub inside: f64,
}

/// The inverse-square law checked on the flight's own strengths.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StrengthFit {
    /// Measurements with a valid strength and a range.
    pub points: usize,
    /// Where the ranges come from: `truth`, or `estimate` (the estimate answering the
    /// measurement, against the sensor pose nearest its stamp).
    pub range_from: &'static str,
    /// Slope of `log s` against `log r` (−2 for the inverse-square law).
    pub slope: f64,
    /// R² of that fit.
    pub r2: f64,
    /// `c` of `sqrt(s) = c / r`, least squares with the slope held at −2.
    pub sqrt_power_fit: f64,
    /// The last estimate's `sqrt_power` (the estimator's own `c`).
    pub sqrt_power_estimate: Option<f64>,
    /// The truth's `sqrt_power`, in simulation.
    pub sqrt_power_truth: Option<f64>,
}

/// What `emtrack report` writes to `report.json`.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    /// The recording.
    pub file: PathBuf,
    /// Messages read, of every channel.
    pub messages: u64,
    /// Why reading stopped early (a recording whose recorder was killed), if it did.
    pub truncated: Option<String>,
    /// Native messages refused, by reason.
    pub rejected: std::collections::BTreeMap<String, u64>,
    /// Frames, poses, measurements, estimates in the file.
    pub frames: u64,
    pub poses: usize,
    pub measurements: usize,
    pub estimates: usize,
    /// Of the estimates, those with a state.
    pub estimates_with_state: usize,
    /// From the first to the last estimate, s.
    pub duration_s: f64,
    /// Whether the recording has the truth (simulation).
    pub truth: bool,
    /// Error of the last estimate with a state and a truth, m (as `emtrack run` scores it).
    pub final_position_error_m: Option<f64>,
    /// RMSE of the errors stamped in the second half of the scored span, m.
    pub rmse_last_half_m: Option<f64>,
    /// NIS consistency per number of degrees of freedom (3: bearing and strength, 2: bearing).
    pub nis: Vec<NisFigures>,
    /// Median of the observability figure over the estimates with a state.
    pub observability_median: Option<f64>,
    /// Fraction of those estimates flagged observable.
    pub observable_fraction: Option<f64>,
    /// The inverse-square check, when there are strengths to check.
    pub strength: Option<StrengthFit>,
    /// The plots written, in `out`.
    pub plots: Vec<String>,
    /// Plots not written, and why.
    pub not_plotted: Vec<String>,
}

/// One estimate with a state against its truth: stamp, error per axis, 1σ per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    pub stamp_ns: u64,
    pub error: [f64; 3],
    pub sigma: [f64; 3],
}

impl Scored {
    fn norm(&self) -> f64 {
        self.error.iter().map(|e| e * e).sum::<f64>().sqrt()
    }
}

/// The estimates with a state, scored against the truth of the frame they answer (as the
/// launcher scores them: by `measurement_seq`, the frame's `seq`).
pub fn scored(estimates: &[Estimate], truths: &[Truth]) -> Vec<Scored> {
    let truth: std::collections::HashMap<u64, &Truth> =
        truths.iter().map(|t| (t.frame_seq, t)).collect();
    estimates
        .iter()
        .filter(|e| e.has(ef::HAS_STATE))
        .filter_map(|e| {
            let t = truth.get(&e.measurement_seq)?;
            Some(Scored {
                stamp_ns: e.stamp_ns,
                error: std::array::from_fn(|i| e.position[i] - t.emitter_position[i]),
                sigma: std::array::from_fn(|i| e.covariance[i * 8].max(0.0).sqrt()),
            })
        })
        .collect()
}

/// RMSE of the errors stamped in the second half of their span (`emtrack run`'s definition,
/// `emtrack_core::stats::rmse_last_half`).
pub fn rmse_last_half(scored: &[Scored]) -> Option<f64> {
    let errors: Vec<(u64, f64)> = scored.iter().map(|s| (s.stamp_ns, s.norm())).collect();
    emtrack_core::stats::rmse_last_half(&errors)
}

/// NIS consistency of the estimates that tested a residual, per number of degrees of freedom.
pub fn nis_figures(estimates: &[Estimate]) -> Vec<NisFigures> {
    let mut dofs: Vec<u32> = estimates
        .iter()
        .filter(|e| e.nis_dof > 0)
        .map(|e| e.nis_dof)
        .collect();
    dofs.sort_unstable();
    dofs.dedup();
    dofs.into_iter()
        .map(|dof| {
            let nis: Vec<f64> = estimates
                .iter()
                .filter(|e| e.nis_dof == dof && e.nis.is_finite())
                .map(|e| e.nis)
                .collect();
            let bounds = [
                chi2_quantile(0.025, f64::from(dof)),
                chi2_quantile(0.975, f64::from(dof)),
            ];
            let inside = nis
                .iter()
                .filter(|v| **v >= bounds[0] && **v <= bounds[1])
                .count();
            NisFigures {
                dof,
                updates: nis.len(),
                mean: nis.iter().sum::<f64>() / nis.len().max(1) as f64,
                bounds,
                inside: inside as f64 / nis.len().max(1) as f64,
            }
        })
        .collect()
}

/// `(range, strength)` of every measurement with a valid strength, the range from the truth of
/// its frame when there is one, else from the estimate answering it and the nearest pose.
pub fn strength_points(
    measurements: &[Measurement],
    estimates: &[Estimate],
    truths: &[Truth],
    poses: &[SensorPose],
) -> (Vec<(f64, f64)>, &'static str) {
    let dist = |a: [f64; 3], b: [f64; 3]| (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt();
    let valid = measurements
        .iter()
        .filter(|m| m.has(mf::DETECTED) && m.has(mf::STRENGTH_VALID) && m.strength > 0.0);
    if !truths.is_empty() {
        let truth: std::collections::HashMap<u64, &Truth> =
            truths.iter().map(|t| (t.frame_seq, t)).collect();
        let points = valid
            .filter_map(|m| {
                let t = truth.get(&m.frame_seq)?;
                Some((dist(t.emitter_position, t.sensor_position), m.strength))
            })
            .collect();
        return (points, "truth");
    }
    let answer: std::collections::HashMap<u64, &Estimate> = estimates
        .iter()
        .filter(|e| e.has(ef::HAS_STATE))
        .map(|e| (e.measurement_seq, e))
        .collect();
    let points = valid
        .filter_map(|m| {
            let e = answer.get(&m.frame_seq)?;
            let i = poses.partition_point(|p| p.stamp_ns < m.stamp_ns);
            let nearest = [i.checked_sub(1), Some(i)]
                .into_iter()
                .flatten()
                .filter_map(|j| poses.get(j))
                .min_by_key(|p| p.stamp_ns.abs_diff(m.stamp_ns))?;
            Some((dist(e.position, nearest.position), m.strength))
        })
        .collect();
    (points, "estimate")
}

/// The inverse-square check on `(range, strength)` points.
pub fn strength_fit(points: &[(f64, f64)]) -> Option<(f64, f64, f64)> {
    let logs: Vec<(f64, f64)> = points
        .iter()
        .filter(|(r, s)| *r > 0.0 && *s > 0.0 && r.is_finite() && s.is_finite())
        .map(|(r, s)| (r.ln(), s.ln()))
        .collect();
    let fit = fit_line(&logs)?;
    let (slope, r2) = (fit.slope, fit.r2);
    // sqrt(s) = c / r: c = Σ (sqrt(s) / r) / Σ (1 / r²).
    let (num, den) = points
        .iter()
        .filter(|(r, s)| *r > 0.0 && *s > 0.0)
        .fold((0.0, 0.0), |(n, d), (r, s)| {
            (n + s.sqrt() / r, d + 1.0 / (r * r))
        });
    Some((slope, r2, num / den))
}

/// The per-point series the report's figures are computed from, kept for the plots.
pub struct Series {
    /// The estimates with a state, against their truth.
    pub scored: Vec<Scored>,
    /// `(range, strength)` of the valid strengths.
    pub strength: Vec<(f64, f64)>,
}

/// The report of a flight (no plots: [`run`] adds them), and the series it came from.
pub fn report(file: &Path, flight: &Flight) -> (Report, Series) {
    let with_state: Vec<&Estimate> = flight
        .estimates
        .iter()
        .filter(|e| e.has(ef::HAS_STATE))
        .collect();
    let scored = scored(&flight.estimates, &flight.truths);
    let (points, range_from) = strength_points(
        &flight.measurements,
        &flight.estimates,
        &flight.truths,
        &flight.poses,
    );
    let strength = strength_fit(&points).map(|(slope, r2, c)| StrengthFit {
        points: points.len(),
        range_from,
        slope,
        r2,
        sqrt_power_fit: c,
        sqrt_power_estimate: with_state.last().map(|e| e.sqrt_power),
        sqrt_power_truth: flight.truths.last().map(|t| t.sqrt_power),
    });
    let observability: Vec<f64> = with_state
        .iter()
        .map(|e| e.observability)
        .filter(|o| o.is_finite())
        .collect();
    let span = match (flight.estimates.first(), flight.estimates.last()) {
        (Some(a), Some(b)) => b.stamp_ns.saturating_sub(a.stamp_ns) as f64 / 1e9,
        _ => 0.0,
    };
    let report = Report {
        file: file.to_owned(),
        messages: flight.messages,
        truncated: flight.truncated.clone(),
        rejected: flight.rejected.clone(),
        frames: flight.frames,
        poses: flight.poses.len(),
        measurements: flight.measurements.len(),
        estimates: flight.estimates.len(),
        estimates_with_state: with_state.len(),
        duration_s: span,
        truth: !flight.truths.is_empty(),
        final_position_error_m: scored.last().map(Scored::norm),
        rmse_last_half_m: rmse_last_half(&scored),
        nis: nis_figures(&flight.estimates),
        // The stats median (nearest rank) is NaN for no samples: the report says None instead.
        observability_median: (!observability.is_empty()).then(|| median(&observability)),
        observable_fraction: (!with_state.is_empty()).then(|| {
            with_state.iter().filter(|e| e.has(ef::OBSERVABLE)).count() as f64
                / with_state.len() as f64
        }),
        strength,
        plots: Vec::new(),
        not_plotted: Vec::new(),
    };
    (
        report,
        Series {
            scored,
            strength: points,
        },
    )
}

/// Runs `emtrack report`.
pub fn run(args: &ReportArgs) -> Result<()> {
    let flight = emtrack_flight::read(&args.file)?;
    if let Some(why) = &flight.truncated {
        eprintln!(
            "emtrack: {} ends early ({why}): reporting what it holds",
            args.file.display()
        );
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let (mut report, series) = report(&args.file, &flight);
    for (name, drawn) in plot::flight(&args.out, &flight, &report, &series)? {
        match drawn {
            Ok(()) => report.plots.push(name.to_owned()),
            Err(why) => report.not_plotted.push(format!("{name}: {why}")),
        }
    }
    let json = serde_json::to_string_pretty(&report)?;
    let path = args.out.join("report.json");
    std::fs::write(&path, &json).with_context(|| format!("writing {}", path.display()))?;
    println!("{json}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_inverse_square_law_is_found_in_exact_data_and_a_wrong_law_is_not() {
        let c: f64 = 135.0;
        let points: Vec<(f64, f64)> = (1..50)
            .map(|i| {
                let r = 1.0 + 0.2 * f64::from(i);
                (r, c * c / (r * r))
            })
            .collect();
        let (slope, r2, fit) = strength_fit(&points).expect("a fit");
        assert!(
            (slope + 2.0).abs() < 1e-9 && (r2 - 1.0).abs() < 1e-12,
            "{slope} {r2}"
        );
        assert!((fit - c).abs() < 1e-9, "{fit}");
        // A gamma-encoded camera (s ∝ r^-2/2.2) is not inverse-square.
        let gamma: Vec<(f64, f64)> = points
            .iter()
            .map(|(r, s)| (*r, s.powf(1.0 / 2.2)))
            .collect();
        let (slope, _, _) = strength_fit(&gamma).expect("a fit");
        assert!((slope + 2.0 / 2.2).abs() < 1e-9, "{slope}");
    }

    #[test]
    fn nis_inside_its_bounds_is_counted_per_dof() {
        let mut e: Estimate = bytemuck::Zeroable::zeroed();
        let mut es = Vec::new();
        for (nis, dof) in [(0.1, 3), (3.0, 3), (20.0, 3), (1.0, 2), (0.0, 0)] {
            e.nis = nis;
            e.nis_dof = dof;
            es.push(e);
        }
        let f = nis_figures(&es);
        assert_eq!(f.len(), 2);
        assert_eq!((f[0].dof, f[0].updates), (2, 1));
        assert_eq!((f[1].dof, f[1].updates), (3, 3));
        // χ²(3): [0.216, 9.348]: 0.1 and 20 are outside.
        assert!((f[1].bounds[0] - 0.2158).abs() < 1e-3 && (f[1].bounds[1] - 9.3484).abs() < 1e-3);
        assert!((f[1].inside - 1.0 / 3.0).abs() < 1e-12);
        assert!((f[1].mean - 23.1 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn estimates_are_scored_against_the_truth_of_the_frame_they_answer() {
        let mut e: Estimate = bytemuck::Zeroable::zeroed();
        e.flags = ef::HAS_STATE;
        e.measurement_seq = 4;
        e.position = [1.0, 2.0, 2.0];
        e.covariance[0] = 4.0;
        let mut t: Truth = bytemuck::Zeroable::zeroed();
        t.frame_seq = 4;
        let mut other = t;
        other.frame_seq = 5;
        other.emitter_position = [1.0, 2.0, 2.0];
        let s = scored(&[e], &[other, t]);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].norm(), 3.0);
        assert_eq!(s[0].sigma[0], 2.0);
        assert_eq!(rmse_last_half(&s), Some(3.0));
    }
}

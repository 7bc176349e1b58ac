//! The `--plot` PNG: position RMSE per estimator against time with the square root of the
//! Cramér–Rao bound, and mean NEES with its 95 % band.

use std::path::Path;

use anyhow::Result;
use emtrack_core::stats::mean_chi2_band;
use emtrack_sim::MonteCarloReport;
use plotters::prelude::*;

use crate::plot::{Curve, GREY, PALETTE, Panel, Stroke, err, png, register_font};

/// Writes the two-panel PNG for `report`, labelling series with `labels`.
pub fn write(path: &Path, report: &MonteCarloReport, labels: &[&str]) -> Result<()> {
    register_font()?;
    let t_end = report.times_s.last().copied().unwrap_or(1.0);
    let points = |v: &[f64]| -> Vec<(f64, f64)> {
        report
            .times_s
            .iter()
            .zip(v)
            .filter(|(_, y)| y.is_finite() && **y > 0.0)
            .map(|(t, y)| (*t, *y))
            .collect()
    };
    let per_filter = |value: &dyn Fn(&emtrack_sim::FilterSeries) -> &[f64], dof: bool| {
        report
            .filters
            .iter()
            .zip(labels)
            .zip(PALETTE.iter().cycle())
            .map(|((f, label), color)| Curve {
                label: Some(if dof {
                    format!("{label} (dof {})", f.nees_dof)
                } else {
                    (*label).to_owned()
                }),
                points: points(value(f)),
                color: *color,
                stroke: Stroke::Line,
            })
            .collect::<Vec<_>>()
    };

    let mut rmse = per_filter(&|f| &f.rmse_position_m, false);
    rmse.push(Curve {
        label: Some("sqrt(PCRLB) bearing-strength".into()),
        points: points(&report.pcrlb_position_m),
        color: BLACK,
        stroke: Stroke::Dashed,
    });
    if report.filters.iter().any(|f| !f.kind.uses_strength()) {
        rmse.push(Curve {
            label: Some("sqrt(PCRLB) bearing-only".into()),
            points: points(&report.pcrlb_bearing_only_position_m),
            color: GREY,
            stroke: Stroke::Dashed,
        });
    }

    let mut dofs: Vec<usize> = report.filters.iter().map(|f| f.nees_dof).collect();
    dofs.sort_unstable();
    dofs.dedup();
    let mut nees = per_filter(&|f| &f.nees_mean, true);
    let mut notes = Vec::new();
    for (i, dof) in dofs.iter().enumerate() {
        let (a, b) = mean_chi2_band(*dof, report.runs, 0.95);
        for level in [a, b] {
            nees.push(Curve {
                label: None,
                points: vec![(0.0, level), (t_end, level)],
                color: BLACK,
                stroke: Stroke::Dashed,
            });
        }
        notes.push((
            format!("dof {dof}: [{a:.2}, {b:.2}]"),
            (t_end * (0.01 + 0.25 * i as f64), b * 1.08),
        ));
    }

    let root = png(path, (1200, 950))?;
    let (upper, lower) = root.split_vertically(500);
    Panel {
        caption: format!(
            "{} — truth {} — {} runs — position RMSE",
            report.scenario, report.truth, report.runs
        ),
        y_desc: "position RMSE (m)",
        curves: rmse,
        notes: Vec::new(),
        log_y: true,
    }
    .draw(&upper, t_end)?;
    Panel {
        caption: "mean NEES (not divided by dof) with the 95 % band".into(),
        y_desc: "NEES",
        curves: nees,
        notes,
        log_y: true,
    }
    .draw(&lower, t_end)?;
    root.present().map_err(err)?;
    Ok(())
}

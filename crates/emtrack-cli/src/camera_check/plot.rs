//! `emtrack camera-check --plot`: the linearity of strength against the stepped quantity.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;

use super::LinearityReport;
use crate::plot::{PALETTE, draw_legend, err, png, register_font};

/// Writes `emtrack camera-check`'s PNG: each step's mean strength (±1σ over its frames) against
/// the stepped quantity, the line fitted below the knee, and saturated steps marked.
pub fn linearity(path: &Path, report: &LinearityReport) -> Result<()> {
    register_font()?;
    let root = png(path, (900, 600))?;
    let x_hi = report.steps.iter().map(|s| s.x).fold(0.0, f64::max) * 1.05;
    let y_hi = report
        .steps
        .iter()
        .map(|s| s.strength + s.strength_sd)
        .fold(0.0, f64::max)
        * 1.1;
    let caption = format!(
        "camera-check: R² {:.5} ({}), knee {}",
        report.fit.r2,
        if report.linear {
            "linear"
        } else {
            "NOT linear"
        },
        report
            .knee
            .map(|k| format!("{k:.3}"))
            .unwrap_or_else(|| "none".into())
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 22))
        .margin(14)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(0f64..x_hi.max(1e-9), 0f64..y_hi.max(1e-9))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(report.quantity)
        .y_desc("strength (gray·px, background-subtracted)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    let fit = report.fit;
    chart
        .draw_series(LineSeries::new(
            [0.0, x_hi].map(|x| (x, fit.slope * x + fit.offset)),
            PALETTE[1].stroke_width(2),
        ))
        .map_err(err)?
        .label(format!(
            "fit below the knee: {:.2} · x + {:.2}",
            fit.slope, fit.offset
        ))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], PALETTE[1].stroke_width(2)));
    for (saturated, color, label) in [
        (false, BLACK, "unsaturated"),
        (true, PALETTE[0], "saturated"),
    ] {
        let steps: Vec<_> = report
            .steps
            .iter()
            .filter(|s| (s.saturated_frames > 0) == saturated)
            .collect();
        chart
            .draw_series(steps.iter().map(|s| {
                PathElement::new(
                    vec![
                        (s.x, s.strength - s.strength_sd),
                        (s.x, s.strength + s.strength_sd),
                    ],
                    color.stroke_width(1),
                )
            }))
            .map_err(err)?;
        chart
            .draw_series(
                steps
                    .iter()
                    .map(|s| Circle::new((s.x, s.strength), 4, color.filled())),
            )
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present().map_err(err)?;
    Ok(())
}

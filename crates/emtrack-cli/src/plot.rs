//! The `--plot` PNG: position RMSE per estimator against time with the square root of the
//! Cramér–Rao bound, and mean NEES with its 95 % band. Rendered with `plotters` and an embedded
//! DejaVu font, so it needs no system fonts (CI machines have none).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use emtrack_core::stats::mean_chi2_band;
use emtrack_sim::MonteCarloReport;
use plotters::prelude::*;

const PALETTE: [RGBColor; 7] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];

fn register_font() -> Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(
            "sans-serif",
            FontStyle::Normal,
            dejavu::sans::regular(),
        )
        .map_err(|_| anyhow!("the embedded font could not be loaded"));
    });
    result
}

/// Positive, finite values only: the axes are logarithmic.
fn log_range<'a>(values: impl Iterator<Item = &'a f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && **v > 0.0)
        .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(*v), hi.max(*v)));
    if lo > hi {
        (1e-3, 1.0)
    } else {
        (lo * 0.8, hi * 1.25)
    }
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("{e:?}")
}

/// Writes the two-panel PNG for `report`, labelling series with `labels`.
pub fn write(path: &Path, report: &MonteCarloReport, labels: &[&str]) -> Result<()> {
    register_font()?;
    let root = BitMapBackend::new(path, (1200, 950)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (upper, lower) = root.split_vertically(500);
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
    let any_bearing_only = report.filters.iter().any(|f| !f.kind.uses_strength());

    // RMSE with the bound.
    let (lo, hi) = log_range(
        report
            .filters
            .iter()
            .flat_map(|f| f.rmse_position_m.iter())
            .chain(report.pcrlb_position_m.iter()),
    );
    let title = format!(
        "{} — truth {} — {} runs — position RMSE",
        report.scenario, report.truth, report.runs
    );
    let mut chart = ChartBuilder::on(&upper)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..t_end, (lo..hi).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("position RMSE (m)")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    for ((f, label), color) in report
        .filters
        .iter()
        .zip(labels)
        .zip(PALETTE.iter().cycle())
    {
        chart
            .draw_series(LineSeries::new(
                points(&f.rmse_position_m),
                color.stroke_width(2),
            ))
            .map_err(err)?
            .label(*label)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .draw_series(DashedLineSeries::new(
            points(&report.pcrlb_position_m),
            8,
            5,
            BLACK.stroke_width(2),
        ))
        .map_err(err)?
        .label("sqrt(PCRLB) bearing-strength")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    if any_bearing_only {
        let grey = RGBColor(128, 128, 128);
        chart
            .draw_series(DashedLineSeries::new(
                points(&report.pcrlb_bearing_only_position_m),
                4,
                4,
                grey.stroke_width(2),
            ))
            .map_err(err)?
            .label("sqrt(PCRLB) bearing-only")
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], grey.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)?;

    // NEES with its band.
    let bands: Vec<(usize, (f64, f64))> = {
        let mut dofs: Vec<usize> = report.filters.iter().map(|f| f.nees_dof).collect();
        dofs.sort_unstable();
        dofs.dedup();
        dofs.into_iter()
            .map(|d| (d, mean_chi2_band(d, report.runs, 0.95)))
            .collect()
    };
    let (lo, hi) = log_range(
        report
            .filters
            .iter()
            .flat_map(|f| f.nees_mean.iter())
            .chain(bands.iter().flat_map(|(_, (a, b))| [a, b])),
    );
    let mut chart = ChartBuilder::on(&lower)
        .caption(
            "mean NEES (not divided by dof) with the 95 % band",
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0f64..t_end, (lo..hi).log_scale())
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc("NEES")
        .y_label_formatter(&|v| format!("{v:.0e}"))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    for ((f, label), color) in report
        .filters
        .iter()
        .zip(labels)
        .zip(PALETTE.iter().cycle())
    {
        chart
            .draw_series(LineSeries::new(points(&f.nees_mean), color.stroke_width(2)))
            .map_err(err)?
            .label(format!("{label} (dof {})", f.nees_dof))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    for (i, (dof, (a, b))) in bands.iter().enumerate() {
        for level in [*a, *b] {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(0.0, level), (t_end, level)],
                    6,
                    4,
                    BLACK.stroke_width(1),
                ))
                .map_err(err)?;
        }
        chart
            .draw_series(std::iter::once(Text::new(
                format!("dof {dof}: [{a:.2}, {b:.2}]"),
                (t_end * (0.01 + 0.25 * i as f64), *b * 1.08),
                ("sans-serif", 14),
            )))
            .map_err(err)?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

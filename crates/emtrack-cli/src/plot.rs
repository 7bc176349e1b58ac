//! The `--plot` PNG: position RMSE per estimator against time with the square root of the
//! Cramér–Rao bound, and mean NEES with its 95 % band. Rendered with `plotters` and an embedded
//! DejaVu font, so it needs no system fonts (CI machines have none).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use emtrack_core::stats::mean_chi2_band;
use emtrack_sim::MonteCarloReport;
use plotters::coord::Shift;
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
const GREY: RGBColor = RGBColor(128, 128, 128);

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

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("{e:?}")
}

/// One line of a panel. Unlabelled curves stay out of the legend.
struct Curve {
    label: Option<String>,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    dashed: bool,
}

/// A panel with a logarithmic y axis: its curves, a legend, and text notes at `(x, y)`.
struct Panel<'a> {
    caption: String,
    y_desc: &'a str,
    curves: Vec<Curve>,
    notes: Vec<(String, (f64, f64))>,
}

impl Panel<'_> {
    fn draw(&self, area: &DrawingArea<BitMapBackend<'_>, Shift>, t_end: f64) -> Result<()> {
        let (lo, hi) = self
            .curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.1))
            .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
        let (lo, hi) = if lo > hi {
            (1e-3, 1.0)
        } else {
            (lo * 0.8, hi * 1.25)
        };
        let mut chart = ChartBuilder::on(area)
            .caption(&self.caption, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..t_end, (lo..hi).log_scale())
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(self.y_desc)
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        for curve in &self.curves {
            let style = curve.color.stroke_width(2);
            let drawn = if curve.dashed {
                chart.draw_series(DashedLineSeries::new(curve.points.clone(), 8, 5, style))
            } else {
                chart.draw_series(LineSeries::new(curve.points.clone(), style))
            }
            .map_err(err)?;
            if let Some(label) = &curve.label {
                drawn
                    .label(label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            }
        }
        for (text, at) in &self.notes {
            chart
                .draw_series(std::iter::once(Text::new(
                    text.clone(),
                    *at,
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
        Ok(())
    }
}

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
                dashed: false,
            })
            .collect::<Vec<_>>()
    };

    let mut rmse = per_filter(&|f| &f.rmse_position_m, false);
    rmse.push(Curve {
        label: Some("sqrt(PCRLB) bearing-strength".into()),
        points: points(&report.pcrlb_position_m),
        color: BLACK,
        dashed: true,
    });
    if report.filters.iter().any(|f| !f.kind.uses_strength()) {
        rmse.push(Curve {
            label: Some("sqrt(PCRLB) bearing-only".into()),
            points: points(&report.pcrlb_bearing_only_position_m),
            color: GREY,
            dashed: true,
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
                dashed: true,
            });
        }
        notes.push((
            format!("dof {dof}: [{a:.2}, {b:.2}]"),
            (t_end * (0.01 + 0.25 * i as f64), b * 1.08),
        ));
    }

    let root = BitMapBackend::new(path, (1200, 950)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (upper, lower) = root.split_vertically(500);
    Panel {
        caption: format!(
            "{} — truth {} — {} runs — position RMSE",
            report.scenario, report.truth, report.runs
        ),
        y_desc: "position RMSE (m)",
        curves: rmse,
        notes: Vec::new(),
    }
    .draw(&upper, t_end)?;
    Panel {
        caption: "mean NEES (not divided by dof) with the 95 % band".into(),
        y_desc: "NEES",
        curves: nees,
        notes,
    }
    .draw(&lower, t_end)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Writes `emtrack camera-check`'s PNG: each step's mean strength (±1σ over its frames) against
/// the stepped quantity, the line fitted below the knee, and saturated steps marked.
pub fn linearity(path: &Path, report: &crate::camera_check::LinearityReport) -> Result<()> {
    register_font()?;
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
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
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

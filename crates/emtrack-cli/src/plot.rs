//! The `--plot` PNG: position RMSE per estimator against time with the square root of the
//! Cramér–Rao bound, and mean NEES with its 95 % band. Rendered with `plotters` and an embedded
//! DejaVu font, so it needs no system fonts (CI machines have none).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use emtrack_core::stats::mean_chi2_band;
use emtrack_sim::MonteCarloReport;
use plotters::coord::Shift;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::prelude::*;

pub(crate) const PALETTE: [RGBColor; 7] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
];
pub(crate) const GREY: RGBColor = RGBColor(128, 128, 128);

pub(crate) fn register_font() -> Result<()> {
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

pub(crate) fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("{e:?}")
}

/// How a curve is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stroke {
    Line,
    Dashed,
    /// A dot per point, no line.
    Dots,
}

/// One curve of a panel. Unlabelled curves stay out of the legend.
pub(crate) struct Curve {
    pub label: Option<String>,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
    pub stroke: Stroke,
}

/// A panel of curves against time (from 0), with a logarithmic or linear y axis, a legend, and
/// text notes at `(x, y)`.
pub(crate) struct Panel<'a> {
    pub caption: String,
    pub y_desc: &'a str,
    pub curves: Vec<Curve>,
    pub notes: Vec<(String, (f64, f64))>,
    pub log_y: bool,
}

impl Panel<'_> {
    pub fn draw(&self, area: &DrawingArea<BitMapBackend<'_>, Shift>, t_end: f64) -> Result<()> {
        let (lo, hi) = self
            .curves
            .iter()
            .flat_map(|c| c.points.iter().map(|p| p.1))
            .filter(|v| v.is_finite() && (!self.log_y || *v > 0.0))
            .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
        if self.log_y {
            let (lo, hi) = if lo > hi {
                (1e-3, 1.0)
            } else {
                (lo * 0.8, hi * 1.25)
            };
            let chart = ChartBuilder::on(area)
                .caption(&self.caption, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(0f64..t_end, (lo..hi).log_scale())
                .map_err(err)?;
            self.finish(chart, &|v: &f64| significant(*v))
        } else {
            let (lo, hi) = if lo > hi { (-1.0, 1.0) } else { (lo, hi) };
            let pad = ((hi - lo) * 0.08).max(1e-9);
            let chart = ChartBuilder::on(area)
                .caption(&self.caption, ("sans-serif", 22))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(0f64..t_end, (lo - pad)..(hi + pad))
                .map_err(err)?;
            // Enough decimals that neighbouring ticks (about a tenth of the span apart) differ.
            let decimals = (1.0 - ((hi - lo) + 2.0 * pad).log10().floor()).clamp(0.0, 9.0) as usize;
            self.finish(chart, &move |v: &f64| format!("{v:.decimals$}"))
        }
    }

    /// Writes the panel alone as a PNG of `size` pixels at `path`.
    fn write(&self, path: &Path, size: (u32, u32), t_end: f64) -> Result<Skip> {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        self.draw(&root, t_end)?;
        root.present().map_err(err)?;
        Ok(Ok(()))
    }

    fn finish<'a, 'b: 'a, Y>(
        &self,
        mut chart: ChartContext<
            'a,
            BitMapBackend<'b>,
            Cartesian2d<plotters::coord::types::RangedCoordf64, Y>,
        >,
        y_label: &dyn Fn(&f64) -> String,
    ) -> Result<()>
    where
        Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(self.y_desc)
            .y_label_formatter(y_label)
            .label_style(("sans-serif", 15))
            .draw()
            .map_err(err)?;
        for curve in &self.curves {
            let style = curve.color.stroke_width(2);
            let log_y = self.log_y;
            let points = curve
                .points
                .iter()
                .copied()
                .filter(move |(_, y)| y.is_finite() && (!log_y || *y > 0.0));
            let drawn = match curve.stroke {
                Stroke::Dashed => chart.draw_series(DashedLineSeries::new(points, 8, 5, style)),
                Stroke::Line => chart.draw_series(LineSeries::new(points, style)),
                Stroke::Dots => {
                    let color = curve.color;
                    chart.draw_series(points.map(move |p| Circle::new(p, 2, color.filled())))
                }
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
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    }
}

/// A tick label with three significant digits (`0.0123`, `4.56`, `1230`), for logarithmic
/// axes whose span may be less than a decade.
fn significant(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let magnitude = v.abs().log10().floor();
    if !(-4.0..6.0).contains(&magnitude) {
        return format!("{v:.2e}");
    }
    let decimals = (2.0 - magnitude).max(0.0) as usize;
    let text = format!("{v:.decimals$}");
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        text
    }
}

/// Draws the chart's series labels in a framed, half-transparent box at `position`.
fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(position)
        .draw()
        .map_err(err)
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
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present().map_err(err)?;
    Ok(())
}

/// A plot `emtrack report` could not draw, and why (missing data is not an error).
type Skip = std::result::Result<(), String>;

/// Writes `emtrack report`'s PNGs into `dir`: each plot's name with `Ok` or `Err(why not)`.
pub fn flight(
    dir: &Path,
    flight: &emtrack_flight::Flight,
    report: &crate::report::Report,
    series: &crate::report::Series,
) -> Result<Vec<(&'static str, Skip)>> {
    register_font()?;
    let t0 = flight
        .estimates
        .first()
        .map(|e| e.stamp_ns)
        .or_else(|| flight.poses.first().map(|p| p.stamp_ns))
        .unwrap_or(0);
    let t = |ns: u64| (ns as f64 - t0 as f64) / 1e9;
    let t_end = flight
        .estimates
        .last()
        .map_or(1.0, |e| t(e.stamp_ns))
        .max(1e-3);
    type Plot<'a> = (&'static str, Box<dyn Fn(&Path) -> Result<Skip> + 'a>);
    let plots: [Plot<'_>; 5] = [
        ("path.png", Box::new(|p| path_plot(p, flight))),
        (
            "error.png",
            Box::new(|p| error_plot(p, &series.scored, &t, t_end)),
        ),
        (
            "nis.png",
            Box::new(|p| nis_plot(p, flight, report, &t, t_end)),
        ),
        (
            "observability.png",
            Box::new(|p| observability_plot(p, flight, &t, t_end)),
        ),
        (
            "strength.png",
            Box::new(|p| strength_plot(p, &series.strength, report)),
        ),
    ];
    plots
        .into_iter()
        .map(|(name, draw)| Ok((name, draw(&dir.join(name))?)))
        .collect()
}

/// The 3σ ellipse of a 2×2 covariance `[[a, b], [b, d]]` around `c`, as a closed polygon.
pub(crate) fn ellipse(c: (f64, f64), a: f64, b: f64, d: f64) -> Vec<(f64, f64)> {
    let mean = 0.5 * (a + d);
    let root = (0.25 * (a - d).powi(2) + b * b).sqrt();
    let (l1, l2) = ((mean + root).max(0.0), (mean - root).max(0.0));
    let theta = 0.5 * (2.0 * b).atan2(a - d);
    let (s1, s2) = (3.0 * l1.sqrt(), 3.0 * l2.sqrt());
    (0..=48)
        .map(|k| {
            let phi = std::f64::consts::TAU * f64::from(k) / 48.0;
            let (u, v) = (s1 * phi.cos(), s2 * phi.sin());
            (
                c.0 + u * theta.cos() - v * theta.sin(),
                c.1 + u * theta.sin() + v * theta.cos(),
            )
        })
        .collect()
}

fn path_plot(path: &Path, flight: &emtrack_flight::Flight) -> Result<Skip> {
    use emtrack_msgs::estimate_flags as ef;
    let estimates: Vec<_> = flight
        .estimates
        .iter()
        .filter(|e| e.has(ef::HAS_STATE))
        .collect();
    if estimates.is_empty() {
        return Ok(Err("no estimate with a state".into()));
    }
    let xy = |p: [f64; 3]| (p[0], p[1]);
    let sensor: Vec<_> = flight.poses.iter().map(|p| xy(p.position)).collect();
    let truth: Vec<_> = flight
        .truths
        .iter()
        .map(|t| xy(t.emitter_position))
        .collect();
    let est: Vec<_> = estimates.iter().map(|e| xy(e.position)).collect();
    let all = sensor.iter().chain(&truth).chain(&est);
    let (x0, x1, y0, y1) = all.fold((f64::MAX, f64::MIN, f64::MAX, f64::MIN), |b, (x, y)| {
        (b.0.min(*x), b.1.max(*x), b.2.min(*y), b.3.max(*y))
    });
    // Equal scales: a square view around the middle.
    let half = 0.5 * (x1 - x0).max(y1 - y0).max(1.0) * 1.15;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let root = BitMapBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "top-down path (ENU), 3σ ellipses once a second",
            ("sans-serif", 22),
        )
        .margin(14)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d((cx - half)..(cx + half), (cy - half)..(cy + half))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("east (m)")
        .y_desc("north (m)")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    let legend = |color: RGBColor| {
        move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
    };
    chart
        .draw_series(LineSeries::new(sensor, GREY.stroke_width(2)))
        .map_err(err)?
        .label("sensor")
        .legend(legend(GREY));
    if !truth.is_empty() {
        chart
            .draw_series(LineSeries::new(truth, PALETTE[2].stroke_width(2)))
            .map_err(err)?
            .label("emitter (truth)")
            .legend(legend(PALETTE[2]));
    }
    let blue = PALETTE[1];
    chart
        .draw_series(est.iter().map(|p| Circle::new(*p, 2, blue.filled())))
        .map_err(err)?
        .label("estimate")
        .legend(legend(blue));
    let mut next = 0u64;
    for e in estimates {
        if e.stamp_ns < next {
            continue;
        }
        next = e.stamp_ns + 1_000_000_000;
        let c = &e.covariance;
        chart
            .draw_series(std::iter::once(PathElement::new(
                ellipse(xy(e.position), c[0], c[1], c[8]),
                blue.mix(0.6).stroke_width(1),
            )))
            .map_err(err)?;
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present().map_err(err)?;
    Ok(Ok(()))
}

fn error_plot(
    path: &Path,
    scored: &[crate::report::Scored],
    t: &dyn Fn(u64) -> f64,
    t_end: f64,
) -> Result<Skip> {
    if scored.is_empty() {
        return Ok(Err(
            "no truth in the recording (a simulation records it)".into()
        ));
    }
    let root = BitMapBackend::new(path, (1200, 1100)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    for (axis, area) in ["east", "north", "up"]
        .iter()
        .zip(root.split_evenly((3, 1)))
    {
        let i = ["east", "north", "up"]
            .iter()
            .position(|a| a == axis)
            .unwrap_or(0);
        let line = |f: &dyn Fn(&crate::report::Scored) -> f64| -> Vec<(f64, f64)> {
            scored.iter().map(|s| (t(s.stamp_ns), f(s))).collect()
        };
        let band = |sign: f64, label: Option<String>| Curve {
            label,
            points: line(&|s| sign * 3.0 * s.sigma[i]),
            color: BLACK,
            stroke: Stroke::Dashed,
        };
        Panel {
            caption: format!("{axis} error with ±3σ"),
            y_desc: "error (m)",
            curves: vec![
                Curve {
                    label: Some("estimate − truth".into()),
                    points: line(&|s| s.error[i]),
                    color: PALETTE[0],
                    stroke: Stroke::Line,
                },
                band(1.0, Some("±3σ".into())),
                band(-1.0, None),
            ],
            notes: Vec::new(),
            log_y: false,
        }
        .draw(&area, t_end)?;
    }
    root.present().map_err(err)?;
    Ok(Ok(()))
}

fn nis_plot(
    path: &Path,
    flight: &emtrack_flight::Flight,
    report: &crate::report::Report,
    t: &dyn Fn(u64) -> f64,
    t_end: f64,
) -> Result<Skip> {
    if report.nis.is_empty() {
        return Ok(Err("no update tested a residual".into()));
    }
    let mut curves = Vec::new();
    let mut notes = Vec::new();
    for (k, f) in report.nis.iter().enumerate() {
        let color = PALETTE[(k + 1) % PALETTE.len()];
        curves.push(Curve {
            label: Some(format!(
                "dof {}: {} updates, {:.1} % inside, mean {:.2}",
                f.dof,
                f.updates,
                100.0 * f.inside,
                f.mean
            )),
            points: flight
                .estimates
                .iter()
                .filter(|e| e.nis_dof == f.dof)
                .map(|e| (t(e.stamp_ns), e.nis))
                .collect(),
            color,
            stroke: Stroke::Dots,
        });
        for level in f.bounds {
            curves.push(Curve {
                label: None,
                points: vec![(0.0, level), (t_end, level)],
                color,
                stroke: Stroke::Dashed,
            });
        }
        notes.push((
            format!(
                "dof {} 95 %: [{:.2}, {:.2}]",
                f.dof, f.bounds[0], f.bounds[1]
            ),
            (t_end * (0.01 + 0.3 * k as f64), f.bounds[1] * 1.1),
        ));
    }
    Panel {
        caption: "NIS of each update against its 95 % χ² bounds".into(),
        y_desc: "NIS",
        curves,
        notes,
        log_y: true,
    }
    .write(path, (1200, 600), t_end)
}

fn observability_plot(
    path: &Path,
    flight: &emtrack_flight::Flight,
    t: &dyn Fn(u64) -> f64,
    t_end: f64,
) -> Result<Skip> {
    use emtrack_msgs::estimate_flags as ef;
    let points: Vec<_> = flight
        .estimates
        .iter()
        .filter(|e| e.has(ef::HAS_STATE) && e.observability > 0.0)
        .map(|e| (t(e.stamp_ns), e.observability))
        .collect();
    if points.is_empty() {
        return Ok(Err("no estimate with an observability figure".into()));
    }
    Panel {
        caption: "observability: range / worst-direction σ of the last 2 s".into(),
        y_desc: "observability",
        curves: vec![
            Curve {
                label: Some("estimator".into()),
                points,
                color: PALETTE[1],
                stroke: Stroke::Line,
            },
            Curve {
                label: Some("1: observable above".into()),
                points: vec![(0.0, 1.0), (t_end, 1.0)],
                color: BLACK,
                stroke: Stroke::Dashed,
            },
        ],
        notes: Vec::new(),
        log_y: true,
    }
    .write(path, (1200, 600), t_end)
}

fn strength_plot(
    path: &Path,
    points: &[(f64, f64)],
    report: &crate::report::Report,
) -> Result<Skip> {
    let Some(fit) = &report.strength else {
        return Ok(Err("fewer than 3 valid strengths with a range".into()));
    };
    let (r0, r1, s0, s1) = points
        .iter()
        .fold((f64::MAX, f64::MIN, f64::MAX, f64::MIN), |b, (r, s)| {
            (b.0.min(*r), b.1.max(*r), b.2.min(*s), b.3.max(*s))
        });
    let root = BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    // Log-log on linear axes of log10 values: plotters' logarithmic axes label only powers of
    // ten, and a flight's ranges often span less than a decade.
    let log = |(r, s): (f64, f64)| (r.log10(), s.log10());
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "strength against range ({}): slope {:.3}, R² {:.4}",
                fit.range_from, fit.slope, fit.r2
            ),
            ("sans-serif", 22),
        )
        .margin(14)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(
            (r0 * 0.9).log10()..(r1 * 1.1).log10(),
            (s0 * 0.8).log10()..(s1 * 1.25).log10(),
        )
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("range (m), logarithmic")
        .y_desc("strength (gray), logarithmic")
        .x_label_formatter(&|v| significant(10f64.powf(*v)))
        .y_label_formatter(&|v| significant(10f64.powf(*v)))
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    chart
        .draw_series(
            points
                .iter()
                .map(|p| Circle::new(log(*p), 2, PALETTE[1].filled())),
        )
        .map_err(err)?
        .label("measurements")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, PALETTE[1].filled()));
    let c = fit.sqrt_power_fit;
    let law: Vec<(f64, f64)> = (0..=50)
        .map(|k| {
            let r = r0 * (r1 / r0).powf(f64::from(k) / 50.0);
            log((r, c * c / (r * r)))
        })
        .collect();
    chart
        .draw_series(LineSeries::new(law, PALETTE[0].stroke_width(2)))
        .map_err(err)?
        .label(format!("inverse square, c = sqrt(n_e) = {c:.1}"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], PALETTE[0].stroke_width(2)));
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present().map_err(err)?;
    Ok(Ok(()))
}

//! `emtrack report`'s PNGs: the path, the error against the truth, NIS, observability, and
//! strength against range.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;

use crate::plot::{
    Curve, GREY, PALETTE, Panel, Skip, Stroke, draw_legend, err, png, register_font, significant,
};

/// Writes `emtrack report`'s PNGs into `dir`: each plot's name with `Ok` or `Err(why not)`.
pub fn flight(
    dir: &Path,
    flight: &emtrack_flight::Flight,
    report: &super::Report,
    series: &super::Series,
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
    let root = png(path, (900, 900))?;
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
    scored: &[super::Scored],
    t: &dyn Fn(u64) -> f64,
    t_end: f64,
) -> Result<Skip> {
    if scored.is_empty() {
        return Ok(Err(
            "no truth in the recording (a simulation records it)".into()
        ));
    }
    let root = png(path, (1200, 1100))?;
    for (axis, area) in ["east", "north", "up"]
        .iter()
        .zip(root.split_evenly((3, 1)))
    {
        let i = ["east", "north", "up"]
            .iter()
            .position(|a| a == axis)
            .unwrap_or(0);
        let line = |f: &dyn Fn(&super::Scored) -> f64| -> Vec<(f64, f64)> {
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
    report: &super::Report,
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

fn strength_plot(path: &Path, points: &[(f64, f64)], report: &super::Report) -> Result<Skip> {
    let Some(fit) = &report.strength else {
        return Ok(Err("fewer than 3 valid strengths with a range".into()));
    };
    let (r0, r1, s0, s1) = points
        .iter()
        .fold((f64::MAX, f64::MIN, f64::MAX, f64::MIN), |b, (r, s)| {
            (b.0.min(*r), b.1.max(*r), b.2.min(*s), b.3.max(*s))
        });
    let root = png(path, (1000, 700))?;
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

//! The one style of every plot emtrack draws (`emtrack sim --plot`, `emtrack camera-check
//! --plot`, `emtrack report`): the palette, the embedded DejaVu font (CI machines have no system
//! fonts), and [`Panel`], curves against time with a legend. Each command draws its own plots
//! with these (`sim/plot.rs`, `camera_check/plot.rs`, `report/plot.rs`).

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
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

/// A plot `emtrack report` could not draw, and why (missing data is not an error).
pub(crate) type Skip = std::result::Result<(), String>;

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

/// The white canvas of a PNG of `size` pixels at `path`, every plot's start; the caller draws
/// on it and presents it (which writes the file).
pub(crate) fn png(path: &Path, size: (u32, u32)) -> Result<DrawingArea<BitMapBackend<'_>, Shift>> {
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    Ok(root)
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
    pub(crate) fn write(&self, path: &Path, size: (u32, u32), t_end: f64) -> Result<Skip> {
        let root = png(path, size)?;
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
pub(crate) fn significant(v: f64) -> String {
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
pub(crate) fn draw_legend<'a, DB: DrawingBackend + 'a, CT: CoordTranslate>(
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

//! PNG figures of an evaluation: predicted vs reference with the fitted line, Bland-Altman,
//! the drift trajectory through a warm-up, and the error per regime; each names the run, what
//! it ships and its target, and draws the best classical correction beside the product.
//! Also the drawing helpers and the colour-blind-safe palette the study's figures share.
//!
//! Text is drawn with the DejaVu Sans font compiled into the binary (`assets/`), so figures
//! render the same on any machine, with or without system fonts.

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::Path;
use std::sync::Once;

use crate::files::FileError;
use crate::metrics::Report;
use crate::metrics::TestPredictions;

const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

pub(crate) fn register() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

pub(crate) type Err = Box<dyn std::error::Error>;

/// The Okabe-Ito palette (safe for the common colour-vision deficiencies).
pub(crate) const OKABE_ITO: [RGBColor; 8] = [
    RGBColor(0, 0, 0),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(0, 158, 115),
    RGBColor(240, 228, 66),
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(204, 121, 167),
];
/// The product (what a run ships): vermillion.
pub(crate) const PRODUCT: RGBColor = OKABE_ITO[6];
/// The paper's network: blue.
pub(crate) const NETWORK: RGBColor = OKABE_ITO[5];
/// A baseline drawn beside the product: grey.
pub(crate) const BASELINE: RGBColor = RGBColor(120, 120, 120);

/// Every figure's chart: a bitmap with f64 axes.
pub(crate) type Chart<'a> =
    ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draws a labelled line that appears in the legend.
pub(crate) fn line(
    chart: &mut Chart<'_>,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    width: u32,
    label: String,
) -> Result<(), Err> {
    chart
        .draw_series(LineSeries::new(points, color.stroke_width(width)))?
        .label(label)
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
    Ok(())
}

/// Draws the legend box in the upper left corner (where the data of these figures are
/// sparsest: low references, high values do not occur together).
pub(crate) fn legend(chart: &mut Chart<'_>) -> Result<(), Err> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()?;
    Ok(())
}

/// Label of a category axis whose category `i` spans `[i, i + 1)` and whose ticks fall every
/// half unit: the name at the category's centre, nothing at the other ticks.
pub(crate) fn category_label<S: AsRef<str>>(names: &[S], x: f64) -> String {
    let i = x.floor() as usize;
    if (x - i as f64 - 0.5).abs() < 0.26 {
        names
            .get(i)
            .map_or(String::new(), |s| s.as_ref().to_string())
    } else {
        String::new()
    }
}

pub(crate) fn bounds(v: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let lo = v.clone().fold(f64::INFINITY, f64::min);
    let hi = v.fold(f64::NEG_INFINITY, f64::max);
    let pad = 0.05 * (hi - lo).max(1e-6);
    (lo - pad, hi + pad)
}

/// Fewest rows of a warm-up block the drift figure shows (shorter ones are not a trajectory).
const MIN_DRIFT_ROWS: usize = 20;

/// What every evaluation figure names and draws beside the product.
pub struct FigureContext<'a> {
    /// "run NAME, ships CANDIDATE, target LINE": the start of every title.
    pub title: String,
    /// The best classical correction by validation RMSE and its values on the same rows as
    /// the product's (`None`: not comparable, e.g. the run ships it).
    pub baseline: Option<(&'a str, &'a [f64])>,
    /// The reference's unit (the schema's `[quantity] unit`, else `units`).
    pub unit: &'a str,
}

/// Points of a scatter, thinned to at most about 6,000.
fn thinned<'a>(x: &'a [f64], y: &'a [f64]) -> impl Iterator<Item = (f64, f64)> + 'a {
    let step = (x.len() / 6000).max(1);
    x.iter().zip(y).step_by(step).map(|(&a, &b)| (a, b))
}

/// Predicted against reference for the product and the baseline, with the identity and the
/// product's OLS line.
fn scatter(path: &Path, p: &TestPredictions, r: &Report, cx: &FigureContext) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (800, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let base = cx.baseline.map_or(&[][..], |b| b.1);
    let (lo, hi) = bounds(p.reference.iter().chain(&p.pred).chain(base).copied());
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: predicted vs reference", cx.title),
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(lo..hi, lo..hi)?;
    chart
        .configure_mesh()
        .x_desc(format!("reference ({})", cx.unit))
        .y_desc(format!("predicted ({})", cx.unit))
        .draw()?;
    if let Some((name, v)) = cx.baseline {
        let rmse = crate::stats::rmse_of(v.iter().zip(&p.reference).map(|(a, b)| a - b));
        chart
            .draw_series(
                thinned(&p.reference, v).map(|xy| Circle::new(xy, 2, BASELINE.mix(0.5).filled())),
            )?
            .label(format!("{name} (best classical), RMSE {rmse:.3}"))
            .legend(|(x, y)| Circle::new((x + 10, y), 4, BASELINE.filled()));
    }
    chart
        .draw_series(
            thinned(&p.reference, &p.pred).map(|xy| Circle::new(xy, 2, PRODUCT.mix(0.5).filled())),
        )?
        .label(format!("shipped, RMSE {:.3}", r.rmse))
        .legend(|(x, y)| Circle::new((x + 10, y), 4, PRODUCT.filled()));
    line(
        &mut chart,
        vec![(lo, lo), (hi, hi)],
        BLACK,
        1,
        "identity".into(),
    )?;
    let (b, a) = crate::stats::ols(&p.reference, &p.pred);
    let fit = vec![(lo, a + b * lo), (hi, a + b * hi)];
    line(
        &mut chart,
        fit,
        NETWORK,
        2,
        format!("shipped fit: {a:+.3} + {b:.3} x"),
    )?;
    legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// Difference against mean, with the bias and the 95 % limits of agreement.
fn bland_altman(
    path: &Path,
    p: &TestPredictions,
    r: &Report,
    cx: &FigureContext,
) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (800, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mean: Vec<f64> = p
        .pred
        .iter()
        .zip(&p.reference)
        .map(|(a, b)| 0.5 * (a + b))
        .collect();
    let diff: Vec<f64> = p
        .pred
        .iter()
        .zip(&p.reference)
        .map(|(a, b)| a - b)
        .collect();
    let (xlo, xhi) = bounds(mean.iter().copied());
    let ba = &r.bland_altman;
    let (ylo, yhi) = bounds(diff.iter().copied().chain([ba.lo, ba.hi]));
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: Bland-Altman", cx.title), ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xlo..xhi, ylo..yhi)?;
    chart
        .configure_mesh()
        .x_desc(format!("mean of predicted and reference ({})", cx.unit))
        .y_desc(format!("predicted - reference ({})", cx.unit))
        .draw()?;
    chart.draw_series(
        thinned(&mean, &diff).map(|xy| Circle::new(xy, 1, PRODUCT.mix(0.4).filled())),
    )?;
    for (v, color, label) in [
        (ba.mean, NETWORK, format!("bias {:+.3}", ba.mean)),
        (ba.lo, BLACK, format!("-1.96 sd {:+.3}", ba.lo)),
        (ba.hi, BLACK, format!("+1.96 sd {:+.3}", ba.hi)),
    ] {
        line(&mut chart, vec![(xlo, v), (xhi, v)], color, 2, label)?;
    }
    legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// Reference, the product and the baseline through the first warm-up block of the test part
/// (or its first rows), with the product's error on its own axis below.
fn drift(path: &Path, p: &TestPredictions, cx: &FigureContext) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    // The first warm-up block long enough to show a trajectory, else the first rows.
    let warm = |i: usize| crate::regime::Regime::is_warm_up(&p.regime[i]);
    let first = (0..p.regime.len())
        .filter(|&i| warm(i) && (i == 0 || !warm(i - 1)))
        .find(|&f| (f..p.regime.len()).take_while(|&i| warm(i)).count() >= MIN_DRIFT_ROWS);
    let rows: Vec<usize> = match first {
        Some(f) => (f..p.regime.len()).take_while(|&i| warm(i)).collect(),
        None => (0..p.pred.len().min(600)).collect(),
    };
    let t0 = rows.first().map_or(0.0, |&i| p.time_s[i]);
    let span = rows.last().map_or(0.0, |&i| p.time_s[i] - t0);
    let (unit, per) = if span > 3.0 * 86400.0 {
        ("days", 86400.0)
    } else if span > 3.0 * 3600.0 {
        ("hours", 3600.0)
    } else {
        ("minutes", 60.0)
    };
    let at = |i: usize| (p.time_s[i] - t0) / per;
    let base = cx.baseline.map(|b| b.1);
    let (ylo, yhi) = bounds(rows.iter().flat_map(|&i| {
        [p.pred[i], p.reference[i]]
            .into_iter()
            .chain(base.map(|b| b[i]))
    }));
    let xhi = rows.last().map_or(1.0, |&i| at(i)).max(1e-3);
    let (upper, lower) = root.split_vertically(470);
    let mut chart = ChartBuilder::on(&upper)
        .caption(
            format!(
                "{}: {}",
                cx.title,
                if first.is_some() {
                    "through a warm-up".to_string()
                } else {
                    format!(
                        "first test rows (no warm-up of {MIN_DRIFT_ROWS} consecutive rows in the test part)"
                    )
                }
            ),
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..xhi, ylo..yhi)?;
    chart.configure_mesh().y_desc(cx.unit).draw()?;
    // One polyline per stretch without a gap (a jump of more than 3 typical steps).
    let mut steps: Vec<f64> = rows.windows(2).map(|w| at(w[1]) - at(w[0])).collect();
    steps.sort_by(f64::total_cmp);
    let typical = steps.get(steps.len() / 2).copied().unwrap_or(0.0);
    let stretches: Vec<&[usize]> = rows
        .chunk_by(|&a, &b| typical <= 0.0 || at(b) - at(a) <= 3.0 * typical)
        .collect();
    let mut draw = |v: &[f64], color: RGBColor, width: u32, label: String| -> Result<(), Err> {
        for (k, part) in stretches.iter().enumerate() {
            let pts: Vec<(f64, f64)> = part.iter().map(|&i| (at(i), v[i])).collect();
            let s = chart.draw_series(LineSeries::new(pts, color.stroke_width(width)))?;
            if k == 0 {
                s.label(label.clone())
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color));
            }
        }
        Ok(())
    };
    draw(&p.reference, BLACK, 1, "reference".into())?;
    draw(&p.pred, PRODUCT, 2, "shipped".into())?;
    if let Some((name, b)) = cx.baseline {
        draw(b, BASELINE, 1, format!("{name} (best classical)"))?;
    }
    legend(&mut chart)?;
    let err: Vec<f64> = p
        .pred
        .iter()
        .zip(&p.reference)
        .map(|(a, b)| a - b)
        .collect();
    let (elo, ehi) = bounds(rows.iter().map(|&i| err[i]).chain([0.0]));
    let mut below = ChartBuilder::on(&lower)
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..xhi, elo..ehi)?;
    below
        .configure_mesh()
        .x_desc(unit)
        .y_desc("shipped - reference")
        .draw()?;
    for part in &stretches {
        below.draw_series(LineSeries::new(
            part.iter().map(|&i| (at(i), err[i])),
            PRODUCT.stroke_width(1),
        ))?;
    }
    root.present()?;
    Ok(())
}

/// RMSE per regime, the product beside the baseline.
fn regime_error(
    path: &Path,
    p: &TestPredictions,
    r: &Report,
    cx: &FigureContext,
) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let names: Vec<&String> = r.regime_rmse.keys().collect();
    let base: Vec<f64> = match cx.baseline {
        Some((_, b)) => names
            .iter()
            .map(|n| {
                crate::stats::rmse_of(
                    (0..p.pred.len())
                        .filter(|&i| &&p.regime[i] == n)
                        .map(|i| b[i] - p.reference[i]),
                )
            })
            .collect(),
        None => Vec::new(),
    };
    let top = r
        .regime_rmse
        .values()
        .chain(&base)
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        * 1.25;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: RMSE per regime", cx.title), ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..names.len() as f64, 0.0..top.max(1e-6))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(names.len() * 2 + 1)
        .x_label_formatter(&|x| category_label(&names, *x))
        .y_desc(format!("RMSE ({})", cx.unit))
        .draw()?;
    let w = if base.is_empty() { 0.7 } else { 0.35 };
    chart
        .draw_series(r.regime_rmse.values().enumerate().map(|(i, &v)| {
            let x = i as f64 + 0.15;
            Rectangle::new([(x, 0.0), (x + w, v)], PRODUCT.filled())
        }))?
        .label("shipped")
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], PRODUCT.filled()));
    if let Some((name, _)) = cx.baseline {
        chart
            .draw_series(
                base.iter()
                    .enumerate()
                    .filter(|(_, v)| v.is_finite())
                    .map(|(i, &v)| {
                        let x = i as f64 + 0.15 + w;
                        Rectangle::new([(x, 0.0), (x + w, v)], BASELINE.filled())
                    }),
            )?
            .label(format!("{name} (best classical)"))
            .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], BASELINE.filled()));
    }
    legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// The figures [`write_all`] writes.
pub const FIGURES: [&str; 4] = [
    "scatter.png",
    "bland_altman.png",
    "drift.png",
    "regime_error.png",
];

/// Writes `scatter.png`, `bland_altman.png`, `drift.png` and `regime_error.png` into `dir`.
pub fn write_all(
    dir: &Path,
    p: &TestPredictions,
    r: &Report,
    cx: &FigureContext,
) -> Result<Vec<std::path::PathBuf>, FileError> {
    // No referenced test row: nothing to draw (and no finite axis range: plotters would
    // search for tick marks forever).
    if p.pred.is_empty() {
        return Ok(Vec::new());
    }
    register();
    let cx = FigureContext {
        title: cx.title.clone(),
        baseline: cx.baseline.filter(|b| b.1.len() == p.pred.len()),
        unit: cx.unit,
    };
    let files = FIGURES.map(|f| dir.join(f));
    let results: [Result<(), Err>; 4] = [
        scatter(&files[0], p, r, &cx),
        bland_altman(&files[1], p, r, &cx),
        drift(&files[2], p, &cx),
        regime_error(&files[3], p, r, &cx),
    ];
    for (f, res) in files.iter().zip(results) {
        res.map_err(|e| FileError::Figure {
            path: f.clone(),
            message: e.to_string(),
        })?;
    }
    Ok(files.to_vec())
}

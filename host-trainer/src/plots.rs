//! PNG figures of an evaluation: predicted vs reference with the fitted line, Bland-Altman,
//! the drift trajectory through a warm-up, and the error per regime.
//!
//! Text is drawn with the DejaVu Sans font compiled into the binary (`assets/`), so figures
//! render the same on any machine, with or without system fonts.

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::Path;
use std::sync::Once;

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

/// Draws the legend box.
pub(crate) fn legend(chart: &mut Chart<'_>) -> Result<(), Err> {
    chart
        .configure_series_labels()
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

/// Predicted against reference, with the identity and the OLS line.
fn scatter(path: &Path, p: &TestPredictions, r: &Report) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (800, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let (lo, hi) = bounds(p.reference.iter().chain(&p.pred).copied());
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("Predicted vs reference (RMSE {:.3})", r.rmse),
            ("sans-serif", 24),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(lo..hi, lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("reference (units)")
        .y_desc("predicted (units)")
        .draw()?;
    let step = (p.pred.len() / 6000).max(1);
    chart.draw_series(
        p.reference
            .iter()
            .zip(&p.pred)
            .step_by(step)
            .map(|(&x, &y)| Circle::new((x, y), 1, BLUE.mix(0.3).filled())),
    )?;
    line(
        &mut chart,
        vec![(lo, lo), (hi, hi)],
        BLACK,
        1,
        "identity".into(),
    )?;
    let (b, a) = crate::stats::ols(&p.reference, &p.pred);
    let fit = vec![(lo, a + b * lo), (hi, a + b * hi)];
    line(&mut chart, fit, RED, 2, format!("fit: {a:+.3} + {b:.3} x"))?;
    legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// Difference against mean, with the bias and the 95 % limits of agreement.
fn bland_altman(path: &Path, p: &TestPredictions, r: &Report) -> Result<(), Err> {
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
        .caption("Bland-Altman", ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xlo..xhi, ylo..yhi)?;
    chart
        .configure_mesh()
        .x_desc("mean of predicted and reference (units)")
        .y_desc("predicted - reference (units)")
        .draw()?;
    let step = (diff.len() / 6000).max(1);
    chart.draw_series(
        mean.iter()
            .zip(&diff)
            .step_by(step)
            .map(|(&x, &y)| Circle::new((x, y), 1, BLUE.mix(0.3).filled())),
    )?;
    for (v, color, label) in [
        (ba.mean, RED, format!("bias {:+.3}", ba.mean)),
        (ba.lo, BLACK, format!("-1.96 sd {:+.3}", ba.lo)),
        (ba.hi, BLACK, format!("+1.96 sd {:+.3}", ba.hi)),
    ] {
        line(&mut chart, vec![(xlo, v), (xhi, v)], color, 2, label)?;
    }
    legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// Reference, prediction and error through the first warm-up block of the test part.
fn drift(path: &Path, p: &TestPredictions) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let first = p.regime.iter().position(|r| r == "warm_up");
    let rows: Vec<usize> = match first {
        Some(f) => (f..p.regime.len())
            .take_while(|&i| p.regime[i] == "warm_up")
            .collect(),
        None => (0..p.pred.len().min(1800)).collect(),
    };
    let t0 = rows.first().map_or(0.0, |&i| p.time_s[i]);
    let minutes = |i: usize| (p.time_s[i] - t0) / 60.0;
    let (ylo, yhi) = bounds(
        rows.iter()
            .flat_map(|&i| [p.pred[i], p.reference[i], p.pred[i] - p.reference[i]]),
    );
    let xhi = rows.last().map_or(1.0, |&i| minutes(i)).max(1e-3);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            if first.is_some() {
                "Drift trajectory through a warm-up"
            } else {
                "Trajectory (no warm-up in the test part)"
            },
            ("sans-serif", 24),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..xhi, ylo..yhi)?;
    chart
        .configure_mesh()
        .x_desc("minutes")
        .y_desc("units")
        .draw()?;
    for (values, color, label) in [
        (
            rows.iter()
                .map(|&i| (minutes(i), p.reference[i]))
                .collect::<Vec<_>>(),
            BLACK,
            "reference",
        ),
        (
            rows.iter().map(|&i| (minutes(i), p.pred[i])).collect(),
            BLUE,
            "predicted",
        ),
        (
            rows.iter()
                .map(|&i| (minutes(i), p.pred[i] - p.reference[i]))
                .collect(),
            RED,
            "error",
        ),
    ] {
        line(&mut chart, values, color, 1, label.to_string())?;
    }
    legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// RMSE per regime as bars.
fn regime_error(path: &Path, r: &Report) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let names: Vec<&String> = r.regime_rmse.keys().collect();
    let top = r.regime_rmse.values().copied().fold(0.0, f64::max) * 1.15;
    let mut chart = ChartBuilder::on(&root)
        .caption("RMSE per regime", ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..names.len() as f64, 0.0..top.max(1e-6))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(names.len() * 2 + 1)
        .x_label_formatter(&|x| category_label(&names, *x))
        .y_desc("RMSE (units)")
        .draw()?;
    chart.draw_series(r.regime_rmse.values().enumerate().map(|(i, &v)| {
        Rectangle::new(
            [(i as f64 + 0.15, 0.0), (i as f64 + 0.85, v)],
            BLUE.mix(0.6).filled(),
        )
    }))?;
    root.present()?;
    Ok(())
}

/// Writes `scatter.png`, `bland_altman.png`, `drift.png` and `regime_error.png` into `dir`.
pub fn write_all(
    dir: &Path,
    p: &TestPredictions,
    r: &Report,
) -> Result<Vec<std::path::PathBuf>, String> {
    register();
    let files = [
        "scatter.png",
        "bland_altman.png",
        "drift.png",
        "regime_error.png",
    ]
    .map(|f| dir.join(f));
    let results: [Result<(), Err>; 4] = [
        scatter(&files[0], p, r),
        bland_altman(&files[1], p, r),
        drift(&files[2], p),
        regime_error(&files[3], r),
    ];
    for (f, res) in files.iter().zip(results) {
        res.map_err(|e| format!("{}: {e}", f.display()))?;
    }
    Ok(files.to_vec())
}

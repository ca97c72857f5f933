//! The bench's PNG figures, one per study of the paper (figures 3, 5 and 6 and the latency
//! and alarm panels), drawn from `results.json` alone.

use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

use super::results::{CurvePoint, FIGURES, Results};
use crate::plots::{Err, bounds, category_label, legend, line, register};

/// A figure for a study this bench did not run.
fn not_run(path: &Path, title: &str) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (900, 200)).into_drawing_area();
    root.fill(&WHITE)?;
    root.draw(&Text::new(
        format!("{title}: not part of this bench"),
        (30, 90),
        ("sans-serif", 24),
    ))?;
    root.present()?;
    Ok(())
}

fn color(i: usize) -> RGBColor {
    let c = Palette99::pick(i).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// Grouped bars: one group per `groups` entry, one bar per series.
fn bars(
    path: &Path,
    title: &str,
    ydesc: &str,
    groups: &[String],
    series: &[(String, Vec<f64>)],
) -> Result<(), Err> {
    if groups.is_empty() || series.is_empty() {
        return not_run(path, title);
    }
    let root = BitMapBackend::new(path, (1200, 650)).into_drawing_area();
    root.fill(&WHITE)?;
    let top = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        * 1.15;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        // One unit per group, and one more on the right for the legend.
        .build_cartesian_2d(0.0..groups.len() as f64 + 1.0, 0.0..top.max(1e-6))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        // Ticks every half unit: the group centres are among them.
        .x_labels(2 * (groups.len() + 1) + 1)
        .x_label_formatter(&|x| category_label(groups, *x))
        .y_desc(ydesc)
        .draw()?;
    let w = 0.8 / series.len().max(1) as f64;
    for (k, (name, values)) in series.iter().enumerate() {
        let c = color(k);
        chart
            .draw_series(
                values
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| v.is_finite())
                    .map(|(g, &v)| {
                        let x0 = g as f64 + 0.1 + k as f64 * w;
                        Rectangle::new([(x0, 0.0), (x0 + w * 0.9, v)], c.filled())
                    }),
            )?
            .label(name.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], c.filled()));
    }
    legend(&mut chart)?;
    root.present()?;
    Ok(())
}

/// Curves with error bars (mean ± spread over seeds).
fn curves(
    path: &Path,
    title: &str,
    xdesc: &str,
    ydesc: &str,
    series: &BTreeMap<String, Vec<CurvePoint>>,
    scale: f64,
) -> Result<(), Err> {
    if !series.values().flatten().any(|p| p.mean.is_finite()) {
        return not_run(path, title);
    }
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let pts = series.values().flatten();
    let (xlo, xhi) = bounds(pts.clone().map(|p| p.x));
    let (ylo, yhi) = bounds(
        pts.filter(|p| p.mean.is_finite())
            .flat_map(|p| [scale * (p.mean - p.std), scale * (p.mean + p.std)])
            .chain([0.0]),
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xlo..xhi, ylo..yhi)?;
    chart.configure_mesh().x_desc(xdesc).y_desc(ydesc).draw()?;
    for (k, (name, c)) in series.iter().enumerate() {
        let col = color(k);
        let ok: Vec<&CurvePoint> = c.iter().filter(|p| p.mean.is_finite()).collect();
        line(
            &mut chart,
            ok.iter().map(|p| (p.x, scale * p.mean)).collect(),
            col,
            2,
            name.clone(),
        )?;
        chart.draw_series(ok.iter().map(|p| {
            ErrorBar::new_vertical(
                p.x,
                scale * (p.mean - p.std),
                scale * p.mean,
                scale * (p.mean + p.std),
                col.filled(),
                6,
            )
        }))?;
    }
    legend(&mut chart)?;
    root.present()?;
    Ok(())
}

fn mae_vs_slope(path: &Path, r: &Results) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (900, 650)).into_drawing_area();
    root.fill(&WHITE)?;
    let (xlo, xhi) = bounds(r.methods.values().map(|m| m.all.mae_mean).chain([0.0]));
    let (ylo, yhi) = bounds(
        r.methods
            .values()
            .map(|m| m.all.slope_error_mean)
            .chain([0.0]),
    );
    let mut chart = ChartBuilder::on(&root)
        .caption("MAE against calibration slope error", ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xlo..xhi * 1.1, ylo..yhi)?;
    chart
        .configure_mesh()
        .x_desc("MAE (units)")
        .y_desc("|1 - slope|")
        .draw()?;
    for (k, (name, m)) in r.methods.iter().enumerate() {
        let p = (m.all.mae_mean, m.all.slope_error_mean);
        chart.draw_series([Circle::new(p, 6, color(k).filled())])?;
        chart.draw_series([Text::new(name.clone(), p, ("sans-serif", 14))])?;
    }
    root.present()?;
    Ok(())
}

fn error_distribution(path: &Path, r: &Results) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (1200, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let names: Vec<&String> = r.methods.keys().collect();
    let top = r
        .methods
        .values()
        .map(|m| m.abs_error_box[4])
        .fold(0.0, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Absolute test error: box p25-p75, line median, whiskers p5-p95",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..names.len() as f64, 0.0..top.max(1e-6))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(names.len() * 2 + 1)
        .x_label_formatter(&|x| category_label(&names, *x))
        .x_label_style(("sans-serif", 11))
        .y_desc("|error| (units)")
        .draw()?;
    for (i, m) in r.methods.values().enumerate() {
        let b = m.abs_error_box;
        let x = i as f64;
        let c = color(i);
        chart.draw_series([Rectangle::new(
            [(x + 0.2, b[1]), (x + 0.8, b[3])],
            c.mix(0.5).filled(),
        )])?;
        for seg in [
            vec![(x + 0.2, b[2]), (x + 0.8, b[2])],
            vec![(x + 0.5, b[0]), (x + 0.5, b[1])],
            vec![(x + 0.5, b[3]), (x + 0.5, b[4])],
        ] {
            chart.draw_series(LineSeries::new(seg, BLACK.stroke_width(2)))?;
        }
    }
    root.present()?;
    Ok(())
}

fn transfer_matrix(path: &Path, r: &Results) -> Result<(), Err> {
    if r.transfer_matrix.is_empty() {
        return not_run(path, "Transfer matrix");
    }
    let lines = r.config.lines();
    let n = lines.len();
    let root = BitMapBackend::new(path, (800, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let values: Vec<f64> = r
        .transfer_matrix
        .values()
        .flat_map(|row| row.values().map(|s| s.mean))
        .filter(|v| v.is_finite())
        .collect();
    let (lo, hi) = (
        values.iter().copied().fold(f64::INFINITY, f64::min),
        values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "pi-longnet-cnn RMSE: donor (row) to target (column)",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..n as f64, 0.0..n as f64)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(2 * n + 1)
        .y_labels(2 * n + 1)
        .x_label_formatter(&|x| category_label(&lines, *x))
        .y_label_formatter(&|y| category_label(&lines, n as f64 - y))
        .x_desc("target")
        .y_desc("donor")
        .draw()?;
    for (di, d) in lines.iter().enumerate() {
        for (ti, t) in lines.iter().enumerate() {
            let Some(s) = r.transfer_matrix.get(d).and_then(|row| row.get(t)) else {
                continue;
            };
            let y = (n - 1 - di) as f64;
            let x = ti as f64;
            let f = if hi > lo {
                (s.mean - lo) / (hi - lo)
            } else {
                0.0
            };
            let c = RGBColor((255.0 * f) as u8, (200.0 * (1.0 - f)) as u8 + 40, 90);
            chart.draw_series([Rectangle::new([(x, y), (x + 1.0, y + 1.0)], c.filled())])?;
            chart.draw_series([Text::new(
                format!("{:.3}", s.mean),
                (x + 0.25, y + 0.55),
                ("sans-serif", 16).into_font().color(&WHITE),
            )])?;
        }
    }
    root.present()?;
    Ok(())
}

fn latency(path: &Path, r: &Results) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let Some(l) = &r.latency else {
        root.draw(&Text::new(
            "not measured (no export program)",
            (50, 50),
            ("sans-serif", 24),
        ))?;
        root.present()?;
        return Ok(());
    };
    let us: Vec<f64> = l
        .iter()
        .flat_map(|p| [p.float_ms * 1000.0, p.int_us])
        .collect();
    let ylo = us.iter().copied().fold(f64::INFINITY, f64::min) * 0.5;
    let yhi = us.iter().copied().fold(0.0, f64::max) * 2.0;
    let (xlo, xhi) = bounds(l.iter().map(|p| p.window as f64));
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Latency per output against window (edge size)",
            ("sans-serif", 24),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(xlo..xhi, (ylo.max(1e-3)..yhi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("window (samples)")
        .y_desc("microseconds (log)")
        .draw()?;
    for (pts, c, name) in [
        (
            l.iter()
                .map(|p| (p.window as f64, p.float_ms * 1000.0))
                .collect::<Vec<_>>(),
            RED,
            "float model, full-window forward",
        ),
        (
            l.iter().map(|p| (p.window as f64, p.int_us)).collect(),
            BLUE,
            "int engine, streaming step",
        ),
    ] {
        chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c));
        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, c.filled())))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 16))
        .draw()?;
    root.present()?;
    Ok(())
}

fn alarm_delay(path: &Path, r: &Results) -> Result<(), Err> {
    let mut series = BTreeMap::new();
    if let Some(i) = &r.int_engine {
        series.insert(
            "detected (%)".to_string(),
            i.alarm
                .iter()
                .map(|a| CurvePoint {
                    x: a.offset,
                    mean: 100.0 * a.detected_share,
                    std: 0.0,
                })
                .collect(),
        );
        series.insert(
            "median delay (samples)".to_string(),
            i.alarm
                .iter()
                .filter_map(|a| {
                    a.delay_median.map(|d| CurvePoint {
                        x: a.offset,
                        mean: d,
                        std: 0.0,
                    })
                })
                .collect(),
        );
    }
    curves(
        path,
        "Int engine alarms after an offset jump",
        "offset jump (units)",
        "% detected / samples to alarm",
        &series,
        1.0,
    )
}

/// Writes every figure of [`FIGURES`] into `dir`.
pub fn write_all(dir: &Path, r: &Results) -> Result<(), String> {
    register();
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let f = |name: &str| dir.join(name);
    let targets = r.config.targets.clone();
    let per_target: Vec<(String, Vec<f64>)> = r
        .methods
        .iter()
        .map(|(n, m)| {
            (
                n.clone(),
                targets.iter().map(|t| m.per_target[t].rmse_mean).collect(),
            )
        })
        .collect();
    let policies: Vec<String> = r
        .label_policies
        .values()
        .next()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    let by_policy: Vec<(String, Vec<f64>)> = r
        .label_policies
        .iter()
        .map(|(n, by)| (n.clone(), policies.iter().map(|p| by[p].mean).collect()))
        .collect();
    let efficiency: BTreeMap<String, Vec<CurvePoint>> = r
        .label_efficiency
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                v.iter()
                    .map(|p| CurvePoint {
                        x: 100.0 * p.x,
                        ..p.clone()
                    })
                    .collect(),
            )
        })
        .collect();
    let results: Vec<(&str, Result<(), Err>)> = vec![
        (
            FIGURES[0].0,
            bars(
                &f(FIGURES[0].0),
                "Test RMSE per target",
                "RMSE (units)",
                &targets,
                &per_target,
            ),
        ),
        (FIGURES[1].0, mae_vs_slope(&f(FIGURES[1].0), r)),
        (FIGURES[2].0, error_distribution(&f(FIGURES[2].0), r)),
        (
            FIGURES[3].0,
            curves(
                &f(FIGURES[3].0),
                "Label efficiency",
                "target labels (%)",
                "RMSE (units)",
                &efficiency,
                1.0,
            ),
        ),
        (
            FIGURES[4].0,
            bars(
                &f(FIGURES[4].0),
                "RMSE per label policy (8 % labels)",
                "RMSE (units)",
                &policies,
                &by_policy,
            ),
        ),
        (
            FIGURES[5].0,
            curves(
                &f(FIGURES[5].0),
                "Noise sensitivity",
                "injected noise sd (units)",
                "RMSE (units)",
                &r.noise,
                1.0,
            ),
        ),
        (
            FIGURES[6].0,
            curves(
                &f(FIGURES[6].0),
                "Synchronisation error",
                "auxiliary delay (samples)",
                "RMSE (units)",
                &r.sync,
                1.0,
            ),
        ),
        (
            FIGURES[7].0,
            curves(
                &f(FIGURES[7].0),
                "Physical violations under thermal shift",
                "body temperature shift (C)",
                "rows with negative sensitivity (%)",
                &r.thermal_violations,
                100.0,
            ),
        ),
        (FIGURES[8].0, transfer_matrix(&f(FIGURES[8].0), r)),
        (FIGURES[9].0, latency(&f(FIGURES[9].0), r)),
        (FIGURES[10].0, alarm_delay(&f(FIGURES[10].0), r)),
    ];
    for (name, res) in results {
        res.map_err(|e| format!("{}: {e}", f(name).display()))?;
    }
    Ok(())
}

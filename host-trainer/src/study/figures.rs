//! The study's PNG figures, one per study of the paper (figures 3, 5 and 6 and the latency
//! and alarm panels), drawn from `results.json` alone (`calib study --redraw` redraws them).
//!
//! Every title names the study (preset, seeds, label share); the product (`auto`, what ships)
//! is vermillion and drawn on top, the paper's network blue, the classical baselines in the
//! other Okabe-Ito colours, the remaining methods in greys; spreads are ± one standard
//! deviation over seeds; every legend sits beside its chart, never over a bar.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

use super::results::{CurvePoint, Figure, Results};
use crate::files::FileError;
use crate::plots::{
    BASELINE, Chart, Err, NETWORK, OKABE_ITO, PRODUCT, bounds, category_label, register,
};
use crate::train::Method;

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Width of the legend column beside each chart, pixels.
const LEGEND_W: u32 = 250;

/// A method's colour and whether it is highlighted (drawn thicker, on top), by the method
/// the results' key names.
fn style(name: &str) -> (RGBColor, bool) {
    let method = Method::ALL.into_iter().find(|m| m.name() == name);
    match method {
        Some(Method::Auto) => (PRODUCT, true),
        Some(Method::PiLongnetCnn) => (NETWORK, true),
        Some(Method::BiasSlope) => (OKABE_ITO[1], false),
        Some(Method::Pds) => (OKABE_ITO[7], false),
        Some(Method::SourceOnly) => (OKABE_ITO[0], false),
        Some(Method::TargetOnly) => (OKABE_ITO[3], false),
        _ => {
            // A shade of grey fixed by the name, so a method looks the same in every figure.
            let k = name.bytes().fold(0usize, |a, b| a + usize::from(b)) % 5;
            let g = 140 + (k as u8) * 20;
            (RGBColor(g, g, g), false)
        }
    }
}

/// Methods in drawing order: context first, the highlighted ones last (on top), each with
/// its colour.
fn ordered<'a>(names: impl Iterator<Item = &'a String>) -> Vec<(&'a String, RGBColor, bool)> {
    let mut v: Vec<(&String, RGBColor, bool)> = names
        .map(|n| {
            let (c, h) = style(n);
            (n, c, h)
        })
        .collect();
    v.sort_by_key(|(n, _, h)| (*h, n.as_str() == Method::Auto.name()));
    v
}

/// Methods in legend order: the highlighted ones first, then by name.
fn legend_order<'a>(names: impl Iterator<Item = &'a String>) -> Vec<&'a String> {
    let mut v: Vec<&String> = names.collect();
    v.sort_by_key(|n| {
        (
            !style(n).1,
            n.as_str() != Method::Auto.name(),
            n.to_string(),
        )
    });
    v
}

/// "Study (tiny preset, 3 seeds, 8 % labels): WHAT".
fn title(r: &Results, what: &str) -> String {
    format!(
        "Study ({} preset, {} seed{}, {:.0} % labels): {what}",
        r.config.preset.name(),
        r.config.seeds,
        if r.config.seeds == 1 { "" } else { "s" },
        100.0 * super::MAIN_FRACTION,
    )
}

/// The figure's canvas split into the chart (left) and the legend column (right).
fn canvas<'a>(root: &Area<'a>, caption: &str) -> Result<(Area<'a>, Area<'a>), Err> {
    root.fill(&WHITE)?;
    let body = root.titled(caption, ("sans-serif", 20))?;
    let (w, _) = body.dim_in_pixel();
    Ok(body.split_horizontally(w.saturating_sub(LEGEND_W)))
}

/// A legend column: one swatch and name per entry, highlighted names in bold-size text.
fn side_legend(area: &Area, entries: &[(String, RGBColor, bool)]) -> Result<(), Err> {
    for (k, (name, c, h)) in entries.iter().enumerate() {
        let y = 30 + 24 * k as i32;
        area.draw(&Rectangle::new([(10, y - 7), (32, y + 7)], c.filled()))?;
        area.draw(&Text::new(
            name.clone(),
            (40, y - 8),
            ("sans-serif", if *h { 17 } else { 15 }),
        ))?;
    }
    Ok(())
}

/// A figure for a study this run did not include.
fn not_run(path: &Path, what: &str) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (900, 200)).into_drawing_area();
    root.fill(&WHITE)?;
    root.draw(&Text::new(
        format!("{what}: not part of this study"),
        (30, 90),
        ("sans-serif", 24),
    ))?;
    root.present()?;
    Ok(())
}

/// Grouped bars with ± sd error bars: one group per `groups` entry, one bar per series
/// (`(name, mean, sd)` per group).
fn bars(
    path: &Path,
    caption: &str,
    ydesc: &str,
    groups: &[String],
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<(), Err> {
    if groups.is_empty() || series.is_empty() {
        return not_run(path, caption);
    }
    let root = BitMapBackend::new(path, (1300, 650)).into_drawing_area();
    let (left, right) = canvas(&root, caption)?;
    let top = series
        .iter()
        .flat_map(|s| s.1.iter().map(|(m, sd)| m + sd.max(0.0)))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&left)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..groups.len() as f64, 0.0..top.max(1e-6))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        // Ticks every half unit: the group centres are among them.
        .x_labels(2 * groups.len() + 1)
        .x_label_formatter(&|x| category_label(groups, *x))
        .y_desc(ydesc)
        .draw()?;
    // Bars keep the series order (alphabetical, as in the tables); colours say which is
    // the product.
    let w = 0.84 / series.len() as f64;
    let mut entries = Vec::new();
    for (k, (name, values)) in series.iter().enumerate() {
        let (c, h) = style(name);
        entries.push((name.clone(), c, h));
        for (g, &(m, sd)) in values.iter().enumerate() {
            if !m.is_finite() {
                continue;
            }
            let x0 = g as f64 + 0.08 + k as f64 * w;
            chart.draw_series([Rectangle::new([(x0, 0.0), (x0 + w * 0.9, m)], c.filled())])?;
            if h {
                chart.draw_series([Rectangle::new(
                    [(x0, 0.0), (x0 + w * 0.9, m)],
                    BLACK.stroke_width(1),
                )])?;
            }
            if sd.is_finite() && sd > 0.0 {
                let xc = x0 + w * 0.45;
                chart.draw_series([ErrorBar::new_vertical(
                    xc,
                    (m - sd).max(0.0),
                    m,
                    m + sd,
                    BLACK.stroke_width(1),
                    4,
                )])?;
            }
        }
    }
    side_legend(&right, &entries)?;
    root.present()?;
    Ok(())
}

/// One chart of curves with ± sd error bars into `area`; returns the legend entries.
fn curve_chart(
    area: &Area,
    xdesc: &str,
    ydesc: &str,
    series: &BTreeMap<String, Vec<CurvePoint>>,
    scale: f64,
) -> Result<Vec<(String, RGBColor, bool)>, Err> {
    let pts = series.values().flatten().filter(|p| p.mean.is_finite());
    let (xlo, xhi) = bounds(pts.clone().map(|p| p.x));
    let (_, yhi) = bounds(
        pts.clone()
            .flat_map(|p| [scale * (p.mean + p.std.max(0.0))])
            .chain([0.0]),
    );
    let mut chart: Chart = ChartBuilder::on(area)
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xlo..xhi, 0.0..yhi)?;
    chart.configure_mesh().x_desc(xdesc).y_desc(ydesc).draw()?;
    let mut entries = Vec::new();
    for (name, c, h) in ordered(series.keys()) {
        let ok: Vec<&CurvePoint> = series[name].iter().filter(|p| p.mean.is_finite()).collect();
        chart.draw_series(LineSeries::new(
            ok.iter().map(|p| (p.x, scale * p.mean)),
            c.stroke_width(if h { 3 } else { 2 }),
        ))?;
        chart.draw_series(ok.iter().map(|p| {
            ErrorBar::new_vertical(
                p.x,
                scale * (p.mean - p.std),
                scale * p.mean,
                scale * (p.mean + p.std),
                c.filled(),
                6,
            )
        }))?;
        entries.push((name.clone(), c, h));
    }
    entries.reverse();
    Ok(entries)
}

/// Curves with error bars (mean ± sd over seeds), legend beside.
fn curves(
    path: &Path,
    caption: &str,
    xdesc: &str,
    ydesc: &str,
    series: &BTreeMap<String, Vec<CurvePoint>>,
    scale: f64,
) -> Result<(), Err> {
    if !series.values().flatten().any(|p| p.mean.is_finite()) {
        return not_run(path, caption);
    }
    let root = BitMapBackend::new(path, (1100, 600)).into_drawing_area();
    let (left, right) = canvas(&root, caption)?;
    let entries = curve_chart(&left, xdesc, ydesc, series, scale)?;
    side_legend(&right, &entries)?;
    root.present()?;
    Ok(())
}

fn mae_vs_slope(path: &Path, r: &Results) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (1100, 650)).into_drawing_area();
    let (left, right) = canvas(&root, &title(r, "MAE against calibration slope error"))?;
    let (xlo, xhi) = bounds(r.methods.values().map(|m| m.all.mae_mean).chain([0.0]));
    let (ylo, yhi) = bounds(
        r.methods
            .values()
            .map(|m| m.all.slope_error_mean)
            .chain([0.0]),
    );
    let mut chart = ChartBuilder::on(&left)
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xlo.max(0.0)..xhi * 1.05, ylo.max(0.0)..yhi * 1.05)?;
    chart
        .configure_mesh()
        .x_desc("MAE (units), lower is better")
        .y_desc("|1 - slope|, lower is better")
        .draw()?;
    // Each point carries its number; the legend names the numbers (grey points are told
    // apart by them, not by their shade).
    let number: BTreeMap<&String, usize> = legend_order(r.methods.keys())
        .into_iter()
        .enumerate()
        .map(|(i, n)| (n, i + 1))
        .collect();
    for (name, c, h) in ordered(r.methods.keys()) {
        let m = &r.methods[name];
        let p = (m.all.mae_mean, m.all.slope_error_mean);
        let radius = if h { 9 } else { 6 };
        chart.draw_series([Circle::new(p, radius, c.filled())])?;
        chart.draw_series([Circle::new(p, radius, BLACK.stroke_width(1))])?;
        chart.draw_series([EmptyElement::at(p)
            + Text::new(
                number[name].to_string(),
                (radius + 3, -radius - 3),
                ("sans-serif", 14),
            )])?;
    }
    let entries: Vec<(String, RGBColor, bool)> = legend_order(r.methods.keys())
        .into_iter()
        .map(|n| {
            let (c, h) = style(n);
            (format!("{}. {n}", number[n]), c, h)
        })
        .collect();
    side_legend(&right, &entries)?;
    root.present()?;
    Ok(())
}

fn error_distribution(path: &Path, r: &Results) -> Result<(), Err> {
    let root = BitMapBackend::new(path, (1300, 620)).into_drawing_area();
    let (left, right) = canvas(
        &root,
        &title(
            r,
            "absolute test error (box p25-p75, bar median, whiskers p5-p95)",
        ),
    )?;
    // Sorted by median, best first.
    let mut names: Vec<&String> = r.methods.keys().collect();
    names.sort_by(|a, b| r.methods[*a].abs_error_box[2].total_cmp(&r.methods[*b].abs_error_box[2]));
    let top = r
        .methods
        .values()
        .map(|m| m.abs_error_box[4])
        .fold(0.0, f64::max)
        * 1.1;
    let mut chart = ChartBuilder::on(&left)
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..names.len() as f64, 0.0..top.max(1e-6))?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(names.len() * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 0.26 {
                format!("{}", i + 1)
            } else {
                String::new()
            }
        })
        .x_desc("rank by median")
        .y_desc("|error| (units)")
        .draw()?;
    let mut entries = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let b = r.methods[*name].abs_error_box;
        let x = i as f64;
        let (c, h) = style(name);
        chart.draw_series([Rectangle::new(
            [(x + 0.2, b[1]), (x + 0.8, b[3])],
            c.filled(),
        )])?;
        for seg in [
            vec![(x + 0.5, b[0]), (x + 0.5, b[1])],
            vec![(x + 0.5, b[3]), (x + 0.5, b[4])],
        ] {
            chart.draw_series(LineSeries::new(seg, BLACK.stroke_width(2)))?;
        }
        // The median in a colour that shows on the box's own.
        let dark = u32::from(c.0) + u32::from(c.1) + u32::from(c.2) < 250;
        let ink = if dark { WHITE } else { BLACK };
        chart.draw_series(LineSeries::new(
            [(x + 0.2, b[2]), (x + 0.8, b[2])],
            ink.stroke_width(3),
        ))?;
        entries.push((format!("{}. {name}", i + 1), c, h));
    }
    side_legend(&right, &entries)?;
    root.present()?;
    Ok(())
}

/// Viridis (colour-blind safe, monotone in lightness) at `f` in [0, 1].
fn viridis(f: f64) -> RGBColor {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let x = f.clamp(0.0, 1.0) * 4.0;
    let i = (x.floor() as usize).min(3);
    let t = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * t).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

fn transfer_matrix(path: &Path, r: &Results) -> Result<(), Err> {
    if r.transfer_matrix.is_empty() {
        return not_run(path, "Transfer matrix");
    }
    let lines = r.config.lines();
    let n = lines.len();
    let root = BitMapBackend::new(path, (900, 700)).into_drawing_area();
    root.fill(&WHITE)?;
    let body = root.titled(
        &title(r, "pi-longnet-cnn RMSE, donor (row) to target (column)"),
        ("sans-serif", 18),
    )?;
    let (w, _) = body.dim_in_pixel();
    let (left, right) = body.split_horizontally(w.saturating_sub(130));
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
    let frac = |v: f64| if hi > lo { (v - lo) / (hi - lo) } else { 0.0 };
    let mut chart = ChartBuilder::on(&left)
        .margin(10)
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
            let y = (n - 1 - di) as f64;
            let x = ti as f64;
            let Some(s) = r.transfer_matrix.get(d).and_then(|row| row.get(t)) else {
                chart.draw_series([Rectangle::new(
                    [(x, y), (x + 1.0, y + 1.0)],
                    RGBColor(235, 235, 235).filled(),
                )])?;
                continue;
            };
            let f = frac(s.mean);
            chart.draw_series([Rectangle::new(
                [(x, y), (x + 1.0, y + 1.0)],
                viridis(f).filled(),
            )])?;
            let ink = if f > 0.6 { BLACK } else { WHITE };
            chart.draw_series([Text::new(
                format!("{:.3}", s.mean),
                (x + 0.22, y + 0.58),
                ("sans-serif", 16).into_font().color(&ink),
            )])?;
        }
    }
    // Colour bar: RMSE from low (bottom) to high (top).
    let mut bar = ChartBuilder::on(&right)
        .margin_top(20)
        .margin_bottom(50)
        .margin_right(10)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..1.0, lo..hi.max(lo + 1e-9))?;
    bar.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(6)
        .y_label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 14))
        .y_label_formatter(&|v| format!("{v:.3}"))
        .y_desc("RMSE (units)")
        .draw()?;
    let steps = 64;
    bar.draw_series((0..steps).map(|k| {
        let a = lo + (hi - lo) * k as f64 / steps as f64;
        let b = lo + (hi - lo) * (k + 1) as f64 / steps as f64;
        Rectangle::new([(0.0, a), (1.0, b)], viridis(frac(a)).filled())
    }))?;
    root.present()?;
    Ok(())
}

/// Decade bounds around positive values, so that a log axis has a labelled tick at or
/// beyond each end.
fn decades(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = v
        .filter(|x| *x > 0.0 && x.is_finite())
        .fold((f64::INFINITY, 0.0f64), |(a, b), x| (a.min(x), b.max(x)));
    (
        10f64.powf(lo.log10().floor()),
        10f64.powf(hi.log10().ceil().max(lo.log10().floor() + 1.0)),
    )
}

fn latency(path: &Path, r: &Results) -> Result<(), Err> {
    let Some(l) = &r.latency else {
        return not_run(path, "Latency (the integer engine was not measured)");
    };
    let root = BitMapBackend::new(path, (1100, 600)).into_drawing_area();
    let (left, right) = canvas(
        &root,
        "Latency per output against window: edge-size weights, one run, 2 shared cores",
    )?;
    let (ylo, yhi) = decades(l.iter().flat_map(|p| [p.float_ms * 1000.0, p.int_us]));
    let (xlo, xhi) = bounds(l.iter().map(|p| p.window as f64));
    let mut chart = ChartBuilder::on(&left)
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(80)
        .build_cartesian_2d(xlo..xhi, (ylo..yhi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("receptive field (samples)")
        .y_desc("microseconds per output (log)")
        .y_label_formatter(&|v| {
            if *v >= 1.0 {
                format!("{v:.0}")
            } else {
                format!("{v}")
            }
        })
        .draw()?;
    let float = (NETWORK, "float, whole window");
    let int = (PRODUCT, "int engine, one step");
    for (pts, (c, _)) in [
        (
            l.iter()
                .map(|p| (p.window as f64, p.float_ms * 1000.0))
                .collect::<Vec<_>>(),
            float,
        ),
        (l.iter().map(|p| (p.window as f64, p.int_us)).collect(), int),
    ] {
        chart.draw_series(LineSeries::new(pts.clone(), c.stroke_width(3)))?;
        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 5, c.filled())))?;
    }
    side_legend(
        &right,
        &[
            (float.1.to_string(), float.0, true),
            (int.1.to_string(), int.0, true),
        ],
    )?;
    root.present()?;
    Ok(())
}

fn alarm_delay(path: &Path, r: &Results) -> Result<(), Err> {
    let Some(i) = r.int_engine.as_ref().filter(|i| !i.alarm.is_empty()) else {
        return not_run(path, "Alarms (the integer engine was not measured)");
    };
    let root = BitMapBackend::new(path, (1200, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let body = root.titled(
        &title(
            r,
            "int engine alarms after an offset jump on the principal reading",
        ),
        ("sans-serif", 18),
    )?;
    let (left, right) = body.split_horizontally(600);
    let (xlo, xhi) = bounds(i.alarm.iter().map(|a| a.offset));
    let mut detected = ChartBuilder::on(&left)
        .caption("jumps detected", ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(xlo..xhi, 0.0..105.0)?;
    detected
        .configure_mesh()
        .x_desc("offset jump (principal spreads)")
        .y_desc("% of injections detected")
        .draw()?;
    let pts: Vec<(f64, f64)> = i
        .alarm
        .iter()
        .map(|a| (a.offset, 100.0 * a.detected_share))
        .collect();
    detected.draw_series(LineSeries::new(pts.clone(), PRODUCT.stroke_width(3)))?;
    detected.draw_series(pts.into_iter().map(|p| Circle::new(p, 5, PRODUCT.filled())))?;
    let delays: Vec<(f64, f64)> = i
        .alarm
        .iter()
        .filter_map(|a| a.delay_median.map(|d| (a.offset, d)))
        .collect();
    if delays.is_empty() {
        right.draw(&Text::new(
            "no jump detected: no delay to show",
            (40, 200),
            ("sans-serif", 18),
        ))?;
    } else {
        let (_, dhi) = bounds(delays.iter().map(|d| d.1).chain([0.0]));
        let mut delay = ChartBuilder::on(&right)
            .caption("delay of the detected ones", ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(xlo..xhi, 0.0..dhi)?;
        delay
            .configure_mesh()
            .x_desc("offset jump (principal spreads)")
            .y_desc("median samples to alarm")
            .draw()?;
        delay.draw_series(LineSeries::new(delays.clone(), BASELINE.stroke_width(3)))?;
        delay.draw_series(
            delays
                .into_iter()
                .map(|p| Circle::new(p, 5, BASELINE.filled())),
        )?;
    }
    root.present()?;
    Ok(())
}

/// Per method, a (mean, spread) bar per category.
type Bars = Vec<(String, Vec<(f64, f64)>)>;

/// Per method, the mean and spread of its RMSE on each of `targets`.
fn per_target(r: &Results, targets: &[String]) -> Bars {
    r.methods
        .iter()
        .map(|(n, m)| {
            (
                n.clone(),
                targets
                    .iter()
                    .map(|t| (m.per_target[t].rmse_mean, m.per_target[t].rmse_std))
                    .collect(),
            )
        })
        .collect()
}

/// The label policies, and per method the mean and spread of its RMSE under each.
fn by_policy(r: &Results) -> (Vec<String>, Bars) {
    let policies: Vec<String> = r
        .label_policies
        .values()
        .next()
        .map(|m| m.keys().cloned().collect())
        .unwrap_or_default();
    let by: Bars = r
        .label_policies
        .iter()
        .map(|(n, by)| {
            (
                n.clone(),
                policies.iter().map(|p| (by[p].mean, by[p].std)).collect(),
            )
        })
        .collect();
    (policies, by)
}

/// The label-efficiency curves with the share in percent.
fn efficiency_percent(r: &Results) -> BTreeMap<String, Vec<CurvePoint>> {
    r.label_efficiency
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
        .collect()
}

/// A robustness figure: test RMSE under a perturbation (`what`: its name in the title, the
/// x axis's label), one curve per method.
fn rmse_under(
    path: &Path,
    r: &Results,
    (what, axis): (&str, &str),
    data: &BTreeMap<String, Vec<CurvePoint>>,
) -> Result<(), Err> {
    let t = title(r, &format!("test RMSE under {what}"));
    curves(path, &t, axis, "RMSE (units)", data, 1.0)
}

/// Draws `fig` of `r` into `path`.
fn draw(fig: Figure, path: &Path, r: &Results) -> Result<(), Err> {
    let rmse = "RMSE (units)";
    match fig {
        Figure::RmsePerTarget => {
            let targets = r.config.targets.clone();
            let t = title(r, "test RMSE per target, mean ± sd over seeds");
            bars(path, &t, rmse, &targets, &per_target(r, &targets))
        }
        Figure::MaeVsSlope => mae_vs_slope(path, r),
        Figure::ErrorDistribution => error_distribution(path, r),
        Figure::LabelEfficiency => curves(
            path,
            &title(r, "test RMSE against the share of target labels"),
            "target labels (% of training rows)",
            rmse,
            &efficiency_percent(r),
            1.0,
        ),
        Figure::LabelPolicies => {
            let (policies, by) = by_policy(r);
            let t = title(r, "test RMSE per label policy, mean ± sd over seeds");
            bars(path, &t, rmse, &policies, &by)
        }
        Figure::Noise => {
            let what = ("injected noise", "injected noise sd (units)");
            rmse_under(path, r, what, &r.noise)
        }
        Figure::Sync => {
            let what = ("auxiliary delay", "auxiliary delay (samples)");
            rmse_under(path, r, what, &r.sync)
        }
        Figure::Thermal => {
            let what = ("a body temperature shift", "body temperature shift (C)");
            rmse_under(path, r, what, &r.thermal_rmse)
        }
        Figure::TransferMatrix => transfer_matrix(path, r),
        Figure::Latency => latency(path, r),
        Figure::AlarmDelay => alarm_delay(path, r),
    }
}

/// Writes every [`Figure`] into `dir`.
pub fn write_all(dir: &Path, r: &Results) -> Result<(), FileError> {
    register();
    crate::files::create_dir_all(dir)?;
    for fig in Figure::ALL {
        let path = dir.join(fig.file());
        draw(fig, &path, r).map_err(|e| FileError::Figure {
            path: path.clone(),
            message: e.to_string(),
        })?;
    }
    Ok(())
}

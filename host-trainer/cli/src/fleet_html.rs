//! `FLEET/report.html`: the fleet on one self-contained page (inline SVG figures, inline
//! style, no script and nothing fetched), for an engineer deciding which units to ship.

use std::fmt::Write as _;

use host_trainer::fleet::{Refused, ReportRow as Row};

/// HTML-escaped text.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn fmt(v: f64, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$}")
    } else {
        "–".into()
    }
}

/// Figure size and margins, pixels.
const W: f64 = 640.0;
const H: f64 = 240.0;
const LEFT: f64 = 56.0;
const BOTTOM: f64 = 28.0;

/// A dot plot of `values` (one per unit, in row order) between `lo` and `hi`, with dashed
/// reference lines at `marks`; `id` names the figure for the page and the tests.
fn dots(
    id: &str,
    title: &str,
    values: &[(String, f64)],
    lo: f64,
    hi: f64,
    marks: &[(f64, &str)],
) -> String {
    let n = values.len().max(1) as f64;
    let x = |i: usize| LEFT + (i as f64 + 0.5) * (W - LEFT - 8.0) / n;
    let y = |v: f64| {
        let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
        H - BOTTOM - t * (H - BOTTOM - 16.0)
    };
    let mut s = format!(
        "<figure id=\"{id}\"><figcaption>{}</figcaption><svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\" role=\"img\">",
        esc(title)
    );
    let _ = write!(
        s,
        "<line x1=\"{LEFT}\" y1=\"{0}\" x2=\"{1}\" y2=\"{0}\" stroke=\"#444\"/><line x1=\"{LEFT}\" y1=\"16\" x2=\"{LEFT}\" y2=\"{0}\" stroke=\"#444\"/>",
        H - BOTTOM,
        W - 8.0
    );
    for k in 0..=4 {
        let v = lo + (hi - lo) * f64::from(k) / 4.0;
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\" font-size=\"11\" text-anchor=\"end\">{}</text>",
            LEFT - 4.0,
            y(v) + 4.0,
            fmt(v, 2)
        );
    }
    for (v, label) in marks {
        let _ = write!(
            s,
            "<line x1=\"{LEFT}\" y1=\"{0}\" x2=\"{1}\" y2=\"{0}\" stroke=\"#999\" stroke-dasharray=\"4 3\"/><text x=\"{1}\" y=\"{2}\" font-size=\"10\" text-anchor=\"end\" fill=\"#666\">{3}</text>",
            y(*v),
            W - 8.0,
            y(*v) - 3.0,
            esc(label)
        );
    }
    for (i, (unit, v)) in values.iter().enumerate() {
        if v.is_finite() {
            let colour = if *v > hi || *v < lo {
                "#d55e00"
            } else {
                "#0072b2"
            };
            let _ = write!(
                s,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3.5\" fill=\"{colour}\"><title>{}: {}</title></circle>",
                x(i),
                y(*v),
                esc(unit),
                fmt(*v, 4)
            );
        }
    }
    s += "</svg></figure>\n";
    s
}

/// Horizontal bars: how many units ship each model.
fn bars(id: &str, title: &str, counts: &[(String, usize)]) -> String {
    let max = counts.iter().map(|c| c.1).max().unwrap_or(1).max(1) as f64;
    let h = 22.0 * counts.len() as f64 + 12.0;
    let mut s = format!(
        "<figure id=\"{id}\"><figcaption>{}</figcaption><svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{h}\" viewBox=\"0 0 {W} {h}\" role=\"img\">",
        esc(title)
    );
    for (k, (name, n)) in counts.iter().enumerate() {
        let y = 6.0 + 22.0 * k as f64;
        let w = (*n as f64 / max) * (W - 260.0);
        let _ = write!(
            s,
            "<text x=\"190\" y=\"{}\" font-size=\"12\" text-anchor=\"end\">{}</text><rect x=\"200\" y=\"{y}\" width=\"{w:.1}\" height=\"16\" fill=\"#009e73\"/><text x=\"{}\" y=\"{}\" font-size=\"12\">{n}</text>",
            y + 12.0,
            esc(name),
            206.0 + w,
            y + 12.0
        );
    }
    s += "</svg></figure>\n";
    s
}

/// The page: the summary, the figures, the units that need a look, then every unit.
pub fn page(fleet_name: &str, rows: &[Row], refused: &[Refused], summary: &str) -> String {
    let ok: Vec<&Row> = rows.iter().filter(|r| r.status == "ok").collect();
    let ratios: Vec<(String, f64)> = ok
        .iter()
        .map(|r| (r.unit.clone(), r.ratio_to_best_classical))
        .collect();
    let coverage: Vec<(String, f64)> = ok.iter().map(|r| (r.unit.clone(), r.coverage)).collect();
    let mut ships: Vec<(String, usize)> = Vec::new();
    for r in &ok {
        match ships.iter_mut().find(|(n, _)| *n == r.ships) {
            Some(e) => e.1 += 1,
            None => ships.push((r.ships.clone(), 1)),
        }
    }
    ships.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let finite = || ratios.iter().map(|r| r.1).filter(|v| v.is_finite());
    let hi = finite().fold(1.1_f64, f64::max).min(3.0);
    let lo = finite().fold(0.95_f64, f64::min).max(0.0) - 0.05;
    let mut s = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>Fleet report</title><style>\
         body{font-family:sans-serif;margin:2em;max-width:60em}table{border-collapse:collapse;font-size:13px}\
         td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}td:first-child,th:first-child{text-align:left}\
         .bad{background:#fde0d0}figure{margin:1em 0}figcaption{font-weight:bold}</style></head><body>\n",
    );
    let _ = writeln!(
        s,
        "<h1>Fleet {}</h1><p>{}</p>",
        esc(fleet_name),
        esc(summary)
    );
    s += &dots(
        "ratio",
        "Shipped test RMSE over the best classical correction's, per unit",
        &ratios,
        lo,
        hi,
        &[(1.0, "1.00"), (1.02, "1.02")],
    );
    s += &bars("ships", "What the units ship", &ships);
    s += &dots(
        "coverage",
        "Test coverage of the 90 % interval, per unit",
        &coverage,
        0.5,
        1.0,
        &[(0.85, "85 %"), (0.95, "95 %")],
    );
    let attention: Vec<&Row> = rows
        .iter()
        .filter(|r| r.status != "ok" || r.ratio_to_best_classical > 1.02 || !r.message.is_empty())
        .collect();
    let _ = writeln!(
        s,
        "<h2 id=\"attention\">Units to look at ({})</h2>",
        attention.len() + refused.len()
    );
    s += "<table><tr><th>unit</th><th>status</th><th>stage</th><th style=\"text-align:left\">why</th></tr>\n";
    for r in refused {
        let _ = writeln!(
            s,
            "<tr class=\"bad\"><td>{}</td><td>refused</td><td>plan</td><td style=\"text-align:left\">{}</td></tr>",
            esc(&r.path.display().to_string()),
            esc(&r.message)
        );
    }
    for r in &attention {
        let _ = writeln!(
            s,
            "<tr class=\"bad\"><td><a href=\"units/{0}/\">{0}</a></td><td>{1}</td><td>{2}</td><td style=\"text-align:left\">{3}</td></tr>",
            esc(&r.unit),
            esc(&r.status),
            esc(&r.stage),
            esc(&if r.ratio_to_best_classical > 1.02 {
                format!(
                    "{} x the best classical correction's test RMSE. {}",
                    fmt(r.ratio_to_best_classical, 3),
                    r.message
                )
            } else {
                r.message.clone()
            })
        );
    }
    s += "</table>\n<h2 id=\"units\">Every unit</h2><table><tr><th>unit</th><th>status</th><th>ships</th><th>test RMSE</th><th>best classical</th><th>uncorrected</th><th>ratio</th><th>coverage</th><th>blob bytes</th><th>int/float</th><th>alarms</th><th>seconds</th></tr>\n";
    for r in rows {
        let _ = writeln!(
            s,
            "<tr{}><td><a href=\"units/{1}/\">{1}</a></td><td>{2}</td><td>{3}</td><td>{4}</td><td>{5}</td><td>{6}</td><td>{7}</td><td>{8}</td><td>{9}</td><td>{10}</td><td>{11}</td><td>{12}</td></tr>",
            if r.status == "ok" && r.ratio_to_best_classical <= 1.02 {
                ""
            } else {
                " class=\"bad\""
            },
            esc(&r.unit),
            esc(&r.status),
            esc(&r.ships),
            fmt(r.test_rmse, 4),
            fmt(r.best_classical_rmse, 4),
            fmt(r.uncorrected_rmse, 4),
            fmt(r.ratio_to_best_classical, 3),
            fmt(100.0 * r.coverage, 1),
            r.blob_bytes,
            fmt(r.int_float_ratio, 4),
            r.test_alarms,
            fmt(r.seconds, 1)
        );
    }
    s += "</table></body></html>\n";
    s
}

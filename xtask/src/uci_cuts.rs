//! Short cuts of the real UCI record (`tests/data/air-quality-uci`), as users bring short
//! co-location records: daily means and windows of hourly rows. Shared, as one file, by
//! `cargo xtask bench-short` and the CLI's short-record test (`#[path]`), so that the
//! benchmark measures the cuts the test checks.

use std::collections::BTreeMap;

/// The record's missing-value sentinel.
const MISSING: f64 = -200.0;

/// The UCI file `text` as daily means: a day is kept where each column of `inputs` (indices
/// counted after the two time columns) has at least `min_hours` valid hours; every column's
/// value is the mean of its valid hours (the sentinel where there are fewer).
pub fn daily(text: &str, inputs: &[usize], min_hours: usize) -> String {
    let mut lines = text.lines();
    let header = lines.next().unwrap_or_default().to_string();
    let mut days: BTreeMap<(u32, u32, u32), Vec<Vec<f64>>> = BTreeMap::new();
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        let date: Vec<u32> = cells[0].split('/').filter_map(|v| v.parse().ok()).collect();
        if date.len() != 3 || cells.len() < 3 {
            continue;
        }
        let values = cells[2..].iter().map(|c| c.parse().unwrap_or(MISSING));
        days.entry((date[2], date[1], date[0]))
            .or_default()
            .push(values.collect());
    }
    let columns = header.split(',').count().saturating_sub(2);
    let mut out = header + "\n";
    for ((y, m, d), hours) in days {
        let mean = |j: usize| {
            let v: Vec<f64> = hours
                .iter()
                .filter_map(|h| h.get(j).copied())
                .filter(|&x| x != MISSING)
                .collect();
            (v.len() >= min_hours).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        let means: Vec<Option<f64>> = (0..columns).map(mean).collect();
        if inputs.iter().any(|&j| means[j].is_none()) {
            continue;
        }
        let cells: Vec<String> = means
            .iter()
            .map(|v| v.map_or("-200".to_string(), |x| format!("{x:.4}")))
            .collect();
        out += &format!("{d}/{m:02}/{y},0:00:00,{}\n", cells.join(","));
    }
    out
}

/// `count` data rows of the file `text` from data row `start`, with its header.
pub fn rows(text: &str, start: usize, count: usize) -> String {
    let mut lines = text.lines();
    let mut out = format!("{}\n", lines.next().unwrap_or_default());
    for line in lines.skip(start).take(count) {
        out += line;
        out.push('\n');
    }
    out
}

//! `compare`: source-only against PI-LongNet-CNN on every target of a simulated benchmark,
//! same seed, same labels, same preset; a table of test-part metrics per target and their
//! mean. Each (target, method) is its own run folder under `OUT/runs/`, so an interrupted
//! comparison resumes where it stopped and a finished cell is never recomputed.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use crate::data::Schema;
use crate::metrics::Report;
use crate::pipeline::{self, PipelineError, TrainRequest};
use crate::run::{RunDir, write_json};
use crate::train::{Method, Progress, TrainSettings};

/// One (target, method) result.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Cell {
    /// Target line.
    pub target: String,
    /// Method name.
    pub method: String,
    /// Test-part metrics.
    pub report: Report,
    /// Training wall time of this run, seconds (0 when it was already finished).
    pub train_s: f64,
}

/// The methods `calib compare` sets side by side.
pub const COMPARED: [Method; 2] = [Method::SourceOnly, Method::PiLongnetCnn];

/// Trains and evaluates every (target, method) and writes `OUT/compare.json` and
/// `OUT/compare.md`. `make_progress` gives the progress reporter of each run.
pub fn compare(
    data: &Path,
    targets: &[String],
    methods: &[Method],
    base: &TrainSettings,
    out: &Path,
    make_progress: &dyn Fn(&Path, &str) -> Box<dyn Progress>,
) -> Result<Vec<Cell>, PipelineError> {
    let mut cells = Vec::new();
    for target in targets {
        for &method in methods {
            let run = out.join("runs").join(format!("{target}-{}", method.name()));
            let dir = RunDir(run.clone());
            let started = Instant::now();
            let label = format!("{target} {}: ", method.name());
            let progress = make_progress(&dir.log(), &label);
            if dir.info().exists() {
                pipeline::run_training(None, Some(&run), None, progress.as_ref())?;
            } else {
                let mut settings = base.clone();
                settings.method = method;
                let request = TrainRequest {
                    source: pipeline::resolve_line(Some(data), "S")?,
                    target: pipeline::resolve_line(Some(data), target)?,
                    schema: Schema::simulator(),
                    settings,
                    out: run.clone(),
                    preset_reason: None,
                    more_sources: Vec::new(),
                    force: false,
                };
                pipeline::run_training(Some(&request), None, None, progress.as_ref())?;
            }
            drop(progress);
            let train_s = started.elapsed().as_secs_f64();
            let report = pipeline::evaluate(&dir, &run.join("eval"))?;
            cells.push(Cell {
                target: target.clone(),
                method: method.name().to_string(),
                report: report.metrics,
                train_s,
            });
        }
    }
    write_json(&out.join("compare.json"), &cells)?;
    let md = markdown(&cells, base);
    crate::files::write_atomic(&out.join("compare.md"), |w| {
        std::io::Write::write_all(w, md.as_bytes())
    })
    .map_err(crate::files::FileError::io(out.join("compare.md")))
    .map_err(crate::run::RunError::from)?;
    Ok(cells)
}

/// The comparison as a Markdown table, with the mean over targets per method.
pub fn markdown(cells: &[Cell], base: &TrainSettings) -> String {
    let mut s = format!(
        "Preset `{}`, labels: {} ({}), seed {}; test part of each target.\n\n| target | method | RMSE | MAE | slope error | violation rate | train s |\n|---|---|---|---|---|---|---|\n",
        base.preset.name(),
        base.labels.describe(),
        base.label_policy.name(),
        base.seed
    );
    for c in cells {
        s.push_str(&format!(
            "| {} | {} | {:.4} | {:.4} | {:.4} | {:.2} % | {:.0} |\n",
            c.target,
            c.method,
            c.report.rmse,
            c.report.mae,
            c.report.slope_error,
            100.0 * c.report.violation_rate,
            c.train_s
        ));
    }
    let mut by_method: BTreeMap<&str, Vec<&Report>> = BTreeMap::new();
    for c in cells {
        by_method
            .entry(c.method.as_str())
            .or_default()
            .push(&c.report);
    }
    let mean =
        |v: &[&Report], f: fn(&Report) -> f64| v.iter().map(|r| f(r)).sum::<f64>() / v.len() as f64;
    for (m, v) in &by_method {
        s.push_str(&format!(
            "| **mean** | {m} | {:.4} | {:.4} | {:.4} | {:.2} % | |\n",
            mean(v, |r| r.rmse),
            mean(v, |r| r.mae),
            mean(v, |r| r.slope_error),
            100.0 * mean(v, |r| r.violation_rate)
        ));
    }
    if let (Some(so), Some(pi)) = (
        by_method.get("source-only"),
        by_method.get("pi-longnet-cnn"),
    ) {
        let ratio = mean(pi, |r| r.rmse) / mean(so, |r| r.rmse);
        s.push_str(&format!(
            "\nMean RMSE ratio PI-LongNet-CNN / source-only: **{ratio:.3}** (goal at most 0.69; the paper reports 0.686).\n"
        ));
    }
    s
}

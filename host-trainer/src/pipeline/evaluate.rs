//! Scoring a finished run on its target's test part: predictions, metrics beside every
//! classical correction, the interval's coverage, `report.json` and the figures.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

use super::PipelineError;
use super::bases::masks;
use super::lines::load_pair;
use super::model::load_model;
use super::values::{CandidateInputs, Sensitivity, candidate_values, shipped_values};
use crate::data::{self, NormStats, Series};
use crate::metrics::TestPredictions;
use crate::metrics::{self, Report};
use crate::model::PiLongNet;
use crate::run::{RunDir, RunError, RunInfo, read_json, write_json};
use crate::select::{self, Selection};
use crate::train::batch::Prepared;

/// A finished run loaded once, the context every command that uses one works from (evaluate,
/// predict, and the export tools' `LoadedRun` around it): its folder, description, what it
/// ships, normalisation, network and compute device.
pub struct Loaded {
    /// The run folder.
    pub dir: RunDir,
    /// `run.json`.
    pub info: RunInfo,
    /// What it ships.
    pub selection: Selection,
    /// Input normalisation.
    pub norm: NormStats,
    /// The network.
    pub model: PiLongNet,
    /// Compute device.
    pub device: burn::tensor::Device,
}

impl Loaded {
    /// The network as [`shipped_values`] runs it.
    pub fn trained(&self) -> super::Trained<'_> {
        super::Trained {
            info: &self.info,
            model: &self.model,
            norm: &self.norm,
            device: &self.device,
        }
    }
}

/// Loads a finished run.
pub fn load_run(dir: &RunDir) -> Result<Loaded, PipelineError> {
    let info = dir.load_finished()?;
    let norm = dir.load_norm()?;
    let device = info.settings.backend.device();
    let model = load_model(dir, &info, &device)?;
    let selection = info
        .selection
        .clone()
        .ok_or_else(|| RunError::NoSelection(dir.info()))?;
    Ok(Loaded {
        dir: dir.clone(),
        info,
        selection,
        norm,
        model,
        device,
    })
}

/// Predicts the target's test part of a finished run with what it ships.
pub fn predict_test(dir: &RunDir) -> Result<(RunInfo, TestPredictions), PipelineError> {
    let run = load_run(dir)?;
    let info = &run.info;
    let t = data::read_series(&info.target.path, &info.target.schema)?;
    let prep = Prepared::new(&info.target.name, &t, &run.norm, &info.strata);
    let p = test_predictions(&run, &t, &prep);
    Ok((run.info, p))
}

/// What a loaded run ships on the referenced rows of its target `t`'s test part.
pub(super) fn test_predictions(run: &Loaded, t: &Series, prep: &Prepared) -> TestPredictions {
    let test = prep.split.test.clone();
    let (values, sens) = shipped_values(
        run.trained(),
        &run.selection.shipped,
        (t, prep),
        test.clone(),
        Sensitivity::Probe,
    );
    let mut out = TestPredictions {
        pred: Vec::new(),
        reference: Vec::new(),
        regime: Vec::new(),
        sensitivity: Vec::new(),
        time_s: Vec::new(),
    };
    for (i, row) in test.enumerate() {
        if let Some(r) = t.reference[row] {
            out.pred.push(values[i]);
            out.reference.push(f64::from(r));
            out.regime.push(t.strata.name_at(row).to_string());
            out.sensitivity.push(sens[i]);
            out.time_s.push(t.time_s[row]);
        }
    }
    out
}

/// The metrics of test predictions.
pub(super) fn report_of(p: &TestPredictions) -> Report {
    let regimes: Vec<&str> = p.regime.iter().map(String::as_str).collect();
    metrics::report(&p.pred, &p.reference, &regimes, &p.sensitivity)
}

/// A finished run's test-part predictions and their metrics.
pub fn test_report(dir: &RunDir) -> Result<(TestPredictions, Report), PipelineError> {
    let (_, p) = predict_test(dir)?;
    let report = report_of(&p);
    Ok((p, report))
}

/// One candidate's figures in `report.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// RMSE on the target's referenced test rows.
    #[serde(deserialize_with = "crate::stats::nan_as_null::one")]
    pub rmse: f64,
    /// Mean out-of-fold RMSE over its cross-validation folds (what `auto` chose by).
    #[serde(deserialize_with = "crate::stats::nan_as_null::one")]
    pub validation_rmse: f64,
}

/// Measured coverage of the shipped model's prediction interval.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IntervalReport {
    /// Nominal coverage.
    pub nominal: f64,
    /// Share of referenced test rows inside their interval (NaN without any).
    #[serde(deserialize_with = "crate::stats::nan_as_null::one")]
    pub coverage: f64,
    /// Mean full width of the interval on those rows (NaN without any).
    #[serde(deserialize_with = "crate::stats::nan_as_null::one")]
    pub mean_width: f64,
}

/// Referenced rows per part of the target, and labels used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReferencedRows {
    /// Referenced rows of the training part.
    pub train: usize,
    /// Of these, labels the run used.
    pub labels: usize,
    /// Referenced rows of the validation part.
    pub validation: usize,
    /// Referenced rows of the test part.
    pub test: usize,
}

/// `report.json`: the shipped model's metrics beside every candidate's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// The shipped model's test metrics (`rmse` etc.).
    #[serde(flatten)]
    pub metrics: Report,
    /// The shipped candidate.
    pub chosen: String,
    /// Why it was chosen.
    pub reason: String,
    /// Every candidate with its cross-validation folds and test RMSE.
    #[serde(default)]
    pub candidates: Vec<select::Candidate>,
    /// The classical corrections, by name (see [`crate::classical`]).
    pub baselines: BTreeMap<String, Scores>,
    /// The network's own figures (under `auto`: on top of its classical base, weight 1).
    pub neural: Scores,
    /// Under `auto`, the network's correction shrunk by the weight that scores best on
    /// validation.
    pub neural_shrunk: Option<Scores>,
    /// The prediction interval's measured test coverage.
    pub interval: IntervalReport,
    /// Referenced rows and labels.
    pub referenced: ReferencedRows,
    /// What the reader should know: few rows, a shipped model beaten on test.
    pub warnings: Vec<String>,
    /// The unit of every figure in engineering units (the schema's `[quantity] unit`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
}

/// Nominal coverage of the intervals `evaluate` measures.
pub const DEFAULT_COVERAGE: f64 = 0.9;

/// The interval's measured coverage on a run's test predictions.
pub fn interval_report(sel: &Selection, p: &TestPredictions, coverage: f64) -> IntervalReport {
    let (mut inside, mut width) = (0usize, 0.0);
    for i in 0..p.pred.len() {
        let h = sel.interval.half_width(&p.regime[i], coverage);
        inside += usize::from((p.pred[i] - p.reference[i]).abs() <= h);
        width += 2.0 * h;
    }
    let n = p.pred.len() as f64;
    IntervalReport {
        nominal: coverage,
        coverage: inside as f64 / n,
        mean_width: width / n,
    }
}

/// How far (a share: 0.05 is 5 points) the measured coverage may stray from nominal before
/// `evaluate` warns.
pub const COVERAGE_TOLERANCE: f64 = 0.05;

/// A warning when the interval's measured coverage strays more than [`COVERAGE_TOLERANCE`]
/// from nominal.
pub fn coverage_warning(r: &IntervalReport) -> Option<String> {
    let off = r.coverage - r.nominal;
    (off.abs() > COVERAGE_TOLERANCE).then(|| {
        format!(
            "the {:.0} % interval covers {:.1} % of the test rows ({}): {}",
            100.0 * r.nominal,
            100.0 * r.coverage,
            if off < 0.0 { "below nominal" } else { "above nominal" },
            if off < 0.0 {
                "the test part differs from the rows before it (drift, new operating points); take a reference point"
            } else {
                "the interval is wider than it needs to be on this part"
            }
        )
    })
}

/// Scores a finished run on the target's test part, beside every classical correction on
/// the same rows and labels, and writes `report.json` and the PNG figures (see
/// [`crate::plots`]) into `out`.
pub fn evaluate(dir: &RunDir, out: &Path) -> Result<EvalReport, PipelineError> {
    let run = load_run(dir)?;
    let info = &run.info;
    let (s, t, strata) = load_pair(&info.source, &info.more_sources, &info.target)?;
    let (train_labels, _) = masks(&t, &info.settings)?;
    let prep = Prepared::new(&info.target.name, &t, &run.norm, &strata);
    let c = candidate_values(&CandidateInputs {
        info,
        model: &run.model,
        lines: (&s, &t),
        prep: &prep,
        norm: &run.norm,
        train_labels: &train_labels,
        device: &run.device,
    });
    // The run, its data and its model are loaded once, above, for every figure.
    let p = test_predictions(&run, &t, &prep);
    let metrics = report_of(&p);
    let sel = &run.selection;
    let scores_of = |name: &str| {
        sel.candidates
            .iter()
            .find(|c| c.name == name)
            .map(|c| Scores {
                rmse: c.test_rmse,
                validation_rmse: c.validation_rmse,
            })
    };
    let baselines: BTreeMap<String, Scores> = c
        .fits
        .iter()
        .filter_map(|f| Some((f.name.clone(), scores_of(&f.name)?)))
        .collect();
    let nan = Scores {
        rmse: f64::NAN,
        validation_rmse: f64::NAN,
    };
    let neural = scores_of(select::NEURAL).unwrap_or(nan);
    let neural_shrunk = scores_of(select::SHRUNK);
    let mut warnings = crate::run::few_reference_warnings(info.referenced);
    let mut others: Vec<(&str, f64)> = baselines
        .iter()
        .map(|(k, v)| (k.as_str(), v.rmse))
        .collect();
    others.push((select::NEURAL, neural.rmse));
    if let Some((name, best)) = others
        .iter()
        .filter(|(name, _)| *name != sel.chosen)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        && *best < metrics.rmse
    {
        warnings.push(format!(
            "the shipped model ({}) has test RMSE {:.4}, worse than {name} ({best:.4}) on the same rows",
            sel.chosen, metrics.rmse
        ));
    }
    if p.pred.is_empty() {
        warnings.push(
            "the test part has no referenced rows: no test figures (null in report.json) and no plots; give a record with references after the validation part".into(),
        );
    }
    let interval = interval_report(sel, &p, DEFAULT_COVERAGE);
    if let Some(w) = coverage_warning(&interval) {
        warnings.push(w);
    }
    let report = EvalReport {
        metrics,
        chosen: sel.chosen.clone(),
        reason: sel.reason.clone(),
        candidates: sel.candidates.clone(),
        baselines,
        neural,
        neural_shrunk,
        interval,
        referenced: ReferencedRows {
            train: info.referenced[0],
            labels: info.labels[0],
            validation: info.referenced[1],
            test: info.referenced[2],
        },
        warnings,
        unit: info.target.schema.quantity.unit.clone(),
    };
    crate::files::create_dir_all(out).map_err(RunError::from)?;
    write_json(&out.join("report.json"), &report)?;
    let rows = out.join("candidates.csv");
    c.write_rows(&t, &rows)
        .map_err(|e| RunError::from(crate::files::FileError::io(&rows)(e)))?;
    // The best classical correction by validation, drawn beside the product unless shipped.
    let cv = |name: &str| scores_of(name).map_or(f64::NAN, |s| s.validation_rmse);
    let best = c
        .fits
        .iter()
        .zip(&c.classical)
        .filter(|(f, _)| f.name != report.chosen && cv(&f.name).is_finite())
        .min_by(|a, b| cv(&a.0.name).total_cmp(&cv(&b.0.name)));
    // A target file called `target.csv` is "the target", not "target target".
    let target = match info.target.name.as_str() {
        "target" => "the target".to_string(),
        name => format!("target {name}"),
    };
    let cx = crate::plots::FigureContext {
        title: format!(
            "run {} · ships {} · {target}",
            dir.0
                .file_name()
                .map_or(String::new(), |n| n.to_string_lossy().into_owned()),
            report.chosen,
        ),
        baseline: best.map(|(f, v)| (f.name.as_str(), v[1].as_slice())),
        unit: info.target.schema.quantity.unit_label(),
    };
    crate::plots::write_all(out, &p, &report.metrics, &cx).map_err(RunError::from)?;
    Ok(report)
}

/// Reads a report written by [`evaluate`].
pub fn read_report(path: &Path) -> Result<EvalReport, PipelineError> {
    Ok(read_json(path)?)
}

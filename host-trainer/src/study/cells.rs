//! One cell of the study: a (method, donor, target, seed, label share, label policy) run,
//! trained through the same pipeline as `train`, scored on the target's test part, and
//! stored as one JSON file.

use serde::{Deserialize, Serialize};

use super::{MAIN_FRACTION, StudyConfig, StudyDir, StudyProgress, int_engine, perturb};
use crate::data::{LabelPolicy, Schema};
use crate::metrics::Report;
use crate::model::Backbone;
use crate::pipeline::{self, PipelineError, TrainRequest};
use crate::run::{RunDir, write_json};
use crate::train::{Method, Progress, Stage, TrainSettings};

/// What a cell trains.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellSpec {
    /// Method.
    pub method: Method,
    /// Line the model learns from with dense labels.
    pub donor: String,
    /// Line it is transferred to.
    pub target: String,
    /// Seed.
    pub seed: u64,
    /// Share of the target's rows with a label.
    pub fraction: f64,
    /// How the labels are spread.
    pub policy: LabelPolicy,
}

impl CellSpec {
    /// File name of the cell.
    pub fn key(&self) -> String {
        format!(
            "{}.{}-{}.seed{}.labels{:.0}.{}",
            self.method.name(),
            self.donor,
            self.target,
            self.seed,
            self.fraction * 1000.0,
            self.policy.name()
        )
    }

    /// The shared phase-1 model the cell uses: (donor, backbone, seed); None without phase 1.
    pub fn pretrain_group(&self) -> Option<(String, Backbone, u64)> {
        let r = self.method.recipe();
        r.pretrain
            .then(|| (self.donor.clone(), r.backbone, self.seed))
    }

    /// True for the main protocol (source donor, 8 % random-stratified labels).
    pub fn is_main(&self, config: &StudyConfig) -> bool {
        self.donor == config.source
            && self.fraction == MAIN_FRACTION
            && self.policy == LabelPolicy::RandomStratified
    }
}

/// A finished cell.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CellResult {
    /// What was trained.
    pub spec: CellSpec,
    /// Test-part metrics.
    pub report: Report,
    /// Quantiles 0, 0.02, .., 1 of the absolute test error, units.
    pub abs_error_quantiles: Vec<f64>,
    /// Scores under test-time perturbations (robustness methods, main protocol).
    pub robustness: Option<perturb::Robustness>,
    /// The int engine's comparison and alarm sweep (the product's method, main protocol).
    pub int_engine: Option<int_engine::Verified>,
    /// Wall seconds of training and scoring (0 parts when already finished).
    pub seconds: f64,
    /// What the run ships (`auto`: a classical correction, or the network on top of one).
    #[serde(default)]
    pub chosen: Option<String>,
    /// Test coverage of the shipped model's 90 % interval.
    #[serde(default)]
    pub interval_coverage: Option<f64>,
}

/// Training progress of a cell: silent, stops on Ctrl-C through the study.
struct Quiet<'a>(&'a dyn StudyProgress);

impl Progress for Quiet<'_> {
    fn stage(&self, _: usize, _: usize, _: Stage, _: usize, _: usize) {}
    fn step(&self, _: f32) {}
    fn should_stop(&self) -> bool {
        self.0.should_stop()
    }
}

/// Trains (or resumes) and scores one cell; Ok(None) when it was interrupted.
pub fn run_cell(
    data: &std::path::Path,
    config: &StudyConfig,
    dir: &StudyDir,
    spec: &CellSpec,
    progress: &dyn StudyProgress,
    edge: Option<&dyn int_engine::EdgeMeasure>,
) -> Result<Option<CellResult>, PipelineError> {
    let started = std::time::Instant::now();
    let key = spec.key();
    let run = dir.run(&key);
    let run_dir = RunDir(run.clone());
    let cache = dir.pretrain();
    let quiet = Quiet(progress);
    let trained = if run_dir.info().exists() {
        pipeline::run_training(None, Some(&run), Some(&cache), &quiet)
    } else {
        let mut settings = TrainSettings::for_preset(config.preset, spec.method);
        settings.seed = spec.seed;
        settings.labels = spec.fraction.into();
        settings.label_policy = spec.policy;
        settings.steps = config.steps;
        let request = TrainRequest {
            source: pipeline::resolve_line(Some(data), &spec.donor)?,
            target: pipeline::resolve_line(Some(data), &spec.target)?,
            schema: Schema::simulator(),
            settings,
            out: run.clone(),
            preset_reason: None,
            more_sources: Vec::new(),
            force: false,
        };
        pipeline::run_training(Some(&request), None, Some(&cache), &quiet)
    };
    match trained {
        Err(PipelineError::Train(crate::train::TrainError::Interrupted { .. })) => {
            return Ok(None);
        }
        other => other?,
    };
    let (p, report) = pipeline::test_report(&run_dir)?;
    let selection = run_dir.load_finished()?.selection;
    let interval_coverage = selection
        .as_ref()
        .map(|s| pipeline::interval_report(s, &p, pipeline::DEFAULT_COVERAGE).coverage);
    let abs: Vec<f64> = p
        .pred
        .iter()
        .zip(&p.reference)
        .map(|(a, b)| (a - b).abs())
        .collect();
    let abs_error_quantiles = (0..=50)
        .map(|i| crate::stats::quantile(&abs, f64::from(i) / 50.0))
        .collect();
    let main = spec.is_main(config);
    let robustness = if main && config.robustness_methods.contains(&spec.method) {
        Some(perturb::robustness(&run_dir, config, spec.seed)?)
    } else {
        None
    };
    let int_engine = if main && spec.method == Method::PiLongnetCnn {
        int_engine::verify(edge, &run, &dir.0.join("int").join(format!("{key}.blob")))
    } else {
        None
    };
    let result = CellResult {
        spec: spec.clone(),
        report,
        abs_error_quantiles,
        robustness,
        int_engine,
        seconds: started.elapsed().as_secs_f64(),
        chosen: selection.map(|s| s.chosen),
        interval_coverage,
    };
    write_json(&dir.cell(&key), &result)?;
    Ok(Some(result))
}

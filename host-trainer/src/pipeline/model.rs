//! A finished run's float model: loaded, and fine-tuned under constraints (the export
//! tool's pruning masks).

use super::PipelineError;
use super::bases::masks;
use super::bases::training_pair;
use super::lines::load_pair;
use crate::data::{NormStats, Series};
use crate::files::FileError;
use crate::model::SensorId;
use crate::model::{ModelConfig, PiLongNet};
use crate::run::{Eta, Etas};
use crate::run::{RunDir, RunError, RunInfo};
use crate::train::TrainData;
use crate::train::batch::Prepared;

/// Calls `f` with a finished run's own training data and labels, as its network was trained.
fn with_training_data<T>(
    run: &super::Loaded,
    f: impl FnOnce(&TrainData<'_>) -> T,
) -> Result<T, PipelineError> {
    let (info, norm) = (&run.info, &run.norm);
    let (s, t, strata) = load_pair(&info.source, &info.more_sources, &info.target)?;
    let (train_labels, val_labels) = masks(&t, &info.settings)?;
    let (source, target) = prepare_pair(info, &s, &t, norm, &strata);
    Ok(f(&TrainData {
        source: &source,
        target: &target,
        train_labels: &train_labels,
        val_labels: &val_labels,
        pretrain_cache: None,
    }))
}

/// [`crate::train::fine_tune`] of a finished run's model on the run's own data, labels and
/// chosen weights: `constrain` is applied to the model after every step (pruning masks).
pub fn fine_tune_run(
    run: &super::Loaded,
    steps: usize,
    constrain: &dyn Fn(PiLongNet) -> PiLongNet,
) -> Result<(PiLongNet, f64), PipelineError> {
    let info = &run.info;
    let lambdas = info
        .lambdas
        .unwrap_or((info.settings.grid_align[0], info.settings.grid_physics[0]));
    with_training_data(run, |data| {
        crate::train::fine_tune(
            &info.settings,
            &info.model,
            data,
            run.model.clone(),
            lambdas,
            steps,
            constrain,
        )
    })
}

/// [`crate::train::distill`] of a finished run's model into a `student` of the same
/// architecture, on the run's own data and labels.
pub fn distill_run(
    run: &super::Loaded,
    student: &ModelConfig,
    recipe: crate::train::Recipe,
) -> Result<(PiLongNet, f64), PipelineError> {
    with_training_data(run, |data| {
        crate::train::distill(&run.info.settings, data, &run.model, student, recipe)
    })
}

/// Source and target of a run as its network trains on them (see [`training_pair`]),
/// normalised.
pub(super) fn prepare_pair(
    info: &RunInfo,
    s: &Series,
    t: &Series,
    norm: &NormStats,
    strata: &[String],
) -> (Prepared, Prepared) {
    let (s, t) = training_pair(info, s, t);
    (
        Prepared::new(&info.source.name, &s, norm, strata),
        Prepared::new(&info.target.name, &t, norm, strata),
    )
}

/// Loads a finished run's model.
pub fn load_model(
    dir: &RunDir,
    info: &RunInfo,
    device: &burn::tensor::Device,
) -> Result<PiLongNet, PipelineError> {
    let record = burn::store::ModuleRecord::load(dir.model())
        .map_err(FileError::record(dir.model()))
        .map_err(RunError::from)?;
    let model = burn::module::Module::try_load_record(PiLongNet::new(&info.model, device), record)
        .map_err(FileError::record(dir.model()))
        .map_err(RunError::from)?;
    Ok(model)
}

/// Device correction vectors of a model, source and target.
pub fn eta_of(model: &PiLongNet) -> Etas {
    let cfg = &model.config;
    let v = |t: burn::tensor::Tensor<1>| t.into_data().try_to_vec::<f32>().unwrap_or_default();
    let alpha = v(model.eta.alpha.val());
    let beta = v(model.eta.beta.val());
    let tau = v(model.eta.tau(cfg.tau_min_s, cfg.tau_max_s));
    let kappa = v(model.eta.kappa.val());
    let of = |SensorId(d): SensorId| Eta {
        alpha: f64::from(alpha[d]),
        beta: f64::from(beta[d]),
        tau_s: f64::from(tau[d]),
        kappa: f64::from(kappa[d]),
    };
    Etas {
        source: of(SensorId::SOURCE),
        target: of(SensorId::TARGET),
    }
}

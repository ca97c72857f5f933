//! Physics-informed transfer training (docs/design.md 4.2): phase 1 source pre-training,
//! phase 2 mixed adaptation (source, labelled target and the unlabelled target positions of
//! the same chunks), phase 3 device-specific tuning of gain, offset, residual head, tau and
//! kappa with everything else frozen. Phases 2 and 3 run once per cell of a small grid of
//! (lambda_a, lambda_p); the cell with the best target validation score wins.
//!
//! Validation score (early stopping and the grid): RMSE on the labelled target validation
//! rows (normalised units) plus `violation_weight` times the share of validation rows whose
//! prediction falls when the principal reading rises.
//!
//! This file runs the stages (start, resume, checkpoint, the phase-1 cache); [`settings`]
//! holds what determines a run, `objective` the loss of each stage, `validate` the score,
//! [`cross_fit`] each validation fold's values from a pass it did not choose, `cache` the
//! shared phase-1 models, `fine_tune` training under the export tool's masks.

pub mod batch;
mod cache;
pub mod checkpoint;
pub mod correction;
pub mod cross_fit;
mod distill;
mod fine_tune;
mod objective;
pub mod predict;
pub mod recipe;
pub mod settings;
mod validate;

use burn::grad_clipping::GradientClipping;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

use crate::files::FileError;
use crate::model::{ModelConfig, PiLongNet, SensorId};
use batch::{Batch, Prepared, make_batch, sample_starts};
pub use cache::pretrain_key;
use cache::{cached_scores, store_stage};
use checkpoint::{Checkpoint, Content, Generation, State, names};
use correction::Correction;
pub use distill::{Recipe, distill};
pub use fine_tune::fine_tune;
use predict::predict;
use recipe::CorrectionKind;
pub use recipe::Method;
pub use settings::{AUTO_TINY_STEPS, Stage, TrainSettings};

/// Why training stopped without a model.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Stopped on request (Ctrl-C); the checkpoint is saved.
    #[error("interrupted at stage {}, step {step}; the checkpoint is saved", .stage + 1)]
    Interrupted {
        /// Stage index (from 0).
        stage: usize,
        /// Next step.
        step: usize,
    },
    /// Writing or reading the checkpoint failed.
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] FileError),
    /// The method's recipe has no stage of its final phase (a recipe bug, not a data one).
    #[error("the method has no stage of its final phase")]
    NoFinalStage,
}

/// The result of a finished run.
pub struct Trained {
    /// Final model (plain device).
    pub model: PiLongNet,
    /// Chosen `lambda_a`, `lambda_p` (None for source-only).
    pub lambdas: Option<(f64, f64)>,
    /// Best validation score of every stage.
    pub stage_scores: Vec<f64>,
    /// Validation score of every stage's starting point.
    pub initial_scores: Vec<f64>,
    /// The classical correction fitted after training (`bias-slope`, `pds`).
    pub correction: Option<Correction>,
    /// The network's cross-fitted values on the validation references ([`cross_fit`]):
    /// (row, value in normalised units), empty when no fold could be judged without itself.
    pub cross_fitted: Vec<(usize, f32)>,
}

/// Progress callbacks of a run.
pub trait Progress {
    /// Every stage of the run with its steps, once before the first starts (for one overall
    /// bar and estimate).
    fn plan(&self, _stages: &[(Stage, usize)]) {}
    /// A stage starts with `steps` steps, `done` of them already done (resume); `index` counts
    /// from 0.
    fn stage(&self, index: usize, stages: usize, stage: Stage, steps: usize, done: usize);
    /// A validation pass scored `score` (RMSE on the validation rows, lower is better).
    fn validated(&self, _score: f64) {}
    /// A step finished with its loss.
    fn step(&self, loss: f32);
    /// Asked before every step: true stops the run with a checkpoint.
    fn should_stop(&self) -> bool;
}

/// Progress that shows nothing and never stops a run.
pub struct NoProgress;

impl Progress for NoProgress {
    fn stage(&self, _: usize, _: usize, _: Stage, _: usize, _: usize) {}
    fn step(&self, _: f32) {}
    fn should_stop(&self) -> bool {
        false
    }
}

/// Training inputs: the prepared lines and the target label masks.
pub struct TrainData<'a> {
    /// Source line.
    pub source: &'a Prepared,
    /// Target line.
    pub target: &'a Prepared,
    /// Target rows whose label may be used for training (inside the training part).
    pub train_labels: &'a [bool],
    /// Target rows whose label may be used for validation (inside the validation part).
    pub val_labels: &'a [bool],
    /// Folder of finished phase-1 models shared between runs (see [`pretrain_key`]): phase 1
    /// depends on the source, the model and the phase-1 settings only, so runs that differ in
    /// target, labels or method reuse it instead of recomputing it.
    pub pretrain_cache: Option<&'a Path>,
}

/// Mixes seed, stage and step into one RNG seed.
fn step_rng(seed: u64, stage: usize, step: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((stage as u64) << 32) | step as u64);
    rng
}

/// A cached phase-1 model's file (`cached` with the `.bpk` extension) copied into the run's
/// commit.
fn copied_from_cache(cached: Option<&Path>) -> Content<'static> {
    let model = cached.map(|c| c.with_extension("bpk"));
    Content::Write(Box::new(move |dest: &Path| {
        let src = model.unwrap_or_default();
        std::fs::copy(&src, dest)
            .map(|_| ())
            .map_err(FileError::io(src))
    }))
}

/// The classical correction the method fits on the final model's output, if it has one.
fn fitted_correction(
    settings: &TrainSettings,
    data: &TrainData<'_>,
    model: &PiLongNet,
) -> Option<Correction> {
    settings.method.recipe().correction.map(|kind| match kind {
        CorrectionKind::Pds => correction::fit_pds(data),
        CorrectionKind::BiasSlope => {
            let t = data.target;
            let part = t.split.train.clone();
            let p = predict(
                model,
                t,
                part.clone(),
                settings.method.sensor(),
                None,
                false,
                &settings.backend.device(),
            );
            let rows: Vec<usize> = part
                .clone()
                .filter(|&r| data.train_labels[r] && t.has_ref[r])
                .collect();
            correction::fit_bias_slope(&p.y, part.start, t, &rows)
        }
    })
}

/// Runs (or resumes) every stage and returns the final model.
pub fn train(
    settings: &TrainSettings,
    config: &ModelConfig,
    data: &TrainData<'_>,
    run_dir: &Path,
    progress: &dyn Progress,
) -> Result<Trained, TrainError> {
    let device = settings.backend.training_device();
    let ck = Checkpoint::of(run_dir);
    let mut generation = ck.open()?;
    let mut state = generation
        .as_ref()
        .map(|g| g.state.clone())
        .unwrap_or_default();
    let stages = settings.stages();
    let plan: Vec<(Stage, usize)> = stages
        .iter()
        .map(|s| (*s, settings.stage_steps(*s)))
        .collect();
    progress.plan(&plan);
    let load = |path: &Path| -> Result<PiLongNet, TrainError> {
        let record = ModuleRecord::load(path).map_err(FileError::record(path))?;
        Ok(PiLongNet::new(config, &device)
            .try_load_record(record)
            .map_err(FileError::record(path))?)
    };
    let trainer = Trainer::new(settings, config, data, &device);
    for (k, stage) in stages.iter().enumerate() {
        if k < state.finished.len() {
            continue;
        }
        // Where this stage starts from: fresh weights, phase 1's best, or this cell's phase 2.
        // Built only for a fresh stage; a resumed one continues from its checkpoint.
        let start = |generation: Option<&Generation>| -> Result<PiLongNet, TrainError> {
            Ok(match stage.phase {
                1 => PiLongNet::seeded(config, settings.seed, &device),
                2 if settings.method.recipe().pretrain => {
                    let mut m = load(&committed(generation, &names::stage(0))?)?;
                    m.eta = m.eta.copied_from(SensorId::SOURCE);
                    m
                }
                2 => PiLongNet::seeded(config, settings.seed, &device),
                _ => load(&committed(generation, &names::stage(k - 1))?)?,
            })
        };
        let cached = match (stage.phase, data.pretrain_cache) {
            (1, Some(dir)) => Some(dir.join(pretrain_key(settings, config, data.source))),
            _ => None,
        };
        let (score, best, from_cache) = match cached.as_deref().and_then(cached_scores) {
            Some((initial, score)) => {
                state.initial.truncate(k);
                state.initial.push(initial);
                (score, copied_from_cache(cached.as_deref()), true)
            }
            None => {
                let models = StageModels {
                    start: &start,
                    load: &load,
                };
                let (score, best) = trainer.run_stage(
                    (k, *stage),
                    &models,
                    (&ck, &mut generation),
                    &mut state,
                    progress,
                )?;
                (score, best, false)
            }
        };
        // The stage's end: its best model joins the finished ones in one commit.
        state.finished.push(score);
        state.step = 0;
        state.best_score = None;
        let mut files = finished_stages(k);
        files.push((names::stage(k), best));
        let committed_gen = ck.commit(generation.as_ref(), &state, files)?;
        if let (Some(c), false) = (&cached, from_cache) {
            store_stage(
                c,
                &committed_gen.path(&names::stage(k)),
                state.initial[k],
                score,
            )?;
        }
        generation = Some(committed_gen);
    }
    // Final model: the best stage of the method's last phase.
    let final_phase = settings.method.final_phase();
    let final_stage = stages
        .iter()
        .enumerate()
        .filter(|(_, s)| s.phase == final_phase)
        .min_by(|a, b| state.finished[a.0].total_cmp(&state.finished[b.0]))
        .map(|(k, s)| (k, *s))
        .ok_or(TrainError::NoFinalStage)?;
    let model = load(&committed(
        generation.as_ref(),
        &names::stage(final_stage.0),
    )?)?
    .valid();
    let lambdas = final_stage.1.cell.map(|c| settings.lambdas(c));
    let correction = fitted_correction(settings, data, &model);
    let cross_fitted = state
        .cross_fit
        .values(&trainer.val_folds, trainer.val_rows.len())
        .into_iter()
        .zip(&trainer.val_rows)
        .filter(|(v, _)| v.is_finite())
        .map(|(v, &r)| (r, v))
        .collect();
    Ok(Trained {
        model,
        lambdas,
        stage_scores: state.finished.clone(),
        initial_scores: state.initial.clone(),
        correction,
        cross_fitted,
    })
}

/// File `name` of the committed generation (a stage that needs a finished one's model always
/// has a generation).
fn committed(
    generation: Option<&Generation>,
    name: &str,
) -> Result<std::path::PathBuf, TrainError> {
    generation.map(|g| g.path(name)).ok_or_else(|| {
        TrainError::Checkpoint(FileError::Io {
            path: name.into(),
            source: std::io::Error::other("no checkpoint generation holds it"),
        })
    })
}

/// The finished stages' models before stage `k`, kept from the previous generation.
fn finished_stages(k: usize) -> Vec<(String, Content<'static>)> {
    (0..k).map(|j| (names::stage(j), Content::Keep)).collect()
}

/// A model record written by a commit.
fn record_of(model: &PiLongNet) -> Content<'static> {
    let record: ModuleRecord = model.clone().into_record();
    Content::Write(Box::new(move |path: &Path| {
        record.save(path).map_err(FileError::record(path))
    }))
}

pub(super) struct Trainer<'a> {
    settings: &'a TrainSettings,
    data: &'a TrainData<'a>,
    device: Device,
    rf: usize,
    period: usize,
    /// The target's validation references, ascending, and their folds.
    val_rows: Vec<usize>,
    val_folds: Vec<std::ops::Range<usize>>,
}

/// Where a stage's model comes from: `start` makes it (fresh, or from the committed
/// generation), `load` reads a checkpointed one back.
struct StageModels<'f> {
    start: &'f dyn Fn(Option<&Generation>) -> Result<PiLongNet, TrainError>,
    load: &'f dyn Fn(&Path) -> Result<PiLongNet, TrainError>,
}

impl<'a> Trainer<'a> {
    fn new(
        settings: &'a TrainSettings,
        config: &ModelConfig,
        data: &'a TrainData<'a>,
        device: &Device,
    ) -> Self {
        let val_rows = validate::validation_rows(data);
        Trainer {
            settings,
            data,
            device: device.clone(),
            rf: config.receptive_field(),
            period: config.dilation_period(),
            val_folds: validate::validation_folds(&val_rows),
            val_rows,
        }
    }

    /// Validates `model` for `stage`; a pass of the final phase also offers itself to every
    /// validation fold's cross-fitted pick in `state`.
    fn judge(&self, model: &PiLongNet, stage: Stage, state: &mut State) -> f64 {
        let pass = self.pass(model, stage);
        if stage.phase != 1 && stage.phase == self.settings.method.final_phase() {
            state
                .cross_fit
                .take(&self.val_folds, &pass.values, &pass.errors, pass.penalty);
        }
        pass.score
    }

    /// Runs stage `k` from `state` (fresh or resumed from the committed generation),
    /// committing a generation at every validation and on a stop request; returns the best
    /// score and what the stage's best model is for the commit that ends it.
    fn run_stage(
        &self,
        (k, stage): (usize, Stage),
        models: &StageModels<'_>,
        (ck, generation): (&Checkpoint, &mut Option<Generation>),
        state: &mut State,
        progress: &dyn Progress,
    ) -> Result<(f64, Content<'static>), TrainError> {
        let (start, load) = (models.start, models.load);
        let s = self.settings;
        let steps = s.stage_steps(stage);
        // Phase 3 moves only the device-specific part: gain, offset, residual head, tau, kappa.
        let freeze = |m: PiLongNet| {
            if stage.phase == 3 {
                let mut m = m.freeze();
                m.eta = m.eta.unfreeze();
                m.head.residual_in = m.head.residual_in.unfreeze();
                m.head.residual_out = m.head.residual_out.unfreeze();
                m
            } else {
                m
            }
        };
        let mut optim: ModuleOptimizer = AdamConfig::new()
            .init()
            .with_grad_clipping(GradientClipping::Norm(1.0));
        // The best model found since the last commit (None: the committed generation's).
        let mut pending_best: Option<PiLongNet> = None;
        let (mut model, mut best) = if state.step > 0 {
            let path = committed(generation.as_ref(), names::OPTIMIZER)?;
            optim = optim.load(&path).map_err(FileError::record(&path))?;
            (
                freeze(load(&committed(generation.as_ref(), names::CURRENT)?)?),
                state.best_score,
            )
        } else {
            (freeze(start(generation.as_ref())?), None)
        };
        if state.step == 0 {
            // The starting point is a candidate too (phase 3 may not improve on phase 2).
            let score = self.judge(&model, stage, state);
            progress.validated(score);
            pending_best = Some(model.clone());
            best = Some(score);
            state.initial.truncate(k);
            state.initial.push(score);
        }
        progress.stage(k, s.stages().len(), stage, steps, state.step);
        let mut save = |model: &PiLongNet,
                        optim: &ModuleOptimizer,
                        pending_best: &mut Option<PiLongNet>,
                        state: &State|
         -> Result<(), TrainError> {
            let mut files = finished_stages(k);
            files.push((names::CURRENT.into(), record_of(model)));
            files.push((
                names::OPTIMIZER.into(),
                Content::Write(Box::new(move |path: &Path| {
                    optim.save(path).map_err(FileError::record(path))
                })),
            ));
            let best = pending_best.take().map_or(Content::Keep, |b| record_of(&b));
            files.push((names::BEST.into(), best));
            *generation = Some(ck.commit(generation.as_ref(), state, files)?);
            Ok(())
        };
        for step in state.step..steps {
            if progress.should_stop() {
                state.step = step;
                state.best_score = best;
                save(&model, &optim, &mut pending_best, state)?;
                return Err(TrainError::Interrupted { stage: k, step });
            }
            let mut rng = step_rng(s.seed, k, step);
            let loss = self.loss(&model, stage, &mut rng);
            progress.step(loss.clone().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(s.lr, model, grads);
            if (step + 1) % s.eval_every == 0 || step + 1 == steps {
                let score = self.judge(&model, stage, state);
                progress.validated(score);
                if best.is_none_or(|b| score < b) {
                    best = Some(score);
                    pending_best = Some(model.clone());
                }
                // Periodic checkpoint, so a kill loses at most `eval_every` steps.
                state.step = step + 1;
                state.best_score = best;
                save(&model, &optim, &mut pending_best, state)?;
            }
        }
        let best_model = pending_best.map_or(Content::From(names::BEST.into()), |b| record_of(&b));
        Ok((best.unwrap_or(f64::INFINITY), best_model))
    }

    fn batch(
        &self,
        p: &Prepared,
        part: &std::ops::Range<usize>,
        labels: &[bool],
        rng: &mut ChaCha8Rng,
    ) -> Batch {
        let n = self.settings.outputs.min(part.len().max(1));
        let starts = sample_starts(part, n, self.period, self.settings.batch, rng);
        make_batch(p, &starts, n, self.rf, labels, &self.device)
    }
}

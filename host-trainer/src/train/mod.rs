//! Physics-informed transfer training (docs/design.md 4.2): phase 1 source pre-training,
//! phase 2 mixed adaptation (source, labelled target and the unlabelled target positions of
//! the same chunks), phase 3 device-specific tuning of gain, offset, residual head, tau and
//! kappa with everything else frozen. Phases 2 and 3 run once per cell of a small grid of
//! (lambda_a, lambda_p); the cell with the best target validation score wins.
//!
//! Validation score (early stopping and the grid): RMSE on the labelled target validation
//! rows (normalised units) plus `violation_weight` times the share of validation rows whose
//! prediction falls when the principal reading rises.

pub mod batch;
pub mod checkpoint;
pub mod correction;
pub mod predict;
pub mod recipe;

use burn::grad_clipping::GradientClipping;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

use crate::backend::Backend;
use crate::data::LabelPolicy;
use crate::files::FileError;
use crate::losses::{masked_mse, mmd, mono_loss, relax_loss};
use crate::model::{ModelConfig, PiLongNet, Preset, SensorId};
use batch::{Batch, Prepared, make_batch, sample_starts};
use checkpoint::{Checkpoint, State, save_record};
use correction::Correction;
use predict::predict;
use recipe::CorrectionKind;
pub use recipe::Method;

/// Everything that determines a training run besides the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// Model size.
    pub preset: Preset,
    /// Procedure.
    pub method: Method,
    /// Seed of initialisation, label masks and chunk sampling.
    pub seed: u64,
    /// How many referenced target training rows keep their label (validation uses every
    /// referenced validation row).
    pub labels: crate::data::LabelBudget,
    /// How labels are spread over the regimes.
    pub label_policy: LabelPolicy,
    /// Compute backend.
    pub backend: Backend,
    /// Chunks per batch (per domain).
    pub batch: usize,
    /// Outputs per chunk.
    pub outputs: usize,
    /// Steps of phases 1, 2 and 3.
    pub steps: [usize; 3],
    /// Adam learning rate (phase 3 uses it too; only the head moves there).
    pub lr: f64,
    /// Weight of the supervised target loss.
    pub gamma: f64,
    /// Grid of alignment weights `lambda_a`.
    pub grid_align: Vec<f64>,
    /// Grid of physics weights `lambda_p`.
    pub grid_physics: Vec<f64>,
    /// Validate every this many steps.
    pub eval_every: usize,
    /// Weight of the violation share in the validation score.
    pub violation_weight: f64,
    /// Nudge of the principal channel for the monotonicity probe (normalised units).
    pub mono_eps: f32,
    /// Slope of the network's output in the principal reading that still counts as rising:
    /// 0, or under `auto` minus the classical base's slope (its network learns `y - c(x)`).
    #[serde(default)]
    pub mono_floor: f32,
    /// Positions sampled per stratum and domain for the MMD.
    pub mmd_samples: usize,
}

/// Steps of the `tiny` preset when `--preset auto` chooses it for a record: the preset's own
/// budget (60, 30, 20) is sized for tests that train in seconds.
pub const AUTO_TINY_STEPS: [usize; 3] = [300, 150, 60];

impl TrainSettings {
    /// Defaults for a preset.
    pub fn for_preset(preset: Preset, method: Method) -> TrainSettings {
        let (batch, outputs, steps, eval_every) = match preset {
            Preset::Tiny => (2, 64, [60, 30, 20], 10),
            Preset::Edge => (4, 256, [400, 200, 100], 25),
            Preset::Paper => (4, 256, [600, 300, 100], 50),
        };
        TrainSettings {
            preset,
            method,
            seed: 0,
            labels: crate::data::LabelBudget::Fraction(0.08),
            label_policy: LabelPolicy::RandomStratified,
            backend: crate::backend::DEFAULT_BACKEND,
            batch,
            outputs,
            steps,
            lr: 2e-3,
            gamma: 1.0,
            grid_align: vec![0.1, 1.0],
            grid_physics: vec![0.1, 1.0],
            eval_every,
            violation_weight: 1.0,
            mono_eps: 0.1,
            mono_floor: 0.0,
            mmd_samples: 32,
        }
    }

    /// The training stages of the method: phase 1 when it pre-trains, then (phase 2, phase 3)
    /// per grid cell when it adapts.
    pub fn stages(&self) -> Vec<Stage> {
        let r = self.method.recipe();
        let mut out = Vec::new();
        if r.pretrain {
            out.push(Stage {
                phase: 1,
                cell: None,
            });
        }
        if r.adapt.is_some() {
            for a in 0..self.align_grid().len() {
                for p in 0..self.physics_grid().len() {
                    out.push(Stage {
                        phase: 2,
                        cell: Some((a, p)),
                    });
                    if r.device_tuning {
                        out.push(Stage {
                            phase: 3,
                            cell: Some((a, p)),
                        });
                    }
                }
            }
        }
        out
    }

    /// The `lambda_a` values the method tries: the grid, or 0 alone without alignment.
    pub fn align_grid(&self) -> &[f64] {
        match self.method.recipe().adapt {
            Some(a) if a.align => &self.grid_align,
            _ => &[0.0],
        }
    }

    /// The `lambda_p` values the method tries: the grid, or 0 alone without physics.
    pub fn physics_grid(&self) -> &[f64] {
        match self.method.recipe().adapt {
            Some(a) if a.physics => &self.grid_physics,
            _ => &[0.0],
        }
    }

    /// Steps of a stage. Without pre-training, phase 2 gets phase 1's steps too (the same
    /// budget from scratch).
    pub fn stage_steps(&self, stage: Stage) -> usize {
        let own = self.steps[usize::from(stage.phase) - 1];
        if stage.phase == 2 && !self.method.recipe().pretrain {
            own + self.steps[0]
        } else {
            own
        }
    }

    /// The lambdas of a grid cell.
    pub fn lambdas(&self, cell: (usize, usize)) -> (f64, f64) {
        (self.align_grid()[cell.0], self.physics_grid()[cell.1])
    }
}

/// One stage of training.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stage {
    /// 1, 2 or 3.
    pub phase: u8,
    /// Grid cell (indices into `grid_align`, `grid_physics`) for phases 2 and 3.
    pub cell: Option<(usize, usize)>,
}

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

/// FNV-1a, 64 bits.
fn fnv(hash: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(hash, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
    })
}

/// Name of a phase-1 model in the cache: a hash of everything phase 1 depends on (the
/// source's normalised inputs and references, the model, seed, backend, batch shape, steps,
/// learning rate and validation interval).
pub fn pretrain_key(settings: &TrainSettings, config: &ModelConfig, source: &Prepared) -> String {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for v in source.inputs.iter().chain(&source.reference) {
        h = fnv(h, &v.to_le_bytes());
    }
    let described = serde_json::json!({
        "config": config,
        "seed": settings.seed,
        "backend": settings.backend,
        "batch": settings.batch,
        "outputs": settings.outputs,
        "steps": settings.steps[0],
        "lr": settings.lr,
        "eval_every": settings.eval_every,
        "refs": source.has_ref.iter().filter(|&&r| r).count(),
    });
    h = fnv(h, described.to_string().as_bytes());
    format!("phase1-{h:016x}")
}

/// Mixes seed, stage and step into one RNG seed.
fn step_rng(seed: u64, stage: usize, step: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(((stage as u64) << 32) | step as u64);
    rng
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
    crate::files::create_dir_all(ck.dir())?;
    let mut state = ck.load_state()?;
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
        let start = || -> Result<PiLongNet, TrainError> {
            Ok(match stage.phase {
                1 => PiLongNet::seeded(config, settings.seed, &device),
                2 if settings.method.recipe().pretrain => {
                    let mut m = load(&ck.stage(0))?;
                    m.eta = m.eta.copied_from(SensorId::SOURCE);
                    m
                }
                2 => PiLongNet::seeded(config, settings.seed, &device),
                _ => load(&ck.stage(k - 1))?,
            })
        };
        let cached = match (stage.phase, data.pretrain_cache) {
            (1, Some(dir)) => Some(dir.join(pretrain_key(settings, config, data.source))),
            _ => None,
        };
        let score = match cached
            .as_deref()
            .and_then(|c| cached_stage(c, &ck.stage(k)))
        {
            Some((initial, score)) => {
                state.initial.truncate(k);
                state.initial.push(initial);
                score
            }
            None => {
                let score =
                    trainer.run_stage(k, *stage, &start, &ck, &mut state, progress, &load)?;
                if let Some(c) = &cached {
                    store_stage(c, &ck.stage(k), state.initial[k], score)?;
                }
                score
            }
        };
        state.finished.push(score);
        state.step = 0;
        state.best_score = None;
        ck.save_state(&state)?;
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
    let model = load(&ck.stage(final_stage.0))?.valid();
    let lambdas = final_stage.1.cell.map(|c| settings.lambdas(c));
    let correction = settings.method.recipe().correction.map(|kind| match kind {
        CorrectionKind::Pds => correction::fit_pds(data),
        CorrectionKind::BiasSlope => {
            let t = data.target;
            let part = t.split.train.clone();
            let p = predict(
                &model,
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
    });
    Ok(Trained {
        model,
        lambdas,
        stage_scores: state.finished.clone(),
        initial_scores: state.initial.clone(),
        correction,
    })
}

/// Copies a cached phase-1 model (`<cache>.bpk` with `<cache>.json` holding its initial and
/// best validation scores) to `dest`; None when the cache has no usable entry.
fn cached_stage(cache: &Path, dest: &Path) -> Option<(f64, f64)> {
    let scores: (f64, f64) =
        serde_json::from_slice(&std::fs::read(cache.with_extension("json")).ok()?).ok()?;
    std::fs::copy(cache.with_extension("bpk"), dest).ok()?;
    Some(scores)
}

/// Stores a finished phase-1 model in the cache (model first, scores last and atomically:
/// an entry without its scores is ignored).
fn store_stage(cache: &Path, stage: &Path, initial: f64, score: f64) -> Result<(), TrainError> {
    if let Some(dir) = cache.parent() {
        crate::files::create_dir_all(dir)?;
    }
    let tmp = cache.with_extension("bpk.tmp");
    std::fs::copy(stage, &tmp).map_err(FileError::io(&tmp))?;
    std::fs::rename(&tmp, cache.with_extension("bpk")).map_err(FileError::io(cache))?;
    let scores = cache.with_extension("json");
    let json = serde_json::to_vec(&(initial, score)).map_err(FileError::json(&scores))?;
    Ok(
        crate::files::write_atomic(&scores, |w| std::io::Write::write_all(w, &json))
            .map_err(FileError::io(&scores))?,
    )
}

/// Stage index the step RNGs of [`fine_tune`] are derived from (apart from every training stage).
const FINE_TUNE_STAGE: usize = 1 << 20;

/// Short fine-tuning of a finished model under a constraint re-applied after every step (the
/// export tool's pruning masks): the phase-2 loss (phase 1 for a source-only run) with the run's chosen (lambda_a, lambda_p),
/// Adam at a quarter of the training rate, validation every `eval_every` steps, the best
/// constrained model kept (the constrained start included). Deterministic: every random draw
/// comes from the seed and the step. Returns the model and its validation score.
pub fn fine_tune(
    settings: &TrainSettings,
    config: &ModelConfig,
    data: &TrainData<'_>,
    model: PiLongNet,
    lambdas: (f64, f64),
    steps: usize,
    constrain: &dyn Fn(PiLongNet) -> PiLongNet,
) -> (PiLongNet, f64) {
    let device = settings.backend.training_device();
    let trainer = Trainer::new(settings, config, data, &device);
    let cell = (
        settings
            .align_grid()
            .iter()
            .position(|&a| a == lambdas.0)
            .unwrap_or(0),
        settings
            .physics_grid()
            .iter()
            .position(|&p| p == lambdas.1)
            .unwrap_or(0),
    );
    // A method without adaptation is fine-tuned on what it was trained on.
    let stage = if settings.method.recipe().adapt.is_none() {
        Stage {
            phase: 1,
            cell: None,
        }
    } else {
        Stage {
            phase: 2,
            cell: Some(cell),
        }
    };
    let mut model = constrain(PiLongNet::new(config, &device).load_record(model.into_record()));
    let mut best = (model.clone(), trainer.validate(&model, stage));
    let mut optim: ModuleOptimizer = AdamConfig::new()
        .init()
        .with_grad_clipping(GradientClipping::Norm(1.0));
    for step in 0..steps {
        let mut rng = step_rng(settings.seed, FINE_TUNE_STAGE, step);
        let loss = trainer.loss(&model, stage, &mut rng);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = constrain(optim.step(settings.lr / 4.0, model, grads));
        if (step + 1) % settings.eval_every == 0 || step + 1 == steps {
            let score = trainer.validate(&model, stage);
            if score < best.1 {
                best = (model.clone(), score);
            }
        }
    }
    (best.0.valid(), best.1)
}

struct Trainer<'a> {
    settings: &'a TrainSettings,
    data: &'a TrainData<'a>,
    device: Device,
    rf: usize,
    period: usize,
}

impl<'a> Trainer<'a> {
    fn new(
        settings: &'a TrainSettings,
        config: &ModelConfig,
        data: &'a TrainData<'a>,
        device: &Device,
    ) -> Self {
        Trainer {
            settings,
            data,
            device: device.clone(),
            rf: config.receptive_field(),
            period: config.dilation_period(),
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn run_stage(
        &self,
        k: usize,
        stage: Stage,
        start: &dyn Fn() -> Result<PiLongNet, TrainError>,
        ck: &Checkpoint,
        state: &mut State,
        progress: &dyn Progress,
        load: &dyn Fn(&Path) -> Result<PiLongNet, TrainError>,
    ) -> Result<f64, TrainError> {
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
        let (mut model, mut best) = if state.step > 0 {
            optim = optim
                .load(ck.optimizer())
                .map_err(FileError::record(ck.optimizer()))?;
            (freeze(load(&ck.current())?), state.best_score)
        } else {
            (freeze(start()?), None)
        };
        if state.step == 0 {
            // The starting point is a candidate too (phase 3 may not improve on phase 2).
            let score = self.validate(&model, stage);
            progress.validated(score);
            save_record(model.clone().into_record(), &ck.best())?;
            best = Some(score);
            state.initial.truncate(k);
            state.initial.push(score);
        }
        progress.stage(k, s.stages().len(), stage, steps, state.step);
        let save =
            |model: &PiLongNet, optim: &ModuleOptimizer, state: &State| -> Result<(), TrainError> {
                save_record(model.clone().into_record(), &ck.current())?;
                optim
                    .save(ck.optimizer())
                    .map_err(FileError::record(ck.optimizer()))?;
                ck.save_state(state).map_err(TrainError::from)
            };
        for step in state.step..steps {
            if progress.should_stop() {
                state.step = step;
                state.best_score = best;
                save(&model, &optim, state)?;
                return Err(TrainError::Interrupted { stage: k, step });
            }
            let mut rng = step_rng(s.seed, k, step);
            let loss = self.loss(&model, stage, &mut rng);
            progress.step(loss.clone().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(s.lr, model, grads);
            if (step + 1) % s.eval_every == 0 || step + 1 == steps {
                let score = self.validate(&model, stage);
                progress.validated(score);
                if best.is_none_or(|b| score < b) {
                    best = Some(score);
                    save_record(model.clone().into_record(), &ck.best())?;
                }
                // Periodic checkpoint, so a kill loses at most `eval_every` steps.
                state.step = step + 1;
                state.best_score = best;
                save(&model, &optim, state)?;
            }
        }
        std::fs::rename(ck.best(), ck.stage(k)).map_err(FileError::io(ck.stage(k)))?;
        Ok(best.unwrap_or(f64::INFINITY))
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

    fn loss(&self, model: &PiLongNet, stage: Stage, rng: &mut ChaCha8Rng) -> Tensor<1> {
        let s = self.settings;
        let d = self.data;
        let (la, lp) = stage.cell.map_or((0.0, 0.0), |c| s.lambdas(c));
        let outputs = |b: &Batch, dev: SensorId, x: Tensor<3>| {
            let o = model.forward(x, b.start, dev);
            let [bb, len] = o.y.dims();
            (
                o.y.narrow(1, len - b.n, b.n),
                o.delta.narrow(1, len - b.n, b.n),
                o.z.narrow(1, len - b.n, b.n)
                    .reshape([bb * b.n, model.config.d_model]),
            )
        };
        // Every referenced source row is labelled: its reference flags are its label mask.
        let all_source = &d.source.has_ref;
        if stage.phase == 1 {
            let b = self.batch(d.source, &d.source.split.train, all_source, rng);
            let (y, _, _) = outputs(&b, SensorId::SOURCE, b.x.clone());
            return masked_mse(y, b.y.clone(), b.mask.clone());
        }
        let t = self.batch(d.target, &d.target.split.train, d.train_labels, rng);
        let (yt, delta_t, zt) = outputs(&t, SensorId::TARGET, t.x.clone());
        let mut loss = masked_mse(yt.clone(), t.y.clone(), t.mask.clone()).mul_scalar(s.gamma);
        if lp > 0.0 {
            let nudge = Tensor::<3>::from_data(
                TensorData::new(
                    (0..d.target.channels)
                        .map(|c| if c == 0 { s.mono_eps } else { 0.0 })
                        .collect::<Vec<f32>>(),
                    [1, 1, d.target.channels],
                ),
                &self.device,
            );
            let (y_up, _, _) = outputs(&t, SensorId::TARGET, t.x.clone() + nudge);
            let cfg = &model.config;
            let tau = model
                .eta
                .tau(cfg.tau_min_s, cfg.tau_max_s)
                .narrow(0, SensorId::TARGET.0, 1);
            let a = tau.recip().mul_scalar(-cfg.dt_s).exp();
            let kappa = model.eta.kappa.val().narrow(0, SensorId::TARGET.0, 1);
            let phys = mono_loss(yt, y_up, s.mono_eps, s.mono_floor)
                + relax_loss(delta_t, t.temp.clone(), a, kappa);
            loss = loss + phys.mul_scalar(lp);
        }
        let mixed = s.method.recipe().adapt.is_some_and(|a| a.source);
        if stage.phase == 2 && mixed {
            let sb = self.batch(d.source, &d.source.split.train, all_source, rng);
            let (ys, _, zs) = outputs(&sb, SensorId::SOURCE, sb.x.clone());
            loss = loss + masked_mse(ys, sb.y.clone(), sb.mask.clone());
            if la > 0.0
                && let Some(align) = self.stratified_mmd(zs, &sb.strata, zt, &t.strata, rng)
            {
                loss = loss + align.mul_scalar(la);
            }
        }
        loss
    }

    /// Mean MMD over the strata both batches contain (at least 8 positions each).
    fn stratified_mmd(
        &self,
        zs: Tensor<2>,
        ss: &[u16],
        zt: Tensor<2>,
        st: &[u16],
        rng: &mut ChaCha8Rng,
    ) -> Option<Tensor<1>> {
        let m = self.settings.mmd_samples;
        let pick = |codes: &[u16], code: u16, rng: &mut ChaCha8Rng| -> Vec<i64> {
            let rows: Vec<usize> = (0..codes.len()).filter(|&i| codes[i] == code).collect();
            sample(rng, rows.len(), m.min(rows.len()))
                .into_iter()
                .map(|i| rows[i] as i64)
                .collect()
        };
        let mut terms = Vec::new();
        let mut codes: Vec<u16> = ss.iter().copied().filter(|&c| c != u16::MAX).collect();
        codes.sort_unstable();
        codes.dedup();
        for code in codes {
            let a = pick(ss, code, rng);
            let b = pick(st, code, rng);
            if a.len() < 8 || b.len() < 8 {
                continue;
            }
            let idx = |v: Vec<i64>| {
                let n = v.len();
                Tensor::<1, Int>::from_data(TensorData::new(v, [n]), &self.device)
            };
            terms.push(mmd(
                zs.clone().select(0, idx(a)),
                zt.clone().select(0, idx(b)),
            ));
        }
        let n = terms.len();
        terms
            .into_iter()
            .reduce(|a, b| a + b)
            .map(|t| t.div_scalar(n as f64))
    }

    /// Validation score of `model` for `stage` (lower is better).
    fn validate(&self, model: &PiLongNet, stage: Stage) -> f64 {
        let d = self.data;
        let m = model.valid();
        let plain = self.settings.backend.device();
        if stage.phase == 1 {
            // Source validation RMSE on (at most) the first 2048 validation rows.
            let v = &d.source.split.validation;
            let range = v.start..v.end.min(v.start + 2048);
            let p = predict(
                &m,
                d.source,
                range.clone(),
                SensorId::SOURCE,
                None,
                false,
                &plain,
            );
            let rows: Vec<usize> = range.filter(|&r| d.source.has_ref[r]).collect();
            return rmse_rows(
                &p.y,
                &d.source.reference,
                &rows,
                d.source.split.validation.start,
            );
        }
        let v = d.target.split.validation.clone();
        let p = predict(
            &m,
            d.target,
            v.clone(),
            SensorId::TARGET,
            Some(self.settings.mono_eps),
            false,
            &plain,
        );
        let rows: Vec<usize> = v
            .clone()
            .filter(|&r| d.val_labels[r] && d.target.has_ref[r])
            .collect();
        let rmse = rmse_rows(&p.y, &d.target.reference, &rows, v.start);
        let floor = -self.settings.mono_floor;
        let violations = p.sensitivity.iter().filter(|&&x| x < floor).count() as f64
            / p.sensitivity.len().max(1) as f64;
        rmse + self.settings.violation_weight * violations
    }
}

/// RMSE of predictions `pred` (starting at row `offset`) against `target` on `rows`;
/// infinite without rows, so that such a score never wins early stopping.
fn rmse_rows(pred: &[f32], target: &[f32], rows: &[usize], offset: usize) -> f64 {
    if rows.is_empty() {
        return f64::INFINITY;
    }
    crate::stats::rmse_of(
        rows.iter()
            .map(|&r| f64::from(pred[r - offset]) - f64::from(target[r])),
    )
}

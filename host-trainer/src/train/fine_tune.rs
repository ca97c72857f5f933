//! Fine-tuning a finished model under a constraint (the export tool's pruning masks).

use burn::grad_clipping::GradientClipping;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};

use super::{Stage, TrainData, TrainSettings, Trainer, step_rng};
use crate::model::{ModelConfig, PiLongNet};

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

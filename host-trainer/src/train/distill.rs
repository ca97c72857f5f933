//! Distillation of a finished model into a narrower student of the same architecture.
//!
//! Why: the integer engine's cost and the blob's size grow with the widths (`d`, the CNN
//! streams, the residual head) roughly squared, and unstructured zeros shrink neither the
//! kernels nor the per-row data. A student with the teacher's kernels and attention blocks
//! (so the same receptive field and dilation pattern) but narrower layers is trained on every
//! row of the target's training part against the teacher's own outputs (value and drift
//! state), plus the run's training labels at a weight the caller chooses ([`Recipe`]); the
//! device's physics constants are the teacher's.
//! The kept student is the checkpoint closest to the teacher on every row of the validation
//! part (labels unused), so that the validation labels stay out of sample for the export's
//! choice among students: selecting the checkpoint by the validation labels as well made a
//! student look up to 8 % better than its teacher there and 3 % worse on test. Deterministic:
//! the student's initial weights come from the seed, every batch from (seed, stage, step).

use burn::grad_clipping::GradientClipping;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;

use super::{Stage, TrainData, TrainSettings, Trainer, step_rng};
use crate::losses::masked_mse;
use crate::model::{ModelConfig, PiLongNet, SensorId};

/// Stage index the step RNGs of [`distill`] are derived from (apart from every training stage
/// and from fine-tuning).
const DISTILL_STAGE: usize = 1 << 21;

/// How a student is distilled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Recipe {
    /// Optimizer steps.
    pub steps: usize,
    /// Start from the teacher cut to the student's widths, where the shapes allow
    /// ([`crate::model::slice::sliced`]), instead of seeded weights.
    pub from_teacher: bool,
    /// Weight of the masked MSE on the run's training labels beside the MSE to the teacher's
    /// outputs (0: the teacher alone). The labels pull the student away from its teacher
    /// wherever the teacher does not pass through them.
    pub label_weight: f64,
}

/// Trains a `student` config against `teacher` on the target's training part as `recipe`
/// says; returns the checkpoint closest to the teacher on the validation part and its
/// validation score.
pub fn distill(
    settings: &TrainSettings,
    data: &TrainData<'_>,
    teacher: &PiLongNet,
    student: &ModelConfig,
    recipe: Recipe,
) -> (PiLongNet, f64) {
    let Recipe {
        steps,
        from_teacher,
        label_weight,
    } = recipe;
    let device = settings.backend.training_device();
    let trainer = Trainer::new(settings, student, data, &device);
    let stage = Stage {
        phase: 2,
        cell: None,
    };
    let teacher = PiLongNet::new(&teacher.config, &device)
        .load_record(teacher.clone().into_record())
        .no_grad();
    let teacher_values = trainer.validation_values(&teacher);
    let seed = settings.seed ^ DISTILL_STAGE as u64;
    // Cut out of the teacher where the shapes allow, else from seeded weights; the device's
    // gain, offset and physics constants do not depend on the widths.
    let cut = from_teacher
        .then(|| crate::model::slice::sliced(&teacher, student, &device))
        .flatten();
    let mut model = cut.unwrap_or_else(|| PiLongNet::seeded(student, seed, &device));
    model.eta = teacher.eta.clone();
    let mut best = (model.clone(), f64::INFINITY);
    let mut closest = f64::INFINITY;
    let mut optim: ModuleOptimizer = AdamConfig::new()
        .init()
        .with_grad_clipping(GradientClipping::Norm(1.0));
    for step in 0..steps {
        let mut rng = step_rng(settings.seed, DISTILL_STAGE, step);
        let b = trainer.batch(
            data.target,
            &data.target.split.train,
            data.train_labels,
            &mut rng,
        );
        let tail = |y: Tensor<2>| {
            let len = y.dims()[1];
            y.narrow(1, len - b.n, b.n)
        };
        let t = teacher.forward(b.x.clone(), b.start, SensorId::TARGET);
        let s = model.forward(b.x.clone(), b.start, SensorId::TARGET);
        let (ys, ds) = (tail(s.y), tail(s.delta));
        let mut loss = (ys.clone() - tail(t.y).detach()).square().mean()
            + (ds - tail(t.delta).detach()).square().mean();
        if label_weight > 0.0 {
            loss = loss + masked_mse(ys, b.y.clone(), b.mask.clone()).mul_scalar(label_weight);
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(settings.lr, model, grads);
        if (step + 1) % settings.eval_every == 0 || step + 1 == steps {
            let gap = trainer.disagreement(&model, &teacher_values);
            if gap < closest {
                closest = gap;
                best = (model.clone(), trainer.validate(&model, stage));
            }
        }
    }
    (best.0.valid(), best.1)
}

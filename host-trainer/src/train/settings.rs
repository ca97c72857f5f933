//! What determines a training run besides the data: the settings and the stages they make.

use serde::{Deserialize, Serialize};

use super::Method;
use crate::backend::Backend;
use crate::data::LabelPolicy;
use crate::model::Preset;

/// Everything that determines a training run besides the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSettings {
    /// Model size.
    pub preset: Preset,
    /// For a record too short for the preset's window: the receptive field of the cut-down
    /// model (see [`Preset::short_config`]); None: the preset's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<usize>,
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
    /// The model these settings train for `channels` inputs sampled every `dt_s` seconds.
    pub fn model_config(&self, channels: usize, dt_s: f64) -> crate::model::ModelConfig {
        match self.window {
            Some(w) => Preset::short_config(channels, dt_s, w),
            None => self.preset.config(channels, dt_s),
        }
    }

    /// Defaults for a preset.
    pub fn for_preset(preset: Preset, method: Method) -> TrainSettings {
        let (batch, outputs, steps, eval_every) = match preset {
            Preset::Tiny => (2, 64, [60, 30, 20], 10),
            Preset::Edge => (4, 256, [400, 200, 100], 25),
            Preset::Paper => (4, 256, [600, 300, 100], 50),
        };
        TrainSettings {
            preset,
            window: None,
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

    /// Each grid cell's lambdas and validation score (its last phase's best) from a run's
    /// finished stage scores, in the grid's order; the run's model is the cell with the
    /// lowest. Empty for a method without adaptation.
    pub fn cell_scores(&self, stage_scores: &[f64]) -> Vec<((f64, f64), f64)> {
        let last = self.method.final_phase();
        self.stages()
            .iter()
            .zip(stage_scores)
            .filter_map(|(s, &score)| match s.cell {
                Some(c) if s.phase == last => Some((self.lambdas(c), score)),
                _ => None,
            })
            .collect()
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_cell_scores_its_last_phase_in_the_grids_order() {
        let mut s = TrainSettings::for_preset(Preset::Tiny, Method::PiLongnetCnn);
        s.grid_align = vec![0.1, 1.0];
        s.grid_physics = vec![0.5];
        // Stages: phase 1, then (2, 3) per cell; each stage's score is its index.
        let stages = s.stages();
        assert_eq!(stages.len(), 5);
        let scores: Vec<f64> = (0..stages.len()).map(|k| k as f64).collect();
        assert_eq!(
            s.cell_scores(&scores),
            vec![((0.1, 0.5), 2.0), ((1.0, 0.5), 4.0)]
        );
        // A method without adaptation has no cells.
        let plain = TrainSettings::for_preset(Preset::Tiny, Method::SourceOnly);
        assert!(plain.cell_scores(&[1.0]).is_empty());
    }
}

//! Gated fusion of the long-context vector (last attention block) with the latest local CNN
//! vector: `z = g * long + (1 - g) * local`, `g = sigmoid(W [long, local] + c)`. The gate
//! learns when short transients matter more than accumulated history.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};

use super::{Probe, Tap};

/// The fusion gate.
#[derive(Module, Debug)]
pub struct GatedFusion {
    /// Gate projection `2d -> d`.
    pub gate: Linear,
}

impl GatedFusion {
    /// Fusion of two width-`d` vectors.
    pub fn new(d: usize, device: &Device) -> Self {
        GatedFusion {
            gate: LinearConfig::new(2 * d, d).init(device),
        }
    }

    /// `[batch, time, d]` twice to the fused `[batch, time, d]`.
    pub fn forward(&self, long: Tensor<3>, local: Tensor<3>, probe: &mut dyn Probe) -> Tensor<3> {
        let logits = self
            .gate
            .forward(Tensor::cat(vec![long.clone(), local.clone()], 2));
        probe.record(Tap::FusionLogits, &logits);
        let g = sigmoid(logits);
        g.clone() * long + (g.neg().add_scalar(1.0)) * local
    }
}

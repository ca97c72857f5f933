//! Gated activation: a linear map to twice the width, then `a * sigmoid(b)`.
//!
//! Used by the CNN streams and the attention blocks' feed-forward part. Only a sigmoid is
//! needed, which the integer engine evaluates by table lookup.

use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};

/// `x -> a * sigmoid(b)` with `[a, b] = W x + c`.
#[derive(Module, Debug)]
pub struct GatedLinear {
    /// The joint projection to `[a, b]`.
    pub proj: Linear,
}

impl GatedLinear {
    /// A gated layer from `d_in` to `d_out`.
    pub fn new(d_in: usize, d_out: usize, device: &Device) -> Self {
        GatedLinear {
            proj: LinearConfig::new(d_in, 2 * d_out).init(device),
        }
    }

    /// Applies the projection then the gate (rank-3 input `[batch, time, d_in]`).
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        gate(self.proj.forward(x))
    }
}

/// Splits the last dimension in halves `[a, b]` and returns `a * sigmoid(b)`.
pub fn gate(ab: Tensor<3>) -> Tensor<3> {
    let (a, b) = split_gate(ab);
    a * sigmoid(b)
}

/// The halves `[a, b]` of a gate's input.
pub fn split_gate(ab: Tensor<3>) -> (Tensor<3>, Tensor<3>) {
    let [_, _, two_d] = ab.dims();
    let d = two_d / 2;
    (ab.clone().narrow(2, 0, d), ab.narrow(2, d, d))
}

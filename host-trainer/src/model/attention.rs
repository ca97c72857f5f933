//! LongNet-style dilated attention block over the CNN embeddings.
//!
//! Pre-norm residual block: multi-head attention restricted to the dilated key pattern of
//! [`super::mask`] (one softmax over the union of the branches' keys, plus a learned bias per
//! key slot and head), then a gated feed-forward layer. The mask comes in as a slot table
//! so that the float model and the integer engine use one definition of which keys exist.

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Int, Tensor};

use super::gated::{GatedLinear, split_gate};
use super::{Probe, Tap};
use burn::tensor::activation::sigmoid;

/// Added to the scores of absent keys; `exp` of it underflows to exactly zero in f32.
pub const ABSENT: f32 = -1.0e4;

/// One dilated attention block.
#[derive(Module, Debug)]
pub struct DilatedAttentionBlock {
    /// Norm before attention.
    pub norm_attn: LayerNorm,
    /// Joint query, key and value projection `d -> 3d`.
    pub qkv: Linear,
    /// Output projection.
    pub out: Linear,
    /// Learned score bias per head and key slot `[heads, slots]`.
    pub slot_bias: Param<Tensor<2>>,
    /// Norm before the feed-forward part.
    pub norm_ff: LayerNorm,
    /// Gated feed-forward layer.
    pub ff_in: GatedLinear,
    /// Feed-forward output.
    pub ff_out: Linear,
}

impl DilatedAttentionBlock {
    /// A block of width `d` with `heads` heads and `slots` key slots.
    pub fn new(d: usize, heads: usize, slots: usize, device: &Device) -> Self {
        DilatedAttentionBlock {
            norm_attn: LayerNormConfig::new(d).init(device),
            qkv: LinearConfig::new(d, 3 * d).init(device),
            out: LinearConfig::new(d, d).init(device),
            slot_bias: Param::from_tensor(Tensor::zeros([heads, slots], device)),
            norm_ff: LayerNormConfig::new(d).init(device),
            ff_in: GatedLinear::new(d, d, device),
            ff_out: LinearConfig::new(d, d).init(device),
        }
    }

    /// Number of heads.
    pub fn heads(&self) -> usize {
        self.slot_bias.dims()[0]
    }

    /// `x: [batch, len, d]`; `keys`: chunk row of every (query, slot) key, `[len * slots]`;
    /// `absent`: 0 where the slot holds a key, [`ABSENT`] where not, `[len, slots]`.
    /// `index` is the block's place in the model (for `probe`).
    pub fn forward(
        &self,
        x: Tensor<3>,
        keys: Tensor<1, Int>,
        absent: Tensor<2>,
        index: usize,
        probe: &mut dyn Probe,
    ) -> Tensor<3> {
        let [b, l, d] = x.dims();
        let h = self.heads();
        let dh = d / h;
        let s = self.slot_bias.dims()[1];
        let qkv = self.qkv.forward(self.norm_attn.forward(x.clone()));
        let split = |i: usize| {
            qkv.clone()
                .narrow(2, i * d, d)
                .reshape([b, l, h, dh])
                .swap_dims(1, 2)
        };
        for (i, tap) in [Tap::Query(index), Tap::Key(index), Tap::Value(index)]
            .into_iter()
            .enumerate()
        {
            probe.record(tap, &qkv.clone().narrow(2, i * d, d));
        }
        let q = split(0);
        // Gather each query's keys and values by slot: [b, h, l, s, dh]. The gather picks
        // whole rows of `[l, b * d]` (one row per chunk position): burn-flex copies and
        // scatters rows of a 2-D tensor at once but walks a 4-D one element by element, and
        // that scatter (the gather's gradient) was a fifth of a training step. The same
        // values in the same order of summation: the same weights.
        let gather = |i: usize| {
            qkv.clone()
                .narrow(2, i * d, d)
                .swap_dims(0, 1)
                .reshape([l, b * d])
                .select(0, keys.clone())
                .reshape([l, s, b, h, dh])
                .permute([2, 3, 0, 1, 4])
        };
        let (kg, vg) = (gather(1), gather(2));
        let scores = (q.unsqueeze_dim::<5>(3) * kg)
            .sum_dim(4)
            .reshape([b, h, l, s])
            .div_scalar((dh as f32).sqrt());
        let bias = self.slot_bias.val().reshape([1, h, 1, s]) + absent.reshape([1, 1, l, s]);
        let att = softmax(scores + bias, 3);
        let o = (att.unsqueeze_dim::<5>(4) * vg)
            .sum_dim(3)
            .reshape([b, h, l, dh])
            .swap_dims(1, 2)
            .reshape([b, l, d]);
        let ao = self.out.forward(o);
        probe.record(Tap::AttnOut(index), &ao);
        let x = x + ao;
        probe.record(Tap::AfterAttn(index), &x);
        let (a, b) = split_gate(self.ff_in.proj.forward(self.norm_ff.forward(x.clone())));
        probe.record(Tap::FfA(index), &a);
        probe.record(Tap::FfB(index), &b);
        let g = a * sigmoid(b);
        probe.record(Tap::FfGate(index), &g);
        let ff = self.ff_out.forward(g);
        probe.record(Tap::FfOut(index), &ff);
        x + ff
    }
}

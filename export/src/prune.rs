//! Magnitude pruning with short fine-tuning: masks computed on the matrices as the quantizer
//! sees them (layer-norm gains folded in), then the float model trained a few steps with the
//! masks re-applied after every step, so the remaining weights make up for the removed ones.
//! Quantizing the fine-tuned model prunes exactly the masked weights (they are the zeros).

use burn::nn::Linear;
use burn::tensor::{Tensor, TensorData};
use host_trainer::model::PiLongNet;

use crate::quantize::{MIN_PRUNED_COLS, RealLinear};

/// A prunable matrix of the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Which {
    Project,
    Qkv(usize),
    Out(usize),
    FfIn(usize),
    FfOut(usize),
    FusionGate,
    ResidualIn,
}

/// Keep-masks per prunable matrix, in burn's `[in, out]` layout (1 keeps, 0 prunes).
pub struct Masks(Vec<(Which, Vec<f32>)>);

fn linear_mut(m: &mut PiLongNet, which: Which) -> &mut Linear {
    match which {
        Which::Project => &mut m.cnn.project,
        Which::Qkv(i) => &mut m.blocks[i].qkv,
        Which::Out(i) => &mut m.blocks[i].out,
        Which::FfIn(i) => &mut m.blocks[i].ff_in.proj,
        Which::FfOut(i) => &mut m.blocks[i].ff_out,
        Which::FusionGate => &mut m.fusion.gate,
        Which::ResidualIn => &mut m.head.residual_in,
    }
}

/// The matrices [`crate::quantize::QModel::build`] prunes, as it sees them.
fn prunable(model: &PiLongNet) -> Vec<(Which, RealLinear)> {
    let mut out = vec![(Which::Project, RealLinear::of(&model.cnn.project))];
    for (i, b) in model.blocks.iter().enumerate() {
        out.push((
            Which::Qkv(i),
            RealLinear::of(&b.qkv).after_norm(&b.norm_attn),
        ));
        out.push((Which::Out(i), RealLinear::of(&b.out)));
        out.push((
            Which::FfIn(i),
            RealLinear::of(&b.ff_in.proj).after_norm(&b.norm_ff),
        ));
        out.push((Which::FfOut(i), RealLinear::of(&b.ff_out)));
    }
    out.push((Which::FusionGate, RealLinear::of(&model.fusion.gate)));
    out.push((Which::ResidualIn, RealLinear::of(&model.head.residual_in)));
    out.retain(|(_, l)| l.cols >= MIN_PRUNED_COLS);
    out
}

/// The masks of magnitude pruning at `sparsity`.
pub fn masks(model: &PiLongNet, sparsity: f64) -> Masks {
    Masks(
        prunable(model)
            .into_iter()
            .map(|(which, l)| {
                let keep = l.keep_mask(sparsity);
                // Row-major [out, in] to burn's [in, out].
                let mut m = vec![0.0f32; keep.len()];
                for r in 0..l.rows {
                    for j in 0..l.cols {
                        m[j * l.rows + r] = f32::from(u8::from(keep[r * l.cols + j]));
                    }
                }
                (which, m)
            })
            .collect(),
    )
}

/// `model` with every masked weight set to zero (a new leaf where the weight was trainable).
pub fn apply(mut model: PiLongNet, masks: &Masks) -> PiLongNet {
    for (which, mask) in &masks.0 {
        let l = linear_mut(&mut model, *which);
        let dims = l.weight.dims();
        l.weight = l.weight.clone().map(|t| {
            let trainable = t.is_require_grad();
            let m = Tensor::<2>::from_data(TensorData::new(mask.clone(), dims), &t.device());
            let pruned = (t * m).detach();
            if trainable {
                pruned.require_grad()
            } else {
                pruned
            }
        });
    }
    model
}

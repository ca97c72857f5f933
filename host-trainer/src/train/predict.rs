//! Inference over a range of a prepared line: cut into the data pipeline's causal chunks
//! (full receptive field where history exists, the segment's own history at a file start or
//! after a gap, indices counted from the segment start), so a row's prediction is what a
//! streaming engine restarted at each gap computes for it.

use burn::tensor::{Device, Tensor, TensorData};
use std::ops::Range;

use super::batch::Prepared;
use crate::data::causal_chunks;
use crate::model::{PiLongNet, SensorId};

/// Outputs chunk length used for inference.
const CHUNK_OUTPUTS: usize = 1024;

/// Per-row outputs over a range (normalised units).
#[derive(Clone, Debug, Default)]
pub struct Predictions {
    /// Calibrated value per row.
    pub y: Vec<f32>,
    /// Drift state per row.
    pub delta: Vec<f32>,
    /// Finite-difference sensitivity to the principal channel, when asked for.
    pub sensitivity: Vec<f32>,
    /// Fused features, row-major `[rows, d]`, when asked for.
    pub z: Vec<f32>,
}

/// Predicts the rows of `range` with device `dev`'s correction. `nudge` adds the sensitivity
/// `(y(principal + eps) - y) / eps`; `keep_z` keeps the fused features.
pub fn predict(
    model: &PiLongNet,
    p: &Prepared,
    range: Range<usize>,
    sensor: SensorId,
    nudge: Option<f32>,
    keep_z: bool,
    device: &Device,
) -> Predictions {
    let rf = model.receptive_field();
    let c = p.channels;
    let mut out = Predictions::default();
    for chunk in causal_chunks(range, &p.segments, rf, CHUNK_OUTPUTS) {
        let n = chunk.output.len();
        let len = chunk.input().len();
        // Index of the first input row within its segment: the dilation pattern needs it.
        let start = chunk.index_of_first();
        let window = p.chunk_input(&chunk);
        let run = |data: Vec<f32>| {
            let x = Tensor::<3>::from_data(TensorData::new(data, [1, len, c]), device);
            model.forward(x, start, sensor)
        };
        let base = run(window.clone());
        let y: Vec<f32> = tail(base.y, n);
        if let Some(eps) = nudge {
            let mut shifted = window;
            for row in shifted.chunks_mut(c) {
                row[0] += eps;
            }
            let y2 = tail(run(shifted).y, n);
            out.sensitivity
                .extend(y2.iter().zip(&y).map(|(a, b)| (a - b) / eps));
        }
        out.delta.extend(tail(base.delta, n));
        if keep_z {
            let d = model.config.d_model;
            let z = base.z.narrow(1, len - n, n).reshape([n * d]);
            out.z
                .extend(z.into_data().try_to_vec::<f32>().unwrap_or_default());
        }
        out.y.extend(y);
    }
    out
}

/// The last `n` values of a `[1, len]` tensor.
fn tail(t: Tensor<2>, n: usize) -> Vec<f32> {
    let [_, len] = t.dims();
    t.narrow(1, len - n, n)
        .into_data()
        .try_to_vec::<f32>()
        .unwrap_or_default()
}

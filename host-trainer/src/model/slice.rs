//! A narrower copy of a trained model: in every layer the units of largest weight norm kept,
//! consistently along the residual stream, as the starting point of a distilled student.
//!
//! Why: a student distilled from random weights ends 0.13-0.45 of its teacher's RMSE away from
//! it on the `edge` runs (docs/results.md), another model whose test ratio moves with how the
//! two models' errors correlate. A student cut out of the teacher starts from the teacher's own
//! features; distillation then only repairs what the cut removed.

use burn::module::Param;
use burn::nn::{LayerNorm, Linear};
use burn::tensor::{Device, Tensor, TensorData};

use super::{ModelConfig, PiLongNet};

/// A linear layer's weights `[d_in, d_out]` (row-major) and bias, on the host.
struct Weights {
    cols: usize,
    w: Vec<f32>,
    b: Option<Vec<f32>>,
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

impl Weights {
    fn of(l: &Linear) -> Weights {
        Weights {
            cols: l.weight.dims()[1],
            w: values(l.weight.val()),
            b: l.bias.as_ref().map(|b| values(b.val())),
        }
    }

    /// Sum of squares of input row `i`.
    fn row(&self, i: usize) -> f32 {
        self.w[i * self.cols..(i + 1) * self.cols]
            .iter()
            .map(|x| x * x)
            .sum()
    }

    /// Sum of squares of output column `j`.
    fn col(&self, j: usize) -> f32 {
        self.w
            .iter()
            .skip(j)
            .step_by(self.cols)
            .map(|x| x * x)
            .sum()
    }

    /// The layer restricted to input rows `rows` and output columns `cols`, into `into`.
    fn take(&self, rows: &[usize], cols: &[usize], into: &mut Linear, device: &Device) {
        let w: Vec<f32> = rows
            .iter()
            .flat_map(|&i| cols.iter().map(move |&j| self.w[i * self.cols + j]))
            .collect();
        into.weight = Param::from_tensor(Tensor::from_data(
            TensorData::new(w, [rows.len(), cols.len()]),
            device,
        ));
        if let (Some(b), Some(_)) = (&self.b, &into.bias) {
            let b: Vec<f32> = cols.iter().map(|&j| b[j]).collect();
            into.bias = Some(Param::from_tensor(Tensor::from_data(
                TensorData::new(b, [cols.len()]),
                device,
            )));
        }
    }
}

fn take_vec(v: &[f32], idx: &[usize], device: &Device) -> Param<Tensor<1>> {
    let v: Vec<f32> = idx.iter().map(|&i| v[i]).collect();
    let n = v.len();
    Param::from_tensor(Tensor::from_data(TensorData::new(v, [n]), device))
}

fn take_norm(from: &LayerNorm, idx: &[usize], into: &mut LayerNorm, device: &Device) {
    into.gamma = take_vec(&values(from.gamma.val()), idx, device);
    if let (Some(b), Some(_)) = (&from.beta, &into.beta) {
        into.beta = Some(take_vec(&values(b.val()), idx, device));
    }
}

/// The `k` indices of the largest `scores`, ascending.
fn top(scores: &[f32], k: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    idx.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    idx.truncate(k);
    idx.sort_unstable();
    idx
}

/// `idx` and `idx + offset`, in that order (the two halves of a gate, or q, k and v).
fn halves(idx: &[usize], offsets: &[usize]) -> Vec<usize> {
    offsets
        .iter()
        .flat_map(|&o| idx.iter().map(move |&i| i + o))
        .collect()
}

/// Whether `teacher` can be cut to `config`: the same heads, kernels, blocks and inputs, no
/// LSTM, no width larger.
fn cuttable(teacher: &PiLongNet, config: &ModelConfig) -> bool {
    let t = &teacher.config;
    t.heads == config.heads
        && t.kernels == config.kernels
        && t.blocks == config.blocks
        && t.channels == config.channels
        && teacher.lstm.is_none()
        && t.lstm_context == config.lstm_context
        && config.d_model <= t.d_model
        && config.cnn_width <= t.cnn_width
        && config.residual_hidden <= t.residual_hidden
}

/// `teacher` cut to `config`'s widths, or `None` where the cut does not apply (another head
/// count, the LSTM baseline, other kernels or blocks). Every parameter is the teacher's (cut),
/// so nothing is drawn.
pub fn sliced(teacher: &PiLongNet, config: &ModelConfig, device: &Device) -> Option<PiLongNet> {
    if !cuttable(teacher, config) {
        return None;
    }
    let mut s = PiLongNet::new(config, device);
    let keep = top(&stream_scores(teacher), config.d_model);
    cut_cnn(teacher, &mut s, &keep, device);
    cut_blocks(teacher, &mut s, &keep, device);
    cut_fusion_and_head(teacher, &mut s, &keep, device);
    s.eta = teacher.eta.clone();
    Some(s)
}

/// Per dimension of the residual stream: the squared weights of every matrix that reads or
/// writes it.
fn stream_scores(teacher: &PiLongNet) -> Vec<f32> {
    let d = teacher.config.d_model;
    let project = Weights::of(&teacher.cnn.project);
    let fusion = Weights::of(&teacher.fusion.gate);
    let head = [
        Weights::of(&teacher.head.value),
        Weights::of(&teacher.head.residual_in),
        Weights::of(&teacher.head.drift),
    ];
    let blocks: Vec<[Weights; 4]> = teacher.blocks.iter().map(block_weights).collect();
    (0..d)
        .map(|i| {
            project.col(i)
                + fusion.row(i)
                + fusion.row(d + i)
                + fusion.col(i)
                + head.iter().map(|h| h.row(i)).sum::<f32>()
                + blocks
                    .iter()
                    .map(|[qkv, out, ff_in, ff_out]| {
                        qkv.row(i) + out.col(i) + ff_in.row(i) + ff_out.col(i)
                    })
                    .sum::<f32>()
        })
        .collect()
}

fn block_weights(b: &super::attention::DilatedAttentionBlock) -> [Weights; 4] {
    [
        Weights::of(&b.qkv),
        Weights::of(&b.out),
        Weights::of(&b.ff_in.proj),
        Weights::of(&b.ff_out),
    ]
}

/// The CNN streams' gate units of largest weights, and the projection's rows they feed.
fn cut_cnn(teacher: &PiLongNet, s: &mut PiLongNet, keep: &[usize], device: &Device) {
    let (w, w2) = (teacher.config.cnn_width, s.config.cnn_width);
    let project = Weights::of(&teacher.cnn.project);
    let channels: Vec<usize> = (0..teacher.config.channels).collect();
    let mut project_rows = Vec::new();
    for (k, (from, into)) in teacher
        .cnn
        .streams
        .iter()
        .zip(&mut s.cnn.streams)
        .enumerate()
    {
        let pw = Weights::of(&from.pointwise);
        let score: Vec<f32> = (0..w)
            .map(|u| pw.col(u) + pw.col(w + u) + project.row(k * w + u))
            .collect();
        let units = halves(&top(&score, w2), &[0, w]);
        into.depthwise = Param::from_tensor(from.depthwise.val());
        into.depthwise_bias = Param::from_tensor(from.depthwise_bias.val());
        pw.take(&channels, &units, &mut into.pointwise, device);
        take_norm(&from.norm, &units, &mut into.norm, device);
        project_rows.extend(units.iter().take(w2).map(|u| k * w + u));
    }
    project.take(&project_rows, keep, &mut s.cnn.project, device);
}

/// Per block: per head the inner dimensions of largest q, k, v and output weights, and the
/// feed-forward units of largest weights.
fn cut_blocks(teacher: &PiLongNet, s: &mut PiLongNet, keep: &[usize], device: &Device) {
    let (d, d2) = (teacher.config.d_model, s.config.d_model);
    let heads = teacher.config.heads.max(1);
    let (dh, dh2) = (d / heads, d2 / heads);
    for (from, into) in teacher.blocks.iter().zip(&mut s.blocks) {
        let [qkv, out, ff_in, ff_out] = block_weights(from);
        let inner: Vec<usize> = (0..heads)
            .flat_map(|h| {
                let score: Vec<f32> = (h * dh..(h + 1) * dh)
                    .map(|j| qkv.col(j) + qkv.col(d + j) + qkv.col(2 * d + j) + out.row(j))
                    .collect();
                top(&score, dh2).into_iter().map(move |j| h * dh + j)
            })
            .collect();
        qkv.take(keep, &halves(&inner, &[0, d, 2 * d]), &mut into.qkv, device);
        out.take(&inner, keep, &mut into.out, device);
        into.slot_bias = Param::from_tensor(from.slot_bias.val());
        take_norm(&from.norm_attn, keep, &mut into.norm_attn, device);
        take_norm(&from.norm_ff, keep, &mut into.norm_ff, device);
        let score: Vec<f32> = (0..d)
            .map(|u| ff_in.col(u) + ff_in.col(d + u) + ff_out.row(u))
            .collect();
        let units = top(&score, d2);
        ff_in.take(keep, &halves(&units, &[0, d]), &mut into.ff_in.proj, device);
        ff_out.take(&units, keep, &mut into.ff_out, device);
    }
}

/// The fusion gate on the kept stream, the head's rows and its hidden units of largest
/// weights.
fn cut_fusion_and_head(teacher: &PiLongNet, s: &mut PiLongNet, keep: &[usize], device: &Device) {
    let d = teacher.config.d_model;
    Weights::of(&teacher.fusion.gate).take(
        &halves(keep, &[0, d]),
        keep,
        &mut s.fusion.gate,
        device,
    );
    let residual_in = Weights::of(&teacher.head.residual_in);
    let residual_out = Weights::of(&teacher.head.residual_out);
    let score: Vec<f32> = (0..teacher.config.residual_hidden)
        .map(|r| residual_in.col(r) + residual_out.row(r))
        .collect();
    let hidden = top(&score, s.config.residual_hidden);
    Weights::of(&teacher.head.value).take(keep, &[0], &mut s.head.value, device);
    residual_in.take(keep, &hidden, &mut s.head.residual_in, device);
    residual_out.take(&hidden, &[0], &mut s.head.residual_out, device);
    Weights::of(&teacher.head.drift).take(keep, &[0], &mut s.head.drift, device);
}

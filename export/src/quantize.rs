//! From the float model to the integer payload: scales, folding, pruning, int8 weights.
//!
//! Every activation the engine holds as int16 gets one real scale from its calibrated range
//! ([`crate::calibrate::Ranges`]) with [`HEADROOM`]; weights get one int8 scale per output
//! row. Layer norms followed by a linear layer have `gamma`/`beta` folded into it; the device's
//! gain and offset and the reference denormalisation are folded into the value head; inputs
//! of different scales entering one layer have the ratio folded into its columns. The owned
//! buffers here are what the blob's borrowed [`firmware_core::model::Model`] points into.

use burn::tensor::Tensor;
use firmware_core::layers::{Add, Gate, I16s, I32s, Linear, Matrix, Mults, PerChannel, Table};
use firmware_core::lut;
use firmware_core::model::{
    Block, Branch, Correction, Fusion, Head, Input, Model, Monitors, Physics, SCORE_FRAC_BITS,
    Stream,
};
use firmware_core::quant::{Multiplier, NORM_FRAC_BITS};
use host_trainer::model::{PiLongNet, Tap};
use host_trainer::select::Shipped;

use crate::calibrate::Ranges;

/// Calibrated range times this is what an int16 activation covers.
pub const HEADROOM: f64 = 2.0;
/// Epsilon of every layer norm of the float model (burn's default, which it is built with).
pub const LN_EPS: f64 = 1e-5;
/// Magnitude of the largest accepted quantized input.
pub const INPUT_LIMIT: i16 = 32000;
/// Matrices with fewer columns are never pruned.
pub const MIN_PRUNED_COLS: usize = 16;
/// Consecutive refused readings the engine bridges unless `calib export --bridge-max` says
/// otherwise: an isolated fault or two costs no warm-up, a longer outage restarts.
pub const DEFAULT_BRIDGE_MAX: u8 = 3;
/// Table output scale: 1.0 is stored as this.
const ONE_Q15: f64 = 32767.0;

/// Values of a float tensor.
pub fn values<const N: usize>(t: Tensor<N>) -> Vec<f64> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default()
        .into_iter()
        .map(f64::from)
        .collect()
}

fn le16(v: &[i16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn le32(v: &[i32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn mults(v: &[Multiplier]) -> Vec<u8> {
    v.iter()
        .flat_map(|m| {
            let mut b = m.multiplier.to_le_bytes().to_vec();
            b.push(m.shift as u8);
            b
        })
        .collect()
}

fn round_i32(v: f64) -> i32 {
    v.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

/// A real linear map `out[r] = sum_j w[r][j] x[j] + b[r]`, row-major, before quantization.
#[derive(Clone, Debug, PartialEq)]
pub struct RealLinear {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Weights `[rows, cols]`.
    pub w: Vec<f64>,
    /// Bias per row.
    pub b: Vec<f64>,
}

impl RealLinear {
    /// burn's `Linear` (weight stored `[in, out]`).
    pub fn of(l: &burn::nn::Linear) -> RealLinear {
        let [cols, rows] = l.weight.dims();
        let wt = values(l.weight.val());
        let mut w = vec![0.0; rows * cols];
        for j in 0..cols {
            for r in 0..rows {
                w[r * cols + j] = wt[j * rows + r];
            }
        }
        let b = l
            .bias
            .as_ref()
            .map_or_else(|| vec![0.0; rows], |b| values(b.val()));
        RealLinear { rows, cols, w, b }
    }

    /// `self(gamma * n + beta)`: a layer norm's affine part folded into this layer.
    pub fn after_norm(mut self, norm: &burn::nn::LayerNorm) -> RealLinear {
        let gamma = values(norm.gamma.val());
        let beta = norm
            .beta
            .as_ref()
            .map_or_else(|| vec![0.0; self.cols], |b| values(b.val()));
        for r in 0..self.rows {
            let row = &mut self.w[r * self.cols..(r + 1) * self.cols];
            self.b[r] += row.iter().zip(&beta).map(|(w, b)| w * b).sum::<f64>();
            for (w, g) in row.iter_mut().zip(&gamma) {
                *w *= g;
            }
        }
        self
    }

    /// Rows `range` only.
    pub fn rows(&self, range: std::ops::Range<usize>) -> RealLinear {
        RealLinear {
            rows: range.len(),
            cols: self.cols,
            w: self.w[range.start * self.cols..range.end * self.cols].to_vec(),
            b: self.b[range].to_vec(),
        }
    }

    /// Which weights magnitude pruning at `sparsity` keeps (row-major, like `w`): all but
    /// the `sparsity` share of smallest magnitudes.
    pub fn keep_mask(&self, sparsity: f64) -> Vec<bool> {
        let mut keep = vec![true; self.w.len()];
        if sparsity <= 0.0 || self.w.is_empty() {
            return keep;
        }
        let mut order: Vec<usize> = (0..self.w.len()).collect();
        // Smallest magnitude first; ties in index order, so the mask is deterministic.
        order.sort_by(|&a, &b| self.w[a].abs().total_cmp(&self.w[b].abs()).then(a.cmp(&b)));
        let k = ((sparsity.min(1.0) * self.w.len() as f64).floor() as usize).min(self.w.len());
        for &i in &order[..k] {
            keep[i] = false;
        }
        keep
    }

    /// Zeroes the `sparsity` share of smallest-magnitude weights (magnitude pruning).
    pub fn prune(&mut self, sparsity: f64) {
        let keep = self.keep_mask(sparsity);
        for (w, keep) in self.w.iter_mut().zip(keep) {
            if !keep {
                *w = 0.0;
            }
        }
    }
}

/// An owned quantized linear layer (what a blob's [`Linear`] borrows).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QLinear {
    rows: u16,
    cols: u16,
    values: Vec<u8>,
    mask: Vec<u8>,
    row_start: Vec<u8>,
    bias: Vec<u8>,
    mult: Vec<u8>,
}

impl QLinear {
    /// Quantizes `l` whose column `j` has input scale `col_scale[j]` into outputs of scale
    /// `out_scale[r]`; stores the matrix pruned when that is smaller.
    pub fn new(l: &RealLinear, col_scale: &[f64], out_scale: &[f64]) -> QLinear {
        let (w, bias, m) = quantize_rows(l, |_, j| col_scale[j], |r| out_scale[r]);
        let dense_len = l.rows * l.cols;
        let stride = Matrix::mask_stride(l.cols);
        let nnz = w.iter().filter(|&&v| v != 0).count();
        let sparse_len = nnz + l.rows * stride + 4 * (l.rows + 1);
        let (values, mask, row_start) = if sparse_len < dense_len {
            let mut mask = vec![0u8; l.rows * stride];
            let mut values = Vec::with_capacity(nnz);
            let mut starts = vec![0i32];
            for r in 0..l.rows {
                for c in 0..l.cols {
                    let v = w[r * l.cols + c];
                    if v != 0 {
                        mask[r * stride + c / 8] |= 1 << (c % 8);
                        values.push(v as u8);
                    }
                }
                starts.push(values.len() as i32);
            }
            (values, mask, le32(&starts))
        } else {
            (w.iter().map(|&v| v as u8).collect(), Vec::new(), Vec::new())
        };
        QLinear {
            rows: l.rows as u16,
            cols: l.cols as u16,
            values,
            mask,
            row_start,
            bias: le32(&bias),
            mult: mults(&m),
        }
    }

    /// The borrowed view stored in the blob.
    pub fn view(&self) -> Linear<'_> {
        Linear {
            w: Matrix {
                rows: self.rows,
                cols: self.cols,
                values: &self.values,
                mask: &self.mask,
                row_start: I32s(&self.row_start),
            },
            bias: I32s(&self.bias),
            mult: Mults(&self.mult),
        }
    }
}

/// Per-row int8 quantization: weight scale `max |w s_in| / 127` per row, bias in accumulator
/// units, multiplier `row scale / s_out`.
fn quantize_rows(
    l: &RealLinear,
    col_scale: impl Fn(usize, usize) -> f64,
    out_scale: impl Fn(usize) -> f64,
) -> (Vec<i8>, Vec<i32>, Vec<Multiplier>) {
    let mut w = vec![0i8; l.rows * l.cols];
    let mut bias = Vec::with_capacity(l.rows);
    let mut m = Vec::with_capacity(l.rows);
    for r in 0..l.rows {
        let eff: Vec<f64> = (0..l.cols)
            .map(|j| l.w[r * l.cols + j] * col_scale(r, j))
            .collect();
        let max = eff.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let unit = if max > 0.0 { max / 127.0 } else { 1e-12 };
        for j in 0..l.cols {
            w[r * l.cols + j] = (eff[j] / unit).round().clamp(-127.0, 127.0) as i8;
        }
        bias.push(round_i32(l.b[r] / unit));
        m.push(Multiplier::from_real(unit / out_scale(r)));
    }
    (w, bias, m)
}

/// An owned per-channel layer (depthwise convolution or layer-norm affine).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QPerChannel {
    channels: u16,
    taps: u16,
    w: Vec<u8>,
    bias: Vec<u8>,
    mult: Vec<u8>,
}

impl QPerChannel {
    /// `l` has one row per channel and one column per tap; channel `r` has input scale
    /// `in_scale[r]` and output scale `out_scale[r]`.
    pub fn new(l: &RealLinear, in_scale: &[f64], out_scale: &[f64]) -> QPerChannel {
        let (w, bias, m) = quantize_rows(l, |r, _| in_scale[r], |r| out_scale[r]);
        QPerChannel {
            channels: l.rows as u16,
            taps: l.cols as u16,
            w: w.iter().map(|&v| v as u8).collect(),
            bias: le32(&bias),
            mult: mults(&m),
        }
    }

    /// The borrowed view stored in the blob.
    pub fn view(&self) -> PerChannel<'_> {
        PerChannel {
            channels: self.channels,
            taps: self.taps,
            w: &self.w,
            bias: I32s(&self.bias),
            mult: Mults(&self.mult),
        }
    }
}

/// An owned lookup table.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QTable(Vec<u8>);

impl QTable {
    /// `f` over the int16 inputs of scale `scale`, outputs with 1.0 as 32767.
    pub fn new(f: impl Fn(f64) -> f64, scale: f64) -> QTable {
        QTable(le16(&lut::build(f, scale, ONE_Q15)))
    }
    /// The borrowed view stored in the blob.
    pub fn view(&self) -> Table<'_> {
        Table(I16s(&self.0))
    }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// The owned parts of one CNN stream.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QStream {
    depthwise: QPerChannel,
    pointwise: QLinear,
    norm_eps: u64,
    affine: QPerChannel,
    sigmoid: QTable,
    gate_mult: Multiplier,
}

/// The owned parts of one attention block.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QBlock {
    branches: Vec<Branch>,
    heads: u16,
    norm_eps: u64,
    qkv: QLinear,
    score: Multiplier,
    slot_bias: Vec<u8>,
    out: QLinear,
    add_attn: Add,
    ff_eps: u64,
    ff_in: QLinear,
    ff_sigmoid: QTable,
    ff_gate_mult: Multiplier,
    ff_out: QLinear,
    add_ff: Add,
}

/// Everything the blob payload borrows from, plus the scales the host needs to interpret
/// the engine's integers (fused feature, inputs).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct QModel {
    dt_ms: u32,
    /// Consecutive refused readings the engine bridges (`Input::bridge_max`).
    pub bridge_max: u8,
    /// The run's identity (`Model::run_id`).
    pub run_id: u64,
    mean_q16: Vec<u8>,
    in_scale_mults: Vec<u8>,
    nudge: i16,
    streams: Vec<QStream>,
    project: QLinear,
    blocks: Vec<QBlock>,
    fusion_gate: QLinear,
    fusion_sigmoid: QTable,
    fusion_long: Multiplier,
    fusion_local: Multiplier,
    value: QLinear,
    residual_in: QLinear,
    tanh: QTable,
    residual_out: QLinear,
    drift: QLinear,
    drift_to_value: Multiplier,
    value_offset_q16: i32,
    exp: QTable,
    physics: Physics,
    /// Alarm thresholds (set after the engine has run on validation data).
    pub monitors: Monitors<'static>,
    centroids: Vec<u8>,
    /// The step detector's noise model (`Monitors::step_noise`), little endian.
    pub step_noise: Vec<u8>,
    /// The step detector's predictor weights (Q12), little endian.
    pub step_predictor: Vec<u8>,
    /// Scale of the fused feature's int16 values.
    pub z_scale: f64,
    /// Scale of every input channel's int16 values (normalised units).
    pub input_scale: Vec<f64>,
    /// What the run ships on top of the network (the network alone unless set).
    pub correction: QCorrection,
}

/// [`firmware_core::model::Correction`] before it is borrowed into a payload.
#[derive(Clone, Debug, PartialEq)]
pub struct QCorrection {
    linear_q15: i32,
    network_q15: i32,
    offset_q16: i32,
    shift: u8,
    weights: Vec<u8>,
    lags: Vec<u8>,
}

impl Default for QCorrection {
    fn default() -> Self {
        QCorrection::network()
    }
}

impl QCorrection {
    /// The network alone (also the default).
    pub fn network() -> QCorrection {
        QCorrection {
            linear_q15: 0,
            network_q15: 1 << 15,
            offset_q16: 0,
            shift: 0,
            weights: Vec::new(),
            lags: Vec::new(),
        }
    }

    /// The correction of what a run ships, for int16 inputs `x_c` standing for the
    /// engineering value `center_c + x_c * unit_c`.
    pub fn of(shipped: &Shipped, center: &[f64], unit: &[f64]) -> QCorrection {
        let (lin, network) = match shipped {
            Shipped::Neural => return QCorrection::network(),
            Shipped::Classical { correction } => (correction, 0.0),
            Shipped::Residual { base, weight } => (base, *weight),
        };
        // y = a + sum w_c (center_c + x_c u_c) + sum l_k (center_0 + x_0(t-k) u_0).
        let offset = lin.intercept
            + lin
                .weights
                .iter()
                .zip(center)
                .map(|(w, m)| w * m)
                .sum::<f64>()
            + center[0] * lin.lags.iter().sum::<f64>();
        let coef: Vec<f64> = lin
            .weights
            .iter()
            .zip(unit)
            .map(|(w, u)| w * u * Q16)
            .collect();
        let lag_coef: Vec<f64> = lin.lags.iter().map(|l| l * unit[0] * Q16).collect();
        let largest = coef
            .iter()
            .chain(&lag_coef)
            .fold(0.0f64, |m, c| m.max(c.abs()));
        // The most fractional bits that keep every weight within 2^30.
        let mut shift = 0u8;
        while shift < 40 && largest * 2f64.powi(i32::from(shift) + 1) <= f64::from(1u32 << 30) {
            shift += 1;
        }
        let q = |v: &[f64]| -> Vec<i32> {
            v.iter()
                .map(|c| round_i32(c * 2f64.powi(i32::from(shift))))
                .collect()
        };
        QCorrection {
            linear_q15: 1 << 15,
            network_q15: round_i32(network * f64::from(1u32 << 15)),
            offset_q16: round_i32(offset * Q16),
            shift,
            weights: le32(&q(&coef)),
            lags: le32(&q(&lag_coef)),
        }
    }

    fn view(&self) -> Correction<'_> {
        Correction {
            linear_q15: self.linear_q15,
            network_q15: self.network_q15,
            offset_q16: self.offset_q16,
            shift: self.shift,
            weights: I32s(&self.weights),
            lags: I32s(&self.lags),
        }
    }
}

/// `2^16`: Q16.16 engineering units per unit.
const Q16: f64 = 65_536.0;

/// What quantization needs besides the model and the ranges.
#[derive(Clone, Debug)]
pub struct QuantizeInputs<'a> {
    /// Channel normalisation centres (engineering units; the run's `NormStats`).
    pub center: &'a [f64],
    /// Channel normalisation scales.
    pub scale: &'a [f64],
    /// Reference centre and scale.
    pub reference: (f64, f64),
    /// Largest accepted |normalised input| per channel.
    pub input_limit: &'a [f64],
    /// `alpha`, `beta`, `tau_s`, `kappa` of that device.
    pub eta: [f64; 4],
    /// Sampling interval, seconds.
    pub dt_s: f64,
    /// Nudge of the principal channel for the probe (normalised units).
    pub nudge: f64,
    /// Stratum centroids of the fused feature (float).
    pub centroids: &'a [Vec<f32>],
    /// Share of weights pruned per matrix.
    pub sparsity: f64,
}

/// What every layer's quantization needs: the activation scales, the inputs' scales, the
/// pruning share.
struct Quantizer<'q> {
    ranges: &'q Ranges,
    q: &'q QuantizeInputs<'q>,
    input_scale: Vec<f64>,
    /// The layer norm's output scale, for every width a layer takes it at.
    norm_in: Vec<f64>,
}

impl Quantizer<'_> {
    /// The scale of activation `tap`.
    fn s(&self, tap: Tap) -> f64 {
        self.ranges.scale(tap, HEADROOM)
    }

    /// `l` pruned to the share asked for. Narrow layers (the CNN's pointwise mixing of a
    /// handful of channels) lose whole inputs when pruned: they stay dense.
    fn prune(&self, mut l: RealLinear) -> RealLinear {
        if l.cols >= MIN_PRUNED_COLS {
            l.prune(self.q.sparsity);
        }
        l
    }

    /// A layer norm's epsilon in the squared units of an input at `scale`.
    fn eps(scale: f64) -> u64 {
        ((LN_EPS / (scale * scale)).round() as u64).max(1)
    }

    /// The CNN streams, and the scale of every column of their concatenation.
    fn streams(&self, model: &PiLongNet) -> (Vec<QStream>, Vec<f64>) {
        let c = model.config.channels;
        let mut streams = Vec::new();
        let mut project_col_scale = Vec::new();
        for (i, st) in model.cnn.streams.iter().enumerate() {
            let k = st.kernel();
            let dw = RealLinear {
                rows: c,
                cols: k,
                w: values(st.depthwise.val()),
                b: values(st.depthwise_bias.val()),
            };
            let s_dw = self.s(Tap::Depthwise(i));
            let pw = self.prune(RealLinear::of(&st.pointwise));
            let two_w = pw.rows;
            let w = two_w / 2;
            let s_pw = self.s(Tap::Pointwise(i));
            let gamma = values(st.norm.gamma.val());
            let beta = st
                .norm
                .beta
                .as_ref()
                .map_or_else(|| vec![0.0; two_w], |b| values(b.val()));
            let affine = RealLinear {
                rows: two_w,
                cols: 1,
                w: gamma,
                b: beta,
            };
            let (s_a, s_b) = (self.s(Tap::StreamA(i)), self.s(Tap::StreamB(i)));
            let ab_scale: Vec<f64> = (0..two_w).map(|r| if r < w { s_a } else { s_b }).collect();
            let s_g = self.s(Tap::StreamGate(i));
            project_col_scale.extend(std::iter::repeat_n(s_g, w));
            streams.push(QStream {
                depthwise: QPerChannel::new(&dw, &self.input_scale, &vec![s_dw; c]),
                pointwise: QLinear::new(&pw, &vec![s_dw; c], &vec![s_pw; two_w]),
                norm_eps: Self::eps(s_pw),
                affine: QPerChannel::new(&affine, &self.norm_in, &ab_scale),
                sigmoid: QTable::new(sigmoid, s_b),
                gate_mult: Multiplier::from_real(s_a / ONE_Q15 / s_g),
            });
        }
        (streams, project_col_scale)
    }

    /// Attention block `i` of `model`, whose input has scale `s_h`; returns it and its output's
    /// scale.
    fn block(&self, model: &PiLongNet, i: usize, s_h: f64) -> (QBlock, f64) {
        let (b, bc) = (&model.blocks[i], &model.config.blocks[i]);
        let d = model.config.d_model;
        let s = |tap| self.s(tap);
        let heads = b.heads();
        let dh = d / heads;
        let qkv = self.prune(RealLinear::of(&b.qkv).after_norm(&b.norm_attn));
        let (s_q, s_k, s_v) = (s(Tap::Query(i)), s(Tap::Key(i)), s(Tap::Value(i)));
        let qkv_out: Vec<f64> = (0..3 * d).map(|r| [s_q, s_k, s_v][r / d]).collect();
        let bias = values(b.slot_bias.val());
        let slot_bias: Vec<i32> = bias
            .iter()
            .map(|v| round_i32(v * f64::from(1u32 << SCORE_FRAC_BITS)))
            .collect();
        let s_ao = s(Tap::AttnOut(i));
        let s_x1 = s(Tap::AfterAttn(i));
        let ff_in = self.prune(RealLinear::of(&b.ff_in.proj).after_norm(&b.norm_ff));
        let (s_fa, s_fb) = (s(Tap::FfA(i)), s(Tap::FfB(i)));
        let ff_out_scale: Vec<f64> = (0..2 * d)
            .map(|r| if r < d { s_fa } else { s_fb })
            .collect();
        let s_fg = s(Tap::FfGate(i));
        let s_fo = s(Tap::FfOut(i));
        let s_x2 = s(Tap::Block(i));
        let norm_in = &self.norm_in[..d];
        let block = QBlock {
            branches: bc
                .branches
                .iter()
                .map(|br| Branch {
                    keys: br.keys() as u16,
                    dilation: br.dilation as u16,
                })
                .collect(),
            heads: heads as u16,
            norm_eps: Self::eps(s_h),
            qkv: QLinear::new(&qkv, norm_in, &qkv_out),
            score: Multiplier::from_real(
                s_q * s_k / (dh as f64).sqrt() * f64::from(1u32 << SCORE_FRAC_BITS),
            ),
            slot_bias: le32(&slot_bias),
            out: QLinear::new(
                &self.prune(RealLinear::of(&b.out)),
                &vec![s_v; d],
                &vec![s_ao; d],
            ),
            add_attn: Add {
                ma: Multiplier::from_real(s_h / s_x1),
                mb: Multiplier::from_real(s_ao / s_x1),
            },
            ff_eps: Self::eps(s_x1),
            ff_in: QLinear::new(&ff_in, norm_in, &ff_out_scale),
            ff_sigmoid: QTable::new(sigmoid, s_fb),
            ff_gate_mult: Multiplier::from_real(s_fa / ONE_Q15 / s_fg),
            ff_out: QLinear::new(
                &self.prune(RealLinear::of(&b.ff_out)),
                &vec![s_fg; d],
                &vec![s_fo; d],
            ),
            add_ff: Add {
                ma: Multiplier::from_real(s_x1 / s_x2),
                mb: Multiplier::from_real(s_fo / s_x2),
            },
        };
        (block, s_x2)
    }
}

/// The monitors before `calib export` fits them: nothing raises an alarm.
fn unfitted_monitors(sensitivity_scale: Multiplier, probe_every: u16) -> Monitors<'static> {
    Monitors {
        relax_q16: i32::MAX,
        sensitivity_min_q16: i32::MIN,
        sensitivity_scale,
        ood_sq: u64::MAX,
        raise_after: 3,
        clear_after: 10,
        probe_every,
        step_predictor_q12: I16s(&[]),
        step_noise: I32s(&[]),
        step_k_q8: 0,
        step_h_q8: i32::MAX,
        centroids: I16s(&[]),
    }
}

impl QModel {
    /// Quantizes `model` with activation `ranges`.
    pub fn build(model: &PiLongNet, ranges: &Ranges, q: &QuantizeInputs<'_>) -> QModel {
        let cfg = &model.config;
        let d = cfg.d_model;
        let input_scale: Vec<f64> = q
            .input_limit
            .iter()
            .map(|lim| lim / f64::from(INPUT_LIMIT))
            .collect();
        let norm_in = vec![1.0 / f64::from(1u32 << NORM_FRAC_BITS); 3 * d.max(cfg.cnn_width)];
        let qz = Quantizer {
            ranges,
            q,
            input_scale,
            norm_in,
        };
        let s = |tap| qz.s(tap);
        let (streams, project_col_scale) = qz.streams(model);
        let s_local = s(Tap::Local);
        let project = QLinear::new(
            &qz.prune(RealLinear::of(&model.cnn.project)),
            &project_col_scale,
            &vec![s_local; d],
        );
        let mut blocks = Vec::new();
        let mut s_h = s_local;
        for i in 0..model.blocks.len().min(cfg.blocks.len()) {
            let (block, s_out) = qz.block(model, i, s_h);
            blocks.push(block);
            s_h = s_out;
        }
        // Fusion.
        let s_long = s_h;
        let s_logits = s(Tap::FusionLogits);
        let s_z = s(Tap::Fused);
        let fusion_cols: Vec<f64> = (0..2 * d)
            .map(|j| if j < d { s_long } else { s_local })
            .collect();
        let fusion_gate = QLinear::new(
            &qz.prune(RealLinear::of(&model.fusion.gate)),
            &fusion_cols,
            &vec![s_logits; d],
        );
        // Heads, with the device correction and the reference scale folded in.
        let [alpha, beta, tau_s, kappa] = q.eta;
        let (ref_mean, ref_std) = q.reference;
        let q16 = 65536.0;
        let eng = 1.0 / (q16 * ref_std);
        let mut value = RealLinear::of(&model.head.value);
        for w in value.w.iter_mut() {
            *w *= alpha;
        }
        value.b[0] = alpha * value.b[0] + beta;
        let residual_in = qz.prune(RealLinear::of(&model.head.residual_in));
        let hidden = residual_in.rows;
        let s_hid = s(Tap::ResidualHidden);
        let input_scale = qz.input_scale;
        let s_temp = input_scale.get(1).copied().unwrap_or(1.0);
        let decay = (-q.dt_s / tau_s).exp();
        let centroids: Vec<i16> = q
            .centroids
            .iter()
            .flat_map(|c| {
                c.iter()
                    .map(|&v| (f64::from(v) / s_z).round().clamp(-32767.0, 32767.0) as i16)
            })
            .collect();
        // One probe after another.
        let probe_every =
            u16::try_from(firmware_core::model::probe_stages(blocks.len())).unwrap_or(u16::MAX);
        QModel {
            dt_ms: (q.dt_s * 1000.0).round().max(1.0) as u32,
            bridge_max: DEFAULT_BRIDGE_MAX,
            run_id: 0,
            mean_q16: le32(
                &q.center
                    .iter()
                    .map(|m| round_i32(m * q16))
                    .collect::<Vec<_>>(),
            ),
            in_scale_mults: mults(
                &q.scale
                    .iter()
                    .zip(&input_scale)
                    .map(|(sd, si)| Multiplier::from_real(1.0 / (sd * q16 * si)))
                    .collect::<Vec<_>>(),
            ),
            nudge: (q.nudge / input_scale[0]).round().clamp(1.0, 32767.0) as i16,
            streams,
            project,
            blocks,
            fusion_gate,
            fusion_sigmoid: QTable::new(sigmoid, s_logits),
            fusion_long: Multiplier::from_real(s_long / ONE_Q15 / s_z),
            fusion_local: Multiplier::from_real(s_local / ONE_Q15 / s_z),
            value: QLinear::new(&value, &vec![s_z; d], &[eng]),
            residual_in: QLinear::new(&residual_in, &vec![s_z; d], &vec![s_hid; hidden]),
            tanh: QTable::new(f64::tanh, s_hid),
            residual_out: QLinear::new(
                &RealLinear::of(&model.head.residual_out),
                &vec![1.0 / ONE_Q15; hidden],
                &[eng],
            ),
            drift: QLinear::new(
                &RealLinear::of(&model.head.drift),
                &vec![s_z; d],
                &[1.0 / q16],
            ),
            drift_to_value: Multiplier::from_real(ref_std),
            value_offset_q16: round_i32(ref_mean * q16),
            exp: QTable::new(|x| x.min(0.0).exp(), 16.0 / 32768.0),
            physics: Physics {
                decay_q31: round_i32(decay * 2f64.powi(31)),
                kappa_q24: round_i32(kappa * s_temp * q16 * 2f64.powi(24)),
            },
            monitors: unfitted_monitors(
                Multiplier::from_real(1.0 / (ref_std * q.nudge)),
                probe_every,
            ),
            centroids: le16(&centroids),
            step_noise: Vec::new(),
            step_predictor: Vec::new(),
            z_scale: s_z,
            input_scale,
            correction: QCorrection::network(),
        }
    }

    /// The borrowed payload the blob stores.
    pub fn view(&self) -> Model<'_> {
        let streams = self
            .streams
            .iter()
            .map(|s| Stream {
                depthwise: s.depthwise.view(),
                pointwise: s.pointwise.view(),
                norm_eps: s.norm_eps,
                affine: s.affine.view(),
                gate: Gate {
                    sigmoid: s.sigmoid.view(),
                    mult: s.gate_mult,
                },
            })
            .collect();
        let blocks = self
            .blocks
            .iter()
            .map(|b| Block {
                branches: b.branches.iter().copied().collect(),
                heads: b.heads,
                norm_eps: b.norm_eps,
                qkv: b.qkv.view(),
                score: b.score,
                slot_bias: I32s(&b.slot_bias),
                out: b.out.view(),
                add_attn: b.add_attn,
                ff_eps: b.ff_eps,
                ff_in: b.ff_in.view(),
                ff_gate: Gate {
                    sigmoid: b.ff_sigmoid.view(),
                    mult: b.ff_gate_mult,
                },
                ff_out: b.ff_out.view(),
                add_ff: b.add_ff,
            })
            .collect();
        Model {
            input: Input {
                dt_ms: self.dt_ms,
                mean_q16: I32s(&self.mean_q16),
                scale: Mults(&self.in_scale_mults),
                limit: INPUT_LIMIT,
                temperature: 1,
                nudge: self.nudge,
                gap_ms: self.dt_ms.saturating_mul(3) / 2,
                bridge_max: self.bridge_max,
            },
            streams,
            project: self.project.view(),
            blocks,
            fusion: Fusion {
                gate: self.fusion_gate.view(),
                sigmoid: self.fusion_sigmoid.view(),
                long: self.fusion_long,
                local: self.fusion_local,
            },
            head: Head {
                value: self.value.view(),
                residual_in: self.residual_in.view(),
                tanh: self.tanh.view(),
                residual_out: self.residual_out.view(),
                drift: self.drift.view(),
                drift_to_value: self.drift_to_value,
                value_offset_q16: self.value_offset_q16,
            },
            exp: self.exp.view(),
            to_exp: Multiplier::from_real(
                (1.0 / f64::from(1u32 << SCORE_FRAC_BITS)) / (16.0 / 32768.0),
            ),
            physics: self.physics,
            monitors: Monitors {
                centroids: I16s(&self.centroids),
                step_noise: I32s(&self.step_noise),
                step_predictor_q12: I16s(&self.step_predictor),
                ..self.monitors
            },
            correction: self.correction.view(),
            run_id: self.run_id,
        }
    }
}

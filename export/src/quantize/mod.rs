//! From the float model to the integer payload: scales, folding, pruning, int8 weights.
//!
//! Every activation the engine holds as int16 gets one real scale from its calibrated range
//! ([`crate::calibrate::Ranges`]) with [`HEADROOM`]; weights get one int8 scale per output
//! row. Layer norms followed by a linear layer have `gamma`/`beta` folded into it; the device's
//! gain and offset and the reference denormalisation are folded into the value head; inputs
//! of different scales entering one layer have the ratio folded into its columns. The owned
//! buffers here are what the blob's borrowed [`firmware_core::model::Model`] points into.

use firmware_core::layers::{Add, Gate, I16s, I32s, Mults};
use firmware_core::lut;
use firmware_core::model::{
    Block, Branch, Fusion, Head, Input, Model, Monitors, Physics, SCORE_FRAC_BITS, Stream,
};
use firmware_core::quant::{Multiplier, NORM_FRAC_BITS};
use host_trainer::model::{PiLongNet, Tap};

/// The shipped correction before it is borrowed into a payload.
mod correction;
/// The quantized layers.
mod layers;

pub use correction::QCorrection;
pub use layers::{QLinear, QPerChannel, RealLinear, values};
use layers::{le16, le32, mults, round_i32};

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
pub(crate) const ONE_Q15: f64 = 32767.0;

/// The owned parts of one CNN stream.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QStream {
    depthwise: QPerChannel,
    pointwise: QLinear,
    norm_eps: u64,
    affine: QPerChannel,
    gate: Gate,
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
    ff_gate: Gate,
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
    fusion_to_sigmoid: Multiplier,
    fusion_long: Multiplier,
    fusion_local: Multiplier,
    value: QLinear,
    residual_in: QLinear,
    to_tanh: Multiplier,
    residual_out: QLinear,
    drift: QLinear,
    drift_to_value: Multiplier,
    value_offset_q16: i32,
    physics: Physics,
    /// Alarm thresholds (set after the engine has run on validation data).
    pub monitors: Monitors<'static>,
    centroids: Vec<u8>,
    /// The step detector's noise model (`Monitors::step_noise`), little endian.
    pub step_noise: Vec<u8>,
    /// The step detector's predictor weights (Q16), little endian.
    pub step_predictor: Vec<u8>,
    /// The decoupling detector's parameters (`Monitors::follow`), little endian.
    pub follow: Vec<u8>,
    /// Scale of the fused feature's int16 values.
    pub z_scale: f64,
    /// Scale of every input channel's int16 values (normalised units).
    pub input_scale: Vec<f64>,
    /// What the run ships on top of the network (the network alone unless set).
    pub correction: QCorrection,
    /// The interval's half-widths (`Interval::half_q16`), little endian.
    pub interval_half: Vec<u8>,
    /// The interval's nominal miss rate (`Interval::miss_q16`).
    pub interval_miss_q16: i32,
    /// The value's limits (`Interval::min_q16`, `max_q16`).
    pub limits_q16: (i32, i32),
}

/// `2^16`: Q16.16 engineering units per unit.
pub(crate) const Q16: f64 = 65_536.0;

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
                gate: Gate {
                    to_sigmoid: lut::to_input(s_b),
                    mult: Multiplier::from_real(s_a / ONE_Q15 / s_g),
                },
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
            ff_gate: Gate {
                to_sigmoid: lut::to_input(s_fb),
                mult: Multiplier::from_real(s_fa / ONE_Q15 / s_fg),
            },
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

/// The strata centroids in the fused feature's int16 units (scale `s_z`).
fn int16_centroids(centroids: &[Vec<f32>], s_z: f64) -> Vec<i16> {
    centroids
        .iter()
        .flat_map(|c| {
            c.iter()
                .map(|&v| (f64::from(v) / s_z).round().clamp(-32767.0, 32767.0) as i16)
        })
        .collect()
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
        step_predictor_q16: I32s(&[]),
        step_noise: I32s(&[]),
        step_k_q8: 0,
        step_h_q8: i32::MAX,
        stuck_after: 0,
        follow: I32s(&[]),
        follow_h_q8: i32::MAX,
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
        let value = RealLinear::of(&model.head.value).with_gain(alpha, beta);
        let residual_in = qz.prune(RealLinear::of(&model.head.residual_in));
        let hidden = residual_in.rows;
        let s_hid = s(Tap::ResidualHidden);
        let input_scale = qz.input_scale;
        let s_temp = input_scale.get(1).copied().unwrap_or(1.0);
        let decay = (-q.dt_s / tau_s).exp();
        let centroids = int16_centroids(q.centroids, s_z);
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
            fusion_to_sigmoid: lut::to_input(s_logits),
            fusion_long: Multiplier::from_real(s_long / ONE_Q15 / s_z),
            fusion_local: Multiplier::from_real(s_local / ONE_Q15 / s_z),
            value: QLinear::new(&value, &vec![s_z; d], &[eng]),
            residual_in: QLinear::new(&residual_in, &vec![s_z; d], &vec![s_hid; hidden]),
            to_tanh: lut::to_input(s_hid),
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
            follow: Vec::new(),
            z_scale: s_z,
            input_scale,
            correction: QCorrection::network(),
            interval_half: Vec::new(),
            interval_miss_q16: 0,
            limits_q16: (i32::MIN, i32::MAX),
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
                gate: s.gate,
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
                ff_gate: b.ff_gate,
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
                to_sigmoid: self.fusion_to_sigmoid,
                long: self.fusion_long,
                local: self.fusion_local,
            },
            head: Head {
                value: self.value.view(),
                residual_in: self.residual_in.view(),
                to_tanh: self.to_tanh,
                residual_out: self.residual_out.view(),
                drift: self.drift.view(),
                drift_to_value: self.drift_to_value,
                value_offset_q16: self.value_offset_q16,
            },
            to_exp: Multiplier::from_real(
                (1.0 / f64::from(1u32 << SCORE_FRAC_BITS)) / lut::EXP_INPUT_SCALE,
            ),
            physics: self.physics,
            monitors: Monitors {
                centroids: I16s(&self.centroids),
                step_noise: I32s(&self.step_noise),
                step_predictor_q16: I32s(&self.step_predictor),
                follow: I32s(&self.follow),
                ..self.monitors
            },
            correction: self.correction.view(),
            run_id: self.run_id,
            interval: firmware_core::Interval {
                half_q16: I32s(&self.interval_half),
                miss_q16: self.interval_miss_q16,
                min_q16: self.limits_q16.0,
                max_q16: self.limits_q16.1,
            },
        }
    }
}

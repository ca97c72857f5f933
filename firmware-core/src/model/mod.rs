//! The blob payload: the quantized PI-LongNet-CNN with everything the engine and the alarms
//! need, borrowed from the blob bytes.
//!
//! The structure mirrors the float model (`host-trainer/src/model`): input normalisation, CNN
//! streams, projection, dilated attention blocks, gated fusion, calibration and drift heads,
//! the device's physics constants and the alarm statistics. Layer norms are split into an
//! integer standardisation (Q11, [`crate::quant::normalize`]) and, where a linear layer follows,
//! `gamma` and `beta` folded into it at export. [`Model::check`](crate::model::Model::check)
//! verifies every shape once at load time, so inference never meets an inconsistent array.

use serde::{Deserialize, Serialize};
/// The checks a payload passes at load time (shapes, capacities, plausible numbers).
mod check;

use crate::blob::Dims;
use crate::layers::{Add, Gate, I16s, I32s, Linear, Mults, PerChannel};
use crate::quant::Multiplier;

/// Most CNN streams a blob may have.
pub const MAX_STREAMS: usize = 4;
/// Most attention blocks a blob may have.
pub const MAX_BLOCKS: usize = 8;
/// Most branches per attention block.
pub const MAX_BRANCHES: usize = 4;
/// Most strata centroids.
pub const MAX_CENTROIDS: usize = 16;
/// Fractional bits of attention scores (and slot biases) before the softmax.
pub const SCORE_FRAC_BITS: u32 = 12;

/// Turning raw readings into the network's int16 inputs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Input<'a> {
    /// Sampling interval, milliseconds.
    pub dt_ms: u32,
    /// Channel normalisation centres (the run's medians) in Q16.16 engineering units.
    #[serde(borrow)]
    pub mean_q16: I32s<'a>,
    /// Per channel: from Q16.16 deviation to the int16 input scale (`1 / (scale 2^16 s_in)`, the run's robust scale).
    #[serde(borrow)]
    pub scale: Mults<'a>,
    /// Largest accepted magnitude of a quantized input; beyond it the reading is refused.
    pub limit: i16,
    /// The temperature channel (for the relaxation residual).
    pub temperature: u16,
    /// The monotonicity probe's nudge of the principal channel (channel 0), int16 units.
    pub nudge: i16,
    /// A step forward in time of more than this (milliseconds, at least `dt_ms`; `calib
    /// export` writes 1.5 `dt_ms`) is a gap: the engine restarts (format version 6).
    pub gap_ms: u32,
    /// Most consecutive refused readings (non-finite or out of range) the engine bridges by
    /// holding the last accepted one; one more and it refuses, and the hole restarts it.
    pub bridge_max: u8,
}

/// One CNN stream: depthwise causal convolution, pointwise mixing, layer norm, gate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stream<'a> {
    /// Depthwise convolution over the input channels.
    #[serde(borrow)]
    pub depthwise: PerChannel<'a>,
    /// Pointwise mixing to `2 w`.
    #[serde(borrow)]
    pub pointwise: Linear<'a>,
    /// Layer-norm epsilon in squared units of the pointwise output.
    pub norm_eps: u64,
    /// Layer-norm `gamma`, `beta` (from Q11).
    #[serde(borrow)]
    pub affine: PerChannel<'a>,
    /// `a * sigmoid(b)` over the two halves.
    pub gate: Gate,
}

/// One dilated-attention branch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Branch {
    /// Past keys held (`span / dilation`).
    pub keys: u16,
    /// Stride between keys.
    pub dilation: u16,
}

/// One attention block (pre-norm attention, then pre-norm gated feed-forward).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Block<'a> {
    /// Branches, near before far.
    pub branches: heapless::Vec<Branch, MAX_BRANCHES>,
    /// Attention heads.
    pub heads: u16,
    /// Layer-norm epsilon before attention, squared units of the block input.
    pub norm_eps: u64,
    /// Query, key and value projection (rows `0..d`, `d..2d`, `2d..3d`), `gamma`/`beta` folded.
    #[serde(borrow)]
    pub qkv: Linear<'a>,
    /// From `q . k` to scores in Q12, `1 / sqrt(d_head)` included.
    pub score: Multiplier,
    /// Learned score bias per head and slot, Q12, `[heads, slots]`.
    #[serde(borrow)]
    pub slot_bias: I32s<'a>,
    /// Output projection.
    #[serde(borrow)]
    pub out: Linear<'a>,
    /// Residual sum after attention.
    pub add_attn: Add,
    /// Layer-norm epsilon before the feed-forward part.
    pub ff_eps: u64,
    /// Feed-forward input to `[a, b]`, `gamma`/`beta` folded.
    #[serde(borrow)]
    pub ff_in: Linear<'a>,
    /// `a * sigmoid(b)`.
    pub ff_gate: Gate,
    /// Feed-forward output.
    #[serde(borrow)]
    pub ff_out: Linear<'a>,
    /// Residual sum after the feed-forward part.
    pub add_ff: Add,
}

impl Block<'_> {
    /// Key slots: self plus every branch's keys.
    pub fn slots(&self) -> usize {
        1 + self.keys()
    }
    /// Past keys over all branches.
    pub fn keys(&self) -> usize {
        self.branches.iter().map(|b| usize::from(b.keys)).sum()
    }
    /// Samples the block looks back.
    pub fn reach(&self) -> usize {
        self.branches
            .iter()
            .map(|b| usize::from(b.keys) * usize::from(b.dilation))
            .max()
            .unwrap_or(0)
    }
}

/// Gated fusion of the long-context vector with the local one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fusion<'a> {
    /// Gate logits from `[long, local]`.
    #[serde(borrow)]
    pub gate: Linear<'a>,
    /// From the logits' scale onto the sigmoid table's input ([`crate::lut::sigmoid`]).
    pub to_sigmoid: Multiplier,
    /// `s_long / 2^15 / s_z`.
    pub long: Multiplier,
    /// `s_local / 2^15 / s_z`.
    pub local: Multiplier,
}

/// Calibration head, residual head and drift head, in fixed point at the output.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Head<'a> {
    /// `alpha_d g(z) + beta_d`, to Q16.16 engineering units (reference scale folded).
    #[serde(borrow)]
    pub value: Linear<'a>,
    /// Residual head hidden layer.
    #[serde(borrow)]
    pub residual_in: Linear<'a>,
    /// From the hidden layer's scale onto the tanh table's input ([`crate::lut::tanh`]).
    pub to_tanh: Multiplier,
    /// Residual head output, to Q16.16 engineering units.
    #[serde(borrow)]
    pub residual_out: Linear<'a>,
    /// Drift state, Q16.16 normalised units.
    #[serde(borrow)]
    pub drift: Linear<'a>,
    /// From the drift state to engineering units (the reference standard deviation).
    pub drift_to_value: Multiplier,
    /// Reference mean, Q16.16 engineering units.
    pub value_offset_q16: i32,
}

/// The device's relaxation constants for the drift residual
/// `delta_t - a delta_{t-1} - kappa (T_t - T_{t-1})` (Q16.16 normalised units).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Physics {
    /// `exp(-dt / tau_d)` in Q31.
    pub decay_q31: i32,
    /// `kappa_d` times the temperature input scale, times `2^16`, in Q24.
    pub kappa_q24: i32,
}

/// Thresholds and persistence of the residual alarms, and the strata centroids.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Monitors<'a> {
    /// Relaxation residual magnitude above which the score counts (Q16.16 normalised).
    pub relax_q16: i32,
    /// Sensitivity to the principal reading below which the probe counts (Q16.16).
    pub sensitivity_min_q16: i32,
    /// From a change of the output (Q16.16 engineering) under the nudge to sensitivity (Q16.16).
    pub sensitivity_scale: Multiplier,
    /// Squared distance to the nearest centroid above which the score counts (fused units²).
    pub ood_sq: u64,
    /// Consecutive samples over threshold that raise an alarm.
    pub raise_after: u16,
    /// Consecutive samples under threshold that clear it.
    pub clear_after: u16,
    /// A monotonicity probe (the position evaluated again with the principal nudged, spread
    /// over [`Model::probe_stages`] samples) starts on every this many samples; in between,
    /// the last finished probe's value stands.
    pub probe_every: u16,
    /// The step detector's one-step predictor of the principal's difference, Q16 (format 10):
    /// per feature (the principal's [`crate::STEP_LAGS`] previous differences, newest first,
    /// then each other channel's current and previous difference; [`crate::step_features`])
    /// a constant weight, then one times the noise ratio `s` (sigma over the noise model's
    /// floor, Q8), then one times `s^2`: under vibration it smooths the reading's noise.
    #[serde(borrow)]
    pub step_predictor_q16: I32s<'a>,
    /// The predictor's noise scale as a function of the reading's other channels (format
    /// version 5; the noise differs between operating points, e.g. under vibration):
    /// `[floor, bias, w_1, ..., w_{C-1}]`, sigma in int16 input units, Q8:
    /// `sigma = max(floor, bias + (sum w_ch * x_ch) >> 8)` with `x_ch` the quantized channel
    /// and `w_ch` Q16. The innovation in Q8 sigma units is `(e << 16) / sigma`. Empty: no
    /// detector.
    #[serde(borrow)]
    pub step_noise: I32s<'a>,
    /// CUSUM allowance per sample, Q8 sigma units.
    pub step_k_q8: i32,
    /// CUSUM level that raises the (latched) step alarm, Q8 sigma units; `i32::MAX` disables.
    pub step_h_q8: i32,
    /// Samples of an unchanged principal input that raise the stuck alarm (0: off).
    pub stuck_after: u16,
    /// The decoupling detector (format 11, [`crate::Follow`], [`crate::follow_len`] words;
    /// empty: none): base shift, sigma (Q8), constant (Q8), per other channel 3 weights (Q16).
    #[serde(borrow)]
    pub follow: I32s<'a>,
    /// CUSUM level of the (latched) decoupling alarm, Q8; `i32::MAX` disables.
    pub follow_h_q8: i32,
    /// Centroids of the training strata in the fused feature's int16 scale, `[n, d]`.
    #[serde(borrow)]
    pub centroids: I16s<'a>,
}

/// What the engine ships besides (or instead of) the network's value: a linear correction of
/// the int16 inputs and of the principal's recent past, combined with the network as
/// `(linear_q15 linear + network_q15 network) / 2^15` (the host's classical corrections, and
/// `--method auto`'s network trained on what one of them leaves over). [`Correction::NETWORK`]
/// is the network alone.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Correction<'a> {
    /// Weight of the linear term, Q15 (`1 << 15` = 1).
    pub linear_q15: i32,
    /// Weight of the network's value, Q15.
    pub network_q15: i32,
    /// Constant term, Q16.16 engineering units.
    pub offset_q16: i32,
    /// Fractional bits of the weights beyond Q16.16 (the weighted sum is shifted right by it).
    pub shift: u8,
    /// Weight of each channel's int16 input (empty: no linear term).
    #[serde(borrow)]
    pub weights: I32s<'a>,
    /// Weights of the principal's previous int16 inputs, newest first (the oldest sample
    /// since the last restart stands in for older ones, as on the host).
    #[serde(borrow)]
    pub lags: I32s<'a>,
}

impl Correction<'_> {
    /// The network alone.
    pub const NETWORK: Correction<'static> = Correction {
        linear_q15: 0,
        network_q15: 1 << 15,
        offset_q16: 0,
        shift: 0,
        weights: I32s(&[]),
        lags: I32s(&[]),
    };

    /// The shipped value (Q16.16) from the network's value, the position's int16 inputs `x`
    /// and the principal's int16 input `past(k)` samples ago (`k >= 1`).
    pub fn apply(&self, network_q16: i32, x: &[i16], past: impl Fn(usize) -> i16) -> i32 {
        if self.linear_q15 == 0 && self.network_q15 == 1 << 15 {
            return network_q16;
        }
        let mut acc = 0i64;
        for (c, &v) in x.iter().enumerate().take(self.weights.len()) {
            acc += i64::from(self.weights.get(c)) * i64::from(v);
        }
        for k in 0..self.lags.len() {
            acc += i64::from(self.lags.get(k)) * i64::from(past(k + 1));
        }
        let linear = i64::from(self.offset_q16) + (acc >> self.shift.min(62));
        let linear = linear.clamp(-(1 << 47), 1 << 47);
        let v = (linear * i64::from(self.linear_q15)
            + i64::from(network_q16) * i64::from(self.network_q15))
            >> 15;
        v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
    }
}

/// Samples one monotonicity probe of a model with `blocks` attention blocks takes: it runs
/// one piece per sample (the CNN, then each block's attention and feed-forward halves), so
/// that no sample pays for a second evaluation. A blob's `probe_every` is at least this.
pub const fn probe_stages(blocks: usize) -> usize {
    1 + 2 * blocks
}

/// The whole payload.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Model<'a> {
    /// Input normalisation and range.
    #[serde(borrow)]
    pub input: Input<'a>,
    /// CNN streams.
    #[serde(borrow)]
    pub streams: heapless::Vec<Stream<'a>, MAX_STREAMS>,
    /// Projection of the concatenated streams to `d`.
    #[serde(borrow)]
    pub project: Linear<'a>,
    /// Attention blocks.
    #[serde(borrow)]
    pub blocks: heapless::Vec<Block<'a>, MAX_BLOCKS>,
    /// Gated fusion.
    #[serde(borrow)]
    pub fusion: Fusion<'a>,
    /// Output heads.
    #[serde(borrow)]
    pub head: Head<'a>,
    /// From a Q12 score difference to the exponential table's input ([`crate::lut::EXP`]).
    pub to_exp: Multiplier,
    /// Drift-residual constants.
    pub physics: Physics,
    /// Alarm statistics.
    #[serde(borrow)]
    pub monitors: Monitors<'a>,
    /// What is shipped on top of the network (format version 2).
    #[serde(borrow)]
    pub correction: Correction<'a>,
    /// The identity of the run the blob was exported from (its inputs' and settings' hash,
    /// `run.json`'s `inputs.run_id`; format version 7), so that host tools can refuse a blob
    /// checked against another run. 0: unknown.
    pub run_id: u64,
    /// The shipped model's prediction interval and the value's limits (format version 8).
    #[serde(borrow)]
    pub interval: crate::anchor::Interval<'a>,
}

impl Model<'_> {
    /// The model of an engine before its blob is loaded: no layers.
    pub const EMPTY: Model<'static> = Model {
        input: Input {
            dt_ms: 0,
            mean_q16: I32s(&[]),
            scale: Mults(&[]),
            limit: 0,
            temperature: 0,
            nudge: 0,
            gap_ms: 0,
            bridge_max: 0,
        },
        streams: heapless::Vec::new(),
        project: Linear::EMPTY,
        blocks: heapless::Vec::new(),
        fusion: Fusion {
            gate: Linear::EMPTY,
            to_sigmoid: Multiplier::ZERO,
            long: Multiplier::ZERO,
            local: Multiplier::ZERO,
        },
        head: Head {
            value: Linear::EMPTY,
            residual_in: Linear::EMPTY,
            to_tanh: Multiplier::ZERO,
            residual_out: Linear::EMPTY,
            drift: Linear::EMPTY,
            drift_to_value: Multiplier::ZERO,
            value_offset_q16: 0,
        },
        to_exp: Multiplier::ZERO,
        physics: Physics {
            decay_q31: 0,
            kappa_q24: 0,
        },
        monitors: Monitors {
            relax_q16: 0,
            sensitivity_min_q16: 0,
            sensitivity_scale: Multiplier::ZERO,
            ood_sq: 0,
            raise_after: 1,
            clear_after: 1,
            probe_every: 1,
            step_predictor_q16: I32s(&[]),
            step_noise: I32s(&[]),
            step_k_q8: 0,
            step_h_q8: i32::MAX,
            stuck_after: 0,
            follow: I32s(&[]),
            follow_h_q8: i32::MAX,
            centroids: I16s(&[]),
        },
        correction: Correction::NETWORK,
        run_id: 0,
        interval: crate::anchor::Interval::NONE,
    };
}

/// An engine's compile-time capacities, beyond those in the blob header.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Capacity {
    /// Header dimensions.
    pub dims: Dims,
    /// Concatenated width of all CNN streams (and the pointwise width `2 w`).
    pub concat: u16,
}

impl Model<'_> {
    /// Input channels.
    pub fn channels(&self) -> usize {
        self.input.mean_q16.len()
    }
    /// Hidden width.
    pub fn d_model(&self) -> usize {
        self.project.rows()
    }
    /// Largest CNN kernel.
    pub fn kernel_max(&self) -> usize {
        self.streams
            .iter()
            .map(|s| usize::from(s.depthwise.taps))
            .max()
            .unwrap_or(1)
    }
    /// Samples one monotonicity probe takes (see [`probe_stages`]).
    pub fn probe_stages(&self) -> usize {
        probe_stages(self.blocks.len())
    }
    /// Samples of history one output depends on, itself included.
    pub fn receptive_field(&self) -> usize {
        self.kernel_max() + self.blocks.iter().map(Block::reach).sum::<usize>()
    }
    /// Concatenated CNN width.
    pub fn concat_width(&self) -> usize {
        self.streams.iter().map(|s| s.pointwise.rows() / 2).sum()
    }
    /// Number of strata centroids.
    pub fn centroids(&self) -> usize {
        self.monitors
            .centroids
            .len()
            .checked_div(self.d_model())
            .unwrap_or(0)
    }

    /// The header dimensions this payload implies.
    pub fn dims(&self) -> Dims {
        let sat = |v: usize| v.min(usize::from(u16::MAX)) as u16;
        Dims {
            channels: sat(self.channels()),
            cnn_width: sat(self.streams.first().map_or(0, |s| s.pointwise.rows() / 2)),
            kernel_max: sat(self.kernel_max()),
            d_model: sat(self.d_model()),
            heads: sat(self
                .blocks
                .iter()
                .map(|b| usize::from(b.heads))
                .max()
                .unwrap_or(0)),
            blocks: sat(self.blocks.len()),
            max_slots: sat(self.blocks.iter().map(Block::slots).max().unwrap_or(0)),
            window: sat(self.receptive_field()),
        }
    }

    /// Multiply-accumulates of one evaluated position: every matrix product (dense weights,
    /// or a pruned matrix's stored ones), the CNN's depthwise taps and per-channel affine
    /// maps, and attention's `q . k` and `p v` over every key slot (`2 slots d` per block).
    /// Requantization, layer-norm statistics, tables and the alarms are not counted.
    pub fn macs_per_position(&self) -> usize {
        let mut macs = 0;
        self.for_each_linear(|_, l| macs += l.w.macs());
        for s in &self.streams {
            macs += s.depthwise.w.len() + s.affine.w.len();
        }
        let d = self.d_model();
        macs + self.blocks.iter().map(|b| 2 * b.slots() * d).sum::<usize>()
    }

    /// Multiply-accumulates of one `push` in steady state: a position, plus the share of the
    /// monotonicity probe (one more position every `probe_every` samples), rounded.
    pub fn macs_per_step(&self) -> usize {
        let p = self.macs_per_position();
        let every = usize::from(self.monitors.probe_every.max(1));
        p + (p + every / 2) / every
    }

    /// Weights stored, and how many of them are non-zero, over every matrix.
    pub fn weight_counts(&self) -> (usize, usize) {
        let mut dense = 0;
        let mut nonzero = 0;
        self.for_each_linear(|_, l| {
            dense += l.rows() * l.cols();
            nonzero += l.w.nonzeros();
        });
        for s in &self.streams {
            for pc in [&s.depthwise, &s.affine] {
                dense += pc.w.len();
                nonzero += pc.w.iter().filter(|&&v| v != 0).count();
            }
        }
        (dense, nonzero)
    }

    /// Calls `f(name, layer)` for every fully connected layer, in network order.
    pub fn for_each_linear(&self, mut f: impl FnMut(LayerName, &Linear<'_>)) {
        for (i, s) in self.streams.iter().enumerate() {
            f(LayerName::Pointwise(i), &s.pointwise);
        }
        f(LayerName::Project, &self.project);
        for (i, b) in self.blocks.iter().enumerate() {
            f(LayerName::Qkv(i), &b.qkv);
            f(LayerName::Out(i), &b.out);
            f(LayerName::FfIn(i), &b.ff_in);
            f(LayerName::FfOut(i), &b.ff_out);
        }
        f(LayerName::FusionGate, &self.fusion.gate);
        f(LayerName::Value, &self.head.value);
        f(LayerName::ResidualIn, &self.head.residual_in);
        f(LayerName::ResidualOut, &self.head.residual_out);
        f(LayerName::Drift, &self.head.drift);
    }
}

/// Names of the fully connected layers (for inspection tools).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerName {
    /// Pointwise mixing of CNN stream `i`.
    Pointwise(usize),
    /// Projection of the CNN streams to `d`.
    Project,
    /// Query/key/value projection of block `i`.
    Qkv(usize),
    /// Attention output of block `i`.
    Out(usize),
    /// Feed-forward input of block `i`.
    FfIn(usize),
    /// Feed-forward output of block `i`.
    FfOut(usize),
    /// Fusion gate.
    FusionGate,
    /// Value map `g`.
    Value,
    /// Residual head hidden layer.
    ResidualIn,
    /// Residual head output.
    ResidualOut,
    /// Drift head.
    Drift,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le32(v: &[i32]) -> [u8; 12] {
        let mut out = [0u8; 12];
        for (chunk, x) in out.chunks_exact_mut(4).zip(v) {
            chunk.copy_from_slice(&x.to_le_bytes());
        }
        out
    }

    #[test]
    fn the_correction_is_the_network_a_line_or_their_blend() {
        let x = [100i16, -50, 7];
        let past = |k: usize| [0i16, 10, 20][k.min(2)];
        assert_eq!(Correction::NETWORK.apply(12_345, &x, past), 12_345);
        // linear = 1000 + (3 x0 - 2 x1 + 0 x2 + 5 p1 + 1 p2) * 2^16 >> 16
        let w = le32(&[3 << 16, -2 << 16, 0]);
        let l = le32(&[5 << 16, 1 << 16, 0]);
        let lin = Correction {
            linear_q15: 1 << 15,
            network_q15: 0,
            offset_q16: 1000,
            shift: 16,
            weights: I32s(&w),
            lags: I32s(&l[..8]),
        };
        let expected = 1000 + 300 + 100 + 50 + 20;
        assert_eq!(lin.apply(999_999, &x, past), expected);
        // The network correcting the line, at half weight.
        let residual = Correction {
            network_q15: 1 << 14,
            ..lin
        };
        assert_eq!(residual.apply(2000, &x, past), expected + 1000);
        assert_eq!(residual.apply(-2000, &x, past), expected - 1000);
        // Saturates rather than wrapping.
        let huge = le32(&[i32::MAX, i32::MAX, i32::MAX]);
        let sat = Correction {
            shift: 0,
            weights: I32s(&huge),
            lags: I32s(&[]),
            ..lin
        };
        assert_eq!(sat.apply(0, &[i16::MAX; 3], past), i32::MAX);
    }
}

//! PI-LongNet-CNN, the float reference model (docs/design.md 4.1), in burn.
//!
//! `[batch, time, channels]` normalised inputs go through the multi-scale causal CNN, the
//! dilated attention blocks, the gated fusion and the calibration head; every position gets a
//! prediction, and a position's output depends only on the `receptive_field` samples ending at
//! it and on absolute sample indices (for the dilation pattern), never on where the chunk
//! starts. That is what makes chunked training (docs/design.md 3.3) and exact streaming inference on
//! the MCU (docs/design.md 6.3) possible; both properties are tested.

pub mod attention;
pub mod cnn;
pub mod config;
pub mod fusion;
pub mod gated;
pub mod head;
pub mod mask;
pub mod slice;

use burn::module::Module;
use burn::nn::{Lstm, LstmConfig};
use burn::tensor::{Device, Int, Tensor, TensorData};

use attention::DilatedAttentionBlock;
use cnn::MultiScaleCnn;
pub use config::{
    Backbone, BlockConfig, BranchConfig, DataSize, ModelConfig, Preset, RecordTooShort,
    SHORT_WINDOWS, Sizing,
};
use fusion::GatedFusion;
use head::{CalibrationHead, DeviceCorrection};

/// A quantization point of the network, named for the export tool's calibration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Tap {
    /// Depthwise convolution output of CNN stream `i`.
    Depthwise(usize),
    /// Pointwise output of stream `i` (before its layer norm).
    Pointwise(usize),
    /// Gate input `a` (first half) of stream `i`, after the layer norm.
    StreamA(usize),
    /// Gate input `b` of stream `i`.
    StreamB(usize),
    /// Gate output of stream `i`.
    StreamGate(usize),
    /// The local CNN vector (input of the first block).
    Local,
    /// Query of block `i`.
    Query(usize),
    /// Key of block `i`.
    Key(usize),
    /// Value of block `i`.
    Value(usize),
    /// Attention output projection of block `i`.
    AttnOut(usize),
    /// Residual stream after attention of block `i`.
    AfterAttn(usize),
    /// Feed-forward gate input `a` of block `i`.
    FfA(usize),
    /// Feed-forward gate input `b` of block `i`.
    FfB(usize),
    /// Feed-forward gate output of block `i`.
    FfGate(usize),
    /// Feed-forward output of block `i`.
    FfOut(usize),
    /// Output of block `i`.
    Block(usize),
    /// Fusion gate logits.
    FusionLogits,
    /// Fused feature `z`.
    Fused,
    /// Residual head hidden layer, before `tanh`.
    ResidualHidden,
}

/// Sees intermediate tensors of a forward pass (the export tool records their ranges).
pub trait Probe {
    /// Called with every tapped tensor, `[batch, time, width]`.
    fn record(&mut self, tap: Tap, t: &Tensor<3>);
}

/// A probe that records nothing (training and inference).
pub struct NoProbe;

impl Probe for NoProbe {
    fn record(&mut self, _: Tap, _: &Tensor<3>) {}
}

/// What one forward pass yields at every position.
#[derive(Clone, Debug)]
pub struct ModelOutput {
    /// Calibrated value, normalised reference units, `[batch, time]`.
    pub y: Tensor<2>,
    /// Drift state, `[batch, time]`.
    pub delta: Tensor<2>,
    /// Fused feature `z`, `[batch, time, d]` (for alignment and the OOD distance).
    pub z: Tensor<3>,
}

/// burn's initialisers draw from one process-wide RNG: every construction holds this lock,
/// so that a seeded one (seed, then draw) is never interleaved with another thread's draws.
static INIT_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Which sensor a row comes from: the index of its correction vector (gain, offset, lag, drift
/// constants) in the model. Not burn's compute device, which is a `burn::tensor::Device`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct SensorId(pub usize);

impl SensorId {
    /// The well-calibrated source sensor.
    pub const SOURCE: SensorId = SensorId(0);
    /// The target sensor the correction is transferred to.
    pub const TARGET: SensorId = SensorId(1);
}

/// The whole model.
#[derive(Module, Debug)]
pub struct PiLongNet {
    /// Local feature extractor.
    pub cnn: MultiScaleCnn,
    /// Long-context blocks.
    pub blocks: Vec<DilatedAttentionBlock>,
    /// The LSTM of the `lstm-transfer` baseline (in place of the blocks), else none.
    pub lstm: Option<Lstm>,
    /// Fusion of long and local vectors.
    pub fusion: GatedFusion,
    /// Calibration and drift heads.
    pub head: CalibrationHead,
    /// Device correction vectors.
    pub eta: DeviceCorrection,
    /// The sizes the model was built with.
    #[module(skip)]
    pub config: ModelConfig,
}

impl PiLongNet {
    /// A model with unseeded initial weights, for loading a record into.
    pub fn new(config: &ModelConfig, device: &Device) -> Self {
        let _guard = INIT_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        Self::build(config, device).materialized()
    }

    /// A freshly initialised model whose weights follow from `seed` alone, also while other
    /// threads build models.
    pub fn seeded(config: &ModelConfig, seed: u64, device: &Device) -> Self {
        let _guard = INIT_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        device.seed(seed);
        Self::build(config, device).materialized()
    }

    /// burn initialises parameters lazily, at their first use: drawing every one now keeps
    /// the draws inside the lock (a first forward pass on another thread would interleave).
    fn materialized(self) -> Self {
        struct Draw;
        impl burn::module::ModuleVisitor for Draw {
            fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
                let _ = param.val();
            }
        }
        self.visit(&mut Draw);
        self
    }

    fn build(config: &ModelConfig, device: &Device) -> Self {
        let d = config.d_model;
        PiLongNet {
            cnn: MultiScaleCnn::new(
                config.channels,
                config.cnn_width,
                &config.kernels,
                d,
                device,
            ),
            blocks: config
                .blocks
                .iter()
                .map(|b| DilatedAttentionBlock::new(d, config.heads, mask::slots(b), device))
                .collect(),
            lstm: (config.lstm_context > 0).then(|| LstmConfig::new(d, d, true).init(device)),
            fusion: GatedFusion::new(d, device),
            head: CalibrationHead::new(d, config.residual_hidden, device),
            eta: DeviceCorrection::new(config.devices, device),
            config: config.clone(),
        }
    }

    /// Key rows and absent-key masks of every block for a chunk of `len` positions starting
    /// at absolute index `start`.
    fn slot_tensors(
        &self,
        start: i64,
        len: usize,
        device: &Device,
    ) -> Vec<(Tensor<1, Int>, Tensor<2>)> {
        self.config
            .blocks
            .iter()
            .map(|b| {
                let n = mask::slots(b);
                let (pos, present) = mask::slot_keys(b, start, len);
                let absent: Vec<f32> = present
                    .into_iter()
                    .map(|p| if p { 0.0 } else { attention::ABSENT })
                    .collect();
                (
                    Tensor::from_data(TensorData::new(pos, [len * n]), device),
                    Tensor::from_data(TensorData::new(absent, [len, n]), device),
                )
            })
            .collect()
    }

    /// Forward pass over `x: [batch, len, channels]` whose first position has absolute sample
    /// index `start`, with `sensor`'s correction.
    pub fn forward(&self, x: Tensor<3>, start: i64, sensor: SensorId) -> ModelOutput {
        self.forward_probed(x, start, sensor, &mut NoProbe)
    }

    /// [`Self::forward`], showing every [`Tap`] to `probe`.
    pub fn forward_probed(
        &self,
        x: Tensor<3>,
        start: i64,
        sensor: SensorId,
        probe: &mut dyn Probe,
    ) -> ModelOutput {
        let [_, len, _] = x.dims();
        let device = x.device();
        let local = self.cnn.forward(x, probe);
        probe.record(Tap::Local, &local);
        let mut h = local.clone();
        for (i, (block, (keys, absent))) in self
            .blocks
            .iter()
            .zip(self.slot_tensors(start, len, &device))
            .enumerate()
        {
            h = block.forward(h, keys, absent, i, probe);
            probe.record(Tap::Block(i), &h);
        }
        if let Some(lstm) = &self.lstm {
            // Starts from a zero state at the chunk's first sample: the chunk's context is
            // its memory (truncated back-propagation through `lstm_context` samples).
            h = lstm.forward(h, None).0;
        }
        let z = self.fusion.forward(h, local, probe);
        probe.record(Tap::Fused, &z);
        let out = self.head.forward(z.clone(), &self.eta, sensor, probe);
        ModelOutput {
            y: out.y,
            delta: out.delta,
            z,
        }
    }

    /// Samples of history one output depends on, itself included.
    pub fn receptive_field(&self) -> usize {
        self.config.receptive_field()
    }
}

//! PI-LongNet-CNN, the float reference model (DESIGN.md section 1), in burn.
//!
//! `[batch, time, channels]` normalised inputs go through the multi-scale causal CNN, the
//! dilated attention blocks, the gated fusion and the calibration head; every position gets a
//! prediction, and a position's output depends only on the `receptive_field` samples ending at
//! it and on absolute sample indices (for the dilation pattern), never on where the chunk
//! starts. That is what makes chunked training (DESIGN 4.3) and exact streaming inference on
//! the MCU (DESIGN 5.3) possible; both properties are tested.

pub mod attention;
pub mod cnn;
pub mod config;
pub mod fusion;
pub mod gated;
pub mod head;
pub mod mask;

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};

use attention::DilatedAttentionBlock;
use cnn::MultiScaleCnn;
pub use config::{BlockConfig, BranchConfig, ModelConfig, Preset};
use fusion::GatedFusion;
use head::{CalibrationHead, DeviceCorrection};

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

/// The whole model.
#[derive(Module, Debug)]
pub struct PiLongNet {
    /// Local feature extractor.
    pub cnn: MultiScaleCnn,
    /// Long-context blocks.
    pub blocks: Vec<DilatedAttentionBlock>,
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
    /// A freshly initialised model (burn's initialisers draw from the device's seeded RNG:
    /// call `burn::tensor::Device::seed` first for reproducibility).
    pub fn new(config: &ModelConfig, device: &Device) -> Self {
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
    /// index `start`, with device `dev`'s correction.
    pub fn forward(&self, x: Tensor<3>, start: i64, dev: usize) -> ModelOutput {
        let [_, len, _] = x.dims();
        let device = x.device();
        let local = self.cnn.forward(x);
        let mut h = local.clone();
        for (block, (keys, absent)) in self
            .blocks
            .iter()
            .zip(self.slot_tensors(start, len, &device))
        {
            h = block.forward(h, keys, absent);
        }
        let z = self.fusion.forward(h, local);
        let out = self.head.forward(z.clone(), &self.eta, dev);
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

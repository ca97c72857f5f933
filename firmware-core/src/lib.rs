#![doc = include_str!("../README.md")]
#![no_std]
#![deny(unsafe_code)]

/// Residual alarms, the step detector and the confidence flag.
mod alarm;
/// Re-anchoring the output from reference points taken on the device.
mod anchor;
/// The weight blob container: header, CRCs, capacity checks, zero-copy payload.
pub mod blob;
/// Dot products, with the Cortex-M4's dual 16-bit multiply-accumulates where it has them.
mod dsp;
/// The streaming engine: the facade over the forward pass, the rings and the alarms.
mod engine;
/// Fixed-point conventions shared by the host (quantizer, data pipeline) and the firmware.
pub mod fixed;
/// The decoupling detector: does the principal reading still follow the process?
pub mod follow;
/// The forward pass of one position.
mod forward;
/// Why a reading is refused.
mod input;
/// The network's integer layers as stored in a blob.
pub mod layers;
/// Sigmoid and exponential by interpolated lookup table; integer softmax.
pub mod lut;
/// The blob payload: the quantized model, physics constants, alarm statistics.
pub mod model;
/// Requantization by multiplier and shift, int8 x int16 dot products, integer square root.
pub mod quant;
/// The recorded input stream the host writes and the firmware replays.
pub mod recording;
/// The streaming state between samples and the monotonicity probe.
mod rings;

pub use alarm::{Alarms, Confidence, STEP_LAGS, Scores, step_features};
pub use anchor::{Anchor, Interval, Recalibration, ReferenceError};
pub use blob::BlobError;
pub use engine::{Engine, Output};
pub use follow::{Follow, follow_features, follow_len};
pub use input::InputError;

/// What the workspace's integration tests reach beyond the public API (the forward pass of
/// one position and the trait through which it reads the past, to check the engine's rings
/// against a full-history recomputation). Behind the `testing` feature: not for firmware.
#[cfg(feature = "testing")]
pub mod testing {
    pub use crate::forward::{History, Position, evaluate};

    /// The dot-product kernels as the engine calls them (the Cortex-M4 ones with the `dsp`
    /// feature) and the portable loops they must equal, for the on-chip kernel test.
    pub mod kernels {
        pub use crate::dsp::portable;
        pub use crate::dsp::{
            MAX_PACKED, Packed, dot_i8_i16_i32, dot_i16_i16, dot_packed, dot2_packed, pack_into,
            packed_words,
        };
    }
}

/// The capacities the engine types are built with, named where they are chosen. A blob whose
/// model needs more than an engine type holds is refused by that type at load.
pub mod capacity {
    /// Input channels (principal, temperature, auxiliaries), both presets.
    pub const CHANNELS: usize = 8;
    /// Longest causal kernel (samples).
    pub const KERNEL: usize = 16;
    /// Dilated-attention blocks.
    pub const BLOCKS: usize = 4;
    /// Key slots per block, the position itself included.
    pub const SLOTS: usize = 24;

    /// The `edge` preset (and the smaller `tiny`): hidden width 32.
    pub mod edge {
        /// Hidden width `d_model`.
        pub const D_MODEL: usize = 32;
        /// Concatenated CNN branch width.
        pub const CNN_WIDTH: usize = 64;
    }

    /// The `paper` preset: hidden width 128.
    pub mod paper {
        /// Hidden width `d_model`.
        pub const D_MODEL: usize = 128;
        /// Concatenated CNN branch width.
        pub const CNN_WIDTH: usize = 128;
    }
}

/// An engine sized for the `edge` preset (and `tiny`): 8 channels, d = 32, 4 blocks.
pub type EdgeEngine<'a> = Engine<
    'a,
    { capacity::CHANNELS },
    { capacity::edge::D_MODEL },
    { capacity::edge::CNN_WIDTH },
    { capacity::KERNEL },
    { capacity::BLOCKS },
    { capacity::SLOTS },
>;
/// An engine sized for the `paper` preset: 8 channels, d = 128, 4 blocks.
pub type PaperEngine<'a> = Engine<
    'a,
    { capacity::CHANNELS },
    { capacity::paper::D_MODEL },
    { capacity::paper::CNN_WIDTH },
    { capacity::KERNEL },
    { capacity::BLOCKS },
    { capacity::SLOTS },
>;

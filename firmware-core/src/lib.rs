//! The firmware core: what runs on the edge controller next to the sensor.
//!
//! `#![no_std]`, no `alloc`, no reachable panic, integer arithmetic only, every buffer
//! sized at compile time (see the repository's `docs/design.md`, section 6). This crate depends on nothing else
//! in the workspace: the blob schema lives here so that the host-side `export` tool and
//! the firmware agree on one definition.
//!
//! Layers: [`fixed`] and [`quant`] (number formats, requantization, dot products, layer-norm
//! standardisation), [`lut`] (sigmoid/tanh/exp tables, integer softmax), [`layers`] (the
//! network's layers as stored in a blob), [`model`] (the blob payload and its load-time
//! checks), [`blob`] (the checked container), [`engine`] (streaming inference over ring
//! buffers) and [`alarm`] (residual alarms, confidence).
#![no_std]
#![deny(unsafe_code)]

/// Residual alarms and the confidence flag.
pub mod alarm;
/// The weight blob container: header, CRCs, capacity checks, zero-copy payload.
pub mod blob;
/// The streaming engine.
pub mod engine;
/// Fixed-point conventions shared by the host (quantizer, data pipeline) and the firmware.
pub mod fixed;
/// The network's integer layers as stored in a blob.
pub mod layers;
/// Sigmoid and exponential by interpolated lookup table; integer softmax.
pub mod lut;
/// The blob payload: the quantized model, physics constants, alarm statistics.
pub mod model;
/// Requantization by multiplier and shift, int8 x int16 dot products, integer square root.
pub mod quant;

pub use alarm::{Alarms, Confidence, Scores};
pub use engine::{Engine, InputError, Output};

/// An engine sized for the `edge` preset (6 channels, d = 32, three blocks).
pub type EdgeEngine<'a> = Engine<'a, 8, 32, 64, 16, 4, 24>;
/// An engine sized for the `paper` preset (d = 128, four blocks).
pub type PaperEngine<'a> = Engine<'a, 8, 128, 128, 16, 4, 24>;

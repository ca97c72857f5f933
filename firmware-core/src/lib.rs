//! The firmware core: what runs on the edge controller next to the sensor.
//!
//! `#![no_std]`, no `alloc`, no reachable panic, integer arithmetic only, every buffer
//! sized at compile time (see `DESIGN.md` section 5). This crate depends on nothing else
//! in the workspace: the blob schema lives here so that the host-side `export` tool and
//! the firmware agree on one definition.
//!
//! At this stage of the project the crate holds the fixed-point conventions shared by the
//! host and the firmware, the checked blob container, requantization by multiplier and
//! shift with the int8 x int16 dense kernel and layer-norm standardisation, and table-driven
//! sigmoid and integer softmax. The layer schema inside the blob, the conv and attention layers built from
//! these kernels, the streaming engine and the residual alarms are later work.
#![no_std]
#![deny(unsafe_code)]

/// The weight blob container: header, CRCs, capacity checks, zero-copy payload.
pub mod blob;
/// Fixed-point conventions shared by the host (quantizer, data pipeline) and the firmware.
pub mod fixed;
/// Sigmoid and exponential by interpolated lookup table; integer softmax.
pub mod lut;
/// Requantization by multiplier and shift, int8 x int16 dot products, integer square root.
pub mod quant;

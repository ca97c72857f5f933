//! The firmware core: what runs on the edge controller next to the sensor.
//!
//! `#![no_std]`, no `alloc`, no reachable panic, integer arithmetic only, every buffer
//! sized at compile time (see `DESIGN.md` section 5). This crate depends on nothing else
//! in the workspace: the blob schema lives here so that the host-side `export` tool and
//! the firmware agree on one definition.
//!
//! At this stage of the project the crate holds only the fixed-point conventions shared by
//! the host and the firmware; the blob loader, the integer kernels, the streaming engine
//! and the residual alarms are built on top of them by later work.
#![no_std]
#![deny(unsafe_code)]

/// Fixed-point conventions shared by the host (quantizer, data pipeline) and the firmware.
pub mod fixed;

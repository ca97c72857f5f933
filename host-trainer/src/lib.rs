//! Host side of the calibration-transfer product: the benchmark simulator, the data
//! pipeline (CSV with a column-role schema, normalisation, splits, causal chunks, label
//! masks) and, built on them, the float model, training and metrics.
//!
//! The `host-trainer` binary is the command-line front end; everything it does is reachable
//! from this library so that the workspace's integration tests drive the same code.

pub mod atomic_file;
pub mod backend;
pub mod bench;
pub mod classical;
pub mod compare;
pub mod data;
pub mod demo;
pub mod losses;
pub mod metrics;
pub mod model;
pub mod pipeline;
pub mod plots;
pub mod predict;
pub mod progress;
pub mod regime;
pub mod run;
pub mod select;
pub mod sim;
pub mod summary;
pub mod train;

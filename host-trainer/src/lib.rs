//! Host side of the calibration-transfer product: the plant simulator, the data pipeline
//! (CSV with a column-role schema, normalisation, splits, causal chunks, label masks) and,
//! built on them, the float model, training, the classical corrections, selection, predict,
//! metrics and the study.
//!
//! This crate is below the `export` crate (which reads its float model) and the `calib`
//! command line (which drives both); it depends on neither. Where the study needs the
//! integer engine it asks through [`study::int_engine::EdgeMeasure`].

pub mod backend;
pub mod classical;
pub mod compare;
pub mod data;
pub mod files;
pub mod fleet;
pub mod folds;
pub mod linalg;
pub mod losses;
pub mod metrics;
pub mod model;
pub mod outputs;
pub mod pareto;
pub mod pipeline;
pub mod plots;
pub mod predict;
pub mod progress;
pub mod regime;
pub mod run;
pub mod select;
pub mod sim;
pub mod sketch;
pub mod stats;
pub mod study;
pub mod train;

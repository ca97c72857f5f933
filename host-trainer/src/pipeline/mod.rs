//! The `train`, `evaluate` and `predict` commands as library functions, one stage per file:
//! `lines` (resolve and read the lines), `train` (train or resume a run), `residuals`
//! (residual statistics for the alarms), `model` (the finished float model), `values` (what the model
//! and the candidates give), [`evaluate`] (score the test part).
//!
//! The command line, the study and the integration tests all go through here.

use std::path::PathBuf;

use crate::data::DataError;
use crate::run::RunError;
use crate::train::TrainError;

mod bases;
mod evaluate;
mod lines;
mod model;
mod residuals;
mod train;
mod values;

pub use crate::classical::ResidualBases;
pub use crate::metrics::TestPredictions;
pub use evaluate::*;
pub use lines::*;
pub use model::*;
pub use residuals::*;
pub use train::*;
pub use values::*;

/// Everything that can stop `train` or `evaluate`.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// Bad input data.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A run folder problem.
    #[error(transparent)]
    Run(#[from] RunError),
    /// Training stopped.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// A line name that is neither in `--data DIR` nor a file.
    #[error("unknown line \"{name}\": {reason}")]
    UnknownLine {
        /// What was given.
        name: String,
        /// Why it does not resolve.
        reason: String,
    },
    /// Source and target do not have the same input channels.
    #[error(
        "source {source_path} has input channels [{source_channels}] but target {target_path} has [{target_channels}]: they must match (check the schema)"
    )]
    ChannelMismatch {
        /// Source file.
        source_path: PathBuf,
        /// Source channels.
        source_channels: String,
        /// Target file.
        target_path: PathBuf,
        /// Target channels.
        target_channels: String,
    },
    /// Source and target sampling intervals differ.
    #[error(
        "source samples every {source_dt} s but target every {target_dt} s: resample one of them"
    )]
    SamplingMismatch {
        /// Source dt.
        source_dt: f64,
        /// Target dt.
        target_dt: f64,
    },
    /// Neither a new run nor one to resume was given.
    #[error("nothing to train: give --source, --target and --out, or --resume RUN")]
    NothingToTrain,
    /// `--out` already holds a run.
    #[error("{0} already holds a run: continue it with --resume {0}, or choose another --out")]
    RunExists(PathBuf),
}

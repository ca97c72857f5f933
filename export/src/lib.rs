//! The export side: a trained run (float, burn) becomes a checked integer blob for the
//! firmware core, and the blob is checked against the run.
//!
//! [`calibrate`] records activation ranges, [`prune`] makes pruning masks and fine-tunes under
//! them, [`quantize`] prunes, folds and quantizes,
//! [`loaded`] opens a finished run, [`build`] makes a blob of it (the step detector fitted by
//! [`step_fit`], the alarms set by [`thresholds`], both on the clean streams of [`history`]), [`inspect`] reads one back, [`replay`] drives the engine over a line on the
//! host, [`accuracy`] compares engine and float model on some rows, [`verify`] reports that on the
//! test part and measures the alarms (with the offsets [`inject`] adds), [`latency`]
//! times both, [`record`] writes an input stream and the host's outputs for the firmware.

pub mod accuracy;
pub mod build;
pub mod c_array;
pub mod calibrate;
pub mod compress;
pub mod follow_fit;
pub mod history;
pub mod inject;
pub mod inspect;
pub mod latency;
pub mod loaded;
pub mod prune;
pub mod quantize;
pub mod record;
pub mod replay;
pub mod step_fit;
pub mod stuck_fit;
pub mod thresholds;
pub mod verify;

use std::path::{Path, PathBuf};

use firmware_core::blob::BlobError;
use host_trainer::files::FileError;
use host_trainer::pipeline::PipelineError;
use host_trainer::run::RunError;

/// Why an export command failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// Reading the run or its data failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// A file could not be read or written.
    #[error(transparent)]
    File(#[from] FileError),
    /// A blob was refused.
    #[error("{path}: blob refused: {error}")]
    Blob {
        /// The file.
        path: PathBuf,
        /// Why.
        error: BlobError,
    },
    /// An option out of its range.
    #[error("{0}")]
    BadArgument(String),
    /// A recording given beside the run (`--history`, `--stream`) that is not of its line.
    #[error("{path}: refused as a recording of the run's line: {reason}")]
    Recording {
        /// The file.
        path: PathBuf,
        /// What does not fit.
        reason: history::Mismatch,
    },
    /// A run of a method the integer engine does not implement.
    #[error(
        "{path}: method {method} cannot be exported: the integer engine runs models with dilated-attention blocks and no LSTM or classical correction (pi-longnet-cnn, no-physics, no-alignment)"
    )]
    Unsupported {
        /// The run folder.
        path: PathBuf,
        /// Its method.
        method: &'static str,
    },
    /// The integer engine misses the accuracy bounds on the validation part: no blob written.
    #[error(
        "{run}: the integer engine misses the accuracy bounds on the validation part (RMSE {:.4} against the float model's {:.4}, bound x{}; |float - int| p99 {:.4}, bound {:.4}; {} rows refused): the blob was not written; check the data for outliers (`calib check`), or give --allow-inexact to write it anyway",
        accuracy.rmse_int, accuracy.rmse_float, crate::accuracy::MAX_RMSE_RATIO, accuracy.p99_abs_diff, accuracy.p99_bound, accuracy.refused_rows
    )]
    Inexact {
        /// The run folder.
        run: PathBuf,
        /// What was measured.
        accuracy: Box<crate::accuracy::Accuracy>,
    },
    /// The run's values are beyond what the engine's Q16.16 interface holds.
    #[error(
        "{run}: column \"{column}\" reaches {value:e} in the training part, beyond the ±32767 the edge engine reads (engineering values cross its interface as Q16.16): every such reading would saturate; convert the column to a larger unit (kPa, not Pa) in the data and retrain"
    )]
    BeyondEdgeReach {
        /// The run folder.
        run: PathBuf,
        /// The column.
        column: String,
        /// Its largest-magnitude value.
        value: f64,
    },
    /// The blob was exported from another run than the one it is checked against.
    #[error(
        "{blob} was exported from another run (run id {blob_run:016x}) than {run} (run id {run_id:016x}): give the run the blob came from, or export this run's blob"
    )]
    OtherRun {
        /// The blob.
        blob: PathBuf,
        /// The run id in the blob.
        blob_run: u64,
        /// The run folder.
        run: PathBuf,
        /// Its id.
        run_id: u64,
    },
}

/// Reads a blob file.
pub fn read_blob(path: &Path) -> Result<Vec<u8>, ExportError> {
    Ok(std::fs::read(path).map_err(FileError::io(path))?)
}

impl From<RunError> for ExportError {
    /// A run folder problem is a problem reading the run (one variant, not two paths to it).
    fn from(e: RunError) -> Self {
        ExportError::Pipeline(e.into())
    }
}

//! The export side: a trained run (float, burn) becomes a checked integer blob for the
//! firmware core, and the blob is checked against the run.
//!
//! [`calibrate`] records activation ranges, [`prune`] makes pruning masks and fine-tunes under
//! them, [`quantize`] prunes, folds and quantizes,
//! [`blobs`] builds and inspects blob files, [`stream`] drives the engine over a line on the
//! host, [`verify`] compares engine and float model and measures the alarms, [`latency`]
//! times both, [`record`] writes an input stream and the host's outputs for the firmware.

pub mod blobs;
pub mod calibrate;
pub mod latency;
pub mod prune;
pub mod quantize;
pub mod record;
pub mod stream;
pub mod verify;

use std::path::{Path, PathBuf};

use firmware_core::blob::BlobError;
use host_trainer::pipeline::PipelineError;
use host_trainer::run::RunError;

/// Why an export command failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// Reading the run or its data failed.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// A run folder problem.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A blob was refused.
    #[error("{path}: blob refused: {error}")]
    Blob {
        /// The file.
        path: PathBuf,
        /// Why.
        error: BlobError,
    },
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// An option out of its range.
    #[error("{0}")]
    BadArgument(String),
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
}

/// Reads a blob file.
pub fn read_blob(path: &Path) -> Result<Vec<u8>, ExportError> {
    std::fs::read(path).map_err(|e| ExportError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

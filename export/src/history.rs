//! The clean streams the monitors are fitted on: the target's training and validation parts
//! and any unlabelled recordings of the same line (`calib export --history`, weeks of readings
//! a user has without references). Recordings are read one at a time and dropped after each
//! visit, so the fit holds one recording at most, never all of them; every sum the fits keep
//! is bounded (normal equations, [`host_trainer::sketch::Sketch`]).

use std::ops::Range;
use std::path::{Path, PathBuf};

use host_trainer::data::Series;

use crate::ExportError;
use crate::loaded::LoadedRun;

/// Fewest rows a recording must have to be used (the step predictor needs five consecutive
/// rows; a recording shorter than this holds no hour worth fitting on).
pub const MIN_RECORDING_ROWS: usize = 16;

/// Why a recording does not fit the run it is given with.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Mismatch {
    /// Other input channels than the run's.
    #[error("input channels [{found}] but the run was trained on [{expected}]")]
    Channels {
        /// The recording's, comma-separated.
        found: String,
        /// The run's.
        expected: String,
    },
    /// Another sampling interval (more than 1 % off): its residuals are not the run's.
    #[error(
        "sampled every {found_s} s but the run every {expected_s} s: resample it to the run's interval"
    )]
    Interval {
        /// The recording's median interval, seconds.
        found_s: f64,
        /// The run's.
        expected_s: f64,
    },
    /// Too few rows to fit anything on.
    #[error("{rows} rows, fewer than the {MIN_RECORDING_ROWS} a recording needs")]
    TooShort {
        /// Rows read.
        rows: usize,
    },
}

/// Reads `path` with the run's target schema and checks that it is a recording of the run's
/// line: the same channels, the same sampling interval, enough rows.
pub fn read_recording(path: &Path, run: &LoadedRun) -> Result<Series, ExportError> {
    let series = host_trainer::data::read_series(path, &run.info().target.schema)
        .map_err(host_trainer::pipeline::PipelineError::from)?;
    let refuse = |reason| ExportError::Recording {
        path: path.to_path_buf(),
        reason,
    };
    if series.channel_names != run.target.channel_names {
        return Err(refuse(Mismatch::Channels {
            found: series.channel_names.join(", "),
            expected: run.target.channel_names.join(", "),
        }));
    }
    let expected_s = run.info().model.dt_s;
    if (series.dt_s - expected_s).abs() > 0.01 * expected_s {
        return Err(refuse(Mismatch::Interval {
            found_s: series.dt_s,
            expected_s,
        }));
    }
    if series.len() < MIN_RECORDING_ROWS {
        return Err(refuse(Mismatch::TooShort { rows: series.len() }));
    }
    Ok(series)
}

/// Which clean stream a stretch of rows comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// The target's training part (the network was fitted to it).
    Training,
    /// The target's validation part.
    Validation,
    /// A `--history` recording.
    History,
}

/// The clean streams of one export: the run's target parts and its history recordings.
pub struct CleanStreams<'r> {
    run: &'r LoadedRun,
    history: &'r [PathBuf],
}

impl<'r> CleanStreams<'r> {
    /// The target's parts of `run` and the recordings in `history`.
    pub fn new(run: &'r LoadedRun, history: &'r [PathBuf]) -> Self {
        CleanStreams { run, history }
    }

    /// The run.
    pub fn run(&self) -> &'r LoadedRun {
        self.run
    }

    /// Calls `each(series, rows, part)` on the training part, the validation part and every
    /// recording (whole), reading each recording when its turn comes.
    pub fn visit(
        &self,
        mut each: impl FnMut(&Series, Range<usize>, Part) -> Result<(), ExportError>,
    ) -> Result<(), ExportError> {
        let split = &self.run.prep.split;
        each(&self.run.target, split.train.clone(), Part::Training)?;
        each(&self.run.target, split.validation.clone(), Part::Validation)?;
        for path in self.history {
            let series = read_recording(path, self.run)?;
            let rows = 0..series.len();
            each(&series, rows, Part::History)?;
        }
        Ok(())
    }
}

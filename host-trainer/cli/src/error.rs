//! Why a command failed, and the exit code that says so: 0 ok, 1 a check failed, 2 bad usage
//! or input, 130 interrupted (the shell's code for Ctrl-C).

use std::path::PathBuf;
use std::process::ExitCode;

use export::ExportError;
use host_trainer::data::DataError;
use host_trainer::files::FileError;
use host_trainer::model::RecordTooShort;
use host_trainer::pipeline::PipelineError;
use host_trainer::predict::PredictError;
use host_trainer::sim::SimError;
use host_trainer::study::StudyError;
use host_trainer::train::TrainError;

/// Everything a command can fail with; each layer's error keeps its type (and its source).
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// An option out of its range or a combination that makes no sense.
    #[error("{0}")]
    Usage(String),
    /// The data files or schema.
    #[error(transparent)]
    Data(#[from] DataError),
    /// `--preset auto` found no model the record can train.
    #[error(transparent)]
    TooShort(#[from] RecordTooShort),
    /// The simulator's description.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Training, evaluating or reading a run.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// Applying a run to a new file.
    #[error(transparent)]
    Predict(#[from] PredictError),
    /// The study.
    #[error(transparent)]
    Study(#[from] StudyError),
    /// Building, reading or checking a blob.
    #[error(transparent)]
    Export(#[from] ExportError),
    /// A file or folder of the command itself.
    #[error(transparent)]
    File(#[from] FileError),
    /// The output is in the way (exists, or is not the command's to replace).
    #[error(transparent)]
    Output(#[from] host_trainer::outputs::OutputError),
    /// A fleet folder.
    #[error(transparent)]
    Fleet(#[from] host_trainer::fleet::FleetError),
    /// A check ran and did not pass (its report is printed).
    #[error("{0}")]
    CheckFailed(String),
}

impl CliError {
    /// Whether the command stopped on Ctrl-C (training checkpointed, study cells kept).
    pub fn interrupted(&self) -> bool {
        let train =
            |e: &PipelineError| matches!(e, PipelineError::Train(TrainError::Interrupted { .. }));
        match self {
            CliError::Pipeline(e) => train(e),
            CliError::Predict(PredictError::Pipeline(e)) => train(e),
            CliError::Export(ExportError::Pipeline(e)) => train(e),
            CliError::Study(StudyError::Interrupted { .. }) => true,
            CliError::Study(StudyError::Cell { error, .. }) => train(error),
            _ => false,
        }
    }

    /// The process exit code.
    pub fn exit_code(&self) -> ExitCode {
        ExitCode::from(self.code())
    }

    /// [`CliError::exit_code`] as a number.
    pub fn code(&self) -> u8 {
        if self.interrupted() {
            130
        } else if matches!(
            self,
            CliError::CheckFailed(_) | CliError::Export(ExportError::Inexact { .. })
        ) {
            1
        } else {
            2
        }
    }

    /// What kind of failure, one word: `usage`, `data`, `too_short`, `simulator`, `pipeline`,
    /// `predict`, `study`, `export`, `file`, `output`, `fleet`, `check_failed`, or `interrupted`.
    pub fn kind(&self) -> &'static str {
        if self.interrupted() {
            return "interrupted";
        }
        match self {
            CliError::Usage(_) => "usage",
            CliError::Data(_) => "data",
            CliError::TooShort(_) => "too_short",
            CliError::Sim(_) => "simulator",
            CliError::Pipeline(_) => "pipeline",
            CliError::Predict(_) => "predict",
            CliError::Study(_) => "study",
            CliError::Export(_) => "export",
            CliError::File(_) => "file",
            CliError::Output(_) => "output",
            CliError::Fleet(_) => "fleet",
            CliError::CheckFailed(_) => "check_failed",
        }
    }

    /// The error as `--json` prints it on stdout:
    /// `{"error": {"kind": .., "message": .., "exit_code": ..}}`.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "error": {
                "kind": self.kind(),
                "message": self.to_string(),
                "exit_code": self.code(),
            }
        })
    }
}

/// A file error for `path`, as a `map_err` argument.
pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> CliError {
    let f = FileError::io(path);
    move |source| CliError::File(f(source))
}

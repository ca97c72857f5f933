//! A training run's folder: everything later commands need, so they take only `--run`.
//!
//! ```text
//! RUN/run.json        format version, settings, model sizes, where the data came from (paths
//!                     and schema), stratum names, label counts, chosen weights
//! RUN/norm.json       input normalisation fitted on the source training part
//! RUN/model.bpk       the final model (burnpack record)
//! RUN/eta.json        device correction vectors [alpha, beta, tau_s, kappa] (source, target)
//! RUN/residuals.json  residual statistics and strata centroids, for the firmware's alarms
//! RUN/train_log.jsonl one line per validation: stage, step, loss, score
//! RUN/checkpoint/     resumable state while training (removed when the run finishes)
//! RUN/report.json     written by `evaluate`
//! ```

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::data::{NormStats, Schema};
use crate::files::FileError;
use crate::model::ModelConfig;
use crate::train::TrainSettings;

/// Version of the run folder layout; a run of another version is refused.
pub const RUN_FORMAT_VERSION: u32 = 2;

/// Errors about run folders.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A file of the run could not be read or written.
    #[error(transparent)]
    File(#[from] FileError),
    /// The run folder is not the tool's to write (see [`crate::outputs`]).
    #[error(transparent)]
    Output(#[from] crate::outputs::OutputError),
    /// The run has no record of what it ships (written by an older version).
    #[error("{0}: the run has no selection record: retrain it with this version")]
    NoSelection(PathBuf),
    /// The folder is not a run.
    #[error("{0} is not a run folder (no run.json): train one with `calib train --out DIR`")]
    NotARun(PathBuf),
    /// The run was written by another version of the tool.
    #[error(
        "{path} has run format version {found}, this tool reads version {expected}: retrain it with this version"
    )]
    Version {
        /// The run.json.
        path: PathBuf,
        /// Version found.
        found: u32,
        /// Version supported.
        expected: u32,
    },
    /// The run did not finish training.
    #[error("{0} has not finished training: continue it with `calib train --resume {0}`")]
    Unfinished(PathBuf),
    /// An input file changed since the run started.
    #[error(
        "{path} changed since the run started (its content hash differs from run.json's): resuming would train on other data; restore the file, or start a new run"
    )]
    InputChanged {
        /// The file.
        path: PathBuf,
    },
}

/// Where a line's data came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataRef {
    /// Line name (file stem).
    pub name: String,
    /// Absolute path of the CSV.
    pub path: PathBuf,
    /// Schema the file is read with.
    pub schema: Schema,
}

/// Device correction vector of one device.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Eta {
    /// Gain.
    pub alpha: f64,
    /// Offset (normalised reference units).
    pub beta: f64,
    /// Relaxation constant, seconds.
    pub tau_s: f64,
    /// Thermal coupling of the drift state.
    pub kappa: f64,
}

/// Both sensors' correction vectors (`eta.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Etas {
    /// The source sensor's.
    pub source: Eta,
    /// The target sensor's.
    pub target: Eta,
}

impl Etas {
    /// The vector of `sensor`.
    pub fn of(&self, sensor: crate::model::SensorId) -> &Eta {
        if sensor == crate::model::SensorId::TARGET {
            &self.target
        } else {
            &self.source
        }
    }
}

/// `run.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// [`RUN_FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// How it was trained.
    pub settings: TrainSettings,
    /// Model sizes.
    pub model: ModelConfig,
    /// Source data.
    pub source: DataRef,
    /// Target data.
    pub target: DataRef,
    /// Stratum names shared by source and target.
    pub strata: Vec<String>,
    /// Labelled target rows used for training and for validation.
    pub labels: [usize; 2],
    /// Chosen (lambda_a, lambda_p), once finished.
    pub lambdas: Option<(f64, f64)>,
    /// True once `model.bpk` is written.
    pub finished: bool,
    /// Validation score at the start of every stage (phase 1, then phases 2 and 3 per cell).
    #[serde(default, deserialize_with = "crate::stats::nan_as_null::many")]
    pub initial_scores: Vec<f64>,
    /// Best validation score of every stage.
    #[serde(default, deserialize_with = "crate::stats::nan_as_null::many")]
    pub stage_scores: Vec<f64>,
    /// The classical correction fitted after training (`bias-slope`, `pds`).
    #[serde(default)]
    pub correction: Option<crate::train::correction::Correction>,
    /// The network's cross-fitted values on the validation references, (row, normalised
    /// value), that selection scores it by ([`crate::train::cross_fit`]); empty in runs of
    /// earlier versions, which are scored by the shipped network's values.
    #[serde(default)]
    pub cross_fitted: Vec<(usize, f32)>,
    /// Target rows with a reference in the train, validation and test parts.
    pub referenced: [usize; 3],
    /// Why `--preset auto` chose the preset (None when it was named).
    pub preset_reason: Option<String>,
    /// What the run ships and why (every candidate's validation and test RMSE), once finished.
    pub selection: Option<crate::select::Selection>,
    /// Warnings about the data (few referenced validation or test rows).
    pub warnings: Vec<String>,
    /// Under `--method auto`, the classical corrections the network is trained on top of.
    pub residual: Option<crate::classical::ResidualBases>,
    /// Further source units merged with `source` into one domain.
    #[serde(default)]
    pub more_sources: Vec<DataRef>,
    /// What the run was trained from: a hash of every input file and of the settings (absent
    /// in runs of earlier versions, which are not checked).
    #[serde(default)]
    pub inputs: Option<Inputs>,
}

/// Fewest referenced rows a validation or test part should have for its figures to mean much.
pub const MIN_SCORED_ROWS: usize = 30;

/// Warnings for parts with fewer than [`MIN_SCORED_ROWS`] referenced rows.
pub fn few_reference_warnings(referenced: [usize; 3]) -> Vec<String> {
    [("validation", referenced[1]), ("test", referenced[2])]
        .into_iter()
        .filter(|(_, n)| *n < MIN_SCORED_ROWS)
        .map(|(part, n)| {
            format!(
                "the target's {part} part has only {n} referenced rows (fewer than {MIN_SCORED_ROWS}): its RMSE is a rough figure"
            )
        })
        .collect()
}

/// The warning for a label budget that sets references aside: `kept` of the `referenced` rows
/// of the target's training part are used (none when it keeps them all).
pub fn label_budget_warning(
    budget: crate::data::LabelBudget,
    kept: usize,
    referenced: usize,
) -> Option<String> {
    (kept < referenced).then(|| {
        format!(
            "the label budget ({}) keeps {kept} of the {referenced} referenced rows of the target's training part and sets {} aside: that is the simulator's protocol for comparing methods; to calibrate a real sensor keep them all (the default, --labels all)",
            budget.describe(),
            referenced - kept
        )
    })
}

/// The fingerprint of a run's inputs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Inputs {
    /// Every data file (source units, target) and its FNV-1a hash, hexadecimal.
    pub files: Vec<(PathBuf, String)>,
    /// Hash of the settings, the model and the schemas as `run.json` records them.
    pub settings: String,
    /// Hash of all of it: the run's identity, which its blobs carry.
    pub run_id: String,
}

impl Inputs {
    /// Hashes the data files of `info` and its settings.
    pub fn of(info: &RunInfo) -> Result<Inputs, FileError> {
        let mut files = Vec::new();
        for d in std::iter::once(&info.source)
            .chain(&info.more_sources)
            .chain(std::iter::once(&info.target))
        {
            files.push((
                d.path.clone(),
                format!("{:016x}", crate::files::hash_file(&d.path)?),
            ));
        }
        let described = serde_json::json!({
            "settings": info.settings,
            "model": info.model,
            "source": info.source,
            "more_sources": info.more_sources,
            "target": info.target,
        });
        let settings =
            crate::files::fnv1a(crate::files::FNV_START, described.to_string().as_bytes());
        let mut id = crate::files::fnv1a(crate::files::FNV_START, &settings.to_le_bytes());
        for (_, h) in &files {
            id = crate::files::fnv1a(id, h.as_bytes());
        }
        Ok(Inputs {
            files,
            settings: format!("{settings:016x}"),
            run_id: format!("{id:016x}"),
        })
    }

    /// The first input file whose content is not what the run was trained from.
    pub fn changed(&self) -> Result<Option<PathBuf>, FileError> {
        for (path, hash) in &self.files {
            if format!("{:016x}", crate::files::hash_file(path)?) != *hash {
                return Ok(Some(path.clone()));
            }
        }
        Ok(None)
    }

    /// The run's identity as a number (what a blob's header carries).
    pub fn id(&self) -> u64 {
        u64::from_str_radix(&self.run_id, 16).unwrap_or(0)
    }
}

/// Paths of a run folder.
#[derive(Clone, Debug)]
pub struct RunDir(pub PathBuf);

impl RunDir {
    /// Every file and folder a train writes into its run folder (its manifest lists them):
    /// `run.json`, `norm.json`, `model.bpk`, `eta.json`, `residuals.json`, `train_log.jsonl`,
    /// `checkpoint`.
    pub const FILES: [&str; 7] = [
        "run.json",
        "norm.json",
        "model.bpk",
        "eta.json",
        "residuals.json",
        "train_log.jsonl",
        crate::train::checkpoint::DIR,
    ];

    /// `run.json`.
    pub fn info(&self) -> PathBuf {
        self.0.join(Self::FILES[0])
    }
    /// `norm.json`.
    pub fn norm(&self) -> PathBuf {
        self.0.join(Self::FILES[1])
    }
    /// `model.bpk`.
    pub fn model(&self) -> PathBuf {
        self.0.join(Self::FILES[2])
    }
    /// `eta.json`.
    pub fn eta(&self) -> PathBuf {
        self.0.join(Self::FILES[3])
    }
    /// `residuals.json`.
    pub fn residuals(&self) -> PathBuf {
        self.0.join(Self::FILES[4])
    }
    /// `train_log.jsonl`.
    pub fn log(&self) -> PathBuf {
        self.0.join(Self::FILES[5])
    }

    /// Reads `run.json`, checking the version.
    pub fn load_info(&self) -> Result<RunInfo, RunError> {
        let path = self.info();
        if !path.exists() {
            return Err(RunError::NotARun(self.0.clone()));
        }
        let value: serde_json::Value = read_json(&path)?;
        let found = value
            .get("format_version")
            .and_then(serde_json::Value::as_u64)
            .unwrap_or(0) as u32;
        if found != RUN_FORMAT_VERSION {
            return Err(RunError::Version {
                path,
                found,
                expected: RUN_FORMAT_VERSION,
            });
        }
        Ok(serde_json::from_value(value).map_err(FileError::json(path))?)
    }

    /// Reads `run.json` and requires a finished run.
    pub fn load_finished(&self) -> Result<RunInfo, RunError> {
        let info = self.load_info()?;
        if !info.finished {
            return Err(RunError::Unfinished(self.0.clone()));
        }
        Ok(info)
    }

    /// Reads `norm.json`.
    pub fn load_norm(&self) -> Result<NormStats, RunError> {
        read_json(&self.norm())
    }
}

/// Reads a JSON file.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, RunError> {
    let text = std::fs::read_to_string(path).map_err(FileError::io(path))?;
    Ok(serde_json::from_str(&text).map_err(FileError::json(path))?)
}

/// Writes a JSON file atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), RunError> {
    let text = serde_json::to_string_pretty(value).expect("run files serialize");
    Ok(
        crate::files::write_atomic(path, |w| std::io::Write::write_all(w, text.as_bytes()))
            .map_err(FileError::io(path))?,
    )
}

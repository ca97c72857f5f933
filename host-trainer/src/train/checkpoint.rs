//! Resumable training state.
//!
//! Training is a list of stages (phase 1; then phase 2 and 3 for every cell of the weight
//! grid). A finished stage leaves its best model in `checkpoint/stage-<k>.bpk`; the running
//! stage leaves its model, optimizer and best-so-far every few steps and on Ctrl-C. Every
//! random draw of a step is derived from (seed, stage, step), so a resumed run reaches the
//! same parameters as an uninterrupted one.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::files::FileError;

/// Progress of a run, as saved in `checkpoint/state.json`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Validation score of every finished stage, in stage order.
    pub finished: Vec<f64>,
    /// Validation score of every stage's starting point, in stage order.
    pub initial: Vec<f64>,
    /// Next step of the running stage.
    pub step: usize,
    /// Best validation score of the running stage so far.
    pub best_score: Option<f64>,
}

/// Paths inside a run's `checkpoint/` folder.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    dir: PathBuf,
}

impl Checkpoint {
    /// The checkpoint folder of `run`.
    pub fn of(run: &Path) -> Checkpoint {
        Checkpoint {
            dir: run.join("checkpoint"),
        }
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// State file.
    pub fn state(&self) -> PathBuf {
        self.dir.join("state.json")
    }

    /// Best model of finished stage `k`.
    pub fn stage(&self, k: usize) -> PathBuf {
        self.dir.join(format!("stage-{k}.bpk"))
    }

    /// Current model of the running stage.
    pub fn current(&self) -> PathBuf {
        self.dir.join("current.bpk")
    }

    /// Best model of the running stage.
    pub fn best(&self) -> PathBuf {
        self.dir.join("best.bpk")
    }

    /// Optimizer of the running stage.
    pub fn optimizer(&self) -> PathBuf {
        self.dir.join("optimizer.bpk")
    }

    /// Reads the state (a missing file is a fresh run).
    pub fn load_state(&self) -> Result<State, FileError> {
        match std::fs::read_to_string(self.state()) {
            Ok(text) => serde_json::from_str(&text).map_err(FileError::json(self.state())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(State::default()),
            Err(e) => Err(FileError::io(self.state())(e)),
        }
    }

    /// Writes the state atomically.
    pub fn save_state(&self, state: &State) -> Result<(), FileError> {
        let text = serde_json::to_string_pretty(state).map_err(FileError::json(self.state()))?;
        crate::files::write_atomic(&self.state(), |w| {
            std::io::Write::write_all(w, text.as_bytes())
        })
        .map_err(FileError::io(self.state()))
    }
}

/// Saves a burn record to `path` through a temporary file, so a kill mid-write leaves the
/// previous file intact.
pub fn save_record(record: burn::store::ModuleRecord, path: &Path) -> Result<(), FileError> {
    let tmp = path.with_extension("bpk.partial");
    record.save(&tmp).map_err(FileError::record(&tmp))?;
    std::fs::rename(&tmp, path).map_err(FileError::io(path))
}

//! A fleet on shared storage: many target units calibrated against one source, each unit an
//! independent task that any scheduler (a local pool, a Slurm array, a Kubernetes Indexed
//! Job) can run, rerun or resume without locks.
//!
//! The folder is the whole protocol. `fleet.json` (the [`Plan`]) names the source, the schema,
//! the training options and every accepted unit with its content hash; `source/` holds the
//! source phase, trained once and read by every unit; `units/<id>/` belongs to one task alone
//! and ends with `status.json` ([`UnitStatus`]), written last and atomically, so that a unit
//! is done exactly when its status says so for the same inputs ([`Plan::inputs_key`]). A
//! killed task leaves at most its own `units/<id>/work/`, which the next attempt removes.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

use crate::files::{FileError, hash_file};

/// Version of `fleet.json` and `status.json`; other versions are refused.
pub const FORMAT_VERSION: u32 = 1;

/// The plan's file in the fleet folder.
pub const PLAN_FILE: &str = "fleet.json";

/// A unit's status file in its folder.
pub const STATUS_FILE: &str = "status.json";

/// What failed reading or writing a fleet folder.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FleetError {
    /// A file of the fleet.
    #[error(transparent)]
    File(#[from] FileError),
    /// `fleet.json` written by another version.
    #[error(
        "{path}: fleet format {found}, this calib reads {FORMAT_VERSION}: plan the fleet again with this version"
    )]
    Version {
        /// The plan.
        path: PathBuf,
        /// Its version.
        found: u32,
    },
    /// No unit with that index or id.
    #[error("the fleet has {units} units (indices 0 to {last}); there is no unit {asked}", last = units.saturating_sub(1))]
    NoSuchUnit {
        /// Units in the plan.
        units: usize,
        /// What was asked for.
        asked: String,
    },
    /// A unit task started before the fleet's source phase finished.
    #[error(
        "{fleet}: the fleet's source phase has not finished (no source/status.json): run `calib fleet source --fleet {fleet}` first (on Slurm the array job depends on it)"
    )]
    NoSource {
        /// The fleet folder.
        fleet: PathBuf,
    },
}

/// A file the fleet depends on, with the FNV-1a hash of its bytes.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct HashedFile {
    /// Absolute path.
    pub path: PathBuf,
    /// FNV-1a 64 of the content, hex.
    pub hash: String,
}

impl HashedFile {
    /// Hashes `path` (made absolute).
    pub fn of(path: &Path) -> Result<HashedFile, FileError> {
        let path = std::fs::canonicalize(path).map_err(FileError::io(path))?;
        let hash = format!("{:016x}", hash_file(&path)?);
        Ok(HashedFile { path, hash })
    }
}

/// One accepted unit of the plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Unit {
    /// Unit id (the file stem; unique in the plan).
    pub id: String,
    /// Its CSV and content hash.
    pub file: HashedFile,
    /// Rows with inputs.
    pub rows: usize,
    /// Referenced rows per part (training, validation, test).
    pub referenced: [usize; 3],
}

/// A unit left out of the plan, with the typed reason.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Refused {
    /// The path as given.
    pub path: PathBuf,
    /// The error's kind (as `--json` errors name it).
    pub kind: String,
    /// The message.
    pub message: String,
}

/// `fleet.json`: what every unit task of the fleet runs with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The version of calib that planned it.
    pub calib_version: String,
    /// The source line.
    pub source: HashedFile,
    /// The schema every line is read with (None: the simulator's columns).
    pub schema: Option<HashedFile>,
    /// The `calib train` options every unit is trained with (besides source, target, out).
    pub train_args: Vec<String>,
    /// The accepted units, in the order of their indices.
    pub units: Vec<Unit>,
    /// The units left out, with their reasons.
    pub refused: Vec<Refused>,
    /// How many units the source phase trains over the whole adaptation grid first (the
    /// pilot), so that every unit then trains only the cell that did best on them; 0: every
    /// unit searches the grid itself. No pilot where the training options name a grid.
    #[serde(default = "default_pilot")]
    pub pilot: usize,
    /// The `calib train` options the pilot chose for every unit (after [`Plan::train_args`]),
    /// read from the source phase's status by [`Plan::load`]; empty before it or without one.
    #[serde(skip)]
    pub tuned_args: Vec<String>,
}

/// Pilot units of a fleet unless `fleet plan --pilot` says otherwise.
pub const DEFAULT_PILOT: usize = 3;

fn default_pilot() -> usize {
    DEFAULT_PILOT
}

/// `source/status.json`: the fleet's source phase finished, and what its pilot chose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SourceStatus {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The source line it was trained on.
    pub source: HashedFile,
    /// Seconds it took (the pilot included).
    pub seconds: f64,
    /// Options for every unit's `calib train` (the pilot's grid cell), empty without a pilot.
    #[serde(default)]
    pub tuned_args: Vec<String>,
    /// The pilot's units and their cells' scores.
    #[serde(default)]
    pub pilot: Vec<PilotUnit>,
}

/// One pilot unit: each grid cell's lambdas and validation score over its best cell's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PilotUnit {
    /// Unit id.
    pub unit: String,
    /// `((lambda_a, lambda_p), score / the unit's lowest score)` per cell.
    pub cells: Vec<((f64, f64), f64)>,
}

impl SourceStatus {
    /// The fleet's source status when it finished for the plan's source (the same content
    /// hash: a source edited after it ran needs it again).
    pub fn load(fleet: &Path, plan: &Plan) -> Option<SourceStatus> {
        std::fs::read(source_dir(fleet).join(STATUS_FILE))
            .ok()
            .and_then(|b| serde_json::from_slice::<SourceStatus>(&b).ok())
            .filter(|s| s.source.hash == plan.source.hash)
    }
}

/// The pilot's choice: the cell with the lowest mean relative score over the pilot units
/// (each unit's scores over its own best, so that no unit weighs more for its scale); ties
/// go to the earlier cell. None without cells.
pub fn pilot_cell(units: &[PilotUnit]) -> Option<(f64, f64)> {
    let first = units.first()?;
    let mean = |k: usize| {
        units
            .iter()
            .map(|u| u.cells.get(k).map_or(f64::INFINITY, |c| c.1))
            .sum::<f64>()
            / units.len() as f64
    };
    (0..first.cells.len())
        .min_by(|&a, &b| mean(a).total_cmp(&mean(b)).then(a.cmp(&b)))
        .map(|k| first.cells[k].0)
}

/// Each cell's score over the lowest of them (the unit's best cell scores 1).
pub fn relative_scores(cells: &[((f64, f64), f64)]) -> Vec<((f64, f64), f64)> {
    let best = cells.iter().map(|c| c.1).fold(f64::INFINITY, f64::min);
    cells.iter().map(|&(l, s)| (l, s / best)).collect()
}

impl Plan {
    /// Reads `FLEET/fleet.json`, refusing another format version.
    pub fn load(fleet: &Path) -> Result<Plan, FleetError> {
        let path = fleet.join(PLAN_FILE);
        let bytes = std::fs::read(&path).map_err(FileError::io(&path))?;
        let mut plan: Plan = serde_json::from_slice(&bytes).map_err(FileError::json(&path))?;
        if plan.format_version != FORMAT_VERSION {
            return Err(FleetError::Version {
                path,
                found: plan.format_version,
            });
        }
        plan.tuned_args = SourceStatus::load(fleet, &plan)
            .map(|s| s.tuned_args)
            .unwrap_or_default();
        Ok(plan)
    }

    /// The unit at `index`, or with the id `id` (one of them given).
    pub fn unit(&self, index: Option<usize>, id: Option<&str>) -> Result<usize, FleetError> {
        let found = match (index, id) {
            (Some(i), _) => (i < self.units.len()).then_some(i),
            (None, Some(id)) => self.units.iter().position(|u| u.id == id),
            (None, None) => None,
        };
        found.ok_or_else(|| FleetError::NoSuchUnit {
            units: self.units.len(),
            asked: index.map_or_else(|| id.unwrap_or("").to_string(), |i| i.to_string()),
        })
    }

    /// Every unit's `calib train` options: the plan's, then the pilot's.
    pub fn unit_train_args(&self) -> impl Iterator<Item = &String> {
        self.train_args.iter().chain(&self.tuned_args)
    }

    /// Everything unit `i`'s result depends on, as one key: calib's version, the source, the
    /// schema, the training options (the pilot's too) and the unit's file. A finished unit
    /// whose status holds the same key is not run again.
    pub fn inputs_key(&self, i: usize) -> String {
        let described = serde_json::json!({
            "calib": self.calib_version,
            "source": self.source.hash,
            "schema": self.schema.as_ref().map(|s| &s.hash),
            "train": self.unit_train_args().collect::<Vec<_>>(),
            "unit": self.units[i].file.hash,
        });
        let h = crate::files::fnv1a(crate::files::FNV_START, described.to_string().as_bytes());
        format!("{h:016x}")
    }
}

/// CRC-32 (IEEE) of a file's bytes, for the provisioning manifest.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// One unit's row of the fleet report (`fleet.csv`, `report.json`, `report.html`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReportRow {
    /// Unit id.
    pub unit: String,
    /// `ok`, `failed`, `not_run`, or `stale` (done with other inputs).
    pub status: String,
    /// The failing stage (train, export, evaluate, verify, task).
    pub stage: String,
    /// The failure's message, or the unit's warnings.
    pub message: String,
    /// What the unit ships.
    pub ships: String,
    /// Its test RMSE.
    pub test_rmse: f64,
    /// The lowest test RMSE of its classical corrections.
    pub best_classical_rmse: f64,
    /// The uncorrected reading's test RMSE.
    pub uncorrected_rmse: f64,
    /// `test_rmse / best_classical_rmse`.
    pub ratio_to_best_classical: f64,
    /// Measured coverage of the nominal 90 % interval.
    pub coverage: f64,
    /// The blob's size, bytes.
    pub blob_bytes: u64,
    /// Integer engine's test RMSE over the float model's.
    pub int_float_ratio: f64,
    /// Alarms on the test part.
    pub test_alarms: u64,
    /// Seconds the unit's task took.
    pub seconds: f64,
    /// The unit's folder.
    pub folder: PathBuf,
}

/// Unit `id`'s folder in `fleet`.
pub fn unit_dir(fleet: &Path, id: &str) -> PathBuf {
    fleet.join("units").join(id)
}

/// The fleet's source-phase folder (the shared phase-1 models and its status).
pub fn source_dir(fleet: &Path) -> PathBuf {
    fleet.join("source")
}

/// Whether the fleet's source phase finished for the plan's source (the same content hash:
/// a source edited after it ran needs it again).
pub fn source_done(fleet: &Path, plan: &Plan) -> bool {
    SourceStatus::load(fleet, plan).is_some()
}

/// How a unit's task ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Trained, exported and verified.
    Ok,
    /// A stage failed; the others did not run.
    Failed {
        /// The stage: train, export, evaluate or verify.
        stage: String,
        /// The error's kind (as `--json` errors name it).
        kind: String,
        /// The message.
        message: String,
        /// The exit code the stage's command gave.
        exit_code: i32,
    },
}

/// A finished unit's figures (all on its own test part).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UnitFigures {
    /// What the unit ships.
    pub ships: String,
    /// Its test RMSE.
    pub test_rmse: f64,
    /// The lowest test RMSE of the classical corrections.
    pub best_classical_rmse: f64,
    /// The uncorrected reading's test RMSE.
    pub uncorrected_rmse: f64,
    /// Measured coverage of the nominal 90 % interval.
    pub coverage: f64,
    /// The blob's size, bytes.
    pub blob_bytes: u64,
    /// Its CRC-32 as `inspect` prints it.
    pub blob_crc: String,
    /// Integer engine's test RMSE over the float model's.
    pub int_float_ratio: f64,
    /// Alarms the integer engine raised on the test part.
    pub test_alarms: u64,
    /// Warnings of the run and its evaluation.
    pub warnings: Vec<String>,
}

/// `units/<id>/status.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnitStatus {
    /// [`FORMAT_VERSION`].
    pub format_version: u32,
    /// The unit id.
    pub unit: String,
    /// [`Plan::inputs_key`] it ran with.
    pub inputs: String,
    /// How it ended.
    pub outcome: Outcome,
    /// Its figures (when it ended well).
    pub figures: Option<UnitFigures>,
    /// Wall-clock seconds of the task.
    pub seconds: f64,
    /// Wall-clock seconds of each stage that ran (train, export, evaluate, verify).
    #[serde(default)]
    pub stage_seconds: Vec<(String, f64)>,
}

impl UnitStatus {
    /// Reads a unit's status; None when there is none or it does not parse (a unit never
    /// finished, or finished by another version).
    pub fn load(dir: &Path) -> Option<UnitStatus> {
        let bytes = std::fs::read(dir.join(STATUS_FILE)).ok()?;
        serde_json::from_slice::<UnitStatus>(&bytes)
            .ok()
            .filter(|s| s.format_version == FORMAT_VERSION)
    }

    /// Writes it atomically as the unit's last file.
    pub fn store(&self, dir: &Path) -> Result<(), FileError> {
        let path = dir.join(STATUS_FILE);
        let text = serde_json::to_vec_pretty(self).map_err(FileError::json(&path))?;
        crate::files::write_bytes(&path, &text)
    }

    /// Finished well with `inputs`.
    pub fn done_with(&self, inputs: &str) -> bool {
        self.inputs == inputs && self.outcome == Outcome::Ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan(dir: &Path) -> Plan {
        let f = dir.join("u.csv");
        std::fs::write(&f, "a\n1\n").unwrap();
        let file = HashedFile::of(&f).unwrap();
        Plan {
            format_version: FORMAT_VERSION,
            calib_version: "0".into(),
            source: file.clone(),
            schema: None,
            train_args: vec!["--seed".into(), "1".into()],
            units: vec![Unit {
                id: "U000".into(),
                file,
                rows: 1,
                referenced: [1, 0, 0],
            }],
            refused: Vec::new(),
            pilot: DEFAULT_PILOT,
            tuned_args: Vec::new(),
        }
    }

    #[test]
    fn the_pilot_chooses_the_cell_best_on_average_relative_to_each_units_best() {
        let unit = |scores: [f64; 3]| PilotUnit {
            unit: "U".into(),
            cells: relative_scores(&[
                ((0.1, 0.1), scores[0]),
                ((0.1, 1.0), scores[1]),
                ((1.0, 0.1), scores[2]),
            ]),
        };
        // Unit one's scale is ten times unit two's: its absolute gaps must not decide.
        let units = [unit([10.0, 10.5, 12.0]), unit([1.1, 1.0, 1.2])];
        assert_eq!(units[0].cells[0].1, 1.0);
        assert_eq!(pilot_cell(&units), Some((0.1, 1.0)));
        assert_eq!(pilot_cell(&units[..1]), Some((0.1, 0.1)));
        // A tie goes to the earlier cell; no units, no choice.
        assert_eq!(pilot_cell(&[unit([1.0, 1.0, 2.0])]), Some((0.1, 0.1)));
        assert_eq!(pilot_cell(&[]), None);
    }

    #[test]
    fn the_inputs_key_follows_every_input_and_a_status_says_done_only_for_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = plan(dir.path());
        let key = p.inputs_key(0);
        let mut other = p.clone();
        other.train_args.push("--preset".into());
        assert_ne!(other.inputs_key(0), key);
        let mut other = p.clone();
        other.units[0].file.hash = "changed".into();
        assert_ne!(other.inputs_key(0), key);
        let status = UnitStatus {
            format_version: FORMAT_VERSION,
            unit: "U000".into(),
            inputs: key.clone(),
            outcome: Outcome::Ok,
            figures: None,
            seconds: 1.0,
            stage_seconds: Vec::new(),
        };
        status.store(dir.path()).unwrap();
        let back = UnitStatus::load(dir.path()).unwrap();
        assert!(back.done_with(&key) && !back.done_with("other"));
        assert_eq!(p.unit(None, Some("U000")).unwrap(), 0);
        assert!(matches!(
            p.unit(Some(3), None),
            Err(FleetError::NoSuchUnit { units: 1, .. })
        ));
        // The source phase counts as done only for the plan's source content.
        assert!(!source_done(dir.path(), &p));
        std::fs::create_dir_all(source_dir(dir.path())).unwrap();
        let done = SourceStatus {
            format_version: FORMAT_VERSION,
            source: p.source.clone(),
            seconds: 1.0,
            tuned_args: vec!["--grid-align".into(), "1".into()],
            pilot: Vec::new(),
        };
        std::fs::write(
            source_dir(dir.path()).join(STATUS_FILE),
            serde_json::to_vec(&done).unwrap(),
        )
        .unwrap();
        assert!(source_done(dir.path(), &p));
        // The pilot's options reach every unit's through the plan, and its inputs key.
        std::fs::write(dir.path().join(PLAN_FILE), serde_json::to_vec(&p).unwrap()).unwrap();
        let loaded = Plan::load(dir.path()).unwrap();
        assert_eq!(loaded.tuned_args, done.tuned_args);
        assert_eq!(loaded.unit_train_args().count(), 4);
        assert_ne!(loaded.inputs_key(0), key);
        let mut edited = p.clone();
        edited.source.hash = "edited".into();
        assert!(!source_done(dir.path(), &edited));
        // Another version's plan is refused by name.
        let mut old = p.clone();
        old.format_version = 0;
        std::fs::write(
            dir.path().join(PLAN_FILE),
            serde_json::to_vec(&old).unwrap(),
        )
        .unwrap();
        assert!(matches!(
            Plan::load(dir.path()),
            Err(FleetError::Version { found: 0, .. })
        ));
    }
}

//! `calib study`: the reference paper's study on our simulator, one command. Every method on every
//! target with the same splits, label masks and seeds (the main table), then the sweeps: label
//! efficiency, label policies, the donor/target transfer matrix, test-time noise,
//! synchronisation and thermal shifts, the int engine's accuracy and alarm delay, and latency
//! against window length.
//!
//! Work is cut into cells (one trained run and its evaluation each). A finished cell is a JSON
//! file under `STUDY/cells/`, so a stopped study resumes where it was and never recomputes a
//! finished cell; an interrupted cell resumes from its run's checkpoint. Phase 1 depends only
//! on the source, the backbone and the seed, so it is trained once per (donor, backbone, seed)
//! into `STUDY/pretrain/` and shared. Cells run on `workers` threads (training is
//! single-threaded on the CPU backends).

pub mod cells;
pub mod figures;
pub mod int_engine;
pub mod perturb;
pub mod results;

use serde::{Deserialize, Serialize};
use std::collections::{BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use crate::data::LabelPolicy;
use crate::model::Preset;
use crate::pipeline::PipelineError;
use crate::run::RunError;
use crate::train::Method;
use cells::{CellResult, CellSpec};

/// The main protocol's label share (the paper's 8 %).
pub const MAIN_FRACTION: f64 = 0.08;

/// What a study runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyConfig {
    /// Model size of every trained cell.
    pub preset: Preset,
    /// Seeds 0..seeds (initialisation, label masks, sampling, injected noise).
    pub seeds: u64,
    /// Steps of phases 1, 2, 3.
    pub steps: [usize; 3],
    /// The donor line of the main protocol.
    pub source: String,
    /// Target lines.
    pub targets: Vec<String>,
    /// Label shares of the label-efficiency sweep (the main share among them).
    pub label_fractions: Vec<f64>,
    /// Methods of the label-efficiency sweep.
    pub efficiency_methods: Vec<Method>,
    /// Label policies besides the main protocol's random-stratified one.
    pub policies: Vec<LabelPolicy>,
    /// Methods of the label-policy sweep.
    pub policy_methods: Vec<Method>,
    /// Runs the transfer matrix (every line as donor of every other, the product's method).
    pub matrix: bool,
    /// Methods scored under test-time perturbations.
    pub robustness_methods: Vec<Method>,
    /// Injected Gaussian noise on the principal reading, units (standard deviation).
    pub noise: Vec<f64>,
    /// Delays of the temperature and auxiliary channels against the principal, samples.
    pub sync: Vec<usize>,
    /// Sensor body temperature offsets, degrees C.
    pub thermal: Vec<f64>,
    /// Parallel training threads.
    pub workers: usize,
}

impl StudyConfig {
    /// The default study: 3 seeds, every sweep (26-33 minutes on 2 shared cores).
    pub fn full() -> StudyConfig {
        StudyConfig {
            preset: Preset::Tiny,
            seeds: 3,
            steps: [240, 120, 40],
            source: "S".into(),
            targets: (1..=5).map(|i| format!("T{i}")).collect(),
            label_fractions: vec![0.02, 0.06, MAIN_FRACTION, 0.24],
            efficiency_methods: vec![
                Method::PiLongnetCnn,
                Method::NoPhysics,
                Method::TransferTransformer,
            ],
            policies: vec![
                LabelPolicy::SteadyOnly,
                LabelPolicy::HighVibrationOnly,
                LabelPolicy::Balanced,
            ],
            policy_methods: vec![Method::PiLongnetCnn, Method::FineTunedCnn],
            matrix: true,
            robustness_methods: vec![
                Method::PiLongnetCnn,
                Method::SourceOnly,
                Method::TransferTransformer,
                Method::CnnMmd,
                Method::NoPhysics,
            ],
            noise: vec![0.0, 0.03, 0.06, 0.09, 0.12],
            sync: vec![0, 2, 4, 6, 8],
            thermal: vec![0.0, 5.0, 10.0, 15.0, 20.0],
            workers: 2,
        }
    }

    /// `--quick`: one seed, short training, the same sweeps (under 10 minutes on 2 cores).
    pub fn quick() -> StudyConfig {
        StudyConfig {
            seeds: 1,
            steps: [100, 50, 20],
            efficiency_methods: vec![Method::PiLongnetCnn, Method::NoPhysics],
            ..StudyConfig::full()
        }
    }

    /// Every line of the study.
    pub fn lines(&self) -> Vec<String> {
        let mut v = vec![self.source.clone()];
        v.extend(self.targets.iter().cloned());
        v
    }

    /// Every cell of the study, main table first, without duplicates.
    pub fn cells(&self) -> Vec<CellSpec> {
        let mut out: Vec<CellSpec> = Vec::new();
        let mut push = |c: CellSpec| {
            if !out.contains(&c) {
                out.push(c);
            }
        };
        for seed in 0..self.seeds {
            let main = |method: Method, target: &str| CellSpec {
                method,
                donor: self.source.clone(),
                target: target.to_string(),
                seed,
                fraction: MAIN_FRACTION,
                policy: LabelPolicy::RandomStratified,
            };
            for t in &self.targets {
                for m in Method::ALL {
                    push(main(m, t));
                }
                for &m in &self.efficiency_methods {
                    for &f in &self.label_fractions {
                        push(CellSpec {
                            fraction: f,
                            ..main(m, t)
                        });
                    }
                }
                for &m in &self.policy_methods {
                    for &policy in &self.policies {
                        push(CellSpec {
                            policy,
                            ..main(m, t)
                        });
                    }
                }
            }
            if self.matrix {
                for d in self.lines() {
                    for t in self.lines().into_iter().filter(|t| *t != d) {
                        push(CellSpec {
                            donor: d.clone(),
                            ..main(Method::PiLongnetCnn, &t)
                        });
                    }
                }
            }
        }
        out
    }
}

/// Why a study stopped.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A cell's training or evaluation failed.
    #[error("cell {cell}: {error}")]
    Cell {
        /// The cell's key.
        cell: String,
        /// What failed.
        error: Box<PipelineError>,
    },
    /// A study file could not be read or written.
    #[error(transparent)]
    Run(#[from] RunError),
    /// `STUDY` holds a study of another configuration.
    #[error(
        "{path} holds a study with other settings ({why}): resume it with the same options or choose another --out"
    )]
    OtherConfig {
        /// `study.json`.
        path: PathBuf,
        /// The first difference.
        why: String,
    },
    /// Stopped by Ctrl-C; finished cells are kept.
    #[error(
        "interrupted: {done} of {total} cells are finished; run the same command again to continue"
    )]
    Interrupted {
        /// Cells finished.
        done: usize,
        /// Cells in the study.
        total: usize,
    },
}

/// Files of a study folder.
pub struct StudyDir(pub PathBuf);

impl StudyDir {
    /// The configuration, written at the first start and checked on every resume.
    pub fn config(&self) -> PathBuf {
        self.0.join("study.json")
    }
    /// A finished cell's result.
    pub fn cell(&self, key: &str) -> PathBuf {
        self.0.join("cells").join(format!("{key}.json"))
    }
    /// A cell's run folder.
    pub fn run(&self, key: &str) -> PathBuf {
        self.0.join("runs").join(key)
    }
    /// Shared phase-1 models.
    pub fn pretrain(&self) -> PathBuf {
        self.0.join("pretrain")
    }
    /// Figures.
    pub fn figures(&self) -> PathBuf {
        self.0.join("figures")
    }
}

/// What the caller sees of a running study.
pub trait StudyProgress: Sync {
    /// The study has `total` cells, `done` of them finished before this start.
    fn start(&self, total: usize, done: usize);
    /// A cell finished (`None` result: it failed).
    fn finished(&self, spec: &CellSpec, result: Option<&CellResult>, seconds: f64);
    /// True stops the study after the running cells checkpoint.
    fn should_stop(&self) -> bool;
}

/// Runs (or resumes) the study described by `config` on the simulated lines in `data`, then
/// writes `results.json`, `results.md` and the figures. Returns the results.
pub fn run(
    data: &Path,
    config: &StudyConfig,
    out: &Path,
    progress: &dyn StudyProgress,
    edge: Option<&dyn int_engine::EdgeMeasure>,
) -> Result<results::Results, StudyError> {
    let dir = StudyDir(out.to_path_buf());
    check_config(&dir, config)?;
    for d in [dir.0.join("cells"), dir.0.join("runs")] {
        crate::files::create_dir_all(&d).map_err(RunError::from)?;
    }
    let specs = config.cells();
    let pending: Vec<CellSpec> = specs
        .iter()
        .filter(|s| !dir.cell(&s.key()).exists())
        .cloned()
        .collect();
    progress.start(specs.len(), specs.len() - pending.len());
    // Wave 1 trains one cell per shared phase-1 model, so that no two threads train the
    // same phase 1 at once; wave 2 is everything else.
    let mut seen = BTreeSet::new();
    let (first, rest): (Vec<CellSpec>, Vec<CellSpec>) = pending
        .into_iter()
        .partition(|s| s.pretrain_group().is_some_and(|g| seen.insert(g)));
    for wave in [first, rest] {
        run_wave(data, config, &dir, wave, progress, edge)?;
        if progress.should_stop() {
            let done = specs.iter().filter(|s| dir.cell(&s.key()).exists()).count();
            return Err(StudyError::Interrupted {
                done,
                total: specs.len(),
            });
        }
    }
    let latency = int_engine::latency(edge, data, config, &dir);
    let mut all = Vec::new();
    for s in &specs {
        all.push(crate::run::read_json::<CellResult>(&dir.cell(&s.key()))?);
    }
    let res = results::aggregate(config, &all, latency);
    results::write(&dir, &res)?;
    figures::write_all(&dir.figures(), &res).map_err(RunError::from)?;
    Ok(res)
}

/// Redraws the figures and rewrites `results.md` of the finished study in `out` from its
/// `results.json` alone (no cell is read or run): for a new figure style, or after the
/// figures were lost.
pub fn redraw(out: &Path) -> Result<results::Results, StudyError> {
    let dir = StudyDir(out.to_path_buf());
    let res: results::Results = crate::run::read_json(&dir.0.join("results.json"))?;
    results::write_markdown(&dir, &res)?;
    figures::write_all(&dir.figures(), &res).map_err(RunError::from)?;
    Ok(res)
}

fn check_config(dir: &StudyDir, config: &StudyConfig) -> Result<(), StudyError> {
    let path = dir.config();
    if path.exists() {
        let old: StudyConfig = crate::run::read_json(&path)?;
        // The worker count does not change any result.
        let same = StudyConfig {
            workers: config.workers,
            ..old.clone()
        };
        if same != *config {
            let a = serde_json::to_value(&old).unwrap_or_default();
            let b = serde_json::to_value(config).unwrap_or_default();
            let why = a
                .as_object()
                .and_then(|o| {
                    o.iter()
                        .find(|(k, v)| *k != "workers" && b.get(k.as_str()) != Some(v))
                        .map(|(k, v)| format!("{k} was {v}, now {}", b[k.as_str()]))
                })
                .unwrap_or_default();
            return Err(StudyError::OtherConfig { path, why });
        }
    } else {
        crate::files::create_dir_all(&dir.0).map_err(RunError::from)?;
        crate::run::write_json(&path, config)?;
    }
    Ok(())
}

/// Runs `cells` on the configured number of threads; the first failure stops the wave.
fn run_wave(
    data: &Path,
    config: &StudyConfig,
    dir: &StudyDir,
    cells: Vec<CellSpec>,
    progress: &dyn StudyProgress,
    edge: Option<&dyn int_engine::EdgeMeasure>,
) -> Result<(), StudyError> {
    let queue = Mutex::new(VecDeque::from(cells));
    let failure: Mutex<Option<StudyError>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..config.workers.max(1) {
            scope.spawn(|| {
                loop {
                    if progress.should_stop()
                        || failure.lock().unwrap_or_else(|e| e.into_inner()).is_some()
                    {
                        return;
                    }
                    let Some(spec) = queue.lock().unwrap_or_else(|e| e.into_inner()).pop_front()
                    else {
                        return;
                    };
                    let started = Instant::now();
                    match cells::run_cell(data, config, dir, &spec, progress, edge) {
                        Ok(Some(r)) => {
                            progress.finished(&spec, Some(&r), started.elapsed().as_secs_f64())
                        }
                        Ok(None) => {} // interrupted: resumes next time
                        Err(error) => {
                            progress.finished(&spec, None, started.elapsed().as_secs_f64());
                            *failure.lock().unwrap_or_else(|e| e.into_inner()) =
                                Some(StudyError::Cell {
                                    cell: spec.key(),
                                    error: Box::new(error),
                                });
                        }
                    }
                }
            });
        }
    });
    match failure.into_inner().unwrap_or_else(|e| e.into_inner()) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

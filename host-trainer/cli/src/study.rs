//! `study` (the paper's study: every method, baseline and ablation, with the sweeps) and
//! `backends` (training throughput of each compute backend).

use std::path::Path;
use std::time::Instant;

use host_trainer::backend::{self, Backend};
use host_trainer::model::Preset;
use host_trainer::pipeline;
use host_trainer::progress::{StudyBar, install_ctrl_c};
use host_trainer::sim::{self, Plant};
use host_trainer::study::{self, StudyConfig};
use host_trainer::train::{Method, TrainSettings};
use serde::Serialize;

use crate::args::three_steps;
use crate::edge::Edge;
use crate::error::{CliError, io};
use crate::output::Output;

/// The study's options beyond its configuration's defaults.
pub struct StudyArgs {
    /// One seed and short training.
    pub quick: bool,
    /// Seeds.
    pub seeds: Option<u64>,
    /// Target lines.
    pub targets: Option<Vec<String>>,
    /// Steps of phases 1, 2, 3.
    pub steps: Option<Vec<usize>>,
    /// Model size of the trained cells.
    pub preset: Option<Preset>,
    /// Leave out the transfer matrix.
    pub no_matrix: bool,
    /// Only the main table.
    pub main_only: bool,
    /// Parallel training threads.
    pub workers: usize,
}

impl StudyArgs {
    /// The configuration these options describe.
    pub fn config(self) -> Result<StudyConfig, CliError> {
        let mut config = if self.quick {
            StudyConfig::quick()
        } else {
            StudyConfig::full()
        };
        if let Some(n) = self.seeds {
            if n == 0 {
                return Err(CliError::Usage("--seeds must be at least 1".into()));
            }
            config.seeds = n;
        }
        if let Some(t) = self.targets {
            config.targets = t;
        }
        if let Some(s) = self.steps {
            config.steps = three_steps(s)?;
            if config.steps[0] == 0 {
                return Err(CliError::Usage(
                    "--steps: phase 1 needs at least one step".into(),
                ));
            }
        }
        if let Some(p) = self.preset {
            config.preset = p;
        }
        config.matrix = !self.no_matrix && !self.main_only;
        if self.main_only {
            config.efficiency_methods.clear();
            config.policy_methods.clear();
        }
        config.workers = self.workers.max(1);
        Ok(config)
    }
}

/// `study`: runs (or resumes) the study on the plant in `data` into `out`.
pub fn study(data: &Path, out: &Path, args: StudyArgs, output: Output) -> Result<(), CliError> {
    let config = args.config()?;
    for line in config.lines() {
        pipeline::resolve_line(Some(data), &line)?;
    }
    install_ctrl_c();
    let started = Instant::now();
    let bar = StudyBar::new();
    let results = study::run(data, &config, out, &bar, Some(&Edge))?;
    drop(bar);
    output.emit(&results.goals, || {
        for g in &results.goals {
            println!(
                "{} {}: {}",
                if g.met { "met   " } else { "MISSED" },
                g.goal,
                g.measured
            );
        }
        println!(
            "wrote {}, {} and {} ({:.0} s)",
            out.join("results.json").display(),
            out.join("results.md").display(),
            out.join("figures").display(),
            started.elapsed().as_secs_f64()
        );
    });
    Ok(())
}

/// One backend's training-step times.
#[derive(Serialize)]
struct BackendRow {
    backend: String,
    step_s_median: f64,
    step_s_min: f64,
    step_s_max: f64,
    positions_per_s: f64,
}

/// What `backends` measured.
#[derive(Serialize)]
struct Backends {
    preset: &'static str,
    steps: usize,
    cores: usize,
    batch: usize,
    outputs: usize,
    backends: Vec<BackendRow>,
    ratio_ndarray_over_flex: f64,
}

/// `backends`: times `steps` training steps of `preset` on each CPU backend, in one run.
pub fn backends(preset: Preset, steps: usize, output: Output) -> Result<(), CliError> {
    let settings = TrainSettings::for_preset(preset, Method::SourceOnly);
    let positions = (settings.batch * settings.outputs) as f64;
    let data = tempfile::tempdir().map_err(io(std::env::temp_dir()))?;
    let mut plant = Plant::builtin();
    plant.source_hours = 8.0;
    plant.target_hours = 4.0;
    sim::simulate_into(&plant, data.path(), &|_| {})?;
    let mut rows = Vec::new();
    for b in [Backend::Flex, Backend::Ndarray] {
        eprintln!(
            "timing {b:?}: {steps} training steps of the {} preset",
            preset.name()
        );
        let mut t = backend::time_training_steps(b, preset, steps.max(2), data.path())?;
        t.sort_by(f64::total_cmp);
        let median = t[t.len() / 2];
        rows.push(BackendRow {
            backend: format!("{b:?}").to_lowercase(),
            step_s_median: median,
            step_s_min: t[0],
            step_s_max: t[t.len() - 1],
            positions_per_s: positions / median,
        });
    }
    let r = Backends {
        preset: preset.name(),
        steps,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        batch: settings.batch,
        outputs: settings.outputs,
        ratio_ndarray_over_flex: rows[1].step_s_median / rows[0].step_s_median,
        backends: rows,
    };
    output.emit(&r, || {
        println!(
            "training step, {} preset, batch {} x {} outputs, {steps} steps, {} cores",
            r.preset, r.batch, r.outputs, r.cores
        );
        for b in &r.backends {
            println!(
                "  {:<8} median {:>7.1} ms  (min {:.1}, max {:.1})  {:>8.0} positions/s",
                b.backend,
                b.step_s_median * 1e3,
                b.step_s_min * 1e3,
                b.step_s_max * 1e3,
                b.positions_per_s
            );
        }
        println!(
            "  ratio ndarray/flex median: {:.2}",
            r.ratio_ndarray_over_flex
        );
    });
    Ok(())
}

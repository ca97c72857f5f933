//! `study`: the paper's study (every method, baseline and ablation, with the sweeps), with
//! the integer engine's figures from the export library.

use std::path::Path;
use std::time::Instant;

use host_trainer::model::Preset;
use host_trainer::pipeline;
use host_trainer::progress::{StudyBar, install_ctrl_c};
use host_trainer::study::{self, StudyConfig};

use crate::args::three_steps;
use crate::edge::Edge;
use crate::error::CliError;
use crate::output::Output;

/// The study's options beyond its configuration's defaults.
#[derive(clap::Args)]
pub struct StudyArgs {
    /// One seed and short training (the same studies).
    #[arg(long)]
    pub quick: bool,
    /// Seeds (default 3, or 1 with --quick).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Target lines (default T1..T5).
    #[arg(long, value_delimiter = ',')]
    pub targets: Option<Vec<String>>,
    /// Steps of phases 1, 2, 3 (default 240,120,40, or 100,50,20 with --quick).
    #[arg(long, value_delimiter = ',')]
    pub steps: Option<Vec<usize>>,
    /// Model size of the trained cells (default tiny: the 60-minute budget).
    #[arg(long, value_enum)]
    pub preset: Option<Preset>,
    /// Leave out the transfer matrix (every line as donor).
    #[arg(long)]
    pub no_matrix: bool,
    /// Only the main table (with its robustness and int-engine figures): no label-efficiency,
    /// label-policy or transfer-matrix cells. For larger presets, whose full study takes hours.
    #[arg(long)]
    pub main_only: bool,
    /// Parallel training threads.
    #[arg(long, default_value_t = 2)]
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
/// With no `data`, only redraws the finished study in `out` ([`study::redraw`]).
pub fn study(
    data: Option<&Path>,
    out: &Path,
    args: StudyArgs,
    output: Output,
) -> Result<(), CliError> {
    let Some(data) = data else {
        let results = study::redraw(out)?;
        output.emit(&results.goals, || {
            println!(
                "redrew {} and {} from {}",
                out.join("figures").display(),
                out.join("results.md").display(),
                out.join("results.json").display()
            )
        });
        return Ok(());
    };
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

//! `host-trainer`: simulate the benchmark, check data files, train calibration-transfer
//! models and evaluate them.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Args, Parser, Subcommand};
use host_trainer::backend::Backend;
use host_trainer::data::{LabelBudget, LabelPolicy, Schema, Split, SplitFractions, read_series};
use host_trainer::demo::{self, print_report, simulate};
use host_trainer::model::Preset;
use host_trainer::pipeline::{self, TrainRequest};
use host_trainer::progress::{TerminalProgress, install_ctrl_c};
use host_trainer::run::RunDir;
use host_trainer::sim::{self, Benchmark};
use host_trainer::train::{Method, TrainSettings};

/// `--labels`: which referenced rows keep their label.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum LabelsArg {
    /// Every reference present in the target's training part.
    All,
}

/// `--preset`: a named size, or None for `auto` (one chosen for the data).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct PresetArg(Option<Preset>);

fn parse_preset(s: &str) -> Result<PresetArg, String> {
    if s == "auto" {
        return Ok(PresetArg(None));
    }
    <Preset as clap::ValueEnum>::from_str(s, false)
        .map(|p| PresetArg(Some(p)))
        .map_err(|_| format!("{s:?} is not auto, paper, edge or tiny"))
}

/// Training settings shared by `train` and `compare`.
#[derive(Args, Clone)]
struct TrainArgs {
    /// Labels: every reference in the target's training part (the default).
    #[arg(long, value_enum, conflicts_with_all = ["label_fraction", "max_labels"])]
    labels: Option<LabelsArg>,
    /// Keep a seeded share F in (0, 1] of the referenced training rows (the simulator
    /// protocol uses 0.08).
    #[arg(long, conflicts_with = "max_labels")]
    label_fraction: Option<f64>,
    /// Keep at most N referenced training rows (seeded, spread by --label-policy).
    #[arg(long)]
    max_labels: Option<usize>,
    /// How the labels are spread over the regimes.
    #[arg(long, value_enum, default_value = "random-stratified")]
    label_policy: LabelPolicy,
    /// Seed of initialisation, label masks and sampling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Model size: auto (sizes it to the data: the largest preset whose window fits the record
    /// and whose capacity its referenced rows support), paper, edge or tiny.
    #[arg(long, default_value = "auto", value_parser = parse_preset)]
    preset: PresetArg,
    /// Compute backend (default: the faster one measured, see README).
    #[arg(long, value_enum)]
    backend: Option<Backend>,
    /// Steps of phases 1, 2, 3 (default: the preset's), e.g. 400,200,100.
    #[arg(long, value_delimiter = ',')]
    steps: Option<Vec<usize>>,
    /// Grid of alignment weights lambda_a tried in phases 2-3, e.g. 0.1,1.
    #[arg(long, value_delimiter = ',')]
    grid_align: Option<Vec<f64>>,
    /// Grid of physics weights lambda_p tried in phases 2-3, e.g. 0.1,1.
    #[arg(long, value_delimiter = ',')]
    grid_physics: Option<Vec<f64>>,
}

impl TrainArgs {
    /// The preset: the named one, or `--preset auto`'s choice for the source and target
    /// files (with its reason).
    fn preset(
        &self,
        sources: &[PathBuf],
        target: &std::path::Path,
        schema: &Schema,
    ) -> Result<(Preset, Option<String>), String> {
        Ok(match self.preset.0 {
            Some(p) => (p, None),
            None => {
                let (size, channels) =
                    pipeline::data_size(sources, target, schema).map_err(|e| e.to_string())?;
                let (p, why) = Preset::auto(&size, channels)?;
                (p, Some(why))
            }
        })
    }

    /// The settings these arguments describe for `method` at `preset`.
    fn settings(&self, method: Method, preset: Preset) -> Result<TrainSettings, String> {
        let mut settings = TrainSettings::for_preset(preset, method);
        if self.preset.0.is_none() && preset == Preset::Tiny {
            settings.steps = host_trainer::train::AUTO_TINY_STEPS;
        }
        settings.labels = match (self.labels, self.label_fraction, self.max_labels) {
            (_, Some(f), _) => LabelBudget::Fraction(f),
            (_, None, Some(n)) => LabelBudget::Max(n),
            _ => LabelBudget::All,
        };
        if self.max_labels == Some(0) {
            return Err("--max-labels must be at least 1".into());
        }
        settings.label_policy = self.label_policy;
        settings.seed = self.seed;
        if let Some(b) = self.backend {
            settings.backend = b;
        }
        if let Some(s) = self.steps.clone() {
            settings.steps = s.try_into().map_err(|s: Vec<usize>| {
                format!(
                    "--steps takes three numbers (phases 1, 2, 3), got {}",
                    s.len()
                )
            })?;
        }
        for (name, grid, slot) in [
            ("--grid-align", &self.grid_align, &mut settings.grid_align),
            (
                "--grid-physics",
                &self.grid_physics,
                &mut settings.grid_physics,
            ),
        ] {
            if let Some(g) = grid {
                if g.is_empty() || g.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                    return Err(format!("{name} takes non-negative weights, e.g. 0.1,1"));
                }
                *slot = g.clone();
            }
        }
        Ok(settings)
    }
}

/// Physics-informed calibration transfer for industrial sensors: host-side tools.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the benchmark (source S, targets T1..T5) into CSV files.
    ///
    /// Writes DIR/<line>.csv for every line and DIR/lines.toml with the exact parameters
    /// used, so the run can be reproduced with `--lines DIR/lines.toml`.
    Simulate {
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Seed of every random draw (overrides the seed in --lines).
        #[arg(long)]
        seed: Option<u64>,
        /// Length of source lines, hours (default 72, or the value in --lines).
        #[arg(long)]
        source_hours: Option<f64>,
        /// Length of target lines, hours (default 24, or the value in --lines).
        #[arg(long)]
        target_hours: Option<f64>,
        /// Benchmark description (TOML); default: the built-in S, T1..T5.
        #[arg(long)]
        lines: Option<PathBuf>,
    },
    /// Read a CSV file the way training will, and report what is in it (or what is wrong).
    Check {
        /// The CSV file.
        csv: PathBuf,
        /// Column-role schema (TOML); default: the simulator's column names.
        #[arg(long)]
        schema: Option<PathBuf>,
    },
    /// Train a calibration-transfer model from a source line to a target line.
    ///
    /// Writes RUN/ (model, normalisation, device correction vector, residual statistics, log).
    /// Ctrl-C saves a checkpoint; `train --resume RUN` continues from it.
    Train {
        /// Folder of a simulated benchmark; --source/--target may then name its lines.
        #[arg(long)]
        data: Option<PathBuf>,
        /// Source line: a name inside --data, or a CSV path. Give it more than once to merge
        /// several well-calibrated units into one source domain (each split on its own).
        #[arg(long, required_unless_present = "resume")]
        source: Vec<String>,
        /// Target line: a name inside --data, or a CSV path.
        #[arg(long, required_unless_present = "resume")]
        target: Option<String>,
        /// Column-role schema (TOML) for files not in the simulator's format.
        #[arg(long)]
        schema: Option<PathBuf>,
        /// Training procedure: auto (the default) fits the classical corrections, trains the
        /// PI-LongNet-CNN network on what the best of them leaves over, and ships whichever
        /// candidate scores best on the target's validation rows; any other method ships its
        /// network (evaluate reports the classical corrections beside it).
        #[arg(long, value_enum, default_value = "auto")]
        method: Method,
        #[command(flatten)]
        train: TrainArgs,
        /// Run folder to create.
        #[arg(long, required_unless_present = "resume")]
        out: Option<PathBuf>,
        /// Continue an interrupted run (all settings come from RUN/run.json).
        #[arg(long, conflicts_with_all = ["data", "source", "target", "schema", "out"])]
        resume: Option<PathBuf>,
    },
    /// Source-only against PI-LongNet-CNN on several targets of a simulated benchmark.
    ///
    /// Trains both methods per target (runs in OUT/runs/, resumable: a finished run is not
    /// retrained), evaluates each on its test part and writes OUT/compare.json and
    /// OUT/compare.md. Labels: 8 % of the referenced training rows unless a label flag is given.
    Compare {
        /// Folder of a simulated benchmark (S.csv, T1.csv, ...).
        #[arg(long)]
        data: PathBuf,
        /// Targets to compare on.
        #[arg(long, value_delimiter = ',', default_value = "T1,T2,T3,T4,T5")]
        targets: Vec<String>,
        #[command(flatten)]
        train: TrainArgs,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// The paper's study: every method, baseline and ablation on every target, and the sweeps.
    ///
    /// Main table (12 methods x targets x seeds, 8 % random-stratified labels), label
    /// efficiency (2/6/8/24 %), label policies, the donor/target transfer matrix, test-time
    /// noise, synchronisation and thermal shifts, the int engine's accuracy and alarm delay, and
    /// latency against window. Writes OUT/results.json, OUT/results.md and OUT/figures/*.png.
    /// Resumable: run the same command again after Ctrl-C or a crash; a finished cell is never
    /// recomputed. Default: 3 seeds, about 30 minutes on 2 cores; --quick: 1 seed, short
    /// training, under 10 minutes.
    Bench {
        /// Folder of a simulated benchmark (S.csv, T1.csv, ...; see `simulate`).
        #[arg(long)]
        data: PathBuf,
        /// Output folder (created; an existing bench there is resumed).
        #[arg(long)]
        out: PathBuf,
        /// One seed and short training (the same studies).
        #[arg(long)]
        quick: bool,
        /// Seeds (default 3, or 1 with --quick).
        #[arg(long)]
        seeds: Option<u64>,
        /// Target lines (default T1..T5).
        #[arg(long, value_delimiter = ',')]
        targets: Option<Vec<String>>,
        /// Steps of phases 1, 2, 3 (default 240,120,40, or 100,50,20 with --quick).
        #[arg(long, value_delimiter = ',')]
        steps: Option<Vec<usize>>,
        /// Model size of the trained cells (default tiny: the 60-minute budget).
        #[arg(long, value_enum)]
        preset: Option<Preset>,
        /// Leave out the transfer matrix (every line as donor).
        #[arg(long)]
        no_matrix: bool,
        /// Only the main table (with its robustness and int-engine figures): no label-efficiency,
        /// label-policy or transfer-matrix cells. For larger presets, whose full study takes hours.
        #[arg(long)]
        main_only: bool,
        /// Parallel training threads.
        #[arg(long, default_value_t = 2)]
        workers: usize,
    },
    /// Score a finished run on its target's test part; writes report.json.
    Evaluate {
        /// The run folder.
        #[arg(long)]
        run: PathBuf,
        /// Where report.json goes (default RUN/eval).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Apply a finished run to a new CSV: one output row per input row with the calibrated
    /// value, its prediction interval, a confidence and alarms.
    ///
    /// Columns: the input's time column(s) as given, time (ISO 8601 UTC or seconds), value,
    /// lower, upper, confidence (ok, warming_up, missing_input), alarms (gap, out_of_range).
    /// Streams the file in blocks (bounded memory, any length); the output is written whole
    /// or not at all.
    Predict {
        /// The run folder.
        #[arg(long)]
        run: PathBuf,
        /// The CSV to correct (same columns as the run's target).
        #[arg(long)]
        csv: PathBuf,
        /// Column-role schema (default: the run's target schema).
        #[arg(long)]
        schema: Option<PathBuf>,
        /// Output CSV.
        #[arg(long)]
        out: PathBuf,
        /// Nominal coverage of the prediction interval.
        #[arg(long, default_value_t = 0.9)]
        coverage: f64,
    },
    /// Measure training throughput of each compute backend on a preset's default batch.
    BackendBench {
        /// Model size.
        #[arg(long, value_enum, default_value = "edge")]
        preset: Preset,
        /// Timed steps per backend (after 3 untimed ones).
        #[arg(long, default_value_t = 20)]
        steps: usize,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// End-to-end demo on built-in defaults: simulate the benchmark, train the edge preset
    /// S -> T4 with 8 % labels by source-only and by --method auto, and compare them.
    Demo {
        /// Keep the data, runs and figures here (default: a temporary folder, removed at the end).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Seed of every random draw.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

/// Where a new run's data comes from.
struct NewRun {
    data: Option<PathBuf>,
    /// One or more source units.
    sources: Vec<String>,
    target: String,
    schema: Option<PathBuf>,
    out: PathBuf,
}

fn train_cmd(
    new: Option<NewRun>,
    method: Method,
    train: &TrainArgs,
    resume: Option<PathBuf>,
) -> Result<PathBuf, String> {
    install_ctrl_c();
    let run_dir = resume
        .clone()
        .or(new.as_ref().map(|n| n.out.clone()))
        .ok_or("--out or --resume is required")?;
    let request = match new {
        Some(n) => {
            let schema = match &n.schema {
                Some(p) => Schema::from_file(p).map_err(|e| e.to_string())?,
                None => Schema::simulator(),
            };
            let resolve =
                |l: &str| pipeline::resolve_line(n.data.as_deref(), l).map_err(|e| e.to_string());
            let sources: Vec<PathBuf> = n
                .sources
                .iter()
                .map(|s| resolve(s))
                .collect::<Result<_, _>>()?;
            let target = resolve(&n.target)?;
            let (preset, preset_reason) = train.preset(&sources, &target, &schema)?;
            if let Some(why) = &preset_reason {
                eprintln!("preset auto -> {why}");
            }
            let (source, more_sources) = match sources.split_first() {
                Some((first, more)) => (first.clone(), more.to_vec()),
                None => return Err("--source names no line".into()),
            };
            Some(TrainRequest {
                source,
                more_sources,
                target,
                schema,
                settings: train.settings(method, preset)?,
                out: n.out,
                preset_reason,
            })
        }
        None => None,
    };
    let progress = TerminalProgress::new(RunDir(run_dir.clone()).log(), "");
    let started = Instant::now();
    let info = pipeline::run_training(request.as_ref(), resume.as_deref(), None, &progress)
        .map_err(|e| match e {
            pipeline::PipelineError::Train(host_trainer::train::TrainError::Interrupted {
                ..
            }) => format!(
                "{e}\ncontinue with: host-trainer train --resume {}",
                run_dir.display()
            ),
            other => other.to_string(),
        })?;
    drop(progress);
    let [tr, va, te] = info.referenced;
    eprintln!(
        "trained {} ({} preset, {}) {} -> {} in {:.1} s; target referenced rows: train {tr}, validation {va}, test {te}; labels used: {} ({}){}",
        run_dir.display(),
        info.settings.preset.name(),
        info.settings.method.name(),
        info.source.name,
        info.target.name,
        started.elapsed().as_secs_f64(),
        info.labels[0],
        info.settings.labels.describe(),
        info.lambdas.map_or(String::new(), |(a, p)| format!(
            "; chosen lambda_a {a}, lambda_p {p}"
        ))
    );
    for w in &info.warnings {
        eprintln!("warning: {w}");
    }
    if let Some(sel) = &info.selection {
        eprintln!("ships: {} ({})", sel.chosen, sel.reason);
        eprintln!("  {:<24} {:>14}", "candidate", "validation RMSE");
        for c in &sel.candidates {
            eprintln!("  {:<24} {:>14.4}", c.name, c.validation_rmse);
        }
    }
    Ok(run_dir)
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Train {
            data,
            source,
            target,
            schema,
            method,
            train,
            out,
            resume,
        } => {
            let new = match (source.is_empty(), target, out) {
                (false, Some(target), Some(out)) => Some(NewRun {
                    data,
                    sources: source,
                    target,
                    schema,
                    out,
                }),
                _ => None,
            };
            train_cmd(new, method, &train, resume).map(|_| ())
        }
        Command::Compare {
            data,
            targets,
            train,
            out,
        } => {
            install_ctrl_c();
            let first = targets.first().ok_or("--targets names no line")?;
            let resolve =
                |l: &str| pipeline::resolve_line(Some(&data), l).map_err(|e| e.to_string());
            let (preset, _) =
                train.preset(&[resolve("S")?], &resolve(first)?, &Schema::simulator())?;
            let mut base = train.settings(Method::PiLongnetCnn, preset)?;
            if train.labels.is_none()
                && train.label_fraction.is_none()
                && train.max_labels.is_none()
            {
                // The study's protocol: 8 % of the referenced training rows.
                base.labels = LabelBudget::Fraction(0.08);
            }
            let cells = host_trainer::compare::compare(
                &data,
                &targets,
                &host_trainer::compare::COMPARED,
                &base,
                &out,
                &|log, label| Box::new(TerminalProgress::new(log.to_path_buf(), label)),
            )
            .map_err(|e| e.to_string())?;
            for c in &cells {
                print_report(&format!("{} {}", c.target, c.method), &c.report);
            }
            println!("\n{}", host_trainer::compare::markdown(&cells, &base));
            println!(
                "wrote {} and {}",
                out.join("compare.json").display(),
                out.join("compare.md").display()
            );
            Ok(())
        }
        Command::BackendBench {
            preset,
            steps,
            json,
        } => {
            let settings = TrainSettings::for_preset(preset, Method::SourceOnly);
            let positions = (settings.batch * settings.outputs) as f64;
            let data = tempfile::tempdir().map_err(|e| format!("temporary folder: {e}"))?;
            let mut bench = Benchmark::builtin();
            bench.source_hours = 8.0;
            bench.target_hours = 4.0;
            sim::simulate_into(&bench, data.path(), &|_| {}).map_err(|e| e.to_string())?;
            let mut rows = Vec::new();
            for backend in [Backend::Flex, Backend::Ndarray] {
                eprintln!(
                    "timing {backend:?}: {steps} training steps of the {} preset",
                    preset.name()
                );
                let mut t = host_trainer::backend::time_training_steps(
                    backend,
                    preset,
                    steps.max(2),
                    data.path(),
                )
                .map_err(|e| e.to_string())?;
                t.sort_by(f64::total_cmp);
                let median = t[t.len() / 2];
                rows.push((backend, median, t[0], t[t.len() - 1], positions / median));
            }
            let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
            if json {
                let v: Vec<_> = rows
                    .iter()
                    .map(|(b, med, lo, hi, pps)| serde_json::json!({"backend": format!("{b:?}").to_lowercase(), "step_s_median": med, "step_s_min": lo, "step_s_max": hi, "positions_per_s": pps}))
                    .collect();
                println!(
                    "{}",
                    serde_json::json!({"preset": preset.name(), "steps": steps, "cores": cores, "batch": settings.batch, "outputs": settings.outputs, "backends": v})
                );
            } else {
                println!(
                    "training step, {} preset, batch {} x {} outputs, {steps} steps, {cores} cores",
                    preset.name(),
                    settings.batch,
                    settings.outputs
                );
                for (b, med, lo, hi, pps) in &rows {
                    println!(
                        "  {:<8} median {:>7.1} ms  (min {:.1}, max {:.1})  {:>8.0} positions/s",
                        format!("{b:?}").to_lowercase(),
                        med * 1e3,
                        lo * 1e3,
                        hi * 1e3,
                        pps
                    );
                }
                println!("  ratio ndarray/flex median: {:.2}", rows[1].1 / rows[0].1);
            }
            Ok(())
        }
        Command::Bench {
            data,
            out,
            quick,
            seeds,
            targets,
            steps,
            preset,
            no_matrix,
            main_only,
            workers,
        } => {
            install_ctrl_c();
            let mut config = if quick {
                host_trainer::bench::BenchConfig::quick()
            } else {
                host_trainer::bench::BenchConfig::full()
            };
            if let Some(n) = seeds {
                if n == 0 {
                    return Err("--seeds must be at least 1".into());
                }
                config.seeds = n;
            }
            if let Some(t) = targets {
                config.targets = t;
            }
            if let Some(s) = steps {
                config.steps = s.try_into().map_err(|s: Vec<usize>| {
                    format!(
                        "--steps takes three numbers (phases 1, 2, 3), got {}",
                        s.len()
                    )
                })?;
                if config.steps[0] == 0 {
                    return Err("--steps: phase 1 needs at least one step".into());
                }
            }
            if let Some(p) = preset {
                config.preset = p;
            }
            config.matrix = !no_matrix && !main_only;
            if main_only {
                config.efficiency_methods.clear();
                config.policy_methods.clear();
            }
            config.workers = workers.max(1);
            for line in config.lines() {
                pipeline::resolve_line(Some(&data), &line).map_err(|e| e.to_string())?;
            }
            let started = Instant::now();
            let bar = host_trainer::progress::BenchBar::new();
            let results =
                host_trainer::bench::run(&data, &config, &out, &bar).map_err(|e| e.to_string())?;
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
            Ok(())
        }
        Command::Evaluate { run, out } => {
            let out = out.unwrap_or_else(|| run.join("eval"));
            let report =
                pipeline::evaluate(&RunDir(run.clone()), &out).map_err(|e| e.to_string())?;
            print_report(&run.display().to_string(), &report.metrics);
            for (regime, rmse) in &report.metrics.regime_rmse {
                println!("  {regime:<16} rmse {rmse:.4}");
            }
            let r = &report.referenced;
            println!(
                "target referenced rows: train {} ({} used as labels), validation {}, test {}",
                r.train, r.labels, r.validation, r.test
            );
            println!("ships {}: {}", report.chosen, report.reason);
            println!(
                "  {:<24} {:>15} {:>10}",
                "candidate", "validation RMSE", "test RMSE"
            );
            let mut rows: Vec<(&str, &pipeline::Scores)> = report
                .baselines
                .iter()
                .map(|(k, v)| (k.as_str(), v))
                .collect();
            rows.push(("neural", &report.neural));
            if let Some(b) = &report.neural_shrunk {
                rows.push(("neural_shrunk", b));
            }
            for (name, s) in rows {
                let mark = if name == report.chosen {
                    "  <- shipped"
                } else {
                    ""
                };
                println!(
                    "  {name:<24} {:>15.4} {:>10.4}{mark}",
                    s.validation_rmse, s.rmse
                );
            }
            println!(
                "interval: {:.0} % nominal, test coverage {:.1} %, mean width {:.4}",
                100.0 * report.interval.nominal,
                100.0 * report.interval.coverage,
                report.interval.mean_width
            );
            for w in &report.warnings {
                eprintln!("WARNING: {w}");
            }
            println!("wrote {}", out.join("report.json").display());
            Ok(())
        }
        Command::Predict {
            run,
            csv,
            schema,
            out,
            coverage,
        } => {
            let schema = schema
                .map(|p| Schema::from_file(&p))
                .transpose()
                .map_err(|e| e.to_string())?;
            let options = host_trainer::predict::PredictOptions {
                coverage,
                ..Default::default()
            };
            let s = host_trainer::predict::predict_cli(
                &RunDir(run),
                &csv,
                schema.as_ref(),
                &out,
                &options,
            )
            .map_err(|e| e.to_string())?;
            println!(
                "wrote {}: {} rows, {} with a value ({} warming up), {} with an alarm{}",
                out.display(),
                s.rows,
                s.valued,
                s.warming_up,
                s.alarmed,
                host_trainer::predict::peak_memory_bytes().map_or(String::new(), |b| format!(
                    "; peak memory {:.0} MB",
                    b as f64 / 1e6
                ))
            );
            Ok(())
        }
        Command::Simulate {
            out,
            seed,
            source_hours,
            target_hours,
            lines,
        } => {
            let mut bench = match lines {
                Some(path) => Benchmark::from_file(&path).map_err(|e| e.to_string())?,
                None => Benchmark::builtin(),
            };
            if let Some(s) = seed {
                bench.seed = s;
            }
            if let Some(h) = source_hours {
                bench.source_hours = h;
            }
            if let Some(h) = target_hours {
                bench.target_hours = h;
            }
            simulate(&bench, &out)
        }
        Command::Check { csv, schema } => {
            let schema = match schema {
                Some(p) => Schema::from_file(&p).map_err(|e| e.to_string())?,
                None => Schema::simulator(),
            };
            let s = read_series(&csv, &schema).map_err(|e| e.to_string())?;
            let labelled = s.reference.iter().filter(|r| r.is_some()).count();
            let split = Split::chronological(s.len(), &SplitFractions::default());
            println!(
                "{}: {} rows, dt {} s, {} gap-free segment(s)",
                csv.display(),
                s.len(),
                s.dt_s,
                s.segments.len()
            );
            if s.rows_without_inputs > 0 {
                println!(
                    "rows left out: {} (a missing input cell; each makes a gap)",
                    s.rows_without_inputs
                );
            }
            println!("input channels: {}", s.channel_names.join(", "));
            println!("reference: {labelled} of {} rows referenced", s.len());
            let (_, referenced) = pipeline::referenced_rows(&s);
            println!(
                "split (rows): train {:?}, validation {:?}, test {:?}",
                split.train, split.validation, split.test
            );
            println!(
                "referenced rows: train {}, validation {}, test {}",
                referenced[0], referenced[1], referenced[2]
            );
            for w in host_trainer::run::few_reference_warnings(referenced) {
                eprintln!("warning: as a target, {w}");
            }
            println!(
                "strata ({}):",
                if s.strata_derived {
                    "derived from the operating variables"
                } else {
                    "from the regime column"
                }
            );
            for (code, name) in s.strata.names.iter().enumerate() {
                let n = s
                    .strata
                    .codes
                    .iter()
                    .filter(|&&c| usize::from(c) == code)
                    .count();
                println!("  {name:<20} {n:>8} rows");
            }
            Ok(())
        }
        Command::Demo { out, seed } => {
            let started = Instant::now();
            let (dir, _tmp) = demo::folder(out)?;
            demo::float_part(&dir, seed)?;
            demo::finish(started, _tmp.is_none(), &dir);
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

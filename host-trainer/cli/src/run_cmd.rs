//! `train`, `compare`, `evaluate`, `predict`: a run folder from data, scored, and applied.

use std::path::{Path, PathBuf};
use std::time::Instant;

use host_trainer::compare;
use host_trainer::data::{LabelBudget, Schema};
use host_trainer::metrics::Report;
use host_trainer::outputs::OutputFolder;
use host_trainer::pipeline::{self, TrainRequest};
use host_trainer::predict::{self, PredictOptions};
use host_trainer::progress::{TerminalProgress, install_ctrl_c};
use host_trainer::run::{RunDir, RunInfo};
use host_trainer::train::{Method, TrainSettings};
use serde::Serialize;

use crate::args::{TrainArgs, schema_or_simulator};
use crate::error::CliError;
use crate::output::Output;

/// Where a new run's data comes from.
pub struct NewRun {
    /// `--data`.
    pub data: Option<PathBuf>,
    /// One or more source units; none for one sensor alone (the target stands in).
    pub sources: Vec<String>,
    /// The target line.
    pub target: String,
    /// `--schema`.
    pub schema: Option<PathBuf>,
    /// The run folder to create.
    pub out: PathBuf,
    /// `--force`: the folder may hold an earlier train's files.
    pub force: bool,
}

/// One line of a report's headline figures.
pub fn print_report(label: &str, r: &Report) {
    // No warm-up rows among the test references (labels in one regime, a line that never
    // heats): the figure is not measured, and `--json` writes null.
    let drift = if r.drift_overshoot_p95.is_finite() {
        format!("{:.4}", r.drift_overshoot_p95)
    } else {
        "n/a (no warm-up rows)".into()
    };
    println!(
        "{label:<16} rmse {:.4}  mae {:.4}  slope_err {:.4}  intercept {:+.4}  bias {:+.4} [{:+.3}, {:+.3}]  drift_p95 {drift}  violations {:.2} %",
        r.rmse,
        r.mae,
        r.slope_error,
        r.intercept,
        r.bland_altman.mean,
        r.bland_altman.lo,
        r.bland_altman.hi,
        100.0 * r.violation_rate
    );
}

fn request(new: NewRun, method: Method, train: &TrainArgs) -> Result<TrainRequest, CliError> {
    // Options first: a bad one is refused before any data is read.
    if let Some(s) = &train.steps {
        crate::args::three_steps(s.clone())?;
    }
    let schema = schema_or_simulator(new.schema.as_deref())?;
    if let Some(why) = crate::args::channels_over_capacity(schema.input_channels().len()) {
        return Err(CliError::Usage(format!("the schema names {why}")));
    }
    let resolve = |l: &str| pipeline::resolve_line(new.data.as_deref(), l);
    let target = resolve(&new.target)?;
    let sources: Vec<PathBuf> = if new.sources.is_empty() {
        one_sensor(train)?;
        eprintln!(
            "no --source: one sensor alone; its own referenced training rows train the source phase (see docs/usage.md, One sensor)"
        );
        vec![target.clone()]
    } else {
        new.sources
            .iter()
            .map(|s| resolve(s))
            .collect::<Result<_, _>>()?
    };
    let (sizing, auto) = train.preset(&sources, &target, &schema)?;
    let preset_reason = auto.then(|| sizing.reason.clone());
    if let Some(why) = &preset_reason {
        eprintln!("preset auto -> {why}");
    }
    let Some((source, more_sources)) = sources.split_first() else {
        return Err(CliError::Usage("--source names no line".into()));
    };
    Ok(TrainRequest {
        source: source.clone(),
        more_sources: more_sources.to_vec(),
        force: new.force,
        target,
        schema,
        settings: train.settings(method, &sizing)?,
        out: new.out,
        preset_reason,
    })
}

/// Refuses the options that would let one sensor's source phase see references its target
/// part hides: with no `--source` the target's own training part is the source, so a label
/// budget (`--label-fraction`, `--max-labels`) would be a budget on paper only.
fn one_sensor(train: &TrainArgs) -> Result<(), CliError> {
    if train.label_fraction.is_some() || train.max_labels.is_some() {
        return Err(CliError::Usage(
            "--label-fraction and --max-labels need --source: without one the target's own training part trains the source phase with every reference it has, so a label budget would not hold; keep every reference (the default) or give a --source"
                .into(),
        ));
    }
    Ok(())
}

/// `train`'s options.
#[derive(clap::Args)]
pub struct TrainCmd {
    /// Folder of a simulated plant; --source/--target may then name its lines.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Source line: a name inside --data, or a CSV path. Give it more than once to merge
    /// several well-calibrated units into one source domain (each split on its own). Leave it
    /// out for one sensor alone (co-located for a while, then deployed): the target's own
    /// referenced training rows then train the source phase, and every reference is used.
    #[arg(long)]
    pub source: Vec<String>,
    /// Target line: a name inside --data, or a CSV path.
    #[arg(long, required_unless_present = "resume")]
    pub target: Option<String>,
    /// Column-role schema (TOML) for files not in the simulator's format.
    #[arg(long)]
    pub schema: Option<PathBuf>,
    /// Training procedure: auto (the default) fits the classical corrections, trains the
    /// PI-LongNet-CNN network on what the best of them leaves over, and ships the correction
    /// with the lowest cross-validated RMSE over the references before the test part, or the
    /// network on top of it where it beats it by more than the noise of the comparison; any
    /// other method ships its network (evaluate reports the classical corrections beside it). The study's baselines
    /// and ablations are accepted too: source-only, target-only, fine-tuned-cnn,
    /// lstm-transfer, transfer-transformer, cnn-mmd, bias-slope, pds (baselines), no-physics,
    /// no-alignment, no-longnet (ablations); `calib study` compares them all.
    #[arg(long, value_enum, default_value = "auto")]
    pub method: Method,
    #[command(flatten)]
    pub train: TrainArgs,
    /// Run folder to create.
    #[arg(long, required_unless_present = "resume")]
    pub out: Option<PathBuf>,
    /// Continue an interrupted run (all settings come from RUN/run.json).
    #[arg(long, conflicts_with_all = ["data", "source", "target", "schema", "out"])]
    pub resume: Option<PathBuf>,
    /// Folder of source-phase models shared between runs: a run whose source, model and
    /// source-phase settings match one there copies it instead of training it again (the
    /// same bytes as training it); one it trains is stored there. `calib fleet` gives every
    /// unit the fleet's.
    #[arg(long, value_name = "DIR")]
    pub pretrain_cache: Option<PathBuf>,
    #[command(flatten)]
    pub overwrite: crate::args::Overwrite,
    /// Train the source phase only (phases 2 and 3 take no steps), to store it in
    /// --pretrain-cache for the runs that follow: what `calib fleet source` runs.
    #[arg(long, requires = "pretrain_cache")]
    pub source_phase_only: bool,
}

impl TrainCmd {
    /// The new run these options ask for (none when resuming).
    fn new_run(&self) -> Option<NewRun> {
        match (&self.target, &self.out) {
            (Some(target), Some(out)) => Some(NewRun {
                data: self.data.clone(),
                sources: self.source.clone(),
                target: target.clone(),
                schema: self.schema.clone(),
                out: out.clone(),
                force: self.overwrite.force,
            }),
            _ => None,
        }
    }
}

/// `train`: a new run (`--force`: over an earlier train's folder) or a resumed one; returns
/// its folder.
pub fn train(cmd: &TrainCmd, output: Output) -> Result<PathBuf, CliError> {
    let (new, method, train) = (cmd.new_run(), cmd.method, &cmd.train);
    let resume = cmd.resume.clone();
    install_ctrl_c();
    let run_dir = resume
        .clone()
        .or(new.as_ref().map(|n| n.out.clone()))
        .ok_or_else(|| CliError::Usage("--out or --resume is required".into()))?;
    let mut request = new.map(|n| request(n, method, train)).transpose()?;
    if let (Some(r), true) = (request.as_mut(), cmd.source_phase_only) {
        r.settings.steps[1] = 0;
        r.settings.steps[2] = 0;
    }
    let progress = TerminalProgress::new(RunDir(run_dir.clone()).log(), "");
    let started = Instant::now();
    let info = pipeline::run_training(
        request.as_ref(),
        resume.as_deref(),
        cmd.pretrain_cache.as_deref(),
        &progress,
    );
    drop(progress);
    let info = info.inspect_err(|e| {
        if matches!(
            e,
            pipeline::PipelineError::Train(host_trainer::train::TrainError::Interrupted { .. })
        ) {
            eprintln!("continue with: calib train --resume {}", run_dir.display());
        }
    })?;
    for w in &info.warnings {
        eprintln!("warning: {w}");
    }
    output.emit(&info, || print_trained(&run_dir, &info, started));
    Ok(run_dir)
}

fn print_trained(run_dir: &Path, info: &RunInfo, started: Instant) {
    let [tr, va, te] = info.referenced;
    println!(
        "trained {} ({} preset, {}) {} -> {} in {:.1} s; target referenced rows: train {tr}, validation {va}, test {te}; labels used: {} ({}){}",
        run_dir.display(),
        match info.settings.window {
            Some(w) => format!("{} cut to a {w}-sample window", info.settings.preset.name()),
            None => info.settings.preset.name().to_string(),
        },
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
    if let Some(sel) = &info.selection {
        println!("ships: {} ({})", sel.chosen, sel.reason);
        print_candidates(&sel.candidates, &sel.chosen, false);
    }
}

/// The candidates' cross-validated scores (mean ± standard error over their folds) and, with
/// `test`, their test RMSE; the shipped one marked.
fn print_candidates(candidates: &[host_trainer::select::Candidate], chosen: &str, test: bool) {
    println!(
        "  {:<24} {:>24} {:>6}{}",
        "candidate",
        "cross-validated RMSE",
        "folds",
        if test { "  test RMSE" } else { "" }
    );
    for c in candidates {
        let (se, folds) =
            c.cv.as_ref()
                .map_or((f64::NAN, 0), |s| (s.se, s.folds.len()));
        // A candidate no fold is out of sample for (the network without validation
        // references) has no score; say so rather than print NaN.
        let score = if c.validation_rmse.is_finite() {
            format!("{:.4} ± {se:.4}", c.validation_rmse)
        } else {
            "no fold to score".into()
        };
        // No referenced test row: no test figure (evaluate's warning says why).
        let test_rmse = match (test, c.test_rmse.is_finite()) {
            (false, _) => String::new(),
            (true, true) => format!(" {:>10.4}", c.test_rmse),
            (true, false) => format!(" {:>10}", "none"),
        };
        let mark = if c.name == chosen { "  <- shipped" } else { "" };
        println!("  {:<24} {score:>24} {folds:>6}{test_rmse}{mark}", c.name);
    }
}

/// `compare`: `methods` on `targets` of the simulated plant in `data`, into `out`.
pub fn compare(
    data: &Path,
    targets: &[String],
    methods: &[Method],
    base: &TrainSettings,
    out: &Path,
) -> Result<Vec<compare::Cell>, CliError> {
    install_ctrl_c();
    Ok(compare::compare(
        data,
        targets,
        methods,
        base,
        out,
        &|log, label| Box::new(TerminalProgress::new(log.to_path_buf(), label)),
    )?)
}

/// The `compare` command: the settings from `train` (8 % labels unless a label flag is
/// given), source-only against PI-LongNet-CNN.
pub fn compare_cmd(
    data: &Path,
    targets: &[String],
    train: &TrainArgs,
    out: &Path,
    output: Output,
) -> Result<(), CliError> {
    let first = targets
        .first()
        .ok_or_else(|| CliError::Usage("--targets names no line".into()))?;
    let resolve = |l: &str| pipeline::resolve_line(Some(data), l);
    let (sizing, _) = train.preset(&[resolve("S")?], &resolve(first)?, &Schema::simulator())?;
    let mut base = train.settings(Method::PiLongnetCnn, &sizing)?;
    if train.labels.is_none() && train.label_fraction.is_none() && train.max_labels.is_none() {
        // The study's protocol: 8 % of the referenced training rows.
        base.labels = LabelBudget::Fraction(0.08);
    }
    let cells = compare(data, targets, &compare::COMPARED, &base, out)?;
    output.emit(&cells, || {
        for c in &cells {
            print_report(&format!("{} {}", c.target, c.method), &c.report);
        }
        println!("\n{}", compare::markdown(&cells, &base));
        println!(
            "wrote {} and {}",
            out.join("compare.json").display(),
            out.join("compare.md").display()
        );
    });
    Ok(())
}

/// `evaluate`: scores the run on its test part, writes `OUT/report.json`.
pub fn evaluate(
    run: &Path,
    out: Option<PathBuf>,
    force: bool,
    output: Output,
) -> Result<(), CliError> {
    // The run's own `eval` folder is evaluate's: running it again replaces what it wrote there
    // (and nothing else: a file it did not write is still refused). A folder named with --out
    // follows the usual rule.
    let (out, force) = match out {
        Some(out) => (out, force),
        None => (run.join("eval"), true),
    };
    let mut folder = OutputFolder::claim(&out, "evaluate", force)?;
    folder.file("report.json")?;
    folder.files(&host_trainer::plots::FIGURES)?;
    let report = pipeline::evaluate(&RunDir(run.to_path_buf()), &out)?;
    for w in &report.warnings {
        eprintln!("WARNING: {w}");
    }
    output.emit(&report, || {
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
        print_candidates(&report.candidates, &report.chosen, true);
        println!(
            "interval: {:.0} % nominal, test coverage {:.1} %, mean width {:.4}",
            100.0 * report.interval.nominal,
            100.0 * report.interval.coverage,
            report.interval.mean_width
        );
        println!("wrote {}", out.join("report.json").display());
    });
    Ok(())
}

/// What `predict` wrote.
#[derive(Serialize)]
struct Predicted {
    out: PathBuf,
    #[serde(flatten)]
    summary: predict::PredictSummary,
    peak_memory_bytes: Option<u64>,
}

/// `predict`'s options.
#[derive(clap::Args)]
pub struct PredictArgs {
    /// The run folder.
    #[arg(long)]
    pub run: PathBuf,
    #[command(flatten)]
    pub overwrite: crate::args::Overwrite,
    /// The CSV to correct (same columns as the run's target).
    #[arg(long)]
    pub csv: PathBuf,
    /// Column-role schema (default: the run's target schema).
    #[arg(long)]
    pub schema: Option<PathBuf>,
    /// Output CSV.
    #[arg(long)]
    pub out: PathBuf,
    /// Nominal coverage of the prediction interval.
    #[arg(long, default_value_t = 0.9)]
    pub coverage: f64,
    /// Reference points taken in the field (CSV `time,reference`, time in the input's
    /// form): each refits the output correction after the row it was taken with, as the
    /// device's `Engine::reference` does (one point moves the offset, points spread over
    /// the range the gain too).
    #[arg(long)]
    pub references: Option<PathBuf>,
    /// Also write the input channels and the reference, as read (numbers in the input's
    /// decimal mark; empty where a row has no complete input or no reference), after the
    /// output's columns, named as in the input.
    #[arg(long)]
    pub keep_columns: bool,
}

/// `predict`: applies the run to `csv`, one output row per input row, into `out` (with the
/// interval's coverage, re-anchored from a references file when one is given).
pub fn predict(args: &PredictArgs, output: Output) -> Result<(), CliError> {
    let (run, csv, out) = (&args.run, &args.csv, &args.out);
    let schema = args.schema.as_deref();
    let (coverage, references) = (args.coverage, args.references.as_deref());
    let schema = schema.map(Schema::from_file).transpose()?;
    if std::fs::canonicalize(out).ok() != std::fs::canonicalize(csv).ok() {
        OutputFolder::claim_file(out, "predict", args.overwrite.force)?;
    }
    let options = PredictOptions {
        coverage,
        keep_columns: args.keep_columns,
        ..Default::default()
    };
    let points = references
        .map(host_trainer::data::read_references)
        .transpose()?;
    let mut anchor = crate::reanchor::DeviceAnchor::new();
    let reanchor = references
        .zip(points.as_deref())
        .map(|(path, points)| predict::Reanchoring::new(path, points, &mut anchor));
    let summary = predict::predict_cli(
        &RunDir(run.to_path_buf()),
        csv,
        schema.as_ref(),
        out,
        &options,
        reanchor,
    )?;
    let p = Predicted {
        out: out.to_path_buf(),
        summary,
        peak_memory_bytes: predict::peak_memory_bytes(),
    };
    output.emit(&p, || {
        let s = &p.summary;
        println!(
            "wrote {}: {} rows, {} with a value ({} warming up), {} with an alarm{}{}",
            out.display(),
            s.rows,
            s.valued,
            s.warming_up,
            s.alarmed,
            s.recalibration.map_or(String::new(), |(gain, offset, width)| format!(
                "; {} reference point(s) used, correction after the last: gain {gain:.4}, offset {offset:+.4}, interval width x{width:.3}",
                s.references_used
            )),
            p.peak_memory_bytes.map_or(String::new(), |b| format!(
                "; peak memory {:.0} MB",
                b as f64 / 1e6
            ))
        );
    });
    if p.summary.bad_inputs > 0 {
        eprintln!(
            "warning: {} row(s) with an input cell that is not a usable number (confidence bad_input) or a time that does not come after the previous row's (bad_time) have no value; the first: {}",
            p.summary.bad_inputs,
            p.summary.first_bad_inputs.join("; ")
        );
    }
    Ok(())
}

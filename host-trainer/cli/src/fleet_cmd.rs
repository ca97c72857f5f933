//! `calib fleet`: many target units against one source, as independent tasks on shared
//! storage (the folder protocol is `host_trainer::fleet`'s).
//!
//! A unit's task runs this same binary's `train`, `export`, `evaluate` and `verify` as child
//! processes, with the plan's options: what a fleet ships for a unit is byte for byte what
//! those commands give by hand, a failing unit fails alone with the typed error its command
//! reported (`--json`), and a local pool, a Slurm array task and a Kubernetes pod all run
//! exactly `calib fleet run --index I`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use host_trainer::fleet::{
    self, FORMAT_VERSION, FleetError, HashedFile, Outcome, Plan, Refused, SourceStatus, Unit,
    UnitFigures, UnitStatus, source_dir, unit_dir,
};
use host_trainer::run::DataRef;
use serde::Serialize;

use crate::args::schema_or_simulator;
use crate::error::{CliError, io};
use crate::fleet_child::{TrainOnly, calib, stage, train_command};
use crate::output::Output;

/// The fleet commands.
#[derive(clap::Subcommand)]
pub enum FleetCmd {
    /// Check every unit as `check` and `train` would and write FLEET/fleet.json.
    ///
    /// A unit that cannot train (unreadable, too few rows, no references in its training
    /// part, channels that do not match the source) is listed with its typed reason and left
    /// out; the others are planned (`--strict`: refuse the plan instead). Give the `calib
    /// train` options every unit trains with after `--`, e.g. `-- --preset tiny --seed 3`.
    Plan(PlanArgs),
    /// Train the fleet's source phase once, into FLEET/source/, for every unit to reuse.
    Source {
        /// The fleet folder.
        #[arg(long)]
        fleet: PathBuf,
    },
    /// Train, evaluate, export and verify units into FLEET/units/<id>/.
    ///
    /// One unit (`--index` or `--unit`; what a Slurm array task or a Kubernetes pod runs),
    /// or every unit not yet done on a local pool of `--jobs` workers. A unit finished with
    /// the same inputs is skipped; a killed one is redone from the start.
    Run(RunArgs),
    /// Collect the units' results: FLEET/fleet.csv, FLEET/report.json, FLEET/blobs/.
    Report {
        /// The fleet folder.
        #[arg(long)]
        fleet: PathBuf,
    },
    /// Write the fleet's Slurm jobs into FLEET/slurm/ (and submit them with --submit).
    ///
    /// A source job; an array job, one task per unit (`--array=0-(N-1)%K`, each `calib fleet
    /// run --index $SLURM_ARRAY_TASK_ID`, one log per task), after the source job succeeded;
    /// a report job after the array ended, whatever its tasks' outcome.
    Slurm(crate::fleet_slurm::SlurmArgs),
    /// Write the fleet's Kubernetes Jobs into FLEET/k8s/: a source Job and an Indexed Job of
    /// one completion per unit (`calib fleet run --index` with the pod's completion index), the
    /// claim mounted at the fleet's own path.
    K8s(crate::fleet_k8s::K8sArgs),
}

/// `fleet plan`'s options.
#[derive(clap::Args)]
pub struct PlanArgs {
    /// The source line (CSV).
    #[arg(long)]
    source: PathBuf,
    /// The target units: CSV paths, a quoted glob (`'units/*.csv'`), or `@list.txt` (one path
    /// per line).
    #[arg(long, num_args = 1.., required = true)]
    targets: Vec<String>,
    /// Column-role schema (TOML) every line is read with; default: the simulator's columns.
    #[arg(long)]
    schema: Option<PathBuf>,
    /// Refuse the whole plan when any unit is refused.
    #[arg(long)]
    strict: bool,
    /// The fleet folder to create.
    #[arg(long)]
    out: PathBuf,
    /// Units the source phase trains over the whole adaptation grid first (spread over the
    /// plan), so that every unit then trains only the grid cell that did best on them, a
    /// quarter of the adaptation; 0: every unit searches the grid itself. No pilot where the
    /// options after `--` name a grid (`--grid-align`, `--grid-physics`) or the fleet has no
    /// more units than pilots.
    #[arg(long, default_value_t = fleet::DEFAULT_PILOT)]
    pilot: usize,
    /// `calib train` options for every unit (after `--`).
    #[arg(last = true)]
    train_args: Vec<String>,
}

/// `fleet run`'s options.
#[derive(clap::Args)]
pub struct RunArgs {
    /// The fleet folder.
    #[arg(long)]
    fleet: PathBuf,
    /// Run the unit with this index (0-based, the plan's order).
    #[arg(long, conflicts_with_all = ["unit", "jobs"])]
    index: Option<usize>,
    /// Run the unit with this id.
    #[arg(long, conflicts_with = "jobs")]
    unit: Option<String>,
    /// Run every unit not yet done on a pool of N local workers (the cores split between them).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=256))]
    jobs: Option<u32>,
}

/// Runs a fleet command.
pub fn fleet(cmd: &FleetCmd, force: bool, output: Output) -> Result<(), CliError> {
    match cmd {
        FleetCmd::Plan(a) => plan(a, force, output),
        FleetCmd::Source { fleet } => source(fleet, output),
        FleetCmd::Run(a) => run(a, output),
        FleetCmd::Report { fleet } => crate::fleet_report::report(fleet, output),
        FleetCmd::Slurm(a) => crate::fleet_slurm::slurm(a, output),
        FleetCmd::K8s(a) => crate::fleet_k8s::k8s(a, output),
    }
}

/// `*` and `?` in one path component.
fn wildcard(pattern: &str, name: &str) -> bool {
    let (p, n): (Vec<char>, Vec<char>) = (pattern.chars().collect(), name.chars().collect());
    let (mut i, mut j, mut star, mut mark) = (0, 0, None, 0);
    while j < n.len() {
        if i < p.len() && (p[i] == '?' || p[i] == n[j]) {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some(i);
            mark = j;
            i += 1;
        } else if let Some(s) = star {
            i = s + 1;
            mark += 1;
            j = mark;
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == '*')
}

/// The target paths `--targets` names, in order, each once.
fn target_paths(targets: &[String]) -> Result<Vec<PathBuf>, CliError> {
    let mut out: Vec<PathBuf> = Vec::new();
    for t in targets {
        if let Some(list) = t.strip_prefix('@') {
            let text = std::fs::read_to_string(list).map_err(io(list))?;
            let base = Path::new(list).parent().unwrap_or(Path::new("."));
            out.extend(
                text.lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with('#'))
                    .map(|l| base.join(l)),
            );
        } else if t.contains(['*', '?']) {
            let path = Path::new(t);
            let dir = path
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            let pattern = path.file_name().and_then(|f| f.to_str()).unwrap_or("");
            let mut matched: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(io(dir))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.file_name()
                        .and_then(|f| f.to_str())
                        .is_some_and(|f| wildcard(pattern, f))
                })
                .collect();
            if matched.is_empty() {
                return Err(CliError::Usage(format!("--targets {t}: no file matches")));
            }
            matched.sort();
            out.extend(matched);
        } else {
            out.push(PathBuf::from(t));
        }
    }
    let mut seen = std::collections::BTreeSet::new();
    out.retain(|p| seen.insert(p.clone()));
    Ok(out)
}

/// A unit's id: its file stem.
fn stem(path: &Path) -> String {
    path.file_stem()
        .map_or_else(|| "unit".into(), |s| s.to_string_lossy().into_owned())
}

/// What `fleet plan` printed.
#[derive(Serialize)]
struct Planned<'a> {
    fleet: &'a Path,
    units: usize,
    refused: &'a [Refused],
}

fn plan(a: &PlanArgs, force: bool, output: Output) -> Result<(), CliError> {
    // The train options are refused now, as train would, not in every unit's task.
    TrainOnly::parse(&a.train_args)
        .map_err(|e| CliError::Usage(format!("the train options after --: {}", e.render())))?;
    let schema = schema_or_simulator(a.schema.as_deref())?;
    let mut folder = host_trainer::outputs::OutputFolder::claim(&a.out, "fleet plan", force)?;
    let plan_path = folder.file(fleet::PLAN_FILE)?;
    let source = HashedFile::of(&a.source)?;
    let line = |p: &Path| DataRef {
        name: stem(p),
        path: p.to_path_buf(),
        schema: schema.clone(),
    };
    let (mut units, mut refused) = (Vec::<Unit>::new(), Vec::new());
    let paths = target_paths(&a.targets)?;
    for (k, path) in paths.iter().enumerate() {
        let id = stem(path);
        let checked = if units.iter().any(|u| u.id == id) {
            Err(CliError::Usage(format!(
                "a unit with the id {id} is already planned"
            )))
        } else {
            host_trainer::pipeline::checked_pair(&line(&source.path), &line(path))
                .map_err(CliError::from)
                .and_then(|facts| Ok((facts, HashedFile::of(path)?)))
        };
        match checked {
            Ok(((rows, referenced), file)) => units.push(Unit {
                id,
                file,
                rows,
                referenced,
            }),
            Err(e) => {
                eprintln!("refused {}: {e}", path.display());
                refused.push(Refused {
                    path: path.clone(),
                    kind: e.kind().into(),
                    message: e.to_string(),
                });
            }
        }
        if (k + 1) % 50 == 0 {
            eprintln!("  checked {}/{}", k + 1, paths.len());
        }
    }
    if a.strict && !refused.is_empty() {
        return Err(CliError::Usage(format!(
            "--strict: {} of {} units refused (first: {})",
            refused.len(),
            paths.len(),
            refused[0].message
        )));
    }
    if units.is_empty() {
        return Err(CliError::Usage("no unit of --targets can train".into()));
    }
    let plan = Plan {
        format_version: FORMAT_VERSION,
        calib_version: env!("CARGO_PKG_VERSION").into(),
        source,
        schema: a.schema.as_deref().map(HashedFile::of).transpose()?,
        train_args: a.train_args.clone(),
        units,
        refused,
        pilot: a.pilot,
        tuned_args: Vec::new(),
    };
    host_trainer::run::write_json(&plan_path, &plan)
        .map_err(host_trainer::pipeline::PipelineError::from)?;
    output.emit(
        &Planned {
            fleet: &a.out,
            units: plan.units.len(),
            refused: &plan.refused,
        },
        || {
            let f = a.out.display();
            println!(
                "planned {} units into {f} ({} refused); next: calib fleet source --fleet {f}, then calib fleet run --fleet {f} --jobs 2 (or calib fleet slurm --fleet {f} --submit)",
                plan.units.len(),
                plan.refused.len()
            );
        },
    );
    Ok(())
}

/// The figures of a finished unit from its evaluate, export and verify reports.
fn figures(evaluate: &serde_json::Value, verify: &serde_json::Value, blob: &Path) -> UnitFigures {
    let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    let baselines = evaluate["baselines"].as_object();
    let best = baselines
        .map(|b| {
            // The single corrections: a blend or a stack of them is a choice, not one of them.
            b.iter()
                .filter(|(name, _)| !host_trainer::select::COMBINED.contains(&name.as_str()))
                .map(|(_, v)| f(&v["rmse"]))
                .fold(f64::INFINITY, f64::min)
        })
        .unwrap_or(f64::NAN);
    let bytes = std::fs::read(blob).unwrap_or_default();
    let warnings = evaluate["warnings"]
        .as_array()
        .map(|w| {
            w.iter()
                .filter_map(|s| s.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    UnitFigures {
        ships: evaluate["chosen"].as_str().unwrap_or("").into(),
        test_rmse: f(&evaluate["rmse"]),
        best_classical_rmse: best,
        uncorrected_rmse: f(&evaluate["baselines"]["uncorrected"]["rmse"]),
        coverage: f(&evaluate["interval"]["coverage"]),
        blob_bytes: bytes.len() as u64,
        blob_crc: format!("{:08x}", fleet::crc32(&bytes)),
        int_float_ratio: f(&verify["rmse_ratio"]),
        test_alarms: verify["false_alarms"].as_u64().unwrap_or(0),
        warnings,
    }
}

/// The files a finished unit keeps (moved from its work folder in this order; the status
/// is written after them).
const UNIT_FILES: [&str; 5] = [
    "run",
    "model.blob",
    "evaluate.json",
    "verify.json",
    "unit.log",
];

/// Trains, exports, evaluates and verifies unit `i` in its own work folder, then moves the
/// results into the unit's folder and writes its status last. Skipped when done already.
fn run_unit(fleet: &Path, plan: &Plan, i: usize) -> Result<(UnitStatus, bool), CliError> {
    let unit = &plan.units[i];
    let dir = unit_dir(fleet, &unit.id);
    let inputs = plan.inputs_key(i);
    if let Some(s) = UnitStatus::load(&dir).filter(|s| s.done_with(&inputs)) {
        return Ok((s, true));
    }
    if !fleet::source_done(fleet, plan) {
        return Err(FleetError::NoSource {
            fleet: fleet.to_path_buf(),
        }
        .into());
    }
    let started = Instant::now();
    match attempt(fleet, plan, i, &dir) {
        Ok((outcome, figures, stage_seconds)) => {
            let status = UnitStatus {
                format_version: FORMAT_VERSION,
                unit: unit.id.clone(),
                inputs,
                outcome,
                figures,
                seconds: started.elapsed().as_secs_f64(),
                stage_seconds,
            };
            status.store(&dir)?;
            Ok((status, false))
        }
        // The task itself failed (its folder, the binary): said in its status too, so that
        // the report shows why, and a rerun tries again.
        Err(e) => {
            let status = UnitStatus {
                format_version: FORMAT_VERSION,
                unit: unit.id.clone(),
                inputs,
                outcome: Outcome::Failed {
                    stage: "task".into(),
                    kind: e.kind().into(),
                    message: e.to_string(),
                    exit_code: i32::from(e.code()),
                },
                figures: None,
                seconds: started.elapsed().as_secs_f64(),
                stage_seconds: Vec::new(),
            };
            std::fs::create_dir_all(&dir).map_err(io(&dir))?;
            status.store(&dir)?;
            Err(e)
        }
    }
}

/// What one attempt at a unit ended with: the outcome, the figures when it ended well, each
/// stage's seconds.
type Attempt = (Outcome, Option<UnitFigures>, Vec<(String, f64)>);

/// Trains, exports, evaluates and verifies unit `i` in `dir/work/`, then moves the results
/// into `dir`.
fn attempt(fleet: &Path, plan: &Plan, i: usize, dir: &Path) -> Result<Attempt, CliError> {
    let work = dir.join("work");
    if work.exists() {
        std::fs::remove_dir_all(&work).map_err(io(&work))?;
    }
    std::fs::create_dir_all(&work).map_err(io(&work))?;
    let log = work.join("unit.log");
    let (run, blob) = (work.join("run"), work.join("model.blob"));
    let s = |p: &Path| p.display().to_string();
    let commands: [(&str, Vec<String>); 4] = [
        ("train", train_command(fleet, plan, i, &run)),
        (
            "export",
            vec![
                "export".into(),
                "--json".into(),
                "--run".into(),
                s(&run),
                "--out".into(),
                s(&blob),
            ],
        ),
        (
            "evaluate",
            vec!["evaluate".into(), "--json".into(), "--run".into(), s(&run)],
        ),
        (
            "verify",
            vec![
                "verify".into(),
                "--json".into(),
                "--run".into(),
                s(&run),
                "--blob".into(),
                s(&blob),
            ],
        ),
    ];
    let mut reports = Vec::new();
    let mut outcome = Outcome::Ok;
    let mut stage_seconds = Vec::new();
    for (name, args) in &commands {
        let timer = Instant::now();
        let ran = stage(name, args, &log)?;
        stage_seconds.push((name.to_string(), timer.elapsed().as_secs_f64()));
        match ran {
            Ok(report) => reports.push(report),
            Err(o) => {
                outcome = o;
                break;
            }
        }
    }
    let figures = (outcome == Outcome::Ok).then(|| {
        let (evaluate, verify) = (&reports[2], &reports[3]);
        for (name, report) in [("evaluate.json", evaluate), ("verify.json", verify)] {
            let _ = host_trainer::run::write_json(&work.join(name), report);
        }
        figures(evaluate, verify, &blob)
    });
    for name in UNIT_FILES {
        let (from, to) = (work.join(name), dir.join(name));
        if to.is_dir() {
            std::fs::remove_dir_all(&to).map_err(io(&to))?;
        } else if to.exists() {
            std::fs::remove_file(&to).map_err(io(&to))?;
        }
        if from.exists() {
            std::fs::rename(&from, &to).map_err(io(&to))?;
        }
    }
    std::fs::remove_dir_all(&work).map_err(io(&work))?;
    Ok((outcome, figures, stage_seconds))
}

/// One line about a unit's end.
fn describe(status: &UnitStatus, skipped: bool) -> String {
    match (&status.outcome, &status.figures, skipped) {
        (_, _, true) => format!("{} skipped (done with the same inputs)", status.unit),
        (Outcome::Ok, Some(f), _) => format!(
            "{} ok: ships {} test RMSE {:.4} (best classical {:.4}) in {:.1} s",
            status.unit, f.ships, f.test_rmse, f.best_classical_rmse, status.seconds
        ),
        (Outcome::Failed { stage, message, .. }, _, _) => {
            format!("{} failed in {stage}: {message}", status.unit)
        }
        _ => status.unit.clone(),
    }
}

fn source(fleet: &Path, output: Output) -> Result<(), CliError> {
    let plan = Plan::load(fleet)?;
    let dir = source_dir(fleet);
    let status = dir.join(fleet::STATUS_FILE);
    if fleet::source_done(fleet, &plan) {
        eprintln!("the source phase is done ({})", status.display());
        output.emit(&serde_json::json!({"source": dir, "skipped": true}), || {});
        return Ok(());
    }
    // The source phase of the first unit's training, stored in the cache; the probe run
    // itself (phases 2 and 3 without steps) is not kept.
    let probe = dir.join("probe");
    if probe.exists() {
        std::fs::remove_dir_all(&probe).map_err(io(&probe))?;
    }
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    eprintln!(
        "training the fleet's source phase (on unit {})",
        plan.units[0].id
    );
    let started = Instant::now();
    let log = dir.join("source.log");
    let mut args = train_command(fleet, &plan, 0, &probe);
    args.push("--source-phase-only".into());
    if let Err(Outcome::Failed { message, .. }) = stage("train", &args, &log)? {
        return Err(CliError::Usage(format!(
            "the source phase failed: {message} (see {})",
            log.display()
        )));
    }
    std::fs::remove_dir_all(&probe).map_err(io(&probe))?;
    let (pilot, tuned_args) = crate::fleet_pilot::pilot(fleet, &plan)?;
    let done = SourceStatus {
        format_version: FORMAT_VERSION,
        source: plan.source.clone(),
        seconds: started.elapsed().as_secs_f64(),
        tuned_args,
        pilot,
    };
    host_trainer::run::write_json(&status, &done)
        .map_err(host_trainer::pipeline::PipelineError::from)?;
    output.emit(&done, || {
        let chose = match done.tuned_args.as_slice() {
            [] => String::new(),
            args => format!(
                "; every unit trains with {} (the pilot's best cell over {} units)",
                args.join(" "),
                done.pilot.len()
            ),
        };
        println!(
            "source phase trained in {:.1} s into {}{chose}",
            done.seconds,
            dir.display()
        )
    });
    Ok(())
}

fn run(a: &RunArgs, output: Output) -> Result<(), CliError> {
    let plan = Plan::load(&a.fleet)?;
    if let Some(jobs) = a.jobs {
        return pool(&a.fleet, &plan, jobs as usize, output);
    }
    let i = plan.unit(a.index, a.unit.as_deref())?;
    let (status, skipped) = run_unit(&a.fleet, &plan, i)?;
    if let Outcome::Failed { exit_code, .. } = status.outcome {
        return Err(CliError::CheckFailed(format!(
            "{} (exit code {exit_code}; status in {})",
            describe(&status, false),
            unit_dir(&a.fleet, &status.unit).display()
        )));
    }
    output.emit(
        &Ran {
            skipped,
            status: &status,
        },
        || println!("{}", describe(&status, skipped)),
    );
    Ok(())
}

/// What `fleet run --index` printed for a unit that ended well.
#[derive(Serialize)]
struct Ran<'a> {
    skipped: bool,
    status: &'a UnitStatus,
}

/// What a local pool did.
#[derive(Serialize)]
struct Pooled {
    units: usize,
    ok: usize,
    skipped: usize,
    failed: Vec<String>,
    seconds: f64,
}

/// Every unit not done, on `jobs` child processes (`calib fleet run --index I`) with the
/// cores split between them; a bar over the units (failures counted, an ETA) and one line per
/// finished unit.
fn pool(fleet: &Path, plan: &Plan, jobs: usize, output: Output) -> Result<(), CliError> {
    host_trainer::progress::install_ctrl_c();
    let reloaded;
    let plan = if fleet::source_done(fleet, plan) {
        plan
    } else {
        source(fleet, Output { json: false })?;
        // The pilot's choice is part of every unit's options.
        reloaded = Plan::load(fleet)?;
        &reloaded
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores / jobs).max(1).to_string();
    let started = Instant::now();
    let n = plan.units.len();
    let mut next = 0;
    let mut running: Vec<(usize, std::process::Child)> = Vec::new();
    let (mut done, mut ok, mut skipped, mut failed) = (0, 0, 0, Vec::new());
    let exe = calib()?;
    let bar = host_trainer::progress::FleetBar::new(n);
    while done < n {
        while running.len() < jobs && next < n && !host_trainer::progress::stop_requested() {
            let child = Command::new(&exe)
                .args(["fleet", "run", "--json", "--fleet"])
                .arg(fleet)
                .args(["--index", &next.to_string()])
                .env("RAYON_NUM_THREADS", &threads)
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::null())
                .spawn()
                .map_err(io(&exe))?;
            running.push((next, child));
            next += 1;
        }
        if running.is_empty() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
        let mut k = 0;
        while k < running.len() {
            if running[k].1.try_wait().map_err(io(&exe))?.is_none() {
                k += 1;
                continue;
            }
            let (i, child) = running.swap_remove(k);
            let out = child.wait_with_output().map_err(io(&exe))?;
            done += 1;
            let id = &plan.units[i].id;
            let status = UnitStatus::load(&unit_dir(fleet, id));
            let reported: Option<serde_json::Value> = serde_json::from_slice(&out.stdout).ok();
            let was_skipped = reported.is_some_and(|r| r["skipped"] == true);
            let line = match status.as_ref().filter(|s| s.done_with(&plan.inputs_key(i))) {
                Some(s) => {
                    ok += 1;
                    skipped += usize::from(was_skipped);
                    describe(s, was_skipped)
                }
                None => {
                    failed.push(id.clone());
                    status.map_or_else(
                        || format!("{id} stopped before its status was written"),
                        |s| describe(&s, false),
                    )
                }
            };
            bar.finished(line, failed.len());
        }
    }
    bar.done();
    let report = Pooled {
        units: n,
        ok,
        skipped,
        failed,
        seconds: started.elapsed().as_secs_f64(),
    };
    let interrupted = host_trainer::progress::stop_requested();
    output.emit(&report, || {
        println!(
            "{} of {n} units ok ({} skipped as done), {} failed, in {:.1} s{}; next: calib fleet report --fleet {}",
            report.ok,
            report.skipped,
            report.failed.len(),
            report.seconds,
            if interrupted { " (interrupted: run again to continue)" } else { "" },
            fleet.display()
        );
    });
    if interrupted {
        return Err(CliError::Usage(
            "interrupted; run the same command again to continue".into(),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wildcards_and_crc() {
        assert!(wildcard("*.csv", "U001.csv"));
        assert!(wildcard("U00?.csv", "U001.csv"));
        assert!(!wildcard("*.csv", "U001.txt"));
        assert!(wildcard("*", ""));
        assert_eq!(fleet::crc32(b"123456789"), 0xcbf4_3926);
    }
}

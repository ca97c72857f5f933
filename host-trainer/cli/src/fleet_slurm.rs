//! `calib fleet slurm`: the fleet as Slurm jobs on the cluster users already have.
//!
//! Three batch scripts in `FLEET/slurm/`: the source phase, an array with one task per unit
//! (each `calib fleet run --index $SLURM_ARRAY_TASK_ID`, its own log), and the report. With
//! `--submit` they are chained by dependencies: the array starts after the source job
//! succeeded (`afterok`), the report after the array ended whatever its tasks did
//! (`afterany`). The fleet folder must be on storage every node sees; the tasks write
//! disjoint files, so no lock is needed.

use std::path::{Path, PathBuf};
use std::process::Command;

use host_trainer::fleet::{Plan, UnitStatus, unit_dir};
use serde::Serialize;

use crate::error::{CliError, io};
use crate::output::Output;

/// `fleet slurm`'s options.
#[derive(clap::Args)]
pub struct SlurmArgs {
    /// The fleet folder.
    #[arg(long)]
    fleet: PathBuf,
    /// Most array tasks running at once.
    #[arg(long, default_value_t = 16)]
    max_running: usize,
    /// Partition (default: the cluster's default).
    #[arg(long)]
    partition: Option<String>,
    /// Time limit of each task (Slurm's format, e.g. 30:00).
    #[arg(long, default_value = "1:00:00")]
    time: String,
    /// CPUs per task.
    #[arg(long, default_value_t = 1)]
    cpus_per_task: usize,
    /// Submit the jobs with sbatch and print their ids.
    #[arg(long)]
    submit: bool,
    /// Only the units not finished with the plan's inputs (failed, cancelled, never run).
    #[arg(long)]
    only_failed: bool,
}

/// The `#SBATCH` header and body of one script.
fn script(name: &str, options: &[String], body: &str) -> String {
    let mut s = format!("#!/bin/sh\n#SBATCH --job-name={name}\n");
    for o in options {
        s += &format!("#SBATCH {o}\n");
    }
    s += "set -e\n";
    s += body;
    s += "\n";
    s
}

/// Index ranges in Slurm's `--array` syntax: `0-3,7,9-10`.
fn ranges(indices: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut k = 0;
    while k < indices.len() {
        let start = indices[k];
        let mut end = start;
        while k + 1 < indices.len() && indices[k + 1] == end + 1 {
            k += 1;
            end = indices[k];
        }
        parts.push(if end > start {
            format!("{start}-{end}")
        } else {
            start.to_string()
        });
        k += 1;
    }
    parts.join(",")
}

/// Shell-quoted.
fn quoted(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// What `fleet slurm` wrote and submitted.
#[derive(Serialize)]
struct Written {
    folder: PathBuf,
    array: String,
    source_job: Option<String>,
    array_job: Option<String>,
    report_job: Option<String>,
}

/// `sbatch --parsable` with `extra` options; the job id.
fn sbatch(extra: &[String], script: &Path) -> Result<String, CliError> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(extra)
        .arg(script)
        .output()
        .map_err(|e| {
            CliError::Usage(format!(
                "sbatch could not be started ({e}): is Slurm installed and SLURM_CONF set?"
            ))
        })?;
    if !out.status.success() {
        return Err(CliError::Usage(format!(
            "sbatch refused {}: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    Ok(text.trim().split(';').next().unwrap_or("").to_string())
}

/// Writes (and with `--submit` submits) the fleet's Slurm jobs.
pub fn slurm(a: &SlurmArgs, output: Output) -> Result<(), CliError> {
    let (fleet, max_running, partition) = (&a.fleet, a.max_running.max(1), a.partition.as_deref());
    let (time, cpus, submit, only_failed) =
        (&a.time, a.cpus_per_task.max(1), a.submit, a.only_failed);
    let plan = Plan::load(fleet)?;
    let fleet = std::fs::canonicalize(fleet).map_err(io(fleet))?;
    let indices: Vec<usize> = (0..plan.units.len())
        .filter(|&i| {
            !only_failed
                || !UnitStatus::load(&unit_dir(&fleet, &plan.units[i].id))
                    .is_some_and(|s| s.done_with(&plan.inputs_key(i)))
        })
        .collect();
    if indices.is_empty() {
        return Err(CliError::Usage(
            "--only-failed: every unit is done with the plan's inputs; nothing to submit".into(),
        ));
    }
    let dir = fleet.join("slurm");
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).map_err(io(&logs))?;
    let calib = quoted(
        &std::env::current_exe()
            .map_err(io("the calib binary"))?
            .display()
            .to_string(),
    );
    let f = quoted(&fleet.display().to_string());
    let mut common = vec![format!("--time={time}"), format!("--cpus-per-task={cpus}")];
    if let Some(p) = partition {
        common.push(format!("--partition={p}"));
    }
    let log = |name: &str| format!("--output={}", logs.join(name).display());
    let with = |mut v: Vec<String>, more: String| {
        v.push(more);
        v
    };
    let array = format!("{}%{max_running}", ranges(&indices));
    let files = [
        (
            "source.sbatch",
            script(
                "calib-source",
                &with(common.clone(), log("source.log")),
                &format!("{calib} fleet source --fleet {f}"),
            ),
        ),
        (
            "array.sbatch",
            script(
                "calib-units",
                &with(
                    with(common.clone(), log("unit-%a.log")),
                    format!("--array={array}"),
                ),
                &format!(
                    "export RAYON_NUM_THREADS={cpus}\n{calib} fleet run --fleet {f} --index \"$SLURM_ARRAY_TASK_ID\""
                ),
            ),
        ),
        (
            "report.sbatch",
            script(
                "calib-report",
                &with(common, log("report.log")),
                &format!("{calib} fleet report --fleet {f}"),
            ),
        ),
    ];
    for (name, text) in &files {
        let path = dir.join(name);
        host_trainer::files::write_bytes(&path, text.as_bytes())?;
    }
    let mut written = Written {
        folder: dir.clone(),
        array: array.clone(),
        source_job: None,
        array_job: None,
        report_job: None,
    };
    if submit {
        let source_done = host_trainer::fleet::source_done(&fleet, &plan);
        let source_job = if source_done {
            None
        } else {
            Some(sbatch(&[], &dir.join("source.sbatch"))?)
        };
        let after = source_job
            .as_ref()
            .map(|id| vec![format!("--dependency=afterok:{id}")])
            .unwrap_or_default();
        let array_job = sbatch(&after, &dir.join("array.sbatch"))?;
        let report_job = sbatch(
            &[format!("--dependency=afterany:{array_job}")],
            &dir.join("report.sbatch"),
        )?;
        written.source_job = source_job;
        written.array_job = Some(array_job);
        written.report_job = Some(report_job);
    }
    output.emit(&written, || {
        println!("wrote {0}/source.sbatch, array.sbatch (--array={array}) and report.sbatch", dir.display());
        match (&written.array_job, &written.report_job) {
            (Some(a), Some(r)) => println!(
                "submitted: source job {}, array job {a} (units {}), report job {r}; logs in {}",
                written.source_job.as_deref().unwrap_or("(done already)"),
                indices.len(),
                logs.display()
            ),
            _ => println!("submit with: calib fleet slurm --fleet {} --submit (or sbatch the scripts in order with their dependencies)", fleet.display()),
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn array_ranges_and_quoting() {
        assert_eq!(ranges(&[0, 1, 2, 3, 7, 9, 10]), "0-3,7,9-10");
        assert_eq!(ranges(&[5]), "5");
        assert_eq!(quoted("a'b"), "'a'\\''b'");
    }
}

//! A fleet task's child processes: this binary's own commands (`train`, `export`, ...) run
//! with `--json`, their stderr kept in a log, their typed errors read back. Shared by the unit
//! tasks (`fleet_cmd`) and the pilot (`fleet_pilot`).

use std::path::{Path, PathBuf};
use std::process::Command;

use clap::Parser;
use host_trainer::fleet::{Outcome, Plan, source_dir};

use crate::error::{CliError, io};
use crate::run_cmd::TrainCmd;

/// `calib train` options parsed as `train` parses them (to refuse bad ones at plan time).
#[derive(Parser)]
pub(crate) struct TrainOnly {
    #[command(flatten)]
    pub cmd: TrainCmd,
}

impl TrainOnly {
    /// The fleet's `calib train` options (besides source, target, out) as `train` reads them.
    pub fn parse(train_args: &[String]) -> Result<TrainOnly, clap::Error> {
        let mut probe = vec!["train", "--source", "s", "--target", "t", "--out", "o"];
        probe.extend(train_args.iter().map(String::as_str));
        TrainOnly::try_parse_from(&probe)
    }
}

/// The `calib` binary the tasks run.
pub(crate) fn calib() -> Result<PathBuf, CliError> {
    let exe = std::env::current_exe().map_err(io("the calib binary"))?;
    // Linux names a binary replaced while it runs (an upgrade, a rebuild) "<path> (deleted)";
    // the path holds the new one.
    let text = exe.to_string_lossy();
    Ok(match text.strip_suffix(" (deleted)") {
        Some(path) => PathBuf::from(path),
        None => exe,
    })
}

/// `calib train` arguments for unit `i` into `out` (the source phase shared through the
/// fleet's cache).
pub(crate) fn train_command(fleet: &Path, plan: &Plan, i: usize, out: &Path) -> Vec<String> {
    let mut args = vec![
        "train".to_string(),
        "--json".into(),
        "--source".into(),
        plan.source.path.display().to_string(),
        "--target".into(),
        plan.units[i].file.path.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--pretrain-cache".into(),
        source_dir(fleet).join("cache").display().to_string(),
    ];
    if let Some(s) = &plan.schema {
        args.extend(["--schema".into(), s.path.display().to_string()]);
    }
    args.extend(plan.unit_train_args().cloned());
    args
}

/// One stage's command failed: its typed error as its `--json` printed it.
fn failed(stage: &str, stdout: &str, code: i32) -> Outcome {
    let error: Option<serde_json::Value> = serde_json::from_str(stdout).ok();
    let field = |k: &str| {
        error
            .as_ref()
            .and_then(|e| e["error"][k].as_str().map(str::to_string))
    };
    Outcome::Failed {
        stage: stage.into(),
        kind: field("kind").unwrap_or_else(|| "crashed".into()),
        message: field("message").unwrap_or_else(|| {
            format!("calib {stage} ended with exit code {code} and no report (see unit.log)")
        }),
        exit_code: code,
    }
}

/// Runs `calib <args>`, its stderr appended to `log`; the parsed `--json` report, or how it
/// failed.
pub(crate) fn stage(
    stage: &str,
    args: &[String],
    log: &Path,
) -> Result<Result<serde_json::Value, Outcome>, CliError> {
    use std::io::Write;
    let out = Command::new(calib()?)
        .args(args)
        .output()
        .map_err(io("the calib binary"))?;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .map_err(io(log))?;
    writeln!(f, "== calib {}", args.join(" ")).map_err(io(log))?;
    f.write_all(&out.stderr).map_err(io(log))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let code = out.status.code().unwrap_or(130);
    if !out.status.success() {
        return Ok(Err(failed(stage, &stdout, code)));
    }
    Ok(serde_json::from_str(&stdout).map_err(|_| failed(stage, "", code)))
}

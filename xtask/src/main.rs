//! `cargo xtask <task>`: the project's automation, in Rust so it runs wherever cargo does.
//!
//! `cargo xtask test` is the one command that checks everything (it is what `.ci/run`
//! calls): formatting, clippy with warnings as errors, every workspace test in release
//! (the tests train small models, which debug builds make needlessly slow), and the
//! firmware core built for the Cortex-M4 target with no std and no alloc. Tools that are
//! missing (rustfmt, clippy, the thumbv7em target) are installed, and the install is said.

use std::process::{Command, ExitCode};
use std::time::Instant;

/// The MCU target the firmware core must build for.
const MCU_TARGET: &str = "thumbv7em-none-eabihf";

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

fn run(step: &str, cmd: &mut Command) -> Result<(), String> {
    eprintln!("==> {step}");
    let started = Instant::now();
    let status = cmd
        .status()
        .map_err(|e| format!("{step}: could not start {:?}: {e}", cmd.get_program()))?;
    eprintln!(
        "    {step}: {} in {:.1} s",
        if status.success() { "ok" } else { "FAILED" },
        started.elapsed().as_secs_f64()
    );
    if status.success() {
        Ok(())
    } else {
        Err(format!("{step} failed ({status})"))
    }
}

fn rustup_lists(args: &[&str], wanted: &str) -> bool {
    Command::new("rustup")
        .args(args)
        .output()
        .map(|o| {
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .any(|l| l.starts_with(wanted))
        })
        .unwrap_or(false)
}

/// Installs a rustup component or target when it is missing.
fn ensure_rustup(kind: &str, name: &str) -> Result<(), String> {
    let list: &[&str] = if kind == "target" {
        &["target", "list", "--installed"]
    } else {
        &["component", "list", "--installed"]
    };
    if rustup_lists(list, name) {
        return Ok(());
    }
    eprintln!("==> {name} is missing: installing it with rustup");
    run(
        &format!("rustup {kind} add {name}"),
        Command::new("rustup").args([kind, "add", name]),
    )
}

fn test() -> Result<(), String> {
    ensure_rustup("component", "rustfmt")?;
    ensure_rustup("component", "clippy")?;
    ensure_rustup("target", MCU_TARGET)?;
    run(
        "format check",
        cargo().args(["fmt", "--all", "--", "--check"]),
    )?;
    run(
        "clippy (warnings are errors)",
        cargo().args([
            "clippy",
            "--workspace",
            "--all-targets",
            "--release",
            "--",
            "-D",
            "warnings",
        ]),
    )?;
    run(
        "firmware-core for the MCU (no std, no alloc)",
        cargo().args([
            "build",
            "--release",
            "-p",
            "firmware-core",
            "--target",
            MCU_TARGET,
        ]),
    )?;
    run(
        "firmware-core for the MCU with defmt",
        cargo().args([
            "build",
            "--release",
            "-p",
            "firmware-core",
            "--features",
            "defmt",
            "--target",
            MCU_TARGET,
        ]),
    )?;
    run(
        "workspace tests (release)",
        cargo().args(["test", "--workspace", "--release"]),
    )?;
    Ok(())
}

const HELP: &str = "usage: cargo xtask <task>

tasks:
  test    every check: fmt, clippy -D warnings, the firmware core for thumbv7em-none-eabihf,
          all workspace tests in release; installs missing rustup components and targets";

fn main() -> ExitCode {
    let task = std::env::args().nth(1);
    let result = match task.as_deref() {
        Some("test") => test(),
        Some("-h" | "--help" | "help") | None => {
            println!("{HELP}");
            return ExitCode::SUCCESS;
        }
        Some(other) => Err(format!("unknown task {other:?}\n\n{HELP}")),
    };
    match result {
        Ok(()) => {
            eprintln!("all checks passed");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

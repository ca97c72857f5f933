//! What the CLI tests share: the real-data example's folder and running the `calib` binary.

// Each test file uses part of these helpers.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The UCI Air Quality example, `tests/data/air-quality-uci`.
pub fn uci() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/air-quality-uci")
}

/// Runs `calib` with `args`: (success, stdout, stderr).
pub fn cli(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_calib"))
        .args(args)
        .output()
        .expect("calib runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `calib export --run run --out blob`; panics with its stderr when it fails.
pub fn export(run: &Path, blob: &Path) {
    let (ok, _, stderr) = cli(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--out",
        blob.to_str().unwrap(),
    ]);
    assert!(ok, "export {}: {stderr}", run.display());
}

//! What the CLI tests share: the real-data example's folder and running the `calib` binary.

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

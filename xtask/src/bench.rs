//! What the benchmarks share: the release `calib` copied into a fresh work folder, and the
//! median they quote.

use std::path::PathBuf;

/// Builds `calib` in release and copies it into a new folder `<temp>/<name>-<pid>`, so that a
/// rebuild during a long benchmark changes nothing in it; returns (the folder, the binary).
pub fn calib_in_work_folder(name: &str) -> Result<(PathBuf, PathBuf), String> {
    crate::run(
        "calib (release)",
        crate::cargo()
            .args(["build", "--release", "-p", "calib"])
            .current_dir(crate::workspace_root()),
    )?;
    let built = crate::firmware::absolute(&crate::firmware::target_dir())
        .join("release")
        .join("calib");
    let work = std::env::temp_dir().join(format!("{name}-{}", std::process::id()));
    std::fs::create_dir_all(&work).map_err(|e| format!("{}: {e}", work.display()))?;
    let bin = work.join("calib");
    std::fs::copy(&built, &bin).map_err(|e| format!("{}: {e}", built.display()))?;
    Ok((work, bin))
}

/// The median of the finite values of `v` (NaN when there are none).
pub fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

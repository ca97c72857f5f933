//! `cargo xtask kills [N] [--seed S]`: training survives real kills.
//!
//! Trains a small run straight through and exports its blob; then, N times (default 100),
//! starts the same training in a new folder and SIGKILLs the process after a random delay
//! (seeded: uniform over the straight run's duration), resumes it with `calib train --resume`
//! (killing that too, while the delays allow), until a resume finishes on its own; the
//! blob it exports must equal the straight run's byte for byte. The failpoint test
//! (`tests/tests/crash.rs`) covers every checkpoint operation deterministically; this covers
//! whatever a real kill hits (a write in progress, a rename, the final files).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// A small linear congruential generator: enough to spread kill times reproducibly.
struct Lcg(u64);

impl Lcg {
    fn unit(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn calib(bin: &Path, args: &[&str]) -> Result<(), String> {
    let o = Command::new(bin)
        .args(args)
        .output()
        .map_err(|e| format!("could not start {}: {e}", bin.display()))?;
    if o.status.success() {
        Ok(())
    } else {
        Err(format!(
            "calib {} failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&o.stderr)
        ))
    }
}

fn train_args<'a>(data: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "train",
        "--data",
        data,
        "--source",
        "S",
        "--target",
        "T4",
        "--preset",
        "tiny",
        "--steps",
        "40,20,10",
        "--grid-align",
        "0.1",
        "--grid-physics",
        "0.1,1",
        "--out",
        out,
    ]
}

/// Runs `args`, killed after `after` unless it finishes first; whether it finished (and how).
fn run_or_kill(bin: &Path, args: &[&str], after: Duration) -> Result<Option<bool>, String> {
    let mut child = Command::new(bin)
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .map_err(|e| format!("could not start {}: {e}", bin.display()))?;
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().map_err(|e| e.to_string())? {
            return Ok(Some(status.success()));
        }
        if started.elapsed() >= after {
            child.kill().map_err(|e| e.to_string())?;
            child.wait().map_err(|e| e.to_string())?;
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// The kill campaign; returns a one-line summary.
pub fn kills(n: usize, seed: u64) -> Result<String, String> {
    let bin = crate::firmware::host_bin("calib");
    let work = crate::firmware::absolute(&crate::firmware::target_dir()).join("kills-work");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).map_err(|e| format!("{}: {e}", work.display()))?;
    let w = |p: &str| work.join(p).to_string_lossy().into_owned();
    calib(
        &bin,
        &[
            "simulate",
            "--out",
            &w("data"),
            "--source-hours",
            "4",
            "--target-hours",
            "3",
        ],
    )?;
    let started = Instant::now();
    calib(&bin, &train_args(&w("data"), &w("straight")))?;
    let duration = started.elapsed();
    calib(
        &bin,
        &[
            "export",
            "--run",
            &w("straight"),
            "--out",
            &w("straight.blob"),
        ],
    )?;
    let want = std::fs::read(work.join("straight.blob")).map_err(|e| e.to_string())?;
    eprintln!(
        "straight run: {:.1} s; {n} runs killed at random times within it, each resumed to the end",
        duration.as_secs_f64()
    );
    let mut rng = Lcg(seed ^ 0x9e37_79b9_7f4a_7c15);
    let (mut kills, mut resumes) = (0usize, 0usize);
    for i in 0..n {
        let run: PathBuf = work.join(format!("run-{i}"));
        let run_s = run.to_string_lossy().into_owned();
        let data = w("data");
        let first = train_args(&data, &run_s);
        let resume = ["train", "--resume", run_s.as_str()];
        let mut args: Vec<&str> = first.clone();
        // Kill each attempt at a random time within the straight run's duration, at most
        // three times; then let it finish.
        let mut attempt = 0;
        loop {
            let after = if attempt < 3 {
                duration.mul_f64(rng.unit())
            } else {
                Duration::from_secs(3600)
            };
            match run_or_kill(&bin, &args, after)? {
                None => kills += 1,
                Some(true) => break,
                Some(false) => {
                    return Err(format!(
                        "run {i}: `calib {}` failed after {kills} kills",
                        args.join(" ")
                    ));
                }
            }
            attempt += 1;
            resumes += 1;
            // A kill before run.json was written leaves nothing to resume: start again.
            args = if run.join("run.json").exists() {
                resume.to_vec()
            } else {
                first.clone()
            };
            if args == first {
                let _ = std::fs::remove_dir_all(&run);
            }
        }
        let blob = work.join(format!("run-{i}.blob"));
        calib(
            &bin,
            &["export", "--run", &run_s, "--out", &blob.to_string_lossy()],
        )?;
        if std::fs::read(&blob).map_err(|e| e.to_string())? != want {
            return Err(format!(
                "run {i}: the blob after {kills} kills differs from the straight run's"
            ));
        }
        let _ = std::fs::remove_dir_all(&run);
        eprintln!(
            "    run {}/{n}: identical blob ({kills} kills so far)",
            i + 1
        );
    }
    let _ = std::fs::remove_dir_all(&work);
    Ok(format!(
        "{n} runs, {kills} SIGKILLs at random times, {resumes} restarts: every blob identical to the straight run's"
    ))
}

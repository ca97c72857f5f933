//! `cargo xtask bench-fleet N [--target-hours H] [--jobs J]`: a simulated fleet of N units
//! through plan, source, a local pool and report, timed; units per hour and the median
//! seconds of each stage of a unit, and how the shipped models compare with their best
//! classical corrections.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::bench::median;

/// `calib <args>`, refusing a failure with its stderr; the seconds it took.
fn calib(bin: &Path, args: &[&str]) -> Result<f64, String> {
    let started = Instant::now();
    let out = Command::new(bin)
        .args(args)
        .output()
        .map_err(|e| format!("calib {}: {e}", args.join(" ")))?;
    if !out.status.success() {
        return Err(format!(
            "calib {} failed: {}{}",
            args.join(" "),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    Ok(started.elapsed().as_secs_f64())
}

/// Runs the benchmark: `units` units of `hours` hours each on `jobs` workers.
pub fn bench_fleet(units: usize, hours: f64, jobs: usize) -> Result<(), String> {
    let (work, bin) = crate::bench::calib_in_work_folder("bench-fleet")?;
    let (data, fleet) = (work.join("data"), work.join("fleet"));
    let s = |p: &Path| p.display().to_string();
    eprintln!(
        "==> simulating {units} units of {hours} h into {}",
        data.display()
    );
    calib(
        &bin,
        &[
            "simulate",
            "--fleet",
            &units.to_string(),
            "--target-hours",
            &hours.to_string(),
            "--out",
            &s(&data),
        ],
    )?;
    let glob = format!("{}/U*.csv", data.display());
    let plan = calib(
        &bin,
        &[
            "fleet",
            "plan",
            "--source",
            &s(&data.join("S.csv")),
            "--targets",
            &glob,
            "--out",
            &s(&fleet),
        ],
    )?;
    eprintln!("==> source phase");
    let source = calib(&bin, &["fleet", "source", "--fleet", &s(&fleet)])?;
    eprintln!("==> {units} units on {jobs} workers");
    let pool = calib(
        &bin,
        &[
            "fleet",
            "run",
            "--fleet",
            &s(&fleet),
            "--jobs",
            &jobs.to_string(),
        ],
    )?;
    let report = calib(&bin, &["fleet", "report", "--fleet", &s(&fleet)])?;
    let text = std::fs::read_to_string(fleet.join("report.json")).map_err(|e| e.to_string())?;
    let r: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    let mut stages: Vec<(String, Vec<f64>)> = Vec::new();
    let mut unit_seconds = Vec::new();
    for row in r["rows"].as_array().into_iter().flatten() {
        let dir = PathBuf::from(row["folder"].as_str().unwrap_or(""));
        let Ok(text) = std::fs::read_to_string(dir.join("status.json")) else {
            continue;
        };
        let status: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        unit_seconds.push(status["seconds"].as_f64().unwrap_or(f64::NAN));
        for pair in status["stage_seconds"].as_array().into_iter().flatten() {
            let (name, secs) = (
                pair[0].as_str().unwrap_or(""),
                pair[1].as_f64().unwrap_or(0.0),
            );
            match stages.iter_mut().find(|(n, _)| n == name) {
                Some((_, v)) => v.push(secs),
                None => stages.push((name.to_string(), vec![secs])),
            }
        }
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "fleet of {units} units ({hours} h each, the data-sized preset), {jobs} workers on {cores} cores (shared, noisy; one run):"
    );
    println!(
        "  plan {plan:.1} s, source phase {source:.1} s (once), units {pool:.1} s, report {report:.1} s"
    );
    println!(
        "  {:.1} units per hour over the units' pool ({:.1} including plan and source); median unit {:.1} s",
        units as f64 / pool * 3600.0,
        units as f64 / (plan + source + pool + report) * 3600.0,
        median(unit_seconds)
    );
    for (name, v) in &stages {
        println!("  median {name} {:.1} s", median(v.clone()));
    }
    println!(
        "  {} ok, {} failed; median shipped / best classical test RMSE {:.3}; more than 2 % worse: {}",
        r["ok"],
        r["failed"],
        r["median_ratio"].as_f64().unwrap_or(f64::NAN),
        r["worse_than_classical"]
    );
    println!("  the fleet is in {}", fleet.display());
    Ok(())
}

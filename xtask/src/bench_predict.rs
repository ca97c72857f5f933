//! `cargo xtask bench-predict [GB]`: `calib predict` on a large CSV, for its memory.
//!
//! `predict` streams its input in blocks, so its memory must not grow with the file. This
//! trains a small run on the UCI record (`tests/data/air-quality-uci`, carbon monoxide,
//! `--preset tiny`), writes a CSV of about GB gigabytes (default 1) by cycling the record's
//! target rows with hourly times in seconds, predicts it, checks one output row per input row,
//! and prints the rows, the wall time and the peak memory `predict` reports.

use std::io::{BufRead, BufWriter, Write};
use std::path::Path;
use std::process::Command;
use std::time::Instant;

fn host_trainer(target_dir: &Path) -> std::path::PathBuf {
    target_dir.join("release").join("calib")
}

/// Runs the benchmark with a CSV of about `gb` gigabytes.
pub fn bench_predict(gb: f64) -> Result<(), String> {
    let root = crate::workspace_root();
    let status = crate::cargo()
        .args(["build", "--release", "-p", "calib"])
        .current_dir(&root)
        .status()
        .map_err(|e| format!("cargo build: {e}"))?;
    if !status.success() {
        return Err("cargo build -p calib failed".into());
    }
    let target_dir = std::env::var("CARGO_TARGET_DIR")
        .map_or_else(|_| root.join("target"), std::path::PathBuf::from);
    let bin = host_trainer(&target_dir);
    let work = std::env::temp_dir().join(format!("bench-predict-{}", std::process::id()));
    std::fs::create_dir_all(&work).map_err(|e| format!("{}: {e}", work.display()))?;
    let uci = root.join("tests/data/air-quality-uci");
    let run = work.join("run");
    let out = Command::new(&bin)
        .args(["train", "--source"])
        .arg(uci.join("source.csv"))
        .arg("--target")
        .arg(uci.join("target.csv"))
        .arg("--schema")
        .arg(uci.join("co.toml"))
        .args(["--label-fraction", "0.08", "--preset", "tiny", "--out"])
        .arg(&run)
        .output()
        .map_err(|e| format!("calib train: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "train failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    // The record's target rows (inputs and reference), cycled with hourly times in seconds.
    let text = std::fs::read_to_string(uci.join("target.csv")).map_err(|e| e.to_string())?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name);
    let cols: Vec<usize> = ["PT08_S1_CO", "T", "RH", "AH", "CO_GT"]
        .iter()
        .map(|n| col(n).ok_or(format!("target.csv has no column {n}")))
        .collect::<Result<_, _>>()?;
    let rows: Vec<String> = lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            cols.iter()
                .map(|&c| f.get(c).copied().unwrap_or(""))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    let big = work.join("big.csv");
    let target_bytes = (gb * 1e9) as u64;
    let mut written = 0u64;
    let mut n = 0u64;
    {
        let file = std::fs::File::create(&big).map_err(|e| e.to_string())?;
        let mut w = BufWriter::with_capacity(1 << 20, file);
        let head = "time_s,PT08_S1_CO,T,RH,AH,CO_GT\n";
        w.write_all(head.as_bytes()).map_err(|e| e.to_string())?;
        written += head.len() as u64;
        while written < target_bytes {
            let line = format!("{},{}\n", n * 3600, rows[(n as usize) % rows.len()]);
            w.write_all(line.as_bytes()).map_err(|e| e.to_string())?;
            written += line.len() as u64;
            n += 1;
        }
        w.flush().map_err(|e| e.to_string())?;
    }
    let schema = work.join("seconds.toml");
    std::fs::write(
        &schema,
        "[columns]\ntime = \"time_s\"\nprincipal = \"PT08_S1_CO\"\ntemperature = \"T\"\nauxiliary = [\"RH\", \"AH\"]\nreference = \"CO_GT\"\n\n[format]\nmissing = [\"-200\", \"\"]\n",
    )
    .map_err(|e| e.to_string())?;
    eprintln!("predicting {} rows ({:.2} GB) ...", n, written as f64 / 1e9);
    let started = Instant::now();
    let corrected = work.join("corrected.csv");
    let out = Command::new(&bin)
        .args(["predict", "--run"])
        .arg(&run)
        .arg("--csv")
        .arg(&big)
        .arg("--schema")
        .arg(&schema)
        .arg("--out")
        .arg(&corrected)
        .output()
        .map_err(|e| format!("calib predict: {e}"))?;
    let seconds = started.elapsed().as_secs_f64();
    if !out.status.success() {
        return Err(format!(
            "predict failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let file = std::fs::File::open(&corrected).map_err(|e| e.to_string())?;
    let output_rows = std::io::BufReader::new(file).lines().count() as u64 - 1;
    let _ = std::fs::remove_dir_all(&work);
    if output_rows != n {
        return Err(format!("{n} input rows but {output_rows} output rows"));
    }
    println!(
        "predict: {n} rows, {:.2} GB in {seconds:.0} s ({:.0} rows/s); {}",
        written as f64 / 1e9,
        n as f64 / seconds,
        stdout.trim()
    );
    Ok(())
}

//! The end-to-end demo's float half (simulate, train source-only and PI-LongNet-CNN on T4,
//! compare), shared by `host-trainer demo` and `export demo`, which goes on to the integer
//! blob. Also the console summaries both binaries print.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::metrics::Report;
use crate::model::Preset;
use crate::progress::{TerminalProgress, install_ctrl_c};
use crate::sim::{self, Benchmark};
use crate::summary;
use crate::train::{Method, TrainSettings};

/// The demo tries one alignment weight (halving the grid) to stay well inside its 10-minute
/// budget on a 2-core machine; `train` and `compare` search the full grid.
pub const DEMO_GRID_ALIGN: [f64; 1] = [0.1];

/// Simulates `bench` into `out`, printing progress and the lines' summary.
pub fn simulate(bench: &Benchmark, out: &std::path::Path) -> Result<(), String> {
    let started = Instant::now();
    let total = bench.lines.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    eprintln!(
        "simulating {total} lines into {} (seed {})",
        out.display(),
        bench.seed
    );
    let written = sim::simulate_into(bench, out, &|name| {
        let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        eprintln!("  [{k}/{total}] {name} written");
    })
    .map_err(|e| e.to_string())?;
    let lines: Vec<(String, &sim::LineRecord)> = written
        .iter()
        .map(|w| (w.name.clone(), &w.record))
        .collect();
    println!("{}", summary::table(bench, &lines));
    println!(
        "wrote {} CSV files and lines.toml to {} in {:.2} s",
        written.len(),
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// One line of a report's headline figures.
pub fn print_report(label: &str, r: &Report) {
    println!(
        "{label:<16} rmse {:.4}  mae {:.4}  slope_err {:.4}  intercept {:+.4}  bias {:+.4} [{:+.3}, {:+.3}]  drift_p95 {:.4}  violations {:.2} %",
        r.rmse,
        r.mae,
        r.slope_error,
        r.intercept,
        r.bland_altman.mean,
        r.bland_altman.lo,
        r.bland_altman.hi,
        r.drift_overshoot_p95,
        100.0 * r.violation_rate
    );
}

/// The demo's folder: `out`, or a temporary one (removed when the guard drops).
pub fn folder(out: Option<PathBuf>) -> Result<(PathBuf, Option<tempfile::TempDir>), String> {
    match out {
        Some(d) => Ok((d, None)),
        None => {
            let tmp = tempfile::tempdir().map_err(|e| format!("temporary folder: {e}"))?;
            Ok((tmp.path().to_path_buf(), Some(tmp)))
        }
    }
}

/// Simulates the default benchmark into `dir/data`, trains and compares source-only and the
/// product's default, `--method auto` (the classical corrections and the PI-LongNet-CNN network
/// trained on top of the best of them), on T4 (edge preset, 8 % labels) and prints the
/// comparison and what auto ships. Returns the auto run folder.
pub fn float_part(dir: &Path, seed: u64) -> Result<PathBuf, String> {
    let mut bench = Benchmark::builtin();
    bench.seed = seed;
    let data = dir.join("data");
    simulate(&bench, &data)?;
    install_ctrl_c();
    let mut base = TrainSettings::for_preset(Preset::Edge, Method::PiLongnetCnn);
    base.seed = seed;
    base.grid_align = DEMO_GRID_ALIGN.to_vec();
    eprintln!(
        "training the edge preset S -> T4 with 8 % target labels, source-only and auto (lambda_a {:?}, lambda_p {:?})",
        base.grid_align, base.grid_physics
    );
    let methods = [Method::SourceOnly, Method::Auto];
    let cells = crate::compare::compare(
        &data,
        &["T4".to_string()],
        &methods,
        &base,
        dir,
        &|log, label| Box::new(TerminalProgress::new(log.to_path_buf(), label)),
    )
    .map_err(|e| e.to_string())?;
    println!();
    for c in &cells {
        print_report(&c.method, &c.report);
    }
    let run = dir.join("runs").join(format!("T4-{}", Method::Auto.name()));
    let shipped = crate::run::RunDir(run.clone())
        .load_finished()
        .map_err(|e| e.to_string())?
        .selection
        .map(|s| format!("{} ({})", s.chosen, s.reason));
    if let [so, auto] = cells.as_slice() {
        println!(
            "auto / source-only on T4: RMSE x{:.3}, slope error x{:.3}; auto ships {}",
            auto.report.rmse / so.report.rmse,
            auto.report.slope_error / so.report.slope_error.max(1e-12),
            shipped.unwrap_or_default()
        );
    }
    Ok(run)
}

/// Prints how long the demo took and where its files are.
pub fn finish(started: Instant, kept: bool, dir: &Path) {
    let whereabouts = if kept {
        format!("runs, reports and figures are in {}", dir.display())
    } else {
        "its temporary folder is removed now; pass --out DIR to keep runs, reports and figures"
            .to_string()
    };
    println!(
        "demo finished in {:.0} s ({whereabouts})",
        started.elapsed().as_secs_f64()
    );
}

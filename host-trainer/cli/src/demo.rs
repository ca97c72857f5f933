//! The end-to-end demo on built-in defaults: simulate the plant, train source-only and the
//! product's default (`--method auto`) on T4 (edge preset, 8 % labels), compare them, then
//! export the auto run's blob and inspect, verify and time it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use export::inspect::Inspection;
use export::latency::LatencyReport;
use export::verify::VerifyReport;
use export::{latency, verify};
use host_trainer::compare::Cell;
use host_trainer::model::Preset;
use host_trainer::run::RunDir;
use host_trainer::sim::Plant;
use host_trainer::train::{Method, TrainSettings};
use serde::Serialize;

use crate::data_cmd::{simulate, simulate_files};
use crate::edge::{ExportArgs, passed, shipped_network, write_blob};
use crate::error::{CliError, io};
use crate::output::Output;
use crate::run_cmd::{compare, print_report};

/// The demo tries one alignment weight (halving the grid) to stay inside its time budget on
/// a 2-core machine; `train` and `compare` search the full grid.
pub const DEMO_GRID_ALIGN: [f64; 1] = [0.1];

/// What the demo measured (`--json`).
#[derive(Serialize)]
struct DemoReport {
    /// Source-only and auto on T4's test part.
    cells: Vec<Cell>,
    /// What auto ships, and why.
    shipped: Option<String>,
    /// The blob of the auto run.
    blob: PathBuf,
    /// Its inspection.
    inspection: Inspection,
    /// Which network it carries (the run's or a student) and why.
    compression: Option<export::compress::Choice>,
    /// The integer engine against the float model.
    verify: VerifyReport,
    /// Float and integer timing.
    latency: LatencyReport,
    /// Wall time, seconds.
    seconds: f64,
    /// The folder with the runs, reports and figures, when kept (`--out`).
    kept: Option<PathBuf>,
}

/// The demo into `out` (default: a temporary folder, removed at the end) with `seed`.
pub fn demo(out: Option<PathBuf>, seed: u64, force: bool, output: Output) -> Result<(), CliError> {
    let started = Instant::now();
    let (dir, tmp) = match out {
        Some(d) => (d, None),
        None => {
            let t = tempfile::tempdir().map_err(io(std::env::temp_dir()))?;
            (t.path().to_path_buf(), Some(t))
        }
    };
    let kept = tmp.is_none();
    let (run, cells, shipped) = float_part(&dir, seed, force, output)?;
    let blob = dir.join("T4.blob");
    host_trainer::outputs::OutputFolder::claim_file(&blob, "demo", force)?;
    eprintln!("exporting {} to {}", run.display(), blob.display());
    let (inspection, built) = write_blob(&ExportArgs::default_for(&run, &blob))?;
    let verify = verify::verify(&run, &blob)?;
    let latency = latency::bench(&run, &blob)?;
    let report = DemoReport {
        cells,
        shipped,
        blob,
        inspection,
        compression: built.compression,
        verify,
        latency,
        seconds: started.elapsed().as_secs_f64(),
        kept: kept.then(|| dir.clone()),
    };
    output.emit(&report, || {
        let info = &report.inspection;
        let (network, ratio) = shipped_network(report.compression.as_ref(), info);
        println!(
            "\nblob {}: {} bytes ({:.1}x smaller than the run's f32 layers; network: {network}, {} MACs per step), receptive field {} samples",
            report.blob.display(),
            info.blob_bytes,
            ratio,
            info.macs_per_step,
            info.receptive_field
        );
        print!("{}", report.verify.text());
        print!("{}", report.latency.text());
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
    });
    passed(&report.verify)
}

/// Simulates the default plant into `dir/data`, trains and compares source-only and auto on
/// T4 and prints the comparison and what auto ships (not with `--json`). Returns the auto run
/// folder, the two cells and what auto ships.
fn float_part(
    dir: &Path,
    seed: u64,
    force: bool,
    output: Output,
) -> Result<(PathBuf, Vec<Cell>, Option<String>), CliError> {
    let mut plant = Plant::builtin();
    plant.seed = seed;
    let data = dir.join("data");
    if output.json {
        simulate_files(&plant, &data, force, None)?;
    } else {
        simulate(&plant, &data, force, None, output)?;
    }
    let mut base = TrainSettings::for_preset(Preset::Edge, Method::PiLongnetCnn);
    base.seed = seed;
    base.grid_align = DEMO_GRID_ALIGN.to_vec();
    eprintln!(
        "training the edge preset S -> T4 with 8 % target labels, source-only and auto (lambda_a {:?}, lambda_p {:?})",
        base.grid_align, base.grid_physics
    );
    let cells = compare(
        &data,
        &["T4".to_string()],
        &[Method::SourceOnly, Method::Auto],
        &base,
        dir,
    )?;
    let run = dir.join("runs").join(format!("T4-{}", Method::Auto.name()));
    let shipped = RunDir(run.clone())
        .load_finished()
        .map_err(host_trainer::pipeline::PipelineError::from)?
        .selection
        .map(|s| format!("{} ({})", s.chosen, s.reason));
    if output.json {
        return Ok((run, cells, shipped));
    }
    println!();
    for c in &cells {
        print_report(&c.method, &c.report);
    }
    if let [so, auto] = cells.as_slice() {
        println!(
            "auto / source-only on T4: RMSE x{:.3}, slope error x{:.3}; auto ships {}",
            auto.report.rmse / so.report.rmse,
            auto.report.slope_error / so.report.slope_error.max(1e-12),
            shipped.clone().unwrap_or_default()
        );
    }
    Ok((run, cells, shipped))
}

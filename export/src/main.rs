//! `export`: prune and quantize a trained run into a blob for the firmware core, inspect a
//! blob, check it against the run, and time it.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use export::blobs::{self, BuildRequest};
use export::{ExportError, bench, verify};

#[derive(Parser)]
#[command(
    name = "export",
    version,
    about = "Turn a trained run into an integer weight blob for the firmware core, and check it",
    long_about = "Turn a trained run (from `host-trainer train`) into a versioned, CRC-checked \
                  integer blob that the no_std firmware core loads in place, and check the blob \
                  against the float model.\n\n\
                  Typical use:\n  export build --run RUN --out model.blob\n  \
                  export inspect model.blob\n  export verify --run RUN --blob model.blob\n  \
                  export bench --run RUN --blob model.blob"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Prune, calibrate, quantize and write a blob (same inputs, same bytes).
    Build {
        /// Finished run folder.
        #[arg(long)]
        run: PathBuf,
        /// Blob file to write (written atomically).
        #[arg(long)]
        out: PathBuf,
        /// Share of each matrix's smallest weights set to zero, in [0, 1). Pruned matrices
        /// are stored as a bitmap plus the non-zero weights when that is smaller.
        #[arg(long, default_value_t = 0.0)]
        prune: f64,
        /// CSV with the target's columns to calibrate activation ranges on (default: the
        /// target's training part).
        #[arg(long)]
        calib: Option<PathBuf>,
        /// With --prune: training steps of the float model under the pruning masks before
        /// quantizing (the run's loss, labels and chosen weights; 0 prunes without them).
        #[arg(long, default_value_t = 100)]
        fine_tune: usize,
    },
    /// Print a blob's header, layer table, sizes, CRC and sparsity.
    Inspect {
        /// The blob.
        blob: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Compare the integer engine with the float model on the run's target test part, and
    /// measure the residual alarms. Exits with 1 when an accuracy bound is exceeded.
    Verify {
        /// Finished run folder.
        #[arg(long)]
        run: PathBuf,
        /// The blob built from it.
        #[arg(long)]
        blob: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Record an input stream of the run's target for the firmware (`input.bin`) and the host
    /// engine's output on it (`expected.txt`), for the bit-exactness check on the MCU.
    Record {
        /// Finished run folder.
        #[arg(long)]
        run: PathBuf,
        /// The blob built from it.
        #[arg(long)]
        blob: PathBuf,
        /// Samples to record (warm-up included).
        #[arg(long, default_value_t = 600)]
        rows: usize,
        /// Folder for input.bin and expected.txt.
        #[arg(long)]
        out: PathBuf,
    },
    /// The end-to-end demo on built-in defaults: simulate the benchmark, train source-only and
    /// the product's default, --method auto (edge preset, S -> T4, 8 % labels), compare them,
    /// then build the blob of the auto run (with what it ships), inspect, verify and bench it.
    Demo {
        /// Keep data, runs, figures and the blob here (default: a temporary folder, removed
        /// at the end).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Seed of every random draw.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Time an engine step against the float model's full-window forward, in one run.
    Bench {
        /// Finished run folder.
        #[arg(long)]
        run: PathBuf,
        /// The blob built from it.
        #[arg(long)]
        blob: PathBuf,
        /// Also time the run's weights with the far branches' dilations scaled x0.5, x1, x2,
        /// x4 (receptive fields of about 128 to 1024 samples).
        #[arg(long)]
        windows: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string_pretty(v).unwrap_or_default()
}

fn run(cli: Cli) -> Result<ExitCode, ExportError> {
    match cli.command {
        Command::Build {
            run,
            out,
            prune,
            calib,
            fine_tune,
        } => {
            eprintln!("export: building {} from {}", out.display(), run.display());
            let bytes = blobs::build(&BuildRequest {
                run,
                prune,
                calib,
                fine_tune,
            })?;
            host_trainer::atomic_file::write_atomic(&out, |w| std::io::Write::write_all(w, &bytes))
                .map_err(|e| ExportError::Io {
                    path: out.clone(),
                    message: e.to_string(),
                })?;
            let info = blobs::inspect_bytes(&bytes).map_err(|error| ExportError::Blob {
                path: out.clone(),
                error,
            })?;
            println!(
                "wrote {} ({} bytes, {:.1}x smaller than f32, {:.1} % zero weights)",
                out.display(),
                info.blob_bytes,
                info.f32_dense_bytes as f64 / info.blob_bytes as f64,
                100.0 * info.sparsity
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Inspect { blob, json: j } => {
            let info = blobs::inspect(&blob)?;
            if j {
                println!("{}", json(&info));
            } else {
                print!("{}", info.table());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Verify { run, blob, json: j } => {
            let r = verify::verify(&run, &blob)?;
            if j {
                println!("{}", json(&r));
            } else {
                print!("{}", r.text());
            }
            Ok(if r.passed {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Command::Record {
            run,
            blob,
            rows,
            out,
        } => {
            let n = export::record::record(&run, &blob, rows, &out)?;
            println!("recorded {n} samples into {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Demo { out, seed } => {
            let started = std::time::Instant::now();
            let (dir, tmp) = host_trainer::demo::folder(out).map_err(ExportError::BadArgument)?;
            let run =
                host_trainer::demo::float_part(&dir, seed).map_err(ExportError::BadArgument)?;
            let blob = dir.join("T4.blob");
            eprintln!("exporting {} to {}", run.display(), blob.display());
            let bytes = blobs::build(&BuildRequest {
                run: run.clone(),
                prune: 0.0,
                calib: None,
                fine_tune: 0,
            })?;
            std::fs::write(&blob, &bytes).map_err(|e| ExportError::Io {
                path: blob.clone(),
                message: e.to_string(),
            })?;
            let info = blobs::inspect(&blob)?;
            println!(
                "\nblob {}: {} bytes ({:.1}x smaller than the f32 layers), receptive field {} samples",
                blob.display(),
                info.blob_bytes,
                info.f32_dense_bytes as f64 / info.blob_bytes as f64,
                info.receptive_field
            );
            let v = verify::verify(&run, &blob)?;
            print!("{}", v.text());
            let b = bench::bench(&run, &blob)?;
            print!("{}", b.text());
            host_trainer::demo::finish(started, tmp.is_none(), &dir);
            Ok(if v.passed {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Command::Bench {
            run,
            blob,
            windows,
            json: j,
        } => {
            let r = bench::bench(&run, &blob)?;
            let w = if windows {
                bench::windows(&run)?
            } else {
                Vec::new()
            };
            if j {
                let mut v = serde_json::to_value(&r).unwrap_or_default();
                if windows {
                    v["windows"] = serde_json::to_value(&w).unwrap_or_default();
                }
                println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
            } else {
                print!("{}", r.text());
                for row in &w {
                    println!(
                        "  window {:>5}: int step {:>8.1} us, float full-window {:>9.1} us",
                        row.window,
                        row.int_step_ns_median / 1e3,
                        row.float_window_ns_median / 1e3
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("export: error: {e}");
            ExitCode::from(2)
        }
    }
}

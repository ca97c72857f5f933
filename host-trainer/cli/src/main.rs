//! `calib`: the product's command line. Every command is a thin layer over the libraries
//! (`host-trainer` for data, training and runs; `export` for blobs): it parses, calls one
//! library function, and prints a table or `--json`. Exit codes: 0 ok, 1 a check failed,
//! 2 bad usage or input, 130 interrupted.

mod args;
mod backends;
mod data_cmd;
mod demo;
mod edge;
mod error;
mod fleet_child;
mod fleet_cmd;
mod fleet_html;
mod fleet_k8s;
mod fleet_pilot;
mod fleet_report;
mod fleet_slurm;
mod output;
mod reanchor;
mod run_cmd;
mod study;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use host_trainer::model::Preset;

use crate::args::{Overwrite, TrainArgs};
use crate::error::CliError;
use crate::output::Output;

/// Physics-informed calibration transfer for industrial sensors: check data, train a
/// correction from a well-calibrated source to a target sensor, evaluate it against the
/// classical corrections, apply it to new files, and export it to the integer engine.
#[derive(Parser)]
#[command(
    name = "calib",
    version,
    long_about = "Physics-informed calibration transfer for industrial sensors.\n\n\
                  Typical use on your own files:\n  \
                  calib check target.csv --schema schema.toml\n  \
                  calib train --source source.csv --target target.csv --schema schema.toml --out run\n  \
                  calib evaluate --run run\n  \
                  calib predict --run run --csv new.csv --out corrected.csv\n  \
                  calib export --run run --out model.blob\n  \
                  calib verify --run run --blob model.blob\n\n\
                  Exit codes: 0 ok, 1 a check failed (verify's bounds), 2 bad usage or input, \
                  130 interrupted (training resumes with --resume)."
)]
struct Cli {
    /// Print the command's report as one JSON document on stdout (progress stays on stderr).
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the plant (source S, targets T1..T5) into CSV files.
    ///
    /// Writes DIR/<line>.csv for every line and DIR/lines.toml with the exact parameters
    /// used, so the run can be reproduced with `--lines DIR/lines.toml`.
    Simulate(data_cmd::SimulateArgs),
    /// Read a CSV file the way training will, and report what is in it (or what is wrong).
    Check {
        /// The CSV file.
        csv: PathBuf,
        /// Column-role schema (TOML); default: the simulator's column names.
        #[arg(long)]
        schema: Option<PathBuf>,
    },
    /// Train a calibration-transfer model from a source line to a target line.
    ///
    /// Writes RUN/ (model, normalisation, device correction vector, residual statistics, log).
    /// Ctrl-C saves a checkpoint; `train --resume RUN` continues from it.
    Train(run_cmd::TrainCmd),
    /// Source-only against PI-LongNet-CNN on several targets of a simulated plant.
    ///
    /// Trains both methods per target (runs in OUT/runs/, resumable: a finished run is not
    /// retrained), evaluates each on its test part and writes OUT/compare.json and
    /// OUT/compare.md. Labels: 8 % of the referenced training rows unless a label flag is given.
    Compare {
        /// Folder of a simulated plant (S.csv, T1.csv, ...).
        #[arg(long)]
        data: PathBuf,
        /// Targets to compare on.
        #[arg(long, value_delimiter = ',', default_value = "T1,T2,T3,T4,T5")]
        targets: Vec<String>,
        #[command(flatten)]
        train: TrainArgs,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// The paper's study: every method, baseline and ablation on every target, and the sweeps.
    ///
    /// Main table (12 methods x targets x seeds, 8 % random-stratified labels), label
    /// efficiency (2/6/8/24 %), label policies, the donor/target transfer matrix, test-time
    /// noise, synchronisation and thermal shifts, the int engine's accuracy and alarm delay, and
    /// latency against window. Writes OUT/results.json, OUT/results.md and OUT/figures/*.png.
    /// Resumable: run the same command again after Ctrl-C or a crash; a finished cell is never
    /// recomputed. Default: 3 seeds, about 30 minutes on 2 cores; --quick: 1 seed, short
    /// training, under 10 minutes.
    Study {
        /// Folder of a simulated plant (S.csv, T1.csv, ...; see `simulate`).
        #[arg(long, required_unless_present = "redraw")]
        data: Option<PathBuf>,
        /// Only redraw OUT/figures and rewrite OUT/results.md from OUT/results.json (a
        /// finished study; nothing is trained).
        #[arg(long)]
        redraw: bool,
        /// Output folder (created; an existing study there is resumed).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        args: study::StudyArgs,
    },
    /// Score a finished run on its target's test part; writes report.json.
    Evaluate {
        /// The run folder.
        #[arg(long)]
        run: PathBuf,
        /// Where report.json goes (default RUN/eval).
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        overwrite: Overwrite,
    },
    /// Apply a finished run to a new CSV: one output row per input row with the calibrated
    /// value, its prediction interval, a confidence and alarms.
    ///
    /// Columns: the input's time column(s) as given, time (ISO 8601 UTC or seconds), value,
    /// lower, upper, confidence (ok, warming_up, missing_input, bad_input), alarms (gap, out_of_range:<channel>).
    /// Streams the file in blocks (bounded memory, any length); the output is written whole
    /// or not at all.
    Predict(run_cmd::PredictArgs),
    /// Measure training throughput of each compute backend on a preset's default batch.
    Backends {
        /// Model size.
        #[arg(long, value_enum, default_value = "edge")]
        preset: Preset,
        /// Timed steps per backend (after 3 untimed ones).
        #[arg(long, default_value_t = 20)]
        steps: usize,
    },
    /// Prune, calibrate, quantize and write a run's integer blob (same inputs, same bytes).
    Export(edge::ExportArgs),
    /// Calibrate a fleet of target units against one source: plan, source phase, units (a
    /// local pool, a Slurm array), report.
    ///
    /// Typical use: calib fleet plan --source S.csv --targets 'units/*.csv' --out FLEET;
    /// calib fleet run --fleet FLEET --jobs 2 (or calib fleet slurm --fleet FLEET --submit);
    /// calib fleet report --fleet FLEET.
    Fleet {
        #[command(subcommand)]
        cmd: fleet_cmd::FleetCmd,
        #[command(flatten)]
        overwrite: Overwrite,
    },
    /// Print a blob's header, accepted input ranges, layer table, sizes, CRC and sparsity.
    Inspect {
        /// The blob.
        blob: PathBuf,
        /// The run the blob was exported from: names the input channels (the blob does not
        /// carry their names); a run other than the blob's is refused.
        #[arg(long)]
        run: Option<PathBuf>,
    },
    /// Compare the integer engine with the float model on the run's target test part, and
    /// measure the residual alarms. Exits with 1 when an accuracy bound is exceeded.
    Verify {
        /// Finished run folder.
        #[arg(long)]
        run: PathBuf,
        /// The blob exported from it.
        #[arg(long)]
        blob: PathBuf,
        /// Another recording of the run's target line (its columns and schema) to count false
        /// alarms on, which the thresholds were not fitted on; give it more than once.
        #[arg(long = "stream")]
        streams: Vec<PathBuf>,
        /// Size of the injected step whose detection is reported (`injected`), in the
        /// reading's own units (default: 0.6 spreads of the reading, printed beside it).
        #[arg(long, allow_negative_numbers = true)]
        step: Option<f32>,
    },
    /// Record an input stream of the run's target for the firmware (`input.bin`) and the host
    /// engine's output on it (`expected.txt`), for the bit-exactness check on the MCU.
    Record {
        /// Finished run folder.
        #[arg(long)]
        run: PathBuf,
        /// The blob exported from it.
        #[arg(long)]
        blob: PathBuf,
        /// Samples to record (warm-up included).
        #[arg(long, default_value_t = 600)]
        rows: usize,
        /// Folder for input.bin and expected.txt.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        overwrite: Overwrite,
    },
    /// Time an engine step against the float model's full-window forward, in one run.
    Latency {
        /// Finished run folder.
        #[arg(long)]
        run: PathBuf,
        /// The blob exported from it.
        #[arg(long)]
        blob: PathBuf,
        /// Also time the run's weights with the far branches' dilations scaled x0.5, x1, x2,
        /// x4 (receptive fields of about 128 to 1024 samples).
        #[arg(long)]
        windows: bool,
    },
    /// The end-to-end demo on built-in defaults: simulate the plant, train source-only and
    /// the product's default, --method auto (edge preset, S -> T4, 8 % labels), compare them,
    /// then export the auto run's blob and inspect, verify and time it.
    Demo {
        /// Keep data, runs, figures and the blob here (default: a temporary folder, removed
        /// at the end).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Seed of every random draw.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        overwrite: Overwrite,
    },
}

/// clap's own refusal (an unknown option, a missing value), or `--help` / `--version`: printed
/// as clap prints it, and with `--json` also as one JSON document on stdout like every other
/// failure (exit 2).
fn usage_error(e: &clap::Error) -> ExitCode {
    use clap::error::ErrorKind;
    let informational = matches!(
        e.kind(),
        ErrorKind::DisplayHelp
            | ErrorKind::DisplayVersion
            | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    );
    let json = std::env::args().any(|a| a == "--json");
    if json && !informational {
        let _ = e.print();
        let message = e.render().to_string();
        println!(
            "{}",
            serde_json::json!({
                "error": {"kind": "usage", "message": message.trim(), "exit_code": 2}
            })
        );
        return ExitCode::from(2);
    }
    e.exit()
}

fn run(cli: Cli) -> Result<(), CliError> {
    let output = Output { json: cli.json };
    match cli.command {
        Command::Simulate(args) => {
            let (plant, units) = args.plant_and_units()?;
            data_cmd::simulate(
                &plant,
                &args.out,
                args.overwrite.force,
                units.as_deref(),
                output,
            )
        }
        Command::Check { csv, schema } => data_cmd::check(&csv, schema.as_deref(), output),
        Command::Train(cmd) => run_cmd::train(&cmd, output).map(|_| ()),
        Command::Fleet { cmd, overwrite } => fleet_cmd::fleet(&cmd, overwrite.force, output),
        Command::Compare {
            data,
            targets,
            train,
            out,
        } => run_cmd::compare_cmd(&data, &targets, &train, &out, output),
        Command::Evaluate {
            run,
            out,
            overwrite,
        } => run_cmd::evaluate(&run, out, overwrite.force, output),
        Command::Predict(args) => run_cmd::predict(&args, output),
        Command::Export(args) => edge::export_cmd(&args, output),
        Command::Inspect { blob, run } => edge::inspect(&blob, run.as_deref(), output),
        Command::Verify {
            run,
            blob,
            streams,
            step,
        } => edge::verify_cmd(&run, &blob, (&streams, step), output),
        Command::Record {
            run,
            blob,
            rows,
            out,
            overwrite,
        } => edge::record(&run, &blob, rows, &out, overwrite.force, output),
        Command::Latency { run, blob, windows } => edge::latency_cmd(&run, &blob, windows, output),
        Command::Study {
            data,
            redraw,
            out,
            args,
        } => study::study(data.as_deref().filter(|_| !redraw), &out, args, output),
        Command::Backends { preset, steps } => backends::backends(preset, steps, output),
        Command::Demo {
            out,
            seed,
            overwrite,
        } => demo::demo(out, seed, overwrite.force, output),
    }
}

/// burn's CPU kernels allocate and free buffers of megabytes on every training step; the
/// system allocator hands those back to the kernel and takes page faults for them on the next
/// step (a tenth of an export's time), mimalloc keeps them. Results are the same bytes.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return usage_error(&e),
    };
    let json = cli.json;
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            // With --json the failure is also one JSON document on stdout, for the script
            // that reads it.
            if json {
                println!("{}", e.json());
            }
            e.exit_code()
        }
    }
}

//! `host-trainer`: simulate the benchmark, check data files, and (as the project grows)
//! train, evaluate and benchmark calibration-transfer models.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use host_trainer::data::{Schema, Split, SplitFractions, read_series};
use host_trainer::sim::{self, Benchmark};
use host_trainer::summary;

/// Physics-informed calibration transfer for industrial sensors: host-side tools.
#[derive(Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the benchmark (source S, targets T1..T5) into CSV files.
    ///
    /// Writes DIR/<line>.csv for every line and DIR/lines.toml with the exact parameters
    /// used, so the run can be reproduced with `--lines DIR/lines.toml`.
    Simulate {
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Seed of every random draw (overrides the seed in --lines).
        #[arg(long)]
        seed: Option<u64>,
        /// Length of source lines, hours (default 72, or the value in --lines).
        #[arg(long)]
        source_hours: Option<f64>,
        /// Length of target lines, hours (default 24, or the value in --lines).
        #[arg(long)]
        target_hours: Option<f64>,
        /// Benchmark description (TOML); default: the built-in S, T1..T5.
        #[arg(long)]
        lines: Option<PathBuf>,
    },
    /// Read a CSV file the way training will, and report what is in it (or what is wrong).
    Check {
        /// The CSV file.
        csv: PathBuf,
        /// Column-role schema (TOML); default: the simulator's column names.
        #[arg(long)]
        schema: Option<PathBuf>,
    },
    /// End-to-end demo on built-in defaults: simulate the benchmark and summarise each line.
    Demo {
        /// Keep the simulated files here (default: a temporary folder, removed at the end).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Seed of every random draw.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

fn simulate(bench: &Benchmark, out: &std::path::Path) -> Result<(), String> {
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

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Simulate {
            out,
            seed,
            source_hours,
            target_hours,
            lines,
        } => {
            let mut bench = match lines {
                Some(path) => Benchmark::from_file(&path).map_err(|e| e.to_string())?,
                None => Benchmark::builtin(),
            };
            if let Some(s) = seed {
                bench.seed = s;
            }
            if let Some(h) = source_hours {
                bench.source_hours = h;
            }
            if let Some(h) = target_hours {
                bench.target_hours = h;
            }
            simulate(&bench, &out)
        }
        Command::Check { csv, schema } => {
            let schema = match schema {
                Some(p) => Schema::from_file(&p).map_err(|e| e.to_string())?,
                None => Schema::simulator(),
            };
            let s = read_series(&csv, &schema).map_err(|e| e.to_string())?;
            let labelled = s.reference.iter().filter(|r| r.is_some()).count();
            let split = Split::chronological(s.len(), &SplitFractions::default());
            println!(
                "{}: {} rows, dt {} s, {} gap-free segment(s)",
                csv.display(),
                s.len(),
                s.dt_s,
                s.segments.len()
            );
            println!("input channels: {}", s.channel_names.join(", "));
            println!("reference: {labelled} of {} rows labelled", s.len());
            println!(
                "split (rows): train {:?}, validation {:?}, test {:?}",
                split.train, split.validation, split.test
            );
            println!(
                "strata ({}):",
                if s.strata_derived {
                    "derived from the operating variables"
                } else {
                    "from the regime column"
                }
            );
            for (code, name) in s.strata.names.iter().enumerate() {
                let n = s
                    .strata
                    .codes
                    .iter()
                    .filter(|&&c| usize::from(c) == code)
                    .count();
                println!("  {name:<20} {n:>8} rows");
            }
            Ok(())
        }
        Command::Demo { out, seed } => {
            let mut bench = Benchmark::builtin();
            bench.seed = seed;
            let tmp;
            let dir = match out {
                Some(d) => d,
                None => {
                    tmp = tempfile::tempdir().map_err(|e| format!("temporary folder: {e}"))?;
                    tmp.path().to_path_buf()
                }
            };
            simulate(&bench, &dir)
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

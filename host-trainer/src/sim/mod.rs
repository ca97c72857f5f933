//! The plant simulator (docs/design.md 3): six virtual production lines, source S and
//! targets T1..T5, doing the same nominal sensing task with different sensors.
//!
//! A run is fully determined by the seed and the [`Plant`] parameters; each line draws
//! from its own random stream (keyed by its name), so adding or editing one line does not
//! change the others.

pub mod fleet;
pub mod line;
pub mod params;
pub mod schedule;
pub mod summary;

use std::io::Write;
use std::path::{Path, PathBuf};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use line::LineRecord;
pub use params::{LineParams, Plant, ProcessParams, Role, SplitFractions};

use crate::files::write_atomic;

/// The header of every simulated CSV file.
pub const CSV_HEADER: &str =
    "time_s,raw,temp_body,load_cmd,line_speed,vibration,temp_ambient,reference,regime";

/// Errors of the simulator and of its parameter files.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The parameter file is not valid TOML for a benchmark.
    #[error("{path}: not a valid benchmark description: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The TOML parser's message, with line and column.
        message: String,
    },
    /// A parameter has a value the simulator cannot use.
    #[error("parameter {field} {reason}")]
    InvalidParameter {
        /// Dotted path of the field, e.g. `line[4] (T4).lag_s`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A line is too short to hold every regime in every split part.
    #[error(
        "line {line} has {samples} samples; at least {needed} are needed so that every split part holds all five regimes (raise its hours)"
    )]
    LineTooShort {
        /// The line.
        line: String,
        /// Samples it would have.
        samples: usize,
        /// Samples it needs.
        needed: usize,
    },
}

/// Stable 64-bit FNV-1a hash of a line name, used as its random stream id.
fn stream_of(name: &str) -> u64 {
    crate::files::fnv1a(crate::files::FNV_START, name.as_bytes())
}

/// Simulates one line of `bench`.
pub fn simulate_line(bench: &Plant, line: &LineParams) -> LineRecord {
    let mut rng = ChaCha8Rng::seed_from_u64(bench.seed);
    rng.set_stream(stream_of(&line.name));
    let regimes = schedule::schedule(bench, line, &mut rng);
    line::simulate_line(bench, line, regimes, &mut rng)
}

/// Writes one line as CSV with the [`CSV_HEADER`] columns.
pub fn write_line_csv(path: &Path, rec: &LineRecord) -> Result<(), SimError> {
    write_atomic(path, |w| {
        writeln!(w, "{CSV_HEADER}")?;
        for k in 0..rec.len() {
            writeln!(
                w,
                "{},{:.5},{:.4},{:.4},{:.3},{:.4},{:.4},{:.5},{}",
                rec.time_s[k],
                rec.raw[k],
                rec.temp_body[k],
                rec.load_cmd[k],
                rec.line_speed[k],
                rec.vibration[k],
                rec.temp_ambient[k],
                rec.reference[k],
                rec.regime[k].name()
            )?;
        }
        Ok(())
    })
    .map_err(|source| SimError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Summary of one written line, for the CLI's table.
#[derive(Clone, Debug)]
pub struct WrittenLine {
    /// Line name.
    pub name: String,
    /// Where its CSV went.
    pub path: PathBuf,
    /// The simulated data.
    pub record: LineRecord,
}

/// The plant description [`simulate_into`] writes beside the lines.
pub const LINES_FILE: &str = "lines.toml";

/// Simulates every line of `bench` into `dir` (`<name>.csv` each, plus `lines.toml` with the
/// exact parameters). Lines are simulated in parallel on the available cores; each file is
/// written atomically. `progress` is called with each line's name when it is done.
pub fn simulate_into(
    bench: &Plant,
    dir: &Path,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Vec<WrittenLine>, SimError> {
    bench.validate()?;
    std::fs::create_dir_all(dir).map_err(|source| SimError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs: Vec<&LineParams> = bench.lines.iter().collect();
    let mut results: Vec<Option<Result<WrittenLine, SimError>>> =
        (0..jobs.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        let chunk = jobs.len().div_ceil(threads);
        for (lines, slots) in jobs.chunks(chunk).zip(results.chunks_mut(chunk)) {
            scope.spawn(move || {
                for (line, slot) in lines.iter().zip(slots.iter_mut()) {
                    let record = simulate_line(bench, line);
                    let path = dir.join(format!("{}.csv", line.name));
                    *slot = Some(write_line_csv(&path, &record).map(|()| WrittenLine {
                        name: line.name.clone(),
                        path,
                        record,
                    }));
                    progress(&line.name);
                }
            });
        }
    });
    let written = results
        .into_iter()
        .map(|r| r.expect("every line was simulated"))
        .collect::<Result<Vec<_>, _>>()?;
    let toml_path = dir.join(LINES_FILE);
    let text = format!(
        "# Exact parameters of this simulated plant: `calib simulate --lines lines.toml` reproduces it.\n{}",
        bench.to_toml_string()
    );
    write_atomic(&toml_path, |w| w.write_all(text.as_bytes())).map_err(|source| SimError::Io {
        path: toml_path.clone(),
        source,
    })?;
    Ok(written)
}

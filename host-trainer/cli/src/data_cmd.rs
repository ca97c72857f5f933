//! `simulate` and `check`: making data and reading it the way training will.

use std::path::{Path, PathBuf};
use std::time::Instant;

use host_trainer::data::profile::{ColumnProfile, profile, references_in_one_stratum};
use host_trainer::data::{Split, SplitFractions, read_series};
use host_trainer::pipeline;
use host_trainer::sim::fleet::DrawnUnit;
use host_trainer::sim::{self, Plant};
use serde::Serialize;

use crate::args::schema_or_simulator;
use crate::error::CliError;
use crate::output::Output;

/// `simulate`'s options.
#[derive(clap::Args)]
pub struct SimulateArgs {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub overwrite: crate::args::Overwrite,
    /// Seed of every random draw (overrides the seed in --lines).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Length of source lines, hours (default 72, or the value in --lines).
    #[arg(long)]
    pub source_hours: Option<f64>,
    /// Length of target lines, hours (default 24, or the value in --lines).
    #[arg(long)]
    pub target_hours: Option<f64>,
    /// Plant description (TOML); default: the built-in S, T1..T5.
    #[arg(long)]
    pub lines: Option<PathBuf>,
    /// A fleet of N target units instead of the plant's targets: each unit's sensor drawn,
    /// seeded, around one of them (gain, offset, lags, hysteresis, noise, thermal and drift
    /// coefficients, maintenance interval), written as DIR/U000.csv ... with DIR/units.json
    /// holding every unit's drawn parameters; the source line is the plant's.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..=100_000))]
    pub fleet: Option<u32>,
}

impl SimulateArgs {
    /// The plant these options describe: `--lines` or the built-in one, with the seed and the
    /// hours given.
    pub fn plant(&self) -> Result<Plant, CliError> {
        let mut plant = match &self.lines {
            Some(path) => Plant::from_file(path)?,
            None => Plant::builtin(),
        };
        if let Some(s) = self.seed {
            plant.seed = s;
        }
        if let Some(h) = self.source_hours {
            plant.source_hours = h;
        }
        if let Some(h) = self.target_hours {
            plant.target_hours = h;
        }
        Ok(plant)
    }

    /// The plant, or with `--fleet` the plant with its targets replaced by the drawn units,
    /// and the draws.
    pub fn plant_and_units(&self) -> Result<(Plant, Option<Vec<DrawnUnit>>), CliError> {
        let plant = self.plant()?;
        let Some(n) = self.fleet else {
            return Ok((plant, None));
        };
        let (fleet, units) = host_trainer::sim::fleet::fleet_plant(&plant, n as usize, plant.seed)
            .ok_or_else(|| {
                CliError::Usage(
                    "--fleet draws units around the plant's target lines; --lines has none".into(),
                )
            })?;
        Ok((fleet, Some(units)))
    }
}

/// Where `simulate --fleet` writes the drawn units.
pub const UNITS_FILE: &str = "units.json";

/// What `simulate` wrote.
#[derive(Serialize)]
pub struct Simulated {
    folder: PathBuf,
    seed: u64,
    lines: Vec<PathBuf>,
    seconds: f64,
}

/// Simulates `plant` into `out`, printing progress and the lines' summary.
pub fn simulate(
    plant: &Plant,
    out: &Path,
    force: bool,
    units: Option<&[DrawnUnit]>,
    output: Output,
) -> Result<(), CliError> {
    let (report, written) = simulate_files(plant, out, force, units)?;
    output.emit(&report, || {
        let lines: Vec<(String, &sim::LineRecord)> = written
            .iter()
            .map(|w| (w.name.clone(), &w.record))
            .collect();
        println!("{}", host_trainer::sim::summary::table(plant, &lines));
        println!(
            "wrote {} CSV files and lines.toml{} to {} in {:.2} s",
            written.len(),
            if units.is_some() {
                " and units.json"
            } else {
                ""
            },
            out.display(),
            report.seconds
        );
    });
    Ok(())
}

/// Writes the plant's lines into `out` (progress on stderr, nothing on stdout), and a fleet's
/// drawn `units` as `units.json`; returns what was written.
pub fn simulate_files(
    plant: &Plant,
    out: &Path,
    force: bool,
    units: Option<&[DrawnUnit]>,
) -> Result<(Simulated, Vec<sim::WrittenLine>), CliError> {
    plant.validate()?;
    let mut folder = host_trainer::outputs::OutputFolder::claim(out, "simulate", force)?;
    folder.file(host_trainer::sim::LINES_FILE)?;
    if let Some(units) = units {
        let path = folder.file(UNITS_FILE)?;
        host_trainer::run::write_json(&path, &units).map_err(pipeline::PipelineError::from)?;
    }
    for line in &plant.lines {
        folder.file(&format!("{}.csv", line.name))?;
    }
    let started = Instant::now();
    let total = plant.lines.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    eprintln!(
        "simulating {total} lines into {} (seed {})",
        out.display(),
        plant.seed
    );
    let written = sim::simulate_into(plant, out, &|name| {
        let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        eprintln!("  [{k}/{total}] {name} written");
    })?;
    let report = Simulated {
        folder: out.to_path_buf(),
        seed: plant.seed,
        lines: written.iter().map(|w| w.path.clone()).collect(),
        seconds: started.elapsed().as_secs_f64(),
    };
    Ok((report, written))
}

/// What `check` found in a file.
#[derive(Serialize)]
struct Checked {
    file: PathBuf,
    rows: usize,
    dt_s: f64,
    segments: usize,
    rows_left_out: usize,
    channels: Vec<String>,
    referenced: usize,
    split_rows: [usize; 3],
    referenced_per_part: [usize; 3],
    strata_derived: bool,
    strata: Vec<(String, usize)>,
    warnings: Vec<String>,
    /// Robust statistics per column (median, robust sd, range, outliers, stuck).
    columns: Vec<ColumnProfile>,
}

/// Reads `csv` with `schema` (default: the simulator's) and reports what is in it.
pub fn check(csv: &Path, schema: Option<&Path>, output: Output) -> Result<(), CliError> {
    let schema = schema_or_simulator(schema)?;
    let s = read_series(csv, &schema)?;
    let split = Split::chronological(s.len(), &SplitFractions::default());
    let (_, referenced) = pipeline::referenced_rows(&s);
    let strata = s
        .strata
        .names
        .iter()
        .enumerate()
        .map(|(code, name)| {
            let n = s
                .strata
                .codes
                .iter()
                .filter(|&&c| usize::from(c) == code)
                .count();
            (name.clone(), n)
        })
        .collect();
    let columns = profile(&s);
    let c = Checked {
        file: csv.to_path_buf(),
        rows: s.len(),
        dt_s: s.dt_s,
        segments: s.segments.len(),
        rows_left_out: s.rows_without_inputs,
        channels: s.channel_names.clone(),
        referenced: s.reference.iter().filter(|r| r.is_some()).count(),
        split_rows: [&split.train, &split.validation, &split.test].map(|p| p.len()),
        referenced_per_part: referenced,
        strata_derived: s.strata_derived,
        strata,
        warnings: host_trainer::run::few_reference_warnings(referenced)
            .into_iter()
            .map(|w| format!("as a target, {w}"))
            .chain(crate::args::channels_over_capacity(s.channel_names.len()))
            .chain(columns.iter().filter_map(ColumnProfile::warning))
            .chain(references_in_one_stratum(&s).map(|stratum| {
                format!("every reference is in the stratum \"{stratum}\": the model is trained and validated on that operating regime only; take references in the others")
            }))
            .collect(),
        columns,
    };
    for w in &c.warnings {
        eprintln!("warning: {w}");
    }
    output.emit(&c, || {
        println!(
            "{}: {} rows, dt {} s, {} gap-free segment(s)",
            csv.display(),
            c.rows,
            c.dt_s,
            c.segments
        );
        if c.rows_left_out > 0 {
            println!(
                "rows left out: {} (a missing input cell; each makes a gap)",
                c.rows_left_out
            );
        }
        println!("input channels: {}", c.channels.join(", "));
        println!(
            "  {:<16} {:>8} {:>12} {:>10} {:>12} {:>12} {:>8}",
            "column", "values", "median", "robust sd", "min", "max", "outliers"
        );
        for p in &c.columns {
            println!(
                "  {:<16} {:>8} {:>12.4} {:>10.4} {:>12.4} {:>12.4} {:>8}{}",
                p.name,
                p.values,
                p.median,
                p.robust_sd,
                p.range[0],
                p.range[1],
                p.outliers,
                if p.stuck { "  STUCK" } else { "" }
            );
        }
        println!("reference: {} of {} rows referenced", c.referenced, c.rows);
        println!(
            "split (rows): train {:?}, validation {:?}, test {:?}",
            split.train, split.validation, split.test
        );
        let [tr, va, te] = c.referenced_per_part;
        println!("referenced rows: train {tr}, validation {va}, test {te}");
        println!(
            "strata ({}):",
            if c.strata_derived {
                "derived from the operating variables"
            } else {
                "from the regime column"
            }
        );
        for (name, n) in &c.strata {
            println!("  {name:<20} {n:>8} rows");
        }
    });
    Ok(())
}

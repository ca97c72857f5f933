//! `predict`: a finished run applied to a new CSV, streamed in bounded memory. The file needs
//! the run's input columns and time; a reference column is read when present, not required.
//!
//! The file is read row by row ([`CsvRows`]) in blocks; each block carries the end of the
//! previous one as context (at least a receptive field, aligned to the model's dilation
//! period so that the attention pattern is the one a whole-file pass would use), so a value
//! does not depend on where a block starts. Every input row gets exactly one output row:
//!
//! `<time column(s) as given>, time, value, lower, upper, confidence, alarms`
//!
//! - `value` what the run ships (see `select`), `lower`/`upper` its split-conformal interval;
//! - `confidence`: `ok`; `warming_up` (less history since the file start or a gap than the
//!   model's window: a value, computed from the history there is); `missing_input` (no value);
//!   `bad_input` (no value: an input cell is not a usable number, as the engine refuses such
//!   a reading; counted and the first few named in the summary, the file goes on);
//!   `bad_time` (no value: the time does not come after the previous row's, as the engine
//!   refuses such a reading; an earlier time restarts the history as the engine restarts,
//!   the next row warming up; counted and named with the bad inputs);
//! - `alarms` (`|`-separated): `gap` (first row after a gap), `out_of_range:<channel>` (that
//!   input more than [`OUT_OF_RANGE_Z`] robust scales of the source's training part from its
//!   median; one entry per such channel).
//!
//! With reference points ([`Reanchoring`]: `predict --references`), each point is matched to
//! the valued row nearest its time (within half a sampling interval) and refits the output
//! correction after that row, as `Engine::reference` does on the device: later values,
//! bounds included, are corrected by it.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::data::series::segments_at;
use crate::data::{Categorical, CsvRows, NormStats, Row, Schema, Series, TimeFault};
use crate::pipeline::{Loaded, PipelineError, shipped_values};
use crate::train::batch::Prepared;

/// Inputs further than this many source scales from the source centre (`NormStats`) raise
/// `out_of_range`.
pub const OUT_OF_RANGE_Z: f32 = 6.0;

/// `out_of_range:<channel>` for every input of `x` further than [`OUT_OF_RANGE_Z`] source
/// scales from the source centre.
fn out_of_range<'n>(x: &'n [f32], norm: &'n NormStats) -> impl Iterator<Item = String> + 'n {
    x.iter()
        .zip(norm.center.iter().zip(&norm.scale))
        .zip(&norm.channels)
        .filter(|((v, (m, s)), _)| ((*v - *m) / *s).abs() > OUT_OF_RANGE_Z)
        .map(|(_, name)| format!("out_of_range:{name}"))
}

/// A correction of the shipped value that reference points refit, and the factor on the
/// interval's width they adapt (`calib` gives the device's own integer one, so that host and
/// device re-anchor and adapt alike).
pub trait Reanchor {
    /// The corrected value.
    fn apply(&self, value: f64) -> f64;
    /// The interval around corrected `value` for the run's half-width `half`.
    fn bounds(&self, value: f64, half: f64) -> (f64, f64);
    /// A reference measurement `reference` for a row whose uncorrected value is `value` and
    /// whose `interval` is (half-width, nominal miss rate): scores the interval,
    /// then refits the correction.
    fn add(&mut self, value: f64, reference: f64, interval: (f64, f64));
    /// The correction now: (gain, offset, width factor).
    fn current(&self) -> (f64, f64, f64);
}

/// Reference points and the correction they refit, for [`predict_file`].
pub struct Reanchoring<'a> {
    /// The file the points come from (for messages).
    pub path: &'a Path,
    /// The points, in time order.
    pub points: &'a [crate::data::ReferencePoint],
    /// The correction.
    pub correction: &'a mut dyn Reanchor,
    /// Points matched so far.
    used: usize,
}

impl<'a> Reanchoring<'a> {
    /// Points from `path` refitting `correction`.
    pub fn new(
        path: &'a Path,
        points: &'a [crate::data::ReferencePoint],
        correction: &'a mut dyn Reanchor,
    ) -> Self {
        Reanchoring {
            path,
            points,
            correction,
            used: 0,
        }
    }

    /// The next unused point if it belongs to the row at `time_s` (within `dt_s / 2`); a
    /// point that no row can take any more is an error.
    fn take(&mut self, time_s: f64, dt_s: f64) -> Result<Option<f64>, PredictError> {
        let Some(p) = self.points.get(self.used) else {
            return Ok(None);
        };
        if p.time_s < time_s - dt_s / 2.0 {
            return Err(PredictError::ReferenceUnmatched {
                path: self.path.to_path_buf(),
                time_s: p.time_s,
            });
        }
        if p.time_s <= time_s + dt_s / 2.0 {
            self.used += 1;
            return Ok(Some(p.value));
        }
        Ok(None)
    }
}

/// Rows per block by default.
pub const BLOCK_ROWS: usize = 65_536;

/// How to predict.
#[derive(Clone, Debug)]
pub struct PredictOptions {
    /// Nominal coverage of the interval, in (0, 1).
    pub coverage: f64,
    /// Rows read per block (memory is proportional to it).
    pub block_rows: usize,
    /// Append the input channels and the reference, as read, to every row.
    pub keep_columns: bool,
}

impl Default for PredictOptions {
    fn default() -> Self {
        PredictOptions {
            coverage: 0.9,
            block_rows: BLOCK_ROWS,
            keep_columns: false,
        }
    }
}

/// What `predict` wrote.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct PredictSummary {
    /// Output rows (= input rows).
    pub rows: usize,
    /// Rows with a value.
    pub valued: usize,
    /// Rows flagged `warming_up`.
    pub warming_up: usize,
    /// Rows with any alarm.
    pub alarmed: usize,
    /// Rows whose value was clamped to a limit of the schema's `[quantity]`.
    pub clamped: usize,
    /// Reference points used (`--references`).
    pub references_used: usize,
    /// The output correction after the last of them: (gain, offset, the interval's width
    /// factor); None without references.
    pub recalibration: Option<(f64, f64, f64)>,
    /// Rows whose input cell is not a usable number (no value, `bad_input`) or whose time
    /// does not come after the previous row's (no value, `bad_time`).
    pub bad_inputs: usize,
    /// The first [`FIRST_BAD_INPUTS`] of them, each naming its row, column and cell.
    pub first_bad_inputs: Vec<String>,
}

/// Bad input cells `predict` names one by one; the rest are counted.
pub const FIRST_BAD_INPUTS: usize = 5;

/// Errors of `predict` beyond those of the data and the run.
#[derive(Debug, thiserror::Error)]
pub enum PredictError {
    /// Data or run problem.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// Coverage outside (0, 1).
    #[error("--coverage {0} is outside (0, 1): give e.g. 0.9 for a 90 % interval")]
    Coverage(f64),
    /// The new file does not have the run's input channels.
    #[error("{path} has input channels [{found}] but the run was trained on [{expected}]")]
    Channels {
        /// The file.
        path: PathBuf,
        /// Its channels.
        found: String,
        /// The run's.
        expected: String,
    },
    /// The output could not be written.
    #[error(transparent)]
    Write(#[from] crate::files::FileError),
    /// `--out` names the input file.
    #[error("{0} is the input file: choose another --out")]
    OutputIsInput(PathBuf),
    /// A reference point has no row with a value within half a sampling interval.
    #[error(
        "{path}: the reference at time {time_s} s matches no row of the input with a value (within half a sampling interval): give the time of the reading it was taken with"
    )]
    ReferenceUnmatched {
        /// The references file.
        path: PathBuf,
        /// The point's time, seconds.
        time_s: f64,
    },
}

/// One block's rows: the carried context first, then the new rows with their values.
struct Block {
    rows: Vec<Row>,
    /// Rows of `rows` that are carried context (already written).
    carried: usize,
}

/// Formats a time for the `time` column: ISO 8601 UTC for datetimes, else seconds.
fn time_cell(t: f64, datetime: bool) -> String {
    if !datetime {
        return format!("{t}");
    }
    let micros = (t * 1e6).round() as i64;
    chrono::DateTime::from_timestamp_micros(micros).map_or(format!("{t}"), |d| {
        d.to_rfc3339_opts(chrono::SecondsFormat::AutoSi, true)
    })
}

/// Applies the loaded run to `csv` (read with `schema`) and writes `out` atomically,
/// re-anchored from reference points when `reanchor` is given.
pub fn predict_file(
    run: &Loaded,
    csv: &Path,
    schema: &Schema,
    out: &Path,
    options: &PredictOptions,
    mut reanchor: Option<Reanchoring<'_>>,
    progress: &dyn Fn(usize),
) -> Result<PredictSummary, PredictError> {
    if !(options.coverage > 0.0 && options.coverage < 1.0) {
        return Err(PredictError::Coverage(options.coverage));
    }
    let channels = schema.input_channels();
    if channels.len() != run.norm.channels.len() {
        return Err(PredictError::Channels {
            path: csv.to_path_buf(),
            found: channels.join(", "),
            expected: run.norm.channels.join(", "),
        });
    }
    let mut rows = CsvRows::open_unreferenced(csv, schema)
        .map_err(PipelineError::from)?
        .skip_bad_inputs()
        .keep_cells(options.keep_columns);
    let time_header: String = schema.columns.time.names().join(" ");
    let per_stratum = schema.columns.regime.is_some();
    let quantity = if schema.quantity == Default::default() {
        &run.info.target.schema.quantity
    } else {
        &schema.quantity
    };
    let mut summary = PredictSummary::default();
    let mut failure: Option<PredictError> = None;
    let written = crate::files::write_atomic(out, |w| {
        let mut header = csv::WriterBuilder::new()
            .delimiter(schema.format.delimiter_byte())
            .from_writer(Vec::new());
        let mut names = vec![
            time_header.as_str(),
            "time",
            "value",
            "lower",
            "upper",
            "confidence",
            "alarms",
        ];
        if options.keep_columns {
            names.extend(channels.iter().map(String::as_str));
            names.push(schema.columns.reference.as_str());
        }
        header.write_record(names).map_err(std::io::Error::other)?;
        w.write_all(&header.into_inner().map_err(std::io::Error::other)?)?;
        let mut block = Block {
            rows: Vec::new(),
            carried: 0,
        };
        loop {
            let next = match rows.next_row() {
                Ok(r) => r,
                Err(e) => {
                    failure = Some(PipelineError::from(e).into());
                    return Err(std::io::Error::other("stopped"));
                }
            };
            let end = next.is_none();
            if let Some(r) = next {
                block.rows.push(r);
            }
            if block.rows.len() - block.carried >= options.block_rows
                || (end && block.rows.len() > block.carried)
            {
                let datetime = rows.time_is_datetime();
                let written = write_block(
                    run,
                    block,
                    w,
                    &Shape {
                        options,
                        per_stratum,
                        datetime,
                        format: &schema.format,
                        quantity,
                    },
                    reanchor.as_mut(),
                    &mut summary,
                );
                block = match written {
                    Ok(b) => b,
                    Err(BlockError::Io(e)) => return Err(e),
                    Err(BlockError::Predict(e)) => {
                        failure = Some(e);
                        return Err(std::io::Error::other("stopped"));
                    }
                };
                progress(summary.rows);
            }
            if end {
                break;
            }
        }
        if let Some(r) = &reanchor {
            // A point after the last row.
            if let Some(p) = r.points.get(r.used) {
                failure = Some(PredictError::ReferenceUnmatched {
                    path: r.path.to_path_buf(),
                    time_s: p.time_s,
                });
                return Err(std::io::Error::other("stopped"));
            }
            summary.references_used = r.used;
            summary.recalibration = Some(r.correction.current());
        }
        Ok(())
    });
    if let Some(e) = failure {
        return Err(e);
    }
    written.map_err(crate::files::FileError::io(out))?;
    Ok(summary)
}

/// Why a block was not written.
enum BlockError {
    Io(std::io::Error),
    Predict(PredictError),
}

impl From<std::io::Error> for BlockError {
    fn from(e: std::io::Error) -> Self {
        BlockError::Io(e)
    }
}

/// The valid rows (inputs present) of `block` and the series they form (with strata when
/// the file has them).
fn block_series(run: &Loaded, block: &Block, per_stratum: bool) -> (Vec<usize>, Series) {
    let dt = run.info.model.dt_s;
    // The valid rows (inputs present) form the block's series.
    let valid: Vec<usize> = (0..block.rows.len())
        .filter(|&i| block.rows[i].inputs.is_some())
        .collect();
    let time_s: Vec<f64> = valid.iter().map(|&i| block.rows[i].time_s).collect();
    let c = run.norm.channels.len();
    let mut inputs = vec![Vec::with_capacity(valid.len()); c];
    for &i in &valid {
        for (ch, v) in inputs.iter_mut().zip(block.rows[i].inputs.iter().flatten()) {
            ch.push(*v);
        }
    }
    let regimes: Vec<String> = valid
        .iter()
        .map(|&i| block.rows[i].regime.clone().unwrap_or_default())
        .collect();
    let mut names: Vec<String> = regimes.clone();
    names.sort();
    names.dedup();
    let codes = regimes
        .iter()
        .map(|r| names.iter().position(|n| n == r).unwrap_or(0) as u16)
        .collect();
    // A clock that went back restarts the engine: the next valid row begins a segment, as
    // does a gap.
    let mut restarts = vec![false; valid.len()];
    for k in 1..valid.len() {
        restarts[k] = block.rows[valid[k - 1] + 1..valid[k]]
            .iter()
            .any(|r| r.time_fault == Some(TimeFault::Backwards));
    }
    let segments = segments_at(&time_s, dt)
        .into_iter()
        .flat_map(|seg| {
            let mut cuts: Vec<usize> = seg.clone().skip(1).filter(|&i| restarts[i]).collect();
            cuts.insert(0, seg.start);
            cuts.push(seg.end);
            cuts.windows(2).map(|w| w[0]..w[1]).collect::<Vec<_>>()
        })
        .collect();
    let series = Series {
        source: PathBuf::new(),
        dt_s: dt,
        channel_names: run.norm.channels.clone(),
        reference: vec![None; time_s.len()],
        strata: Categorical { names, codes },
        strata_derived: !per_stratum,
        device: None,
        segments,
        rows_without_inputs: 0,
        inputs,
        time_s,
    };
    (valid, series)
}

/// What the rows of one input file are written with.
#[derive(Clone, Copy)]
struct Shape<'o> {
    options: &'o PredictOptions,
    /// The file names strata (a regime column): intervals per stratum.
    per_stratum: bool,
    /// The file's time is a datetime: the `time` column in ISO 8601.
    datetime: bool,
    /// The input's separator and decimal mark, which the output keeps (numbers, and a
    /// `time` in seconds, with its mark).
    format: &'o crate::data::schema::Format,
    /// The limits values and bounds are clamped to (the given schema's, else the run's).
    quantity: &'o crate::data::schema::Quantity,
}

impl Shape<'_> {
    /// A number written with a point, in the input's decimal mark.
    fn decimal_mark(&self, text: String) -> String {
        if self.format.decimal == "," {
            text.replace('.', ",")
        } else {
            text
        }
    }

    /// `v` with six decimals and the input's decimal mark.
    fn number(&self, v: f64) -> String {
        self.decimal_mark(format!("{v:.6}"))
    }

    /// The `time` column: ISO 8601 for a datetime, else seconds in the input's decimal mark.
    fn time(&self, t: f64) -> String {
        if self.datetime {
            time_cell(t, true)
        } else {
            self.decimal_mark(time_cell(t, false))
        }
    }
}

/// The output record of a row without a value (a missing or unusable input), counted in
/// `summary`.
fn unvalued(row: &Row, time: String, summary: &mut PredictSummary) -> [String; 7] {
    if let Some(why) = &row.bad_input {
        summary.bad_inputs += 1;
        if summary.first_bad_inputs.len() < FIRST_BAD_INPUTS {
            summary.first_bad_inputs.push(why.clone());
        }
    }
    let confidence = match (row.time_fault, &row.bad_input) {
        (Some(_), _) => "bad_time",
        (None, Some(_)) => "bad_input",
        (None, None) => "missing_input",
    };
    [
        row.time_text.clone(),
        time,
        String::new(),
        String::new(),
        String::new(),
        confidence.into(),
        String::new(),
    ]
}

/// The input channels' and the reference's cells of `row` as the file wrote them
/// (`predict --keep-columns`: a missing-value sentinel or an unusable cell stays as it was);
/// none without the option.
fn kept(row: &Row, shape: &Shape<'_>) -> Vec<String> {
    if !shape.options.keep_columns {
        return Vec::new();
    }
    row.cells.clone()
}

/// Predicts and writes the new rows of `block` as `shape` says; returns the next block with
/// its context.
fn write_block(
    run: &Loaded,
    block: Block,
    w: &mut impl Write,
    shape: &Shape<'_>,
    mut reanchor: Option<&mut Reanchoring<'_>>,
    summary: &mut PredictSummary,
) -> Result<Block, BlockError> {
    let info = &run.info;
    let dt = info.model.dt_s;
    let Shape {
        options,
        per_stratum,
        ..
    } = *shape;
    let (valid, series) = block_series(run, &block, per_stratum);
    let segments = series.segments.clone();
    // Valid rows that are carried context are not predicted again.
    let first_new = valid.partition_point(|&i| i < block.carried);
    let prep = Prepared::new(&info.target.name, &series, &run.norm, &info.strata);
    let (values, _) = shipped_values(
        run.trained(),
        &run.selection.shipped,
        (&series, &prep),
        first_new..series.len(),
        crate::pipeline::Sensitivity::Skip,
    );
    let rf = info.model.receptive_field();
    let seg_of = series.segment_starts();
    let mut writer = csv::WriterBuilder::new()
        .delimiter(shape.format.delimiter_byte())
        .from_writer(Vec::new());
    let mut k = first_new;
    for row in &block.rows[block.carried..] {
        let time = shape.time(row.time_s);
        let record: [String; 7] = match &row.inputs {
            None => unvalued(row, time, summary),
            Some(x) => {
                let v = values[k - first_new];
                let history = k - seg_of[k] + 1;
                let stratum = if per_stratum {
                    row.regime.as_deref().unwrap_or("")
                } else {
                    ""
                };
                let h = run.selection.interval.half_width(stratum, options.coverage);
                let mut alarms: Vec<String> = Vec::new();
                if seg_of[k] == k && k > 0 {
                    alarms.push("gap".into());
                }
                alarms.extend(out_of_range(x, &run.norm));
                let warming = history < rf;
                // Corrected by the reference points before this row; a point taken with
                // this row's reading refits the correction for the rows after it.
                let (value, lower, upper) = match reanchor.as_deref_mut() {
                    Some(r) => {
                        let c = &*r.correction;
                        let value = c.apply(v);
                        let (lower, upper) = c.bounds(value, h);
                        if let Some(reference) =
                            r.take(row.time_s, dt).map_err(BlockError::Predict)?
                        {
                            r.correction.add(v, reference, (h, 1.0 - options.coverage));
                        }
                        (value, lower, upper)
                    }
                    None => (v, v - h, v + h),
                };
                // A value past a physical limit is clamped to it and flagged.
                let q = shape.quantity;
                let (value, clamped) = q.clamp(value);
                let (lower, upper) = (q.clamp(lower).0, q.clamp(upper).0);
                if let Some(limit) = clamped {
                    alarms.push(format!("clamped:{limit}"));
                    summary.clamped += 1;
                }
                summary.valued += 1;
                summary.warming_up += usize::from(warming);
                summary.alarmed += usize::from(!alarms.is_empty());
                k += 1;
                [
                    row.time_text.clone(),
                    time,
                    shape.number(value),
                    shape.number(lower.min(upper)),
                    shape.number(upper.max(lower)),
                    if warming { "warming_up" } else { "ok" }.into(),
                    alarms.join("|"),
                ]
            }
        };
        let mut record: Vec<String> = record.into();
        record.extend(kept(row, shape));
        writer
            .write_record(&record)
            .map_err(std::io::Error::other)?;
        summary.rows += 1;
    }
    w.write_all(&writer.into_inner().map_err(std::io::Error::other)?)?;
    // Carry the end of the last segment: at least a receptive field, starting at a multiple
    // of the dilation period of the segment's own sample index.
    let period = info.model.dilation_period().max(1);
    let carry_from = match segments.last() {
        Some(last) => {
            let len = last.len();
            let j0 = len.saturating_sub(rf.saturating_sub(1)) / period * period;
            valid[last.start + j0]
        }
        None => block.rows.len(),
    };
    let rows: Vec<Row> = block.rows[carry_from..].to_vec();
    Ok(Block {
        carried: rows.len(),
        rows,
    })
}

/// Peak resident memory of this process so far (Linux `VmHWM`), bytes; None elsewhere.
pub fn peak_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Loads the run, checks the output path and predicts.
pub fn predict_cli(
    dir: &crate::run::RunDir,
    csv: &Path,
    schema: Option<&Schema>,
    out: &Path,
    options: &PredictOptions,
    reanchor: Option<Reanchoring<'_>>,
) -> Result<PredictSummary, PredictError> {
    let run = crate::pipeline::load_run(dir)?;
    let schema = schema
        .cloned()
        .unwrap_or_else(|| run.info.target.schema.clone());
    if std::fs::canonicalize(out).ok() == std::fs::canonicalize(csv).ok() && out.exists() {
        return Err(PredictError::OutputIsInput(out.to_path_buf()));
    }
    let started = std::time::Instant::now();
    predict_file(&run, csv, &schema, out, options, reanchor, &|n| {
        eprintln!(
            "  {n} rows predicted ({:.1} s)",
            started.elapsed().as_secs_f64()
        )
    })
}

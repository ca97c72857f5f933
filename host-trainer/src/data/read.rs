//! Reading a CSV file through a [`Schema`] into a [`Series`].
//!
//! The reader is strict on purpose: a commissioning engineer would rather be told that row
//! 18,204 has `n/a` in `body_temp` than get a calibration fitted to a silently dropped row.

use std::path::Path;

use super::DataError;
use super::schema::{Format, Schema};
use super::series::{Categorical, Series, sampling};
use super::strata::derive_strata;
use super::time::{TimeForm, parse_formatted, parse_time};
use crate::regime::Regime;

/// One data row as read: a missing input cell leaves `inputs` empty (the row is then a gap).
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// 1-based line number of the file (header = 1).
    pub line: u64,
    /// The time cell(s) as written (joined with a space).
    pub time_text: String,
    /// Time, seconds.
    pub time_s: f64,
    /// Input channels in schema order; None when one of them is missing.
    pub inputs: Option<Vec<f32>>,
    /// Reference value; None when the cell is empty or missing.
    pub reference: Option<f32>,
    /// Regime cell, when the schema names a regime column.
    pub regime: Option<String>,
    /// Device cell, when the schema names a device column.
    pub device: Option<String>,
    /// Why the inputs are None though present, when [`CsvRows::skip_bad_inputs`] let a
    /// non-numeric or non-finite input cell through (the message names row, column, cell).
    pub bad_input: Option<String>,
    /// A time that does not come after the previous row's, when [`CsvRows::skip_bad_inputs`]
    /// let the row through as the engine does (no value; `bad_input` says why).
    pub time_fault: Option<TimeFault>,
    /// The input channels' cells and the reference's, as written (schema order, the
    /// reference last, empty where the file has none), when [`CsvRows::keep_cells`] asked
    /// for them; else empty.
    pub cells: Vec<String>,
}

/// A row's time that does not increase, as the engine tells them apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeFault {
    /// The previous row's time again: the engine refuses the reading and goes on.
    Repeated,
    /// Earlier than the previous row's (a reset clock, a swapped row): the engine refuses the
    /// reading and restarts, so the next reading begins a new segment whatever its time.
    Backwards,
}

/// A CSV file read row by row through a schema, in bounded memory (used whole by
/// [`read_series`], streamed by `predict`).
pub struct CsvRows {
    path: std::path::PathBuf,
    reader: csv::Reader<LineLimit<std::io::BufReader<std::fs::File>>>,
    header: csv::StringRecord,
    format: Format,
    time_cols: Vec<usize>,
    time_format: Option<String>,
    input_cols: Vec<usize>,
    /// None when the file has no reference column and the caller allowed that.
    reference_col: Option<usize>,
    regime_col: Option<usize>,
    device_col: Option<usize>,
    form: Option<TimeForm>,
    /// The previous row's time, seconds.
    previous: Option<f64>,
    /// The previous row's time as written (a buffer reused row by row), for messages.
    previous_text: String,
    record: csv::StringRecord,
    /// A non-numeric or non-finite input cell, or a time that does not increase, makes the
    /// row's inputs None (reported in [`Row::bad_input`], [`Row::time_fault`]) instead of an
    /// error: `predict`'s reading, as the engine's.
    skip_bad_inputs: bool,
    /// Every row carries its input and reference cells as written ([`Row::cells`]).
    keep_cells: bool,
}

/// What a header that holds one field with another separator in it says about the file.
fn separator_hint(header: &csv::StringRecord, format: &Format) -> String {
    let first = header.get(0).unwrap_or("");
    if header.len() > 1 {
        return String::new();
    }
    [(";", ";"), ("\t", "\\t"), (",", ","), ("|", "|")]
        .into_iter()
        .find(|(sep, _)| *sep != format.delimiter && first.contains(sep))
        .map_or(String::new(), |(_, shown)| {
            format!(
                " (the header looks \"{shown}\"-separated: set [format] delimiter = \"{shown}\" in the schema)"
            )
        })
}

impl CsvRows {
    /// Opens `path` and resolves every column the schema names (a mismatch is reported
    /// before any row is read).
    pub fn open(path: &Path, schema: &Schema) -> Result<CsvRows, DataError> {
        CsvRows::open_with(path, schema, false)
    }

    /// As [`CsvRows::open`], but a file without the reference column reads as unlabelled
    /// (new data to correct has no reference).
    pub fn open_unreferenced(path: &Path, schema: &Schema) -> Result<CsvRows, DataError> {
        CsvRows::open_with(path, schema, true)
    }

    fn open_with(
        path: &Path,
        schema: &Schema,
        reference_optional: bool,
    ) -> Result<CsvRows, DataError> {
        let io = |source| DataError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file = std::fs::File::open(path).map_err(io)?;
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .delimiter(schema.format.delimiter_byte())
            .trim(csv::Trim::All)
            .from_reader(LineLimit::new(std::io::BufReader::with_capacity(
                1 << 20,
                file,
            )));
        let header = reader.headers().map_err(|e| csv_error(path, e))?.clone();
        if header.is_empty() || header.iter().all(str::is_empty) {
            return Err(DataError::Empty {
                path: path.to_path_buf(),
            });
        }
        let column = |role: &str, name: &str| -> Result<usize, DataError> {
            if header.iter().filter(|h| *h == name).count() > 1 {
                return Err(DataError::DuplicateColumn {
                    path: path.to_path_buf(),
                    column: name.to_string(),
                    role: role.to_string(),
                });
            }
            header
                .iter()
                .position(|h| h == name)
                .ok_or_else(|| DataError::MissingColumn {
                    path: path.to_path_buf(),
                    column: name.to_string(),
                    role: role.to_string(),
                    present: header.iter().collect::<Vec<_>>().join(", "),
                    hint: separator_hint(&header, &schema.format),
                })
        };
        let c = &schema.columns;
        let no_reference = reference_optional && !header.iter().any(|h| h == c.reference);
        for (role, name) in schema.roles() {
            if !(no_reference && role == "reference") {
                column(&role, name)?;
            }
        }
        let optional = |role: &str, name: &Option<String>| {
            name.as_deref().map(|n| column(role, n)).transpose()
        };
        Ok(CsvRows {
            path: path.to_path_buf(),
            time_cols: c
                .time
                .names()
                .iter()
                .map(|n| column("time", n))
                .collect::<Result<_, _>>()?,
            time_format: c.time_format.clone(),
            input_cols: schema
                .input_channels()
                .iter()
                .map(|n| column("input", n))
                .collect::<Result<_, _>>()?,
            reference_col: if no_reference {
                None
            } else {
                Some(column("reference", &c.reference)?)
            },
            regime_col: optional("regime", &c.regime)?,
            device_col: optional("device", &c.device)?,
            format: schema.format.clone(),
            form: None,
            previous: None,
            previous_text: String::new(),
            header,
            reader,
            record: csv::StringRecord::new(),
            skip_bad_inputs: false,
            keep_cells: false,
        })
    }

    /// From now on a non-numeric or non-finite input cell does not stop the file: the row
    /// reads with no inputs and says why in [`Row::bad_input`] (what `predict` does: the
    /// engine refuses such a reading too, and bridges it).
    pub fn skip_bad_inputs(mut self) -> Self {
        self.skip_bad_inputs = true;
        self
    }

    /// With `keep`, every row carries its input and reference cells as written
    /// ([`Row::cells`]), for `predict --keep-columns`.
    pub fn keep_cells(mut self, keep: bool) -> Self {
        self.keep_cells = keep;
        self
    }

    /// The file's header.
    pub fn header(&self) -> &csv::StringRecord {
        &self.header
    }

    /// True when the time column holds datetimes (not plain seconds).
    pub fn time_is_datetime(&self) -> bool {
        self.time_format.is_some() || self.form == Some(TimeForm::Iso8601)
    }

    /// Cell `v` (of column `col`, on file line `line`) as a finite number, with the schema's
    /// decimal separator.
    fn number(&self, v: &str, line: u64, col: usize) -> Result<f32, DataError> {
        let column = || self.header.get(col).unwrap_or("").to_string();
        let text = if self.format.decimal == "," {
            std::borrow::Cow::Owned(v.replace(',', "."))
        } else {
            std::borrow::Cow::Borrowed(v)
        };
        let Ok(x) = text.parse::<f64>() else {
            return Err(DataError::NotNumeric {
                path: self.path.to_path_buf(),
                row: line,
                column: column(),
                value: shown(v),
            });
        };
        let x32 = x as f32;
        if x32.is_finite() {
            Ok(x32)
        } else {
            Err(DataError::NotFinite {
                path: self.path.to_path_buf(),
                row: line,
                column: column(),
                value: shown(v),
            })
        }
    }

    /// The time `time_text` (of the columns `time_name`, on file line `line`) in seconds,
    /// and the form it was written in.
    fn time_of(
        &self,
        time_text: &str,
        time_name: &str,
        line: u64,
    ) -> Result<(f64, TimeForm), DataError> {
        let parsed = match &self.time_format {
            Some(f) => parse_formatted(time_text, f).map(|t| (t, TimeForm::Iso8601)),
            None => parse_time(time_text, self.form),
        };
        parsed.ok_or_else(|| DataError::BadTime {
            path: self.path.to_path_buf(),
            row: line,
            column: time_name.to_string(),
            value: shown(time_text),
            expected: match (&self.time_format, self.form) {
                (Some(f), _) => format!("the schema's time_format \"{f}\""),
                (None, Some(form)) => form.expected().to_string(),
                (None, None) => {
                    "seconds or an ISO 8601 date / datetime (or set time_format in the schema)"
                        .to_string()
                }
            },
        })
    }

    /// A time `time_s` (written `time_text` in the columns `time_name`, on file line `line`)
    /// that does not come after the previous row's: an error, or with
    /// [`CsvRows::skip_bad_inputs`] the fault and its message.
    fn time_fault(
        &self,
        time_s: f64,
        time_text: &str,
        time_name: String,
        line: u64,
    ) -> Result<Option<(TimeFault, String)>, DataError> {
        let Some(prev) = self.previous.filter(|&prev| time_s <= prev) else {
            return Ok(None);
        };
        let e = DataError::TimeNotIncreasing {
            path: self.path.to_path_buf(),
            row: line,
            column: time_name,
            previous: shown(&self.previous_text),
            value: shown(time_text),
        };
        if !self.skip_bad_inputs {
            return Err(e);
        }
        let fault = if time_s == prev {
            TimeFault::Repeated
        } else {
            TimeFault::Backwards
        };
        Ok(Some((fault, e.to_string())))
    }

    /// The previous time after a row at `time_s` (`time_text`) with `fault`: that row's time;
    /// unchanged after a repeated one; none after an earlier one, as the engine restarts (the
    /// next row starts afresh).
    fn advance(&mut self, time_s: f64, time_text: &str, fault: Option<TimeFault>) {
        match fault {
            None => {
                self.previous = Some(time_s);
                self.previous_text.clear();
                self.previous_text.push_str(time_text);
            }
            Some(TimeFault::Repeated) => {}
            Some(TimeFault::Backwards) => self.previous = None,
        }
    }

    /// The next row, or None at the end of the file.
    pub fn next_row(&mut self) -> Result<Option<Row>, DataError> {
        if !self
            .reader
            .read_record(&mut self.record)
            .map_err(|e| csv_error(&self.path, e))?
        {
            return Ok(None);
        }
        let record = &self.record;
        let line = record.position().map_or(0, |p| p.line());
        let path = &self.path;
        let cell = |col: usize| record.get(col).unwrap_or("");
        let name_of = |col: usize| self.header.get(col).unwrap_or("").to_string();
        let present = |col: usize| -> Option<&str> {
            let v = cell(col);
            (!v.is_empty() && !self.format.is_missing(v)).then_some(v)
        };
        let required = |col: usize| -> Result<&str, DataError> {
            present(col).ok_or_else(|| DataError::EmptyCell {
                path: path.to_path_buf(),
                row: line,
                column: name_of(col),
                value: shown(cell(col)),
            })
        };
        let number = |col: usize, v: &str| self.number(v, line, col);

        let parts: Vec<&str> = self
            .time_cols
            .iter()
            .map(|&c| {
                let v = cell(c);
                if v.trim().is_empty() {
                    return Err(DataError::EmptyTime {
                        path: path.to_path_buf(),
                        row: line,
                        column: name_of(c),
                    });
                }
                required(c)
            })
            .collect::<Result<_, _>>()?;
        let time_text = parts.join(" ");
        let time_name = self
            .time_cols
            .iter()
            .map(|&c| name_of(c))
            .collect::<Vec<_>>()
            .join(" + ");
        let (time_s, form) = self.time_of(&time_text, &time_name, line)?;
        let time_fault = self.time_fault(time_s, &time_text, time_name, line)?;
        let mut inputs = Some(Vec::with_capacity(self.input_cols.len()));
        let mut bad_input = None;
        for &col in &self.input_cols {
            match present(col) {
                Some(v) => match number(col, v) {
                    Ok(x) => {
                        if let Some(values) = inputs.as_mut() {
                            values.push(x);
                        }
                    }
                    // Corrected data has no value where a reading is unusable, as the
                    // engine refuses (and bridges) one: the row is reported, not fatal.
                    Err(e) if self.skip_bad_inputs => {
                        inputs = None;
                        bad_input.get_or_insert_with(|| e.to_string());
                    }
                    Err(e) => return Err(e),
                },
                None if self.format.is_missing(cell(col)) => inputs = None,
                None => {
                    required(col)?;
                }
            }
        }
        let reference = self
            .reference_col
            .and_then(|col| present(col).map(|v| number(col, v)))
            .transpose()?;
        let regime = self
            .regime_col
            .map(required)
            .transpose()?
            .map(str::to_string);
        let device = self
            .device_col
            .map(required)
            .transpose()?
            .map(str::to_string);
        let cells = if self.keep_cells {
            let reference = self.reference_col.map_or("", cell);
            let inputs = self.input_cols.iter().map(|&c| cell(c));
            inputs.chain([reference]).map(str::to_string).collect()
        } else {
            Vec::new()
        };
        self.form = Some(form);
        if let Some((_, why)) = &time_fault {
            // No value, as the engine refuses the reading.
            inputs = None;
            bad_input = Some(why.clone());
        }
        self.advance(time_s, &time_text, time_fault.as_ref().map(|(f, _)| *f));
        Ok(Some(Row {
            line,
            time_text,
            time_s,
            inputs,
            reference,
            regime,
            device,
            bad_input,
            time_fault: time_fault.map(|(fault, _)| fault),
            cells,
        }))
    }
}

/// The longest cell an error message repeats; a longer one is cut, its length said.
const SHOWN_CELL_CHARS: usize = 60;

/// A cell as an error message shows it: whole when short, cut with its length when long.
fn shown(cell: &str) -> String {
    if cell.chars().count() <= SHOWN_CELL_CHARS {
        cell.to_string()
    } else {
        let head: String = cell.chars().take(SHOWN_CELL_CHARS).collect();
        format!("{head}... ({} bytes)", cell.len())
    }
}

/// The longest line a data file may have, bytes: far beyond any row of sensor readings, and
/// what bounds the memory one row can take (a file without line breaks, such as a device or a
/// binary, stops here instead of filling memory).
pub const MAX_LINE_BYTES: usize = 1 << 20;

/// A reader that fails once a line grows past [`MAX_LINE_BYTES`].
pub struct LineLimit<R> {
    inner: R,
    line: usize,
    lines: u64,
}

impl<R> LineLimit<R> {
    fn new(inner: R) -> Self {
        LineLimit {
            inner,
            line: 0,
            lines: 1,
        }
    }
}

/// The marker of [`LineLimit`]'s error, recognised when it comes back through the CSV reader.
#[derive(Debug)]
struct LineTooLong(u64);

impl std::fmt::Display for LineTooLong {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "line {} is longer than {MAX_LINE_BYTES} bytes", self.0)
    }
}

impl std::error::Error for LineTooLong {}

impl<R: std::io::Read> std::io::Read for LineLimit<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        for &b in &buf[..n] {
            if b == b'\n' {
                self.line = 0;
                self.lines += 1;
            } else {
                self.line += 1;
                if self.line > MAX_LINE_BYTES {
                    return Err(std::io::Error::other(LineTooLong(self.lines)));
                }
            }
        }
        Ok(n)
    }
}

fn csv_error(path: &Path, e: csv::Error) -> DataError {
    let row = e.position().map_or(0, |p| p.line());
    let message = e.to_string();
    match e.into_kind() {
        csv::ErrorKind::Io(source) => match source
            .get_ref()
            .and_then(|e| e.downcast_ref::<LineTooLong>())
        {
            Some(LineTooLong(line)) => DataError::LineTooLong {
                path: path.to_path_buf(),
                row: *line,
                limit: MAX_LINE_BYTES,
            },
            None => DataError::Io {
                path: path.to_path_buf(),
                source,
            },
        },
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => DataError::Csv {
            path: path.to_path_buf(),
            row,
            message: format!(
                "{len} fields where the header has {expected_len} (a blank, whitespace-only or cut line? every row needs the header's columns)"
            ),
        },
        _ => DataError::Csv {
            path: path.to_path_buf(),
            row,
            message,
        },
    }
}

/// Most unusable rows a refusal names (all of them are counted).
pub const SHOWN_BAD_ROWS: usize = 10;

/// Reads `path` with `schema`. Rows with a missing input cell are left out (the time step
/// over them is a gap) and counted in [`Series::rows_without_inputs`]. An unusable row (a
/// cell or a time that does not parse, a time that does not increase) refuses the file, but
/// only after every row was read: one such row is refused as itself, several as
/// [`DataError::ManyBadRows`] with their count and the first [`SHOWN_BAD_ROWS`].
pub fn read_series(path: &Path, schema: &Schema) -> Result<Series, DataError> {
    let mut rows = CsvRows::open(path, schema)?;
    let channel_names = schema.input_channels();
    let mut time_s = Vec::new();
    let mut inputs: Vec<Vec<f32>> = vec![Vec::new(); channel_names.len()];
    let mut reference = Vec::new();
    let mut regimes = CategoricalBuilder::default();
    let mut devices = CategoricalBuilder::default();
    let mut rows_without_inputs = 0;
    let (mut bad, mut bad_rows) = (Vec::new(), 0);
    loop {
        let row = match rows.next_row() {
            Ok(Some(row)) => row,
            Ok(None) => break,
            Err(e) if e.is_row_problem() => {
                bad_rows += 1;
                if bad.len() < SHOWN_BAD_ROWS {
                    bad.push(e);
                }
                continue;
            }
            Err(e) => return Err(e),
        };
        let Some(values) = row.inputs else {
            rows_without_inputs += 1;
            continue;
        };
        time_s.push(row.time_s);
        for (column, v) in inputs.iter_mut().zip(values) {
            column.push(v);
        }
        reference.push(row.reference);
        if let Some(r) = &row.regime {
            regimes.push(r);
        }
        if let Some(d) = &row.device {
            devices.push(d);
        }
    }
    if bad_rows == 1 {
        return Err(bad.remove(0));
    }
    if bad_rows > 1 {
        return Err(DataError::ManyBadRows {
            path: path.to_path_buf(),
            count: bad_rows,
            first: bad,
        });
    }
    if time_s.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    if time_s.len() < 2 {
        return Err(DataError::OneRow {
            path: path.to_path_buf(),
        });
    }
    let (dt_s, segments) = sampling(&time_s);
    let (strata, strata_derived) = match schema.columns.regime {
        Some(_) => (regimes.finish_regimes_first(), false),
        None => (derive_strata(&inputs[0], &inputs[1], dt_s), true),
    };
    Ok(Series {
        source: path.to_path_buf(),
        time_s,
        dt_s,
        channel_names,
        inputs,
        reference,
        strata,
        strata_derived,
        device: schema.columns.device.as_ref().map(|_| devices.finish()),
        segments,
        rows_without_inputs,
    })
}

/// Accumulates a text column into codes.
#[derive(Default)]
struct CategoricalBuilder {
    index: std::collections::HashMap<String, u16>,
    out: Categorical,
}

impl CategoricalBuilder {
    fn push(&mut self, value: &str) {
        let next = self.out.names.len() as u16;
        let code = *self.index.entry(value.to_string()).or_insert_with(|| {
            self.out.names.push(value.to_string());
            next
        });
        self.out.codes.push(code);
    }

    fn finish(self) -> Categorical {
        self.out
    }

    /// Orders the benchmark's regime names first (in [`Regime::ALL`] order), then any other
    /// label in order of first appearance, so tables list regimes the same way for every file.
    fn finish_regimes_first(self) -> Categorical {
        let old = self.out;
        let rank = |name: &str| Regime::from_name(name).map_or(Regime::ALL.len(), Regime::index);
        let mut order: Vec<usize> = (0..old.names.len()).collect();
        order.sort_by_key(|&i| (rank(&old.names[i]), i));
        let mut remap = vec![0u16; old.names.len()];
        for (new, &i) in order.iter().enumerate() {
            remap[i] = new as u16;
        }
        Categorical {
            names: order.iter().map(|&i| old.names[i].clone()).collect(),
            codes: old.codes.iter().map(|&c| remap[usize::from(c)]).collect(),
        }
    }
}

//! The data pipeline (docs/design.md 3): read a line's CSV through a column-role schema, then
//! split it chronologically, normalise it with statistics fitted on the source training
//! part, cut it into causal chunks and choose which target positions carry labels.
//!
//! Every bad input is a [`DataError`] that names the file, the row (1-based line number of
//! the file, the header being row 1) and the column, so a user can find and fix the cell.

pub mod chunk;
pub mod labels;
pub mod merge;
pub mod norm;
pub mod profile;
pub mod read;
pub mod references;
pub mod schema;
pub mod series;
pub mod split;
pub mod strata;
pub mod time;

use std::path::PathBuf;

pub use chunk::{Chunk, causal_chunks};
pub use labels::{LabelBudget, LabelMask, LabelPolicy, label_mask};
pub use norm::NormStats;
pub use read::{CsvRows, Row, TimeFault, read_series};
pub use references::{ReferencePoint, read_references};
pub use schema::Schema;
pub use series::{Categorical, Series};
pub use split::{Split, SplitFractions};

/// `problems` one per line, indented, for [`DataError::ManyBadRows`].
fn listed(problems: &[DataError]) -> String {
    problems.iter().map(|p| format!("\n  {p}")).collect()
}

impl DataError {
    /// True for what is wrong with one row alone (a cell or its time), after which the
    /// rows below can still be read and checked.
    pub fn is_row_problem(&self) -> bool {
        matches!(
            self,
            DataError::NotNumeric { .. }
                | DataError::NotFinite { .. }
                | DataError::EmptyCell { .. }
                | DataError::EmptyTime { .. }
                | DataError::BadTime { .. }
                | DataError::TimeNotIncreasing { .. }
        )
    }
}

/// The hint for a cell that would be a number with a decimal point for its comma.
fn decimal_comma_hint(value: &str) -> &'static str {
    if value.contains(',') && value.replace(',', ".").trim().parse::<f64>().is_ok() {
        " (a decimal comma: set [format] decimal = \",\" in the schema)"
    } else {
        ""
    }
}

/// Everything that can be wrong with input data or with a data request.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// The CSV itself is malformed (e.g. a row with another number of fields).
    #[error("{path}, row {row}: malformed CSV: {message}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line number (header = 1).
        row: u64,
        /// The CSV reader's message.
        message: String,
    },
    /// The file has no header or no data rows.
    #[error("{path}: the file is empty (it needs a header row and at least one data row)")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// A column the schema needs is not in the header.
    #[error(
        "{path}, row 1: column \"{column}\" ({role}) is not in the header; columns present: {present}{hint}"
    )]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// Column name looked for.
        column: String,
        /// The role the schema gives it.
        role: String,
        /// The header's columns, comma-separated.
        present: String,
        /// What the header suggests (another separator), or empty.
        hint: String,
    },
    /// A line is longer than any row of readings (or the file has no line breaks).
    #[error(
        "{path}, row {row}: the line is longer than {limit} bytes: not a CSV of readings (a binary file, or a cell that swallowed the rest of the file: check the quoting)"
    )]
    LineTooLong {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        row: u64,
        /// The limit, bytes.
        limit: usize,
    },
    /// Only one row has inputs: no sampling interval can be read from it.
    #[error(
        "{path}: one row with inputs: a line needs at least two rows for its sampling interval (and hundreds to train a model: a week of hourly rows or more)"
    )]
    OneRow {
        /// The file.
        path: PathBuf,
    },
    /// A column the schema uses appears more than once in the header.
    #[error(
        "{path}, row 1: column \"{column}\" ({role}) appears more than once in the header: rename the copies so that the schema names one column"
    )]
    DuplicateColumn {
        /// The file.
        path: PathBuf,
        /// The repeated name.
        column: String,
        /// The role the schema gives it.
        role: String,
    },
    /// A time cell is empty: every row needs its time.
    #[error(
        "{path}, row {row}, column \"{column}\": the time is empty (every row needs one: fix or drop the row)"
    )]
    EmptyTime {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        row: u64,
        /// Column name.
        column: String,
    },
    /// A required cell is empty.
    #[error(
        "{path}, row {row}, column \"{column}\": {} (only the reference may be empty; list missing-value sentinels in the schema's [format] missing = [...])",
        if value.is_empty() { "empty cell".to_string() } else { format!("\"{value}\" means a missing value") }
    )]
    EmptyCell {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        row: u64,
        /// Column name.
        column: String,
        /// The cell (empty, or a missing-value sentinel).
        value: String,
    },
    /// A numeric cell does not parse as a number.
    #[error(
        "{path}, row {row}, column \"{column}\": \"{value}\" is not a number{}",
        decimal_comma_hint(value)
    )]
    NotNumeric {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        row: u64,
        /// Column name.
        column: String,
        /// The cell.
        value: String,
    },
    /// A numeric cell is NaN or infinite.
    #[error("{path}, row {row}, column \"{column}\": \"{value}\" is not a finite number")]
    NotFinite {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        row: u64,
        /// Column name.
        column: String,
        /// The cell.
        value: String,
    },
    /// A time cell is neither seconds nor ISO 8601 (or mixes the two forms).
    #[error("{path}, row {row}, column \"{column}\": \"{value}\" is not a time: {expected}")]
    BadTime {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        row: u64,
        /// Column name.
        column: String,
        /// The cell.
        value: String,
        /// What was expected there.
        expected: String,
    },
    /// More than one row of the file is unusable: every one counted, the first few named, so
    /// that a file is mended in one pass rather than one refusal at a time.
    #[error("{path}: {count} unusable rows (mend them all; the first {}):{}", first.len(), listed(first))]
    ManyBadRows {
        /// The file.
        path: PathBuf,
        /// Unusable rows.
        count: usize,
        /// The first of them (at most [`read::SHOWN_BAD_ROWS`]), each with its own reason.
        first: Vec<DataError>,
    },
    /// Time does not strictly increase.
    #[error(
        "{path}, row {row}, column \"{column}\": time \"{value}\" does not come after the previous row's \"{previous}\" (times must increase: a repeated or earlier time is a clock fault; fix or drop the row)"
    )]
    TimeNotIncreasing {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        row: u64,
        /// Column name.
        column: String,
        /// Previous row's time, as the file writes it.
        previous: String,
        /// This row's time, as the file writes it.
        value: String,
    },
    /// The schema file is not valid.
    #[error("{path}: invalid schema: {message}")]
    Schema {
        /// The schema file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A label fraction outside (0, 1].
    #[error(
        "label fraction {value} is outside (0, 1]: give e.g. 0.08 for 8 % of the referenced rows of the target's training part (or --max-labels N, --labels all)"
    )]
    LabelFraction {
        /// The fraction asked for.
        value: f64,
    },
    /// A label policy names a stratum the data does not have.
    #[error(
        "{path}: label policy {policy} needs stratum \"{stratum}\", which the data does not have (strata present: {present})"
    )]
    MissingStratum {
        /// The data file.
        path: PathBuf,
        /// The policy.
        policy: String,
        /// The stratum it needs.
        stratum: String,
        /// Strata present, comma-separated.
        present: String,
    },
    /// The policy cannot place as many labels as the fraction asks.
    #[error(
        "{path}: label policy {policy} wants {wanted} labelled positions but only {available} referenced positions are eligible"
    )]
    NotEnoughLabels {
        /// The data file.
        path: PathBuf,
        /// The policy.
        policy: String,
        /// Labels asked for.
        wanted: usize,
        /// Eligible positions.
        available: usize,
    },
    /// Too few rows to split into training, validation and test parts.
    #[error(
        "{path}: {rows} rows with inputs; a line needs at least {needed} to be split in time into training (60 %), validation (10 %) and test (30 %) parts that each hold referenced rows (a few hundred rows are usual: a week of hourly readings)"
    )]
    TooFewRows {
        /// The data file.
        path: PathBuf,
        /// Rows with inputs.
        rows: usize,
        /// The minimum.
        needed: usize,
    },
    /// No labelled position is left.
    #[error(
        "{path}: no referenced rows in the {part} part (the reference column is empty there): the parts are split in time (first 60 % training, then 10 % validation, last 30 % test), so take reference values across the whole record"
    )]
    NoLabels {
        /// The data file.
        path: PathBuf,
        /// Which part was searched.
        part: String,
    },
}

//! Reference points taken in the field: a small CSV of `time,reference` rows (a technician's
//! measurements of the true value), read for `predict --references`, which re-anchors the
//! output from them as the device does. The time is seconds or ISO 8601, like an input file's
//! time column; rows must be in time order.

use std::path::{Path, PathBuf};

use super::DataError;
use super::time::{TimeForm, parse_time};

/// The header a references file must have.
pub const COLUMNS: [&str; 2] = ["time", "reference"];

/// One reference measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReferencePoint {
    /// When it was taken, seconds (datetimes: since the Unix epoch).
    pub time_s: f64,
    /// The true value, engineering units.
    pub value: f64,
}

/// Reads a references file: a header `time,reference`, then one row per measurement.
pub fn read_references(path: &Path) -> Result<Vec<ReferencePoint>, DataError> {
    let p = || path.to_path_buf();
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_path(path)
        .map_err(|e| csv_error(p(), 1, e))?;
    let header = reader.headers().map_err(|e| csv_error(p(), 1, e))?.clone();
    for (role, name) in COLUMNS.iter().enumerate() {
        if header.get(role).map(str::trim) != Some(name) {
            let present: Vec<&str> = header.iter().collect();
            return Err(DataError::MissingColumn {
                path: p(),
                column: (*name).into(),
                role: format!("column {} of a references file", role + 1),
                present: present.join(", "),
                hint: " (a references file has the header \"time,reference\")".into(),
            });
        }
    }
    let mut points: Vec<ReferencePoint> = Vec::new();
    let mut form: Option<TimeForm> = None;
    let mut previous_text = String::new();
    for (i, record) in reader.records().enumerate() {
        let row = i as u64 + 2;
        let record = record.map_err(|e| csv_error(p(), row, e))?;
        let cell = |c: usize| record.get(c).unwrap_or("").trim().to_string();
        let (time_s, f) = parse_time(&cell(0), form).ok_or_else(|| DataError::BadTime {
            path: p(),
            row,
            column: COLUMNS[0].into(),
            value: cell(0),
            expected: form
                .map_or(
                    "seconds or an ISO 8601 date or datetime",
                    TimeForm::expected,
                )
                .into(),
        })?;
        form = Some(f);
        let value: f64 = cell(1).parse().map_err(|_| DataError::NotNumeric {
            path: p(),
            row,
            column: COLUMNS[1].into(),
            value: cell(1),
        })?;
        if !value.is_finite() {
            return Err(DataError::NotFinite {
                path: p(),
                row,
                column: COLUMNS[1].into(),
                value: cell(1),
            });
        }
        if let Some(last) = points.last()
            && time_s <= last.time_s
        {
            return Err(DataError::TimeNotIncreasing {
                path: p(),
                row,
                column: COLUMNS[0].into(),
                previous: previous_text.clone(),
                value: cell(0),
            });
        }
        previous_text = cell(0);
        points.push(ReferencePoint { time_s, value });
    }
    if points.is_empty() {
        return Err(DataError::Empty { path: p() });
    }
    Ok(points)
}

fn csv_error(path: PathBuf, row: u64, e: csv::Error) -> DataError {
    match e.kind() {
        csv::ErrorKind::Io(_) => DataError::Io {
            path,
            source: match e.into_kind() {
                csv::ErrorKind::Io(io) => io,
                _ => std::io::Error::other("csv"),
            },
        },
        _ => DataError::Csv {
            path,
            row,
            message: e.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Result<Vec<ReferencePoint>, DataError> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("refs.csv");
        std::fs::write(&path, text).unwrap();
        read_references(&path)
    }

    #[test]
    fn seconds_and_datetimes_are_read_in_order() {
        let r = read("time,reference\n10,1.5\n20.5,-2\n").unwrap();
        assert_eq!(
            r,
            [
                ReferencePoint {
                    time_s: 10.0,
                    value: 1.5
                },
                ReferencePoint {
                    time_s: 20.5,
                    value: -2.0
                }
            ]
        );
        let r = read("time,reference\n1970-01-01T00:01:00Z,3\n").unwrap();
        assert_eq!(r[0].time_s, 60.0);
    }

    #[test]
    fn bad_files_are_refused_saying_where() {
        let e = read("t,ref\n1,2\n").unwrap_err().to_string();
        assert!(
            e.contains("\"time\"") && e.contains("time,reference"),
            "{e}"
        );
        let e = read("time,reference\n1,abc\n").unwrap_err().to_string();
        assert!(
            e.contains("row 2") && e.contains("\"abc\" is not a number"),
            "{e}"
        );
        let e = read("time,reference\n1,NaN\n").unwrap_err().to_string();
        assert!(e.contains("not a finite number"), "{e}");
        let e = read("time,reference\n5,1\n5,2\n").unwrap_err().to_string();
        assert!(
            e.contains("row 3") && e.contains("does not come after"),
            "{e}"
        );
        let e = read("time,reference\nnoon,1\n").unwrap_err().to_string();
        assert!(e.contains("\"noon\" is not a time"), "{e}");
        let e = read("time,reference\n").unwrap_err().to_string();
        assert!(e.contains("empty"), "{e}");
    }
}

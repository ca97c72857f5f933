//! Reading a CSV file through a [`Schema`] into a [`Series`].
//!
//! The reader is strict on purpose: a commissioning engineer would rather be told that row
//! 18,204 has `n/a` in `body_temp` than get a calibration fitted to a silently dropped row.

use std::path::Path;

use super::DataError;
use super::schema::Schema;
use super::series::{Categorical, Series, sampling};
use super::strata::derive_strata;
use super::time::{TimeForm, parse_time};
use crate::regime::Regime;

/// Reads `path` with `schema`.
pub fn read_series(path: &Path, schema: &Schema) -> Result<Series, DataError> {
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(std::io::BufReader::with_capacity(1 << 20, file));
    let csv_err = |e: csv::Error| {
        let row = e.position().map_or(0, |p| p.line());
        let message = e.to_string();
        match e.into_kind() {
            csv::ErrorKind::Io(source) => io(source),
            _ => DataError::Csv {
                path: path.to_path_buf(),
                row,
                message,
            },
        }
    };
    let header = reader.headers().map_err(csv_err)?.clone();
    if header.is_empty() || header.iter().all(str::is_empty) {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    let column = |role: &str, name: &str| -> Result<usize, DataError> {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| DataError::MissingColumn {
                path: path.to_path_buf(),
                column: name.to_string(),
                role: role.to_string(),
                present: header.iter().collect::<Vec<_>>().join(", "),
            })
    };
    // Every role is resolved before any row is read, so a schema mismatch is reported first.
    for (role, name) in schema.roles() {
        column(&role, name)?;
    }
    let c = &schema.columns;
    let time_col = column("time", &c.time)?;
    let channel_names = schema.input_channels();
    let input_cols: Vec<usize> = channel_names
        .iter()
        .map(|n| column("input", n))
        .collect::<Result<_, _>>()?;
    let reference_col = column("reference", &c.reference)?;
    let regime_col = c
        .regime
        .as_deref()
        .map(|n| column("regime", n))
        .transpose()?;
    let device_col = c
        .device
        .as_deref()
        .map(|n| column("device", n))
        .transpose()?;

    let mut time_s = Vec::new();
    let mut inputs: Vec<Vec<f32>> = vec![Vec::new(); input_cols.len()];
    let mut reference = Vec::new();
    let mut regimes = CategoricalBuilder::default();
    let mut devices = CategoricalBuilder::default();
    let mut form: Option<TimeForm> = None;
    let mut record = csv::StringRecord::new();
    while reader.read_record(&mut record).map_err(csv_err)? {
        let row = record.position().map_or(0, |p| p.line());
        let cell = |col: usize| record.get(col).unwrap_or("");
        let name_of = |col: usize| header.get(col).unwrap_or("").to_string();
        let required = |col: usize| -> Result<&str, DataError> {
            let v = cell(col);
            if v.is_empty() {
                Err(DataError::EmptyCell {
                    path: path.to_path_buf(),
                    row,
                    column: name_of(col),
                })
            } else {
                Ok(v)
            }
        };
        let number = |col: usize| -> Result<f32, DataError> {
            let v = required(col)?;
            let x: f64 = v.parse().map_err(|_| DataError::NotNumeric {
                path: path.to_path_buf(),
                row,
                column: name_of(col),
                value: v.to_string(),
            })?;
            let x32 = x as f32;
            if x32.is_finite() {
                Ok(x32)
            } else {
                Err(DataError::NotFinite {
                    path: path.to_path_buf(),
                    row,
                    column: name_of(col),
                    value: v.to_string(),
                })
            }
        };

        let tcell = required(time_col)?;
        let (t, f) = parse_time(tcell, form).ok_or_else(|| DataError::BadTime {
            path: path.to_path_buf(),
            row,
            column: name_of(time_col),
            value: tcell.to_string(),
            expected: form.map_or("seconds or an ISO 8601 date / datetime".to_string(), |f| {
                f.expected().to_string()
            }),
        })?;
        form = Some(f);
        if let Some(&prev) = time_s.last()
            && t <= prev
        {
            return Err(DataError::TimeNotIncreasing {
                path: path.to_path_buf(),
                row,
                column: name_of(time_col),
                previous: prev,
                value: t,
            });
        }
        time_s.push(t);
        for (values, &col) in inputs.iter_mut().zip(&input_cols) {
            values.push(number(col)?);
        }
        reference.push(if cell(reference_col).is_empty() {
            None
        } else {
            Some(number(reference_col)?)
        });
        if let Some(col) = regime_col {
            regimes.push(required(col)?);
        }
        if let Some(col) = device_col {
            devices.push(required(col)?);
        }
    }
    if time_s.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    let (dt_s, segments) = sampling(&time_s);
    let (strata, strata_derived) = match regime_col {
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
        device: device_col.map(|_| devices.finish()),
        segments,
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

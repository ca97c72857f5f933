//! Parsing the time column: plain seconds, or ISO 8601 dates and datetimes.
//!
//! A column keeps the form of its first row: mixing seconds and datetimes in one file is
//! refused, because the two have no common origin. Datetimes without an offset are taken as
//! UTC; all times become seconds (datetimes: since the Unix epoch).

use chrono::{DateTime, NaiveDate, NaiveDateTime};

/// The form of a time column, fixed by its first row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeForm {
    /// Plain seconds, e.g. `12.5`.
    Seconds,
    /// ISO 8601, e.g. `2025-03-01`, `2025-03-01T08:00:00`, `2025-03-01 08:00:00.5+01:00`.
    Iso8601,
}

impl TimeForm {
    /// What a cell of this form looks like, for error messages.
    pub fn expected(self) -> &'static str {
        match self {
            TimeForm::Seconds => "seconds, like the first row",
            TimeForm::Iso8601 => "an ISO 8601 date or datetime, like the first row",
        }
    }
}

const NAIVE_FORMATS: [&str; 4] = [
    "%Y-%m-%dT%H:%M:%S%.f",
    "%Y-%m-%d %H:%M:%S%.f",
    "%Y-%m-%dT%H:%M",
    "%Y-%m-%d %H:%M",
];

fn parse_iso(cell: &str) -> Option<f64> {
    if let Ok(dt) = DateTime::parse_from_rfc3339(cell) {
        return Some(dt.timestamp_micros() as f64 / 1e6);
    }
    for f in NAIVE_FORMATS {
        if let Ok(dt) = NaiveDateTime::parse_from_str(cell, f) {
            return Some(dt.and_utc().timestamp_micros() as f64 / 1e6);
        }
    }
    NaiveDate::parse_from_str(cell, "%Y-%m-%d")
        .ok()
        .and_then(|d| d.and_hms_opt(0, 0, 0))
        .map(|dt| dt.and_utc().timestamp() as f64)
}

/// Parses a time cell written in the strftime `format` (a datetime with or without an offset,
/// or a date alone); seconds since the Unix epoch, UTC when there is no offset.
pub fn parse_formatted(cell: &str, format: &str) -> Option<f64> {
    let cell = cell.trim();
    if let Ok(dt) = DateTime::parse_from_str(cell, format) {
        return Some(dt.timestamp_micros() as f64 / 1e6);
    }
    if let Ok(dt) = NaiveDateTime::parse_from_str(cell, format) {
        return Some(dt.and_utc().timestamp_micros() as f64 / 1e6);
    }
    NaiveDate::parse_from_str(cell, format)
        .ok()
        .and_then(|d| d.and_hms_opt(0, 0, 0))
        .map(|dt| dt.and_utc().timestamp() as f64)
}

/// Parses one time cell in the given form (or, for the first row, in whichever form fits).
/// Returns the time in seconds and the form it was read in.
pub fn parse_time(cell: &str, form: Option<TimeForm>) -> Option<(f64, TimeForm)> {
    let cell = cell.trim();
    let seconds = || {
        cell.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .map(|v| (v, TimeForm::Seconds))
    };
    let iso = || parse_iso(cell).map(|v| (v, TimeForm::Iso8601));
    match form {
        Some(TimeForm::Seconds) => seconds(),
        Some(TimeForm::Iso8601) => iso(),
        None => seconds().or_else(iso),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_and_iso_forms() {
        assert_eq!(parse_time("12.5", None), Some((12.5, TimeForm::Seconds)));
        assert_eq!(
            parse_time("1970-01-02", None),
            Some((86_400.0, TimeForm::Iso8601))
        );
        let t0 = parse_time("2025-03-01T08:00:00", None).unwrap().0;
        assert_eq!(
            parse_time("2025-03-01 08:00:02.5", None).unwrap().0,
            t0 + 2.5
        );
        assert_eq!(parse_time("2025-03-01T09:00:00+01:00", None).unwrap().0, t0);
        assert_eq!(parse_time("2025-03-01T08:00:00Z", None).unwrap().0, t0);
        assert_eq!(parse_time("2025-03-01T08:01", None).unwrap().0, t0 + 60.0);
    }

    #[test]
    fn strftime_formats_with_unpadded_days() {
        let f = "%d/%m/%Y %H:%M:%S";
        let a = parse_formatted("10/03/2004 18:00:00", f).unwrap();
        assert_eq!(
            parse_formatted("1/4/2004 18:00:00", f).unwrap() - a,
            22.0 * 86_400.0
        );
        assert_eq!(parse_formatted("10/03/2004 19.00.00", f), None);
        assert_eq!(
            parse_formatted("10/03/2004", "%d/%m/%Y").unwrap(),
            a - 18.0 * 3600.0
        );
    }

    #[test]
    fn mixing_forms_or_garbage_is_refused() {
        assert_eq!(parse_time("2025-03-01", Some(TimeForm::Seconds)), None);
        assert_eq!(parse_time("12", Some(TimeForm::Iso8601)), None);
        assert_eq!(parse_time("yesterday", None), None);
        assert_eq!(parse_time("NaN", None), None);
        assert_eq!(parse_time("2025-13-01", None), None);
    }
}

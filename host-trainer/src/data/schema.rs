//! The column-role schema: which CSV column plays which part.
//!
//! The product reads any plant export through a small TOML file:
//!
//! ```toml
//! [columns]
//! time = "timestamp"            # seconds, or ISO 8601 date / datetime
//! # time = ["Date", "Time"]     # or a date and a clock column, joined with a space
//! # time_format = "%d/%m/%Y %H:%M:%S"   # strftime, for times that are neither
//! principal = "raw_voltage"     # the sensor reading being calibrated
//! temperature = "body_temp"
//! auxiliary = ["load", "humidity"]
//! reference = "ref_value"       # empty cell = unlabeled
//! # regime = "mode"             # optional
//! # device = "unit"             # optional
//!
//! [quantity]                    # optional: what the reference measures
//! unit = "mg/m3"                # on every figure, in report.json and the blob's header
//! lower_limit = 0.0             # the calibrated value never goes below (a concentration)
//! # upper_limit = 100.0         # nor above
//!
//! [format]                      # optional; these are the defaults
//! delimiter = ","               # or ";", "\t", "|"
//! decimal = "."                 # or ","
//! missing = []                  # e.g. ["-200", ""]: cells that mean "no value"
//! ```
//!
//! The model's input channels are, in order: principal, temperature, then the auxiliaries.
//! A missing input cell removes its row (a gap in time, as if the logger had stopped); a
//! missing reference cell makes an unlabelled row.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::DataError;

/// A parsed schema file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schema {
    /// Column roles.
    pub columns: Columns,
    /// How cells are written.
    #[serde(default, skip_serializing_if = "Format::is_default")]
    pub format: Format,
    /// What the reference measures: its unit and physical limits.
    #[serde(default, skip_serializing_if = "Quantity::is_default")]
    pub quantity: Quantity,
}

/// What the reference measures (all optional): its unit, shown on every figure and in the
/// reports, and the limits the calibrated value cannot pass (a concentration is never
/// negative): `predict` and the engine clamp the value and its interval to them and flag it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Quantity {
    /// Unit of the reference (and of the calibrated value), e.g. `mg/m3`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
    /// Lowest possible value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lower_limit: Option<f64>,
    /// Highest possible value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper_limit: Option<f64>,
}

/// Largest |limit| the engine's Q16.16 output holds.
pub const LIMIT_RANGE: f64 = 32_767.0;

impl Quantity {
    fn is_default(&self) -> bool {
        *self == Quantity::default()
    }

    /// The unit for axis labels and messages (`units` when none is given).
    pub fn unit_label(&self) -> &str {
        self.unit.as_deref().unwrap_or("units")
    }

    /// `v` within the limits, and which limit holds it (None: strictly within them; a value
    /// at a limit is one held there).
    pub fn clamp(&self, v: f64) -> (f64, Option<&'static str>) {
        match (self.lower_limit, self.upper_limit) {
            (Some(lo), _) if v <= lo => (lo, Some("lower_limit")),
            (_, Some(hi)) if v >= hi => (hi, Some("upper_limit")),
            _ => (v, None),
        }
    }

    fn check(&self) -> Result<(), String> {
        for (name, v) in [
            ("lower_limit", self.lower_limit),
            ("upper_limit", self.upper_limit),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v.abs() <= LIMIT_RANGE)
            {
                return Err(format!(
                    "[quantity] {name} = {v} is not a finite number within +-{LIMIT_RANGE} (the engine's output range)"
                ));
            }
        }
        if let (Some(lo), Some(hi)) = (self.lower_limit, self.upper_limit)
            && lo >= hi
        {
            return Err(format!(
                "[quantity] lower_limit {lo} is not below upper_limit {hi}"
            ));
        }
        if self
            .unit
            .as_deref()
            .is_some_and(|u| u.trim().is_empty() || u.contains('"'))
        {
            return Err("[quantity] unit is empty or holds a quote".into());
        }
        Ok(())
    }
}

/// The time column(s): one, or a date and a clock column joined with a space.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum TimeColumns {
    /// One column.
    One(String),
    /// Several columns (a date and a clock), joined with a space before parsing.
    Joined(Vec<String>),
}

impl TimeColumns {
    /// The column names, in joining order.
    pub fn names(&self) -> Vec<&str> {
        match self {
            TimeColumns::One(n) => vec![n.as_str()],
            TimeColumns::Joined(v) => v.iter().map(String::as_str).collect(),
        }
    }
}

/// CSV conventions: separator, decimal mark, sentinels for "no value".
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Format {
    /// Field separator: `,`, `;`, `\t` or `|`.
    #[serde(default = "Format::comma")]
    pub delimiter: String,
    /// Decimal mark: `.` or `,`.
    #[serde(default = "Format::dot")]
    pub decimal: String,
    /// Cells that mean "no value" (compared after trimming), e.g. `-200` or an empty cell.
    #[serde(default)]
    pub missing: Vec<String>,
}

impl Default for Format {
    fn default() -> Self {
        Format {
            delimiter: Format::comma(),
            decimal: Format::dot(),
            missing: Vec::new(),
        }
    }
}

impl Format {
    fn comma() -> String {
        ",".into()
    }

    fn dot() -> String {
        ".".into()
    }

    fn is_default(&self) -> bool {
        *self == Format::default()
    }

    /// The separator as the CSV reader's byte.
    pub fn delimiter_byte(&self) -> u8 {
        self.delimiter.as_bytes().first().copied().unwrap_or(b',')
    }

    /// True when `cell` (trimmed) is one of the `missing` sentinels.
    pub fn is_missing(&self, cell: &str) -> bool {
        self.missing.iter().any(|m| m.trim() == cell)
    }

    fn check(&self) -> Result<(), String> {
        if ![",", ";", "\t", "|"].contains(&self.delimiter.as_str()) {
            return Err(format!(
                "[format] delimiter {:?} is not one of \",\", \";\", \"\\t\", \"|\"",
                self.delimiter
            ));
        }
        if ![".", ","].contains(&self.decimal.as_str()) {
            return Err(format!(
                "[format] decimal {:?} is not \".\" or \",\"",
                self.decimal
            ));
        }
        if self.decimal == self.delimiter {
            return Err(format!(
                "[format] decimal and delimiter are both {:?}: a file with decimal commas is separated by \";\" or a tab",
                self.decimal
            ));
        }
        Ok(())
    }
}

/// Column name for each role.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Columns {
    /// Time: seconds, or ISO 8601 date / datetime (or `time_format`); one column or several
    /// joined with a space.
    pub time: TimeColumns,
    /// strftime format of the (joined) time cell, e.g. `%d/%m/%Y %H:%M:%S`; default: seconds
    /// or ISO 8601.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_format: Option<String>,
    /// The sensor reading being calibrated.
    pub principal: String,
    /// Sensor body temperature.
    pub temperature: String,
    /// Further operating variables, in model channel order.
    #[serde(default)]
    pub auxiliary: Vec<String>,
    /// Reference (calibrator) value; an empty cell means unlabeled.
    pub reference: String,
    /// Optional operating regime column (any text labels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub regime: Option<String>,
    /// Optional device column (several devices in one file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
}

impl Schema {
    /// The schema of the simulator's CSV files.
    pub fn simulator() -> Schema {
        Schema {
            columns: Columns {
                time: TimeColumns::One("time_s".into()),
                time_format: None,
                principal: "raw".into(),
                temperature: "temp_body".into(),
                auxiliary: vec![
                    "load_cmd".into(),
                    "line_speed".into(),
                    "vibration".into(),
                    "temp_ambient".into(),
                ],
                reference: "reference".into(),
                regime: Some("regime".into()),
                device: None,
            },
            format: Format::default(),
            quantity: Quantity::default(),
        }
    }

    /// Reads a schema file.
    pub fn from_file(path: &Path) -> Result<Schema, DataError> {
        let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Schema::from_toml_str(&text, path)
    }

    /// Parses schema TOML; `path` names the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Schema, DataError> {
        let schema: Schema = toml::from_str(text).map_err(|e| DataError::Schema {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let refuse = |message: String| DataError::Schema {
            path: path.to_path_buf(),
            message,
        };
        schema.format.check().map_err(refuse)?;
        schema.quantity.check().map_err(refuse)?;
        if schema.columns.time.names().is_empty() {
            return Err(refuse("time = [] names no column".into()));
        }
        if let Some(f) = &schema.columns.time_format
            && (f.is_empty() || !f.contains('%'))
        {
            return Err(refuse(format!(
                "time_format {f:?} has no strftime field (e.g. \"%d/%m/%Y %H:%M:%S\")"
            )));
        }
        let mut seen = std::collections::BTreeSet::new();
        for (role, name) in schema.roles() {
            if name.is_empty() {
                return Err(DataError::Schema {
                    path: path.to_path_buf(),
                    message: format!("the {role} column name is empty"),
                });
            }
            if !seen.insert(name) {
                return Err(DataError::Schema {
                    path: path.to_path_buf(),
                    message: format!("column \"{name}\" is given two roles"),
                });
            }
        }
        Ok(schema)
    }

    /// Every (role, column) pair the schema names.
    pub fn roles(&self) -> Vec<(String, &str)> {
        let c = &self.columns;
        let times = c.time.names();
        let mut out: Vec<(String, &str)> = match times.len() {
            1 => vec![("time".to_string(), times[0])],
            _ => times
                .iter()
                .enumerate()
                .map(|(i, n)| (format!("time[{i}]"), *n))
                .collect(),
        };
        out.extend([
            ("principal".to_string(), c.principal.as_str()),
            ("temperature".to_string(), c.temperature.as_str()),
        ]);
        for (i, a) in c.auxiliary.iter().enumerate() {
            out.push((format!("auxiliary[{i}]"), a.as_str()));
        }
        out.push(("reference".to_string(), c.reference.as_str()));
        if let Some(r) = &c.regime {
            out.push(("regime".to_string(), r.as_str()));
        }
        if let Some(d) = &c.device {
            out.push(("device".to_string(), d.as_str()));
        }
        out
    }

    /// Names of the model's input channels, in order.
    pub fn input_channels(&self) -> Vec<String> {
        let c = &self.columns;
        let mut out = vec![c.principal.clone(), c.temperature.clone()];
        out.extend(c.auxiliary.iter().cloned());
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = r#"
[columns]
time = "timestamp"
principal = "raw_voltage"
temperature = "body_temp"
auxiliary = ["load", "humidity"]
reference = "ref_value"
"#;

    #[test]
    fn example_schema_parses() {
        let s = Schema::from_toml_str(EXAMPLE, Path::new("s.toml")).unwrap();
        assert_eq!(
            s.input_channels(),
            ["raw_voltage", "body_temp", "load", "humidity"]
        );
        assert_eq!(s.columns.regime, None);
        assert_eq!(s.format, Format::default());
    }

    #[test]
    fn real_file_conventions_parse_and_bad_ones_are_refused() {
        let real = EXAMPLE.replace(
            "time = \"timestamp\"",
            "time = [\"Date\", \"Time\"]\ntime_format = \"%d/%m/%Y %H:%M:%S\"",
        ) + "[format]\ndelimiter = \";\"\ndecimal = \",\"\nmissing = [\"-200\", \"\"]\n";
        let s = Schema::from_toml_str(&real, Path::new("s.toml")).unwrap();
        assert_eq!(s.columns.time.names(), ["Date", "Time"]);
        assert_eq!(s.format.delimiter_byte(), b';');
        assert!(
            s.format.is_missing("-200") && s.format.is_missing("") && !s.format.is_missing("0")
        );
        assert_eq!(s.roles()[1], ("time[1]".to_string(), "Time"));
        for (format, says) in [
            ("decimal = \",\"", "both"),
            ("delimiter = \":\"", "delimiter"),
            ("decimal = \";\"", "decimal"),
        ] {
            let text = format!("{EXAMPLE}[format]\n{format}\n");
            let err = Schema::from_toml_str(&text, Path::new("s.toml")).unwrap_err();
            assert!(err.to_string().contains(says), "{format}: {err}");
        }
        let no_field = EXAMPLE.replace(
            "time = \"timestamp\"",
            "time = \"t\"\ntime_format = \"dd/mm\"",
        );
        let err = Schema::from_toml_str(&no_field, Path::new("s.toml")).unwrap_err();
        assert!(err.to_string().contains("strftime"), "{err}");
    }

    #[test]
    fn bad_schemas_are_refused_with_reasons() {
        let missing = EXAMPLE.replace("principal = \"raw_voltage\"\n", "");
        let err = Schema::from_toml_str(&missing, Path::new("s.toml")).unwrap_err();
        assert!(err.to_string().contains("principal"), "{err}");
        let dup = EXAMPLE.replace("\"humidity\"", "\"load\"");
        let err = Schema::from_toml_str(&dup, Path::new("s.toml")).unwrap_err();
        assert!(err.to_string().contains("two roles"), "{err}");
        let unknown = format!("{EXAMPLE}colour = \"x\"\n");
        assert!(matches!(
            Schema::from_toml_str(&unknown, Path::new("s.toml")),
            Err(DataError::Schema { .. })
        ));
    }

    #[test]
    fn a_quantity_gives_the_unit_and_limits_and_bad_ones_are_refused() {
        let text = format!("{EXAMPLE}[quantity]\nunit = \"mg/m3\"\nlower_limit = 0.0\n");
        let s = Schema::from_toml_str(&text, Path::new("s.toml")).unwrap();
        assert_eq!(s.quantity.unit_label(), "mg/m3");
        assert_eq!(s.quantity.clamp(-0.4), (0.0, Some("lower_limit")));
        assert_eq!(s.quantity.clamp(3.0), (3.0, None));
        let plain = Schema::from_toml_str(EXAMPLE, Path::new("s.toml")).unwrap();
        assert_eq!(plain.quantity.unit_label(), "units");
        assert_eq!(plain.quantity.clamp(-1e9), (-1e9, None));
        for (q, says) in [
            ("lower_limit = 5.0\nupper_limit = 1.0", "not below"),
            ("lower_limit = nan", "finite"),
            ("upper_limit = 1e9", "within"),
            ("unit = \"\"", "unit"),
            ("units = \"mg\"", "unknown field"),
        ] {
            let text = format!("{EXAMPLE}[quantity]\n{q}\n");
            let err = Schema::from_toml_str(&text, Path::new("s.toml")).unwrap_err();
            assert!(err.to_string().contains(says), "{q}: {err}");
        }
    }
}

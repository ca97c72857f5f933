//! The column-role schema: which CSV column plays which part.
//!
//! The product reads any plant export through a small TOML file:
//!
//! ```toml
//! [columns]
//! time = "timestamp"            # seconds, or ISO 8601 date / datetime
//! principal = "raw_voltage"     # the sensor reading being calibrated
//! temperature = "body_temp"
//! auxiliary = ["load", "humidity"]
//! reference = "ref_value"       # empty cell = unlabeled
//! # regime = "mode"             # optional
//! # device = "unit"             # optional
//! ```
//!
//! The model's input channels are, in order: principal, temperature, then the auxiliaries.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::DataError;

/// A parsed schema file.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Schema {
    /// Column roles.
    pub columns: Columns,
}

/// Column name for each role.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Columns {
    /// Time: seconds, or ISO 8601 date / datetime.
    pub time: String,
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
                time: "time_s".into(),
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
        let mut out = vec![
            ("time".to_string(), c.time.as_str()),
            ("principal".to_string(), c.principal.as_str()),
            ("temperature".to_string(), c.temperature.as_str()),
        ];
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
}

//! The benchmark description: global settings, shared process physics and per-line sensor
//! distortions, read from TOML (`simulate --lines FILE`) or taken from the built-in default.
//!
//! Every field is a physical quantity with a unit in its doc; `validate` refuses values that
//! would make the simulation meaningless (negative time constants, a split that does not sum
//! to one, a line too short for the regime schedule) with an error that names the field.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::SimError;

/// Fewest samples a split part may have: one per regime.
pub const MIN_SAMPLES_PER_PART: usize = crate::regime::Regime::ALL.len();
pub use crate::data::split::SplitFractions;

/// The built-in default benchmark (S, T1..T5), as shipped in `default_lines.toml`.
pub const DEFAULT_LINES_TOML: &str = include_str!("default_lines.toml");

/// Whole benchmark: what `lines.toml` holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plant {
    /// Seed of every random draw; the CLI's `--seed` replaces it.
    pub seed: u64,
    /// Sampling interval, seconds.
    pub dt_s: f64,
    /// Length of source lines, hours (a line's own `hours` wins).
    pub source_hours: f64,
    /// Length of target lines, hours (a line's own `hours` wins).
    pub target_hours: f64,
    /// Chronological split fractions; the regime schedule covers every regime in each part.
    pub split: SplitFractions,
    /// Physics of the process, shared by all lines (the same nominal sensing task).
    pub process: ProcessParams,
    /// The lines, in output order.
    #[serde(rename = "line")]
    pub lines: Vec<LineParams>,
}

/// Process physics common to every line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessParams {
    /// True value at zero load command, engineering units.
    pub value_low: f64,
    /// True value at full load command, engineering units.
    pub value_high: f64,
    /// Time constant of the first-order actuator response to the load command, s.
    pub actuator_tau_s: f64,
    /// Stationary standard deviation of the process disturbance (Ornstein-Uhlenbeck), units.
    pub disturbance_sigma: f64,
    /// Correlation time of the process disturbance, s.
    pub disturbance_tau_s: f64,
    /// Standard deviation of the reference instrument's own noise, units.
    pub reference_noise: f64,
    /// Thermal relaxation time constant of the sensor body, s.
    pub thermal_tau_s: f64,
    /// Body temperature rise above ambient at full load, degrees C.
    pub load_heating_c: f64,
    /// Extra body temperature rise while the warm-up heater is on, degrees C.
    pub warmup_heating_c: f64,
    /// Mean ambient temperature, degrees C.
    pub ambient_mean_c: f64,
    /// Amplitude of the daily ambient temperature swing, degrees C.
    pub ambient_swing_c: f64,
    /// Shortest regime block, minutes (shortened when a split part is too short).
    pub block_min_minutes: f64,
    /// Longest regime block, minutes (shortened when a split part is too short).
    pub block_max_minutes: f64,
}

/// Whether a line is the labelled source or a sparsely labelled target.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Well calibrated, dense reference labels.
    Source,
    /// Sensor to transfer the calibration to.
    Target,
}

/// One line's sensor: how its raw reading distorts the true value.
///
/// `raw = gain * (h + nonlinearity * (h - mid)^2) + offset + thermal_coupling * (T_body -
/// thermal_ref_c) + delta + drift + noise`, where `h` is the true value delayed by
/// `dead_time_s`, low-passed with time constant `lag_s` and passed through a play operator of
/// width `hysteresis`; `delta` relaxes as `delta_t = exp(-dt/tau) delta_{t-1} +
/// thermal_transient (T_t - T_{t-1})`; `drift` grows by `drift_per_hour` and returns to zero
/// at every maintenance (every `reset_interval_hours`); `noise` is AR(1) with coefficient
/// `noise_ar` and stationary deviation `noise_sigma`, plus `vibration_noise * vibration`
/// white noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LineParams {
    /// File stem of the line's CSV (`S`, `T1`, ...).
    pub name: String,
    /// Source or target.
    pub role: Role,
    /// Length of this line in hours, overriding the role's default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hours: Option<f64>,
    /// Multiplicative gain of the reading, dimensionless.
    pub gain: f64,
    /// Additive offset of the reading, units.
    pub offset: f64,
    /// Pure transport delay, s.
    pub dead_time_s: f64,
    /// First-order response lag of the sensing element, s (0 = none).
    pub lag_s: f64,
    /// Width of the play-operator (backlash) hysteresis, units.
    pub hysteresis: f64,
    /// Quadratic nonlinearity around mid-range, 1/units.
    pub nonlinearity: f64,
    /// Stationary standard deviation of the AR(1) measurement noise, units.
    pub noise_sigma: f64,
    /// AR(1) coefficient of the measurement noise, in [0, 1).
    pub noise_ar: f64,
    /// White noise per unit of vibration indicator, units per (mm/s).
    pub vibration_noise: f64,
    /// Static thermal coupling of the reading, units per degree C.
    pub thermal_coupling: f64,
    /// Body temperature at which the static thermal coupling is zero, degrees C.
    pub thermal_ref_c: f64,
    /// Transient thermal drift injected per degree C of body temperature change, units.
    pub thermal_transient: f64,
    /// Relaxation time constant of the transient thermal drift, s.
    pub thermal_transient_tau_s: f64,
    /// Ageing drift rate, units per hour.
    pub drift_per_hour: f64,
    /// Hours between maintenance resets of the ageing drift (0 = never).
    pub reset_interval_hours: f64,
}

impl Plant {
    /// The built-in default benchmark.
    pub fn builtin() -> Plant {
        Plant::from_toml_str(
            DEFAULT_LINES_TOML,
            Path::new("<built-in default_lines.toml>"),
        )
        .expect("the built-in benchmark parses and validates")
    }

    /// Reads and validates a benchmark file.
    pub fn from_file(path: &Path) -> Result<Plant, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Plant::from_toml_str(&text, path)
    }

    /// Parses and validates benchmark TOML; `path` only names the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Plant, SimError> {
        let bench: Plant = toml::from_str(text).map_err(|e| SimError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        bench.validate()?;
        Ok(bench)
    }

    /// The TOML text of this benchmark (what `lines.toml` holds).
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a benchmark always serializes")
    }

    /// Hours simulated for `line`.
    pub fn hours_of(&self, line: &LineParams) -> f64 {
        line.hours.unwrap_or(match line.role {
            Role::Source => self.source_hours,
            Role::Target => self.target_hours,
        })
    }

    /// Number of samples simulated for `line`.
    pub fn samples_of(&self, line: &LineParams) -> usize {
        (self.hours_of(line) * 3600.0 / self.dt_s).round() as usize
    }

    /// Looks a line up by name.
    pub fn line(&self, name: &str) -> Option<&LineParams> {
        self.lines.iter().find(|l| l.name == name)
    }

    /// Checks every field; the first violation is returned.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: String, reason: &str| {
            Err(SimError::InvalidParameter {
                field,
                reason: reason.to_string(),
            })
        };
        if !(self.dt_s.is_finite() && self.dt_s > 0.0) {
            return bad("dt_s".into(), "must be a positive number of seconds");
        }
        for (field, v) in [
            ("source_hours", self.source_hours),
            ("target_hours", self.target_hours),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field.into(), "must be a positive number of hours");
            }
        }
        let s = self.split;
        let parts = [
            ("split.train", s.train),
            ("split.validation", s.validation),
            ("split.test", s.test),
        ];
        for (field, v) in parts {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return bad(field.into(), "must lie strictly between 0 and 1");
            }
        }
        if ((s.train + s.validation + s.test) - 1.0).abs() > 1e-9 {
            return bad("split".into(), "train + validation + test must equal 1");
        }
        let p = &self.process;
        if p.value_high.is_nan() || p.value_low.is_nan() || p.value_high <= p.value_low {
            return bad("process.value_high".into(), "must exceed process.value_low");
        }
        for (field, v) in [
            ("process.actuator_tau_s", p.actuator_tau_s),
            ("process.disturbance_tau_s", p.disturbance_tau_s),
            ("process.thermal_tau_s", p.thermal_tau_s),
            ("process.block_min_minutes", p.block_min_minutes),
            ("process.block_max_minutes", p.block_max_minutes),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field.into(), "must be positive");
            }
        }
        if p.block_min_minutes > p.block_max_minutes {
            return bad(
                "process.block_min_minutes".into(),
                "must not exceed process.block_max_minutes",
            );
        }
        for (field, v) in [
            ("process.disturbance_sigma", p.disturbance_sigma),
            ("process.reference_noise", p.reference_noise),
            ("process.load_heating_c", p.load_heating_c),
            ("process.warmup_heating_c", p.warmup_heating_c),
            ("process.ambient_swing_c", p.ambient_swing_c),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field.into(), "must be zero or positive");
            }
        }
        if !p.ambient_mean_c.is_finite() {
            return bad("process.ambient_mean_c".into(), "must be finite");
        }
        if self.lines.is_empty() {
            return bad("line".into(), "at least one [[line]] is needed");
        }
        for (i, line) in self.lines.iter().enumerate() {
            self.validate_line(i, line)?;
        }
        Ok(())
    }

    fn validate_line(&self, index: usize, line: &LineParams) -> Result<(), SimError> {
        let field = |name: &str| format!("line[{index}] ({}).{name}", line.name);
        let bad = |name: &str, reason: &str| {
            Err(SimError::InvalidParameter {
                field: field(name),
                reason: reason.to_string(),
            })
        };
        let valid_name = !line.name.is_empty()
            && line
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !valid_name {
            return bad(
                "name",
                "must be non-empty ASCII letters, digits, '_' or '-'",
            );
        }
        if self.lines.iter().filter(|l| l.name == line.name).count() > 1 {
            return bad("name", "is used by more than one line");
        }
        if let Some(h) = line.hours
            && !(h.is_finite() && h > 0.0)
        {
            return bad("hours", "must be a positive number of hours");
        }
        if !(line.gain.is_finite() && line.gain > 0.0) {
            return bad(
                "gain",
                "must be positive (a sensor whose reading falls with the value is not modelled)",
            );
        }
        for (name, v) in [
            ("dead_time_s", line.dead_time_s),
            ("lag_s", line.lag_s),
            ("hysteresis", line.hysteresis),
            ("noise_sigma", line.noise_sigma),
            ("vibration_noise", line.vibration_noise),
            ("drift_per_hour", line.drift_per_hour.abs()),
            ("reset_interval_hours", line.reset_interval_hours),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, "must be zero or positive");
            }
        }
        if !(line.thermal_transient_tau_s.is_finite() && line.thermal_transient_tau_s > 0.0) {
            return bad("thermal_transient_tau_s", "must be positive");
        }
        if !(line.noise_ar.is_finite() && (0.0..1.0).contains(&line.noise_ar)) {
            return bad("noise_ar", "must lie in [0, 1)");
        }
        for (name, v) in [
            ("offset", line.offset),
            ("nonlinearity", line.nonlinearity),
            ("thermal_coupling", line.thermal_coupling),
            ("thermal_ref_c", line.thermal_ref_c),
            ("thermal_transient", line.thermal_transient),
        ] {
            if !v.is_finite() {
                return bad(name, "must be finite");
            }
        }
        let n = self.samples_of(line) as f64;
        let shortest = self
            .split
            .train
            .min(self.split.validation)
            .min(self.split.test);
        if (n * shortest).floor() < MIN_SAMPLES_PER_PART as f64 {
            return Err(SimError::LineTooShort {
                line: line.name.clone(),
                samples: n as usize,
                needed: (MIN_SAMPLES_PER_PART as f64 / shortest).ceil() as usize,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_benchmark_has_source_and_five_targets() {
        let b = Plant::builtin();
        let names: Vec<&str> = b.lines.iter().map(|l| l.name.as_str()).collect();
        assert_eq!(names, ["S", "T1", "T2", "T3", "T4", "T5"]);
        assert_eq!(b.samples_of(b.line("S").unwrap()), 129_600);
        assert_eq!(b.samples_of(b.line("T3").unwrap()), 43_200);
    }

    #[test]
    fn t1_differs_from_source_by_gain_and_offset_only() {
        let b = Plant::builtin();
        let s = b.line("S").unwrap();
        let mut t1 = b.line("T1").unwrap().clone();
        assert!(t1.gain != s.gain && t1.offset != s.offset);
        t1.name = s.name.clone();
        t1.role = s.role;
        t1.gain = s.gain;
        t1.offset = s.offset;
        assert_eq!(&t1, s);
    }

    #[test]
    fn t4_has_the_largest_lag_and_hysteresis() {
        let b = Plant::builtin();
        let t4 = b.line("T4").unwrap();
        for l in b.lines.iter().filter(|l| l.name != "T4") {
            assert!(
                t4.lag_s + t4.dead_time_s > l.lag_s + l.dead_time_s,
                "{}",
                l.name
            );
            assert!(t4.hysteresis > l.hysteresis, "{}", l.name);
        }
    }

    #[test]
    fn toml_round_trip_is_exact() {
        let b = Plant::builtin();
        let again = Plant::from_toml_str(&b.to_toml_string(), Path::new("x")).unwrap();
        assert_eq!(b, again);
    }

    #[test]
    fn invalid_parameters_name_the_field() {
        let text = DEFAULT_LINES_TOML.replacen("lag_s = 36.0", "lag_s = -1.0", 1);
        let err = Plant::from_toml_str(&text, Path::new("x")).unwrap_err();
        match err {
            SimError::InvalidParameter { field, .. } => assert_eq!(field, "line[4] (T4).lag_s"),
            other => panic!("unexpected {other:?}"),
        }
        let text = DEFAULT_LINES_TOML.replacen("test = 0.3", "test = 0.4", 1);
        assert!(matches!(
            Plant::from_toml_str(&text, Path::new("x")),
            Err(SimError::InvalidParameter { field, .. }) if field == "split"
        ));
        let text = DEFAULT_LINES_TOML.replacen("gain = 0.88", "gian = 0.88", 1);
        assert!(matches!(
            Plant::from_toml_str(&text, Path::new("x")),
            Err(SimError::Parse { .. })
        ));
    }
}

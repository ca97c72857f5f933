//! What `check` says about each column: robust statistics (median, scaled median absolute
//! deviation), the readings beyond a robust z of [`OUTLIER_Z`] (a sentinel the schema does not
//! list, a unit slip, a glitch: one of them widens the integer ranges of a blob), and stuck
//! channels (no spread at all). Robust because one wild value moves a mean and a standard
//! deviation as far as it likes and these not at all.

use serde::Serialize;

use super::Series;
use crate::stats::median_and_robust_sd;

/// Readings further than this many robust standard deviations (1.4826 x MAD) from the median
/// are outliers.
pub const OUTLIER_Z: f64 = 20.0;
/// Outliers are flagged as glitches when they are at most this many per thousand values (more
/// are a mode of the process, unless they repeat one value: a sentinel).
pub const ISOLATED_PER_MILLE: usize = 2;

/// Largest magnitude the edge engines read: readings and outputs cross the firmware
/// interface as Q16.16 (`firmware_core::fixed`), so engineering values must stay within
/// `i32::MAX / 2^16`.
pub const EDGE_MAX_ABS: f64 = 32_767.0;

/// One column's robust profile.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ColumnProfile {
    /// Column (channel name, or `reference`).
    pub name: String,
    /// Values present.
    pub values: usize,
    /// Median.
    pub median: f64,
    /// 1.4826 x the median absolute deviation (the standard deviation of normal data).
    pub robust_sd: f64,
    /// Smallest and largest value.
    pub range: [f64; 2],
    /// Values beyond [`OUTLIER_Z`] robust standard deviations.
    pub outliers: usize,
    /// The most extreme of them.
    pub worst: Option<f64>,
    /// One value most of the outliers share (at least ten times): a sentinel, not a glitch.
    pub repeated: Option<f64>,
    /// No spread: every value (nearly) the same.
    pub stuck: bool,
    /// The largest-magnitude value that is not an outlier, when it is beyond
    /// [`EDGE_MAX_ABS`]: the column's bulk is out of the edge engines' reach.
    pub beyond_edge: Option<f64>,
}

impl ColumnProfile {
    fn of(name: &str, values: &[f64]) -> ColumnProfile {
        let (median, robust_sd) = median_and_robust_sd(values);
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let spread = max - min;
        // Stuck: no spread beyond rounding of the values' own magnitude.
        let stuck = !values.is_empty() && spread <= 1e-9 * median.abs().max(1.0);
        let far = |v: f64| robust_sd > 0.0 && (v - median).abs() > OUTLIER_Z * robust_sd;
        let outliers = values.iter().filter(|&&v| far(v)).count();
        let worst = values
            .iter()
            .copied()
            .filter(|&v| far(v))
            .max_by(|a, b| (a - median).abs().total_cmp(&(b - median).abs()));
        let mut far_values: Vec<f64> = values.iter().copied().filter(|&v| far(v)).collect();
        far_values.sort_by(f64::total_cmp);
        let repeated = far_values
            .chunk_by(|a, b| a == b)
            .max_by_key(|run| run.len())
            .filter(|run| run.len() >= 10 && 2 * run.len() >= outliers)
            .map(|run| run[0]);
        let beyond_edge = values
            .iter()
            .copied()
            .filter(|&v| !far(v) && v.abs() > EDGE_MAX_ABS)
            .max_by(|a, b| a.abs().total_cmp(&b.abs()));
        ColumnProfile {
            beyond_edge,
            name: name.into(),
            values: values.len(),
            median,
            robust_sd,
            range: [min, max],
            outliers,
            worst,
            repeated,
            stuck,
        }
    }

    /// What is wrong with the column, for `check`'s warnings.
    pub fn warning(&self) -> Option<String> {
        if let Some(v) = self.beyond_edge {
            return Some(format!(
                "column \"{}\" reaches {v:e}, beyond the ±{EDGE_MAX_ABS} the edge engines read (they take engineering values as Q16.16): a model of it trains on the host but cannot be exported; convert the column to a larger unit (kPa, not Pa) in the file",
                self.name
            ));
        }
        if self.stuck {
            return Some(format!(
                "column \"{}\" is stuck: every value is {} (a disconnected or frozen channel carries no information; fix it or leave it out of the schema)",
                self.name, self.median as f32
            ));
        }
        if let Some(v) = self.repeated {
            return Some(format!(
                "column \"{}\": the value {v} appears {} time(s) far beyond the others (median {:.4}, robust sd {:.4}): a missing-value sentinel? list it in the schema's [format] missing = [...]",
                self.name, self.outliers, self.median, self.robust_sd
            ));
        }
        // A few isolated values are glitches; more are a mode of the process (a regime with
        // larger values, such as vibration bursts), not an error.
        let isolated = self.outliers * 1000 <= self.values.max(1) * ISOLATED_PER_MILLE;
        self.worst.filter(|_| isolated).map(|w| {
            format!(
                "column \"{}\": {} value(s) beyond {OUTLIER_Z} robust standard deviations of the median {:.4} (robust sd {:.4}), the worst {w}: a sentinel the schema does not list ([format] missing = [...]), a unit slip or a glitch; one such value widens the blob's integer ranges",
                self.name, self.outliers, self.median, self.robust_sd
            )
        })
    }
}

/// The values of `values` that are isolated outliers by `check`'s rule (beyond [`OUTLIER_Z`]
/// robust standard deviations, at most [`ISOLATED_PER_MILLE`] per thousand, or repeating
/// one value): their indices. A process mode (many such values) gives none.
pub fn isolated_outliers(values: &[f64]) -> Vec<usize> {
    let p = ColumnProfile::of("", values);
    if p.warning().is_none() || p.stuck {
        return Vec::new();
    }
    values
        .iter()
        .enumerate()
        .filter(|(_, v)| (*v - p.median).abs() > OUTLIER_Z * p.robust_sd)
        .map(|(i, _)| i)
        .collect()
}

/// The profile of every input channel and of the reference.
pub fn profile(series: &Series) -> Vec<ColumnProfile> {
    let mut out: Vec<ColumnProfile> = series
        .channel_names
        .iter()
        .zip(&series.inputs)
        .map(|(name, col)| {
            let v: Vec<f64> = col.iter().map(|&x| f64::from(x)).collect();
            ColumnProfile::of(name, &v)
        })
        .collect();
    let refs: Vec<f64> = series
        .reference
        .iter()
        .flatten()
        .map(|&r| f64::from(r))
        .collect();
    if !refs.is_empty() {
        out.push(ColumnProfile::of("reference", &refs));
    }
    out
}

/// The one stratum every reference falls in, if they all do (a model validated on one
/// operating regime says nothing of the others).
pub fn references_in_one_stratum(series: &Series) -> Option<String> {
    let mut codes = series
        .reference
        .iter()
        .zip(&series.strata.codes)
        .filter(|(r, _)| r.is_some())
        .map(|(_, &c)| c);
    let first = codes.next()?;
    if series.strata.names.len() > 1 && codes.all(|c| c == first) {
        series.strata.names.get(usize::from(first)).cloned()
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_wild_value_is_an_outlier_and_a_constant_column_is_stuck() {
        let mut v: Vec<f64> = (0..1000).map(|i| 3.0 + 0.01 * f64::from(i % 50)).collect();
        v[500] = 10_000.0;
        let p = ColumnProfile::of("raw", &v);
        assert_eq!(p.outliers, 1);
        assert_eq!(p.worst, Some(10_000.0));
        assert!(!p.stuck);
        assert!(p.warning().unwrap().contains("1 value(s) beyond 20"));
        assert!((p.median - 3.245).abs() < 0.01, "{}", p.median);
        let clean = ColumnProfile::of("raw", &v[..500]);
        assert_eq!((clean.outliers, clean.warning()), (0, None));
        // A burst regime of 3 % of the rows is a mode, not a glitch; a repeated -200 is a
        // sentinel.
        let mut bursts = v[..500].to_vec();
        bursts.extend((0..15).map(|i| 50.0 + f64::from(i)));
        assert!(ColumnProfile::of("vib", &bursts).warning().is_none());
        let mut sentinel = v[..500].to_vec();
        sentinel.extend([-200.0; 40]);
        let w = ColumnProfile::of("raw", &sentinel).warning().unwrap();
        assert!(w.contains("-200 appears 40 time(s)"), "{w}");
        let stuck = ColumnProfile::of("vib", &[0.7; 100]);
        assert!(stuck.stuck && stuck.warning().unwrap().contains("stuck"));
        // A column in Pa (around 1e5) is beyond the edge engines' Q16.16 reach; one glitch of
        // 1e6 among tens is an outlier (export bridges it), not a reason to rescale.
        let pa: Vec<f64> = v[..500].iter().map(|x| 1e5 + 100.0 * x).collect();
        let w = ColumnProfile::of("p", &pa).warning().unwrap();
        assert!(w.contains("beyond the ±32767") && w.contains("kPa"), "{w}");
        let mut glitch = v[..500].to_vec();
        glitch[7] = 1e6;
        let p = ColumnProfile::of("raw", &glitch);
        assert_eq!(p.beyond_edge, None);
        assert!(p.warning().unwrap().contains("1 value(s) beyond 20"));
    }
}

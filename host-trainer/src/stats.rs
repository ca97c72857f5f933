//! Shared maths with no dependency on anything else of ours: quantiles, RMSE, a straight-line
//! least-squares fit. Data, metrics, plots, the classical corrections, the study and the export
//! tool all use these, so they live in a leaf where nothing can import back.

/// Quantile by linear interpolation (`q` in [0, 1]); NaN for an empty slice.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// The median of `values` and their robust standard deviation, 1.4826 times the median
/// absolute deviation (the standard deviation of normal data); NaN for an empty slice.
pub fn median_and_robust_sd(values: &[f64]) -> (f64, f64) {
    let median = quantile(values, 0.5);
    let deviations: Vec<f64> = values.iter().map(|v| (v - median).abs()).collect();
    (median, 1.4826 * quantile(&deviations, 0.5))
}

/// Root mean square of `errors`; NaN when there are none.
pub fn rmse_of(errors: impl Iterator<Item = f64>) -> f64 {
    let (n, s) = errors.fold((0usize, 0.0), |(n, s), e| (n + 1, s + e * e));
    if n == 0 {
        f64::NAN
    } else {
        (s / n as f64).sqrt()
    }
}

/// Ordinary least squares `y = slope * x + intercept`.
pub fn ols(x: &[f64], y: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    let slope = sxy / sxx;
    (slope, my - slope * mx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_and_a_line_is_recovered() {
        let v = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert!((quantile(&v, 0.5) - 2.5).abs() < 1e-12);
        assert!(quantile(&[], 0.5).is_nan());
        assert!((rmse_of([3.0, -4.0].into_iter()) - (12.5f64).sqrt()).abs() < 1e-12);
        let x = [0.0, 1.0, 2.0, 3.0];
        let y: Vec<f64> = x.iter().map(|v| 2.0 * v - 1.0).collect();
        let (slope, intercept) = ols(&x, &y);
        assert!((slope - 2.0).abs() < 1e-12 && (intercept + 1.0).abs() < 1e-12);
    }
}

/// The level `values` exceed at a rate of `p` (a share of the values), extrapolated beyond the
/// data: an exponential tail fitted to the excesses over the values' 99th percentile (peaks
/// over a threshold, with the generalised Pareto shape taken as 0: light tails like those of
/// normalised residuals). Used to set an alarm for a budget rarer than the data can show
/// (one a day is one in 43,200 samples at 2 s). None when no value exceeds the 99th
/// percentile (too few or constant values).
pub fn tail_level(values: &[f64], p: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let anchor = quantile(values, 0.99);
    let excess: Vec<f64> = values
        .iter()
        .filter(|&&v| v > anchor)
        .map(|&v| v - anchor)
        .collect();
    if excess.is_empty() {
        return None;
    }
    Tail {
        anchor,
        share: excess.len() as f64 / values.len() as f64,
        scale: excess.iter().sum::<f64>() / excess.len() as f64,
    }
    .level(p)
}

/// An exponential tail: a share `share` of the values exceeds `anchor`, by `scale` on average.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tail {
    /// The level the tail starts at (the 99th percentile).
    pub anchor: f64,
    /// The share of values above it.
    pub share: f64,
    /// Their mean excess over it.
    pub scale: f64,
}

impl Tail {
    /// The level exceeded at a rate `p` (never below the anchor); None for a rate that is not
    /// positive.
    pub fn level(&self, p: f64) -> Option<f64> {
        if p.is_nan() || p <= 0.0 {
            return None;
        }
        Some(self.anchor + self.scale * (self.share / p).ln().max(0.0))
    }

    /// The rate at which the tail exceeds `level` (the inverse of [`Tail::level`] above the
    /// anchor; the share itself below it).
    pub fn rate(&self, level: f64) -> f64 {
        if self.scale <= 0.0 {
            return if level < self.anchor { self.share } else { 0.0 };
        }
        self.share * (-(level - self.anchor).max(0.0) / self.scale).exp()
    }
}

#[cfg(test)]
mod tail_tests {
    use super::tail_level;

    #[test]
    fn an_exponential_tail_is_extrapolated_to_its_own_quantile() {
        // Exponential values with mean 1: P(x > u) = exp(-u), so the level for p is -ln p.
        let n = 100_000;
        let values: Vec<f64> = (0..n)
            .map(|i| -((i as f64 + 0.5) / n as f64).ln())
            .collect();
        for p in [1e-3, 1e-5, 1e-7] {
            let level = tail_level(&values, p).unwrap();
            assert!((level - (-p.ln())).abs() < 0.05 * -p.ln(), "p {p}: {level}");
        }
        assert_eq!(tail_level(&[1.0; 50], 1e-5), None);
        assert_eq!(tail_level(&[], 1e-5), None);
        let t = super::Tail {
            anchor: 2.0,
            share: 0.01,
            scale: 0.5,
        };
        for p in [1e-3, 1e-6] {
            assert!((t.rate(t.level(p).unwrap()) - p).abs() < 1e-12 * p.max(1e-9) + 1e-15);
        }
        assert_eq!(t.rate(1.0), 0.01);
    }
}

/// Serde for figures that may be undefined: JSON has no NaN (serde_json writes it as `null`),
/// so a part with no referenced rows would write a run or report it could not read back. These
/// read `null` as NaN; use with `#[serde(deserialize_with = "...")]`.
pub mod nan_as_null {
    use serde::{Deserialize, Deserializer};

    /// One figure: `null` is NaN.
    pub fn one<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }

    /// A list of figures: each `null` is NaN.
    pub fn many<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Ok(Vec::<Option<f64>>::deserialize(d)?
            .into_iter()
            .map(|v| v.unwrap_or(f64::NAN))
            .collect())
    }
}

#[cfg(test)]
mod nan_tests {
    #[derive(serde::Serialize, serde::Deserialize)]
    struct Figures {
        #[serde(deserialize_with = "super::nan_as_null::one")]
        one: f64,
        #[serde(deserialize_with = "super::nan_as_null::many")]
        many: Vec<f64>,
    }

    #[test]
    fn undefined_figures_survive_a_round_trip_through_json() {
        let text = serde_json::to_string(&Figures {
            one: f64::NAN,
            many: vec![1.0, f64::NAN],
        })
        .unwrap();
        assert_eq!(text, r#"{"one":null,"many":[1.0,null]}"#);
        let back: Figures = serde_json::from_str(&text).unwrap();
        assert!(back.one.is_nan() && back.many[0] == 1.0 && back.many[1].is_nan());
    }
}

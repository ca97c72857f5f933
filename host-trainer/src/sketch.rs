//! A bounded-memory summary of a long stream of values: counts in logarithmic buckets a
//! thousandth of an octave wide, enough for the quantiles and the extrapolated tail that the
//! alarm thresholds need, however many hours of history are streamed through it (the memory
//! grows with the values' range in octaves, never with their number).

use std::collections::BTreeMap;

/// Mantissa bits kept in a bucket's key: buckets are 2^-10 of an octave wide, so a value is
/// represented within 0.07 % of itself.
const MANTISSA_BITS: u32 = 10;
const SHIFT: u32 = 52 - MANTISSA_BITS;

/// The bucket key of `v`: order-preserving (a larger value never has a smaller key), 0 for
/// zero, negative for negative values.
fn key(v: f64) -> i64 {
    let k = (v.abs().to_bits() >> SHIFT) as i64;
    if v < 0.0 { -k - 1 } else { k }
}

/// The value a bucket stands for: the middle of its range.
fn value_of(key: i64) -> f64 {
    let (sign, k) = if key < 0 {
        (-1.0, -key - 1)
    } else {
        (1.0, key)
    };
    if k == 0 {
        return 0.0;
    }
    let lo = f64::from_bits((k as u64) << SHIFT);
    let hi = f64::from_bits(((k + 1) as u64) << SHIFT);
    sign * 0.5 * (lo + hi)
}

/// Counts of values per bucket, with the exact count and extremes.
#[derive(Clone, Debug)]
pub struct Sketch {
    buckets: BTreeMap<i64, u64>,
    count: u64,
    max: f64,
    min: f64,
}

impl Default for Sketch {
    fn default() -> Self {
        Sketch::new()
    }
}

impl Sketch {
    /// An empty sketch.
    pub fn new() -> Self {
        Sketch {
            buckets: BTreeMap::new(),
            count: 0,
            max: f64::NEG_INFINITY,
            min: f64::INFINITY,
        }
    }

    /// Adds one value (a non-finite value is ignored).
    pub fn add(&mut self, v: f64) {
        if !v.is_finite() {
            return;
        }
        *self.buckets.entry(key(v)).or_default() += 1;
        self.count += 1;
        self.max = self.max.max(v);
        self.min = self.min.min(v);
    }

    /// Values added.
    pub fn len(&self) -> u64 {
        self.count
    }

    /// Whether no value was added.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The largest value added (exact); NaN when empty.
    pub fn max(&self) -> f64 {
        if self.is_empty() { f64::NAN } else { self.max }
    }

    /// The values `around - v` of every value `v` (the drop below a level): the same buckets
    /// in reverse order, so the result is as fine as the sketch.
    pub fn reflected(&self, around: f64) -> Sketch {
        let mut out = Sketch::new();
        for (&k, &c) in &self.buckets {
            *out.buckets.entry(key(around - value_of(k))).or_default() += c;
        }
        out.count = self.count;
        out.max = around - self.min;
        out.min = around - self.max;
        out
    }

    /// The value at rank `q` (in [0, 1]) of the sorted values, to the bucket's width (the
    /// same rank convention as [`crate::stats::quantile`]); NaN when empty.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.is_empty() {
            return f64::NAN;
        }
        let rank = (q.clamp(0.0, 1.0) * (self.count - 1) as f64).round() as u64;
        let mut seen = 0;
        for (&k, &c) in &self.buckets {
            seen += c;
            if seen > rank {
                return value_of(k).clamp(self.min, self.max);
            }
        }
        self.max
    }

    /// [`crate::stats::tail_level`] of the values added, from the buckets.
    pub fn tail_level(&self, p: f64) -> Option<f64> {
        self.tail().and_then(|t| t.level(p))
    }

    /// The exponential tail over the 99th percentile ([`crate::stats::Tail`]).
    pub fn tail(&self) -> Option<crate::stats::Tail> {
        if self.is_empty() {
            return None;
        }
        let anchor = self.quantile(0.99);
        let (mut n, mut sum) = (0u64, 0.0);
        for (&k, &c) in self.buckets.range(key(anchor) + 1..) {
            let v = value_of(k).min(self.max);
            if v > anchor {
                n += c;
                sum += c as f64 * (v - anchor);
            }
        }
        (n > 0).then(|| crate::stats::Tail {
            anchor,
            share: n as f64 / self.count as f64,
            scale: sum / n as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::{quantile, tail_level};

    #[test]
    fn keys_keep_the_order_and_buckets_are_narrow() {
        let vs = [-1e6, -3.5, -1e-3, 0.0, 1e-3, 1.0, 3.5, 1e6];
        for w in vs.windows(2) {
            assert!(key(w[0]) < key(w[1]), "{w:?}");
        }
        for v in [-12345.6, -1.0, 0.0, 0.25, 3.0, 1e9] {
            let r = value_of(key(v));
            assert!((r - v).abs() <= 1e-3 * v.abs(), "{v} -> {r}");
        }
    }

    #[test]
    fn quantiles_and_the_tail_match_the_exact_ones() {
        // A skewed stream with a long tail and a few negatives.
        let values: Vec<f64> = (0..200_000)
            .map(|i| -((i as f64 + 0.5) / 200_000.0).ln() * 40.0 - 5.0)
            .collect();
        let mut s = Sketch::new();
        values.iter().for_each(|&v| s.add(v));
        assert_eq!(s.len(), 200_000);
        for q in [0.0, 0.1, 0.5, 0.99, 1.0] {
            let (a, b) = (s.quantile(q), quantile(&values, q));
            assert!(
                (a - b).abs() <= 2e-3 * b.abs().max(1.0),
                "q {q}: {a} vs {b}"
            );
        }
        for p in [1e-4, 1e-6] {
            let (a, b) = (s.tail_level(p).unwrap(), tail_level(&values, p).unwrap());
            assert!((a - b).abs() <= 2e-3 * b.abs(), "p {p}: {a} vs {b}");
        }
        let drop = s.reflected(10.0);
        let exact: Vec<f64> = values.iter().map(|v| 10.0 - v).collect();
        let (a, b) = (drop.quantile(0.99), quantile(&exact, 0.99));
        assert!((a - b).abs() <= 2e-3 * b.abs().max(1.0), "{a} vs {b}");
        assert_eq!(
            drop.max(),
            10.0 - values.iter().copied().fold(f64::MAX, f64::min)
        );
        assert!(Sketch::new().quantile(0.5).is_nan());
        assert_eq!(Sketch::new().tail_level(1e-3), None);
    }

    #[test]
    fn memory_follows_the_range_not_the_count() {
        let mut s = Sketch::new();
        for i in 0..1_000_000u64 {
            s.add((i % 977) as f64 + 1.0);
        }
        // 977 distinct integers from 1 to 977: under ten octaves, at most 1024 buckets each.
        assert!(s.buckets.len() <= 977, "{}", s.buckets.len());
        assert_eq!(s.len(), 1_000_000);
    }
}

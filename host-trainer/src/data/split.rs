//! Chronological train / validation / test split.
//!
//! Time series must not be shuffled before splitting: a test position surrounded by training
//! positions would leak its neighbours' labels through the model's context. The parts are
//! contiguous and in time order; the simulator schedules its regimes with the same
//! [`part_lengths`], so every regime appears in every part of a simulated line.

use serde::{Deserialize, Serialize};
use std::ops::Range;

/// Chronological split fractions (train, validation, test), summing to one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitFractions {
    /// Leading part used for fitting.
    pub train: f64,
    /// Middle part used for model selection and early stopping.
    pub validation: f64,
    /// Final part, only for test figures.
    pub test: f64,
}

impl Default for SplitFractions {
    fn default() -> Self {
        SplitFractions {
            train: 0.6,
            validation: 0.1,
            test: 0.3,
        }
    }
}

/// Sample counts of the three parts of a series of `n` samples.
///
/// Train and validation are rounded down and test takes the rest, so the parts tile `0..n`.
pub fn part_lengths(n: usize, split: &SplitFractions) -> [usize; 3] {
    let train = (n as f64 * split.train).floor() as usize;
    let validation = (n as f64 * split.validation).floor() as usize;
    [train, validation, n - train - validation]
}

/// Index ranges of the three parts.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Split {
    /// Leading part.
    pub train: Range<usize>,
    /// Middle part.
    pub validation: Range<usize>,
    /// Final part.
    pub test: Range<usize>,
}

impl Split {
    /// Splits `0..n` chronologically.
    pub fn chronological(n: usize, fractions: &SplitFractions) -> Split {
        let [a, b, _] = part_lengths(n, fractions);
        Split {
            train: 0..a,
            validation: a..a + b,
            test: a + b..n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_tile_the_series_in_order() {
        for n in [0, 1, 7, 10, 43_200, 129_601] {
            let s = Split::chronological(n, &SplitFractions::default());
            assert_eq!(s.train.start, 0);
            assert_eq!(s.train.end, s.validation.start);
            assert_eq!(s.validation.end, s.test.start);
            assert_eq!(s.test.end, n);
        }
        let s = Split::chronological(1000, &SplitFractions::default());
        assert_eq!(
            (s.train.len(), s.validation.len(), s.test.len()),
            (600, 100, 300)
        );
    }
}

//! One line's data in memory, column by column, as read through a schema.

use std::ops::Range;
use std::path::PathBuf;

/// A text column stored as small integer codes (regimes, devices).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Categorical {
    /// Distinct values; `codes` index into it.
    pub names: Vec<String>,
    /// One code per row.
    pub codes: Vec<u16>,
}

impl Categorical {
    /// Code of `name`, if the column has it.
    pub fn code_of(&self, name: &str) -> Option<u16> {
        self.names.iter().position(|n| n == name).map(|i| i as u16)
    }

    /// Name of the value at `row`.
    pub fn name_at(&self, row: usize) -> &str {
        &self.names[usize::from(self.codes[row])]
    }
}

/// One line's time series.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// The file it came from.
    pub source: PathBuf,
    /// Time of every row, seconds (datetimes: since the Unix epoch).
    pub time_s: Vec<f64>,
    /// Nominal sampling interval: the median time step, seconds.
    pub dt_s: f64,
    /// Input channel names: principal, temperature, then the auxiliaries.
    pub channel_names: Vec<String>,
    /// Input channels, one vector per channel, in `channel_names` order.
    pub inputs: Vec<Vec<f32>>,
    /// Reference value of every row; `None` where the cell was empty (unlabeled).
    pub reference: Vec<Option<f32>>,
    /// Operating strata: the regime column, or strata derived from the operating variables.
    pub strata: Categorical,
    /// True when `strata` was derived rather than read.
    pub strata_derived: bool,
    /// Device of every row, when the schema names a device column.
    pub device: Option<Categorical>,
    /// Maximal runs of rows without a gap (a step over 1.5 `dt_s` starts a new segment).
    pub segments: Vec<Range<usize>>,
    /// Rows of the file left out because an input cell was missing (each makes a gap).
    pub rows_without_inputs: usize,
}

impl Series {
    /// Number of rows.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// True when the series has no rows.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }

    /// The principal channel (the reading being calibrated).
    pub fn principal(&self) -> &[f32] {
        &self.inputs[0]
    }

    /// The temperature channel.
    pub fn temperature(&self) -> &[f32] {
        &self.inputs[1]
    }

    /// Number of input channels.
    pub fn channels(&self) -> usize {
        self.inputs.len()
    }

    /// The first row of every row's gap-free segment.
    pub fn segment_starts(&self) -> Vec<usize> {
        let mut out = vec![0; self.len()];
        for seg in &self.segments {
            for r in seg.clone() {
                out[r] = seg.start;
            }
        }
        out
    }

    /// Rows inside `range` that carry a reference value.
    pub fn referenced_in(&self, range: std::ops::Range<usize>) -> impl Iterator<Item = usize> + '_ {
        range.filter(|&i| self.reference[i].is_some())
    }
}

/// Median of the positive steps of `time_s` and the gap-free segments it implies.
pub fn sampling(time_s: &[f64]) -> (f64, Vec<Range<usize>>) {
    let mut steps: Vec<f64> = time_s.windows(2).map(|w| w[1] - w[0]).collect();
    if steps.is_empty() {
        return (0.0, vec![0..time_s.len()]);
    }
    steps.sort_by(f64::total_cmp);
    let dt = steps[steps.len() / 2];
    (dt, segments_at(time_s, dt))
}

/// Maximal runs of `time_s` without a step over 1.5 `dt_s` (none for no rows).
pub fn segments_at(time_s: &[f64], dt_s: f64) -> Vec<Range<usize>> {
    let mut segments = Vec::new();
    let mut start = 0;
    for i in 1..time_s.len() {
        if time_s[i] - time_s[i - 1] > 1.5 * dt_s {
            segments.push(start..i);
            start = i;
        }
    }
    if !time_s.is_empty() {
        segments.push(start..time_s.len());
    }
    segments
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_step_and_gaps() {
        let t = [0.0, 2.0, 4.0, 6.0, 20.0, 22.0, 24.0];
        let (dt, seg) = sampling(&t);
        assert_eq!(dt, 2.0);
        assert_eq!(seg, vec![0..4, 4..7]);
        let (_, seg) = sampling(&[5.0]);
        assert_eq!(seg, vec![0..1]);
    }
}

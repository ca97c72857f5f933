//! Training and inference batches: fixed-length causal chunks cut from a prepared line.
//!
//! A chunk yields `n` outputs and carries `receptive_field - 1` samples of context before
//! them (zeros before the series start). Training chunks start their outputs at multiples of
//! the model's dilation period, so every chunk of a batch shares one attention mask. Gaps in
//! the time column are not cut at here: a training chunk across a gap sees pre-gap context
//! (inference, `predict`, uses the data pipeline's gap-aware chunks instead).

use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use std::ops::Range;

use crate::data::{NormStats, Series, Split, SplitFractions};

/// One line ready for the model: normalised, row-major, with its split and strata.
#[derive(Clone, Debug)]
pub struct Prepared {
    /// Line name (file stem).
    pub name: String,
    /// Normalised inputs, row-major `[rows, channels]`.
    pub inputs: Vec<f32>,
    /// Input channels.
    pub channels: usize,
    /// Normalised reference (0 where there is none).
    pub reference: Vec<f32>,
    /// Rows with a reference value.
    pub has_ref: Vec<bool>,
    /// Stratum of every row, as an index into the run's stratum names.
    pub strata: Vec<u16>,
    /// Chronological split.
    pub split: Split,
    /// Gap-free runs of rows (see `Series::segments`).
    pub segments: Vec<Range<usize>>,
}

impl Prepared {
    /// Normalises `series` with `norm`; strata are re-coded into `strata_names` (names the
    /// list lacks get `u16::MAX`, which alignment ignores).
    pub fn new(name: &str, series: &Series, norm: &NormStats, strata_names: &[String]) -> Prepared {
        let n = series.len();
        let c = series.channels();
        let normed = norm.apply(series);
        let mut inputs = vec![0.0f32; n * c];
        for (ch, values) in normed.iter().enumerate() {
            for (row, &v) in values.iter().enumerate() {
                inputs[row * c + ch] = v;
            }
        }
        let remap: Vec<u16> = series
            .strata
            .names
            .iter()
            .map(|s| {
                strata_names
                    .iter()
                    .position(|n| n == s)
                    .map_or(u16::MAX, |i| i as u16)
            })
            .collect();
        Prepared {
            name: name.to_string(),
            inputs,
            channels: c,
            reference: series
                .reference
                .iter()
                .map(|r| r.map_or(0.0, |v| norm.normalize_reference(v)))
                .collect(),
            has_ref: series.reference.iter().map(Option::is_some).collect(),
            strata: series
                .strata
                .codes
                .iter()
                .map(|&c| remap[usize::from(c)])
                .collect(),
            split: Split::chronological(n, &SplitFractions::default()),
            segments: series.segments.clone(),
        }
    }

    /// Rows.
    pub fn len(&self) -> usize {
        self.has_ref.len()
    }

    /// True when the line has no rows.
    pub fn is_empty(&self) -> bool {
        self.has_ref.is_empty()
    }

    /// The model input of a data-pipeline chunk: its rows, flattened.
    pub fn chunk_input(&self, chunk: &crate::data::Chunk) -> Vec<f32> {
        let c = self.channels;
        let rows = chunk.input();
        self.inputs[rows.start * c..rows.end * c].to_vec()
    }

    /// Input rows `start..start + len` (negative or past-the-end rows are zeros), flattened.
    pub fn window(&self, start: i64, len: usize) -> Vec<f32> {
        let c = self.channels;
        let mut out = vec![0.0f32; len * c];
        for i in 0..len {
            let row = start + i as i64;
            if row >= 0 && (row as usize) < self.len() {
                let r = row as usize;
                out[i * c..(i + 1) * c].copy_from_slice(&self.inputs[r * c..(r + 1) * c]);
            }
        }
        out
    }
}

/// A batch of equally long chunks.
#[derive(Clone, Debug)]
pub struct Batch {
    /// Inputs `[batch, context + n, channels]`.
    pub x: Tensor<3>,
    /// Absolute index of the first input row (shared by the batch modulo the dilation period).
    pub start: i64,
    /// Normalised reference at the outputs `[batch, n]`.
    pub y: Tensor<2>,
    /// 1 where the output carries a label used by the loss `[batch, n]`.
    pub mask: Tensor<2>,
    /// Normalised temperature channel at the outputs `[batch, n]`.
    pub temp: Tensor<2>,
    /// Stratum of every output, row-major `[batch * n]`.
    pub strata: Vec<u16>,
    /// Outputs per chunk.
    pub n: usize,
    /// Context rows before the outputs.
    pub context: usize,
}

/// Builds a batch whose chunks output the rows `o..o + n` for each `o` in `out_starts`;
/// `labels` says which rows the loss may use.
pub fn make_batch(
    p: &Prepared,
    out_starts: &[usize],
    n: usize,
    receptive_field: usize,
    labels: &[bool],
    device: &Device,
) -> Batch {
    let context = receptive_field - 1;
    let len = context + n;
    let b = out_starts.len();
    let mut x = Vec::with_capacity(b * len * p.channels);
    let (mut y, mut mask, mut temp, mut strata) = (
        Vec::with_capacity(b * n),
        Vec::with_capacity(b * n),
        Vec::with_capacity(b * n),
        Vec::with_capacity(b * n),
    );
    for &o in out_starts {
        x.extend(p.window(o as i64 - context as i64, len));
        for r in o..o + n {
            let inside = r < p.len();
            y.push(if inside { p.reference[r] } else { 0.0 });
            mask.push(if inside && labels[r] && p.has_ref[r] {
                1.0
            } else {
                0.0
            });
            temp.push(if inside {
                p.inputs[r * p.channels + 1]
            } else {
                0.0
            });
            strata.push(if inside { p.strata[r] } else { u16::MAX });
        }
    }
    let start = out_starts.first().map_or(0, |&o| o as i64 - context as i64);
    Batch {
        x: Tensor::from_data(TensorData::new(x, [b, len, p.channels]), device),
        start,
        y: Tensor::from_data(TensorData::new(y, [b, n]), device),
        mask: Tensor::from_data(TensorData::new(mask, [b, n]), device),
        temp: Tensor::from_data(TensorData::new(temp, [b, n]), device),
        strata,
        n,
        context,
    }
}

/// Random output starts inside `part` at multiples of `period` (so a batch shares its
/// attention mask), each leaving room for `n` outputs; a part shorter than `n` gives its start.
pub fn sample_starts(
    part: &Range<usize>,
    n: usize,
    period: usize,
    count: usize,
    rng: &mut impl Rng,
) -> Vec<usize> {
    let first = part.start.div_ceil(period) * period;
    let last = part.end.saturating_sub(n);
    if last < first {
        return vec![part.start - part.start % period; count];
    }
    let choices = (last - first) / period + 1;
    (0..count)
        .map(|_| first + period * rng.random_range(0..choices))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn starts_are_aligned_and_inside() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let s = sample_starts(&(100..1000), 64, 16, 50, &mut rng);
        assert!(s.iter().all(|&o| o % 16 == 0 && o >= 100 && o + 64 <= 1000));
        assert_eq!(sample_starts(&(3..20), 64, 16, 2, &mut rng), vec![0, 0]);
    }
}

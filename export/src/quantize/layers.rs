//! The quantized layers before they are borrowed into a payload: float weights taken from
//! burn, pruned, quantized to int8 rows with per-row requantization multipliers; per-channel
//! maps.

use burn::tensor::Tensor;
use firmware_core::layers::{I32s, Linear, Matrix, Mults, PerChannel};
use firmware_core::quant::Multiplier;

/// Values of a float tensor.
pub fn values<const N: usize>(t: Tensor<N>) -> Vec<f64> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .unwrap_or_default()
        .into_iter()
        .map(f64::from)
        .collect()
}

pub(super) fn le16(v: &[i16]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub(super) fn le32(v: &[i32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub(super) fn mults(v: &[Multiplier]) -> Vec<u8> {
    v.iter()
        .flat_map(|m| {
            let mut b = m.multiplier.to_le_bytes().to_vec();
            b.push(m.shift as u8);
            b
        })
        .collect()
}

pub(super) fn round_i32(v: f64) -> i32 {
    v.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

/// A real linear map `out[r] = sum_j w[r][j] x[j] + b[r]`, row-major, before quantization.
#[derive(Clone, Debug, PartialEq)]
pub struct RealLinear {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Weights `[rows, cols]`.
    pub w: Vec<f64>,
    /// Bias per row.
    pub b: Vec<f64>,
}

impl RealLinear {
    /// burn's `Linear` (weight stored `[in, out]`).
    pub fn of(l: &burn::nn::Linear) -> RealLinear {
        let [cols, rows] = l.weight.dims();
        let wt = values(l.weight.val());
        let mut w = vec![0.0; rows * cols];
        for j in 0..cols {
            for r in 0..rows {
                w[r * cols + j] = wt[j * rows + r];
            }
        }
        let b = l
            .bias
            .as_ref()
            .map_or_else(|| vec![0.0; rows], |b| values(b.val()));
        RealLinear { rows, cols, w, b }
    }

    /// `self(gamma * n + beta)`: a layer norm's affine part folded into this layer.
    pub fn after_norm(mut self, norm: &burn::nn::LayerNorm) -> RealLinear {
        let gamma = values(norm.gamma.val());
        let beta = norm
            .beta
            .as_ref()
            .map_or_else(|| vec![0.0; self.cols], |b| values(b.val()));
        for r in 0..self.rows {
            let row = &mut self.w[r * self.cols..(r + 1) * self.cols];
            self.b[r] += row.iter().zip(&beta).map(|(w, b)| w * b).sum::<f64>();
            for (w, g) in row.iter_mut().zip(&gamma) {
                *w *= g;
            }
        }
        self
    }

    /// A one-output layer with the device's `gain` and `offset` folded in: `gain (w x + b) +
    /// offset`.
    pub fn with_gain(mut self, gain: f64, offset: f64) -> RealLinear {
        for w in self.w.iter_mut() {
            *w *= gain;
        }
        if let Some(b) = self.b.first_mut() {
            *b = gain * *b + offset;
        }
        self
    }

    /// Rows `range` only.
    pub fn rows(&self, range: std::ops::Range<usize>) -> RealLinear {
        RealLinear {
            rows: range.len(),
            cols: self.cols,
            w: self.w[range.start * self.cols..range.end * self.cols].to_vec(),
            b: self.b[range].to_vec(),
        }
    }

    /// Which weights magnitude pruning at `sparsity` keeps (row-major, like `w`): all but
    /// the `sparsity` share of smallest magnitudes.
    pub fn keep_mask(&self, sparsity: f64) -> Vec<bool> {
        let mut keep = vec![true; self.w.len()];
        if sparsity <= 0.0 || self.w.is_empty() {
            return keep;
        }
        let mut order: Vec<usize> = (0..self.w.len()).collect();
        // Smallest magnitude first; ties in index order, so the mask is deterministic.
        order.sort_by(|&a, &b| self.w[a].abs().total_cmp(&self.w[b].abs()).then(a.cmp(&b)));
        let k = ((sparsity.min(1.0) * self.w.len() as f64).floor() as usize).min(self.w.len());
        for &i in &order[..k] {
            keep[i] = false;
        }
        keep
    }

    /// Zeroes the `sparsity` share of smallest-magnitude weights (magnitude pruning).
    pub fn prune(&mut self, sparsity: f64) {
        let keep = self.keep_mask(sparsity);
        for (w, keep) in self.w.iter_mut().zip(keep) {
            if !keep {
                *w = 0.0;
            }
        }
    }
}

/// An owned quantized linear layer (what a blob's [`Linear`] borrows).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QLinear {
    rows: u16,
    cols: u16,
    values: Vec<u8>,
    mask: Vec<u8>,
    row_start: Vec<u8>,
    bias: Vec<u8>,
    mult: Vec<u8>,
}

impl QLinear {
    /// Quantizes `l` whose column `j` has input scale `col_scale[j]` into outputs of scale
    /// `out_scale[r]`; stores the matrix pruned when that is smaller.
    pub fn new(l: &RealLinear, col_scale: &[f64], out_scale: &[f64]) -> QLinear {
        let (w, bias, m) = quantize_rows(l, |_, j| col_scale[j], |r| out_scale[r]);
        let dense_len = l.rows * l.cols;
        let stride = Matrix::mask_stride(l.cols);
        let nnz = w.iter().filter(|&&v| v != 0).count();
        let sparse_len = nnz + l.rows * stride + 4 * (l.rows + 1);
        let (values, mask, row_start) = if sparse_len < dense_len {
            let mut mask = vec![0u8; l.rows * stride];
            let mut values = Vec::with_capacity(nnz);
            let mut starts = vec![0i32];
            for r in 0..l.rows {
                for c in 0..l.cols {
                    let v = w[r * l.cols + c];
                    if v != 0 {
                        mask[r * stride + c / 8] |= 1 << (c % 8);
                        values.push(v as u8);
                    }
                }
                starts.push(values.len() as i32);
            }
            (values, mask, le32(&starts))
        } else {
            (w.iter().map(|&v| v as u8).collect(), Vec::new(), Vec::new())
        };
        QLinear {
            rows: l.rows as u16,
            cols: l.cols as u16,
            values,
            mask,
            row_start,
            bias: le32(&bias),
            mult: mults(&m),
        }
    }

    /// The borrowed view stored in the blob.
    pub fn view(&self) -> Linear<'_> {
        Linear {
            w: Matrix {
                rows: self.rows,
                cols: self.cols,
                values: &self.values,
                mask: &self.mask,
                row_start: I32s(&self.row_start),
            },
            bias: I32s(&self.bias),
            mult: Mults(&self.mult),
        }
    }
}

/// Per-row int8 quantization: weight scale `max |w s_in| / 127` per row, bias in accumulator
/// units, multiplier `row scale / s_out`.
pub(super) fn quantize_rows(
    l: &RealLinear,
    col_scale: impl Fn(usize, usize) -> f64,
    out_scale: impl Fn(usize) -> f64,
) -> (Vec<i8>, Vec<i32>, Vec<Multiplier>) {
    let mut w = vec![0i8; l.rows * l.cols];
    let mut bias = Vec::with_capacity(l.rows);
    let mut m = Vec::with_capacity(l.rows);
    for r in 0..l.rows {
        let eff: Vec<f64> = (0..l.cols)
            .map(|j| l.w[r * l.cols + j] * col_scale(r, j))
            .collect();
        let max = eff.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let unit = if max > 0.0 { max / 127.0 } else { 1e-12 };
        for j in 0..l.cols {
            w[r * l.cols + j] = (eff[j] / unit).round().clamp(-127.0, 127.0) as i8;
        }
        bias.push(round_i32(l.b[r] / unit));
        m.push(Multiplier::from_real(unit / out_scale(r)));
    }
    (w, bias, m)
}

/// An owned per-channel layer (depthwise convolution or layer-norm affine).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct QPerChannel {
    channels: u16,
    taps: u16,
    w: Vec<u8>,
    bias: Vec<u8>,
    mult: Vec<u8>,
}

impl QPerChannel {
    /// `l` has one row per channel and one column per tap; channel `r` has input scale
    /// `in_scale[r]` and output scale `out_scale[r]`.
    pub fn new(l: &RealLinear, in_scale: &[f64], out_scale: &[f64]) -> QPerChannel {
        let (w, bias, m) = quantize_rows(l, |r, _| in_scale[r], |r| out_scale[r]);
        QPerChannel {
            channels: l.rows as u16,
            taps: l.cols as u16,
            w: w.iter().map(|&v| v as u8).collect(),
            bias: le32(&bias),
            mult: mults(&m),
        }
    }

    /// The borrowed view stored in the blob.
    pub fn view(&self) -> PerChannel<'_> {
        PerChannel {
            channels: self.channels,
            taps: self.taps,
            w: &self.w,
            bias: I32s(&self.bias),
            mult: Mults(&self.mult),
        }
    }
}

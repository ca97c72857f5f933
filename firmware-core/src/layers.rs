//! The network's integer layers as they sit in the blob, and how each is applied.
//!
//! Every array is a byte slice borrowed from the blob (little endian where wider than a
//! byte), so a blob in flash is used in place. The accessors never panic: an index outside
//! the slice reads as zero, and [`crate::model::Model::check`] has proved at load time that
//! every shape agrees, so that case does not arise for a loaded model.
//!
//! Conventions: activations are int16 with a real scale per tensor fixed at export; weights are
//! int8 with one scale per output row; a row's accumulator (int32 per block of
//! [`ACC_BLOCK`](crate::layers::ACC_BLOCK) columns, summed in int64) plus its int32 bias is requantized by that row's
//! [`Multiplier`](crate::quant::Multiplier) into the output's scale, so one multiplier carries `s_in * s_w / s_out`.
//! Layers whose inputs have different scales (a concatenation) have the ratio folded into
//! the weight columns at export, so the kernels never see more than one input scale.

use serde::{Deserialize, Serialize};

use crate::dsp;
use crate::lut;
use crate::quant::{Multiplier, saturate_i16};

/// Columns accumulated in int32 before spilling to int64: `512 * 127 * 32768 < 2^31`.
pub const ACC_BLOCK: usize = 512;

/// Inputs up to this many activations are packed in a small room (see [`Linear::rows_split`]).
const SMALL_INPUT: usize = 64;

/// A borrowed array of little-endian `i16`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct I16s<'a>(#[serde(borrow)] pub &'a [u8]);

/// A borrowed array of little-endian `i32`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct I32s<'a>(#[serde(borrow)] pub &'a [u8]);

/// A borrowed array of multipliers, five bytes each: the Q31 mantissa (LE) and the shift.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Mults<'a>(#[serde(borrow)] pub &'a [u8]);

impl I16s<'_> {
    /// Number of values.
    pub fn len(&self) -> usize {
        self.0.len() / 2
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Value `i`, or 0 past the end.
    #[inline]
    pub fn get(&self, i: usize) -> i16 {
        self.0
            .get(2 * i..2 * i + 2)
            .and_then(|b| <[u8; 2]>::try_from(b).ok())
            .map_or(0, i16::from_le_bytes)
    }
}

impl I32s<'_> {
    /// Number of values.
    pub fn len(&self) -> usize {
        self.0.len() / 4
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Value `i`, or 0 past the end.
    #[inline]
    pub fn get(&self, i: usize) -> i32 {
        self.0
            .get(4 * i..4 * i + 4)
            .and_then(|b| <[u8; 4]>::try_from(b).ok())
            .map_or(0, i32::from_le_bytes)
    }
}

impl Mults<'_> {
    /// Bytes per multiplier.
    pub const STRIDE: usize = 5;
    /// Number of multipliers.
    pub fn len(&self) -> usize {
        self.0.len() / Self::STRIDE
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Multiplier `i`, or zero past the end.
    #[inline]
    pub fn get(&self, i: usize) -> Multiplier {
        match self
            .0
            .get(Self::STRIDE * i..Self::STRIDE * i + Self::STRIDE)
        {
            Some(b) => Multiplier {
                multiplier: i32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                shift: b[4] as i8,
            },
            None => Multiplier {
                multiplier: 0,
                shift: 0,
            },
        }
    }
}

/// An int8 weight matrix `[rows, cols]`, dense or pruned.
///
/// Dense: `values` holds `rows * cols` bytes, row-major, and `mask` is empty. Pruned: `mask`
/// is a bitmap of the non-zero weights, `ceil(cols / 8)` bytes per row (bit `c % 8` of byte
/// `c / 8`), `values` holds only the non-zero weights in order and `row_start` the index of
/// each row's first value (`rows + 1` entries). The export tool picks whichever is smaller.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Matrix<'a> {
    /// Output rows.
    pub rows: u16,
    /// Input columns.
    pub cols: u16,
    /// The weights (int8 as bytes).
    #[serde(borrow)]
    pub values: &'a [u8],
    /// Non-zero bitmap, empty for a dense matrix.
    #[serde(borrow)]
    pub mask: &'a [u8],
    /// Start of each row in `values` for a pruned matrix.
    #[serde(borrow)]
    pub row_start: I32s<'a>,
}

impl Matrix<'_> {
    /// Bitmap bytes per row of a pruned matrix.
    pub fn mask_stride(cols: usize) -> usize {
        cols.div_ceil(8)
    }

    /// Whether the matrix is stored pruned.
    pub fn is_sparse(&self) -> bool {
        !self.mask.is_empty()
    }

    /// Whether the stored arrays agree with `rows` and `cols`.
    pub fn is_consistent(&self) -> bool {
        let (rows, cols) = (usize::from(self.rows), usize::from(self.cols));
        if !self.is_sparse() {
            return self.values.len() == rows * cols && self.row_start.is_empty();
        }
        let stride = Self::mask_stride(cols);
        if self.mask.len() != rows * stride || self.row_start.len() != rows + 1 {
            return false;
        }
        if self.row_start.get(0) != 0 || self.row_start.get(rows) as usize != self.values.len() {
            return false;
        }
        (0..rows).all(|r| {
            let (a, b) = (self.row_start.get(r), self.row_start.get(r + 1));
            let bits: u32 = self
                .mask
                .get(r * stride..(r + 1) * stride)
                .map_or(0, |m| m.iter().map(|x| x.count_ones()).sum());
            // Padding bits past `cols` must be clear.
            let pad_ok = cols % 8 == 0
                || self
                    .mask
                    .get((r + 1) * stride - 1)
                    .is_some_and(|&last| last >> (cols % 8) == 0);
            a >= 0 && b >= a && (b - a) as u32 == bits && pad_ok
        })
    }

    /// Multiply-accumulates one product with an input performs: every weight of a dense
    /// matrix, the stored (non-zero) ones of a pruned matrix.
    pub fn macs(&self) -> usize {
        if self.is_sparse() {
            self.values.len()
        } else {
            usize::from(self.rows) * usize::from(self.cols)
        }
    }

    /// Non-zero weights.
    pub fn nonzeros(&self) -> usize {
        if self.is_sparse() {
            self.values.len()
        } else {
            self.values.iter().filter(|&&v| v != 0).count()
        }
    }

    /// Dot product of row `r` with the concatenation of `parts`.
    #[inline]
    pub fn dot_row(&self, r: usize, parts: &[&[i16]]) -> i64 {
        let cols = usize::from(self.cols);
        if self.is_sparse() {
            return self.dot_sparse(r, parts);
        }
        let row = self.values.get(r * cols..(r + 1) * cols).unwrap_or(&[]);
        let mut total = 0i64;
        let mut at = 0usize;
        for part in parts {
            let w = row.get(at..).unwrap_or(&[]);
            total += dot_i8_i16(w, part);
            at += part.len();
        }
        total
    }

    fn dot_sparse(&self, r: usize, parts: &[&[i16]]) -> i64 {
        let stride = Self::mask_stride(usize::from(self.cols));
        let mask = self.mask.get(r * stride..(r + 1) * stride).unwrap_or(&[]);
        let start = self.row_start.get(r).max(0) as usize;
        let mut values = self.values.get(start..).unwrap_or(&[]).iter();
        let mut total = 0i64;
        let (mut part_index, mut base) = (0usize, 0usize);
        for (byte_index, &byte) in mask.iter().enumerate() {
            let mut bits = byte;
            while bits != 0 {
                let c = byte_index * 8 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let w = values.next().map_or(0, |&v| i64::from(v as i8));
                // Advance to the part that holds column `c`.
                while let Some(p) = parts.get(part_index) {
                    if c < base + p.len() {
                        break;
                    }
                    base += p.len();
                    part_index += 1;
                }
                let x = parts
                    .get(part_index)
                    .and_then(|p| p.get(c - base))
                    .map_or(0, |&v| i64::from(v));
                total += w * x;
            }
        }
        total
    }
}

impl Matrix<'_> {
    /// No rows, no columns (an engine before its blob is loaded).
    pub const EMPTY: Matrix<'static> = Matrix {
        rows: 0,
        cols: 0,
        values: &[],
        mask: &[],
        row_start: I32s(&[]),
    };
}

impl Linear<'_> {
    /// An empty layer.
    pub const EMPTY: Linear<'static> = Linear {
        w: Matrix::EMPTY,
        bias: I32s(&[]),
        mult: Mults(&[]),
    };
}

/// `sum w[i] x[i]` over the shorter of the two, int32 within each block of [`ACC_BLOCK`].
#[inline]
pub fn dot_i8_i16(w: &[u8], x: &[i16]) -> i64 {
    w.chunks(ACC_BLOCK)
        .zip(x.chunks(ACC_BLOCK))
        .map(|(wb, xb)| i64::from(dsp::dot_i8_i16_i32(wb, xb)))
        .sum()
}

/// A fully connected layer: matrix, int32 bias in accumulator units, one multiplier per row.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Linear<'a> {
    /// Weights.
    #[serde(borrow)]
    pub w: Matrix<'a>,
    /// Bias per row, in units of the row's accumulator.
    #[serde(borrow)]
    pub bias: I32s<'a>,
    /// Requantization per row.
    #[serde(borrow)]
    pub mult: Mults<'a>,
}

impl Linear<'_> {
    /// Output rows.
    pub fn rows(&self) -> usize {
        usize::from(self.w.rows)
    }
    /// Input columns.
    pub fn cols(&self) -> usize {
        usize::from(self.w.cols)
    }
    /// Whether every array agrees with the matrix shape.
    pub fn is_consistent(&self) -> bool {
        self.w.is_consistent() && self.bias.len() == self.rows() && self.mult.len() == self.rows()
    }
    /// Row `r` requantized to 32 bits (heads that output fixed point, not activations).
    #[inline]
    pub fn row_i32(&self, r: usize, parts: &[&[i16]]) -> i32 {
        self.mult
            .get(r)
            .apply(i64::from(self.bias.get(r)) + self.w.dot_row(r, parts))
    }
    /// Rows `first..first + out.len()` as int16 activations.
    pub fn rows_into(&self, first: usize, parts: &[&[i16]], out: &mut [i16]) {
        self.rows_split(parts, [(first, out)]);
    }

    /// Several row ranges of the same input at once (`(first, out)` each, e.g. the query, key
    /// and value thirds of one projection): a dense matrix on one input packs it once for all.
    pub fn rows_split<const N: usize>(&self, parts: &[&[i16]], ranges: [(usize, &mut [i16]); N]) {
        let cols = self.cols();
        match parts {
            // The common case, a dense matrix on one input that fits one accumulator block:
            // the input is prepared once (`dsp::pack_into`) for every row.
            [x] if !self.w.is_sparse()
                && x.len() == cols
                && (1..=dsp::MAX_PACKED).contains(&cols) =>
            {
                // Room zeroed on every call: sized to the input when it is small (the `edge`
                // preset's widest input is 64); inputs narrower than one SMLAD step (the
                // pointwise layers on the raw channels) skip the packing.
                if cols < 8 {
                    for (first, out) in ranges {
                        let rows = self.w.values.get(first * cols..).unwrap_or(&[]);
                        for ((i, o), row) in out.iter_mut().enumerate().zip(rows.chunks_exact(cols))
                        {
                            let dot = row
                                .iter()
                                .zip(x.iter())
                                .map(|(&w, &v)| i32::from(w as i8) * i32::from(v))
                                .fold(0i32, i32::wrapping_add);
                            *o = requantize_row(self, first + i, dot);
                        }
                    }
                } else if cols <= SMALL_INPUT {
                    let mut room = [0u32; dsp::packed_words(SMALL_INPUT)];
                    if let Some(packed) = dsp::pack_into(x, &mut room) {
                        for (first, out) in ranges {
                            self.dense_packed(first, cols, &packed, out);
                        }
                    }
                } else {
                    let mut room = [0u32; dsp::packed_words(dsp::MAX_PACKED)];
                    if let Some(packed) = dsp::pack_into(x, &mut room) {
                        for (first, out) in ranges {
                            self.dense_packed(first, cols, &packed, out);
                        }
                    }
                }
            }
            _ => {
                for (first, out) in ranges {
                    for (i, o) in out.iter_mut().enumerate() {
                        *o = saturate_i16(self.row_i32(first + i, parts));
                    }
                }
            }
        }
    }

    /// Rows `first..first + out.len()` of a dense matrix with `cols` columns on a packed input:
    /// two rows per pass over the input, then the odd one.
    #[inline(always)]
    fn dense_packed(&self, first: usize, cols: usize, packed: &dsp::Packed<'_>, out: &mut [i16]) {
        let rows = self.w.values.get(first * cols..).unwrap_or(&[]);
        let mut outs = out.chunks_exact_mut(2);
        let mut r = first;
        for (o, w) in (&mut outs).zip(rows.chunks_exact(2 * cols)) {
            let (w0, w1) = w.split_at(cols.min(w.len()));
            let (d0, d1) = dsp::dot2_packed(w0, w1, packed);
            if let [o0, o1] = o {
                *o0 = requantize_row(self, r, d0);
                *o1 = requantize_row(self, r + 1, d1);
            }
            r += 2;
        }
        if let ([o], Some(w)) = (outs.into_remainder(), rows.get((r - first) * cols..))
            && let Some(w) = w.get(..cols)
        {
            *o = requantize_row(self, r, dsp::dot_packed(w, packed));
        }
    }
}

/// Row `r`'s bias added to `dot` and requantized to int16 (32-bit unless the sum leaves it).
#[inline(always)]
fn requantize_row(l: &Linear<'_>, r: usize, dot: i32) -> i16 {
    let (bias, m) = (l.bias.get(r), l.mult.get(r));
    match bias.checked_add(dot) {
        Some(acc) => m.apply_i32_to_i16(acc),
        None => saturate_i16(m.apply(i64::from(bias) + i64::from(dot))),
    }
}

/// Per-channel scale and shift after a layer-norm standardisation (`gamma`, `beta`), or a
/// depthwise causal convolution (`taps` weights per channel): int8 weights, int32 bias,
/// a multiplier per channel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PerChannel<'a> {
    /// Channels.
    pub channels: u16,
    /// Weights per channel (1 for an affine map, the kernel length for a convolution).
    pub taps: u16,
    /// Weights `[channels, taps]`, tap `j` of a convolution multiplying `x_{t-(taps-1)+j}`.
    #[serde(borrow)]
    pub w: &'a [u8],
    /// Bias per channel in accumulator units.
    #[serde(borrow)]
    pub bias: I32s<'a>,
    /// Requantization per channel.
    #[serde(borrow)]
    pub mult: Mults<'a>,
}

impl PerChannel<'_> {
    /// Whether the arrays agree with the shape.
    pub fn is_consistent(&self) -> bool {
        let c = usize::from(self.channels);
        self.w.len() == c * usize::from(self.taps) && self.bias.len() == c && self.mult.len() == c
    }

    /// Channel `c` applied to its inputs `x(j)` for taps `j` (oldest first).
    #[inline]
    pub fn channel(&self, c: usize, x: impl Fn(usize) -> i16) -> i16 {
        let taps = usize::from(self.taps);
        let w = self.w.get(c * taps..(c + 1) * taps).unwrap_or(&[]);
        let acc: i64 = w
            .iter()
            .enumerate()
            .map(|(j, &wj)| i64::from(wj as i8) * i64::from(x(j)))
            .sum();
        let acc = acc + i64::from(self.bias.get(c));
        let m = self.mult.get(c);
        match i32::try_from(acc) {
            Ok(a) => m.apply_i32_to_i16(a),
            Err(_) => saturate_i16(m.apply(acc)),
        }
    }

    /// The affine case (`taps == 1`): `out[c] = f(x[c])`.
    pub fn affine(&self, x: &[i16], out: &mut [i16]) {
        for (c, o) in out.iter_mut().enumerate() {
            let v = x.get(c).copied().unwrap_or(0);
            *o = self.channel(c, |_| v);
        }
    }
}

/// Gated activation `a * sigmoid(b)`: the multiplier from `b`'s scale onto the sigmoid
/// table's input ([`lut::sigmoid`], Q15 output) and the one from `a * sigmoid` (scale
/// `s_a / 2^15`) to the output scale.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Gate {
    /// `s_b / lut::INPUT_SCALE`.
    pub to_sigmoid: Multiplier,
    /// `s_a / 2^15 / s_out`.
    pub mult: Multiplier,
}

impl Gate {
    /// `out[i] = a[i] * sigmoid(b[i])`.
    pub fn apply(&self, a: &[i16], b: &[i16], out: &mut [i16]) {
        for ((o, &x), &g) in out.iter_mut().zip(a).zip(b) {
            // |x s| <= 2^30: the 32-bit requantization is exact.
            let s = i32::from(lut::sigmoid(self.to_sigmoid, g));
            *o = self.mult.apply_i32_to_i16(i32::from(x) * s);
        }
    }
}

/// Sum of two tensors of different scales: `out = ma * a + mb * b`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Add {
    /// `s_a / s_out`.
    pub ma: Multiplier,
    /// `s_b / s_out`.
    pub mb: Multiplier,
}

impl Add {
    /// `out[i] = ma * a[i] + mb * b[i]`, saturated.
    pub fn apply(&self, a: &[i16], b: &[i16], out: &mut [i16]) {
        for ((o, &x), &y) in out.iter_mut().zip(a).zip(b) {
            *o = saturate_i16(
                self.ma
                    .apply(i64::from(x))
                    .saturating_add(self.mb.apply(i64::from(y))),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    fn le32(v: &[i32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn sparse_and_dense_rows_agree() {
        // A 3 x 11 matrix with zeros, stored both ways.
        let dense: Vec<i8> = (0..33)
            .map(|i| {
                if i % 3 == 0 {
                    0
                } else {
                    (i * 7 % 41) as i8 - 20
                }
            })
            .collect();
        let cols = 11;
        let stride = Matrix::mask_stride(cols);
        let mut mask = std::vec![0u8; 3 * stride];
        let mut values = Vec::new();
        let mut starts = std::vec![0i32];
        for r in 0..3 {
            for c in 0..cols {
                let w = dense[r * cols + c];
                if w != 0 {
                    mask[r * stride + c / 8] |= 1 << (c % 8);
                    values.push(w as u8);
                }
            }
            starts.push(values.len() as i32);
        }
        let dense_bytes: Vec<u8> = dense.iter().map(|&w| w as u8).collect();
        let a = Matrix {
            rows: 3,
            cols: 11,
            values: &dense_bytes,
            mask: &[],
            row_start: I32s(&[]),
        };
        let starts = le32(&starts);
        let b = Matrix {
            rows: 3,
            cols: 11,
            values: &values,
            mask: &mask,
            row_start: I32s(&starts),
        };
        assert!(a.is_consistent() && b.is_consistent());
        let x1: Vec<i16> = (0..4).map(|i| i * 1000 - 1500).collect();
        let x2: Vec<i16> = (0..7).map(|i| 3000 - i * 777).collect();
        for r in 0..3 {
            let want: i64 = (0..cols)
                .map(|c| {
                    let x = if c < 4 { x1[c] } else { x2[c - 4] };
                    i64::from(dense[r * cols + c]) * i64::from(x)
                })
                .sum();
            assert_eq!(a.dot_row(r, &[&x1, &x2]), want);
            assert_eq!(b.dot_row(r, &[&x1, &x2]), want);
        }
        assert_eq!(b.nonzeros(), a.nonzeros());
        // A bitmap whose count disagrees with the row starts is refused.
        let mut bad_mask = mask.clone();
        bad_mask[0] ^= 1;
        let c = Matrix {
            mask: &bad_mask,
            ..b
        };
        assert!(!c.is_consistent());
    }

    #[test]
    fn accumulation_does_not_overflow() {
        let w = std::vec![0x81u8; 2000]; // -127
        let x = std::vec![i16::MIN; 2000];
        assert_eq!(dot_i8_i16(&w, &x), 2000 * 127 * 32768);
    }
}

//! The forward pass of one position: the CNN streams, every block's dilated attention and
//! feed-forward halves, the fusion and the heads, in integers (docs/design.md 6.3).
//!
//! A position reads the past only through the [`History`] trait: the engine's rings are one
//! implementation (`rings.rs`), and the tests check them bit for bit against a plain
//! full-history one. Before the first `receptive_field` samples the output is computed from
//! the history there is (zeros for the convolutions, no keys for attention: what the float
//! model does at a series start).

use crate::lut;
use crate::model::{Block, Model};
use crate::quant::{normalize, saturate_i16};

/// The past as one position's computation sees it.
pub trait History {
    /// Quantized input `age` samples ago (`age >= 1`), zeros before the start.
    fn input(&self, age: usize) -> &[i16];
    /// Key and value of block `block`'s slot `slot` (1-based: slot 0 is the position
    /// itself) for the current position, or `None` when that key does not exist.
    fn key_value(&self, block: usize, slot: usize) -> Option<(&[i16], &[i16])>;
}

/// Everything one position yields: its outputs, and what it leaves for later positions.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Position<const D: usize, const B: usize> {
    /// Key of every block at this position.
    pub keys: [[i16; D]; B],
    /// Value of every block at this position.
    pub values: [[i16; D]; B],
    /// Fused feature.
    pub z: [i16; D],
    /// Calibrated value, Q16.16 engineering units.
    pub value_q16: i32,
    /// Drift state, Q16.16 normalised units.
    pub delta_q16: i32,
}

impl<const D: usize, const B: usize> Position<D, B> {
    /// An all-zero position.
    pub const fn new() -> Self {
        Position {
            keys: [[0; D]; B],
            values: [[0; D]; B],
            z: [0; D],
            value_q16: 0,
            delta_q16: 0,
        }
    }
}

impl<const D: usize, const B: usize> Default for Position<D, B> {
    fn default() -> Self {
        Self::new()
    }
}

/// The first `n` elements (all of them when there are fewer): slicing that cannot panic.
#[inline]
fn pre<T>(s: &[T], n: usize) -> &[T] {
    &s[..n.min(s.len())]
}

/// [`pre`] for a mutable slice.
#[inline]
fn pre_mut<T>(s: &mut [T], n: usize) -> &mut [T] {
    let n = n.min(s.len());
    &mut s[..n]
}

/// Elements `r` (none when `r` is out of bounds).
#[inline]
fn part<T>(s: &[T], r: core::ops::Range<usize>) -> &[T] {
    s.get(r).unwrap_or(&[])
}

/// [`part`] for a mutable slice.
#[inline]
fn part_mut<T>(s: &mut [T], r: core::ops::Range<usize>) -> &mut [T] {
    s.get_mut(r).unwrap_or(&mut [])
}

/// Computes one position from its quantized input `x` and the past. `CW` bounds the CNN's
/// concatenated width; the model must have passed [`Model::check`] with these capacities.
pub fn evaluate<H: History, const D: usize, const CW: usize, const B: usize, const S: usize>(
    model: &Model<'_>,
    history: &H,
    x: &[i16],
    out: &mut Position<D, B>,
) {
    let (mut h, local) = front::<H, D, CW>(model, history, x);
    for (l, block) in model.blocks.iter().enumerate().take(B) {
        attend::<H, D, B, S>(model, block, l, history, &mut h, out);
        feed_forward(model, block, &mut h);
    }
    back(model, &h, &local, out);
}

/// The CNN streams and the projection of a position: its hidden state entering the first
/// block, which is also the fusion's local path.
pub(crate) fn front<H: History, const D: usize, const CW: usize>(
    model: &Model<'_>,
    history: &H,
    x: &[i16],
) -> ([i16; D], [i16; D]) {
    let c = model.channels();
    let d = model.d_model().min(D);
    // CNN streams into one concatenation (each part keeps its own scale; the projection's
    // columns carry the ratios).
    let mut cat = [0i16; CW];
    let mut at = 0usize;
    for s in &model.streams {
        let k = usize::from(s.depthwise.taps);
        let mut dw = [0i16; CW];
        for (ch, o) in dw.iter_mut().enumerate().take(c) {
            *o = s.depthwise.channel(ch, |j| {
                let age = k - 1 - j;
                if age == 0 {
                    x.get(ch).copied().unwrap_or(0)
                } else {
                    history.input(age).get(ch).copied().unwrap_or(0)
                }
            });
        }
        let two_w = s.pointwise.rows().min(CW);
        let w = two_w / 2;
        let mut pw = [0i16; CW];
        s.pointwise
            .rows_into(0, &[pre(&dw, c)], pre_mut(&mut pw, two_w));
        let mut nrm = [0i16; CW];
        normalize(pre(&pw, two_w), s.norm_eps, pre_mut(&mut nrm, two_w));
        let mut ab = [0i16; CW];
        s.affine.affine(pre(&nrm, two_w), pre_mut(&mut ab, two_w));
        let end = (at + w).min(CW);
        s.gate.apply(
            pre(&ab, w),
            part(&ab, w..two_w),
            part_mut(&mut cat, at..end),
        );
        at = end;
    }
    let mut h = [0i16; D];
    model
        .project
        .rows_into(0, &[pre(&cat, at)], pre_mut(&mut h, d));
    let local = h;
    (h, local)
}

/// The fusion of the last block's output `h` with the local path, and the heads: the
/// position's fused feature, drift state and network value.
pub(crate) fn back<const D: usize, const B: usize>(
    model: &Model<'_>,
    h: &[i16; D],
    local: &[i16; D],
    out: &mut Position<D, B>,
) {
    let d = model.d_model().min(D);
    // Fusion.
    let f = &model.fusion;
    let mut logits = [0i16; D];
    f.gate
        .rows_into(0, &[pre(h, d), pre(local, d)], pre_mut(&mut logits, d));
    for (((z, &lg), &long), &loc) in out.z.iter_mut().zip(&logits).zip(h).zip(local).take(d) {
        let g = i64::from(lut::sigmoid(f.to_sigmoid, lg));
        let long = f.long.apply(g * i64::from(long));
        let loc = f.local.apply((32767 - g) * i64::from(loc));
        *z = saturate_i16(long.saturating_add(loc));
    }
    // Heads.
    let hd = &model.head;
    let z = pre(&out.z, d);
    let value = hd.value.row_i32(0, &[z]);
    let hidden = hd.residual_in.rows().min(D);
    let mut hid = [0i16; D];
    hd.residual_in.rows_into(0, &[z], pre_mut(&mut hid, hidden));
    for v in hid.iter_mut().take(hidden) {
        *v = lut::tanh(hd.to_tanh, *v);
    }
    let residual = hd.residual_out.row_i32(0, &[pre(&hid, hidden)]);
    let delta = hd.drift.row_i32(0, &[z]);
    out.delta_q16 = delta;
    out.value_q16 = hd
        .value_offset_q16
        .saturating_add(value)
        .saturating_add(residual)
        .saturating_add(hd.drift_to_value.apply(i64::from(delta)));
}

/// The attention half of block `l` at the current position: `h` is its input and becomes
/// its output (with the residual connection); the position's key and value are left in `out`.
pub(crate) fn attend<H: History, const D: usize, const B: usize, const S: usize>(
    model: &Model<'_>,
    block: &Block<'_>,
    l: usize,
    history: &H,
    h: &mut [i16; D],
    out: &mut Position<D, B>,
) {
    let d = model.d_model().min(D);
    let mut n = [0i16; D];
    normalize(pre(h, d), block.norm_eps, pre_mut(&mut n, d));
    let mut q = [0i16; D];
    let (Some(k_now), Some(v_now)) = (out.keys.get_mut(l), out.values.get_mut(l)) else {
        return;
    };
    block.qkv.rows_split(
        &[pre(&n, d)],
        [
            (0, pre_mut(&mut q, d)),
            (d, pre_mut(k_now, d)),
            (2 * d, pre_mut(v_now, d)),
        ],
    );
    let (k_now, v_now) = (&*k_now, &*v_now);
    let heads = usize::from(block.heads).max(1);
    let dh = d / heads;
    let slots = block.slots();
    let mut o = [0i16; D];
    // Every slot's key and value, looked up once for all heads.
    let mut kvs: [Option<(&[i16], &[i16])>; S] = [None; S];
    for (slot, kv) in kvs.iter_mut().enumerate().take(slots) {
        *kv = if slot == 0 {
            Some((k_now.as_slice(), v_now.as_slice()))
        } else {
            history.key_value(l, slot)
        };
    }
    // Slot 0 is the position itself; present slots are gathered first, so the softmax sees
    // only keys that exist.
    let mut scores = [0i32; S];
    let mut probs = [0i16; S];
    let mut which = [0usize; S];
    for head in 0..heads {
        let span = head * dh..(head + 1) * dh;
        let qh = part(&q, span.clone());
        let mut m = 0usize;
        for (slot, kv) in kvs.iter().enumerate().take(slots) {
            let Some((k, _)) = kv else { continue };
            let dot = crate::dsp::dot_i16_i16(qh, k.get(span.clone()).unwrap_or(&[]));
            let (Some(sc), Some(wh)) = (scores.get_mut(m), which.get_mut(m)) else {
                break;
            };
            *sc = block
                .score
                .apply(dot)
                .saturating_add(block.slot_bias.get(head * slots + slot));
            *wh = slot;
            m += 1;
        }
        lut::softmax_q15(pre(&scores, m), model.to_exp, pre_mut(&mut probs, m));
        // In 32 bits: the probabilities sum to at most 32768 + slots (`lut::softmax_q15`),
        // so |sum p v| < (32768 + S) 32768 < 2^31, exact.
        let mut acc = [0i32; D];
        for (&p, &slot) in pre(&probs, m).iter().zip(pre(&which, m)) {
            let Some((_, v)) = kvs.get(slot).copied().flatten() else {
                continue;
            };
            for (a, &vi) in pre_mut(&mut acc, dh)
                .iter_mut()
                .zip(v.get(span.clone()).unwrap_or(&[]))
            {
                *a += i32::from(p) * i32::from(vi);
            }
        }
        for (oi, &a) in part_mut(&mut o, span).iter_mut().zip(pre(&acc, dh)) {
            *oi = saturate_i16((a + (1 << 14)) >> 15);
        }
    }
    let mut ao = [0i16; D];
    block.out.rows_into(0, &[pre(&o, d)], pre_mut(&mut ao, d));
    let mut x1 = [0i16; D];
    block
        .add_attn
        .apply(pre(h, d), pre(&ao, d), pre_mut(&mut x1, d));
    *h = x1;
}

/// The feed-forward half of a block: `h` is its input and becomes its output.
pub(crate) fn feed_forward<const D: usize>(model: &Model<'_>, block: &Block<'_>, h: &mut [i16; D]) {
    let d = model.d_model().min(D);
    let x1 = *h;
    let mut n2 = [0i16; D];
    normalize(pre(&x1, d), block.ff_eps, pre_mut(&mut n2, d));
    let mut a = [0i16; D];
    let mut b = [0i16; D];
    block.ff_in.rows_split(
        &[pre(&n2, d)],
        [(0, pre_mut(&mut a, d)), (d, pre_mut(&mut b, d))],
    );
    let mut g = [0i16; D];
    block
        .ff_gate
        .apply(pre(&a, d), pre(&b, d), pre_mut(&mut g, d));
    let mut fo = [0i16; D];
    block
        .ff_out
        .rows_into(0, &[pre(&g, d)], pre_mut(&mut fo, d));
    block.add_ff.apply(pre(&x1, d), pre(&fo, d), pre_mut(h, d));
}

//! The streaming engine: one sample in, one calibrated value out, in integers.
//!
//! Per sample the engine checks the reading (finite, in range, no time gap), quantizes it,
//! and computes only the new position through every layer (docs/design.md 6.3). What the new position
//! needs from the past is held in fixed-size rings: the last `K` quantized inputs for the
//! causal convolutions, and per attention block and branch the keys and values of the most
//! recent positions whose index (counted from the engine's start) is a multiple of the
//! branch's dilation — exactly the keys the float model's mask gives that position. Nothing
//! else of the past is kept, so a step costs the same whatever the receptive field.
//!
//! The per-position computation ([`evaluate`]) reads the past through the [`History`] trait;
//! the engine's rings are one implementation, and the tests check it bit for bit against a
//! plain full-history one. Before the first `receptive_field` samples the output is computed
//! from the history there is (zeros for the convolutions, no keys for attention: what the
//! float model does at a series start) and flagged as warming up.

use crate::alarm::{AlarmState, Alarms, Confidence, Scores};
use crate::anchor::{Anchor, Recalibration, ReferenceError};
use crate::blob::{self, BlobError, Dims};
use crate::fixed;
use crate::lut;
use crate::model::{Block, Capacity, MAX_BRANCHES, Model, SCORE_FRAC_BITS};
use crate::quant::{NORM_FRAC_BITS, normalize, saturate_i16};

/// Why a reading was refused. The engine's state is unchanged by a refused reading, except
/// after a [`InputError::Gap`], where it has restarted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum InputError {
    /// The sample has another number of channels than the model.
    WrongChannelCount {
        /// Channels the model reads.
        expected: usize,
        /// Channels given.
        found: usize,
    },
    /// A channel is NaN or infinite.
    NotFinite {
        /// Which channel.
        channel: usize,
    },
    /// A channel is outside the range the model was calibrated for.
    OutOfRange {
        /// Which channel.
        channel: usize,
    },
    /// The time did not advance.
    TimeNotIncreasing {
        /// Time of the previous sample, ms.
        last_ms: u64,
        /// Time given, ms.
        found_ms: u64,
    },
    /// More than the blob's `gap_ms` (1.5 sampling intervals from `calib export`) since the
    /// previous sample. The engine has restarted
    /// (warm-up again); the sample was not used: push it again to begin the new segment.
    Gap {
        /// Time of the previous sample, ms.
        last_ms: u64,
        /// Time given, ms.
        found_ms: u64,
    },
    /// No blob is loaded (an [`Engine::EMPTY`] that was never reloaded): nothing to run.
    NoModel,
    /// The clock went backwards (a reset clock, or an earlier reading after a wrong future
    /// one). The engine has restarted (warm-up again) so that stale context is never used; the
    /// sample was not used: push it again to begin the new segment.
    ClockBackwards {
        /// Time of the previous sample, ms.
        last_ms: u64,
        /// Time given, ms.
        found_ms: u64,
    },
}

impl InputError {
    /// The fault as a number (0 wrong channel count, 1 not finite, 2 out of range, 3 time not
    /// increasing, 4 gap, 5 no model, 6 clock backwards), for compact logs such as the
    /// firmware's output lines.
    pub const fn code(self) -> u8 {
        match self {
            InputError::WrongChannelCount { .. } => 0,
            InputError::NotFinite { .. } => 1,
            InputError::OutOfRange { .. } => 2,
            InputError::TimeNotIncreasing { .. } => 3,
            InputError::Gap { .. } => 4,
            InputError::NoModel => 5,
            InputError::ClockBackwards { .. } => 6,
        }
    }
}

impl core::fmt::Display for InputError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            InputError::WrongChannelCount { expected, found } => {
                write!(f, "{found} channels where the model reads {expected}")
            }
            InputError::NotFinite { channel } => write!(f, "channel {channel} is not finite"),
            InputError::OutOfRange { channel } => write!(
                f,
                "channel {channel} is outside the range the model was calibrated for"
            ),
            InputError::TimeNotIncreasing { last_ms, found_ms } => write!(
                f,
                "time {found_ms} ms does not come after the previous sample's {last_ms} ms"
            ),
            InputError::Gap { last_ms, found_ms } => write!(
                f,
                "gap from {last_ms} ms to {found_ms} ms: the engine restarted (push the reading again)"
            ),
            InputError::NoModel => write!(f, "no blob is loaded: reload the engine with one"),
            InputError::ClockBackwards { last_ms, found_ms } => write!(
                f,
                "time {found_ms} ms is before the previous sample's {last_ms} ms: the engine restarted (push the reading again)"
            ),
        }
    }
}

/// What one accepted sample yields.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Output {
    /// Calibrated value, Q16.16 engineering units.
    pub value_q16: i32,
    /// Drift state, Q16.16 normalised units.
    pub delta_q16: i32,
    /// How far the value can be trusted.
    pub confidence: Confidence,
    /// Alarms currently raised.
    pub alarms: Alarms,
    /// A new reference measurement is needed (an alarm is raised).
    pub request_reference: bool,
    /// The residual scores of this sample.
    pub scores: Scores,
    /// The reading was refused (this fault) and bridged: the engine used the last accepted
    /// reading in its place so that its context continues; the confidence is at most
    /// `Degraded`. At most the blob's `bridge_max` consecutive readings are bridged.
    pub bridged: Option<InputError>,
}

impl Output {
    /// The calibrated value in engineering units.
    pub fn value(&self) -> f32 {
        fixed::from_q16(self.value_q16)
    }
}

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
fn front<H: History, const D: usize, const CW: usize>(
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
fn back<const D: usize, const B: usize>(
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
        let g = i64::from(f.sigmoid.at(lg));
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
        *v = hd.tanh.at(*v);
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
fn attend<H: History, const D: usize, const B: usize, const S: usize>(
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
        lut::softmax_q15_with(
            pre(&scores, m),
            model.to_exp,
            |x| model.exp.at(x),
            pre_mut(&mut probs, m),
        );
        // In 32 bits: the probabilities sum to at most 32768 + slots (`lut::softmax_q15_with`),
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
fn feed_forward<const D: usize>(model: &Model<'_>, block: &Block<'_>, h: &mut [i16; D]) {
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

/// The streaming engine over a loaded model, with compile-time capacities: `C` input
/// channels, hidden width `D`, CNN concatenation `CW`, kernel ring `K`, `B` attention
/// blocks, `S` key slots per block (self included).
#[derive(Clone)]
pub struct Engine<
    'a,
    const C: usize,
    const D: usize,
    const CW: usize,
    const K: usize,
    const B: usize,
    const S: usize,
> {
    model: Model<'a>,
    state: State<C, D, K, B, S>,
    probe: Probe<C, D, K, B, S>,
    /// The output correction from reference points (kept across restarts: it belongs to the
    /// sensor, not to the stream).
    anchor: Anchor,
    /// Time and uncorrected value of the latest output, for [`Engine::reference`].
    last_raw: Option<(u64, i32)>,
    /// The step alarm, latched until acknowledged, a reference point or maintenance.
    step_latched: bool,
    /// Lowest common multiple of the dilations: the key pattern's period.
    period: u32,
    receptive_field: u32,
}

/// Everything the engine keeps between samples.
#[derive(Clone)]
struct State<const C: usize, const D: usize, const K: usize, const B: usize, const S: usize> {
    inputs: [[i16; C]; K],
    input_head: usize,
    keys: [[[i16; D]; S]; B],
    values: [[[i16; D]; S]; B],
    /// Ring position of each branch's newest entry.
    branch_head: [[u16; MAX_BRANCHES]; B],
    /// Samples since the start (saturating).
    count: u32,
    /// Sample index since the start, modulo the period.
    phase: u32,
    last_ms: Option<u64>,
    /// Drift state and quantized temperature of the previous sample.
    previous: Option<(i32, i16)>,
    /// The latest probe's sensitivity.
    sensitivity: i32,
    alarms: AlarmState,
    /// Consecutive bridged readings up to now.
    bridged: u32,
    /// The step detector's CUSUM, upward and downward, Q8 sigma units.
    cusum: (i32, i32),
}

impl<const C: usize, const D: usize, const K: usize, const B: usize, const S: usize>
    State<C, D, K, B, S>
{
    const fn new() -> Self {
        State {
            inputs: [[0; C]; K],
            input_head: 0,
            keys: [[[0; D]; S]; B],
            values: [[[0; D]; S]; B],
            branch_head: [[0; MAX_BRANCHES]; B],
            count: 0,
            phase: 0,
            last_ms: None,
            previous: None,
            sensitivity: 0,
            alarms: AlarmState::new(),
            bridged: 0,
            cusum: (0, 0),
        }
    }

    /// Copies what [`Rings`] reads (the inputs, keys and values and where they stand).
    fn copy_rings(&mut self, from: &Self) {
        self.inputs = from.inputs;
        self.input_head = from.input_head;
        self.keys = from.keys;
        self.values = from.values;
        self.branch_head = from.branch_head;
        self.count = from.count;
        self.phase = from.phase;
    }

    /// [`State::new`] in place (no temporary of the state's size on the stack).
    fn clear(&mut self) {
        self.inputs.iter_mut().for_each(|r| r.fill(0));
        self.input_head = 0;
        for block in self.keys.iter_mut().chain(self.values.iter_mut()) {
            block.iter_mut().for_each(|r| r.fill(0));
        }
        self.branch_head.iter_mut().for_each(|r| r.fill(0));
        self.count = 0;
        self.phase = 0;
        self.last_ms = None;
        self.previous = None;
        self.sensitivity = 0;
        self.alarms = AlarmState::new();
        self.bridged = 0;
        self.cusum = (0, 0);
    }
}

/// The monotonicity probe in flight: the probed sample's position computed again with the
/// principal reading nudged, one piece per sample from that sample on (the CNN, then each
/// block's attention and feed-forward halves), so that no sample pays for a second
/// evaluation. The rings move on meanwhile, so the probe works on a copy of them as the
/// probed sample found them.
#[derive(Clone)]
struct Probe<const C: usize, const D: usize, const K: usize, const B: usize, const S: usize> {
    /// Stages done; 0 when no probe is in flight.
    done: u16,
    /// The nudged input.
    x: [i16; C],
    /// The shipped value of the probed position without the nudge.
    base_q16: i32,
    /// The hidden state between stages, and the fusion's local path.
    h: [i16; D],
    local: [i16; D],
    position: Position<D, B>,
    /// The engine's rings before the probed sample was committed.
    past: State<C, D, K, B, S>,
}

impl<const C: usize, const D: usize, const K: usize, const B: usize, const S: usize>
    Probe<C, D, K, B, S>
{
    const fn new() -> Self {
        Probe {
            done: 0,
            x: [0; C],
            base_q16: 0,
            h: [0; D],
            local: [0; D],
            position: Position::new(),
            past: State::new(),
        }
    }
}

/// The engine's rings seen as the past of the next position.
struct Rings<'s, 'm, const C: usize, const D: usize, const K: usize, const B: usize, const S: usize>
{
    state: &'s State<C, D, K, B, S>,
    model: &'s Model<'m>,
    period: u32,
}

impl<const C: usize, const D: usize, const K: usize, const B: usize, const S: usize>
    Rings<'_, '_, C, D, K, B, S>
{
    /// The principal reading `age >= 1` samples before the next position as the shipped
    /// correction sees it: the oldest sample since the last restart stands for the ones
    /// before it, and `now` (the next position's) right after a restart.
    fn principal_before(&self, age: usize, now: i16) -> i16 {
        match age.min(self.state.count as usize) {
            0 => now,
            age => self.input(age).first().copied().unwrap_or(now),
        }
    }

    /// The shipped value of the next position, whose network value is `network_q16` and
    /// whose input is `x` (see [`crate::model::Correction`]).
    fn shipped(&self, network_q16: i32, x: &[i16]) -> i32 {
        let now = x.first().copied().unwrap_or(0);
        self.model
            .correction
            .apply(network_q16, x, |age| self.principal_before(age, now))
    }
}

impl<const C: usize, const D: usize, const K: usize, const B: usize, const S: usize> History
    for Rings<'_, '_, C, D, K, B, S>
{
    fn input(&self, age: usize) -> &[i16] {
        if age == 0 || age > K || age as u32 > self.state.count {
            return &[];
        }
        let i = (self.state.input_head + K - (age - 1)) % K;
        &self.state.inputs[i]
    }

    fn key_value(&self, block: usize, slot: usize) -> Option<(&[i16], &[i16])> {
        let b = self.model.blocks.get(block)?;
        // 32-bit arithmetic throughout (the Cortex-M4 divides 32-bit numbers in hardware, 64-bit
        // ones in a library call): the phase is below the period (at most u16::MAX), slots and
        // dilations are u16, so every age is below 2^22.
        let t = self.state.phase as i32;
        let p = self.period as i32;
        // Find the branch and key index of `slot` (slots are numbered branch by branch).
        let mut base = 1usize;
        let mut offset = 0usize;
        for (bi, br) in b.branches.iter().enumerate() {
            let n = usize::from(br.keys);
            if slot < base + n {
                let j = (slot - base) as i32;
                let r = i32::from(br.dilation).max(1);
                // Age of the key: the newest multiple of r before t, then j further back.
                let age = 1 + (t + p - 1).rem_euclid(r) + j * r;
                if age as u32 > self.state.count {
                    return None;
                }
                // A key an earlier branch already holds is that branch's, not this one's.
                let owned = b.branches.iter().take(bi).any(|e| {
                    let re = i32::from(e.dilation).max(1);
                    let newest_age = 1 + (t + p - 1).rem_euclid(re);
                    (t - age).rem_euclid(re) == 0 && (age - newest_age) / re < i32::from(e.keys)
                });
                if owned {
                    return None;
                }
                let head = usize::from(self.state.branch_head.get(block)?.get(bi).copied()?);
                let entry = offset + (head + n - j as usize).checked_rem(n)?;
                let k = self.state.keys.get(block)?.get(entry)?;
                let v = self.state.values.get(block)?.get(entry)?;
                return Some((k.as_slice(), v.as_slice()));
            }
            base += n;
            offset += n;
        }
        None
    }
}

impl<
    'a,
    const C: usize,
    const D: usize,
    const CW: usize,
    const K: usize,
    const B: usize,
    const S: usize,
> Engine<'a, C, D, CW, K, B, S>
{
    /// The capacities this engine type was built with.
    pub const CAPACITY: Capacity = Capacity {
        dims: Dims {
            channels: C as u16,
            cnn_width: CW as u16,
            kernel_max: K as u16,
            d_model: D as u16,
            heads: D as u16,
            blocks: B as u16,
            max_slots: S as u16,
            window: u16::MAX,
        },
        concat: CW as u16,
    };

    /// An engine with no model (every `push` is refused with [`InputError::NoModel`]): a
    /// constant, so that it can sit in a `static` and be loaded in place with
    /// [`Engine::reload`], without an engine-sized temporary on the stack.
    pub const EMPTY: Self = Engine {
        model: Model::EMPTY,
        state: State::new(),
        probe: Probe::new(),
        anchor: Anchor::new(),
        last_raw: None,
        step_latched: false,
        period: 1,
        receptive_field: 0,
    };

    /// Opens and checks a blob (header, CRCs, capacities, every shape) and starts an engine
    /// on it. The weights stay in `bytes`. This returns the engine by value; firmware that
    /// keeps it in a `static` should start from [`Engine::EMPTY`] and [`Engine::reload`].
    pub fn load(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let mut e = Self::EMPTY;
        e.reload(bytes)?;
        Ok(e)
    }

    /// Loads a blob into this engine in place and restarts it. On error the engine is left
    /// as it was.
    pub fn reload(&mut self, bytes: &'a [u8]) -> Result<(), BlobError> {
        let blob = blob::open(bytes, &Self::CAPACITY.dims)?;
        let model: Model<'a> = blob.decode()?;
        model.check(&blob.dims, &Self::CAPACITY)?;
        let mut period: u64 = 1;
        for br in model.blocks.iter().flat_map(|b| b.branches.iter()) {
            let r = u64::from(br.dilation);
            period = period.checked_div(gcd(period, r)).unwrap_or(1) * r;
            if period > u64::from(u16::MAX) {
                return Err(BlobError::Inconsistent);
            }
        }
        self.receptive_field = model.receptive_field() as u32;
        self.model = model;
        self.period = period as u32;
        self.reset();
        self.anchor = Anchor::new();
        self.last_raw = None;
        self.step_latched = false;
        Ok(())
    }

    /// Clears the latched step alarm (the operator has seen it).
    pub fn acknowledge(&mut self) {
        self.step_latched = false;
        self.state.cusum = (0, 0);
    }

    /// Maintenance the operator announces (a sensor swapped, cleaned, re-mounted): the engine
    /// restarts its context (warm-up again) without an alarm, and clears a latched one. The
    /// recalibration is kept; give a reference point afterwards to re-anchor.
    pub fn maintenance(&mut self) {
        self.reset();
        self.step_latched = false;
        self.last_raw = None;
    }

    /// A reference measurement `value` (engineering units) taken at `time_ms`, the time of the
    /// latest pushed reading: the output correction is refitted (one point moves the offset,
    /// points spread over the range the gain too) and returned, for the caller to persist
    /// ([`Recalibration::to_bytes`]). Later outputs are corrected by it.
    pub fn reference(&mut self, time_ms: u64, value: f32) -> Result<Recalibration, ReferenceError> {
        let fitted = match self.last_raw {
            Some((t, raw)) if t == time_ms => self.anchor.add(raw, value)?,
            _ => return Err(ReferenceError::NoOutputAt { time_ms }),
        };
        // A new reference point answers a step alarm.
        self.acknowledge();
        Ok(fitted)
    }

    /// The output recalibration in use ([`Recalibration::IDENTITY`] until a reference point).
    pub fn recalibration(&self) -> Recalibration {
        self.anchor.current()
    }

    /// Starts from a persisted correction (its points are not kept: the next reference point
    /// moves the offset from there).
    pub fn set_recalibration(&mut self, c: Recalibration) {
        self.anchor.set(c);
    }

    /// The loaded model.
    pub fn model(&self) -> &Model<'a> {
        &self.model
    }

    /// The key pattern's period: the lowest common multiple of every dilation, samples.
    pub fn period(&self) -> usize {
        self.period as usize
    }

    /// Samples until the output is no longer warming up.
    pub fn receptive_field(&self) -> usize {
        self.receptive_field as usize
    }

    /// Forgets the past (as after a gap): the next sample starts a new warm-up.
    pub fn reset(&mut self) {
        self.state.clear();
        self.probe.done = 0;
    }

    /// Checks and quantizes a reading (what [`Engine::push`] does first).
    pub fn quantize(&self, values: &[f32]) -> Result<[i16; C], InputError> {
        let input = &self.model.input;
        let n = self.model.channels();
        if n == 0 {
            return Err(InputError::NoModel);
        }
        if values.len() != n {
            return Err(InputError::WrongChannelCount {
                expected: n,
                found: values.len(),
            });
        }
        let mut x = [0i16; C];
        for (ch, (&v, o)) in values.iter().zip(x.iter_mut()).enumerate() {
            let q = fixed::to_q16(v).ok_or(InputError::NotFinite { channel: ch })?;
            let dev = i64::from(q) - i64::from(input.mean_q16.get(ch));
            let scaled = input.scale.get(ch).apply(dev);
            if scaled.unsigned_abs() > u32::from(input.limit.unsigned_abs()) {
                return Err(InputError::OutOfRange { channel: ch });
            }
            *o = scaled as i16;
        }
        Ok(x)
    }

    fn rings(&self) -> Rings<'_, 'a, C, D, K, B, S> {
        Rings {
            state: &self.state,
            model: &self.model,
            period: self.period,
        }
    }

    /// Feeds one reading taken at `time_ms`: checks it, computes the new position, updates
    /// the rings and the alarms.
    ///
    /// Faults: a repeated time is refused and changes nothing; a clock that goes backwards or
    /// a jump of more than the blob's `gap_ms` restarts the engine (the reading is not
    /// used: push it again); a non-finite or out-of-range reading inside a running segment is
    /// bridged (the last accepted reading stands in, the output says so and is at most
    /// `Degraded`) up to the blob's `bridge_max` in a row, and refused beyond.
    pub fn push(&mut self, time_ms: u64, values: &[f32]) -> Result<Output, InputError> {
        if let Some(last_ms) = self.state.last_ms {
            if time_ms == last_ms {
                return Err(InputError::TimeNotIncreasing {
                    last_ms,
                    found_ms: time_ms,
                });
            }
            if time_ms < last_ms {
                self.reset();
                return Err(InputError::ClockBackwards {
                    last_ms,
                    found_ms: time_ms,
                });
            }
            if time_ms - last_ms > u64::from(self.model.input.gap_ms) {
                self.reset();
                return Err(InputError::Gap {
                    last_ms,
                    found_ms: time_ms,
                });
            }
        }
        let (x, bridged) = match self.quantize(values) {
            Ok(x) => (x, None),
            Err(e @ (InputError::NotFinite { .. } | InputError::OutOfRange { .. }))
                if self.state.count > 0
                    && self.state.bridged < u32::from(self.model.input.bridge_max) =>
            {
                let held = self.state.inputs.get(self.state.input_head).copied();
                (held.unwrap_or([0; C]), Some(e))
            }
            Err(e) => return Err(e),
        };
        self.state.bridged = if bridged.is_some() {
            self.state.bridged.saturating_add(1)
        } else {
            0
        };
        let mut now = Position::<D, B>::new();
        evaluate::<_, D, CW, B, S>(&self.model, &self.rings(), &x, &mut now);
        now.value_q16 = self.shipped(now.value_q16, &x);
        if let Some(sensitivity) = self.probe_stage(&x, now.value_q16) {
            self.state.sensitivity = sensitivity;
        }
        let mut scores = self.scores(&x, &now);
        scores.step_q8 = self.step_cusum(&x);
        if scores.step_q8 > self.model.monitors.step_h_q8 {
            self.step_latched = true;
            self.state.cusum = (0, 0);
        }
        self.commit(time_ms, &x, &now);
        self.last_raw = Some((time_ms, now.value_q16));
        let value_q16 = self.anchor.current().apply(now.value_q16);
        let m = &self.model.monitors;
        let warm = self.state.count >= self.receptive_field;
        let over = if warm {
            scores.over(m)
        } else {
            crate::alarm::Alarms::none()
        };
        let mut alarms = self.state.alarms.update(over, m.raise_after, m.clear_after);
        if self.step_latched {
            alarms = Alarms(alarms.0 | Alarms::STEP.0);
        }
        let confidence = if !warm {
            Confidence::WarmingUp
        } else if !alarms.is_empty() {
            Confidence::Untrusted
        } else if !over.is_empty() || bridged.is_some() {
            Confidence::Degraded
        } else {
            Confidence::Ok
        };
        Ok(Output {
            value_q16,
            delta_q16: now.delta_q16,
            confidence,
            alarms,
            request_reference: !alarms.is_empty(),
            scores,
            bridged,
        })
    }

    /// The residual scores of position `now` (input `x`): the relaxation residual against
    /// the previous sample, the latest finished probe's sensitivity, the distance to the
    /// nearest stratum.
    fn scores(&self, x: &[i16; C], now: &Position<D, B>) -> Scores {
        let input = &self.model.input;
        let physics = &self.model.physics;
        let temp = x.get(usize::from(input.temperature)).copied().unwrap_or(0);
        let relax_q16 = match self.state.previous {
            Some((prev_delta, prev_temp)) => {
                let decayed = (i64::from(physics.decay_q31) * i64::from(prev_delta)) >> 31;
                let coupling =
                    ((i64::from(temp) - i64::from(prev_temp)) * i64::from(physics.kappa_q24)) >> 24;
                let r = i64::from(now.delta_q16) - decayed - coupling;
                r.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
            }
            None => 0,
        };
        let m = &self.model.monitors;
        let d = self.model.d_model();
        let (ood_sq, nearest) = (0..self.model.centroids())
            .map(|c| {
                let dist = now
                    .z
                    .iter()
                    .take(d)
                    .enumerate()
                    .map(|(i, &z)| {
                        let e = i64::from(z) - i64::from(m.centroids.get(c * d + i));
                        (e * e) as u64
                    })
                    .fold(0u64, u64::saturating_add);
                (dist, c)
            })
            .min()
            .unwrap_or((0, 0));
        Scores {
            relax_q16,
            sensitivity_q16: self.state.sensitivity,
            ood_sq,
            step_q8: 0,
            stratum: u16::try_from(nearest).unwrap_or(u16::MAX),
        }
    }

    /// The step detector on reading `x`: the principal's difference against its prediction
    /// from its three previous differences and the other channels' changes, in units of the
    /// noise scale the other channels' current values give, into a two-sided CUSUM; returns
    /// the larger side (Q8 sigma units). Needs four earlier samples since the last restart.
    fn step_cusum(&mut self, x: &[i16; C]) -> i32 {
        let m = &self.model.monitors;
        let noise = &m.step_noise;
        if noise.is_empty() {
            return 0;
        }
        let weighted: i64 = (1..self.model.channels())
            .map(|ch| i64::from(noise.get(1 + ch)) * i64::from(x.get(ch).copied().unwrap_or(0)))
            .sum();
        let sigma_q8 = (i64::from(noise.get(1)) + (weighted >> 8))
            .max(i64::from(noise.get(0)))
            .max(1);
        let rings = self.rings();
        let (p1, p2, p3, p4) = (
            rings.input(1),
            rings.input(2),
            rings.input(3),
            rings.input(4),
        );
        if p4.is_empty() {
            return 0;
        }
        let at = |v: &[i16], ch: usize| i32::from(v.get(ch).copied().unwrap_or(0));
        let now = at(x, 0);
        let d = [
            now - at(p1, 0),
            at(p1, 0) - at(p2, 0),
            at(p2, 0) - at(p3, 0),
            at(p3, 0) - at(p4, 0),
        ];
        let w = &m.step_predictor_q12;
        let mut acc: i64 = (0..3)
            .map(|j| i64::from(w.get(j)) * i64::from(d[j + 1]))
            .sum();
        for ch in 1..self.model.channels() {
            let now_d = at(x, ch) - at(p1, ch);
            let before_d = at(p1, ch) - at(p2, ch);
            let k = 3 + 2 * (ch - 1);
            acc += i64::from(w.get(k)) * i64::from(now_d)
                + i64::from(w.get(k + 1)) * i64::from(before_d);
        }
        let predicted = acc >> 12;
        let e = i64::from(d[0]) - predicted;
        let z = (e << 16)
            .checked_div(sigma_q8)
            .unwrap_or(0)
            .clamp(-(1 << 24), 1 << 24) as i32;
        let (up, down) = self.state.cusum;
        let k = m.step_k_q8;
        let up = up.saturating_add(z).saturating_sub(k).clamp(0, 1 << 28);
        let down = down.saturating_sub(z).saturating_sub(k).clamp(0, 1 << 28);
        self.state.cusum = (up, down);
        up.max(down)
    }

    /// The shipped value of the next position (see [`Rings::shipped`]).
    fn shipped(&self, network_q16: i32, x: &[i16; C]) -> i32 {
        self.rings().shipped(network_q16, x)
    }

    /// Runs the monotonicity probe's next stage on sample `x`, whose shipped value is
    /// `shipped_q16`, before the sample is committed: a new probe starts on every
    /// `probe_every`-th sample when none is in flight. Returns the sensitivity when the probe
    /// finishes.
    fn probe_stage(&mut self, x: &[i16; C], shipped_q16: i32) -> Option<i32> {
        let model = &self.model;
        let p = &mut self.probe;
        let done = usize::from(p.done);
        if done == 0 {
            if !self
                .state
                .count
                .is_multiple_of(u32::from(model.monitors.probe_every.max(1)))
            {
                return None;
            }
            p.past.copy_rings(&self.state);
            p.x = *x;
            if let Some(v) = p.x.first_mut() {
                *v = v.saturating_add(model.input.nudge);
            }
            p.base_q16 = shipped_q16;
        }
        let past = Rings {
            state: &p.past,
            model,
            period: self.period,
        };
        if done == 0 {
            (p.h, p.local) = front::<_, D, CW>(model, &past, &p.x);
            p.position = Position::new();
        } else if let Some(block) = model.blocks.get((done - 1) / 2) {
            let l = (done - 1) / 2;
            if done % 2 == 1 {
                attend::<_, D, B, S>(model, block, l, &past, &mut p.h, &mut p.position);
            } else {
                feed_forward(model, block, &mut p.h);
            }
        }
        p.done = p.done.saturating_add(1);
        if usize::from(p.done) < model.probe_stages() {
            return None;
        }
        p.done = 0;
        back(model, &p.h, &p.local, &mut p.position);
        let change = i64::from(past.shipped(p.position.value_q16, &p.x)) - i64::from(p.base_q16);
        Some(model.monitors.sensitivity_scale.apply(change))
    }

    /// Makes position `now` part of the past.
    fn commit(&mut self, time_ms: u64, x: &[i16; C], now: &Position<D, B>) {
        let st = &mut self.state;
        st.input_head = (st.input_head + 1) % K;
        st.inputs[st.input_head] = *x;
        for (l, block) in self.model.blocks.iter().enumerate().take(B) {
            let mut offset = 0usize;
            for (bi, br) in block.branches.iter().enumerate() {
                let n = usize::from(br.keys);
                if st.phase.is_multiple_of(u32::from(br.dilation)) {
                    let (Some(heads), Some(keys), Some(values), Some(k_now), Some(v_now)) = (
                        st.branch_head.get_mut(l),
                        st.keys.get_mut(l),
                        st.values.get_mut(l),
                        now.keys.get(l),
                        now.values.get(l),
                    ) else {
                        continue;
                    };
                    let Some(h) = heads.get_mut(bi) else { continue };
                    let head = (usize::from(*h) + 1).checked_rem(n).unwrap_or(0);
                    *h = head as u16;
                    if let (Some(k), Some(v)) =
                        (keys.get_mut(offset + head), values.get_mut(offset + head))
                    {
                        *k = *k_now;
                        *v = *v_now;
                    }
                }
                offset += n;
            }
        }
        st.count = st.count.saturating_add(1);
        st.phase = (st.phase + 1).checked_rem(self.period).unwrap_or(0);
        st.last_ms = Some(time_ms);
        let temp = x
            .get(usize::from(self.model.input.temperature))
            .copied()
            .unwrap_or(0);
        st.previous = Some((now.delta_q16, temp));
    }
}

fn gcd(a: u64, b: u64) -> u64 {
    match a.checked_rem(b) {
        Some(r) => gcd(b, r),
        None => a,
    }
}

/// The Q-format of the layer-norm standardisation, re-exported for the export tool.
pub const NORM_Q: u32 = NORM_FRAC_BITS;
/// The Q-format of attention scores, re-exported for the export tool.
pub const SCORE_Q: u32 = SCORE_FRAC_BITS;

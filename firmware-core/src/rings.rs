//! The streaming state between samples: the rings of quantized inputs and of every block's
//! keys and values, seen by the forward pass as the past ([`crate::forward::History`]), and
//! the monotonicity probe that works on a copy of them.
//!
//! Per attention block and branch the rings keep the keys and values of the most recent
//! positions whose index (counted from the engine's start) is a multiple of the branch's
//! dilation — exactly the keys the float model's mask gives that position. Nothing else of
//! the past is kept, so a step costs the same whatever the receptive field.

use crate::alarm::AlarmState;
use crate::follow::Follow;
use crate::forward::{History, Position, attend, back, feed_forward, front};
use crate::model::{MAX_BRANCHES, Model};

/// Everything the engine keeps between samples.
#[derive(Clone)]
pub(crate) struct State<
    const C: usize,
    const D: usize,
    const K: usize,
    const B: usize,
    const S: usize,
> {
    pub(crate) inputs: [[i16; C]; K],
    pub(crate) input_head: usize,
    pub(crate) keys: [[[i16; D]; S]; B],
    pub(crate) values: [[[i16; D]; S]; B],
    /// Ring position of each branch's newest entry.
    pub(crate) branch_head: [[u16; MAX_BRANCHES]; B],
    /// Samples since the start (saturating).
    pub(crate) count: u32,
    /// Sample index since the start, modulo the period.
    pub(crate) phase: u32,
    pub(crate) last_ms: Option<u64>,
    /// Drift state and quantized temperature of the previous sample.
    pub(crate) previous: Option<(i32, i16)>,
    /// The latest probe's sensitivity.
    pub(crate) sensitivity: i32,
    pub(crate) alarms: AlarmState,
    /// Consecutive bridged readings up to now.
    pub(crate) bridged: u32,
    /// The step detector's CUSUM, upward and downward, Q8 sigma units.
    pub(crate) cusum: (i32, i32),
    /// Consecutive accepted samples whose principal input equals the one before.
    pub(crate) unchanged: u16,
    /// The decoupling detector's low-passes and CUSUM.
    pub(crate) follow: Follow<C>,
}

impl<const C: usize, const D: usize, const K: usize, const B: usize, const S: usize>
    State<C, D, K, B, S>
{
    pub(crate) const fn new() -> Self {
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
            unchanged: 0,
            follow: Follow::new(),
        }
    }

    /// Copies what [`Rings`] reads (the inputs, keys and values and where they stand).
    pub(crate) fn copy_rings(&mut self, from: &Self) {
        self.inputs = from.inputs;
        self.input_head = from.input_head;
        self.keys = from.keys;
        self.values = from.values;
        self.branch_head = from.branch_head;
        self.count = from.count;
        self.phase = from.phase;
    }

    /// [`State::new`] in place (no temporary of the state's size on the stack).
    pub(crate) fn clear(&mut self) {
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
        self.unchanged = 0;
        self.follow = Follow::new();
    }

    /// Makes position `now` (input `x`, taken at `time_ms`) part of the past: its input and,
    /// in every branch whose dilation divides the phase, its key and value enter the rings.
    pub(crate) fn commit(
        &mut self,
        model: &Model<'_>,
        period: u32,
        (time_ms, x): (u64, &[i16; C]),
        now: &Position<D, B>,
    ) {
        self.input_head = (self.input_head + 1) % K;
        self.inputs[self.input_head] = *x;
        for (l, block) in model.blocks.iter().enumerate().take(B) {
            let mut offset = 0usize;
            for (bi, br) in block.branches.iter().enumerate() {
                let n = usize::from(br.keys);
                if self.phase.is_multiple_of(u32::from(br.dilation)) {
                    let (Some(heads), Some(keys), Some(values), Some(k_now), Some(v_now)) = (
                        self.branch_head.get_mut(l),
                        self.keys.get_mut(l),
                        self.values.get_mut(l),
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
        self.count = self.count.saturating_add(1);
        self.phase = (self.phase + 1).checked_rem(period).unwrap_or(0);
        self.last_ms = Some(time_ms);
        let temp = x
            .get(usize::from(model.input.temperature))
            .copied()
            .unwrap_or(0);
        self.previous = Some((now.delta_q16, temp));
    }
}

/// The monotonicity probe in flight: the probed sample's position computed again with the
/// principal reading nudged, one piece per sample from that sample on (the CNN, then each
/// block's attention and feed-forward halves), so that no sample pays for a second
/// evaluation. The rings move on meanwhile, so the probe works on a copy of them as the
/// probed sample found them.
#[derive(Clone)]
pub(crate) struct Probe<
    const C: usize,
    const D: usize,
    const K: usize,
    const B: usize,
    const S: usize,
> {
    /// Stages done; 0 when no probe is in flight.
    pub(crate) done: u16,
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
    pub(crate) const fn new() -> Self {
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

    /// Runs the probe's next stage on sample `x`, whose shipped value is `shipped_q16`, before
    /// the sample is committed to `state`: a new probe starts on every `probe_every`-th
    /// sample when none is in flight. Returns the sensitivity when the probe finishes.
    pub(crate) fn stage<const CW: usize>(
        &mut self,
        model: &Model<'_>,
        (state, period): (&State<C, D, K, B, S>, u32),
        x: &[i16; C],
        shipped_q16: i32,
    ) -> Option<i32> {
        let done = usize::from(self.done);
        if done == 0 {
            if !state
                .count
                .is_multiple_of(u32::from(model.monitors.probe_every.max(1)))
            {
                return None;
            }
            self.past.copy_rings(state);
            self.x = *x;
            if let Some(v) = self.x.first_mut() {
                *v = v.saturating_add(model.input.nudge);
            }
            self.base_q16 = shipped_q16;
        }
        let past = Rings {
            state: &self.past,
            model,
            period,
        };
        if done == 0 {
            (self.h, self.local) = front::<_, D, CW>(model, &past, &self.x);
            self.position = Position::new();
        } else if let Some(block) = model.blocks.get((done - 1) / 2) {
            let l = (done - 1) / 2;
            if done % 2 == 1 {
                attend::<_, D, B, S>(model, block, l, &past, &mut self.h, &mut self.position);
            } else {
                feed_forward(model, block, &mut self.h);
            }
        }
        self.done = self.done.saturating_add(1);
        if usize::from(self.done) < model.probe_stages() {
            return None;
        }
        self.done = 0;
        back(model, &self.h, &self.local, &mut self.position);
        let change =
            i64::from(past.shipped(self.position.value_q16, &self.x)) - i64::from(self.base_q16);
        Some(model.monitors.sensitivity_scale.apply(change))
    }
}

/// The engine's rings seen as the past of the next position.
pub(crate) struct Rings<
    's,
    'm,
    const C: usize,
    const D: usize,
    const K: usize,
    const B: usize,
    const S: usize,
> {
    pub(crate) state: &'s State<C, D, K, B, S>,
    pub(crate) model: &'s Model<'m>,
    pub(crate) period: u32,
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
    pub(crate) fn shipped(&self, network_q16: i32, x: &[i16]) -> i32 {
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

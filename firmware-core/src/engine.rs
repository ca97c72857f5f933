//! The streaming engine: one sample in, one calibrated value out, in integers.
//!
//! This is the facade a firmware engineer calls: [`Engine::load`] / [`Engine::reload`] a
//! blob, [`Engine::push`] readings, [`Engine::reference`] points, [`Engine::acknowledge`] an
//! alarm, announce [`Engine::maintenance`]. Per sample the engine checks the reading (finite,
//! in range, no time gap; `input.rs` says why one is refused), quantizes it, computes only the
//! new position through every layer (`forward.rs`) from the past its fixed-size rings hold
//! (`rings.rs`), scores the residuals and the step detector and latches the alarms
//! (`alarm.rs`), and corrects the output by the reference points taken on the device
//! (`anchor.rs`). Before the first `receptive_field` samples the output is flagged as warming
//! up.

use crate::alarm::{self, Alarms, Confidence, Scores};
use crate::anchor::{Anchor, Recalibration, ReferenceError};
use crate::blob::{self, BlobError, Dims};
use crate::fixed;
use crate::forward::{History, Position, evaluate};
use crate::input::InputError;
use crate::model::{Capacity, Model};
use crate::rings::{Probe, Rings, State};

/// What one accepted sample yields.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Output {
    /// Calibrated value, Q16.16 engineering units.
    pub value_q16: i32,
    /// Lower bound of its prediction interval (the blob's conformal half-width at the
    /// nominal coverage, times the factor reference points adapt), Q16.16.
    pub lower_q16: i32,
    /// Upper bound, Q16.16.
    pub upper_q16: i32,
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
    /// Time, uncorrected value and the blob's interval half-width of the latest output, for
    /// [`Engine::reference`].
    last_raw: Option<(u64, i32, i32)>,
    /// The latched alarms (step, decoupling), until acknowledged, a reference point or
    /// maintenance.
    latched: Alarms,
    /// Lowest common multiple of the dilations: the key pattern's period.
    period: u32,
    receptive_field: u32,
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
        latched: Alarms::none(),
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
                return Err(BlobError::Inconsistent {
                    field: "blocks.branches.dilation (key period above 65535)",
                });
            }
        }
        self.receptive_field = model.receptive_field() as u32;
        self.model = model;
        self.period = period as u32;
        self.reset();
        self.anchor = Anchor::new();
        self.last_raw = None;
        self.latched = Alarms::none();
        Ok(())
    }

    /// Clears the latched alarms, step and decoupling (the operator has seen them).
    pub fn acknowledge(&mut self) {
        self.latched = Alarms::none();
        self.state.cusum = (0, 0);
        self.state.follow.restart_cusum();
    }

    /// Maintenance the operator announces (a sensor swapped, cleaned, re-mounted): the engine
    /// restarts its context (warm-up again) without an alarm, and clears a latched one. The
    /// recalibration is kept, its points are forgotten; give a reference point afterwards to
    /// re-anchor from there.
    pub fn maintenance(&mut self) {
        self.reset();
        self.latched = Alarms::none();
        self.last_raw = None;
        self.anchor.forget_points();
    }

    /// A reference measurement `value` (engineering units) taken at `time_ms`, the time of the
    /// latest pushed reading: it scores that output's interval (a miss widens later intervals,
    /// a hit narrows them), the output correction is refitted (one point moves the offset,
    /// points spread over the range the gain too) and returned, for the caller to persist
    /// ([`Recalibration::to_bytes`]). Later outputs are corrected by it.
    pub fn reference(&mut self, time_ms: u64, value: f32) -> Result<Recalibration, ReferenceError> {
        let fitted = match self.last_raw {
            Some((t, raw, half)) if t == time_ms => {
                // Scored against the interval that output had.
                let iv = &self.model.interval;
                let interval =
                    (!iv.half_q16.is_empty()).then(|| (self.shipped(raw, half).2, iv.miss_q16));
                self.anchor.reference(raw, value, half, interval)?
            }
            _ => return Err(ReferenceError::NoOutputAt { time_ms }),
        };
        // A new reference point answers a step alarm.
        self.acknowledge();
        Ok(fitted)
    }

    /// What ships for the uncorrected value `raw_q16` with the blob's half-width `half_q16`:
    /// the corrected value held within the blob's limits, whether it was held, and its
    /// interval (within the limits too).
    fn shipped(&self, raw_q16: i32, half_q16: i32) -> (i32, bool, (i32, i32)) {
        let correction = self.anchor.current();
        let limits = &self.model.interval;
        let (value, clamped) = limits.clamp(correction.apply(raw_q16));
        let (lo, hi) = correction.bounds(value, half_q16);
        (value, clamped, (limits.clamp(lo).0, limits.clamp(hi).0))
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
        let rings = self.rings();
        evaluate::<_, D, CW, B, S>(&self.model, &rings, &x, &mut now);
        now.value_q16 = rings.shipped(now.value_q16, &x);
        let past = (&self.state, self.period);
        if let Some(sensitivity) = self.probe.stage::<CW>(&self.model, past, &x, now.value_q16) {
            self.state.sensitivity = sensitivity;
        }
        let st = &self.state;
        let mut scores = alarm::residual_scores(
            &self.model,
            st.previous,
            st.sensitivity,
            &x,
            (&now.z, now.delta_q16),
        );
        // A principal input equal to the last one's, on an accepted reading, extends the run
        // the stuck alarm counts (a bridged one repeats the last by construction).
        let same = st.count > 0 && self.rings().input(1).first() == x.first();
        let unchanged = match (bridged, same) {
            (Some(_), _) => st.unchanged,
            (None, true) => st.unchanged.saturating_add(1),
            (None, false) => 0,
        };
        let stuck_after = self.model.monitors.stuck_after;
        let stuck = stuck_after > 0 && unchanged >= stuck_after;
        let (step_q8, cusum) = alarm::step_innovation(&self.model, &self.rings(), st.cusum, &x);
        scores.step_q8 = step_q8;
        self.state.cusum = cusum;
        self.state.unchanged = unchanged;
        if step_q8 > self.model.monitors.step_h_q8 {
            self.latched = Alarms(self.latched.0 | Alarms::STEP.0);
            self.state.cusum = (0, 0);
            // The reading jumped: the earlier reference points describe another calibration.
            self.anchor.forget_points();
        }
        // A bridged reading repeats the last one: it says nothing about following.
        scores.follow_q8 = match bridged {
            None => self.state.follow.score(&self.model.monitors.follow, &x),
            Some(_) => self.state.follow.cusum(),
        };
        if scores.follow_q8 > self.model.monitors.follow_h_q8 {
            self.latched = Alarms(self.latched.0 | Alarms::DECOUPLED.0);
            self.state.follow.restart_cusum();
        }
        self.state
            .commit(&self.model, self.period, (time_ms, &x), &now);
        let half = self.model.interval.half(scores.stratum);
        self.last_raw = Some((time_ms, now.value_q16, half));
        let (value_q16, clamped, (lower_q16, upper_q16)) = self.shipped(now.value_q16, half);
        let warm = self.state.count >= self.receptive_field;
        let (alarms, confidence) = self.state.alarms.judge(
            &scores,
            &self.model.monitors,
            warm,
            (self.latched, stuck, bridged.is_some()),
        );
        // A value held at a physical limit is at most `Degraded`.
        let confidence = match confidence {
            Confidence::Ok if clamped => Confidence::Degraded,
            c => c,
        };
        Ok(Output {
            value_q16,
            lower_q16,
            upper_q16,
            delta_q16: now.delta_q16,
            confidence,
            alarms,
            request_reference: !alarms.is_empty(),
            scores,
            bridged,
        })
    }
}

fn gcd(a: u64, b: u64) -> u64 {
    match a.checked_rem(b) {
        Some(r) => gcd(b, r),
        None => a,
    }
}

//! Residual alarms and the confidence flag (docs/design.md 6.4).
//!
//! Three residuals are scored every step against thresholds exported in the blob (from the
//! engine's own residuals on the target's validation part, so the statistics describe
//! exactly what the engine computes): the drift head's relaxation residual, the monotonicity
//! probe (sensitivity of the output to a nudge of the principal reading), and the squared
//! distance of the fused feature to the nearest training stratum. A score over its threshold
//! for `raise_after` consecutive samples raises that alarm; `clear_after` consecutive samples
//! under it clear it (hysteresis, so a marginal score does not make the alarm flicker).
//!
//! The step detector is separate: the principal reading's one-step innovation (against its
//! prediction from its own recent differences and the other channels' changes), in units of
//! a noise scale the other channels give, into a two-sided CUSUM; its alarm latches until the
//! operator acknowledges it, a reference point arrives or maintenance is announced.

use crate::forward::History;
use crate::model::{Model, Monitors};

/// The residual alarm kinds, as a bit set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Alarms(pub u8);

impl Alarms {
    /// The drift state does not relax as the device's physics says.
    pub const RELAXATION: Alarms = Alarms(1);
    /// The output no longer rises with the principal reading as it should.
    pub const MONOTONICITY: Alarms = Alarms(2);
    /// The operating point is far from every training stratum.
    pub const OUT_OF_DISTRIBUTION: Alarms = Alarms(4);
    /// The principal reading jumped: its one-step innovation's CUSUM crossed its level.
    /// Latched until [`crate::Engine::acknowledge`], a reference point or maintenance.
    pub const STEP: Alarms = Alarms(8);
    /// The principal reading has not moved by one input quantum for the blob's `stuck_after`
    /// samples: a frozen transmitter or a held value. Cleared by the next change.
    pub const STUCK: Alarms = Alarms(16);
    /// The principal reading no longer follows the process the other channels show (a
    /// sensing element come loose, [`crate::Follow`]). Latched like [`Alarms::STEP`].
    pub const DECOUPLED: Alarms = Alarms(32);

    /// No alarm.
    pub const fn none() -> Alarms {
        Alarms(0)
    }
    /// Whether every alarm of `other` is raised.
    pub const fn contains(self, other: Alarms) -> bool {
        self.0 & other.0 == other.0
    }
    /// Whether no alarm is raised.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }
}

/// How far the current value can be trusted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Confidence {
    /// Fewer samples than the receptive field since the start: no residual is scored yet.
    WarmingUp,
    /// Every residual within its threshold.
    Ok,
    /// A residual is over its threshold, not yet for long enough to raise an alarm.
    Degraded,
    /// An alarm is raised: the calibration is not to be trusted.
    Untrusted,
}

impl Confidence {
    /// The flag as a number (0 warming up, 1 ok, 2 degraded, 3 untrusted), for compact logs
    /// such as the firmware's output lines.
    pub const fn code(self) -> u8 {
        match self {
            Confidence::WarmingUp => 0,
            Confidence::Ok => 1,
            Confidence::Degraded => 2,
            Confidence::Untrusted => 3,
        }
    }
}

/// The residual scores of one sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Scores {
    /// Relaxation residual, Q16.16 normalised units (0 for the first sample).
    pub relax_q16: i32,
    /// Sensitivity of the output to the principal reading, Q16.16 normalised units.
    pub sensitivity_q16: i32,
    /// Squared distance to the nearest stratum centroid, fused-feature units squared.
    pub ood_sq: u64,
    /// The step detector's CUSUM (the larger direction), Q8 sigma units.
    pub step_q8: i32,
    /// The decoupling detector's CUSUM, Q8 log-likelihood units.
    pub follow_q8: i32,
    /// Index of the nearest stratum centroid (its noise scale is the step detector's).
    pub stratum: u16,
}

impl Scores {
    /// Which residuals are over their thresholds.
    pub fn over(&self, m: &Monitors<'_>) -> Alarms {
        let mut a = 0u8;
        if self.relax_q16.unsigned_abs() > m.relax_q16.unsigned_abs() {
            a |= Alarms::RELAXATION.0;
        }
        if self.sensitivity_q16 < m.sensitivity_min_q16 {
            a |= Alarms::MONOTONICITY.0;
        }
        if self.ood_sq > m.ood_sq {
            a |= Alarms::OUT_OF_DISTRIBUTION.0;
        }
        Alarms(a)
    }
}

/// Persistence counters of the three alarms.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AlarmState {
    over: [u16; 3],
    under: [u16; 3],
    raised: Alarms,
}

impl AlarmState {
    /// No alarm, counters at zero.
    pub const fn new() -> Self {
        AlarmState {
            over: [0; 3],
            under: [0; 3],
            raised: Alarms(0),
        }
    }

    /// Alarms currently raised.
    #[cfg(test)]
    pub fn raised(&self) -> Alarms {
        self.raised
    }

    /// Feeds one sample's over-threshold set; returns the raised alarms.
    pub fn update(&mut self, over: Alarms, raise_after: u16, clear_after: u16) -> Alarms {
        for i in 0..3 {
            let bit = 1u8 << i;
            if over.0 & bit != 0 {
                self.over[i] = self.over[i].saturating_add(1);
                self.under[i] = 0;
                if self.over[i] >= raise_after {
                    self.raised.0 |= bit;
                }
            } else {
                self.under[i] = self.under[i].saturating_add(1);
                self.over[i] = 0;
                if self.under[i] >= clear_after {
                    self.raised.0 &= !bit;
                }
            }
        }
        self.raised
    }

    /// One sample's verdict from its `scores`: the persistent alarms (scored only once `warm`,
    /// past the receptive field), the `latched` ones (step, decoupling) and the stuck one on
    /// top, and the confidence (at most `Degraded` for a `bridged` reading).
    pub(crate) fn judge(
        &mut self,
        scores: &Scores,
        m: &Monitors<'_>,
        warm: bool,
        (latched, stuck, bridged): (Alarms, bool, bool),
    ) -> (Alarms, Confidence) {
        let over = if warm { scores.over(m) } else { Alarms::none() };
        let mut alarms = Alarms(self.update(over, m.raise_after, m.clear_after).0 | latched.0);
        if stuck {
            alarms = Alarms(alarms.0 | Alarms::STUCK.0);
        }
        let confidence = if !warm {
            Confidence::WarmingUp
        } else if !alarms.is_empty() {
            Confidence::Untrusted
        } else if !over.is_empty() || bridged {
            Confidence::Degraded
        } else {
            Confidence::Ok
        };
        (alarms, confidence)
    }
}

/// The residual scores of a position whose fused feature is `z` and drift state `delta_q16`
/// (input `x`): the relaxation residual against the `previous` sample's drift state and
/// temperature, the latest finished probe's `sensitivity`, the distance to the nearest
/// stratum. The step score is left at 0 ([`step_innovation`] gives it).
pub(crate) fn residual_scores(
    model: &Model<'_>,
    previous: Option<(i32, i16)>,
    sensitivity: i32,
    x: &[i16],
    (z, delta_q16): (&[i16], i32),
) -> Scores {
    let input = &model.input;
    let physics = &model.physics;
    let temp = x.get(usize::from(input.temperature)).copied().unwrap_or(0);
    let relax_q16 = match previous {
        Some((prev_delta, prev_temp)) => {
            let decayed = (i64::from(physics.decay_q31) * i64::from(prev_delta)) >> 31;
            let coupling =
                ((i64::from(temp) - i64::from(prev_temp)) * i64::from(physics.kappa_q24)) >> 24;
            let r = i64::from(delta_q16) - decayed - coupling;
            r.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
        }
        None => 0,
    };
    let m = &model.monitors;
    let d = model.d_model();
    let (ood_sq, nearest) = (0..model.centroids())
        .map(|c| {
            let dist = z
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
        sensitivity_q16: sensitivity,
        ood_sq,
        step_q8: 0,
        follow_q8: 0,
        stratum: u16::try_from(nearest).unwrap_or(u16::MAX),
    }
}

/// Lags of the principal's difference the step predictor weighs (format 10; 3 before).
pub const STEP_LAGS: usize = 6;

/// Features of the step predictor for `channels` input channels: the principal's
/// [`STEP_LAGS`] previous differences, then each other channel's current and previous one.
pub const fn step_features(channels: usize) -> usize {
    STEP_LAGS + 2 * channels.saturating_sub(1)
}

/// Largest noise ratio (sigma over the noise model's floor) the predictor's weights follow, Q8.
const STEP_SCALE_MAX_Q8: i64 = 16 << 8;

/// Bound of one effective predictor weight (Q16): with at most 2^17 per feature and fewer
/// than 2^6 features, the sum stays within i64.
const STEP_WEIGHT_MAX: i64 = 1 << 40;

/// The step detector on reading `x` after the past `history`: the principal's difference
/// against its prediction from its [`STEP_LAGS`] previous differences and the other channels'
/// changes, in units of the noise scale the other channels' current values give, into the
/// two-sided CUSUM `cusum`. The predictor's weights follow the noise ratio `s` (sigma over the
/// noise model's floor, 1 to 16): `w0 + w1 s + w2 s^2` per feature, so that under vibration,
/// where white noise dominates the reading, the predictor smooths it, and in a calm line it
/// follows the process. Returns the larger side (Q8 sigma units) and the new CUSUM. Needs
/// `STEP_LAGS + 1` earlier samples since the last restart (0 and `cusum` unchanged before).
pub(crate) fn step_innovation(
    model: &Model<'_>,
    history: &impl History,
    cusum: (i32, i32),
    x: &[i16],
) -> (i32, (i32, i32)) {
    let m = &model.monitors;
    let noise = &m.step_noise;
    if noise.is_empty() {
        return (0, cusum);
    }
    let weighted: i64 = (1..model.channels())
        .map(|ch| i64::from(noise.get(1 + ch)) * i64::from(x.get(ch).copied().unwrap_or(0)))
        .sum();
    let floor_q8 = i64::from(noise.get(0)).max(1);
    let sigma_q8 = (i64::from(noise.get(1)) + (weighted >> 8)).max(floor_q8);
    let s_q8 = (sigma_q8 << 8)
        .checked_div(floor_q8)
        .unwrap_or(256)
        .clamp(256, STEP_SCALE_MAX_Q8);
    let past: [&[i16]; STEP_LAGS + 1] = core::array::from_fn(|j| history.input(j + 1));
    if past[STEP_LAGS].is_empty() {
        return (0, cusum);
    }
    let at = |v: &[i16], ch: usize| i32::from(v.get(ch).copied().unwrap_or(0));
    // The principal `age` samples ago (0: now).
    let principal = |age: usize| match age.checked_sub(1) {
        None => at(x, 0),
        Some(i) => at(past.get(i).copied().unwrap_or(&[]), 0),
    };
    let w = &m.step_predictor_q16;
    let nf = step_features(model.channels());
    let weight = |i: usize| {
        let (w0, w1, w2) = (
            i64::from(w.get(i)),
            i64::from(w.get(nf + i)),
            i64::from(w.get(2 * nf + i)),
        );
        (w0 + ((w1 * s_q8) >> 8) + ((w2 * s_q8 * s_q8) >> 16))
            .clamp(-STEP_WEIGHT_MAX, STEP_WEIGHT_MAX)
    };
    let mut acc: i64 = (1..=STEP_LAGS)
        .map(|j| weight(j - 1) * i64::from(principal(j) - principal(j + 1)))
        .sum();
    for ch in 1..model.channels() {
        let now_d = at(x, ch) - at(past[0], ch);
        let before_d = at(past[0], ch) - at(past[1], ch);
        let k = STEP_LAGS + 2 * (ch - 1);
        acc += weight(k) * i64::from(now_d) + weight(k + 1) * i64::from(before_d);
    }
    let predicted = acc >> 16;
    let e = i64::from(principal(0) - principal(1)) - predicted;
    let z = (e << 16)
        .checked_div(sigma_q8)
        .unwrap_or(0)
        .clamp(-(1 << 24), 1 << 24) as i32;
    let (up, down) = cusum;
    let k = m.step_k_q8;
    let up = up.saturating_add(z).saturating_sub(k).clamp(0, 1 << 28);
    let down = down.saturating_sub(z).saturating_sub(k).clamp(0, 1 << 28);
    (up.max(down), (up, down))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raise_after_k_and_clear_with_hysteresis() {
        let mut s = AlarmState::new();
        let r = Alarms::RELAXATION;
        // Two over, one under: not raised (the run restarts).
        assert!(s.update(r, 3, 4).is_empty());
        assert!(s.update(r, 3, 4).is_empty());
        assert!(s.update(Alarms::none(), 3, 4).is_empty());
        for _ in 0..2 {
            assert!(s.update(r, 3, 4).is_empty());
        }
        assert!(s.update(r, 3, 4).contains(r), "third consecutive raises");
        for _ in 0..3 {
            assert!(s.update(Alarms::none(), 3, 4).contains(r), "held");
        }
        assert!(s.update(Alarms::none(), 3, 4).is_empty(), "cleared after 4");
        // Kinds are independent.
        for _ in 0..3 {
            s.update(Alarms::OUT_OF_DISTRIBUTION, 3, 4);
        }
        assert_eq!(s.raised(), Alarms::OUT_OF_DISTRIBUTION);
    }
}

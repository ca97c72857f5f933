//! Residual alarms and the confidence flag (docs/design.md 6.4).
//!
//! Three residuals are scored every step against thresholds exported in the blob (from the
//! engine's own residuals on the target's validation part, so the statistics describe
//! exactly what the engine computes): the drift head's relaxation residual, the monotonicity
//! probe (sensitivity of the output to a nudge of the principal reading), and the squared
//! distance of the fused feature to the nearest training stratum. A score over its threshold
//! for `raise_after` consecutive samples raises that alarm; `clear_after` consecutive samples
//! under it clear it (hysteresis, so a marginal score does not make the alarm flicker).

use crate::model::Monitors;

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

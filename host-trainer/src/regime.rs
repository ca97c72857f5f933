//! The five operating regimes of the simulated plant (docs/design.md 3).
//!
//! They are shared by the simulator (which schedules them), the data pipeline (which
//! stratifies label masks and splits by them) and later the alignment loss (MMD within
//! strata). Their snake_case names are what the CSV `regime` column holds.

use serde::{Deserialize, Serialize};

/// One operating regime of a production line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Regime {
    /// Constant low load held at a few set points.
    SteadyLowLoad,
    /// Slow load ramps across the whole range.
    RampedLoad,
    /// Production cycles alternating between a low and a high plateau.
    Cyclic,
    /// A heater warms the sensor body; thermal drift dominates.
    WarmUp,
    /// Strong mechanical vibration with bursts; load disturbed.
    HighVibration,
}

impl Regime {
    /// Every regime, in the order used for tables and the `balanced` label policy.
    pub const ALL: [Regime; 5] = [
        Regime::SteadyLowLoad,
        Regime::RampedLoad,
        Regime::Cyclic,
        Regime::WarmUp,
        Regime::HighVibration,
    ];

    /// The name written in CSV files and reports.
    pub fn name(self) -> &'static str {
        match self {
            Regime::SteadyLowLoad => "steady_low_load",
            Regime::RampedLoad => "ramped_load",
            Regime::Cyclic => "cyclic",
            Regime::WarmUp => "warm_up",
            Regime::HighVibration => "high_vibration",
        }
    }

    /// The name of the activity pattern a file without a regime column gets in this regime's
    /// place ([`crate::data::strata`]): words about the reading, not about the simulator's
    /// plant, which a gas sensor or a flow meter does not have.
    pub fn activity_name(self) -> &'static str {
        match self {
            Regime::SteadyLowLoad => "steady",
            Regime::RampedLoad => "trend",
            Regime::Cyclic => "varying",
            Regime::WarmUp => "temperature_change",
            Regime::HighVibration => "rough",
        }
    }

    /// Whether a stratum named `name` is warm-up: the simulator's regime, or the temperature
    /// change a file without a regime column gets in its place.
    pub fn is_warm_up(name: &str) -> bool {
        name == Regime::WarmUp.name() || name == Regime::WarmUp.activity_name()
    }

    /// Parses a name as written by [`Regime::name`].
    pub fn from_name(name: &str) -> Option<Regime> {
        Regime::ALL.into_iter().find(|r| r.name() == name)
    }

    /// Position in [`Regime::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

impl std::fmt::Display for Regime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_index_matches_order() {
        for (i, r) in Regime::ALL.into_iter().enumerate() {
            assert_eq!(Regime::from_name(r.name()), Some(r));
            assert_eq!(r.index(), i);
        }
        assert_eq!(Regime::from_name("warmup"), None);
    }
}

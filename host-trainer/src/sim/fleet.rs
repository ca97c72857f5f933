//! A simulated fleet: many target units of one sensor type, drawn around the built-in lines.
//!
//! A plant installs dozens to hundreds of transmitters of one type, and no two are alike; to
//! develop and test the fleet commands on something like that, each unit's sensor parameters
//! are drawn, seeded, around one of the plant's target lines (unit `i` around target `i mod
//! n`): gain and offset shifted, every time constant, width and coefficient scaled by a
//! log-normal factor. The spreads are wider than the built-in lines differ from each other, so
//! some units are hard (long lags, strong drift, much noise). The process and the source stay
//! the plant's.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

use super::params::{LineParams, Plant, Role};

/// Standard deviation of the log of the factor each scale-like parameter is multiplied by.
const LOG_SPREAD: f64 = 0.35;

/// Standard deviation of the gain's relative shift.
const GAIN_SPREAD: f64 = 0.12;

/// Standard deviation of the offset's shift, in units of the process span.
const OFFSET_SPREAD: f64 = 0.08;

/// One unit of a simulated fleet: its id, the line it was drawn around and its parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DrawnUnit {
    /// Unit id (the CSV's stem): `U000`, `U001`, ...
    pub id: String,
    /// The plant's target line the unit was drawn around.
    pub around: String,
    /// The unit's sensor, as the simulator takes it.
    pub params: LineParams,
}

/// The id of unit `i` of a fleet of `n` (zero-padded to the width of `n - 1`, at least 3).
pub fn unit_id(i: usize, n: usize) -> String {
    let width = n.saturating_sub(1).to_string().len().max(3);
    format!("U{i:0width$}")
}

/// `units` target units drawn around `plant`'s targets with `seed` (the source line kept).
/// Returns the plant with its targets replaced by the units, and the draws. None when the
/// plant has no target line to draw around.
pub fn fleet_plant(plant: &Plant, units: usize, seed: u64) -> Option<(Plant, Vec<DrawnUnit>)> {
    let targets: Vec<&LineParams> = plant
        .lines
        .iter()
        .filter(|l| l.role == Role::Target)
        .collect();
    if targets.is_empty() {
        return None;
    }
    let span = (plant.process.value_high - plant.process.value_low).abs();
    let mut drawn = Vec::with_capacity(units);
    for i in 0..units {
        let base = targets[i % targets.len()];
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(i as u64 + 1);
        let mut normal = || -> f64 { rng.sample(StandardNormal) };
        let mut scaled = |v: f64| v * (LOG_SPREAD * normal()).exp();
        let mut p = base.clone();
        p.name = unit_id(i, units);
        p.dead_time_s = scaled(p.dead_time_s);
        p.lag_s = scaled(p.lag_s);
        p.hysteresis = scaled(p.hysteresis);
        p.nonlinearity = scaled(p.nonlinearity);
        p.noise_sigma = scaled(p.noise_sigma);
        p.vibration_noise = scaled(p.vibration_noise);
        p.thermal_coupling = scaled(p.thermal_coupling);
        p.thermal_transient = scaled(p.thermal_transient);
        p.thermal_transient_tau_s = scaled(p.thermal_transient_tau_s);
        p.drift_per_hour = scaled(p.drift_per_hour);
        p.reset_interval_hours = scaled(p.reset_interval_hours);
        let mut normal = || -> f64 { rng.sample(StandardNormal) };
        p.gain *= 1.0 + GAIN_SPREAD * normal();
        p.offset += OFFSET_SPREAD * span * normal();
        // An AR coefficient stays below one: shift it on the logit scale.
        let logit = (p.noise_ar / (1.0 - p.noise_ar)).ln() + LOG_SPREAD * normal();
        p.noise_ar = (1.0 / (1.0 + (-logit).exp())).min(0.98);
        drawn.push(DrawnUnit {
            id: p.name.clone(),
            around: base.name.clone(),
            params: p,
        });
    }
    let mut fleet = plant.clone();
    fleet.seed = seed;
    fleet.lines.retain(|l| l.role == Role::Source);
    fleet.lines.extend(drawn.iter().map(|u| u.params.clone()));
    Some((fleet, drawn))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_are_seeded_spread_around_the_targets_and_valid() {
        let plant = Plant::builtin();
        let (fleet, units) = fleet_plant(&plant, 12, 7).unwrap();
        assert_eq!(fleet.lines.len(), 13);
        assert_eq!(fleet.lines[0].role, Role::Source);
        assert_eq!(units[0].id, "U000");
        assert_eq!(units[11].id, "U011");
        assert_eq!(units[6].around, "T2");
        fleet.validate().unwrap();
        // Seeded: the same draw twice, another seed another draw; no two units alike.
        assert_eq!(fleet_plant(&plant, 12, 7).unwrap().1, units);
        assert_ne!(fleet_plant(&plant, 12, 8).unwrap().1, units);
        let t1 = plant.line("T1").unwrap();
        assert_ne!(units[0].params.lag_s, t1.lag_s);
        assert_ne!(units[0].params.gain, units[5].params.gain);
        assert_eq!(unit_id(7, 1000), "U007");
        assert_eq!(unit_id(7, 10_000), "U0007");
    }
}

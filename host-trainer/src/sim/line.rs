//! Time-stepping of one production line: process, operating variables and the line's sensor.
//!
//! The process is the same nominal task on every line: a first-order actuator follows a load
//! command shaped by the regime, an Ornstein-Uhlenbeck disturbance rides on it, the sensor
//! body relaxes thermally towards ambient plus load and heater heating. The line's own sensor
//! then distorts the true value as documented on [`LineParams`].

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::params::{LineParams, Plant, ProcessParams};
use crate::regime::Regime;

/// The columns of one simulated line, one entry per sample.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LineRecord {
    /// Seconds since the start of the line.
    pub time_s: Vec<f64>,
    /// Principal raw sensor reading (the line's distorted view of the value).
    pub raw: Vec<f64>,
    /// Sensor body temperature, degrees C.
    pub temp_body: Vec<f64>,
    /// Load command in [0, 1].
    pub load_cmd: Vec<f64>,
    /// Line speed, m/min.
    pub line_speed: Vec<f64>,
    /// Vibration indicator, mm/s RMS.
    pub vibration: Vec<f64>,
    /// Ambient temperature, degrees C.
    pub temp_ambient: Vec<f64>,
    /// Reference instrument reading: true value plus reference noise, units.
    pub reference: Vec<f64>,
    /// True operating regime.
    pub regime: Vec<Regime>,
}

impl LineRecord {
    /// An empty record with room for `n` samples.
    pub fn with_capacity(n: usize) -> Self {
        let v = || Vec::with_capacity(n);
        LineRecord {
            time_s: v(),
            raw: v(),
            temp_body: v(),
            load_cmd: v(),
            line_speed: v(),
            vibration: v(),
            temp_ambient: v(),
            reference: v(),
            regime: Vec::with_capacity(n),
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// True when the record has no samples.
    pub fn is_empty(&self) -> bool {
        self.time_s.is_empty()
    }
}

/// Piecewise-linear load command: ramps to a target, holds, then asks the regime for the next move.
struct LoadProfile {
    level: f64,
    step: f64,
    ramp_left: usize,
    hold_left: usize,
    /// Which plateau of a cyclic block comes next (`true` = high).
    cyclic_high: bool,
    cyclic_levels: (f64, f64),
}

impl LoadProfile {
    fn next<R: Rng>(&mut self, regime: Regime, new_block: bool, spm: f64, rng: &mut R) -> f64 {
        if new_block {
            self.ramp_left = 0;
            self.hold_left = 0;
            if regime == Regime::Cyclic {
                self.cyclic_levels = (rng.random_range(0.25..0.45), rng.random_range(0.7..0.95));
            }
        }
        if self.ramp_left == 0 && self.hold_left == 0 {
            let minutes = |rng: &mut R, lo: f64, hi: f64| {
                ((rng.random_range(lo..hi) * spm).round() as usize).max(1)
            };
            let (target, ramp, hold) = match regime {
                Regime::SteadyLowLoad => (
                    rng.random_range(0.05..0.4),
                    minutes(rng, 0.4, 0.6),
                    minutes(rng, 8.0, 15.0),
                ),
                Regime::RampedLoad => (
                    rng.random_range(0.1..0.95),
                    minutes(rng, 5.0, 15.0),
                    minutes(rng, 0.5, 2.0),
                ),
                Regime::Cyclic => {
                    self.cyclic_high = !self.cyclic_high;
                    let (lo, hi) = self.cyclic_levels;
                    let target = if self.cyclic_high { hi } else { lo };
                    (target, minutes(rng, 0.33, 0.67), minutes(rng, 3.0, 5.0))
                }
                Regime::WarmUp => (
                    rng.random_range(0.4..0.6),
                    minutes(rng, 0.8, 1.2),
                    minutes(rng, 10.0, 20.0),
                ),
                Regime::HighVibration => (
                    rng.random_range(0.3..0.7),
                    minutes(rng, 0.1, 0.25),
                    minutes(rng, 1.0, 3.0),
                ),
            };
            self.step = (target - self.level) / ramp as f64;
            self.ramp_left = ramp;
            self.hold_left = hold;
        }
        if self.ramp_left > 0 {
            self.level += self.step;
            self.ramp_left -= 1;
        } else {
            self.hold_left -= 1;
        }
        self.level.clamp(0.0, 1.0)
    }
}

/// First-order discrete relaxation coefficient `exp(-dt / tau)` (0 for `tau == 0`).
fn decay(dt: f64, tau: f64) -> f64 {
    if tau > 0.0 { (-dt / tau).exp() } else { 0.0 }
}

/// The line speed's wobble in the cyclic regime at time `t`, m/min (0 elsewhere).
fn cyclic_wobble(regime: Regime, t: f64) -> f64 {
    if regime == Regime::Cyclic {
        4.0 * (2.0 * std::f64::consts::PI * t / 90.0).sin()
    } else {
        0.0
    }
}

/// The heater's share of the body temperature's equilibrium in the warm-up regime, C (0
/// elsewhere).
fn warm_up_heating(regime: Regime, p: &ProcessParams) -> f64 {
    if regime == Regime::WarmUp {
        p.warmup_heating_c
    } else {
        0.0
    }
}

/// Vibration bursts under high vibration: one starts at random (a normal draw above 2.1),
/// lasts 5 to about 50 samples, and adds 2 to about 4 mm/s.
#[derive(Default)]
struct Bursts {
    left: usize,
    amp: f64,
}

impl Bursts {
    /// The vibration indicator of a sample at `line_speed` (`vibrating`: in the high-vibration
    /// regime), drawing from `normal` in a fixed order.
    fn vibration(
        &mut self,
        vibrating: bool,
        line_speed: f64,
        normal: &mut impl FnMut() -> f64,
    ) -> f64 {
        if self.left == 0 && vibrating && normal() > 2.1 {
            self.left = (5.0 + 15.0 * normal().abs()) as usize;
            self.amp = 2.0 + normal().abs();
        }
        let burst = if self.left > 0 {
            self.left -= 1;
            self.amp
        } else {
            0.0
        };
        let vib_base = 0.3 + 0.008 * line_speed + if vibrating { 3.0 } else { 0.0 };
        (vib_base + burst + 0.05 * normal().abs() * (1.0 + vib_base)).max(0.0)
    }
}

/// Simulates `line` over the given regime schedule.
pub fn simulate_line(
    bench: &Plant,
    line: &LineParams,
    regimes: Vec<Regime>,
    rng: &mut impl Rng,
) -> LineRecord {
    let n = regimes.len();
    let p = &bench.process;
    let dt = bench.dt_s;
    let spm = 60.0 / dt;
    // The load profile draws from its own generator so that the shape of the operating
    // schedule does not depend on how many noise draws the physics consumes.
    let mut profile_rng = ChaCha8Rng::seed_from_u64(rng.random());
    let mut normal = || -> f64 { rng.sample(StandardNormal) };
    let mut rec = LineRecord::with_capacity(n);
    let mut profile = LoadProfile {
        level: 0.2,
        step: 0.0,
        ramp_left: 0,
        hold_left: 0,
        cyclic_high: false,
        cyclic_levels: (0.3, 0.8),
    };

    let span = p.value_high - p.value_low;
    let mid = 0.5 * (p.value_low + p.value_high);
    let a_act = decay(dt, p.actuator_tau_s);
    let a_dist = decay(dt, p.disturbance_tau_s);
    let a_therm = decay(dt, p.thermal_tau_s);
    let a_speed = decay(dt, 60.0);
    let a_amb = decay(dt, 7200.0);
    let a_lag = decay(dt, line.lag_s);
    let a_delta = decay(dt, line.thermal_transient_tau_s);
    let a_noise = line.noise_ar;
    let noise_innov = line.noise_sigma * (1.0 - a_noise * a_noise).sqrt();
    let dist_innov = p.disturbance_sigma * (1.0 - a_dist * a_dist).sqrt();
    let delay = (line.dead_time_s / dt).round() as usize;
    let ambient_phase = normal() * 0.5;
    let reset_every = (line.reset_interval_hours * 3600.0 / dt).round() as usize;

    let mut actuator = p.value_low + span * profile.level;
    let mut disturbance = 0.0;
    let mut ambient_walk = 0.0;
    let mut speed_filtered = 30.0 + 90.0 * profile.level;
    let ambient0 = p.ambient_mean_c + p.ambient_swing_c * ambient_phase.sin();
    let mut temp_body = ambient0 + p.load_heating_c * profile.level;
    let mut delayed = std::collections::VecDeque::from(vec![actuator; delay + 1]);
    let mut lagged = actuator;
    let mut played = actuator;
    let mut delta = 0.0;
    let mut noise = 0.0;
    let mut bursts = Bursts::default();
    let mut since_reset = 0usize;

    let mut previous_regime = None;
    for (k, regime) in regimes.into_iter().enumerate() {
        let t = k as f64 * dt;
        let new_block = previous_regime != Some(regime);
        previous_regime = Some(regime);
        let load = profile.next(regime, new_block, spm, &mut profile_rng);

        // Operating variables.
        speed_filtered = a_speed * speed_filtered + (1.0 - a_speed) * (30.0 + 90.0 * load);
        let line_speed = speed_filtered + cyclic_wobble(regime, t) + 0.5 * normal();
        let vibrating = regime == Regime::HighVibration;
        let vibration = bursts.vibration(vibrating, line_speed, &mut normal);
        ambient_walk = a_amb * ambient_walk + 0.5 * (1.0 - a_amb * a_amb).sqrt() * normal();
        let temp_ambient = p.ambient_mean_c
            + p.ambient_swing_c * (2.0 * std::f64::consts::PI * t / 86_400.0 + ambient_phase).sin()
            + ambient_walk;
        let heater = warm_up_heating(regime, p);
        let temp_prev = temp_body;
        let temp_eq = temp_ambient + p.load_heating_c * load + heater;
        temp_body = a_therm * temp_body + (1.0 - a_therm) * temp_eq + 0.01 * normal();

        // The true value: actuator response plus process disturbance (stronger under vibration).
        actuator = a_act * actuator + (1.0 - a_act) * (p.value_low + span * load);
        let shake = if vibrating { 2.0 } else { 1.0 };
        disturbance = a_dist * disturbance + shake * dist_innov * normal();
        let truth = actuator + disturbance;
        let reference = truth + p.reference_noise * normal();

        // The line's sensor.
        delayed.push_back(truth);
        let seen = delayed.pop_front().unwrap_or(truth);
        lagged = a_lag * lagged + (1.0 - a_lag) * seen;
        let half = 0.5 * line.hysteresis;
        played = played.clamp(lagged - half, lagged + half);
        let shaped = played + line.nonlinearity * (played - mid) * (played - mid);
        delta = a_delta * delta + line.thermal_transient * (temp_body - temp_prev);
        if reset_every > 0 && since_reset >= reset_every {
            since_reset = 0;
        }
        let drift = line.drift_per_hour * since_reset as f64 * dt / 3600.0;
        since_reset += 1;
        noise = a_noise * noise + noise_innov * normal();
        let raw = line.gain * shaped
            + line.offset
            + line.thermal_coupling * (temp_body - line.thermal_ref_c)
            + delta
            + drift
            + noise
            + line.vibration_noise * vibration * normal();

        rec.time_s.push(t);
        rec.raw.push(raw);
        rec.temp_body.push(temp_body);
        rec.load_cmd.push(load);
        rec.line_speed.push(line_speed);
        rec.vibration.push(vibration);
        rec.temp_ambient.push(temp_ambient);
        rec.reference.push(reference);
        rec.regime.push(regime);
    }
    rec
}

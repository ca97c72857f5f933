//! Regime schedule: the operating regimes of a line, laid out in blocks.
//!
//! Each chronological split part (train, validation, test) is scheduled on its own and opens
//! with one block of every regime in a random order, so every regime appears in every part
//! (the later evaluation needs all of them in training and in test). After that, blocks of a
//! random regime other than the previous one follow until the part is full.

use rand::Rng;
use rand::seq::SliceRandom;

use super::params::{LineParams, Plant};
use crate::data::split::part_lengths;
use crate::regime::Regime;

pub use super::params::MIN_SAMPLES_PER_PART;

/// The regime of every sample of `line`.
pub fn schedule(bench: &Plant, line: &LineParams, rng: &mut impl Rng) -> Vec<Regime> {
    let n = bench.samples_of(line);
    let samples_per_minute = 60.0 / bench.dt_s;
    let mut out = Vec::with_capacity(n);
    for part in part_lengths(n, &bench.split) {
        // Five blocks must fit: shrink the block lengths of short parts.
        let fit = (part / Regime::ALL.len()).max(1);
        let max_len =
            ((bench.process.block_max_minutes * samples_per_minute) as usize).clamp(1, fit);
        let min_len =
            ((bench.process.block_min_minutes * samples_per_minute) as usize).clamp(1, max_len);
        let mut opening = Regime::ALL;
        opening.shuffle(rng);
        let mut filled = 0;
        let mut previous: Option<Regime> = None;
        let mut k = 0;
        while filled < part {
            let regime = match opening.get(k) {
                Some(&r) => r,
                None => loop {
                    let r = Regime::ALL[rng.random_range(0..Regime::ALL.len())];
                    if Some(r) != previous {
                        break r;
                    }
                },
            };
            let len = rng.random_range(min_len..=max_len).min(part - filled);
            out.extend(std::iter::repeat_n(regime, len));
            filled += len;
            previous = Some(regime);
            k += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_part_holds_every_regime_even_when_short() {
        let mut bench = Plant::builtin();
        for hours in [24.0, 1.0, 0.05] {
            bench.target_hours = hours;
            let line = bench.line("T2").unwrap().clone();
            let n = bench.samples_of(&line);
            let regimes = schedule(&bench, &line, &mut ChaCha8Rng::seed_from_u64(3));
            assert_eq!(regimes.len(), n);
            let [a, b, _] = part_lengths(n, &bench.split);
            for part in [&regimes[..a], &regimes[a..a + b], &regimes[a + b..]] {
                for r in Regime::ALL {
                    assert!(part.contains(&r), "{r} missing at {hours} h");
                }
            }
        }
    }
}

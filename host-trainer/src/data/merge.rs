//! Several well-calibrated source units as one source domain.
//!
//! Each unit is split chronologically on its own, and the merged series holds every unit's
//! training part, then every validation part, then every test part, so that the merged
//! series' own chronological split gives (up to one row per unit, from floor rounding) the
//! union of the units' parts. Each piece starts a new gap-free segment (its times are moved to
//! follow the previous piece after a gap; steps inside a piece are kept), so no causal context
//! reaches from one unit into another.

use std::ops::Range;

use super::series::{Categorical, Series, sampling};
use super::split::{Split, SplitFractions};

/// Time steps of the sampling interval left between two merged pieces (a gap).
const GAP_STEPS: f64 = 10.0;

/// Merges `units` (at least one, sharing channels and sampling interval) into one series.
pub fn merge_units(units: &[Series], fractions: &SplitFractions) -> Series {
    if units.len() == 1 {
        return units[0].clone();
    }
    let first = &units[0];
    let dt = first.dt_s;
    let splits: Vec<Split> = units
        .iter()
        .map(|u| Split::chronological(u.len(), fractions))
        .collect();
    let mut out = Series {
        source: first.source.clone(),
        time_s: Vec::new(),
        dt_s: dt,
        channel_names: first.channel_names.clone(),
        inputs: vec![Vec::new(); first.channels()],
        reference: Vec::new(),
        strata: Categorical::default(),
        strata_derived: units.iter().any(|u| u.strata_derived),
        device: None,
        segments: Vec::new(),
        rows_without_inputs: units.iter().map(|u| u.rows_without_inputs).sum(),
    };
    let mut names: Vec<String> = Vec::new();
    let parts: [fn(&Split) -> Range<usize>; 3] = [
        |s| s.train.clone(),
        |s| s.validation.clone(),
        |s| s.test.clone(),
    ];
    for part in parts {
        for (u, split) in units.iter().zip(&splits) {
            let range = part(split);
            if range.is_empty() {
                continue;
            }
            let offset =
                out.time_s.last().map_or(0.0, |t| t + GAP_STEPS * dt) - u.time_s[range.start];
            for r in range {
                out.time_s.push(u.time_s[r] + offset);
                for (ch, values) in out.inputs.iter_mut().zip(&u.inputs) {
                    ch.push(values[r]);
                }
                out.reference.push(u.reference[r]);
                let name = u.strata.name_at(r);
                let code = names.iter().position(|n| n == name).unwrap_or_else(|| {
                    names.push(name.to_string());
                    names.len() - 1
                });
                out.strata.codes.push(code as u16);
            }
        }
    }
    out.strata.names = names;
    let (_, segments) = sampling(&out.time_s);
    out.segments = segments;
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn unit(n: usize, value: f32, t0: f64) -> Series {
        Series {
            source: PathBuf::from(format!("{value}.csv")),
            time_s: (0..n).map(|i| t0 + 2.0 * i as f64).collect(),
            dt_s: 2.0,
            channel_names: vec!["x".into(), "t".into()],
            inputs: vec![vec![value; n], (0..n).map(|i| i as f32).collect()],
            reference: vec![Some(value); n],
            strata: Categorical {
                names: vec![format!("s{value}")],
                codes: vec![0; n],
            },
            strata_derived: false,
            device: None,
            segments: vec![0..n],
            rows_without_inputs: 0,
        }
    }

    #[test]
    fn parts_of_every_unit_land_in_the_same_part_and_never_share_a_segment() {
        let merged = merge_units(
            &[unit(100, 1.0, 0.0), unit(50, 2.0, 0.0)],
            &SplitFractions::default(),
        );
        assert_eq!(merged.len(), 150);
        let split = Split::chronological(150, &SplitFractions::default());
        // 60 + 30 training rows, 10 + 5 validation, 30 + 15 test.
        let count = |range: Range<usize>, v: f32| {
            merged.inputs[0][range].iter().filter(|&&x| x == v).count()
        };
        assert_eq!(
            (count(split.train.clone(), 1.0), count(split.train, 2.0)),
            (60, 30)
        );
        assert_eq!(
            (
                count(split.validation.clone(), 1.0),
                count(split.validation, 2.0)
            ),
            (10, 5)
        );
        assert_eq!(
            (count(split.test.clone(), 1.0), count(split.test, 2.0)),
            (30, 15)
        );
        // Six pieces, six segments; times increase; strata keep their names.
        assert_eq!(merged.segments.len(), 6);
        assert!(merged.time_s.windows(2).all(|w| w[1] > w[0]));
        assert_eq!(merged.strata.names, ["s1", "s2"]);
        assert_eq!(merged.dt_s, 2.0);
    }
}

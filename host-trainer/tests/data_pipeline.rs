//! The data path on simulated lines: label masks by policy and seed, derived strata when a
//! file has no regime column, normalisation fitted on the source training part only.

use std::path::Path;
use std::sync::OnceLock;

use host_trainer::data::{
    LabelPolicy, NormStats, Schema, Series, Split, SplitFractions, label_mask, read_series,
};
use host_trainer::regime::Regime;
use host_trainer::sim::{Plant, simulate_into};

/// One simulated benchmark (24 h targets, 6 h source) shared by the tests of this file.
fn bench_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let mut b = Plant::builtin();
        b.source_hours = 6.0;
        simulate_into(&b, dir.path(), &|_| {}).unwrap();
        dir
    })
    .path()
}

fn read(line: &str) -> Series {
    read_series(
        &bench_dir().join(format!("{line}.csv")),
        &Schema::simulator(),
    )
    .unwrap()
}

fn train_part(s: &Series) -> std::ops::Range<usize> {
    Split::chronological(s.len(), &SplitFractions::default()).train
}

#[test]
fn masks_hit_the_fraction_and_cover_every_regime() {
    let s = read("T4");
    let part = train_part(&s);
    for fraction in [0.02, 0.08, 0.24] {
        for seed in 0..3 {
            let m = label_mask(
                &s,
                part.clone(),
                fraction,
                LabelPolicy::RandomStratified,
                seed,
            )
            .unwrap();
            let got = m.rows.len() as f64 / part.len() as f64;
            assert!((got - fraction).abs() <= 0.005, "{got} vs {fraction}");
            assert!(m.rows.iter().all(|r| part.contains(r) && m.labeled[*r]));
            assert_eq!(m.labeled.iter().filter(|&&l| l).count(), m.rows.len());
            for r in Regime::ALL {
                let code = usize::from(s.strata.code_of(r.name()).unwrap());
                assert!(m.per_stratum[code] > 0, "{r} got no labels at {fraction}");
            }
        }
    }
}

#[test]
fn masks_are_reproducible_by_seed_and_differ_across_seeds() {
    let s = read("T2");
    let part = train_part(&s);
    let a = label_mask(&s, part.clone(), 0.08, LabelPolicy::RandomStratified, 5).unwrap();
    let b = label_mask(&s, part.clone(), 0.08, LabelPolicy::RandomStratified, 5).unwrap();
    let c = label_mask(&s, part, 0.08, LabelPolicy::RandomStratified, 6).unwrap();
    assert_eq!(a, b);
    assert_ne!(a.rows, c.rows);
}

#[test]
fn named_policies_place_labels_where_they_say() {
    let s = read("T3");
    let part = train_part(&s);
    let stratum = |r: Regime| usize::from(s.strata.code_of(r.name()).unwrap());
    let steady = label_mask(&s, part.clone(), 0.08, LabelPolicy::SteadyOnly, 0).unwrap();
    assert_eq!(
        steady.per_stratum[stratum(Regime::SteadyLowLoad)],
        steady.rows.len()
    );
    assert!(
        steady
            .rows
            .iter()
            .all(|&r| s.strata.name_at(r) == "steady_low_load")
    );
    let vib = label_mask(&s, part.clone(), 0.08, LabelPolicy::HighVibrationOnly, 0).unwrap();
    assert!(
        vib.rows
            .iter()
            .all(|&r| s.strata.name_at(r) == "high_vibration")
    );
    let bal = label_mask(&s, part.clone(), 0.08, LabelPolicy::Balanced, 0).unwrap();
    let n = bal.rows.len() as f64;
    for (r, share) in Regime::ALL.into_iter().zip([0.20, 0.25, 0.25, 0.20, 0.10]) {
        let got = bal.per_stratum[stratum(r)] as f64 / n;
        assert!((got - share).abs() < 0.002, "{r}: {got} vs {share}");
    }
    // A single-regime policy cannot place more labels than its regime has.
    let err = label_mask(&s, part, 0.9, LabelPolicy::SteadyOnly, 0).unwrap_err();
    assert!(err.to_string().contains("steady-only wants"), "{err}");
}

#[test]
fn norm_stats_come_from_the_source_training_part_only() {
    let s = read("S");
    let part = train_part(&s);
    let stats = NormStats::fit(&s, part.clone());
    let normed = stats.apply(&s);
    // Robust statistics: the normalised training part has median 0 and the interquartile
    // range of a unit normal (1.349).
    for (c, ch) in normed.iter().enumerate() {
        let mut train: Vec<f64> = ch[part.clone()].iter().map(|&v| f64::from(v)).collect();
        train.sort_by(f64::total_cmp);
        let q = |p: f64| train[(p * (train.len() - 1) as f64).round() as usize];
        assert!(
            q(0.5).abs() < 1e-2 && (q(0.75) - q(0.25) - 1.349).abs() < 1e-2,
            "channel {c}: median {}, iqr {}",
            q(0.5),
            q(0.75) - q(0.25)
        );
    }
    let y = 5.5;
    assert!((stats.denormalize_reference(stats.normalize_reference(y)) - y).abs() < 1e-5);
    // Fitting on all rows gives other statistics: the test part is not used.
    assert_ne!(stats, NormStats::fit(&s, 0..s.len()));
}

#[test]
fn derived_strata_follow_the_operating_patterns() {
    // The same file read through a schema without a regime column.
    let mut schema = Schema::simulator();
    schema.columns.regime = None;
    let path = bench_dir().join("T2.csv");
    let truth = read_series(&path, &Schema::simulator()).unwrap();
    let derived = read_series(&path, &schema).unwrap();
    assert!(derived.strata_derived && !truth.strata_derived);
    // The derived strata are named for the reading; each stands for one regime.
    let activity: Vec<&str> = Regime::ALL.iter().map(|r| r.activity_name()).collect();
    assert_eq!(derived.strata.names, activity);
    for r in Regime::ALL {
        let code = derived.strata.code_of(r.activity_name()).unwrap();
        let truth_code = truth.strata.code_of(r.name()).unwrap();
        let rows: Vec<usize> = (0..derived.len())
            .filter(|&i| derived.strata.codes[i] == code)
            .collect();
        let base = truth
            .strata
            .codes
            .iter()
            .filter(|&&c| c == truth_code)
            .count() as f64
            / truth.len() as f64;
        let hit = rows
            .iter()
            .filter(|&&i| truth.strata.codes[i] == truth_code)
            .count() as f64
            / rows.len() as f64;
        // A random assignment would have precision equal to the base rate.
        assert!(
            hit > 1.8 * base,
            "{r}: precision {hit:.2}, base rate {base:.2}"
        );
    }
}

//! The simulator does what its parameter file says: reproducible by seed, the configured
//! gain and offset recoverable from the data, T4 visibly slower than T1, every regime in both
//! split parts. Every check reads the CSV back through the product's own data path.

use std::path::Path;

use host_trainer::data::{Schema, Series, Split, SplitFractions, read_series};
use host_trainer::regime::Regime;
use host_trainer::sim::{LineParams, Plant, simulate_into};

fn simulate(bench: &Plant, dir: &Path) {
    simulate_into(bench, dir, &|_| {}).expect("simulation succeeds");
}

fn read(dir: &Path, line: &str) -> Series {
    read_series(&dir.join(format!("{line}.csv")), &Schema::simulator()).expect("readable CSV")
}

fn short_bench(seed: u64) -> Plant {
    let mut b = Plant::builtin();
    b.seed = seed;
    b.source_hours = 3.0;
    b.target_hours = 2.0;
    b
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    simulate(&short_bench(7), a.path());
    simulate(&short_bench(7), b.path());
    simulate(&short_bench(8), c.path());
    for file in [
        "S.csv",
        "T1.csv",
        "T2.csv",
        "T3.csv",
        "T4.csv",
        "T5.csv",
        "lines.toml",
    ] {
        let fa = std::fs::read(a.path().join(file)).unwrap();
        let fb = std::fs::read(b.path().join(file)).unwrap();
        let fc = std::fs::read(c.path().join(file)).unwrap();
        assert!(fa == fb, "{file} differs between two runs with seed 7");
        assert!(fa != fc, "{file} is the same for seeds 7 and 8");
    }
    // lines.toml reproduces the run.
    let again = tempfile::tempdir().unwrap();
    let bench = Plant::from_file(&a.path().join("lines.toml")).unwrap();
    simulate(&bench, again.path());
    assert_eq!(
        std::fs::read(a.path().join("T4.csv")).unwrap(),
        std::fs::read(again.path().join("T4.csv")).unwrap()
    );
}

#[test]
fn editing_one_line_leaves_the_others_unchanged() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let base = short_bench(1);
    let mut edited = base.clone();
    edited
        .lines
        .iter_mut()
        .find(|l| l.name == "T3")
        .unwrap()
        .gain = 1.3;
    simulate(&base, a.path());
    simulate(&edited, b.path());
    let same = |f: &str| {
        std::fs::read(a.path().join(f)).unwrap() == std::fs::read(b.path().join(f)).unwrap()
    };
    assert!(same("T1.csv") && same("T4.csv") && same("S.csv"));
    assert!(!same("T3.csv"));
}

/// The reading with the configured thermal, transient-thermal and ageing terms removed:
/// what is left is `gain * value + offset` plus lag, hysteresis, mild nonlinearity and noise.
fn compensated(series: &Series, p: &LineParams, dt: f64) -> Vec<f64> {
    let temp = series.temperature();
    let a = (-dt / p.thermal_transient_tau_s).exp();
    let reset = (p.reset_interval_hours * 3600.0 / dt).round() as usize;
    let mut delta = 0.0;
    (0..series.len())
        .map(|k| {
            if k > 0 {
                delta = a * delta + p.thermal_transient * f64::from(temp[k] - temp[k - 1]);
            }
            let since = if reset > 0 { k % reset } else { k };
            let drift = p.drift_per_hour * since as f64 * dt / 3600.0;
            f64::from(series.principal()[k])
                - p.thermal_coupling * (f64::from(temp[k]) - p.thermal_ref_c)
                - delta
                - drift
        })
        .collect()
}

/// Rows outside the high-vibration regime (whose vibration noise would dominate), skipping
/// the first hour so the transient-thermal state recomputed from the data has converged.
fn fit_rows(series: &Series, dt: f64) -> Vec<usize> {
    let hv = series.strata.code_of("high_vibration").unwrap();
    ((3600.0 / dt) as usize..series.len())
        .filter(|&i| series.strata.codes[i] != hv)
        .collect()
}

#[test]
fn least_squares_fit_recovers_configured_gain_and_offset() {
    let dir = tempfile::tempdir().unwrap();
    let bench = Plant::builtin();
    simulate(&bench, dir.path());
    for p in &bench.lines {
        let s = read(dir.path(), &p.name);
        let y = compensated(&s, p, bench.dt_s);
        let rows = fit_rows(&s, bench.dt_s);
        let mid = 0.5 * (bench.process.value_low + bench.process.value_high);
        let seen = sensed_reference(&s, p, bench.dt_s);
        let x: Vec<f64> = rows.iter().map(|&i| seen[i]).collect();
        let yy: Vec<f64> = rows.iter().map(|&i| y[i]).collect();
        let [offset, gain, curvature] = quadratic_fit(&x, &yy, mid);
        // The configured quadratic term is part of the sensor model, so it is fitted too:
        // leaving it out would bias the intercept, an extrapolation to zero, by up to 0.15.
        // Tolerances: 2 % on gain, 0.05 units on offset, 0.003 on the curvature.
        assert!(
            (gain / p.gain - 1.0).abs() < 0.02,
            "{}: gain {gain:.4} vs {}",
            p.name,
            p.gain
        );
        assert!(
            (offset - p.offset).abs() < 0.05,
            "{}: offset {offset:.4} vs {}",
            p.name,
            p.offset
        );
        let want = p.gain * p.nonlinearity;
        assert!(
            (curvature - want).abs() < 0.003,
            "{}: curvature {curvature:.4} vs {want:.4}",
            p.name
        );
    }
}

/// The reference passed through the line's configured dead time, lag and play-operator
/// hysteresis: what the sensing element saw. Without the hysteresis state, plateaus reached
/// from below read low and those reached from above read high, which biases a fitted gain
/// by up to 3.5 % on T4 (width 0.16 units).
fn sensed_reference(series: &Series, p: &LineParams, dt: f64) -> Vec<f64> {
    let r: Vec<f64> = series
        .reference
        .iter()
        .map(|v| f64::from(v.unwrap()))
        .collect();
    let delay = (p.dead_time_s / dt).round() as usize;
    let a = if p.lag_s > 0.0 {
        (-dt / p.lag_s).exp()
    } else {
        0.0
    };
    let (mut lagged, mut played) = (r[0], r[0]);
    (0..r.len())
        .map(|k| {
            lagged = a * lagged + (1.0 - a) * r[k.saturating_sub(delay)];
            played = played.clamp(lagged - p.hysteresis / 2.0, lagged + p.hysteresis / 2.0);
            played
        })
        .collect()
}

/// Least squares `y = a + b x + c (x - mid)^2`, returning `[a, b, c]`.
fn quadratic_fit(x: &[f64], y: &[f64], mid: f64) -> [f64; 3] {
    let mut m = [[0.0f64; 4]; 3];
    for (&xi, &yi) in x.iter().zip(y) {
        let f = [1.0, xi, (xi - mid) * (xi - mid)];
        for r in 0..3 {
            for c in 0..3 {
                m[r][c] += f[r] * f[c];
            }
            m[r][3] += f[r] * yi;
        }
    }
    // Gauss-Jordan elimination with partial pivoting.
    for col in 0..3 {
        let piv = (col..3)
            .max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs()))
            .unwrap();
        m.swap(col, piv);
        let pivot = m[col];
        for (r, row) in m.iter_mut().enumerate() {
            if r != col {
                let f = row[col] / pivot[col];
                for (v, p) in row.iter_mut().zip(pivot).skip(col) {
                    *v -= f * p;
                }
            }
        }
    }
    [m[0][3] / m[0][0], m[1][3] / m[1][1], m[2][3] / m[2][2]]
}

/// Lag (in samples) maximising the cross-correlation of the first differences of the raw
/// reading and the reference.
fn xcorr_lag(s: &Series, max_lag: usize) -> usize {
    let d = |v: Vec<f64>| -> Vec<f64> { v.windows(2).map(|w| w[1] - w[0]).collect() };
    let raw = d(s.principal().iter().map(|&v| f64::from(v)).collect());
    let rf = d(s.reference.iter().map(|v| f64::from(v.unwrap())).collect());
    (0..=max_lag)
        .max_by(|&a, &b| {
            let c = |k: usize| (k..raw.len()).map(|i| raw[i] * rf[i - k]).sum::<f64>();
            c(a).total_cmp(&c(b))
        })
        .unwrap()
}

#[test]
fn t4_lags_more_than_t1() {
    let dir = tempfile::tempdir().unwrap();
    let mut bench = Plant::builtin();
    bench.target_hours = 8.0;
    simulate(&bench, dir.path());
    let lag_t1 = xcorr_lag(&read(dir.path(), "T1"), 60);
    let lag_t4 = xcorr_lag(&read(dir.path(), "T4"), 60);
    let dead_t4 = (bench.line("T4").unwrap().dead_time_s / bench.dt_s).round() as usize;
    assert!(lag_t4 > lag_t1, "T4 lag {lag_t4} samples, T1 lag {lag_t1}");
    assert!(
        lag_t4 >= dead_t4,
        "T4 lag {lag_t4} below its dead time {dead_t4}"
    );
}

#[test]
fn every_regime_in_both_split_parts_of_every_line() {
    let dir = tempfile::tempdir().unwrap();
    let bench = Plant::builtin();
    simulate(&bench, dir.path());
    for p in &bench.lines {
        let s = read(dir.path(), &p.name);
        let split = Split::chronological(s.len(), &SplitFractions::default());
        let first = 0..split.validation.end;
        for part in [first, split.test.clone()] {
            for r in Regime::ALL {
                let code = s.strata.code_of(r.name()).unwrap();
                assert!(
                    s.strata.codes[part.clone()].contains(&code),
                    "{}: {r} missing in rows {part:?}",
                    p.name
                );
            }
        }
    }
}

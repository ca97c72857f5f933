//! Test-time robustness: a finished model scored on its target's test part after the inputs
//! are disturbed the way commissioning data goes wrong (the paper's section 5 robustness
//! tests). The model is not retrained; only what it reads changes.
//!
//! - noise: Gaussian noise of the given standard deviation (units) on the principal reading;
//! - sync: the temperature and auxiliary channels delayed by k samples against the principal
//!   (within each gap-free segment);
//! - thermal: the sensor body temperature raised by the given degrees C, scored by the
//!   share of rows whose prediction falls when the principal reading rises (violations).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::StudyConfig;
use crate::data::{self, NormStats, Series};
use crate::model::PiLongNet;
use crate::pipeline::{self, PipelineError};
use crate::run::{RunDir, RunInfo};
use crate::train::batch::Prepared;

/// RMSE and violation rate at one perturbation level.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// Perturbation level (units, samples or degrees C).
    pub level: f64,
    /// Test RMSE, units.
    pub rmse: f64,
    /// Share of rows with negative sensitivity to the principal reading.
    pub violation_rate: f64,
}

/// Every perturbation sweep of one cell.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Robustness {
    /// Injected noise.
    pub noise: Vec<Point>,
    /// Auxiliary delay.
    pub sync: Vec<Point>,
    /// Thermal shift.
    pub thermal: Vec<Point>,
}

/// A disturbance of the normalised inputs.
#[derive(Clone, Copy, Debug)]
pub enum Disturbance {
    /// Noise of this standard deviation (units) on the principal reading, seeded.
    Noise(f64, u64),
    /// Channels 1.. delayed by this many samples.
    Delay(usize),
    /// Temperature raised by this many degrees C.
    Heat(f64),
}

/// `p` with `d` applied to every row (normalised with `norm`).
pub fn disturb(p: &Prepared, norm: &NormStats, d: Disturbance) -> Prepared {
    let mut out = p.clone();
    let c = p.channels;
    match d {
        Disturbance::Noise(sd, seed) => {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            if let Ok(n) = Normal::new(0.0, sd / f64::from(norm.scale[0])) {
                for row in out.inputs.chunks_mut(c) {
                    row[0] += n.sample(&mut rng) as f32;
                }
            }
        }
        Disturbance::Delay(k) => {
            for seg in &p.segments {
                for row in seg.clone() {
                    let from = row.saturating_sub(k).max(seg.start);
                    for ch in 1..c {
                        out.inputs[row * c + ch] = p.inputs[from * c + ch];
                    }
                }
            }
        }
        Disturbance::Heat(dt) => {
            let shift = (dt / f64::from(norm.scale[1])) as f32;
            for row in out.inputs.chunks_mut(c) {
                row[1] += shift;
            }
        }
    }
    out
}

/// Scores a model on the test part of a disturbed line.
fn score(
    info: &RunInfo,
    model: &PiLongNet,
    series: &Series,
    norm: &NormStats,
    prep: &Prepared,
    level: f64,
) -> Point {
    let test = prep.split.test.clone();
    let device = info.settings.backend.device();
    let p = pipeline::predict_run(
        info,
        model,
        prep,
        test.clone(),
        pipeline::Sensitivity::Probe,
        &device,
    );
    let err = test.clone().enumerate().filter_map(|(i, row)| {
        series.reference[row].map(|r| f64::from(norm.denormalize_reference(p.y[i])) - f64::from(r))
    });
    Point {
        level,
        rmse: crate::stats::rmse_of(err),
        violation_rate: p.sensitivity.iter().filter(|&&s| s < 0.0).count() as f64
            / p.sensitivity.len().max(1) as f64,
    }
}

/// Every sweep of `config` on a finished run (noise drawn from `seed`).
pub fn robustness(
    dir: &RunDir,
    config: &StudyConfig,
    seed: u64,
) -> Result<Robustness, PipelineError> {
    let info = dir.load_finished()?;
    let norm = dir.load_norm()?;
    let model = pipeline::load_model(dir, &info, &info.settings.backend.device())?;
    let series = data::read_series(&info.target.path, &info.target.schema)?;
    let prep = Prepared::new(&info.target.name, &series, &norm, &info.strata);
    let sweep = |levels: Vec<(f64, Disturbance)>| -> Vec<Point> {
        levels
            .into_iter()
            .map(|(level, d)| {
                score(
                    &info,
                    &model,
                    &series,
                    &norm,
                    &disturb(&prep, &norm, d),
                    level,
                )
            })
            .collect()
    };
    Ok(Robustness {
        noise: sweep(
            config
                .noise
                .iter()
                .enumerate()
                .map(|(i, &sd)| (sd, Disturbance::Noise(sd, seed * 1000 + i as u64)))
                .collect(),
        ),
        sync: sweep(
            config
                .sync
                .iter()
                .map(|&k| (k as f64, Disturbance::Delay(k)))
                .collect(),
        ),
        thermal: sweep(
            config
                .thermal
                .iter()
                .map(|&dt| (dt, Disturbance::Heat(dt)))
                .collect(),
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{Split, SplitFractions};

    fn line(rows: usize) -> Prepared {
        Prepared {
            name: "x".into(),
            inputs: (0..rows * 3).map(|i| i as f32).collect(),
            channels: 3,
            reference: vec![0.0; rows],
            has_ref: vec![true; rows],
            strata: vec![0; rows],
            split: Split::chronological(rows, &SplitFractions::default()),
            segments: vec![0..4, 4..rows],
        }
    }

    fn norm() -> NormStats {
        NormStats {
            channels: vec!["a".into(), "b".into(), "c".into()],
            center: vec![0.0; 3],
            scale: vec![2.0, 4.0, 1.0],
            reference_center: 0.0,
            reference_scale: 1.0,
        }
    }

    #[test]
    fn each_disturbance_changes_only_its_channels() {
        let p = line(10);
        let heat = disturb(&p, &norm(), Disturbance::Heat(8.0));
        for (a, b) in heat.inputs.chunks(3).zip(p.inputs.chunks(3)) {
            assert_eq!((a[0], a[1], a[2]), (b[0], b[1] + 2.0, b[2]));
        }
        let late = disturb(&p, &norm(), Disturbance::Delay(2));
        // Row 5 reads its auxiliaries from row 4 (segment start), row 7 from row 5.
        assert_eq!(late.inputs[5 * 3], p.inputs[5 * 3]);
        assert_eq!(late.inputs[5 * 3 + 1], p.inputs[4 * 3 + 1]);
        assert_eq!(late.inputs[7 * 3 + 2], p.inputs[5 * 3 + 2]);
        let noisy = disturb(&p, &norm(), Disturbance::Noise(0.5, 1));
        let moved: Vec<f32> = noisy
            .inputs
            .chunks(3)
            .zip(p.inputs.chunks(3))
            .map(|(a, b)| {
                assert_eq!((a[1], a[2]), (b[1], b[2]));
                a[0] - b[0]
            })
            .collect();
        assert!(moved.iter().all(|d| d.abs() < 2.0) && moved.iter().any(|d| *d != 0.0));
        let again = disturb(&p, &norm(), Disturbance::Noise(0.5, 1));
        assert_eq!(again.inputs, noisy.inputs, "noise is seeded");
    }
}

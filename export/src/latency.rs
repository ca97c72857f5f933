//! `calib latency`: the engine's step time against the float model's full-window forward,
//! measured in one run on the same machine.
//!
//! The engine streams the target's test part (each `push` timed alone, probe included);
//! the float model computes the one output a streaming step yields the only way it can
//! without caches: a forward pass over a whole receptive-field window. Medians of both.

use serde::Serialize;
use std::path::Path;
use std::time::Instant;

use burn::tensor::{Tensor, TensorData};
use host_trainer::stats::quantile;

use crate::ExportError;
use crate::loaded::LoadedRun;
use crate::replay::{self, AnyEngine};

/// Float forwards timed.
pub const FLOAT_REPS: usize = 30;

/// What `calib latency` reports.
#[derive(Clone, Debug, Serialize)]
pub struct LatencyReport {
    /// Median ns of one engine step (`push`, probe included).
    pub int_step_ns_median: f64,
    /// Median ns of one float forward over a receptive-field window.
    pub float_window_ns_median: f64,
    /// `float_window_ns_median / int_step_ns_median`.
    pub speedup: f64,
    /// Engine steps timed.
    pub int_steps: usize,
    /// Receptive field, samples.
    pub window: usize,
    /// Engine type used.
    pub engine: &'static str,
    /// `size_of` the engine, bytes.
    pub engine_bytes: usize,
    /// Blob bytes.
    pub blob_bytes: usize,
    /// burn backend of the float model.
    pub float_backend: String,
}

/// Benchmarks `blob` against the run in `run_dir`.
pub fn bench(run_dir: &Path, blob: &Path) -> Result<LatencyReport, ExportError> {
    let run = LoadedRun::open(run_dir)?;
    let bytes = crate::read_blob(blob)?;
    let mut engine = run.engine(&bytes, blob)?;
    let rf = engine.receptive_field();
    let test = run.prep.split.test.clone();
    // Warm the engine up untimed, then time every step of the test part.
    engine.warm_up(&run.target, &test);
    let mut times = Vec::with_capacity(test.len());
    for row in test.clone() {
        let t = replay::time_ms(&run.target, row);
        let x = replay::readings(&run.target, row);
        let start = Instant::now();
        let out = engine.push(t, &x);
        let ns = start.elapsed().as_nanos() as f64;
        std::hint::black_box(&out);
        times.push(ns);
    }
    let c = run.prep.channels;
    let start_row = test.start.saturating_sub(rf - 1);
    let window = run.prep.window(start_row as i64, rf);
    let mut float_times = Vec::new();
    for rep in 0..FLOAT_REPS + 3 {
        let x = Tensor::<3>::from_data(TensorData::new(window.clone(), [1, rf, c]), run.device());
        let start = Instant::now();
        let out = run.model().forward(x, 0, run.sensor);
        let y = out.y.into_data();
        let ns = start.elapsed().as_nanos() as f64;
        std::hint::black_box(&y);
        if rep >= 3 {
            float_times.push(ns);
        }
    }
    let int_med = quantile(&times, 0.5);
    let float_med = quantile(&float_times, 0.5);
    let (kind, size) = engine.kind();
    Ok(LatencyReport {
        int_step_ns_median: int_med,
        float_window_ns_median: float_med,
        speedup: float_med / int_med,
        int_steps: times.len(),
        window: rf,
        engine: kind,
        engine_bytes: size,
        blob_bytes: bytes.len(),
        float_backend: format!("{:?}", run.info().settings.backend),
    })
}

impl LatencyReport {
    /// The human-readable summary.
    pub fn text(&self) -> String {
        format!(
            "int engine step median {:.1} us over {} steps; float full-window forward ({} samples, {}) median {:.1} us: \
             {:.0}x faster; {} is {} bytes, blob {} bytes\n",
            self.int_step_ns_median / 1e3,
            self.int_steps,
            self.window,
            self.float_backend,
            self.float_window_ns_median / 1e3,
            self.speedup,
            self.engine,
            self.engine_bytes,
            self.blob_bytes,
        )
    }
}

/// Factors applied to the far branches' dilations for the window study (keys per branch
/// unchanged, so the trained weights fit every variant).
pub const WINDOW_FACTORS: [f64; 4] = [0.5, 1.0, 2.0, 4.0];
/// Engine steps timed per window.
const WINDOW_STEPS: usize = 2000;

/// One receptive field of the window study.
#[derive(Clone, Debug, Serialize)]
pub struct WindowRow {
    /// Receptive field, samples.
    pub window: usize,
    /// Median ns of one engine step.
    pub int_step_ns_median: f64,
    /// Median ns of one float forward over the window.
    pub float_window_ns_median: f64,
}

/// The run's trained weights with every far branch's dilation scaled by each of
/// [`WINDOW_FACTORS`] (windows of about 128 to 1024 samples), each calibrated, quantized and
/// timed as [`bench()`] does: how step cost grows with the receptive field. `timed` is told each
/// window's length as it is done (the caller shows progress).
pub fn windows(run_dir: &Path, timed: &dyn Fn(usize)) -> Result<Vec<WindowRow>, ExportError> {
    let run = LoadedRun::open(run_dir)?;
    let residuals: host_trainer::pipeline::ResidualStats =
        host_trainer::run::read_json(&run.run.dir.residuals())?;
    let mut rows = Vec::new();
    for &f in &WINDOW_FACTORS {
        let mut info = run.info().clone();
        for block in info.model.blocks.iter_mut() {
            for br in block.branches.iter_mut().skip(1) {
                let keys = br.keys();
                br.dilation = ((br.dilation as f64 * f).round() as usize).max(1);
                br.span = keys * br.dilation;
            }
        }
        let model = host_trainer::pipeline::load_model(&run.run.dir, &info, run.device())?;
        let rf = model.receptive_field();
        let qm = crate::build::quantize_run(
            &run,
            &model,
            &residuals,
            (&crate::build::Bridged::training_part(&run), None),
            0.0,
            4096,
        )
        .model;
        let bytes = crate::build::serialize(&qm.view());
        let mut engine = AnyEngine::open(&bytes, &run_dir.join("<window study>"))?;
        let test = run.prep.split.test.clone();
        engine.warm_up(&run.target, &test);
        let mut times = Vec::new();
        for row in test.start..(test.start + WINDOW_STEPS).min(test.end) {
            let (t, x) = (
                replay::time_ms(&run.target, row),
                replay::readings(&run.target, row),
            );
            let start = Instant::now();
            let out = engine.push(t, &x);
            times.push(start.elapsed().as_nanos() as f64);
            std::hint::black_box(&out);
        }
        let c = run.prep.channels;
        let window = run.prep.window(test.start as i64 - rf as i64 + 1, rf);
        let mut float_times = Vec::new();
        for rep in 0..13 {
            let x =
                Tensor::<3>::from_data(TensorData::new(window.clone(), [1, rf, c]), run.device());
            let start = Instant::now();
            let y = model.forward(x, 0, run.sensor).y.into_data();
            let ns = start.elapsed().as_nanos() as f64;
            std::hint::black_box(&y);
            if rep >= 3 {
                float_times.push(ns);
            }
        }
        timed(rf);
        rows.push(WindowRow {
            window: rf,
            int_step_ns_median: quantile(&times, 0.5),
            float_window_ns_median: quantile(&float_times, 0.5),
        });
    }
    Ok(rows)
}

//! The study's integer-engine figures: int against float accuracy and the alarm sweep, and
//! step latency against window length. The integer engine and the blob writer are built on
//! this crate (the `export` crate), so the study asks for these figures through
//! [`EdgeMeasure`], which the command line implements with the export library; without one
//! (`None`) the figures are left out and the study says so.

use serde::{Deserialize, Serialize};
use std::path::Path;

use super::{MAIN_FRACTION, StudyConfig, StudyDir};
use crate::data::Schema;
use crate::model::Preset;
use crate::pipeline::{self, TrainRequest};
use crate::train::{Method, TrainSettings};

/// Detections of one injected offset size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlarmPoint {
    /// Offset added to the principal reading, in spreads of it (`export::verify::principal_spread`).
    pub offset: f64,
    /// Injections.
    pub injections: u64,
    /// Injections raising an alarm.
    pub detected: u64,
    /// Median samples from the jump to the alarm (None when nothing was detected).
    pub delay_median: Option<f64>,
}

/// What the integer engine's check reports of a blob.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Verified {
    /// RMSE of the int engine over RMSE of the float model.
    pub rmse_ratio: f64,
    /// 99th percentile |float - int|, units.
    pub p99_abs_diff: f64,
    /// False alarms per 24 h of clean test data.
    pub false_alarms_per_24h: f64,
    /// Offset injections, smallest first.
    pub sweep: Vec<AlarmPoint>,
}

/// Median step time at one receptive field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LatencyPoint {
    /// Receptive field, samples.
    pub window: u64,
    /// Float model, full-window forward, milliseconds.
    pub float_ms: f64,
    /// Int engine, one streaming step, microseconds.
    pub int_us: f64,
}

/// Why a measurement of the integer engine failed (the export layer's error, boxed so that
/// this crate does not depend on it).
pub type EdgeError = Box<dyn std::error::Error + Send + Sync>;

/// The integer-engine measurements the study needs, implemented above this crate.
pub trait EdgeMeasure: Sync {
    /// Builds the blob of the finished run `run` into `blob` and compares the integer engine
    /// with the float model on the run's test part, with the alarm sweep.
    fn verify(&self, run: &Path, blob: &Path) -> Result<Verified, EdgeError>;
    /// Step latency of the run's weights with the far branches' dilations scaled, one point
    /// per receptive field.
    fn latency(&self, run: &Path) -> Result<Vec<LatencyPoint>, EdgeError>;
}

/// `edge.verify`, or None with the reason on stderr.
pub fn verify(edge: Option<&dyn EdgeMeasure>, run: &Path, blob: &Path) -> Option<Verified> {
    let edge = edge?;
    if let Some(dir) = blob.parent() {
        std::fs::create_dir_all(dir).ok()?;
    }
    edge.verify(run, blob)
        .map_err(|e| eprintln!("study: int engine of {}: {e}", run.display()))
        .ok()
}

/// Latency against window length: the product's method at the `edge` size (latency depends
/// on the architecture and the window, not on how long it was trained, so the run trains a
/// few steps only), timed by [`EdgeMeasure::latency`]. Cached in `STUDY/cells/latency.json`.
pub fn latency(
    edge: Option<&dyn EdgeMeasure>,
    data: &Path,
    config: &StudyConfig,
    dir: &StudyDir,
) -> Option<Vec<LatencyPoint>> {
    let cached = dir.cell("latency");
    if let Ok(v) = crate::run::read_json::<Vec<LatencyPoint>>(&cached) {
        return Some(v);
    }
    let edge = edge?;
    let run = dir.run("latency-edge");
    if !crate::run::RunDir(run.clone()).info().exists() {
        let mut settings = TrainSettings::for_preset(Preset::Edge, Method::PiLongnetCnn);
        settings.steps = [2, 1, 1];
        settings.grid_align = vec![0.1];
        settings.grid_physics = vec![0.1];
        settings.labels = MAIN_FRACTION.into();
        let request = TrainRequest {
            source: pipeline::resolve_line(Some(data), &config.source).ok()?,
            target: pipeline::resolve_line(Some(data), config.targets.first()?).ok()?,
            schema: Schema::simulator(),
            settings,
            out: run.clone(),
            preset_reason: None,
            more_sources: Vec::new(),
            force: false,
        };
        pipeline::run_training(Some(&request), None, None, &crate::train::NoProgress).ok()?;
    }
    let points = edge
        .latency(&run)
        .map_err(|e| eprintln!("study: latency of {}: {e}", run.display()))
        .ok()?;
    crate::run::write_json(&cached, &points).ok()?;
    Some(points)
}

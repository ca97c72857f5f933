//! The bench's integer-engine figures, measured by the `export` tool (which builds on this
//! crate, so it is run as a program): int against float accuracy and the alarm sweep of
//! `export verify`, and step latency against window length of `export bench --windows`.
//!
//! The `export` binary is looked for next to the running program (cargo builds both into
//! the same folder). Without it these figures are left out and the bench says so.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::process::Command;

use super::{BenchConfig, BenchDir, MAIN_FRACTION};
use crate::data::Schema;
use crate::model::Preset;
use crate::pipeline::{self, TrainRequest};
use crate::train::{Method, TrainSettings};

/// Detections of one injected offset size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlarmPoint {
    /// Offset added to the principal reading, units.
    pub offset: f64,
    /// Injections.
    pub injections: u64,
    /// Injections raising an alarm.
    pub detected: u64,
    /// Median samples from the jump to the alarm (None when nothing was detected).
    pub delay_median: Option<f64>,
}

/// What `export verify` reports of a blob.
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

fn export_binary() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let dir = exe.parent()?;
    [dir.join("export"), dir.parent()?.join("export")]
        .into_iter()
        .find(|p| p.is_file())
}

/// Runs `export ARGS`, returning stdout when it ran (exit 0, or 1 = a bound missed).
fn export(args: &[&std::ffi::OsStr]) -> Option<String> {
    let Some(bin) = export_binary() else {
        eprintln!("bench: no `export` program next to this one: int-engine figures left out");
        return None;
    };
    let out = Command::new(&bin).args(args).output().ok()?;
    if !matches!(out.status.code(), Some(0 | 1)) {
        eprintln!(
            "bench: {} {:?} failed: {}",
            bin.display(),
            args,
            String::from_utf8_lossy(&out.stderr).trim()
        );
        return None;
    }
    String::from_utf8(out.stdout).ok()
}

fn build(run: &Path, blob: &Path) -> Option<()> {
    if let Some(dir) = blob.parent() {
        std::fs::create_dir_all(dir).ok()?;
    }
    export(&[
        "build".as_ref(),
        "--run".as_ref(),
        run.as_os_str(),
        "--out".as_ref(),
        blob.as_os_str(),
    ])
    .map(|_| ())
}

/// Builds the run's blob and reads `export verify --json`.
pub fn verify(run: &Path, blob: &Path) -> Option<Verified> {
    build(run, blob)?;
    let text = export(&[
        "verify".as_ref(),
        "--run".as_ref(),
        run.as_os_str(),
        "--blob".as_ref(),
        blob.as_os_str(),
        "--json".as_ref(),
    ])?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let point = |p: &serde_json::Value| -> Option<AlarmPoint> {
        Some(AlarmPoint {
            offset: p["offset"].as_f64()?,
            injections: p["injections"].as_u64()?,
            detected: p["detected"].as_u64()?,
            delay_median: p["delay_median"].as_f64(),
        })
    };
    let mut sweep: Vec<AlarmPoint> = std::iter::once(&v["injected"])
        .chain(v["sweep"].as_array().into_iter().flatten())
        .filter_map(point)
        .collect();
    sweep.sort_by(|a, b| a.offset.total_cmp(&b.offset));
    Some(Verified {
        rmse_ratio: v["rmse_ratio"].as_f64()?,
        p99_abs_diff: v["p99_abs_diff"].as_f64()?,
        false_alarms_per_24h: v["false_alarms_per_24h"].as_f64()?,
        sweep,
    })
}

/// Latency against window length: the product's method at the `edge` size (latency depends
/// on the architecture and the window, not on how long it was trained, so the run trains a
/// few steps only), timed by `export bench --windows`. Cached in `BENCH/cells/latency.json`.
pub fn latency(data: &Path, config: &BenchConfig, dir: &BenchDir) -> Option<Vec<LatencyPoint>> {
    let cached = dir.cell("latency");
    if let Ok(v) = crate::run::read_json::<Vec<LatencyPoint>>(&cached) {
        return Some(v);
    }
    export_binary()?;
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
        };
        pipeline::run_training(Some(&request), None, None, &crate::train::NoProgress).ok()?;
    }
    let blob = dir.0.join("int").join("latency-edge.blob");
    build(&run, &blob)?;
    let text = export(&[
        "bench".as_ref(),
        "--run".as_ref(),
        run.as_os_str(),
        "--blob".as_ref(),
        blob.as_os_str(),
        "--windows".as_ref(),
        "--json".as_ref(),
    ])?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let points: Vec<LatencyPoint> = v["windows"]
        .as_array()?
        .iter()
        .filter_map(|w| {
            Some(LatencyPoint {
                window: w["window"].as_u64()?,
                float_ms: w["float_window_ns_median"].as_f64()? / 1e6,
                int_us: w["int_step_ns_median"].as_f64()? / 1e3,
            })
        })
        .collect();
    crate::run::write_json(&cached, &points).ok()?;
    Some(points)
}

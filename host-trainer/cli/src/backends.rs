//! `backends`: training throughput of each of burn's CPU backends, timed in one run on the
//! product's model (real phase-1 steps: sampling, forward, backward, Adam).

use host_trainer::backend::Backend;
use host_trainer::model::Preset;
use host_trainer::sim::{self, Plant};
use host_trainer::train::{Method, TrainSettings};
use serde::Serialize;

use crate::error::{CliError, io};
use crate::output::Output;

/// One backend's training-step times.
#[derive(Serialize)]
struct BackendRow {
    backend: String,
    step_s_median: f64,
    step_s_min: f64,
    step_s_max: f64,
    positions_per_s: f64,
}

/// What `backends` measured.
#[derive(Serialize)]
struct Backends {
    preset: &'static str,
    steps: usize,
    cores: usize,
    batch: usize,
    outputs: usize,
    backends: Vec<BackendRow>,
    ratio_ndarray_over_flex: f64,
}

/// `backends`: times `steps` training steps of `preset` on each CPU backend, in one run.
pub fn backends(preset: Preset, steps: usize, output: Output) -> Result<(), CliError> {
    let settings = TrainSettings::for_preset(preset, Method::SourceOnly);
    let positions = (settings.batch * settings.outputs) as f64;
    let data = tempfile::tempdir().map_err(io(std::env::temp_dir()))?;
    let mut plant = Plant::builtin();
    plant.source_hours = 8.0;
    plant.target_hours = 4.0;
    sim::simulate_into(&plant, data.path(), &|_| {})?;
    let mut rows = Vec::new();
    for b in [Backend::Flex, Backend::Ndarray] {
        eprintln!(
            "timing {b:?}: {steps} training steps of the {} preset",
            preset.name()
        );
        let mut t = time_training_steps(b, preset, steps.max(2), data.path())?;
        t.sort_by(f64::total_cmp);
        let median = t[t.len() / 2];
        rows.push(BackendRow {
            backend: format!("{b:?}").to_lowercase(),
            step_s_median: median,
            step_s_min: t[0],
            step_s_max: t[t.len() - 1],
            positions_per_s: positions / median,
        });
    }
    let r = Backends {
        preset: preset.name(),
        steps,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        batch: settings.batch,
        outputs: settings.outputs,
        ratio_ndarray_over_flex: rows[1].step_s_median / rows[0].step_s_median,
        backends: rows,
    };
    output.emit(&r, || {
        println!(
            "training step, {} preset, batch {} x {} outputs, {steps} steps, {} cores",
            r.preset, r.batch, r.outputs, r.cores
        );
        for b in &r.backends {
            println!(
                "  {:<8} median {:>7.1} ms  (min {:.1}, max {:.1})  {:>8.0} positions/s",
                b.backend,
                b.step_s_median * 1e3,
                b.step_s_min * 1e3,
                b.step_s_max * 1e3,
                b.positions_per_s
            );
        }
        println!(
            "  ratio ndarray/flex median: {:.2}",
            r.ratio_ndarray_over_flex
        );
    });
    Ok(())
}

/// Step timer for [`time_training_steps`]: the interval between consecutive step reports.
struct StepTimer {
    last: std::cell::Cell<Option<std::time::Instant>>,
    intervals: std::cell::RefCell<Vec<f64>>,
}

impl host_trainer::train::Progress for StepTimer {
    fn stage(&self, _: usize, _: usize, _: host_trainer::train::Stage, _: usize, _: usize) {
        self.last.set(None);
    }
    fn step(&self, _loss: f32) {
        let now = std::time::Instant::now();
        if let Some(prev) = self.last.replace(Some(now)) {
            self.intervals.borrow_mut().push((now - prev).as_secs_f64());
        }
    }
    fn should_stop(&self) -> bool {
        false
    }
}

/// Seconds per phase-1 training step (sampling, forward, backward, Adam) of `preset` on
/// `backend`, one entry per step, measured on a real run over the simulated lines in
/// `data` (`S.csv`, `T1.csv`). Steps that include a validation pass are in the list too;
/// take the median.
fn time_training_steps(
    backend: Backend,
    preset: host_trainer::model::Preset,
    steps: usize,
    data: &std::path::Path,
) -> Result<Vec<f64>, CliError> {
    // The product's model; its phases 2 and 3 get no steps (one grid cell, validation only).
    let mut settings = host_trainer::train::TrainSettings::for_preset(
        preset,
        host_trainer::train::Method::PiLongnetCnn,
    );
    settings.backend = backend;
    settings.steps = [steps + 1, 0, 0];
    settings.grid_align = vec![0.1];
    settings.grid_physics = vec![0.1];
    let out = tempfile::tempdir().map_err(io(std::env::temp_dir()))?;
    let request = host_trainer::pipeline::TrainRequest {
        source: data.join("S.csv"),
        target: data.join("T1.csv"),
        schema: host_trainer::data::Schema::simulator(),
        settings,
        out: out.path().join("run"),
        preset_reason: None,
        more_sources: Vec::new(),
        force: false,
    };
    let timer = StepTimer {
        last: std::cell::Cell::new(None),
        intervals: std::cell::RefCell::new(Vec::new()),
    };
    host_trainer::pipeline::run_training(Some(&request), None, None, &timer)?;
    Ok(timer.intervals.into_inner())
}

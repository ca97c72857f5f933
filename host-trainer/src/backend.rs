//! The one place the compute backend is chosen.
//!
//! burn 0.22 picks devices at run time; both pure-Rust CPU backends are compiled in so they
//! can be compared (`calib backends`). The default is the one measured faster on
//! this machine's training workload (see README, Backend); switching is one line here.

use burn::tensor::Device;

/// A CPU backend the trainer can run on.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// burn-flex, burn's current pure-Rust CPU backend.
    Flex,
    /// burn-ndarray, the backend the design card names (deprecated in burn 0.22).
    Ndarray,
}

/// The default backend.
pub const DEFAULT_BACKEND: Backend = Backend::Flex;

impl Backend {
    /// The plain (inference) device.
    #[allow(deprecated)] // burn-ndarray is deprecated in burn 0.22 but still measured here
    pub fn device(self) -> Device {
        match self {
            Backend::Flex => Device::flex(),
            Backend::Ndarray => Device::ndarray(),
        }
    }

    /// The device with autodiff enabled (training).
    pub fn training_device(self) -> Device {
        self.device().autodiff()
    }
}

/// Step timer for [`time_training_steps`]: the interval between consecutive step reports.
struct StepTimer {
    last: std::cell::Cell<Option<std::time::Instant>>,
    intervals: std::cell::RefCell<Vec<f64>>,
}

impl crate::train::Progress for StepTimer {
    fn stage(&self, _: usize, _: usize, _: crate::train::Stage, _: usize, _: usize) {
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
pub fn time_training_steps(
    backend: Backend,
    preset: crate::model::Preset,
    steps: usize,
    data: &std::path::Path,
) -> Result<Vec<f64>, crate::pipeline::PipelineError> {
    // The product's model; its phases 2 and 3 get no steps (one grid cell, validation only).
    let mut settings =
        crate::train::TrainSettings::for_preset(preset, crate::train::Method::PiLongnetCnn);
    settings.backend = backend;
    settings.steps = [steps + 1, 0, 0];
    settings.grid_align = vec![0.1];
    settings.grid_physics = vec![0.1];
    let out = tempfile::tempdir().map_err(|e| crate::run::RunError::File {
        path: std::env::temp_dir(),
        message: e.to_string(),
    })?;
    let request = crate::pipeline::TrainRequest {
        source: data.join("S.csv"),
        target: data.join("T1.csv"),
        schema: crate::data::Schema::simulator(),
        settings,
        out: out.path().join("run"),
        preset_reason: None,
        more_sources: Vec::new(),
    };
    let timer = StepTimer {
        last: std::cell::Cell::new(None),
        intervals: std::cell::RefCell::new(Vec::new()),
    };
    crate::pipeline::run_training(Some(&request), None, None, &timer)?;
    Ok(timer.intervals.into_inner())
}

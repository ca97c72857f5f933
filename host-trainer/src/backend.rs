//! The one place the compute backend is chosen.
//!
//! burn 0.22 picks devices at run time; both pure-Rust CPU backends are compiled in so they
//! can be compared (`host-trainer backend-bench`). The default is the one measured faster on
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

/// Wall time of `steps` phase-1 training steps (forward, backward, Adam) of `preset` on
/// `backend`, one entry per step in seconds, after `warmup` untimed steps. The batch is the
/// preset's default shape over synthetic inputs, so the figure is the backend's, not the data's.
pub fn time_training_steps(
    backend: Backend,
    preset: crate::model::Preset,
    warmup: usize,
    steps: usize,
) -> Vec<f64> {
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::{Distribution, Tensor};

    let device = backend.training_device();
    device.seed(0);
    let config = preset.config(6, 2.0);
    let settings =
        crate::train::TrainSettings::for_preset(preset, crate::train::Method::SourceOnly);
    let len = config.receptive_field() - 1 + settings.outputs;
    let mut model = crate::model::PiLongNet::new(&config, &device);
    let mut optim = AdamConfig::new().init();
    let x = Tensor::<3>::random(
        [settings.batch, len, 6],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let y = Tensor::<2>::random(
        [settings.batch, settings.outputs],
        Distribution::Normal(0.0, 1.0),
        &device,
    );
    let mut times = Vec::with_capacity(steps);
    for i in 0..warmup + steps {
        let started = std::time::Instant::now();
        let out = model.forward(x.clone(), 0, 0);
        let pred = out.y.narrow(1, len - settings.outputs, settings.outputs);
        let loss = (pred - y.clone()).square().mean();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(1e-3, model, grads);
        // Reading a parameter back forces any pending work before the clock stops.
        let _ = model.eta.alpha.val().into_data();
        if i >= warmup {
            times.push(started.elapsed().as_secs_f64());
        }
    }
    times
}

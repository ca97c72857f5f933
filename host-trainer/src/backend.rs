//! The one place the compute backend is chosen.
//!
//! burn 0.22 picks devices at run time; both pure-Rust CPU backends are compiled in so they
//! can be compared (`calib backends`). The default is the one measured faster on
//! this machine's training workload (docs/usage.md, Backend); switching is one line here.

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

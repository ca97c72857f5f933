//! Calibration head and device correction vector.
//!
//! `y = alpha_d * g(z) + beta_d + r(z) + delta_t`: a shared calibrated-value map `g`, the
//! device's gain `alpha_d` and offset `beta_d`, a small residual head `r` (starts at zero) and
//! the drift state `delta_t` from its own head. `delta` is constrained by the relaxation
//! residual `delta_t - exp(-dt/tau_d) delta_{t-1} - kappa_d (T_t - T_{t-1})`.
//!
//! The paper's formula leaves `delta` out of `y`; then `delta = 0, kappa = 0` makes the
//! relaxation loss vanish trivially and the drift head learns nothing. Adding it to `y` makes
//! it carry the thermal transient the supervised loss sees, and the residual alarm meaningful.
//!
//! The device correction vector `eta_d = [alpha_d, beta_d, tau_d, kappa_d]`; `tau_d` is kept
//! in `[tau_min, tau_max]` by a sigmoid.

use burn::module::{Module, Param};
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor};

use super::{Probe, Tap};

use super::SensorId;

/// Per-position outputs of the head, each `[batch, time]`.
#[derive(Clone, Debug)]
pub struct HeadOutput {
    /// Calibrated value (normalised reference units).
    pub y: Tensor<2>,
    /// Drift state.
    pub delta: Tensor<2>,
}

/// Device-independent value map, residual head and drift head.
#[derive(Module, Debug)]
pub struct CalibrationHead {
    /// `g(z)`.
    pub value: Linear,
    /// `r(z)` hidden layer.
    pub residual_in: Linear,
    /// `r(z)` output, initialised to zero.
    pub residual_out: Linear,
    /// Drift-state head.
    pub drift: Linear,
}

/// The device correction vectors (one entry per device).
#[derive(Module, Debug)]
pub struct DeviceCorrection {
    /// Gain `alpha_d`.
    pub alpha: Param<Tensor<1>>,
    /// Offset `beta_d`.
    pub beta: Param<Tensor<1>>,
    /// Unconstrained relaxation parameter; `tau = tau_min + (tau_max - tau_min) sigmoid(.)`.
    pub tau_raw: Param<Tensor<1>>,
    /// Thermal coupling of the drift state `kappa_d`.
    pub kappa: Param<Tensor<1>>,
}

impl CalibrationHead {
    /// Head for width `d` with a residual hidden width `hidden`.
    pub fn new(d: usize, hidden: usize, device: &Device) -> Self {
        CalibrationHead {
            value: LinearConfig::new(d, 1).init(device),
            residual_in: LinearConfig::new(d, hidden).init(device),
            residual_out: LinearConfig::new(hidden, 1)
                .with_initializer(Initializer::Zeros)
                .init(device),
            drift: LinearConfig::new(d, 1)
                .with_initializer(Initializer::Zeros)
                .init(device),
        }
    }

    /// Applies the head with `sensor`'s correction to fused features `z: [batch, time, d]`.
    pub fn forward(
        &self,
        z: Tensor<3>,
        eta: &DeviceCorrection,
        sensor: SensorId,
        probe: &mut dyn Probe,
    ) -> HeadOutput {
        let [b, t, _] = z.dims();
        let g = self.value.forward(z.clone()).reshape([b, t]);
        let pre = self.residual_in.forward(z.clone());
        probe.record(Tap::ResidualHidden, &pre);
        let hidden = pre.tanh();
        let r = self.residual_out.forward(hidden).reshape([b, t]);
        let delta = self.drift.forward(z).reshape([b, t]);
        let alpha = eta.alpha.val().narrow(0, sensor.0, 1).reshape([1, 1]);
        let beta = eta.beta.val().narrow(0, sensor.0, 1).reshape([1, 1]);
        HeadOutput {
            y: g * alpha + beta + r + delta.clone(),
            delta,
        }
    }
}

impl DeviceCorrection {
    /// Identity correction for `devices` devices: gain 1, offset 0, tau mid-interval, kappa 0.
    pub fn new(devices: usize, device: &Device) -> Self {
        DeviceCorrection {
            alpha: Param::from_tensor(Tensor::ones([devices], device)),
            beta: Param::from_tensor(Tensor::zeros([devices], device)),
            tau_raw: Param::from_tensor(Tensor::zeros([devices], device)),
            kappa: Param::from_tensor(Tensor::zeros([devices], device)),
        }
    }

    /// Every sensor starts from sensor `from`'s correction (the target begins where the
    /// source calibration is, not at the identity).
    pub fn copied_from(self, from: SensorId) -> Self {
        let from = from.0;
        let spread = |t: Tensor<1>| {
            let n = t.dims()[0];
            // A new leaf: the copy must not carry the autodiff graph of the narrow and repeat.
            t.narrow(0, from, 1)
                .repeat_dim(0, n)
                .detach()
                .require_grad()
        };
        DeviceCorrection {
            alpha: self.alpha.map(spread),
            beta: self.beta.map(spread),
            tau_raw: self.tau_raw.map(spread),
            kappa: self.kappa.map(spread),
        }
    }

    /// `tau_d` in seconds for every device, `[devices]`.
    pub fn tau(&self, tau_min: f64, tau_max: f64) -> Tensor<1> {
        sigmoid(self.tau_raw.val())
            .mul_scalar(tau_max - tau_min)
            .add_scalar(tau_min)
    }
}

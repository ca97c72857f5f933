//! Training objective terms (docs/design.md 4.2):
//! `L = L_sup_source + gamma L_sup_target + lambda_a MMD(z_s, z_t | stratum)
//!  + lambda_p (L_mono + L_relax)`.
//!
//! Every term takes per-position tensors `[batch, time]` (or features `[n, d]`) and returns a
//! one-element tensor, so the terms add up and back-propagate together.

use burn::tensor::Tensor;
use burn::tensor::activation::relu;

/// Mean squared error over the positions where `mask` is 1 (0 where it is 0); zero when the
/// mask is empty.
pub fn masked_mse(pred: Tensor<2>, target: Tensor<2>, mask: Tensor<2>) -> Tensor<1> {
    let count = mask.clone().sum().clamp_min(1.0);
    ((pred - target).square() * mask).sum() / count
}

/// `L_mono = mean(max(0, -(dy/ds + floor))^2)`, with `dy/ds` the finite difference between
/// the prediction with the principal channel raised by `eps` and without; `floor` is the slope
/// added to the output outside the network (0, or a classical base's under `auto`).
pub fn mono_loss(y: Tensor<2>, y_nudged: Tensor<2>, eps: f32, floor: f32) -> Tensor<1> {
    let slope = (y_nudged - y).div_scalar(eps).add_scalar(floor);
    relu(slope.neg()).square().mean()
}

/// Per-position relaxation residual `delta_t - a delta_{t-1} - kappa (T_t - T_{t-1})` for
/// `t >= 1`, `[batch, time - 1]`; `a = exp(-dt / tau)` and `kappa` are one-element tensors.
pub fn relax_residual(
    delta: Tensor<2>,
    temp: Tensor<2>,
    a: Tensor<1>,
    kappa: Tensor<1>,
) -> Tensor<2> {
    let [_, t] = delta.dims();
    let now = delta.clone().narrow(1, 1, t - 1);
    let before = delta.narrow(1, 0, t - 1);
    let d_temp = temp.clone().narrow(1, 1, t - 1) - temp.narrow(1, 0, t - 1);
    now - before * a.reshape([1, 1]) - d_temp * kappa.reshape([1, 1])
}

/// `L_relax = mean(residual^2)`.
pub fn relax_loss(delta: Tensor<2>, temp: Tensor<2>, a: Tensor<1>, kappa: Tensor<1>) -> Tensor<1> {
    relax_residual(delta, temp, a, kappa).square().mean()
}

/// Squared Euclidean distances between the rows of `a: [n, d]` and `b: [m, d]`.
fn sq_dists(a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
    let an = a.clone().square().sum_dim(1); // [n, 1]
    let bn = b.clone().square().sum_dim(1).reshape([1, -1]); // [1, m]
    (an + bn - a.matmul(b.transpose()).mul_scalar(2.0)).clamp_min(0.0)
}

/// Bandwidth multipliers of the multi-bandwidth Gaussian kernel, relative to the mean squared
/// distance of the pooled sample.
pub const MMD_BANDWIDTHS: [f32; 5] = [0.25, 0.5, 1.0, 2.0, 4.0];

/// Biased MMD^2 estimate between samples `xs: [n, d]` and `xt: [m, d]` with a sum of Gaussian
/// kernels whose bandwidths are [`MMD_BANDWIDTHS`] times the pooled mean squared distance
/// (taken as a constant, not differentiated).
pub fn mmd(xs: Tensor<2>, xt: Tensor<2>) -> Tensor<1> {
    let dss = sq_dists(xs.clone(), xs.clone());
    let dtt = sq_dists(xt.clone(), xt.clone());
    let dst = sq_dists(xs, xt);
    let scale = (dss.clone().mean() + dtt.clone().mean() + dst.clone().mean().mul_scalar(2.0))
        .div_scalar(4.0)
        .detach()
        .clamp_min(1e-6)
        .reshape([1, 1]);
    let kernel = |d: Tensor<2>| {
        MMD_BANDWIDTHS
            .iter()
            .map(|&m| (d.clone().neg() / scale.clone().mul_scalar(m)).exp().mean())
            .reduce(|a, b| a + b)
            .expect("at least one bandwidth")
    };
    kernel(dss) + kernel(dtt) - kernel(dst).mul_scalar(2.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};

    fn device() -> burn::tensor::Device {
        crate::backend::DEFAULT_BACKEND.device()
    }

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_scalar::<f32>()
    }

    fn row(v: Vec<f32>) -> Tensor<2> {
        let n = v.len();
        Tensor::from_data(TensorData::new(v, [1, n]), &device())
    }

    #[test]
    fn mono_is_zero_when_increasing_and_positive_when_decreasing() {
        let y = row(vec![1.0, 2.0, 3.0, 4.0]);
        let up = row(vec![1.1, 2.05, 3.2, 4.01]);
        let down = row(vec![0.9, 2.0, 2.9, 4.0]);
        assert_eq!(scalar(mono_loss(y.clone(), up, 0.1, 0.0)), 0.0);
        let l = scalar(mono_loss(y.clone(), down.clone(), 0.1, 0.0));
        // Slopes -1, 0, -1, 0: mean of squares 0.5.
        assert!((l - 0.5).abs() < 1e-4, "{l}");
        // A base outside the network with slope 1 makes every one of them rising.
        assert!(scalar(mono_loss(y.clone(), down.clone(), 0.1, 1.0)) < 1e-9);
        let l = scalar(mono_loss(y, down, 0.1, 0.5));
        assert!((l - 0.125).abs() < 1e-4, "{l}");
    }

    #[test]
    fn relax_is_zero_on_an_exact_first_order_sequence_and_grows_with_disturbance() {
        let (a, kappa) = (0.9f32, 0.3f32);
        let temp: Vec<f32> = (0..50).map(|i| (i as f32 * 0.2).sin() * 5.0).collect();
        let mut delta = vec![0.0f32; 50];
        for t in 1..50 {
            delta[t] = a * delta[t - 1] + kappa * (temp[t] - temp[t - 1]);
        }
        let dev = device();
        let a_t = Tensor::<1>::from_floats([a], &dev);
        let k_t = Tensor::<1>::from_floats([kappa], &dev);
        let exact = scalar(relax_loss(
            row(delta.clone()),
            row(temp.clone()),
            a_t.clone(),
            k_t.clone(),
        ));
        assert!(exact < 1e-10, "{exact}");
        let mut last = exact;
        for amp in [0.01f32, 0.1, 1.0] {
            let disturbed: Vec<f32> = delta
                .iter()
                .enumerate()
                .map(|(i, d)| d + amp * ((i * 7 % 5) as f32 - 2.0))
                .collect();
            let l = scalar(relax_loss(
                row(disturbed),
                row(temp.clone()),
                a_t.clone(),
                k_t.clone(),
            ));
            assert!(l > last * 10.0, "{amp}: {l} vs {last}");
            last = l;
        }
    }

    #[test]
    fn mmd_is_near_zero_for_one_distribution_and_larger_for_shifted_ones() {
        let dev = device();
        dev.seed(3);
        let a = Tensor::<2>::random([200, 4], Distribution::Normal(0.0, 1.0), &dev);
        let b = Tensor::<2>::random([200, 4], Distribution::Normal(0.0, 1.0), &dev);
        let c = Tensor::<2>::random([200, 4], Distribution::Normal(1.5, 1.0), &dev);
        let same = scalar(mmd(a.clone(), b));
        let shifted = scalar(mmd(a, c));
        assert!(same.abs() < 0.05, "same distribution: {same}");
        assert!(
            shifted > 10.0 * same.abs().max(0.01),
            "shifted: {shifted} vs {same}"
        );
    }

    #[test]
    fn masked_mse_counts_only_masked_positions() {
        let l = masked_mse(
            row(vec![1.0, 5.0, 3.0]),
            row(vec![0.0, 0.0, 1.0]),
            row(vec![1.0, 0.0, 1.0]),
        );
        assert!((scalar(l) - 2.5).abs() < 1e-6);
        let empty = masked_mse(row(vec![1.0]), row(vec![0.0]), row(vec![0.0]));
        assert_eq!(scalar(empty), 0.0);
    }
}

//! Multi-scale causal CNN: three streams (kernels 3, 7, 15), each a depthwise causal
//! convolution, pointwise channel mixing, layer norm and a gated activation; the streams are
//! concatenated and projected to the hidden width `d`.
//!
//! Causality is by construction: each output at `t` reads `x_{t-k+1..t}` only (zeros before
//! the chunk start, which only the first `k - 1` positions of a chunk see).

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::sigmoid;
use burn::tensor::module::conv1d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor};

use super::gated::split_gate;
use super::{Probe, Tap};

/// One stream: depthwise causal conv, pointwise mixing, layer norm, gate.
#[derive(Module, Debug)]
pub struct CnnStream {
    /// Depthwise kernel `[channels, k]`; tap `j` multiplies `x_{t-(k-1)+j}` (oldest first).
    pub depthwise: Param<Tensor<2>>,
    /// Depthwise bias `[channels]`.
    pub depthwise_bias: Param<Tensor<1>>,
    /// Pointwise mixing to `2 * width` (the gate's two halves).
    pub pointwise: Linear,
    /// Layer norm over `2 * width`.
    pub norm: LayerNorm,
}

impl CnnStream {
    fn new(channels: usize, width: usize, kernel: usize, device: &Device) -> Self {
        let scale = 1.0 / (kernel as f64).sqrt();
        CnnStream {
            depthwise: Param::from_tensor(Tensor::random(
                [channels, kernel],
                Distribution::Uniform(-scale, scale),
                device,
            )),
            depthwise_bias: Param::from_tensor(Tensor::zeros([channels], device)),
            pointwise: LinearConfig::new(channels, 2 * width).init(device),
            norm: LayerNormConfig::new(2 * width).init(device),
        }
    }

    /// Kernel length.
    pub fn kernel(&self) -> usize {
        self.depthwise.dims()[1]
    }

    /// `[batch, time, channels] -> [batch, time, width]` (stream `index` of the CNN).
    pub fn forward(&self, x: Tensor<3>, index: usize, probe: &mut dyn Probe) -> Tensor<3> {
        let [_, _, c] = x.dims();
        let k = self.kernel();
        // Depthwise causal convolution: left padding k - 1, one group per channel.
        let options = ConvOptions {
            stride: [1],
            padding: [(k - 1, 0)],
            dilation: [1],
            groups: c,
        };
        let y = conv1d(
            x.swap_dims(1, 2),
            self.depthwise.val().reshape([c, 1, k]),
            Some(self.depthwise_bias.val()),
            options,
        )
        .swap_dims(1, 2);
        probe.record(Tap::Depthwise(index), &y);
        let pw = self.pointwise.forward(y);
        probe.record(Tap::Pointwise(index), &pw);
        let (a, b) = split_gate(self.norm.forward(pw));
        probe.record(Tap::StreamA(index), &a);
        probe.record(Tap::StreamB(index), &b);
        let g = a * sigmoid(b);
        probe.record(Tap::StreamGate(index), &g);
        g
    }
}

/// The three streams and the projection to `d`.
#[derive(Module, Debug)]
pub struct MultiScaleCnn {
    /// One stream per kernel size.
    pub streams: Vec<CnnStream>,
    /// Projection of the concatenated streams to `d`.
    pub project: Linear,
}

impl MultiScaleCnn {
    /// Builds the CNN for `channels` inputs.
    pub fn new(
        channels: usize,
        width: usize,
        kernels: &[usize],
        d: usize,
        device: &Device,
    ) -> Self {
        MultiScaleCnn {
            streams: kernels
                .iter()
                .map(|&k| CnnStream::new(channels, width, k, device))
                .collect(),
            project: LinearConfig::new(width * kernels.len(), d).init(device),
        }
    }

    /// `[batch, time, channels] -> [batch, time, d]`.
    pub fn forward(&self, x: Tensor<3>, probe: &mut dyn Probe) -> Tensor<3> {
        let parts = self
            .streams
            .iter()
            .enumerate()
            .map(|(i, s)| s.forward(x.clone(), i, probe))
            .collect();
        self.project.forward(Tensor::cat(parts, 2))
    }
}

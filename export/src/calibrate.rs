//! Activation ranges: the float model run over calibration rows with every quantization
//! point ([`Tap`]) recorded, and the input channels' ranges.
//!
//! The largest magnitude seen at a tap, times a headroom, is what that tap's int16 values
//! cover. Inputs are ranged separately: their limit is also where the engine starts refusing
//! readings as out of range.

use std::collections::BTreeMap;
use std::ops::Range;

use burn::tensor::{Device, Tensor, TensorData};
use host_trainer::data::causal_chunks;
use host_trainer::model::{PiLongNet, Probe, SensorId, Tap};
use host_trainer::train::batch::Prepared;

/// Outputs per calibration forward pass.
const CHUNK_OUTPUTS: usize = 512;
/// A channel's accepted range is at least this many standard deviations.
pub const MIN_INPUT_LIMIT: f64 = 4.0;
/// And at least this factor over the calibration rows' largest magnitude.
pub const INPUT_MARGIN: f64 = 1.5;

/// Largest magnitude at every tap.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Ranges(pub BTreeMap<Tap, f64>);

impl Probe for Ranges {
    fn record(&mut self, tap: Tap, t: &Tensor<3>) {
        let m = t
            .clone()
            .abs()
            .max()
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .ok()
            .and_then(|v| v.first().copied())
            .map_or(0.0, f64::from);
        let e = self.0.entry(tap).or_insert(0.0);
        *e = e.max(m);
    }
}

impl Ranges {
    /// The int16 scale of `tap`: its range times `headroom` over 32767 (a tap never seen, or
    /// always zero, gets a small positive scale).
    pub fn scale(&self, tap: Tap, headroom: f64) -> f64 {
        let m = self.0.get(&tap).copied().unwrap_or(0.0).max(1e-4);
        m * headroom / 32767.0
    }
}

/// Runs `model` with device `dev`'s correction over `rows` of `p` and records the ranges.
pub fn ranges(
    model: &PiLongNet,
    p: &Prepared,
    rows: Range<usize>,
    sensor: SensorId,
    device: &Device,
) -> Ranges {
    let mut r = Ranges::default();
    let c = p.channels;
    for chunk in causal_chunks(rows, &p.segments, model.receptive_field(), CHUNK_OUTPUTS) {
        let len = chunk.input().len();
        let x = Tensor::<3>::from_data(TensorData::new(p.chunk_input(&chunk), [1, len, c]), device);
        model.forward_probed(x, chunk.index_of_first(), sensor, &mut r);
    }
    r
}

/// `rows` of `p` with every isolated outlier reading (by `check`'s rule, per channel) replaced
/// by the channel's previous reading, as the engine bridges a refused reading: one glitch in
/// the calibration rows would otherwise set the int16 range of the inputs and of every
/// activation it reaches, and cost the whole blob its precision. Returns the number replaced.
pub fn bridge_outliers(p: &mut Prepared, rows: Range<usize>) -> usize {
    let c = p.channels;
    let mut replaced = 0;
    for ch in 0..c {
        let values: Vec<f64> = rows
            .clone()
            .map(|r| f64::from(p.inputs[r * c + ch]))
            .collect();
        for i in host_trainer::data::profile::isolated_outliers(&values) {
            let row = rows.start + i;
            let held = if row > rows.start {
                p.inputs[(row - 1) * c + ch]
            } else {
                0.0
            };
            p.inputs[row * c + ch] = held;
            replaced += 1;
        }
    }
    replaced
}

/// Accepted magnitude of every normalised input channel over `rows` of each line.
pub fn input_limits(lines: &[(&Prepared, Range<usize>)]) -> Vec<f64> {
    let c = lines.first().map_or(0, |(p, _)| p.channels);
    let mut max = vec![0.0f64; c];
    for (p, rows) in lines {
        for row in rows.clone() {
            for (ch, m) in max.iter_mut().enumerate() {
                *m = m.max(f64::from(p.inputs[row * c + ch].abs()));
            }
        }
    }
    max.into_iter()
        .map(|m| (m * INPUT_MARGIN).max(MIN_INPUT_LIMIT))
        .collect()
}

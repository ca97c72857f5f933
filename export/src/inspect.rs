//! `calib inspect`: a blob back to a table a person can read (and JSON), without the run.

use std::path::Path;

use firmware_core::blob::{self, BlobError, Dims};
use firmware_core::layers::Linear;
use firmware_core::model::{LayerName, Model};
use serde::Serialize;

use crate::ExportError;

/// One matrix of an inspected blob.
#[derive(Clone, Debug, Serialize)]
pub struct LayerRow {
    /// Layer name.
    pub name: String,
    /// Output rows.
    pub rows: usize,
    /// Input columns.
    pub cols: usize,
    /// `dense` or `pruned`.
    pub storage: &'static str,
    /// Non-zero weights.
    pub nonzero: usize,
    /// Bytes the layer's arrays take in the blob.
    pub bytes: usize,
}

/// No capacity limit: a blob is read whatever engine it needs.
pub const UNLIMITED: Dims = Dims {
    channels: u16::MAX,
    cnn_width: u16::MAX,
    kernel_max: u16::MAX,
    d_model: u16::MAX,
    heads: u16::MAX,
    blocks: u16::MAX,
    max_slots: u16::MAX,
    window: u16::MAX,
};

/// The readings the engine accepts per channel: `mean ± limit / scale` of the blob's input
/// normalisation (a reading whose scaled deviation passes the int16 limit is refused).
pub fn input_ranges(model: &Model<'_>) -> Vec<(f64, f64)> {
    let input = &model.input;
    (0..input.mean_q16.len())
        .map(|ch| {
            let mean = f64::from(input.mean_q16.get(ch)) / 65_536.0;
            let per_unit = input.scale.get(ch).to_real() * 65_536.0;
            let half = f64::from(input.limit) / per_unit.max(f64::MIN_POSITIVE);
            (mean - half, mean + half)
        })
        .collect()
}

/// `calib inspect`.
#[derive(Clone, Debug, Serialize)]
pub struct Inspection {
    /// Blob format version.
    pub format_version: u16,
    /// Bytes of the whole blob.
    pub blob_bytes: usize,
    /// Bytes of the same layers as f32, dense (weights and biases).
    pub f32_dense_bytes: usize,
    /// Share of zero weights over all matrices.
    pub sparsity: f64,
    /// Header dimensions.
    pub dims: Dims,
    /// CRC-32 of the payload, hex.
    pub payload_crc32: String,
    /// Receptive field, samples.
    pub receptive_field: usize,
    /// Sampling interval, ms.
    pub dt_ms: u32,
    /// The id of the run the blob was exported from (0: unknown).
    pub run_id: u64,
    /// Alarm thresholds.
    pub alarms: AlarmJson,
    /// Multiply-accumulates of one evaluated position (`Model::macs_per_position`).
    pub macs_per_position: usize,
    /// Multiply-accumulates of one `push`, the probe's share included (`Model::macs_per_step`).
    pub macs_per_step: usize,
    /// Per input channel (the principal first, then the temperature, then the auxiliaries),
    /// the readings the engine accepts, engineering units: outside, a reading is refused and
    /// bridged.
    pub input_ranges: Vec<(f64, f64)>,
    /// The input channels' names, from the run the blob was exported from when `inspect` was
    /// given it ([`Inspection::named_by`]); empty otherwise (the blob does not carry them).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub channels: Vec<String>,
    /// Fully connected layers.
    pub layers: Vec<LayerRow>,
}

/// Alarm settings, for JSON.
#[derive(Clone, Debug, Serialize)]
pub struct AlarmJson {
    /// Relaxation threshold, normalised units.
    pub relax: f64,
    /// Lowest accepted sensitivity.
    pub sensitivity_min: f64,
    /// Distance threshold, int16 units of the fused feature.
    pub ood_distance: f64,
    /// Samples over threshold to raise.
    pub raise_after: u16,
    /// Samples under threshold to clear.
    pub clear_after: u16,
    /// Strata centroids.
    pub centroids: usize,
}

fn linear_bytes(l: &Linear<'_>) -> usize {
    l.w.values.len() + l.w.mask.len() + l.w.row_start.0.len() + l.bias.0.len() + l.mult.0.len()
}

fn layer_name(n: LayerName) -> String {
    match n {
        LayerName::Pointwise(i) => format!("cnn.stream{i}.pointwise"),
        LayerName::Project => "cnn.project".into(),
        LayerName::Qkv(i) => format!("block{i}.qkv"),
        LayerName::Out(i) => format!("block{i}.out"),
        LayerName::FfIn(i) => format!("block{i}.ff_in"),
        LayerName::FfOut(i) => format!("block{i}.ff_out"),
        LayerName::FusionGate => "fusion.gate".into(),
        LayerName::Value => "head.value".into(),
        LayerName::ResidualIn => "head.residual_in".into(),
        LayerName::ResidualOut => "head.residual_out".into(),
        LayerName::Drift => "head.drift".into(),
    }
}

/// Reads a blob file and checks it (header, CRCs, every shape) without capacity limits.
pub fn inspect(path: &Path) -> Result<Inspection, ExportError> {
    let bytes = crate::read_blob(path)?;
    inspect_bytes(&bytes).map_err(|error| ExportError::Blob {
        path: path.to_path_buf(),
        error,
    })
}

/// [`inspect`] on bytes in memory.
pub fn inspect_bytes(bytes: &[u8]) -> Result<Inspection, BlobError> {
    let b = blob::open(bytes, &UNLIMITED)?;
    let model: Model<'_> = b.decode()?;
    model.check(
        &b.dims,
        &firmware_core::model::Capacity {
            dims: UNLIMITED,
            concat: u16::MAX,
        },
    )?;
    let mut layers = Vec::new();
    let mut f32_params = 0usize;
    model.for_each_linear(|name, l| {
        f32_params += l.rows() * l.cols() + l.rows();
        layers.push(LayerRow {
            name: layer_name(name),
            rows: l.rows(),
            cols: l.cols(),
            storage: if l.w.is_sparse() { "pruned" } else { "dense" },
            nonzero: l.w.nonzeros(),
            bytes: linear_bytes(l),
        });
    });
    for s in &model.streams {
        f32_params += s.depthwise.w.len() + usize::from(s.depthwise.channels);
        f32_params += 2 * usize::from(s.affine.channels);
    }
    for blk in &model.blocks {
        f32_params += blk.slot_bias.len();
    }
    let (dense, nonzero) = model.weight_counts();
    let m = &model.monitors;
    let crc = blob::payload_crc(bytes).unwrap_or(0);
    let d = b.dims;
    Ok(Inspection {
        format_version: blob::FORMAT_VERSION,
        blob_bytes: bytes.len(),
        f32_dense_bytes: 4 * f32_params,
        sparsity: if dense == 0 {
            0.0
        } else {
            1.0 - nonzero as f64 / dense as f64
        },
        dims: d,
        payload_crc32: format!("{crc:08x}"),
        receptive_field: model.receptive_field(),
        dt_ms: model.input.dt_ms,
        run_id: model.run_id,
        alarms: AlarmJson {
            relax: f64::from(m.relax_q16) / 65536.0,
            sensitivity_min: f64::from(m.sensitivity_min_q16) / 65536.0,
            ood_distance: (m.ood_sq as f64).sqrt(),
            raise_after: m.raise_after,
            clear_after: m.clear_after,
            centroids: model.centroids(),
        },
        macs_per_position: model.macs_per_position(),
        macs_per_step: model.macs_per_step(),
        input_ranges: input_ranges(&model),
        channels: Vec::new(),
        layers,
    })
}

impl Inspection {
    /// Names the input channels from the run folder `run`, refusing a run other than the one
    /// the blob `blob` was exported from (when both carry their id).
    pub fn named_by(mut self, run: &Path, blob: &Path) -> Result<Inspection, ExportError> {
        let dir = host_trainer::run::RunDir(run.to_path_buf());
        let info = dir
            .load_info()
            .map_err(host_trainer::pipeline::PipelineError::from)?;
        let run_id = info.inputs.as_ref().map_or(0, |i| i.id());
        if run_id != 0 && self.run_id != 0 && run_id != self.run_id {
            return Err(ExportError::OtherRun {
                blob: blob.to_path_buf(),
                blob_run: self.run_id,
                run: run.to_path_buf(),
                run_id,
            });
        }
        let norm = dir
            .load_norm()
            .map_err(host_trainer::pipeline::PipelineError::from)?;
        self.channels = norm.channels;
        Ok(self)
    }

    /// The human-readable table.
    pub fn table(&self) -> String {
        let mut s = format!(
            "blob format {}: {} bytes (f32 dense {} bytes, {:.1}x smaller), payload CRC-32 {}\n\
             dims: {} channels, CNN width {}, kernels up to {}, d {}, {} heads, {} blocks, \
             up to {} key slots, receptive field {} samples, dt {} ms\n\
             weights: {:.1} % zero; {} multiply-accumulates per position, {} per step (the probe's share included)\n\
             alarms: relaxation > {:.5}, sensitivity < {:.4}, distance > {:.0}; raise after {}, \
             clear after {} samples; {} strata centroids\n\n",
            self.format_version,
            self.blob_bytes,
            self.f32_dense_bytes,
            self.f32_dense_bytes as f64 / self.blob_bytes.max(1) as f64,
            self.payload_crc32,
            self.dims.channels,
            self.dims.cnn_width,
            self.dims.kernel_max,
            self.dims.d_model,
            self.dims.heads,
            self.dims.blocks,
            self.dims.max_slots,
            self.receptive_field,
            self.dt_ms,
            100.0 * self.sparsity,
            self.macs_per_position,
            self.macs_per_step,
            self.alarms.relax,
            self.alarms.sensitivity_min,
            self.alarms.ood_distance,
            self.alarms.raise_after,
            self.alarms.clear_after,
            self.alarms.centroids,
        );
        s.push_str(
            "inputs accepted (engineering units; outside, a reading is refused and bridged; \
             channel 0 is the principal, 1 the temperature, then the auxiliaries):\n",
        );
        for (i, (lo, hi)) in self.input_ranges.iter().enumerate() {
            let name = self
                .channels
                .get(i)
                .map_or(String::new(), |n| format!(" {n}"));
            s.push_str(&format!("  channel {i}{name}: {lo:.6} .. {hi:.6}\n"));
        }
        s.push('\n');
        s.push_str(&format!(
            "{:<24} {:>5} {:>5} {:>7} {:>8} {:>7}\n",
            "layer", "rows", "cols", "storage", "nonzero", "bytes"
        ));
        for l in &self.layers {
            s.push_str(&format!(
                "{:<24} {:>5} {:>5} {:>7} {:>8} {:>7}\n",
                l.name, l.rows, l.cols, l.storage, l.nonzero, l.bytes
            ));
        }
        s
    }
}

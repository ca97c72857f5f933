//! The checks a decoded payload passes before the engine runs it: every shape against the
//! header and the engine's capacities (`Inconsistent`, `OverCapacity`, naming what is wrong),
//! then every number against what an export writes (`Implausible`). After them inference never
//! meets an inconsistent array.

use super::{Capacity, MAX_CENTROIDS, Model};
use crate::blob::{BlobError, Dims};
use crate::layers::Mults;
use crate::quant::Multiplier;

fn over(dimension: &'static str, found: usize, capacity: u16) -> Result<(), BlobError> {
    if found > usize::from(capacity) {
        return Err(BlobError::OverCapacity {
            dimension,
            found: found.min(usize::from(u16::MAX)) as u16,
            capacity,
        });
    }
    Ok(())
}

/// Whether `m` is a multiplier an export writes: zero, or a mantissa normalised to
/// `[2^30, 2^31)` with a shift in `-31..=30` ([`Multiplier::from_real`]).
fn plausible(m: Multiplier) -> bool {
    m == Multiplier::ZERO || (m.multiplier >= 1 << 30 && (-31..=30).contains(&m.shift))
}

/// Refuses `field` unless `ok`.
fn plausible_if(field: &'static str, ok: bool) -> Result<(), BlobError> {
    if ok {
        Ok(())
    } else {
        Err(BlobError::Implausible { field })
    }
}

/// Refuses `field` unless every multiplier in it is [`plausible`].
fn plausible_all(
    field: &'static str,
    mut ms: impl Iterator<Item = Multiplier>,
) -> Result<(), BlobError> {
    plausible_if(field, ms.all(plausible))
}

/// The multipliers of a per-row or per-channel list.
fn each(ms: Mults<'_>) -> impl Iterator<Item = Multiplier> + '_ {
    (0..ms.len()).map(move |i| ms.get(i))
}

/// Refuses the payload, naming `field`, unless `ok`.
fn ensure(field: &'static str, ok: bool) -> Result<(), BlobError> {
    if ok {
        Ok(())
    } else {
        Err(BlobError::Inconsistent { field })
    }
}

impl Model<'_> {
    /// Checks every shape against the header and the engine's capacities.
    pub fn check(&self, header: &Dims, cap: &Capacity) -> Result<(), BlobError> {
        ensure("header dimensions", self.dims() == *header)?;
        if let Some((dimension, found, capacity)) = header.exceeding(&cap.dims) {
            return Err(BlobError::OverCapacity {
                dimension,
                found,
                capacity,
            });
        }
        over("concat", self.concat_width(), cap.concat)?;
        over(
            "residual_hidden",
            self.head.residual_in.rows(),
            cap.dims.d_model,
        )?;
        over("centroids", self.centroids(), MAX_CENTROIDS as u16)?;
        self.check_streams(cap)?;
        self.check_blocks()?;
        self.check_heads_and_monitors()?;
        self.check_plausible()
    }

    /// The input description, the CNN streams and the projection.
    fn check_streams(&self, cap: &Capacity) -> Result<(), BlobError> {
        let c = self.channels();
        let d = self.d_model();
        let i = &self.input;
        ensure(
            "model size",
            c > 0 && d > 0 && !self.streams.is_empty() && !self.blocks.is_empty(),
        )?;
        ensure(
            "input",
            i.scale.len() == c && usize::from(i.temperature) < c && i.dt_ms > 0,
        )?;
        ensure("input.gap_ms", i.gap_ms >= i.dt_ms)?;
        for s in &self.streams {
            let two_w = s.pointwise.rows();
            ensure(
                "streams.depthwise",
                s.depthwise.is_consistent() && usize::from(s.depthwise.channels) == c,
            )?;
            ensure("streams.depthwise.taps", s.depthwise.taps > 0)?;
            ensure(
                "streams.pointwise",
                s.pointwise.is_consistent() && s.pointwise.cols() == c && two_w % 2 == 0,
            )?;
            ensure("streams.pointwise.rows", two_w <= usize::from(cap.concat))?;
            ensure(
                "streams.affine",
                s.affine.is_consistent() && s.affine.taps == 1,
            )?;
            ensure("streams.gate", usize::from(s.affine.channels) == two_w)?;
        }
        let p = &self.project;
        ensure(
            "project",
            p.is_consistent() && p.cols() == self.concat_width(),
        )?;
        Ok(())
    }

    /// Every attention block's shapes.
    fn check_blocks(&self) -> Result<(), BlobError> {
        let d = self.d_model();
        for b in &self.blocks {
            let h = usize::from(b.heads);
            ensure(
                "blocks.heads",
                h > 0 && d.is_multiple_of(h) && !b.branches.is_empty(),
            )?;
            ensure(
                "blocks.branches",
                b.branches.iter().all(|br| br.keys > 0 && br.dilation > 0),
            )?;
            ensure(
                "blocks.qkv",
                b.qkv.is_consistent() && b.qkv.rows() == 3 * d && b.qkv.cols() == d,
            )?;
            ensure("blocks.slot_bias", b.slot_bias.len() == h * b.slots())?;
            ensure(
                "blocks.out",
                b.out.is_consistent() && b.out.rows() == d && b.out.cols() == d,
            )?;
            ensure(
                "blocks.ff_in",
                b.ff_in.is_consistent() && b.ff_in.rows() == 2 * d && b.ff_in.cols() == d,
            )?;
            ensure(
                "blocks.ff_out",
                b.ff_out.is_consistent() && b.ff_out.rows() == d && b.ff_out.cols() == d,
            )?;
        }
        Ok(())
    }

    /// The fusion, the heads, the monitors and the shipped correction.
    fn check_heads_and_monitors(&self) -> Result<(), BlobError> {
        let c = self.channels();
        let d = self.d_model();
        let f = &self.fusion;
        ensure(
            "fusion.gate",
            f.gate.is_consistent() && f.gate.rows() == d && f.gate.cols() == 2 * d,
        )?;
        let hd = &self.head;
        let hidden = hd.residual_in.rows();
        ensure(
            "head.value",
            hd.value.is_consistent() && hd.value.rows() == 1 && hd.value.cols() == d,
        )?;
        ensure(
            "head.residual_in",
            hd.residual_in.is_consistent() && hd.residual_in.cols() == d,
        )?;
        ensure(
            "head.residual_out",
            hd.residual_out.is_consistent() && hd.residual_out.rows() == 1,
        )?;
        ensure("head.residual_out.cols", hd.residual_out.cols() == hidden)?;
        ensure(
            "head.drift",
            hd.drift.is_consistent() && hd.drift.rows() == 1 && hd.drift.cols() == d,
        )?;
        let m = &self.monitors;
        ensure(
            "monitors.centroids",
            m.centroids.len() == self.centroids() * d && m.raise_after > 0,
        )?;
        ensure(
            "monitors.probe_every",
            usize::from(m.probe_every) >= self.probe_stages(),
        )?;
        let w = &m.step_predictor_q16;
        ensure("monitors.step_predictor_q16", w.0.len().is_multiple_of(4))?;
        ensure(
            "monitors.step_predictor_q16",
            w.is_empty() || w.len() == 3 * crate::step_features(c),
        )?;
        let noise = &m.step_noise;
        ensure("monitors.step_noise", noise.0.len().is_multiple_of(4))?;
        ensure(
            "monitors.step_noise",
            noise.is_empty() || (noise.len() == 1 + c && noise.get(0) > 0),
        )?;
        let f = &m.follow;
        ensure("monitors.follow", f.0.len().is_multiple_of(4))?;
        ensure(
            "monitors.follow",
            f.is_empty()
                || (f.len() == crate::follow_len(c)
                    && (1..=crate::follow::FOLLOW_MAX_SHIFT).contains(&f.get(0))
                    && f.get(1) > 0),
        )?;
        let k = &self.correction;
        ensure(
            "correction.weights",
            k.weights.is_empty() || k.weights.len() == c,
        )?;
        ensure(
            "correction.lags",
            k.lags.len() < self.receptive_field() && k.shift < 63,
        )?;
        ensure(
            "correction.q15",
            (0..=1 << 15).contains(&k.network_q15) && (0..=1 << 15).contains(&k.linear_q15),
        )?;
        ensure("monitors.clear_after", m.clear_after > 0)?;
        let iv = &self.interval;
        let n = iv.half_q16.len();
        ensure(
            "interval.half_q16",
            iv.half_q16.0.len().is_multiple_of(4) && (n <= 1 || n == self.centroids()),
        )?;
        ensure(
            "interval.half_q16",
            (0..n).all(|i| iv.half_q16.get(i) >= 0)
                && (n == 0 || (1..1 << 16).contains(&iv.miss_q16)),
        )?;
        ensure("interval.limits", iv.min_q16 < iv.max_q16)?;
        Ok(())
    }

    /// Numbers a consistent payload could hold but no export writes: every requantization
    /// multiplier normalised, thresholds and limits positive, the decay a fraction.
    fn check_plausible(&self) -> Result<(), BlobError> {
        let mut linear = Ok(());
        self.for_each_linear(|_, l| {
            if linear.is_ok() {
                linear = plausible_all("linear multiplier", each(l.mult));
            }
        });
        linear?;
        plausible_all("input scale", each(self.input.scale))?;
        for s in &self.streams {
            plausible_all("stream multiplier", each(s.depthwise.mult))?;
            plausible_all("stream multiplier", each(s.affine.mult))?;
            plausible_all("stream gate", core::iter::once(s.gate.mult))?;
        }
        for b in &self.blocks {
            let scalars = [b.score, b.add_attn.ma, b.add_attn.mb, b.ff_gate.mult];
            plausible_all("block multiplier", scalars.into_iter())?;
            plausible_all("block multiplier", [b.add_ff.ma, b.add_ff.mb].into_iter())?;
        }
        let f = &self.fusion;
        let scalars = [f.long, f.local, self.head.drift_to_value, self.to_exp];
        plausible_all("fusion or head multiplier", scalars.into_iter())?;
        let m = &self.monitors;
        plausible_all("sensitivity scale", core::iter::once(m.sensitivity_scale))?;
        plausible_if("input limit", self.input.limit > 0)?;
        plausible_if("probe nudge", self.input.nudge > 0)?;
        plausible_if("decay", self.physics.decay_q31 >= 0)?;
        plausible_if("relaxation threshold", m.relax_q16 > 0)?;
        plausible_if("distance threshold", m.ood_sq > 0)?;
        plausible_if("step level", m.step_h_q8 > 0 && m.step_k_q8 >= 0)
    }
}

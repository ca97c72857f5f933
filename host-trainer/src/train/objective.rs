//! The training objective of every stage: the masked reference MSE, the physics terms
//! (monotonicity, relaxation) and the stratified MMD alignment, on sampled batches.

use burn::tensor::{Int, Tensor, TensorData};
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

use super::batch::Batch;
use super::{Stage, Trainer};
use crate::losses::{masked_mse, mmd, mono_loss, relax_loss};
use crate::model::{PiLongNet, SensorId};

impl Trainer<'_> {
    pub(super) fn loss(&self, model: &PiLongNet, stage: Stage, rng: &mut ChaCha8Rng) -> Tensor<1> {
        let s = self.settings;
        let d = self.data;
        let (la, lp) = stage.cell.map_or((0.0, 0.0), |c| s.lambdas(c));
        let outputs = |b: &Batch, dev: SensorId, x: Tensor<3>| {
            let o = model.forward(x, b.start, dev);
            let [bb, len] = o.y.dims();
            (
                o.y.narrow(1, len - b.n, b.n),
                o.delta.narrow(1, len - b.n, b.n),
                o.z.narrow(1, len - b.n, b.n)
                    .reshape([bb * b.n, model.config.d_model]),
            )
        };
        // Every referenced source row is labelled: its reference flags are its label mask.
        let all_source = &d.source.has_ref;
        if stage.phase == 1 {
            let b = self.batch(d.source, &d.source.split.train, all_source, rng);
            let (y, _, _) = outputs(&b, SensorId::SOURCE, b.x.clone());
            return masked_mse(y, b.y.clone(), b.mask.clone());
        }
        let t = self.batch(d.target, &d.target.split.train, d.train_labels, rng);
        let (yt, delta_t, zt) = outputs(&t, SensorId::TARGET, t.x.clone());
        let mut loss = masked_mse(yt.clone(), t.y.clone(), t.mask.clone()).mul_scalar(s.gamma);
        if lp > 0.0 {
            let nudge = Tensor::<3>::from_data(
                TensorData::new(
                    (0..d.target.channels)
                        .map(|c| if c == 0 { s.mono_eps } else { 0.0 })
                        .collect::<Vec<f32>>(),
                    [1, 1, d.target.channels],
                ),
                &self.device,
            );
            let (y_up, _, _) = outputs(&t, SensorId::TARGET, t.x.clone() + nudge);
            let cfg = &model.config;
            let tau = model
                .eta
                .tau(cfg.tau_min_s, cfg.tau_max_s)
                .narrow(0, SensorId::TARGET.0, 1);
            let a = tau.recip().mul_scalar(-cfg.dt_s).exp();
            let kappa = model.eta.kappa.val().narrow(0, SensorId::TARGET.0, 1);
            let phys = mono_loss(yt, y_up, s.mono_eps, s.mono_floor)
                + relax_loss(delta_t, t.temp.clone(), a, kappa);
            loss = loss + phys.mul_scalar(lp);
        }
        let mixed = s.method.recipe().adapt.is_some_and(|a| a.source);
        if stage.phase == 2 && mixed {
            let sb = self.batch(d.source, &d.source.split.train, all_source, rng);
            let (ys, _, zs) = outputs(&sb, SensorId::SOURCE, sb.x.clone());
            loss = loss + masked_mse(ys, sb.y.clone(), sb.mask.clone());
            if la > 0.0
                && let Some(align) = self.stratified_mmd(zs, &sb.strata, zt, &t.strata, rng)
            {
                loss = loss + align.mul_scalar(la);
            }
        }
        loss
    }

    /// Mean MMD over the strata both batches contain (at least 8 positions each).
    pub(super) fn stratified_mmd(
        &self,
        zs: Tensor<2>,
        ss: &[u16],
        zt: Tensor<2>,
        st: &[u16],
        rng: &mut ChaCha8Rng,
    ) -> Option<Tensor<1>> {
        let m = self.settings.mmd_samples;
        let pick = |codes: &[u16], code: u16, rng: &mut ChaCha8Rng| -> Vec<i64> {
            let rows: Vec<usize> = (0..codes.len()).filter(|&i| codes[i] == code).collect();
            sample(rng, rows.len(), m.min(rows.len()))
                .into_iter()
                .map(|i| rows[i] as i64)
                .collect()
        };
        let mut terms = Vec::new();
        let mut codes: Vec<u16> = ss.iter().copied().filter(|&c| c != u16::MAX).collect();
        codes.sort_unstable();
        codes.dedup();
        for code in codes {
            let a = pick(ss, code, rng);
            let b = pick(st, code, rng);
            if a.len() < 8 || b.len() < 8 {
                continue;
            }
            let idx = |v: Vec<i64>| {
                let n = v.len();
                Tensor::<1, Int>::from_data(TensorData::new(v, [n]), &self.device)
            };
            terms.push(mmd(
                zs.clone().select(0, idx(a)),
                zt.clone().select(0, idx(b)),
            ));
        }
        let n = terms.len();
        terms
            .into_iter()
            .reduce(|a, b| a + b)
            .map(|t| t.div_scalar(n as f64))
    }
}

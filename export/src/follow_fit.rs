//! The decoupling detector's fit ([`firmware_core::Follow`]): the principal reading's slow
//! band predicted from the other channels' bands by least squares on the clean streams (the
//! target's training part and any `--history` recordings; no reference needed), through the
//! engine's own integer filters, for each candidate base shift; the shift whose quantized
//! predictor explains most of the band ships, with its residual's robust sigma. Where the other
//! channels explain less than [`MIN_EXPLAINED`] of it there is no process to follow and the
//! detector stays off. The CUSUM level is set with the other thresholds
//! ([`crate::thresholds`]).

use std::path::Path;

use firmware_core::capacity::CHANNELS;
use firmware_core::follow::FOLLOW_BANDS;
use firmware_core::layers::I32s;
use firmware_core::{Follow, follow_features};
use host_trainer::data::Series;
use host_trainer::linalg::NormalEquations;
use host_trainer::sketch::Sketch;
use serde::Serialize;

use crate::ExportError;
use crate::history::{CleanStreams, Part};
use crate::replay::{self, AnyEngine};

/// Base shifts tried: long low-passes of 64, 128 and 256 samples (2 s sampling: 2 to 9
/// minutes; hourly records: 3 to 11 days).
pub const SHIFTS: [u8; 3] = [2, 3, 4];
/// Least share of the reading's band the other channels must explain for the detector to
/// ship (R^2 on the fitting streams).
pub const MIN_EXPLAINED: f64 = 0.3;

/// The fitted detector.
#[derive(Clone, Debug, Serialize)]
pub struct FollowFit {
    /// `Monitors::follow`: shift, sigma (Q8), constant (Q8), weights (Q16).
    #[serde(skip)]
    pub params: Vec<i32>,
    /// The base shift chosen.
    pub shift: u8,
    /// Share of the reading's band the quantized predictor explains, per shift tried.
    pub explained: Vec<(u8, f64)>,
    /// Warmed-up samples it was fitted on.
    pub samples: u64,
}

impl FollowFit {
    /// Whether the detector ships (enough of the band explained).
    pub fn ships(&self) -> bool {
        self.explained
            .iter()
            .any(|&(s, r2)| s == self.shift && r2 >= MIN_EXPLAINED)
    }
}

/// Calls `each(shift index, filter, reading)` on every warmed-up accepted sample of the
/// fitting streams, through one filter per shift in [`SHIFTS`] (restarted at each gap, a
/// refused reading skipped), the filter having just taken the reading.
fn visit_filtered(
    engine: &AnyEngine<'_>,
    streams: &CleanStreams<'_>,
    mut each: impl FnMut(usize, &Follow<CHANNELS>, &[i16]),
) -> Result<(), ExportError> {
    streams.visit(|series: &Series, rows, part| {
        if part == Part::Validation {
            return Ok(());
        }
        let starts = series.segment_starts();
        let mut filters = [Follow::<CHANNELS>::new(); SHIFTS.len()];
        for row in rows.clone() {
            if row > rows.start && starts.get(row) != starts.get(row - 1) {
                filters = [Follow::new(); SHIFTS.len()];
            }
            let Ok(x) = engine.quantize(&replay::readings(series, row)) else {
                continue;
            };
            for (k, (f, &shift)) in filters.iter_mut().zip(&SHIFTS).enumerate() {
                f.filter(shift, &x);
                if f.warm(shift) {
                    each(k, f, &x);
                }
            }
        }
        Ok(())
    })
}

/// `Monitors::follow` for base shift `shift`, residual sigma `sigma_q8` and the least-squares
/// solution `w` (one weight per band, then the coefficient of the constant feature 256).
fn params_of(shift: u8, sigma_q8: i32, w: &[f64]) -> Vec<i32> {
    let q16 = |v: f64| (v * 65_536.0).round().clamp(-2.0e9, 2.0e9) as i64;
    let constant = w.last().map_or(0, |&c| q16(c) >> 8);
    let mut params = vec![
        i32::from(shift),
        sigma_q8,
        constant.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32,
    ];
    params.extend(
        w[..w.len().saturating_sub(1)]
            .iter()
            .map(|&v| q16(v) as i32),
    );
    params
}

/// Little-endian bytes of `params`, as the blob holds them.
fn bytes_of(params: &[i32]) -> Vec<u8> {
    params.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// The detector fitted on `streams` for the blob `bytes` (its input scaling); None when the
/// reading has no other channel.
pub fn fit_follow(
    bytes: &[u8],
    streams: &CleanStreams<'_>,
) -> Result<Option<FollowFit>, ExportError> {
    let engine = AnyEngine::open(bytes, Path::new("<built blob>"))?;
    let channels = streams.run().target.channels().min(CHANNELS);
    if channels < 2 {
        return Ok(None);
    }
    let width = follow_features(channels) + 1;
    let mut eqs: Vec<NormalEquations> =
        SHIFTS.iter().map(|_| NormalEquations::new(width)).collect();
    let mut row = vec![0.0; width];
    visit_filtered(&engine, streams, |k, f, x| {
        for ch in 1..channels {
            for b in 0..FOLLOW_BANDS {
                row[FOLLOW_BANDS * (ch - 1) + b] = f64::from(f.band(ch, b, x));
            }
        }
        row[width - 1] = 256.0;
        eqs[k].add(&row, f64::from(f.band(0, FOLLOW_BANDS - 1, x)));
    })?;
    let samples = eqs.first().map_or(0, |e| e.rows()) as u64;
    let ridge = crate::step_fit::ridge(samples);
    // Per shift, the quantized predictor (sigma set below) and its blob bytes, so that the
    // residuals are the engine's own ([`Follow::prediction`]).
    let fitted: Vec<Option<(Vec<i32>, Vec<u8>)>> = eqs
        .into_iter()
        .zip(SHIFTS)
        .map(|(e, shift)| {
            e.solve(|_| ridge).map(|w| {
                let params = params_of(shift, 1, &w);
                let bytes = bytes_of(&params);
                (params, bytes)
            })
        })
        .collect();
    let mut sums = vec![(0.0f64, 0.0f64, 0.0f64, 0u64); SHIFTS.len()];
    let mut abs_residuals: Vec<Sketch> = SHIFTS.iter().map(|_| Sketch::new()).collect();
    visit_filtered(&engine, streams, |k, f, x| {
        if let Some((_, bytes)) = &fitted[k] {
            let y = f64::from(f.band(0, FOLLOW_BANDS - 1, x));
            let e = y - f.prediction(&I32s(bytes), x) as f64;
            let s = &mut sums[k];
            *s = (s.0 + y, s.1 + y * y, s.2 + e * e, s.3 + 1);
            abs_residuals[k].add(e.abs());
        }
    })?;
    let explained: Vec<(u8, f64)> = SHIFTS
        .iter()
        .zip(&sums)
        .map(|(&shift, &(sy, syy, see, n))| {
            let n = n.max(1) as f64;
            let total = syy - sy * sy / n;
            (shift, if total > 0.0 { 1.0 - see / total } else { 0.0 })
        })
        .collect();
    let Some((best, _)) = explained
        .iter()
        .enumerate()
        .filter(|(k, _)| fitted[*k].is_some())
        .max_by(|a, b| a.1.1.total_cmp(&b.1.1))
    else {
        return Ok(None);
    };
    let Some((mut params, _)) = fitted.into_iter().nth(best).flatten() else {
        return Ok(None);
    };
    let sigma = (1.4826 * abs_residuals[best].quantile(0.5)).max(1.0);
    params[1] = sigma.round().min(f64::from(i32::MAX)) as i32;
    Ok(Some(FollowFit {
        params,
        shift: SHIFTS[best],
        explained,
        samples,
    }))
}

/// The detector in words: the shift, what the predictor explains per shift tried, sigma, and
/// the CUSUM level (or why it is off).
pub fn describe(fit: Option<&FollowFit>, level_q8: i32) -> String {
    let Some(f) = fit else {
        return "off (no other channel to follow)".to_string();
    };
    let tried: Vec<String> = f
        .explained
        .iter()
        .map(|(s, r2)| format!("{}: {:.2}", 1u32 << (u32::from(*s) + 4), r2))
        .collect();
    if !f.ships() {
        return format!(
            "off: the other channels explain at most {:.2} of the reading's slow band (long low-pass, samples: R^2 {}), under {MIN_EXPLAINED}",
            f.explained.iter().map(|e| e.1).fold(0.0, f64::max),
            tried.join(", ")
        );
    }
    format!(
        "the reading's slow band predicted from the other channels' (long low-pass {} samples; R^2 {}), residual sigma {:.1} int16 units, CUSUM level {:.1} on {} samples",
        1u32 << (u32::from(f.shift) + 4),
        tried.join(", "),
        f64::from(f.params[1]) / 256.0,
        f64::from(level_q8) / 256.0,
        f.samples
    )
}

//! The phase-1 cache: runs of one study that share a source, model and seed share one phase-1
//! model. The key hashes everything phase 1 depends on with FNV-1a (stable across Rust
//! versions and platforms, unlike `std`'s hasher, so a cache folder stays valid).

use std::path::Path;

use super::batch::Prepared;
use super::{TrainError, TrainSettings};
use crate::files::FileError;
use crate::model::ModelConfig;

use crate::files::fnv1a as fnv;

/// Name of a phase-1 model in the cache: a hash of everything phase 1 depends on (the
/// source's normalised inputs and references, the model, seed, backend, batch shape, steps,
/// learning rate and validation interval).
pub fn pretrain_key(settings: &TrainSettings, config: &ModelConfig, source: &Prepared) -> String {
    let mut h = crate::files::FNV_START;
    for v in source.inputs.iter().chain(&source.reference) {
        h = fnv(h, &v.to_le_bytes());
    }
    let described = serde_json::json!({
        "config": config,
        "seed": settings.seed,
        "backend": settings.backend,
        "batch": settings.batch,
        "outputs": settings.outputs,
        "steps": settings.steps[0],
        "lr": settings.lr,
        "eval_every": settings.eval_every,
        "refs": source.has_ref.iter().filter(|&&r| r).count(),
    });
    h = fnv(h, described.to_string().as_bytes());
    format!("phase1-{h:016x}")
}

/// The initial and best validation scores of a cached phase-1 model (`<cache>.bpk` with
/// `<cache>.json` holding them); None when the cache has no usable entry.
pub(super) fn cached_scores(cache: &Path) -> Option<(f64, f64)> {
    if !cache.with_extension("bpk").exists() {
        return None;
    }
    serde_json::from_slice(&std::fs::read(cache.with_extension("json")).ok()?).ok()
}

/// Stores a finished phase-1 model in the cache (model first, scores last and atomically:
/// an entry without its scores is ignored).
pub(super) fn store_stage(
    cache: &Path,
    stage: &Path,
    initial: f64,
    score: f64,
) -> Result<(), TrainError> {
    if let Some(dir) = cache.parent() {
        crate::files::create_dir_all(dir)?;
    }
    // One temporary name per process: runs of a fleet may store the same entry at once, and
    // each rename then puts the same bytes in place.
    let tmp = cache.with_extension(format!("bpk.tmp-{}", std::process::id()));
    std::fs::copy(stage, &tmp).map_err(FileError::io(&tmp))?;
    std::fs::rename(&tmp, cache.with_extension("bpk")).map_err(FileError::io(cache))?;
    let scores = cache.with_extension("json");
    let json = serde_json::to_vec(&(initial, score)).map_err(FileError::json(&scores))?;
    Ok(
        crate::files::write_atomic(&scores, |w| std::io::Write::write_all(w, &json))
            .map_err(FileError::io(&scores))?,
    )
}

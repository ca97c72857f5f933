//! The data of a run: lines resolved by name or path, source and target read and checked
//! against each other, label masks, the size `--preset auto` looks at.

use std::path::{Path, PathBuf};

use super::PipelineError;
use crate::data::{self, Schema, Series};
use crate::run::DataRef;
use crate::train::TrainSettings;

/// Resolves a line given as a name inside `data_dir` or as a path to a CSV.
pub fn resolve_line(data_dir: Option<&Path>, line: &str) -> Result<PathBuf, PipelineError> {
    if let Some(dir) = data_dir {
        let candidate = dir.join(format!("{line}.csv"));
        if candidate.is_file() {
            return Ok(candidate);
        }
    }
    let path = PathBuf::from(line);
    if path.is_file() {
        return Ok(path);
    }
    let reason = match data_dir {
        Some(dir) => {
            let mut present: Vec<String> = std::fs::read_dir(dir)
                .map(|rd| {
                    rd.filter_map(|e| e.ok())
                        .filter_map(|e| e.file_name().into_string().ok())
                        .filter_map(|n| n.strip_suffix(".csv").map(str::to_string))
                        .collect()
                })
                .unwrap_or_default();
            present.sort();
            format!(
                "no {}/{line}.csv and no such file (lines in {}: {})",
                dir.display(),
                dir.display(),
                if present.is_empty() {
                    "none".to_string()
                } else {
                    present.join(", ")
                }
            )
        }
        None => "no such file (give --data DIR to name lines of a simulated benchmark)".to_string(),
    };
    Err(PipelineError::UnknownLine {
        name: line.to_string(),
        reason,
    })
}

/// What `train` needs to start a run.
#[derive(Clone, Debug)]
pub struct TrainRequest {
    /// Source CSV.
    pub source: PathBuf,
    /// Target CSV.
    pub target: PathBuf,
    /// Schema of both files.
    pub schema: Schema,
    /// Settings.
    pub settings: TrainSettings,
    /// Run folder.
    pub out: PathBuf,
    /// Why `--preset auto` chose the preset, if it did.
    pub preset_reason: Option<String>,
    /// Further well-calibrated source units, merged with `source` into one domain.
    pub more_sources: Vec<PathBuf>,
    /// `out` may be a folder that is not empty: only the files a train wrote there (listed in
    /// its manifest, see [`crate::outputs`]) are replaced.
    pub force: bool,
}

/// Rows of each split part and how many carry a reference.
pub fn referenced_rows(series: &Series) -> ([usize; 3], [usize; 3]) {
    let split = data::Split::chronological(series.len(), &data::SplitFractions::default());
    let parts = [split.train, split.validation, split.test];
    (
        parts.clone().map(|p| p.len()),
        parts.map(|p| series.referenced_in(p).count()),
    )
}

/// What `--preset auto` sizes the model by, read from the files (every source unit), and
/// the channel count.
pub fn data_size(
    sources: &[PathBuf],
    target: &Path,
    schema: &Schema,
) -> Result<(crate::model::DataSize, usize), PipelineError> {
    let refs: Vec<DataRef> = sources
        .iter()
        .map(|p| DataRef {
            name: line_name(p),
            path: p.clone(),
            schema: schema.clone(),
        })
        .collect();
    let (first, more) = refs.split_first().ok_or(PipelineError::NothingToTrain)?;
    let s = read_sources(first, more)?;
    let t = data::read_series(target, schema)?;
    let (s_rows, s_ref) = referenced_rows(&s);
    let (t_rows, _) = referenced_rows(&t);
    Ok((
        crate::model::DataSize {
            dt_s: s.dt_s,
            source_train_rows: s_rows[0],
            target_train_rows: t_rows[0],
            source_referenced: s_ref[0],
        },
        s.channels(),
    ))
}

pub(super) fn line_name(path: &Path) -> String {
    path.file_stem()
        .map_or("line".to_string(), |s| s.to_string_lossy().into_owned())
}

/// Refuses two lines with other channels or sampling intervals.
pub(super) fn fit_together(s: &Series, t: &Series) -> Result<(), PipelineError> {
    if s.channel_names.len() != t.channel_names.len() {
        return Err(PipelineError::ChannelMismatch {
            source_path: s.source.clone(),
            source_channels: s.channel_names.join(", "),
            target_path: t.source.clone(),
            target_channels: t.channel_names.join(", "),
        });
    }
    if (s.dt_s - t.dt_s).abs() > 1e-6 * s.dt_s.max(1.0) {
        return Err(PipelineError::SamplingMismatch {
            source_dt: s.dt_s,
            target_dt: t.dt_s,
        });
    }
    Ok(())
}

/// Reads the source units (merged into one domain, see [`data::merge`]), each checked
/// against the first.
pub(super) fn read_sources(first: &DataRef, more: &[DataRef]) -> Result<Series, PipelineError> {
    let mut units = vec![data::read_series(&first.path, &first.schema)?];
    for m in more {
        let u = data::read_series(&m.path, &m.schema)?;
        fit_together(&units[0], &u)?;
        units.push(u);
    }
    Ok(data::merge::merge_units(
        &units,
        &data::SplitFractions::default(),
    ))
}

/// Fewest rows a line may have: its chronological parts must each hold a few rows.
pub const MIN_ROWS: usize = 30;

/// Refuses a line too short to be split into its three parts.
fn enough_rows(series: &Series) -> Result<(), PipelineError> {
    if series.len() < MIN_ROWS {
        return Err(data::DataError::TooFewRows {
            path: series.source.clone(),
            rows: series.len(),
            needed: MIN_ROWS,
        }
        .into());
    }
    Ok(())
}

/// Reads a source and a target as training will and refuses what training would (too few
/// rows, lines that do not fit together, no reference in the target's training part);
/// returns the target's rows and its referenced rows per part (training, validation, test).
pub fn checked_pair(
    source: &DataRef,
    target: &DataRef,
) -> Result<(usize, [usize; 3]), PipelineError> {
    let (_, t, _) = load_pair(source, &[], target)?;
    let (_, referenced) = referenced_rows(&t);
    if referenced[0] == 0 {
        return Err(data::DataError::NoLabels {
            path: t.source.clone(),
            part: "training".into(),
        }
        .into());
    }
    Ok((t.len(), referenced))
}

/// Reads the source units and the target, checks they fit together and lists their strata.
pub(super) fn load_pair(
    source: &DataRef,
    more_sources: &[DataRef],
    target: &DataRef,
) -> Result<(Series, Series, Vec<String>), PipelineError> {
    let s = read_sources(source, more_sources)?;
    let t = data::read_series(&target.path, &target.schema)?;
    enough_rows(&s)?;
    enough_rows(&t)?;
    fit_together(&s, &t)?;
    let mut strata = s.strata.names.clone();
    for name in &t.strata.names {
        if !strata.contains(name) {
            strata.push(name.clone());
        }
    }
    Ok((s, t, strata))
}

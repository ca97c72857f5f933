//! A finished run loaded for the export tools: its `run.json`, normalisation, float model and
//! target line, and the one way to open a blob against it ([`LoadedRun::engine`], which
//! refuses a blob of another run).

use std::path::{Path, PathBuf};

use host_trainer::data::{self, NormStats};
use host_trainer::model::{PiLongNet, SensorId};
use host_trainer::pipeline;
use host_trainer::run::{RunDir, RunInfo};
use host_trainer::train::batch::Prepared;

use crate::ExportError;
use crate::replay::AnyEngine;

/// A loaded finished run with its data.
pub struct LoadedRun {
    /// `run.json`.
    pub info: RunInfo,
    /// Normalisation.
    pub norm: NormStats,
    /// The float model.
    pub model: PiLongNet,
    /// The target line.
    pub target: data::Series,
    /// The target, normalised.
    pub prep: Prepared,
    /// Device whose correction the run applies to the target.
    pub sensor: SensorId,
    /// The run folder.
    pub dir: PathBuf,
    /// burn device.
    pub device: burn::tensor::Device,
}

impl LoadedRun {
    /// Opens `bytes` (the blob file `blob`) as an engine, refusing a blob exported from another
    /// run (when both know their run: blobs and runs of earlier versions carry no id).
    pub fn engine<'b>(&self, bytes: &'b [u8], blob: &Path) -> Result<AnyEngine<'b>, ExportError> {
        let engine = AnyEngine::open(bytes, blob)?;
        let run_id = self.info.inputs.as_ref().map_or(0, |i| i.id());
        let blob_run = engine.run_id();
        if run_id != 0 && blob_run != 0 && run_id != blob_run {
            return Err(ExportError::OtherRun {
                blob: blob.to_path_buf(),
                blob_run,
                run: self.dir.clone(),
                run_id,
            });
        }
        Ok(engine)
    }

    /// Loads a finished run and its target data.
    pub fn open(dir: &Path) -> Result<LoadedRun, ExportError> {
        let dir = RunDir(dir.to_path_buf());
        let info = dir.load_finished()?;
        if info.model.blocks.is_empty() || info.model.lstm_context > 0 || info.correction.is_some()
        {
            return Err(ExportError::Unsupported {
                path: dir.0.clone(),
                method: info.settings.method.name(),
            });
        }
        let norm = dir.load_norm()?;
        let device = info.settings.backend.device();
        let model = pipeline::load_model(&dir, &info, &device)?;
        let target = data::read_series(&info.target.path, &info.target.schema)
            .map_err(pipeline::PipelineError::from)?;
        let prep = Prepared::new(&info.target.name, &target, &norm, &info.strata);
        let sensor = info.settings.method.sensor();
        Ok(LoadedRun {
            info,
            norm,
            model,
            target,
            prep,
            sensor,
            device,
            dir: dir.0,
        })
    }
}

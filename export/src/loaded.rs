//! A finished run loaded for the export tools: its `run.json`, normalisation, float model and
//! target line, and the one way to open a blob against it ([`LoadedRun::engine`], which
//! refuses a blob of another run).

use std::path::Path;

use host_trainer::data::{self, NormStats};
use host_trainer::model::{PiLongNet, SensorId};
use host_trainer::pipeline;
use host_trainer::run::{RunDir, RunInfo};
use host_trainer::train::batch::Prepared;

use crate::ExportError;
use crate::replay::AnyEngine;

/// A finished run as the export tools work on it: the run every command loads
/// ([`pipeline::Loaded`]) and its target line, read and normalised.
pub struct LoadedRun {
    /// The run: folder, description, what it ships, normalisation, network, device.
    pub run: pipeline::Loaded,
    /// The target line.
    pub target: data::Series,
    /// The target, normalised.
    pub prep: Prepared,
    /// Device whose correction the run applies to the target.
    pub sensor: SensorId,
}

impl LoadedRun {
    /// `run.json`.
    pub fn info(&self) -> &RunInfo {
        &self.run.info
    }

    /// The run's normalisation.
    pub fn norm(&self) -> &NormStats {
        &self.run.norm
    }

    /// The float model.
    pub fn model(&self) -> &PiLongNet {
        &self.run.model
    }

    /// burn's compute device.
    pub fn device(&self) -> &burn::tensor::Device {
        &self.run.device
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.run.dir.0
    }

    /// Opens `bytes` (the blob file `blob`) as an engine, refusing a blob exported from another
    /// run (when both know their run: blobs and runs of earlier versions carry no id).
    pub fn engine<'b>(&self, bytes: &'b [u8], blob: &Path) -> Result<AnyEngine<'b>, ExportError> {
        let engine = AnyEngine::open(bytes, blob)?;
        let run_id = self.info().inputs.as_ref().map_or(0, |i| i.id());
        let blob_run = engine.run_id();
        if run_id != 0 && blob_run != 0 && run_id != blob_run {
            return Err(ExportError::OtherRun {
                blob: blob.to_path_buf(),
                blob_run,
                run: self.dir().to_path_buf(),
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
        let run = pipeline::load_run(&dir)?;
        let info = &run.info;
        let target = data::read_series(&info.target.path, &info.target.schema)
            .map_err(pipeline::PipelineError::from)?;
        let prep = Prepared::new(&info.target.name, &target, &run.norm, &info.strata);
        let sensor = info.settings.method.sensor();
        Ok(LoadedRun {
            run,
            target,
            prep,
            sensor,
        })
    }
}

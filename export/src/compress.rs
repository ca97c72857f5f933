//! Which network the blob carries: the run's own, or a narrower student distilled from it,
//! chosen on the validation part (docs/design.md 6.5).
//!
//! Why students and not zeros: the integer engine's instructions and the blob's bytes grow
//! with the widths, per weight and per output row (multiplier, bias, requantization), while
//! an unstructured zero saves neither a row nor a kernel pass. A student keeps the run's
//! kernels and attention blocks, so the window, the dilation pattern and the engine are the
//! same; only the matrices shrink. Students are trained once per run and kept in
//! `RUN/students/` (deterministic: the same run gives the same student, byte for byte), where
//! `verify` finds the float model a blob was quantized from.

use std::path::PathBuf;

use serde::Serialize;

use host_trainer::model::{ModelConfig, PiLongNet, Preset};
use host_trainer::pipeline;
use host_trainer::train::checkpoint::save_record;

use crate::ExportError;
use crate::accuracy::{Accuracy, float_values};
use crate::build::{BuildReport, Inputs};
use crate::thresholds::part_outputs;
use crate::loaded::LoadedRun;

/// The loss `calib export` accepts by default: the blob's validation RMSE (integer engine) at
/// most this much above the run's float model's.
pub const DEFAULT_MAX_LOSS: f64 = 0.02;

/// Width halvings of the students tried, most compressed first.
pub const HALVINGS: [u32; 2] = [2, 1];

/// Distillation steps for a model of `preset`'s size.
pub fn distill_steps(preset: Preset) -> usize {
    match preset {
        Preset::Tiny => 400,
        Preset::Edge | Preset::Paper => 800,
    }
}

/// One model `export` built and judged.
#[derive(Clone, Debug, Serialize)]
pub struct Candidate {
    /// `run` (the run's network) or `student d=.. w=..` (its widths).
    pub name: String,
    /// Width halvings (0: the run's network).
    pub halvings: u32,
    /// Blob bytes.
    pub blob_bytes: usize,
    /// The run's float layers' bytes over the blob's.
    pub f32_ratio: f64,
    /// Multiply-accumulates of one engine step.
    pub macs_per_step: usize,
    /// Validation RMSE of the blob (integer engine) over the run's float model's.
    pub validation_ratio: f64,
    /// The same on the test part (`--sweep` only; never used to choose).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_ratio: Option<f64>,
    /// Whether the blob is within `--max-loss` on validation.
    pub within: bool,
}

/// What compression chose and why.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Choice {
    /// Every model built, the run's first.
    pub candidates: Vec<Candidate>,
    /// The chosen candidate's index.
    pub chosen: usize,
    /// The accepted loss.
    pub max_loss: f64,
}

impl Choice {
    /// The choice in one line.
    pub fn line(&self) -> String {
        let c = &self.candidates[self.chosen];
        let tried: Vec<String> = self
            .candidates
            .iter()
            .map(|c| format!("{} {:.3}x", c.name, c.validation_ratio))
            .collect();
        format!(
            "compression: ships {} ({} bytes, {:.1}x smaller than the run's f32 layers, {} MACs per step): the most compressed blob within {:.0} % of the run's float validation RMSE (validation RMSE ratio {})",
            c.name,
            c.blob_bytes,
            c.f32_ratio,
            c.macs_per_step,
            100.0 * self.max_loss,
            tried.join(", ")
        )
    }

    /// The table `--sweep` prints.
    pub fn table(&self) -> String {
        let mut out = String::from(
            "model                     bytes  f32/blob  MACs/step  val ratio  test ratio  shipped\n",
        );
        for (i, c) in self.candidates.iter().enumerate() {
            out.push_str(&format!(
                "{:<22} {:>8}  {:>8.2}  {:>9}  {:>9.4}  {:>10}  {}\n",
                c.name,
                c.blob_bytes,
                c.f32_ratio,
                c.macs_per_step,
                c.validation_ratio,
                c.test_ratio.map_or("-".into(), |r| format!("{r:.4}")),
                if i == self.chosen { "<-" } else { "" }
            ));
        }
        out
    }
}

/// The students tried for `config`, most compressed first.
pub fn student_configs(config: &ModelConfig) -> Vec<(u32, ModelConfig)> {
    HALVINGS
        .iter()
        .filter_map(|&h| config.narrowed(h).map(|c| (h, c)))
        .collect()
}

/// A student's name: its widths.
pub fn student_name(c: &ModelConfig) -> String {
    format!(
        "student d={} w={} r={}",
        c.d_model, c.cnn_width, c.residual_hidden
    )
}

/// Where the run keeps the student of `config`'s widths.
pub fn student_path(run: &LoadedRun, c: &ModelConfig) -> PathBuf {
    run.dir().join("students").join(format!(
        "d{}-w{}-r{}-h{}.bpk",
        c.d_model, c.cnn_width, c.residual_hidden, c.heads
    ))
}

/// The run's student of `config`: read back when an earlier export trained it, else
/// distilled and kept.
pub fn student(run: &LoadedRun, config: &ModelConfig) -> Result<PiLongNet, ExportError> {
    let path = student_path(run, config);
    if let Some(m) = load_student(run, config)? {
        return Ok(m);
    }
    let steps = distill_steps(run.info().settings.preset);
    let (model, _score) = pipeline::distill_run(&run.run, config, steps)?;
    let dir = path.parent().unwrap_or(run.dir());
    std::fs::create_dir_all(dir).map_err(host_trainer::files::FileError::io(dir))?;
    save_record(burn::module::Module::into_record(model.clone()), &path)?;
    Ok(model)
}

/// The run's student of `config`'s widths, when an export has trained it.
pub fn load_student(
    run: &LoadedRun,
    config: &ModelConfig,
) -> Result<Option<PiLongNet>, ExportError> {
    let path = student_path(run, config);
    if !path.exists() {
        return Ok(None);
    }
    let record = burn::store::ModuleRecord::load(&path)
        .map_err(host_trainer::files::FileError::record(&path))?;
    let model = burn::module::Module::try_load_record(PiLongNet::new(config, run.device()), record)
        .map_err(host_trainer::files::FileError::record(&path))?;
    Ok(Some(model))
}

/// The float model a blob of `d_model` and `cnn_width` was quantized from: the run's, or the
/// student an export kept.
pub fn float_model_of(
    run: &LoadedRun,
    (d_model, cnn_width): (usize, usize),
) -> Result<Option<PiLongNet>, ExportError> {
    let own = &run.model().config;
    if own.d_model == d_model && own.cnn_width == cnn_width {
        return Ok(Some(run.model().clone()));
    }
    match student_configs(own)
        .into_iter()
        .find(|(_, c)| c.d_model == d_model && c.cnn_width == cnn_width)
    {
        Some((_, c)) => load_student(run, &c),
        None => Ok(None),
    }
}

/// Judges one built blob against the run's float validation RMSE `float_rmse`.
pub fn judge(
    (name, halvings): (String, u32),
    check: &Accuracy,
    inspection: &crate::inspect::Inspection,
    (float_rmse, f32_bytes, max_loss): (f64, usize, f64),
) -> Candidate {
    let ratio = check.rmse_int / float_rmse.max(f64::MIN_POSITIVE);
    Candidate {
        name,
        halvings,
        blob_bytes: inspection.blob_bytes,
        f32_ratio: f32_bytes as f64 / inspection.blob_bytes.max(1) as f64,
        macs_per_step: inspection.macs_per_step,
        validation_ratio: ratio,
        test_ratio: None,
        within: check.refused_rows == 0 && ratio <= 1.0 + max_loss,
    }
}

/// The most compressed candidate within `--max-loss` of the run's float validation RMSE:
/// students from the most compressed up (all of them with `--sweep`), the run's own blob
/// `dense` when none is within. Returns the chosen blob, its check against its own float
/// model, and the choice.
pub(crate) fn choose(
    inputs: &Inputs<'_>,
    dense: (Vec<u8>, Accuracy),
    report: &mut BuildReport,
) -> Result<(Vec<u8>, Accuracy, crate::compress::Choice), ExportError> {
    let (req, run) = (inputs.req, inputs.run);
    let inspect = |bytes: &[u8]| {
        crate::inspect::inspect_bytes(bytes).map_err(|error| ExportError::Blob {
            path: req.run.clone(),
            error,
        })
    };
    let own = inspect(&dense.0)?;
    let scale = (dense.1.rmse_float, own.f32_dense_bytes, req.max_loss);
    let test_ratio = |bytes: &[u8]| -> Result<f64, ExportError> {
        let rows = run.prep.split.test.clone();
        let ints = part_outputs(bytes, &run.target, rows.clone())?;
        let float = float_values(run, run.model(), rows.clone());
        let a = Accuracy::of(run, &float, &ints, rows);
        Ok(a.rmse_int / a.rmse_float.max(f64::MIN_POSITIVE))
    };
    let mut first = judge(("run".into(), 0), &dense.1, &own, scale);
    if req.sweep {
        first.test_ratio = Some(test_ratio(&dense.0)?);
    }
    let mut choice = Choice {
        candidates: vec![first],
        chosen: 0,
        max_loss: req.max_loss,
    };
    let mut best = dense;
    let own_report = report.clone();
    for (halvings, config) in student_configs(&run.model().config) {
        let student = student(run, &config)?;
        let mut student_report = own_report.clone();
        let residuals = pipeline::residual_stats(
            &student,
            &run.prep,
            &run.info().strata,
            run.device(),
        );
        let (bytes, check) = inputs.blob((&student, &residuals), &mut student_report)?;
        let mut cand = judge((student_name(&config), halvings), &check, &inspect(&bytes)?, scale);
        if req.sweep {
            cand.test_ratio = Some(test_ratio(&bytes)?);
        }
        let within = cand.within && check.passed(true);
        choice.candidates.push(cand);
        if within && choice.chosen == 0 {
            choice.chosen = choice.candidates.len() - 1;
            best = (bytes, check);
            *report = student_report;
            if !req.sweep {
                break;
            }
        }
    }
    Ok((best.0, best.1, choice))
}

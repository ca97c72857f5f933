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
use host_trainer::pareto::{ParetoPoint, pareto};
use host_trainer::pipeline;
use host_trainer::train::Recipe;
use host_trainer::train::checkpoint::save_record;

use crate::ExportError;
use crate::accuracy::Accuracy;
use crate::loaded::LoadedRun;

/// The loss `calib export` accepts by default: the blob's validation RMSE (integer engine) at
/// most this much above the run's float model's.
pub const DEFAULT_MAX_LOSS: f64 = 0.02;

/// Width halvings of the students tried, most compressed first.
pub const HALVINGS: [u32; 2] = [2, 1];

/// Distillation steps for a model of `preset`'s size, unless told.
pub fn distill_steps(preset: Preset, told: Option<usize>) -> usize {
    told.unwrap_or(match preset {
        Preset::Tiny => 400,
        Preset::Edge | Preset::Paper => 800,
    })
}

/// Where a student's distillation starts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StudentInit {
    /// Seeded weights.
    Scratch,
    /// Cut out of the run's network (`host_trainer::model::slice`), from seeded weights
    /// where the head count does not allow a cut.
    #[default]
    Teacher,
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
    /// The same, one paired standard error up ([`upper_ratio`]): what `--max-loss` is
    /// held to, so that a few validation references cannot make a loss look like a gain.
    pub validation_ratio_upper: f64,
    /// The blob's RMS distance to the run's float model on every validation row (labelled or
    /// not) over the run's float validation RMSE: how far the candidate moves from the model
    /// it replaces, measured without labels.
    pub disagreement: f64,
    /// The same on the test part (`--sweep` only; never used to choose).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_ratio: Option<f64>,
    /// [`Candidate::disagreement`] on the test part (`--sweep` only; never used to choose).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub test_disagreement: Option<f64>,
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
    /// The student asked for (`--narrow`), shipped whatever its loss.
    pub narrow: Option<u32>,
    /// The run's own layers as dense f32, bytes (what `f32_ratio` divides).
    pub run_f32_bytes: usize,
}

impl Choice {
    /// The candidate shipped.
    pub fn shipped(&self) -> &Candidate {
        &self.candidates[self.chosen]
    }

    /// The choice in one line.
    pub fn line(&self) -> String {
        let c = self.shipped();
        let tried: Vec<String> = self
            .candidates
            .iter()
            .map(|c| {
                format!(
                    "{} {:.3}x (+1 se {:.3}x)",
                    c.name, c.validation_ratio, c.validation_ratio_upper
                )
            })
            .collect();
        let why = match (self.narrow, self.chosen) {
            (Some(n), _) => format!("asked for (--narrow {n})"),
            (None, 0) if self.candidates.len() > 1 => format!(
                "no student within {:.1} % of the run's float validation RMSE, one standard error up",
                100.0 * self.max_loss
            ),
            _ => format!(
                "the most compressed blob within {:.1} % of the run's float validation RMSE, one standard error up",
                100.0 * self.max_loss
            ),
        };
        format!(
            "compression: ships {} ({} bytes, {:.1}x smaller than the run's f32 layers, {} MACs per step): {why} (validation RMSE over the run's float model: {})",
            c.name,
            c.blob_bytes,
            c.f32_ratio,
            c.macs_per_step,
            tried.join(", ")
        )
    }

    /// The `--sweep` figure into the PNG `path`: size against RMSE ratio per candidate,
    /// titled with the run `run`.
    pub fn figure(&self, path: &std::path::Path, run: &str) -> Result<(), ExportError> {
        let points: Vec<ParetoPoint> = self
            .candidates
            .iter()
            .enumerate()
            .map(|(i, c)| ParetoPoint {
                name: c.name.clone(),
                bytes: c.blob_bytes as f64,
                validation: c.validation_ratio,
                test: c.test_ratio,
                shipped: i == self.chosen,
            })
            .collect();
        let title = format!("{run}: blob size against RMSE over the run's float model");
        Ok(pareto(path, &title, &points, self.max_loss)?)
    }

    /// The table `--sweep` prints.
    pub fn table(&self) -> String {
        let mut out = String::from(
            "model                     bytes  f32/blob  MACs/step  val ratio  (+1 se)  val dist  test ratio  test dist  shipped\n",
        );
        for (i, c) in self.candidates.iter().enumerate() {
            out.push_str(&format!(
                "{:<22} {:>8}  {:>8.2}  {:>9}  {:>9.4}  {:>7.4}  {:>8.3}  {:>10}  {:>9}  {}\n",
                c.name,
                c.blob_bytes,
                c.f32_ratio,
                c.macs_per_step,
                c.validation_ratio,
                c.validation_ratio_upper,
                c.disagreement,
                c.test_ratio.map_or("-".into(), |r| format!("{r:.4}")),
                c.test_disagreement
                    .map_or("-".into(), |r| format!("{r:.3}")),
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

/// The start of the file names of `c`'s students (`d..-w..-r..-h..-t..-s`: `t` the rule,
/// 2 = from scratch, the checkpoint closest to the teacher; 3 = the same, cut out of the
/// teacher; so that students kept by an older rule are not read back); the steps and the
/// label weight follow ([`student_path`]).
fn student_stem(c: &ModelConfig, from_teacher: bool) -> String {
    let rule = if from_teacher { 3 } else { 2 };
    format!(
        "d{}-w{}-r{}-h{}-t{rule}-s",
        c.d_model, c.cnn_width, c.residual_hidden, c.heads
    )
}

/// Weight of the run's training labels in a student's distillation loss unless told (the
/// teacher's outputs weigh 1): none, so that the student learns the run's network and not
/// the label noise the network did not follow (docs/results.md: an `edge` student comes twice
/// as close to its teacher, and its validation ratio then holds on test).
pub const DEFAULT_LABEL_WEIGHT: f64 = 0.0;

/// The label weight of the students earlier versions kept, whose file names do not say it.
const UNNAMED_LABEL_WEIGHT: f64 = 1.0;

/// Where the run keeps the student of `config`'s widths distilled as `r` says (the label
/// weight is named unless it is the one earlier versions used, so that their students are
/// read back for what they are).
pub fn student_path(run: &LoadedRun, c: &ModelConfig, r: &Recipe) -> PathBuf {
    let labels = if r.label_weight == UNNAMED_LABEL_WEIGHT {
        String::new()
    } else {
        format!("-l{}", r.label_weight)
    };
    run.dir().join("students").join(format!(
        "{}{}{labels}.bpk",
        student_stem(c, r.from_teacher),
        r.steps
    ))
}

/// The run's student of `config` distilled as `r` says: read back when an earlier export
/// trained it, else distilled and kept.
pub fn student(
    run: &LoadedRun,
    config: &ModelConfig,
    r: &Recipe,
) -> Result<PiLongNet, ExportError> {
    let path = student_path(run, config, r);
    if let Some(m) = load_student(run, &path, config)? {
        // The student an export used last is the one `verify` looks for.
        let _ = std::fs::File::options()
            .append(true)
            .open(&path)
            .and_then(|f| f.set_modified(std::time::SystemTime::now()));
        return Ok(m);
    }
    let (model, _score) = pipeline::distill_run(&run.run, config, *r)?;
    let dir = path.parent().unwrap_or(run.dir());
    std::fs::create_dir_all(dir).map_err(host_trainer::files::FileError::io(dir))?;
    save_record(burn::module::Module::into_record(model.clone()), &path)?;
    Ok(model)
}

/// The student of `config` kept at `path`, when an export has trained it.
fn load_student(
    run: &LoadedRun,
    path: &std::path::Path,
    config: &ModelConfig,
) -> Result<Option<PiLongNet>, ExportError> {
    if !path.exists() {
        return Ok(None);
    }
    let record = burn::store::ModuleRecord::load(path)
        .map_err(host_trainer::files::FileError::record(path))?;
    let model = burn::module::Module::try_load_record(PiLongNet::new(config, run.device()), record)
        .map_err(host_trainer::files::FileError::record(path))?;
    Ok(Some(model))
}

/// The float model a blob of `dims` was quantized from: the run's network, or the student of
/// those widths an export kept (of several, distilled for different `--distill-steps` or
/// `--student-init`, the one an export wrote or read last).
pub fn float_model_of(
    run: &LoadedRun,
    dims: firmware_core::blob::Dims,
) -> Result<Option<PiLongNet>, ExportError> {
    let own = &run.model().config;
    let fits = |c: &ModelConfig| {
        c.d_model == usize::from(dims.d_model) && c.cnn_width == usize::from(dims.cnn_width)
    };
    if fits(own) {
        return Ok(Some(run.model().clone()));
    }
    let Some((_, config)) = student_configs(own).into_iter().find(|(_, c)| fits(c)) else {
        return Ok(None);
    };
    let stems = [false, true].map(|cut| student_stem(&config, cut));
    let newest = std::fs::read_dir(run.dir().join("students"))
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            stems.iter().any(|s| name.starts_with(s)) && name.ends_with(".bpk")
        })
        .max_by_key(|e| e.metadata().and_then(|m| m.modified()).ok());
    match newest {
        Some(e) => load_student(run, &e.path(), &config),
        None => Ok(None),
    }
}

/// The ratio of two RMSEs on the same rows, one paired standard error up: from the squared
/// errors `(candidate, reference model)` of each row, `sqrt((mean t + mean d + se d) / mean t)`
/// with `d = s - t`. With thousands of rows it is the plain ratio; with a few dozen it is
/// larger by what those rows cannot tell apart. Infinite without rows.
pub fn upper_ratio(pairs: &[(f64, f64)]) -> f64 {
    let n = pairs.len();
    if n == 0 {
        return f64::INFINITY;
    }
    let mean_t = pairs.iter().map(|p| p.1).sum::<f64>() / n as f64;
    let d: Vec<f64> = pairs.iter().map(|&(s, t)| s - t).collect();
    let mean_d = d.iter().sum::<f64>() / n as f64;
    let se = if n > 1 {
        (d.iter().map(|x| (x - mean_d).powi(2)).sum::<f64>() / (n - 1) as f64 / n as f64).sqrt()
    } else {
        f64::INFINITY
    };
    ((mean_t + mean_d + se).max(0.0) / mean_t.max(f64::MIN_POSITIVE)).sqrt()
}

/// A built blob against the run's float model on the validation part.
pub struct Paired {
    /// Squared errors (blob, run's float model) of every labelled row.
    pub pairs: Vec<(f64, f64)>,
    /// The blob's RMS distance to the run's float model on every row, labelled or not.
    pub distance: f64,
}

/// Judges one built blob against the run's float validation RMSE `float_rmse`.
pub fn judge(
    (name, halvings): (String, u32),
    (check, Paired { pairs, distance }): (&Accuracy, Paired),
    inspection: &crate::inspect::Inspection,
    (float_rmse, f32_bytes, max_loss): (f64, usize, f64),
) -> Candidate {
    let ratio = check.rmse_int / float_rmse.max(f64::MIN_POSITIVE);
    let upper = upper_ratio(&pairs);
    Candidate {
        name,
        halvings,
        blob_bytes: inspection.blob_bytes,
        f32_ratio: f32_bytes as f64 / inspection.blob_bytes.max(1) as f64,
        macs_per_step: inspection.macs_per_step,
        validation_ratio: ratio,
        validation_ratio_upper: upper,
        disagreement: distance / float_rmse.max(f64::MIN_POSITIVE),
        test_ratio: None,
        test_disagreement: None,
        within: check.refused_rows == 0 && upper <= 1.0 + max_loss,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_upper_ratio_is_the_ratio_on_many_rows_and_larger_on_few() {
        // Identical errors: exactly 1, however few rows.
        let same: Vec<(f64, f64)> = (0..5).map(|i| (f64::from(i), f64::from(i))).collect();
        assert!((upper_ratio(&same) - 1.0).abs() < 1e-12);
        // A candidate 1 % better in MSE on every row, with noise in the difference.
        let rows = |n: usize| -> Vec<(f64, f64)> {
            (0..n)
                .map(|i| {
                    let t = 1.0 + (i % 7) as f64 * 0.1;
                    let noise = if i % 2 == 0 { 0.05 } else { -0.05 };
                    (0.99 * t + noise, t)
                })
                .collect()
        };
        let plain = |p: &[(f64, f64)]| {
            (p.iter().map(|x| x.0).sum::<f64>() / p.iter().map(|x| x.1).sum::<f64>()).sqrt()
        };
        let many = rows(10_000);
        assert!((upper_ratio(&many) - plain(&many)).abs() < 0.001);
        let few = rows(24);
        assert!(
            upper_ratio(&few) > plain(&few) + 0.004,
            "{}",
            upper_ratio(&few)
        );
        assert!(upper_ratio(&[]).is_infinite() && upper_ratio(&[(1.0, 1.0)]).is_infinite());
    }
}

//! The choice among the run's network and its students (docs/design.md 6.5): each built as a
//! blob, judged on validation, the most compressed within `--max-loss` (one paired standard
//! error up) kept.

use host_trainer::pipeline;

use super::{BuildReport, Inputs};
use crate::ExportError;
use crate::accuracy::{Accuracy, float_values};
use crate::compress::{
    Choice, Paired, distill_steps, judge, student, student_configs, student_name,
};
use crate::thresholds::part_outputs;

/// The most compressed candidate within `--max-loss` of the run's float validation RMSE, one
/// paired standard error up ([`crate::compress::upper_ratio`]):
/// students from the most compressed up (all of them with `--sweep`), the run's own blob
/// `dense` when none is within. Returns the chosen blob, its check against its own float
/// model, and the choice.
pub(crate) fn choose(
    inputs: &Inputs<'_>,
    dense: (Vec<u8>, Accuracy),
    report: &mut BuildReport,
) -> Result<(Vec<u8>, Accuracy, Choice), ExportError> {
    let (req, run) = (inputs.req, inputs.run);
    let inspect = |bytes: &[u8]| {
        crate::inspect::inspect_bytes(bytes).map_err(|error| ExportError::Blob {
            path: req.run.clone(),
            error,
        })
    };
    let own = inspect(&dense.0)?;
    let scale = (dense.1.rmse_float, own.f32_dense_bytes, req.max_loss);
    // The run's float values on the test part, for `--sweep`'s test ratios (computed once).
    let test_rows = run.prep.split.test.clone();
    let test_float = if req.sweep {
        float_values(run, run.model(), test_rows.clone())
    } else {
        Vec::new()
    };
    let test_ratio = |bytes: &[u8]| -> Result<(f64, f64), ExportError> {
        let ints = part_outputs(bytes, &run.target, test_rows.clone())?;
        let a = Accuracy::of(run, &test_float, &ints, test_rows.clone());
        let rmse = a.rmse_float.max(f64::MIN_POSITIVE);
        Ok((a.rmse_int / rmse, a.rms_diff / rmse))
    };
    // Squared errors (blob, run's float model) on every labelled validation row, and the
    // blob's RMS distance to the run's float model on every validation row (labels unused).
    let val_rows = run.prep.split.validation.clone();
    let val_float = float_values(run, run.model(), val_rows.clone());
    let pairs = |bytes: &[u8]| -> Result<Paired, ExportError> {
        let ints = part_outputs(bytes, &run.target, val_rows.clone())?;
        let pairs = val_rows
            .clone()
            .zip(ints.iter().zip(&val_float))
            .filter_map(|(row, (int, &f))| {
                let r = f64::from(run.target.reference[row]?);
                let v = f64::from(int.as_ref()?.value());
                Some(((v - r).powi(2), (f - r).powi(2)))
            })
            .collect();
        let distance = Accuracy::of(run, &val_float, &ints, val_rows.clone()).rms_diff;
        Ok(Paired { pairs, distance })
    };
    let mut first = judge(("run".into(), 0), (&dense.1, pairs(&dense.0)?), &own, scale);
    if req.sweep {
        (first.test_ratio, first.test_disagreement) = split(test_ratio(&dense.0)?);
    }
    let mut choice = Choice {
        candidates: vec![first],
        chosen: 0,
        max_loss: req.max_loss,
        narrow: req.narrow,
        run_f32_bytes: own.f32_dense_bytes,
    };
    let mut best = dense;
    let own_report = report.clone();
    let recipe = host_trainer::train::Recipe {
        steps: distill_steps(run.info().settings.preset, req.distill_steps),
        from_teacher: req.student_init == crate::compress::StudentInit::Teacher,
        label_weight: req.distill_labels,
    };
    let students = student_configs(&run.model().config)
        .into_iter()
        .filter(|(h, _)| req.narrow.is_none_or(|n| n == *h));
    for (halvings, config) in students {
        let student = student(run, &config, &recipe)?;
        let mut student_report = own_report.clone();
        let residuals =
            pipeline::residual_stats(&student, &run.prep, &run.info().strata, run.device());
        let (bytes, check) = inputs.blob((&student, &residuals), &mut student_report)?;
        let mut cand = judge(
            (student_name(&config), halvings),
            (&check, pairs(&bytes)?),
            &inspect(&bytes)?,
            scale,
        );
        if req.sweep {
            (cand.test_ratio, cand.test_disagreement) = split(test_ratio(&bytes)?);
        }
        let within = (req.narrow.is_some() || cand.within) && check.passed(true);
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

/// Both halves of a pair, each `Some`.
fn split((a, b): (f64, f64)) -> (Option<f64>, Option<f64>) {
    (Some(a), Some(b))
}

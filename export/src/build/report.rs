//! What a build did, for the caller to show (the library prints nothing).

use crate::accuracy::Accuracy;
use crate::thresholds::Expected;

/// What [`build`](super::build) did, for the caller to show: the library prints nothing.
#[derive(Clone, Debug, Default)]
pub struct BuildReport {
    /// Isolated outlier readings left out of the activation ranges (the engine refuses and
    /// bridges such a reading): in the calibration rows, in the training part.
    pub outliers_left_out: (usize, usize),
    /// The validation score after fine-tuning under the pruning masks, when fine-tuned.
    pub fine_tuned_score: Option<f64>,
    /// The step detector as fitted and set.
    pub step_detector: String,
    /// The decoupling detector as fitted and set.
    pub decoupling_detector: String,
    /// The blob against the float model on the validation part.
    pub accuracy: Option<(Accuracy, bool)>,
    /// Validation rows the accuracy is measured on.
    pub validation_rows: usize,
    /// What the monitors were fitted on and what they expect.
    pub monitors: Option<MonitorsFit>,
    /// Which network the blob carries and why (not with `--dense`).
    pub compression: Option<crate::compress::Choice>,
}

/// What the step detector and the alarm thresholds were fitted on, and the false alarms a day
/// their fitted tails expect on clean streams like those.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct MonitorsFit {
    /// Hours of the target's training and validation parts.
    pub target_hours: f64,
    /// Hours of `--history` recordings.
    pub history_hours: f64,
    /// `--history` recordings.
    pub history_files: usize,
    /// The thresholds' expectation.
    pub expected: Expected,
    /// The longest run of an unchanged principal input on the clean streams, samples.
    pub longest_unchanged_run: usize,
    /// The stuck alarm's length (`Monitors::stuck_after`; 0: off).
    pub stuck_after: u16,
}

impl MonitorsFit {
    /// The fit in one line.
    pub fn line(&self) -> String {
        let e = &self.expected;
        format!(
            "alarms fitted on {:.1} clean hours ({:.1} of the target's parts, {:.1} of {} --history recording(s)), margin {:.2}: expected at most {:.2} false alarms per day on such streams (relax/mono/ood/step/decoupled {:.2}/{:.2}/{:.2}/{:.2}/{:.2}); stuck after {} unchanged samples (longest clean run {})",
            self.target_hours + self.history_hours,
            self.target_hours,
            self.history_hours,
            self.history_files,
            e.margin,
            e.total(),
            e.per_day[0],
            e.per_day[1],
            e.per_day[2],
            e.per_day[3],
            e.per_day[4],
            self.stuck_after,
            self.longest_unchanged_run
        )
    }
}

impl BuildReport {
    /// The report as `export: ...` lines.
    pub fn lines(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(score) = self.fine_tuned_score {
            out.push(format!("export: fine-tuned, validation score {score:.4}"));
        }
        let (in_calib, in_train) = self.outliers_left_out;
        if in_calib + in_train > 0 {
            out.push(format!(
                "export: isolated outlier readings left out of the ranges (the engine refuses and bridges such a reading): {in_calib} in the calibration rows, {in_train} in the training part"
            ));
        }
        if !self.step_detector.is_empty() {
            out.push(format!("export: step detector: {}", self.step_detector));
        }
        if !self.decoupling_detector.is_empty() {
            out.push(format!(
                "export: decoupling detector: {}",
                self.decoupling_detector
            ));
        }
        if let Some(m) = &self.monitors {
            out.push(format!("export: {}", m.line()));
        }
        if let Some(c) = &self.compression {
            out.push(format!("export: {}", c.line()));
        }
        if let Some((check, exact)) = &self.accuracy {
            out.push(format!(
                "export: float vs int on {} validation rows: RMSE {:.4} vs {:.4}, |float - int| p99 {:.4} (bound {:.4}{}), {} refused: {}",
                self.validation_rows,
                check.rmse_float,
                check.rmse_int,
                check.p99_abs_diff,
                check.p99_bound,
                if *exact {
                    ""
                } else {
                    ", not applied to a pruned blob"
                },
                check.refused_rows,
                if check.passed(*exact) {
                    "within bounds"
                } else {
                    "OUTSIDE the bounds"
                }
            ));
        }
        out
    }
}

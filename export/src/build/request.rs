//! What `calib export` is asked: its options (flattened into the command line) and the
//! refusal of those no blob can be built with.

use std::path::{Path, PathBuf};

use crate::ExportError;

/// What `calib export` is asked (its command-line options too: `calib export` flattens it).
#[derive(Clone, Debug, clap::Args)]
pub struct BuildRequest {
    /// Finished run folder.
    #[arg(long, display_order = 0)]
    pub run: PathBuf,
    /// Share of each matrix's smallest weights set to zero, in [0, 1), in the run's own
    /// network (implies --dense). Pruned matrices are stored as a bitmap plus the non-zero
    /// weights when that is smaller.
    #[arg(long, default_value_t = 0.0, display_order = 2)]
    pub prune: f64,
    /// CSV with the target's columns to calibrate activation ranges on (default: the
    /// target's training part).
    #[arg(long, display_order = 3)]
    pub calib: Option<PathBuf>,
    /// With --prune: training steps of the float model under the pruning masks before
    /// quantizing (the run's loss, labels and chosen weights; 0 prunes without them).
    #[arg(long, default_value_t = 100, display_order = 4)]
    pub fine_tune: usize,
    /// Alarm raise events per day on clean data the alarm thresholds are set for, all
    /// residuals together (each of the five gets a fifth). Fitted on the target's clean parts and
    /// extrapolated beyond them (an exponential tail), with a margin for what they cannot
    /// show; a clean value the fitting parts reached never alarms.
    #[arg(long, default_value_t = DEFAULT_FALSE_ALARMS_PER_DAY, display_order = 5)]
    pub false_alarms_per_day: f64,
    /// Consecutive refused readings (NaN, out of range) the engine bridges by holding the
    /// last good one, flagged `Degraded`; one more and it refuses, and the hole restarts it
    /// (0: every refused reading restarts).
    #[arg(long, default_value_t = crate::quantize::DEFAULT_BRIDGE_MAX, display_order = 6)]
    pub bridge_max: u8,
    /// Write the blob even when the integer engine misses the accuracy bounds on the
    /// validation part (export checks it before writing; without this a blob outside them
    /// is not written and the exit code is 1).
    #[arg(long, display_order = 7)]
    pub allow_inexact: bool,
    /// An unlabelled recording of the same line (the run's schema and sampling interval, no
    /// reference needed, any length; read one at a time) to fit the step detector and every
    /// alarm threshold on beside the target's training and validation parts: the more clean
    /// hours, the less the thresholds extrapolate and the smaller their margin. Give it more
    /// than once. It must be clean (no fault, no maintenance): what it shows never alarms.
    #[arg(long = "history", value_name = "CSV", display_order = 8)]
    pub history: Vec<PathBuf>,
    /// Ship the run's own network as it is (no student, no pruning): the largest, slowest
    /// blob, exact against the run's float model. `--prune` above 0 implies it.
    #[arg(long, display_order = 1)]
    pub dense: bool,
    /// The validation RMSE the blob (integer engine) may lose against the run's float model,
    /// as a share: the default export ships the most compressed candidate within it.
    #[arg(long, default_value_t = crate::compress::DEFAULT_MAX_LOSS, display_order = 1)]
    pub max_loss: f64,
    /// Build and score every candidate (also on the test part, reported only, never used to
    /// choose) and print the table; the blob written is still the one chosen on validation.
    #[arg(long, display_order = 1)]
    pub sweep: bool,
    /// Ship the student whose widths are the run's halved N times (1 or 2), whatever its
    /// validation loss, instead of choosing (still checked against its own float model).
    #[arg(long, value_name = "N", display_order = 1)]
    pub narrow: Option<u32>,
    /// Distillation steps of each student (default: 400 for `tiny`-sized runs, 800 above).
    /// Students are kept in RUN/students/ by their widths, start, label weight and steps,
    /// and trained once.
    #[arg(long, value_name = "N", display_order = 1)]
    pub distill_steps: Option<usize>,
    /// Where each student starts: `teacher` (the default), cut out of the run's network (in
    /// every layer the units of largest weights kept, where the head count allows; else from
    /// scratch), or `scratch`, seeded weights; then distilled the same way. Measured in
    /// docs/results.md: closer to the run's network, so its validation ratio holds on test.
    #[arg(long, value_enum, default_value_t = crate::compress::StudentInit::default(), display_order = 1)]
    pub student_init: crate::compress::StudentInit,
    /// Weight of the run's training labels in each student's distillation loss, beside the
    /// run's network's outputs (weight 1) on every training row; 0 (the default) distills
    /// from the network alone, 1 weighs the labels as the network did (earlier exports).
    #[arg(long, value_name = "W", default_value_t = crate::compress::DEFAULT_LABEL_WEIGHT, display_order = 1)]
    pub distill_labels: f64,
}

/// The false-alarm budget `calib export` sets thresholds for unless told otherwise.
pub const DEFAULT_FALSE_ALARMS_PER_DAY: f64 = 1.0;

impl BuildRequest {
    /// The blob of `run` as it is: its own network, no pruning, calibrated on the target's
    /// training part, the default false-alarm budget.
    pub fn of(run: &Path) -> Self {
        BuildRequest {
            run: run.to_path_buf(),
            prune: 0.0,
            calib: None,
            fine_tune: 0,
            false_alarms_per_day: DEFAULT_FALSE_ALARMS_PER_DAY,
            bridge_max: crate::quantize::DEFAULT_BRIDGE_MAX,
            allow_inexact: false,
            history: Vec::new(),
            dense: true,
            max_loss: crate::compress::DEFAULT_MAX_LOSS,
            sweep: false,
            narrow: None,
            distill_steps: None,
            student_init: crate::compress::StudentInit::default(),
            distill_labels: crate::compress::DEFAULT_LABEL_WEIGHT,
        }
    }

    /// Whether the build chooses among students (not `--dense`, not `--prune`).
    pub fn compresses(&self) -> bool {
        !self.dense && self.prune == 0.0
    }

    /// Whether the build fine-tunes under the pruning masks (`--prune` and `--fine-tune`).
    pub fn fine_tunes(&self) -> bool {
        self.prune > 0.0 && self.fine_tune > 0
    }

    /// What the build will spend long on, to say before it starts (fine-tuning).
    pub fn announce(&self) -> Option<String> {
        self.fine_tunes().then(|| {
            format!(
                "export: fine-tuning {} steps with {:.0} % of the weights pruned",
                self.fine_tune,
                100.0 * self.prune
            )
        })
    }

    /// Refuses options no blob can be built with.
    pub(super) fn check(&self) -> Result<(), ExportError> {
        if !(self.false_alarms_per_day > 0.0 && self.false_alarms_per_day.is_finite()) {
            return Err(ExportError::BadArgument(format!(
                "--false-alarms-per-day {} is not a positive number (e.g. 1, or 0.1 for one in ten days)",
                self.false_alarms_per_day
            )));
        }
        if !(self.max_loss >= 0.0 && self.max_loss.is_finite()) {
            return Err(ExportError::BadArgument(format!(
                "--max-loss {} is not a share of 0 or more (0.02 accepts a validation RMSE 2 % above the run's float model's)",
                self.max_loss
            )));
        }
        if self
            .narrow
            .is_some_and(|n| !crate::compress::HALVINGS.contains(&n))
        {
            return Err(ExportError::BadArgument(format!(
                "--narrow {}: the students halve the widths {:?} times",
                self.narrow.unwrap_or(0),
                crate::compress::HALVINGS
            )));
        }
        if self.distill_steps == Some(0) {
            return Err(ExportError::BadArgument(
                "--distill-steps 0: a student needs at least one step".into(),
            ));
        }
        if !(self.distill_labels.is_finite() && self.distill_labels >= 0.0) {
            return Err(ExportError::BadArgument(format!(
                "--distill-labels {}: a weight, finite and at least 0",
                self.distill_labels
            )));
        }
        let student_option = self.narrow.is_some()
            || self.sweep
            || self.student_init != crate::compress::StudentInit::default()
            || self.distill_labels != crate::compress::DEFAULT_LABEL_WEIGHT;
        if !self.compresses() && student_option {
            return Err(ExportError::BadArgument(
                "--narrow, --sweep, --student-init and --distill-labels choose among students: not with --dense or --prune".into(),
            ));
        }
        if !(0.0..1.0).contains(&self.prune) {
            return Err(ExportError::BadArgument(format!(
                "--prune {} is not a share in [0, 1)",
                self.prune
            )));
        }
        Ok(())
    }
}

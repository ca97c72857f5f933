//! Terminal progress for training: one bar per stage with the running loss, a log line per
//! stage in `train_log.jsonl`, and Ctrl-C turned into "save a checkpoint and stop".

use indicatif::{ProgressBar, ProgressStyle};
use std::io::Write;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::train::{Progress, Stage};

/// Set by the Ctrl-C handler.
static STOP: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C handler: the first press asks training to checkpoint and stop, a
/// second one exits at once.
pub fn install_ctrl_c() {
    let _ = ctrlc::set_handler(|| {
        if STOP.swap(true, Ordering::SeqCst) {
            eprintln!("\nsecond Ctrl-C: exiting without waiting for the checkpoint");
            std::process::exit(130);
        }
        eprintln!("\nCtrl-C: saving a checkpoint after this step (press again to exit now)");
    });
}

/// True once Ctrl-C was pressed.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// The bench's bar: cells finished of the study, with the elapsed time and an estimate of
/// the rest, and one line per finished cell.
pub struct StudyBar(ProgressBar);

impl StudyBar {
    /// A bar with no length yet.
    pub fn new() -> StudyBar {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(
                "bench [{bar:30}] {pos}/{len} cells ({elapsed}, eta {eta}) {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        StudyBar(bar)
    }
}

impl Default for StudyBar {
    fn default() -> Self {
        Self::new()
    }
}

impl StudyBar {
    /// A line above the bar, or on stderr when there is no terminal to draw the bar on.
    fn say(&self, line: String) {
        if self.0.is_hidden() {
            eprintln!("{line}");
        } else {
            self.0.println(line);
        }
    }
}

impl crate::study::StudyProgress for StudyBar {
    fn start(&self, total: usize, done: usize) {
        self.0.set_length(total as u64);
        self.0.set_position(done as u64);
        self.0.reset_eta();
        if done > 0 {
            self.say(format!(
                "resuming: {done} of {total} cells already finished"
            ));
        }
    }

    fn finished(
        &self,
        spec: &crate::study::cells::CellSpec,
        result: Option<&crate::study::cells::CellResult>,
        seconds: f64,
    ) {
        match result {
            Some(r) => {
                self.0.inc(1);
                let done = self.0.position();
                let total = self.0.length().unwrap_or(0);
                self.say(format!(
                    "[{done}/{total}] {:<66} rmse {:.4}  ({seconds:.0} s)",
                    spec.key(),
                    r.report.rmse
                ));
            }
            None => self.say(format!("{} FAILED after {seconds:.0} s", spec.key())),
        }
    }

    fn should_stop(&self) -> bool {
        stop_requested()
    }
}

/// Progress bars on stderr plus the training log (per stage: steps, mean and last loss,
/// wall seconds).
pub struct TerminalProgress {
    bar: Mutex<Option<ProgressBar>>,
    log: PathBuf,
    losses: Mutex<Vec<f32>>,
    stage: Mutex<(usize, Stage)>,
    started: Mutex<std::time::Instant>,
    /// Prefix of each bar (e.g. the method when the demo trains several).
    pub label: String,
}

impl TerminalProgress {
    /// Progress that logs into `log`.
    pub fn new(log: PathBuf, label: &str) -> TerminalProgress {
        TerminalProgress {
            bar: Mutex::new(None),
            log,
            losses: Mutex::new(Vec::new()),
            stage: Mutex::new((
                0,
                Stage {
                    phase: 1,
                    cell: None,
                },
            )),
            started: Mutex::new(std::time::Instant::now()),
            label: label.to_string(),
        }
    }

    fn flush_log(&self) {
        let mut losses = self.losses.lock().expect("progress lock");
        if losses.is_empty() {
            return;
        }
        let (k, stage) = *self.stage.lock().expect("progress lock");
        let mean = losses.iter().sum::<f32>() / losses.len() as f32;
        let seconds = self
            .started
            .lock()
            .expect("progress lock")
            .elapsed()
            .as_secs_f64();
        let line = serde_json::json!({
            "stage": k, "phase": stage.phase, "cell": stage.cell,
            "steps": losses.len(), "mean_loss": mean, "last_loss": losses.last(),
            "seconds": seconds,
        });
        if let Ok(mut f) = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
        {
            let _ = writeln!(f, "{line}");
        }
        losses.clear();
    }
}

impl Progress for TerminalProgress {
    fn stage(&self, index: usize, stages: usize, stage: Stage, steps: usize, done: usize) {
        self.flush_log();
        if let Some(bar) = self.bar.lock().expect("progress lock").take() {
            bar.finish();
        }
        *self.stage.lock().expect("progress lock") = (index, stage);
        *self.started.lock().expect("progress lock") = std::time::Instant::now();
        let bar = ProgressBar::new(steps as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        let cell = stage
            .cell
            .map_or(String::new(), |(a, p)| format!(" cell {a}/{p}"));
        bar.set_prefix(format!(
            "{}stage {}/{} phase {}{cell}",
            self.label,
            index + 1,
            stages,
            stage.phase
        ));
        bar.set_position(done as u64);
        if bar.is_hidden() {
            // No terminal (a log file, CI): one line per stage instead of a bar.
            eprintln!(
                "{}stage {}/{} phase {}{cell}: {steps} steps{}",
                self.label,
                index + 1,
                stages,
                stage.phase,
                if done > 0 {
                    format!(" (resuming at {done})")
                } else {
                    String::new()
                }
            );
        }
        *self.bar.lock().expect("progress lock") = Some(bar);
    }

    fn step(&self, loss: f32) {
        self.losses.lock().expect("progress lock").push(loss);
        if let Some(bar) = self.bar.lock().expect("progress lock").as_ref() {
            bar.set_message(format!("loss {loss:.4}"));
            bar.inc(1);
        }
    }

    fn should_stop(&self) -> bool {
        let stop = STOP.load(Ordering::SeqCst);
        if stop {
            self.flush_log();
        }
        stop
    }
}

impl Drop for TerminalProgress {
    fn drop(&mut self) {
        self.flush_log();
        if let Some(bar) = self.bar.lock().ok().and_then(|mut b| b.take()) {
            bar.finish();
        }
    }
}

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

/// The study's bar: cells finished of the study, with the elapsed time and an estimate of
/// the rest, and one line per finished cell.
pub struct StudyBar(ProgressBar);

impl StudyBar {
    /// A bar with no length yet.
    pub fn new() -> StudyBar {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(
                "study [{bar:30}] {pos}/{len} cells ({elapsed}, eta {eta}) {msg}",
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

/// A line above `bar`, or on stderr when there is no terminal to draw the bar on.
fn say_above(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

impl StudyBar {
    fn say(&self, line: String) {
        say_above(&self.0, line);
    }
}

/// A fleet's bar: units finished of the fleet, failures counted, with the elapsed time and an
/// estimate of the rest, and one line per finished unit.
pub struct FleetBar(ProgressBar);

impl FleetBar {
    /// A bar over `units` units.
    pub fn new(units: usize) -> FleetBar {
        let bar = ProgressBar::new(units as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "fleet [{bar:30}] {pos}/{len} units ({elapsed}, eta {eta}) {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_message("0 failed");
        FleetBar(bar)
    }

    /// One more unit finished, described by `line`, with `failures` so far.
    pub fn finished(&self, line: String, failures: usize) {
        self.0.inc(1);
        let (done, total) = (self.0.position(), self.0.length().unwrap_or(0));
        self.0.set_message(format!("{failures} failed"));
        say_above(&self.0, format!("[{done}/{total}] {line}"));
    }

    /// Removes the bar.
    pub fn done(&self) {
        self.0.finish_and_clear();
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

/// Seconds between progress lines when stderr is not a terminal (a log file, CI).
const LINE_EVERY_S: u64 = 10;

/// Training progress on stderr: one bar over every stage of the run, with the overall
/// estimate, the stage (counted from 1), the running loss and the best validation score; a
/// line every `LINE_EVERY_S` seconds instead when stderr is not a terminal. Also the
/// training log (per stage: steps, mean and last loss, wall seconds).
pub struct TerminalProgress {
    bar: ProgressBar,
    log: PathBuf,
    losses: Mutex<Vec<f32>>,
    /// Steps per stage, from [`Progress::plan`].
    plan: Mutex<Vec<usize>>,
    stage: Mutex<(usize, Stage)>,
    started: Mutex<std::time::Instant>,
    last_line: Mutex<std::time::Instant>,
    best: Mutex<Option<f64>>,
    /// Prefix of the bar (e.g. the method when the demo trains several).
    pub label: String,
}

impl TerminalProgress {
    /// Progress that logs into `log`.
    pub fn new(log: PathBuf, label: &str) -> TerminalProgress {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(
                "{prefix} [{bar:30}] {pos}/{len} steps {msg} ({elapsed}, eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        let now = std::time::Instant::now();
        TerminalProgress {
            bar,
            log,
            losses: Mutex::new(Vec::new()),
            plan: Mutex::new(Vec::new()),
            stage: Mutex::new((
                0,
                Stage {
                    phase: 1,
                    cell: None,
                },
            )),
            started: Mutex::new(now),
            last_line: Mutex::new(now),
            best: Mutex::new(None),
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

    /// "loss 0.1234, best validation 0.0567".
    fn message(&self, loss: Option<f32>) -> String {
        let best = *self.best.lock().expect("progress lock");
        [
            loss.map(|l| format!("loss {l:.4}")),
            best.map(|b| format!("stage best validation {b:.4}")),
        ]
        .into_iter()
        .flatten()
        .collect::<Vec<_>>()
        .join(", ")
    }
}

/// "stage 2/9 phase 2, cell 1·2" (cells count from 1 too).
fn stage_name(label: &str, index: usize, stages: usize, stage: Stage) -> String {
    let cell = stage.cell.map_or(String::new(), |(a, p)| {
        format!(", cell {}·{}", a + 1, p + 1)
    });
    format!(
        "{label}stage {}/{stages} phase {}{cell}",
        index + 1,
        stage.phase
    )
}

impl Progress for TerminalProgress {
    fn plan(&self, stages: &[(Stage, usize)]) {
        let steps: Vec<usize> = stages.iter().map(|s| s.1).collect();
        self.bar.set_length(steps.iter().sum::<usize>() as u64);
        *self.plan.lock().expect("progress lock") = steps;
    }

    fn stage(&self, index: usize, stages: usize, stage: Stage, steps: usize, done: usize) {
        self.flush_log();
        *self.stage.lock().expect("progress lock") = (index, stage);
        *self.started.lock().expect("progress lock") = std::time::Instant::now();
        // Each stage validates its own objective: the best score is the stage's.
        *self.best.lock().expect("progress lock") = None;
        let plan = self.plan.lock().expect("progress lock").clone();
        let before: usize = plan.iter().take(index).sum();
        if plan.is_empty() {
            // No plan: the bar covers this stage alone.
            self.bar.set_length(steps as u64);
            self.bar.set_position(done as u64);
        } else {
            self.bar.set_position((before + done) as u64);
        }
        if index == 0 || done > 0 {
            self.bar.reset_eta();
        }
        let name = stage_name(&self.label, index, stages, stage);
        self.bar.set_prefix(name.clone());
        if self.bar.is_hidden() {
            eprintln!(
                "{name}: {steps} steps{}",
                if done > 0 {
                    format!(" (resuming at {done})")
                } else {
                    String::new()
                }
            );
        }
    }

    fn step(&self, loss: f32) {
        self.losses.lock().expect("progress lock").push(loss);
        self.bar.set_message(self.message(Some(loss)));
        self.bar.inc(1);
        if self.bar.is_hidden() {
            let mut last = self.last_line.lock().expect("progress lock");
            if last.elapsed().as_secs() >= LINE_EVERY_S {
                *last = std::time::Instant::now();
                let (k, stage) = *self.stage.lock().expect("progress lock");
                let stages = self.plan.lock().expect("progress lock").len().max(k + 1);
                eprintln!(
                    "{}: {}/{} steps overall, {}, elapsed {:.0} s, eta {:.0} s",
                    stage_name(&self.label, k, stages, stage),
                    self.bar.position(),
                    self.bar.length().unwrap_or(0),
                    self.message(Some(loss)),
                    self.bar.elapsed().as_secs_f64(),
                    self.bar.eta().as_secs_f64()
                );
            }
        }
    }

    fn validated(&self, score: f64) {
        let mut best = self.best.lock().expect("progress lock");
        if best.is_none_or(|b| score < b) {
            *best = Some(score);
        }
    }

    fn should_stop(&self) -> bool {
        let stop = STOP.load(Ordering::SeqCst);
        if stop {
            self.flush_log();
            self.bar
                .abandon_with_message("interrupted: saving the checkpoint".to_string());
        }
        stop
    }
}

impl Drop for TerminalProgress {
    fn drop(&mut self) {
        self.flush_log();
        if !self.bar.is_finished() {
            self.bar.finish_with_message(self.message(None));
        }
    }
}

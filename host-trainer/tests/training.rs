//! Training end to end on the `tiny` preset: it learns (validation loss falls), it is fast,
//! an interrupted run resumes to exactly the parameters of an uninterrupted one, and every
//! bad request is a clear error.

use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use host_trainer::data::Schema;
use host_trainer::model::{Preset, SensorId};
use host_trainer::pipeline::{self, PipelineError, TrainRequest};
use host_trainer::run::{RunDir, RunError};
use host_trainer::sim::{Plant, simulate_into};
use host_trainer::train::{Method, Progress, Stage, TrainError, TrainSettings};

/// A short simulated benchmark shared by the tests of this file.
fn data_dir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let mut b = Plant::builtin();
        b.source_hours = 4.0;
        b.target_hours = 3.0;
        simulate_into(&b, dir.path(), &|_| {}).unwrap();
        dir
    })
    .path()
}

/// Progress that can stop the run after a number of steps.
struct Quiet {
    steps: Cell<usize>,
    stop_after: Option<usize>,
}

impl Quiet {
    fn new(stop_after: Option<usize>) -> Quiet {
        Quiet {
            steps: Cell::new(0),
            stop_after,
        }
    }
}

impl Progress for Quiet {
    fn stage(&self, _: usize, _: usize, _: Stage, _: usize, _: usize) {}
    fn step(&self, loss: f32) {
        assert!(loss.is_finite(), "loss {loss}");
        self.steps.set(self.steps.get() + 1);
    }
    fn should_stop(&self) -> bool {
        self.stop_after.is_some_and(|k| self.steps.get() >= k)
    }
}

fn tiny_settings(method: Method) -> TrainSettings {
    let mut s = TrainSettings::for_preset(Preset::Tiny, method);
    s.steps = [40, 20, 10];
    s.grid_align = vec![0.1];
    s.grid_physics = vec![0.1, 1.0];
    s
}

fn request(out: PathBuf, settings: TrainSettings) -> TrainRequest {
    let d = data_dir();
    TrainRequest {
        source: d.join("S.csv"),
        target: d.join("T4.csv"),
        schema: Schema::simulator(),
        settings,
        out,
        preset_reason: None,
        more_sources: Vec::new(),
        force: false,
    }
}

#[test]
fn tiny_trains_end_to_end_fast_and_lowers_validation_loss() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let started = Instant::now();
    let info = pipeline::run_training(
        Some(&request(out.clone(), tiny_settings(Method::PiLongnetCnn))),
        None,
        None,
        &Quiet::new(None),
    )
    .unwrap();
    let secs = started.elapsed().as_secs_f64();
    assert!(secs < 60.0, "tiny training took {secs:.1} s");
    assert!(info.finished && info.lambdas.is_some());
    // Stages: phase 1, then (phase 2, phase 3) for two grid cells.
    assert_eq!(info.stage_scores.len(), 5);
    let (initial, trained) = (info.initial_scores[0], info.stage_scores[0]);
    assert!(
        trained < 0.7 * initial,
        "phase 1 validation {initial:.4} -> {trained:.4}"
    );
    for f in [
        "run.json",
        "norm.json",
        "model.bpk",
        "eta.json",
        "residuals.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(
        !out.join("checkpoint").exists(),
        "a finished run keeps no checkpoint"
    );
    let report = pipeline::evaluate(&RunDir(out.clone()), &out.join("eval")).unwrap();
    assert!(
        report.metrics.rmse.is_finite() && report.metrics.rmse < 1.0,
        "test rmse {}",
        report.metrics.rmse
    );
    assert_eq!(report.metrics.regime_rmse.len(), 5);
    assert!(out.join("eval/report.json").is_file());
}

#[test]
fn resume_after_an_interruption_reaches_the_same_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let settings = tiny_settings(Method::PiLongnetCnn);
    let straight = dir.path().join("straight");
    pipeline::run_training(
        Some(&request(straight.clone(), settings.clone())),
        None,
        None,
        &Quiet::new(None),
    )
    .unwrap();

    // Interrupt in the middle of phase 1 and again inside a phase-2 stage.
    let broken = dir.path().join("broken");
    let first = pipeline::run_training(
        Some(&request(broken.clone(), settings.clone())),
        None,
        None,
        &Quiet::new(Some(17)),
    );
    assert!(
        matches!(
            first,
            Err(PipelineError::Train(TrainError::Interrupted {
                stage: 0,
                step: 17
            }))
        ),
        "{first:?}"
    );
    assert!(matches!(
        pipeline::evaluate(&RunDir(broken.clone()), &broken.join("e")),
        Err(PipelineError::Run(RunError::Unfinished(_)))
    ));
    let second = pipeline::run_training(None, Some(&broken), None, &Quiet::new(Some(35)));
    assert!(
        matches!(
            second,
            Err(PipelineError::Train(TrainError::Interrupted {
                stage: 1,
                ..
            }))
        ),
        "{second:?}"
    );
    pipeline::run_training(None, Some(&broken), None, &Quiet::new(None)).unwrap();

    let (_, a) = pipeline::predict_test(&RunDir(straight.clone())).unwrap();
    let (_, b) = pipeline::predict_test(&RunDir(broken.clone())).unwrap();
    assert_eq!(a.pred, b.pred, "resumed run predicts differently");
    assert_eq!(
        std::fs::read_to_string(straight.join("eta.json")).unwrap(),
        std::fs::read_to_string(broken.join("eta.json")).unwrap()
    );
}

#[test]
fn bad_requests_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // Unknown target names the lines that exist.
    let err = pipeline::resolve_line(Some(data_dir()), "T9").unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("T9") && msg.contains("S, T1, T2, T3, T4, T5"),
        "{msg}"
    );

    // A target that does not match the schema.
    let odd = dir.path().join("odd.csv");
    std::fs::write(&odd, "time_s,raw,temp_body\n0,1,2\n2,1,2\n").unwrap();
    let mut req = request(dir.path().join("r1"), tiny_settings(Method::SourceOnly));
    req.target = odd;
    let err = pipeline::run_training(Some(&req), None, None, &Quiet::new(None)).unwrap_err();
    assert!(
        matches!(&err, PipelineError::Data(host_trainer::data::DataError::MissingColumn { column, .. }) if column == "load_cmd"),
        "{err}"
    );
    assert!(
        !dir.path().join("r1/run.json").exists(),
        "a refused run leaves no run folder"
    );

    // No labels left after masking: a target whose reference is empty in its training part.
    let text = std::fs::read_to_string(data_dir().join("T2.csv")).unwrap();
    let rows = text.lines().count() - 1;
    let unlabeled: String = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 0 || i > rows * 6 / 10 {
                format!("{l}\n")
            } else {
                let mut cells: Vec<&str> = l.split(',').collect();
                cells[7] = "";
                format!("{}\n", cells.join(","))
            }
        })
        .collect();
    let path = dir.path().join("unlabeled.csv");
    std::fs::write(&path, unlabeled).unwrap();
    let mut req = request(dir.path().join("r2"), tiny_settings(Method::PiLongnetCnn));
    req.target = path;
    let err = pipeline::run_training(Some(&req), None, None, &Quiet::new(None)).unwrap_err();
    assert!(
        matches!(
            err,
            PipelineError::Data(host_trainer::data::DataError::NoLabels { .. })
        ),
        "{err}"
    );

    // A finished run cannot be overwritten, and a run of another format version is refused.
    let out = dir.path().join("r3");
    let mut s = tiny_settings(Method::SourceOnly);
    s.steps = [5, 0, 0];
    pipeline::run_training(
        Some(&request(out.clone(), s.clone())),
        None,
        None,
        &Quiet::new(None),
    )
    .unwrap();
    let again = pipeline::run_training(
        Some(&request(out.clone(), s)),
        None,
        None,
        &Quiet::new(None),
    );
    assert!(matches!(again, Err(PipelineError::RunExists(_))));
    let info = std::fs::read_to_string(out.join("run.json")).unwrap();
    std::fs::write(
        out.join("run.json"),
        info.replacen(
            &format!(
                "\"format_version\": {}",
                host_trainer::run::RUN_FORMAT_VERSION
            ),
            "\"format_version\": 99",
            1,
        ),
    )
    .unwrap();
    let err = pipeline::evaluate(&RunDir(out.clone()), &out.join("e")).unwrap_err();
    assert!(
        matches!(err, PipelineError::Run(RunError::Version { found: 99, .. })),
        "{err}"
    );
    assert!(matches!(
        pipeline::evaluate(&RunDir(dir.path().to_path_buf()), &out),
        Err(PipelineError::Run(RunError::NotARun(_)))
    ));
}

#[test]
fn compare_writes_tables_and_does_not_retrain_finished_runs() {
    let dir = tempfile::tempdir().unwrap();
    let mut base = tiny_settings(Method::PiLongnetCnn);
    base.steps = [10, 5, 5];
    base.grid_physics = vec![0.1];
    let targets = vec!["T1".to_string()];
    let quiet = |_: &Path, _: &str| -> Box<dyn Progress> { Box::new(Quiet::new(None)) };
    let run_compare = || {
        host_trainer::compare::compare(
            data_dir(),
            &targets,
            &host_trainer::compare::COMPARED,
            &base,
            dir.path(),
            &quiet,
        )
        .unwrap()
    };
    let cells = run_compare();
    assert_eq!(cells.len(), 2);
    assert_eq!(
        (cells[0].method.as_str(), cells[1].method.as_str()),
        ("source-only", "pi-longnet-cnn")
    );
    let md = std::fs::read_to_string(dir.path().join("compare.md")).unwrap();
    assert!(
        md.contains("| T1 | source-only |") && md.contains("Mean RMSE ratio"),
        "{md}"
    );
    let again = run_compare();
    assert_eq!(
        cells[1].report, again[1].report,
        "a finished run must be reused, not retrained"
    );
    for c in &again {
        assert!(
            c.train_s < cells.iter().map(|c| c.train_s).sum::<f64>(),
            "retrained {}",
            c.method
        );
    }
}

#[test]
fn a_target_shorter_than_the_receptive_field_still_trains() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = Plant::builtin();
    b.source_hours = 2.0;
    b.target_hours = 0.03; // 54 rows, the tiny model's receptive field is 63
    simulate_into(&b, dir.path(), &|_| {}).unwrap();
    let mut settings = tiny_settings(Method::PiLongnetCnn);
    settings.steps = [10, 5, 5];
    settings.labels = 0.2.into();
    let req = TrainRequest {
        source: dir.path().join("S.csv"),
        target: dir.path().join("T2.csv"),
        schema: Schema::simulator(),
        settings,
        out: dir.path().join("run"),
        preset_reason: None,
        more_sources: Vec::new(),
        force: false,
    };
    let info = pipeline::run_training(Some(&req), None, None, &Quiet::new(None)).unwrap();
    assert!(info.model.receptive_field() > 54);
    let report =
        pipeline::evaluate(&RunDir(dir.path().join("run")), &dir.path().join("eval")).unwrap();
    assert!(
        report.metrics.rows > 0 && report.metrics.rmse.is_finite(),
        "{report:?}"
    );
}

#[test]
fn the_target_correction_starts_from_the_sources() {
    let device = host_trainer::backend::DEFAULT_BACKEND.training_device();
    let mut eta = host_trainer::model::head::DeviceCorrection::new(2, &device);
    eta.alpha = eta.alpha.map(|t| {
        (t * burn::tensor::Tensor::<1>::from_floats([1.3, 1.0], &device))
            .detach()
            .require_grad()
    });
    let copied = eta.copied_from(SensorId::SOURCE);
    let v = copied.alpha.val().into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(v, vec![1.3, 1.3]);
    assert!(copied.alpha.val().is_require_grad());
}

#[test]
fn inference_restarts_at_a_gap_in_the_time_column() {
    use host_trainer::data::{NormStats, read_series};
    use host_trainer::train::batch::Prepared;
    use host_trainer::train::predict::predict;
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(data_dir().join("T1.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    // Rows 0..200 and 200..400 with a 1000 s jump between them; and the second part alone.
    let cut = 200; // a multiple of the tiny model's dilation period (8)
    let shifted = |l: &str, dt: f64| {
        let (t, rest) = l.split_once(',').unwrap();
        format!("{},{rest}\n", t.parse::<f64>().unwrap() + dt)
    };
    let mut gapped = format!("{}\n", lines[0]);
    let mut alone = format!("{}\n", lines[0]);
    for (i, l) in lines[1..=2 * cut].iter().enumerate() {
        gapped.push_str(&shifted(l, if i < cut { 0.0 } else { 1000.0 }));
        if i >= cut {
            alone.push_str(&shifted(l, 0.0));
        }
    }
    std::fs::write(dir.path().join("gapped.csv"), gapped).unwrap();
    std::fs::write(dir.path().join("alone.csv"), alone).unwrap();
    let schema = Schema::simulator();
    let a = read_series(&dir.path().join("gapped.csv"), &schema).unwrap();
    let b = read_series(&dir.path().join("alone.csv"), &schema).unwrap();
    assert_eq!(a.segments, vec![0..cut, cut..2 * cut]);
    let norm = NormStats::fit(&a, 0..a.len());
    let names = a.strata.names.clone();
    let (pa, pb) = (
        Prepared::new("a", &a, &norm, &names),
        Prepared::new("b", &b, &norm, &names),
    );
    let device = host_trainer::backend::DEFAULT_BACKEND.device();
    device.seed(5);
    let model = host_trainer::model::PiLongNet::new(&Preset::Tiny.config(6, 2.0), &device);
    let ya = predict(
        &model,
        &pa,
        0..2 * cut,
        SensorId::SOURCE,
        None,
        false,
        &device,
    )
    .y;
    let yb = predict(&model, &pb, 0..cut, SensorId::SOURCE, None, false, &device).y;
    for i in 0..cut {
        assert!(
            (ya[cut + i] - yb[i]).abs() < 1e-5,
            "row {i} after the gap: {} vs {}",
            ya[cut + i],
            yb[i]
        );
    }
}

#[test]
fn resuming_after_an_input_file_changed_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    // The run's own copies of the data, so that one can change.
    for f in ["S.csv", "T4.csv"] {
        std::fs::copy(data_dir().join(f), dir.path().join(f)).unwrap();
    }
    let mut req = request(dir.path().join("run"), tiny_settings(Method::PiLongnetCnn));
    req.source = dir.path().join("S.csv");
    req.target = dir.path().join("T4.csv");
    let first = pipeline::run_training(Some(&req), None, None, &Quiet::new(Some(5)));
    assert!(matches!(
        first,
        Err(PipelineError::Train(TrainError::Interrupted { .. }))
    ));
    let info = RunDir(req.out.clone()).load_info().unwrap();
    let inputs = info.inputs.expect("a new run records its inputs");
    assert_eq!(inputs.files.len(), 2);
    assert_eq!(inputs.run_id.len(), 16);
    // One reference value edited: the resume refuses, naming the file.
    let text = std::fs::read_to_string(&req.target).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    lines[10] = lines[10].replacen(',', ",9", 1);
    std::fs::write(&req.target, lines.join("\n") + "\n").unwrap();
    let err = pipeline::run_training(None, Some(&req.out), None, &Quiet::new(None)).unwrap_err();
    assert!(
        matches!(&err, PipelineError::Run(RunError::InputChanged { path }) if path.ends_with("T4.csv")),
        "{err}"
    );
    assert!(
        err.to_string().contains("changed since the run started"),
        "{err}"
    );
    // Restored, it resumes.
    std::fs::write(&req.target, text).unwrap();
    pipeline::run_training(None, Some(&req.out), None, &Quiet::new(None)).unwrap();
}

#[test]
fn a_stuck_channel_trains_with_a_warning_in_the_run() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(data_dir().join("S.csv"), dir.path().join("S.csv")).unwrap();
    // The target's vibration channel frozen at 0.7 (column 6 of the simulator's format).
    let text = std::fs::read_to_string(data_dir().join("T4.csv")).unwrap();
    let frozen: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 0 {
                return l.to_string();
            }
            let mut f: Vec<&str> = l.split(',').collect();
            f[5] = "0.7";
            f.join(",")
        })
        .collect();
    std::fs::write(dir.path().join("T4.csv"), frozen.join("\n") + "\n").unwrap();
    let mut settings = tiny_settings(Method::PiLongnetCnn);
    settings.steps = [4, 2, 2];
    let mut req = request(dir.path().join("run"), settings);
    req.source = dir.path().join("S.csv");
    req.target = dir.path().join("T4.csv");
    let info = pipeline::run_training(Some(&req), None, None, &Quiet::new(None)).unwrap();
    assert!(
        info.warnings
            .iter()
            .any(|w| w.starts_with("target: column \"vibration\" is stuck")),
        "{:?}",
        info.warnings
    );
    assert!(
        !info.warnings.iter().any(|w| w.starts_with("source:")),
        "{:?}",
        info.warnings
    );
}

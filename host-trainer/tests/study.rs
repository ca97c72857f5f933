//! The study on a tiny configuration: every method and sweep runs, `results.json` holds the
//! promised fields, every figure is a PNG, phase 1 is trained once per (donor, backbone), a
//! finished study recomputes nothing, an interrupted one resumes to the same numbers, and a
//! study folder refuses other settings.

use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use host_trainer::sim::{Plant, simulate_into};
use host_trainer::study::cells::{CellResult, CellSpec};
use host_trainer::study::{self, StudyConfig, StudyError, StudyProgress};
use host_trainer::train::Method;

/// Counts cells; stops the study once `stop_after` cells finished.
struct Count {
    started: Mutex<Option<(usize, usize)>>,
    finished: AtomicUsize,
    stop_after: Option<usize>,
}

impl Count {
    fn new(stop_after: Option<usize>) -> Count {
        Count {
            started: Mutex::new(None),
            finished: AtomicUsize::new(0),
            stop_after,
        }
    }
}

impl StudyProgress for Count {
    fn start(&self, total: usize, done: usize) {
        *self.started.lock().unwrap() = Some((total, done));
    }
    fn finished(&self, spec: &CellSpec, result: Option<&CellResult>, _: f64) {
        let r = result.unwrap_or_else(|| panic!("cell {} failed", spec.key()));
        assert!(r.report.rmse.is_finite(), "{}", spec.key());
        self.finished.fetch_add(1, Ordering::SeqCst);
    }
    fn should_stop(&self) -> bool {
        self.stop_after
            .is_some_and(|k| self.finished.load(Ordering::SeqCst) >= k)
    }
}

fn tiny() -> StudyConfig {
    StudyConfig {
        steps: [3, 2, 2],
        targets: vec!["T1".into()],
        noise: vec![0.0, 0.12],
        sync: vec![0, 8],
        thermal: vec![0.0, 20.0],
        ..StudyConfig::quick()
    }
}

fn data(dir: &Path) {
    let mut b = Plant::builtin();
    b.source_hours = 3.0;
    b.target_hours = 2.0;
    simulate_into(&b, dir, &|_| {}).unwrap();
}

#[test]
fn a_tiny_bench_runs_everything_resumes_and_recomputes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("data");
    data(&d);
    let config = tiny();
    let out = tmp.path().join("study");
    let first = Count::new(None);
    let results = study::run(&d, &config, &out, &first, None).unwrap();
    let total = config.cells().len();
    assert_eq!(*first.started.lock().unwrap(), Some((total, 0)));
    assert_eq!(first.finished.load(Ordering::SeqCst), total);

    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    for m in Method::ALL {
        let entry = &json["methods"][m.name()];
        for field in [
            "rmse_mean",
            "rmse_std",
            "mae_mean",
            "slope_error_mean",
            "violation_rate_mean",
        ] {
            assert!(entry[field].is_number(), "{} {field}", m.name());
            assert!(
                entry["per_target"]["T1"][field].is_number(),
                "{} T1 {field}",
                m.name()
            );
        }
    }
    // Methods really differ (no copied numbers): more than a handful of distinct RMSEs.
    let mut rmses: Vec<f64> = results.methods.values().map(|m| m.all.rmse_mean).collect();
    rmses.sort_by(f64::total_cmp);
    rmses.dedup();
    assert!(rmses.len() >= 8, "{rmses:?}");
    assert_eq!(results.label_efficiency["pi-longnet-cnn"].len(), 4);
    assert_eq!(results.transfer_matrix["T1"]["S"].seeds, 1);
    assert_eq!(results.noise["pi-longnet-cnn"].len(), 2);
    assert!(!results.goals.is_empty());
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    for m in Method::ALL {
        assert!(md.contains(m.name()), "results.md lacks {}", m.name());
    }
    for file in study::results::Figure::ALL.map(study::results::Figure::file) {
        let bytes = std::fs::read(out.join("figures").join(file)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG"), "{file}");
        assert!(md.contains(file), "results.md does not show {file}");
    }
    // --redraw rebuilds the figures and results.md from results.json alone.
    std::fs::remove_dir_all(out.join("figures")).unwrap();
    std::fs::remove_file(out.join("results.md")).unwrap();
    let json_before = std::fs::read(out.join("results.json")).unwrap();
    let redrawn = study::redraw(&out).unwrap();
    // (serde_json reads floats to within an ulp, so the texts are compared, not the floats.)
    assert_eq!(redrawn.goals, results.goals);
    assert_eq!(std::fs::read_to_string(out.join("results.md")).unwrap(), md);
    assert_eq!(
        std::fs::read(out.join("results.json")).unwrap(),
        json_before
    );
    for file in study::results::Figure::ALL.map(study::results::Figure::file) {
        assert!(out.join("figures").join(file).is_file(), "{file} redrawn");
    }
    // Phase 1 once per (donor, backbone, source data): LongNet, CNN, dense attention and LSTM
    // on S, LongNet on S's residual of its own multi-linear fit (auto), and LongNet on T1 for
    // the matrix.
    let phase1 = std::fs::read_dir(out.join("pretrain"))
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "bpk")
        })
        .count();
    assert_eq!(phase1, 6);

    // A finished study recomputes nothing and writes the same numbers.
    let cell = out
        .join("cells")
        .join(format!("{}.json", config.cells()[0].key()));
    let before = std::fs::metadata(&cell).unwrap().modified().unwrap();
    let again = Count::new(None);
    let repeated = study::run(&d, &config, &out, &again, None).unwrap();
    assert_eq!(*again.started.lock().unwrap(), Some((total, total)));
    assert_eq!(again.finished.load(Ordering::SeqCst), 0);
    assert_eq!(
        std::fs::metadata(&cell).unwrap().modified().unwrap(),
        before
    );
    assert_eq!(repeated.methods, results.methods);

    // Interrupted after a few cells, then resumed: the same numbers as the straight run.
    let out2 = tmp.path().join("bench2");
    let stop = Count::new(Some(4));
    let err = study::run(&d, &config, &out2, &stop, None).unwrap_err();
    assert!(matches!(err, StudyError::Interrupted { .. }), "{err}");
    let resumed = study::run(&d, &config, &out2, &Count::new(None), None).unwrap();
    assert_eq!(resumed.methods, results.methods);
    assert_eq!(resumed.transfer_matrix, results.transfer_matrix);
    assert_eq!(resumed.label_policies, results.label_policies);

    // Other settings in the same folder are refused, naming the difference.
    let other = StudyConfig {
        seeds: 2,
        ..config.clone()
    };
    let err = study::run(&d, &other, &out, &Count::new(None), None).unwrap_err();
    assert!(
        matches!(&err, StudyError::OtherConfig { why, .. } if why.contains("seeds")),
        "{err}"
    );
}

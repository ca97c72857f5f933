//! The edge commands of `calib` refuses bad input loudly: a non-zero exit and a message that
//! names the file and what is wrong.

use std::process::Command;

fn calib(args: &[&str]) -> (i32, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_calib"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn bad_blobs_and_runs_are_refused_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.blob");
    std::fs::write(&junk, b"PICB\x01\x00tooshort").unwrap();
    let (code, err) = calib(&["inspect", junk.to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("junk.blob") && err.contains("truncated"),
        "{err}"
    );

    let other = dir.path().join("other.bin");
    std::fs::write(&other, vec![7u8; 100]).unwrap();
    let (code, err) = calib(&["inspect", other.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("not a blob"), "{err}");

    let (code, err) = calib(&["inspect", dir.path().join("missing.blob").to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("missing.blob"), "{err}");

    let run = dir.path().join("no-run");
    let (code, err) = calib(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--out",
        junk.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    // An existing output is refused before anything is built, and left alone.
    assert!(err.contains("junk.blob") && err.contains("exists"), "{err}");
    assert_eq!(std::fs::read(&junk).unwrap(), b"PICB\x01\x00tooshort");
    let fresh = dir.path().join("fresh.blob");
    let (code, err) = calib(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--out",
        fresh.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("no-run"), "{err}");
    assert!(!fresh.exists());

    let (code, _) = calib(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--out",
        "x",
        "--prune",
        "abc",
    ]);
    assert_ne!(code, 0);
}

#[test]
fn runs_the_int_engine_cannot_run_are_refused_by_method() {
    use host_trainer::data::Schema;
    use host_trainer::model::Preset;
    use host_trainer::pipeline::{self, TrainRequest};
    use host_trainer::train::{Method, NoProgress, TrainSettings};

    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut b = host_trainer::sim::Plant::builtin();
    b.source_hours = 3.0;
    b.target_hours = 2.0;
    host_trainer::sim::simulate_into(&b, &data, &|_| {}).unwrap();
    for method in [Method::NoLongnet, Method::Pds, Method::LstmTransfer] {
        let mut settings = TrainSettings::for_preset(Preset::Tiny, method);
        settings.steps = [2, 1, 1];
        settings.grid_align = vec![0.1];
        settings.grid_physics = vec![0.1];
        let run = dir.path().join(method.name());
        let request = TrainRequest {
            source: data.join("S.csv"),
            target: data.join("T1.csv"),
            schema: Schema::simulator(),
            settings,
            out: run.clone(),
            preset_reason: None,
            more_sources: Vec::new(),
            force: false,
        };
        pipeline::run_training(Some(&request), None, None, &NoProgress).unwrap();
        let blob = dir.path().join(format!("{}.blob", method.name()));
        let (code, err) = calib(&[
            "export",
            "--run",
            run.to_str().unwrap(),
            "--out",
            blob.to_str().unwrap(),
        ]);
        assert_eq!(code, 2, "{err}");
        assert!(
            err.contains(method.name()) && err.contains("cannot be exported"),
            "{err}"
        );
        assert!(!blob.exists());
    }
}

#[test]
fn a_glitch_does_not_cost_the_blob_its_precision_and_an_inexact_blob_is_not_written() {
    let dir = tempfile::tempdir().unwrap();
    let d = |p: &str| dir.path().join(p).to_str().unwrap().to_string();
    let (code, err) = calib(&[
        "simulate",
        "--out",
        &d("data"),
        "--source-hours",
        "4",
        "--target-hours",
        "3",
    ]);
    assert_eq!(code, 0, "{err}");
    // One raw reading of 10000 in the target's training part: the activation ranges widen
    // and the integer path loses its precision.
    let t4 = dir.path().join("data/T4.csv");
    let text = std::fs::read_to_string(&t4).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut cells: Vec<String> = lines[101].split(',').map(String::from).collect();
    cells[1] = "10000".into();
    lines[101] = cells.join(",");
    std::fs::write(&t4, lines.join("\n") + "\n").unwrap();
    let (code, err) = calib(&[
        "train",
        "--data",
        &d("data"),
        "--source",
        "S",
        "--target",
        "T4",
        "--preset",
        "tiny",
        "--steps",
        "20,10,5",
        "--method",
        "pi-longnet-cnn",
        "--out",
        &d("run"),
    ]);
    assert_eq!(code, 0, "{err}");
    // The glitch is left out of the ranges (the engine bridges it like any refused reading):
    // the blob keeps its precision (p99 |float - int| was 0.17 against a bound of 0.01).
    let (code, err) = calib(&["export", "--run", &d("run"), "--out", &d("t4.blob")]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("isolated outlier readings left out of the ranges")
            && err.contains("within bounds"),
        "{err}"
    );
    // A blob that misses the bounds (95 % of its weights pruned without fine-tuning) is not
    // written, exit code 1, unless --allow-inexact.
    let pruned = |extra: &[&str]| {
        let mut args = vec![
            "export",
            "--run",
            &d("run"),
            "--out",
            &d("pruned.blob"),
            "--prune",
            "0.95",
            "--fine-tune",
            "0",
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>();
        args.extend(extra.iter().map(|e| e.to_string()));
        calib(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let (code, err) = pruned(&[]);
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("misses the accuracy bounds") && err.contains("--allow-inexact"),
        "{err}"
    );
    assert!(!dir.path().join("pruned.blob").exists());
    let (code, err) = pruned(&["--allow-inexact"]);
    assert_eq!(code, 0, "{err}");
    assert!(dir.path().join("pruned.blob").exists());
}

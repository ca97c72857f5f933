//! Every command exits the same way: 0 ok, 1 a check failed, 2 bad usage or input, 130
//! interrupted; `--json` prints one JSON document on stdout.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn calib(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_calib"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn simulate(dir: &Path) {
    let (code, _, err) = calib(&[
        "simulate",
        "--out",
        dir.to_str().unwrap(),
        "--source-hours",
        "3",
        "--target-hours",
        "2",
    ]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn usage_and_input_errors_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    // clap's own usage errors.
    assert_eq!(calib(&["train", "--no-such-flag"]).0, 2);
    assert_eq!(calib(&["no-such-command"]).0, 2);
    // A value clap accepts but the command refuses.
    let (code, _, err) = calib(&[
        "study",
        "--data",
        dir.path().to_str().unwrap(),
        "--out",
        dir.path().join("s").to_str().unwrap(),
        "--seeds",
        "0",
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--seeds"), "{err}");
    // --method lists the product's two choices; the study's baselines and ablations are named
    // in its text and still accepted.
    let (code, help, _) = calib(&["train", "--help"]);
    assert_eq!(code, 0);
    let values: Vec<&str> = help
        .lines()
        .skip_while(|l| !l.contains("--method <METHOD>"))
        .take_while(|l| !l.contains("[default: auto]"))
        .filter_map(|l| l.trim().strip_prefix("- "))
        .filter_map(|l| l.split(':').next())
        .collect();
    assert_eq!(values, ["auto", "pi-longnet-cnn"], "{help}");
    assert!(
        help.contains("no-physics") && help.contains("calib study"),
        "{help}"
    );
    let (_, _, err) = calib(&["train", "--method", "no-physics", "--steps", "0,0,0"]);
    assert!(!err.contains("invalid value"), "{err}");
    // --force only on the commands that write: not offered, and refused, on the others.
    for read_only in ["check", "inspect", "verify", "latency", "backends"] {
        let (_, help, _) = calib(&[read_only, "--help"]);
        assert!(!help.contains("--force"), "{read_only}: {help}");
    }
    for writes in [
        "simulate", "train", "evaluate", "predict", "export", "record", "demo",
    ] {
        let (_, help, _) = calib(&[writes, "--help"]);
        assert!(help.contains("--force"), "{writes}: {help}");
    }
    let (_, help, _) = calib(&["fleet", "plan", "--help"]);
    assert!(help.contains("--force"), "{help}");
    let (code, _, err) = calib(&["check", "x.csv", "--force"]);
    assert_eq!(code, 2);
    assert!(err.contains("unexpected argument '--force'"), "{err}");
    // A missing file.
    let (code, _, err) = calib(&["check", dir.path().join("none.csv").to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("none.csv"), "{err}");
    // A run of no steps would ship random weights: refused before anything is read.
    let run = dir.path().join("untrained");
    let (code, _, err) = calib(&[
        "train",
        "--data",
        dir.path().to_str().unwrap(),
        "--source",
        "S",
        "--target",
        "T4",
        "--steps",
        "0,0,0",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--steps 0,0,0 trains nothing"), "{err}");
    assert!(!run.exists());
}

#[test]
fn json_reports_are_one_document_on_stdout() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let (code, out, err) = calib(&[
        "simulate",
        "--out",
        data.to_str().unwrap(),
        "--source-hours",
        "3",
        "--target-hours",
        "2",
        "--json",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("simulate --json");
    assert_eq!(v["lines"].as_array().unwrap().len(), 6);
    let (code, out, err) = calib(&["--json", "check", data.join("T1.csv").to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("check --json");
    assert_eq!(v["rows"], 3600);
    assert_eq!(v["channels"].as_array().unwrap().len(), 6);
    // A failure is one JSON document too (the text stays on stderr), with its kind and code.
    let missing = dir.path().join("none.csv");
    let (code, out, err) = calib(&["--json", "check", missing.to_str().unwrap()]);
    assert_eq!(code, 2);
    assert!(err.contains("none.csv"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("an error as JSON");
    assert_eq!(v["error"]["exit_code"], 2);
    assert_eq!(v["error"]["kind"], "data");
    assert!(v["error"]["message"].as_str().unwrap().contains("none.csv"));
    let (code, out, _) = calib(&[
        "--json",
        "study",
        "--data",
        data.to_str().unwrap(),
        "--out",
        dir.path().join("s").to_str().unwrap(),
        "--seeds",
        "0",
    ]);
    assert_eq!(code, 2);
    let v: serde_json::Value = serde_json::from_str(&out).expect("a usage error as JSON");
    assert_eq!(v["error"]["kind"], "usage");
    // clap's own refusal too; --help stays text.
    let (code, out, err) = calib(&["--json", "train", "--no-such-flag"]);
    assert_eq!(code, 2);
    assert!(err.contains("--no-such-flag"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("clap's refusal as JSON");
    assert_eq!(v["error"]["kind"], "usage");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("--no-such-flag")
    );
    let (code, out, _) = calib(&["--json", "check", "--help"]);
    assert_eq!(code, 0);
    assert!(out.contains("Usage:"), "{out}");
}

#[test]
fn ctrl_c_exits_130_with_a_resumable_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    simulate(&data);
    let run = dir.path().join("run");
    let child = Command::new(env!("CARGO_BIN_EXE_calib"))
        .args([
            "train",
            "--data",
            data.to_str().unwrap(),
            "--source",
            "S",
            "--target",
            "T1",
            "--preset",
            "tiny",
            "--steps",
            "100000,1,1",
            "--out",
            run.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for training to start (its first stage line on stderr), then interrupt it as a
    // terminal would.
    let mut child = child;
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut text = String::new();
        for line in std::io::BufRead::lines(std::io::BufReader::new(stderr)).map_while(Result::ok) {
            if line.contains("stage 1/") {
                let _ = tx.send(());
            }
            text.push_str(&line);
            text.push('\n');
        }
        text
    });
    rx.recv_timeout(Duration::from_secs(120))
        .expect("training starts within 2 minutes");
    std::thread::sleep(Duration::from_millis(500));
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let status = child.wait().unwrap();
    let err = reader.join().unwrap();
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("calib train --resume"), "{err}");
    assert!(run.join("checkpoint").exists(), "{err}");
}

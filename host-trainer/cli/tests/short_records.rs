//! Few references and short records, as users bring them: cuts of the real UCI record (its
//! daily means, three weeks of hourly co-location) through the CLI with the defaults. They
//! must train (a model sized to the record), export a blob the integer engine runs within its
//! bounds, ship nothing worse on test than the best classical correction (within a few percent:
//! choosing among near-equal corrections on a hundred references is noisy), and give intervals
//! that cover near their nominal share.

mod common;
use common::{cli, uci};
use std::path::Path;

#[path = "../../../xtask/src/uci_cuts.rs"]
mod uci_cuts;

/// Most the shipped model's test RMSE may exceed the best classical correction's, as a ratio.
const MAX_SHORTFALL: f64 = 1.05;

/// Least measured coverage of the 90 % interval on these cuts' test parts.
const MIN_COVERAGE: f64 = 0.8;

/// Fewest valid hours a day of the daily cut needs.
const MIN_HOURS: usize = 18;

/// The columns of co.toml's and no2.toml's inputs after the time columns: PT08_S1_CO,
/// PT08_S4_NO2, T, RH, AH.
const INPUTS: [usize; 5] = [1, 8, 10, 11, 12];

/// The UCI file `name` as daily means (see [`uci_cuts::daily`]).
fn daily(name: &str) -> String {
    let text = std::fs::read_to_string(uci().join(name)).unwrap();
    uci_cuts::daily(&text, &INPUTS, MIN_HOURS)
}

/// `rows` data rows of the UCI file `name` from data row `start`.
fn window(name: &str, start: usize, rows: usize) -> String {
    let text = std::fs::read_to_string(uci().join(name)).unwrap();
    uci_cuts::rows(&text, start, rows)
}

/// The first `rows` data rows of the UCI file `name`.
fn head(name: &str, rows: usize) -> String {
    window(name, 0, rows)
}

/// The lowest test RMSE of the single classical corrections in an evaluation report.
fn best_classical(report: &serde_json::Value) -> f64 {
    report["baselines"]
        .as_object()
        .unwrap()
        .iter()
        // The single corrections: a blend or a stack of them is a choice, not one of them.
        .filter(|(name, _)| !host_trainer::select::COMBINED.contains(&name.as_str()))
        .map(|(_, b)| b["rmse"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min)
}

/// `calib train` `source` -> `target` with the UCI schema of `gas` and the defaults into `run`.
fn train(source: &Path, target: &Path, gas: &str, run: &Path) -> (bool, String, String) {
    let schema = uci().join(format!("{gas}.toml"));
    cli(&[
        "train",
        "--source",
        source.to_str().unwrap(),
        "--target",
        target.to_str().unwrap(),
        "--schema",
        schema.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
    ])
}

/// Trains `source` -> `target` with the defaults, evaluates, and returns the report.
fn train_and_evaluate(dir: &Path, source: &Path, target: &Path, gas: &str) -> serde_json::Value {
    let run = dir.join(format!("run-{gas}"));
    let (ok, stdout, stderr) = train(source, target, gas, &run);
    assert!(ok, "{gas}: {stderr}");
    assert!(
        stderr.contains("short record"),
        "{gas}: the model is sized to the record: {stderr}"
    );
    assert!(stdout.contains("ships: "), "{stdout}");
    // The blob of a model cut to the record exports, and the integer engine computes what the
    // run ships (a classical correction or the network on top of one) within its bounds.
    let blob = dir.join(format!("{gas}.blob"));
    common::export(&run, &blob);
    let (ok, stdout, stderr) = cli(&[
        "verify",
        "--run",
        run.to_str().unwrap(),
        "--blob",
        blob.to_str().unwrap(),
    ]);
    assert!(ok && stdout.contains("PASSED"), "{gas}: {stdout}{stderr}");
    let (ok, stdout, stderr) = cli(&["evaluate", "--run", run.to_str().unwrap(), "--json"]);
    assert!(ok, "{gas}: {stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON document");
    // The folds behind every candidate's score are in the report.
    let folds = report["candidates"][0]["cv"]["folds"].as_array().unwrap();
    assert!(folds.len() >= 2, "{gas}: {report}");
    let best = best_classical(&report);
    let shipped = report["rmse"].as_f64().unwrap();
    eprintln!(
        "{gas}: ships {} test RMSE {shipped:.4}, best classical {best:.4}, coverage {:.3}; {}",
        report["chosen"], report["interval"]["coverage"], report["reason"]
    );
    for c in report["candidates"].as_array().unwrap() {
        eprintln!(
            "  {:<24} cv {:>10.4} test {:>10.4}",
            c["name"].as_str().unwrap(),
            // null where no fold scores it (the network without a validation fold)
            c["validation_rmse"].as_f64().unwrap_or(f64::NAN),
            c["test_rmse"].as_f64().unwrap_or(f64::NAN)
        );
    }
    report
}

#[test]
fn short_cuts_of_the_real_record_train_and_ship_no_worse_than_a_line() {
    let dir = tempfile::tempdir().unwrap();
    let daily_source = dir.path().join("daily-source.csv");
    let daily_target = dir.path().join("daily-target.csv");
    std::fs::write(&daily_source, daily("source.csv")).unwrap();
    std::fs::write(&daily_target, daily("target.csv")).unwrap();
    let hourly_target = dir.path().join("three-weeks.csv");
    std::fs::write(&hourly_target, head("target.csv", 504)).unwrap();
    let cuts = [
        ("daily", daily_source.clone(), daily_target.clone()),
        ("hourly", uci().join("source.csv"), hourly_target.clone()),
    ];
    for (cut, source, target) in &cuts {
        for gas in ["co", "no2"] {
            let sub = dir.path().join(cut);
            std::fs::create_dir_all(&sub).unwrap();
            let r = train_and_evaluate(&sub, source, target, gas);
            let best = best_classical(&r);
            let shipped = r["rmse"].as_f64().unwrap();
            // Choosing among near-equal corrections on a hundred references is noisy: what
            // ships may trail the one best on test by a few percent, never by more.
            assert!(
                shipped <= MAX_SHORTFALL * best,
                "{cut} {gas}: ships {} at {shipped} against the best classical {best}",
                r["chosen"]
            );
            let coverage = r["interval"]["coverage"].as_f64().unwrap();
            assert!(
                coverage >= MIN_COVERAGE,
                "{cut} {gas}: 90 % interval covers {coverage}"
            );
        }
    }
}

#[test]
fn a_fifty_row_target_trains_and_evaluates_without_test_references() {
    // 50 hourly rows: 30 train, 5 validation, 15 test, none of the test rows referenced
    // (CO_GT is missing there); evaluate used to hang drawing empty axes, then fail reading
    // `null` back.
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("fifty.csv");
    std::fs::write(&target, head("target.csv", 50)).unwrap();
    let run = dir.path().join("run");
    let (ok, stdout, stderr) = train(&uci().join("source.csv"), &target, "co", &run);
    assert!(ok && stdout.contains("ships: "), "{stderr}");
    assert!(stderr.contains("5-sample window"), "{stderr}");
    let (ok, stdout, stderr) = cli(&["evaluate", "--run", run.to_str().unwrap(), "--json"]);
    assert!(ok, "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert!(report["rmse"].is_null() && report["interval"]["coverage"].is_null());
    assert!(stderr.contains("no referenced rows"), "{stderr}");
    // The run it read back is intact: evaluating again into another folder gives the same.
    let again = dir.path().join("again");
    let (ok, stdout2, _) = cli(&[
        "evaluate",
        "--run",
        run.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok && stdout2 == stdout);
    // The table says the test part has no figure instead of printing NaN.
    let table = dir.path().join("table");
    let (ok, stdout, _) = cli(&[
        "evaluate",
        "--run",
        run.to_str().unwrap(),
        "--out",
        table.to_str().unwrap(),
    ]);
    let row = stdout.lines().find(|l| l.contains("<- shipped"));
    assert!(
        ok && row.is_some_and(|l| l.contains("none") && !l.contains("NaN")),
        "{stdout}"
    );
}

/// RMSE of column `name` against `reference` on the rows of `candidates.csv` whose part is
/// `part`.
fn csv_rmse(csv: &str, name: &str, part: &str) -> f64 {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (p, r, c) = (col("part"), col("reference"), col(name));
    let errors: Vec<f64> = lines
        .map(|l| l.split(',').collect::<Vec<_>>())
        .filter(|cells| cells[p] == part)
        .map(|cells| cells[c].parse::<f64>().unwrap() - cells[r].parse::<f64>().unwrap())
        .collect();
    (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt()
}

#[test]
fn a_validation_part_without_references_trains_and_ships_a_classical_correction() {
    // Ten days of hourly target from row 2700: the CO analyser was down through the whole
    // validation part (rows 141..164 of the cut) and back for 11 test rows. This used to be
    // refused ("no referenced rows in the rows 141..164 part").
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("ten-days.csv");
    std::fs::write(&target, window("target.csv", 2700, 240)).unwrap();
    let run = dir.path().join("run");
    let (ok, stdout, stderr) = train(&uci().join("source.csv"), &target, "co", &run);
    assert!(ok && stdout.contains("ships: "), "{stderr}");
    // The network's row of the table says it has no score instead of printing NaN.
    let row = stdout
        .lines()
        .find(|l| l.trim_start().starts_with("neural "));
    assert!(
        row.is_some_and(|l| l.contains("no fold to score") && !l.contains("NaN")),
        "{stdout}"
    );
    let (ok, stdout, stderr) = cli(&["evaluate", "--run", run.to_str().unwrap(), "--json"]);
    assert!(ok, "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let chosen = report["chosen"].as_str().unwrap();
    // No validation fold is out of sample for the network: it cannot ship.
    assert!(!chosen.contains("neural"), "{report}");
    assert_eq!(report["referenced"]["validation"], 0, "{report}");
    // Every figure can be recomputed from the rows evaluate writes beside the report.
    let csv = std::fs::read_to_string(run.join("eval/candidates.csv")).unwrap();
    let shipped = report["rmse"].as_f64().unwrap();
    let again = csv_rmse(&csv, chosen, "test");
    assert!(
        (again - shipped).abs() <= 1e-6 * shipped,
        "{again} vs {shipped}"
    );
}

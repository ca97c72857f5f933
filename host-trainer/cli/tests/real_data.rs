//! The real-data example (`tests/data/air-quality-uci`, the UCI Air Quality record) end to end
//! through the CLI, as a user runs it: `check`, `train --method auto`, `evaluate`, `predict`.
//! The shipped model must not be worse on test than the best classical correction measured on
//! the same rows, references come as they come (sentinels, gaps, sparse), and `predict` gives
//! one row per input row whose values do not depend on how the file is cut into blocks.

mod common;
use common::{cli, uci};
use std::path::{Path, PathBuf};

use host_trainer::data::{self, LabelBudget, LabelPolicy, Schema, Split, SplitFractions};
use host_trainer::predict::{PredictOptions, predict_file};
use host_trainer::run::RunDir;

/// `calib train` from the `sources` to the UCI target with `schema` into `out`, plus
/// `extra` options.
fn train_cli(
    sources: &[&Path],
    schema: &Path,
    out: &Path,
    extra: &[&str],
) -> (bool, String, String) {
    let mut args = vec!["train".to_string()];
    for s in sources {
        args.extend(["--source".into(), s.display().to_string()]);
    }
    args.extend([
        "--target".into(),
        uci().join("target.csv").display().to_string(),
        "--schema".into(),
        schema.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ]);
    args.extend(extra.iter().map(|e| e.to_string()));
    cli(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// A few steps of `pi-longnet-cnn` at `tiny` on the UCI record's carbon monoxide, into
/// `dir/run`: a run for the tests of what is done with one, not of how well it learns.
fn tiny_co_run(dir: &Path) -> PathBuf {
    tiny_co_run_with(dir, &uci().join("co.toml"))
}

/// [`tiny_co_run`] read through `schema`.
fn tiny_co_run_with(dir: &Path, schema: &Path) -> PathBuf {
    let d = uci();
    let run = dir.join("run");
    let (ok, _, stderr) = train_cli(
        &[&d.join("source.csv")],
        schema,
        &run,
        &[
            "--preset",
            "tiny",
            "--steps",
            "5,3,3",
            "--method",
            "pi-longnet-cnn",
        ],
    );
    assert!(ok, "{stderr}");
    run
}

/// `calib predict` of `csv` with `run` into `out` (and `--schema` when given).
fn predict_cli(
    run: &Path,
    csv: &Path,
    schema: Option<&Path>,
    out: &Path,
) -> (bool, String, String) {
    let mut args = vec![
        "predict".to_string(),
        "--run".into(),
        run.display().to_string(),
        "--csv".into(),
        csv.display().to_string(),
        "--out".into(),
        out.display().to_string(),
    ];
    if let Some(s) = schema {
        args.extend(["--schema".into(), s.display().to_string()]);
    }
    cli(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// Every record of a CSV written with commas.
fn records(path: &Path) -> Vec<csv::StringRecord> {
    csv::Reader::from_path(path)
        .unwrap()
        .records()
        .map(Result::unwrap)
        .collect()
}

fn schema(gas: &str) -> Schema {
    Schema::from_file(&uci().join(format!("{gas}.toml"))).unwrap()
}

/// `(test RMSE of what the run ships, best classical test RMSE, its name, coverage)`.
fn report_of(eval: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(eval.join("report.json")).unwrap()).unwrap()
}

#[test]
fn check_reads_the_record_with_its_sentinels_gaps_and_two_time_columns() {
    let d = uci();
    let (ok, stdout, _) = cli(&[
        "check",
        d.join("target.csv").to_str().unwrap(),
        "--schema",
        d.join("co.toml").to_str().unwrap(),
    ]);
    assert!(ok, "{stdout}");
    assert!(stdout.contains("4938 rows, dt 3600 s"), "{stdout}");
    assert!(stdout.contains("rows left out: 237"), "{stdout}");
    assert!(
        stdout.contains("referenced rows: train 2318, validation 430, test 1451"),
        "{stdout}"
    );
}

#[test]
fn label_budgets_count_referenced_rows() {
    let t = data::read_series(&uci().join("target.csv"), &schema("co")).unwrap();
    let part = Split::chronological(t.len(), &SplitFractions::default()).train;
    let count = |b: LabelBudget| {
        data::label_mask(&t, part.clone(), b, LabelPolicy::RandomStratified, 0)
            .unwrap()
            .rows
            .len()
    };
    assert_eq!(count(LabelBudget::All), 2318);
    assert_eq!(count(LabelBudget::Fraction(0.08)), 185);
    assert_eq!(count(LabelBudget::Max(50)), 50);
    assert_eq!(count(LabelBudget::Max(100_000)), 2318);
    // Every chosen row has a reference.
    let m = data::label_mask(&t, part, 0.08, LabelPolicy::RandomStratified, 0).unwrap();
    assert!(m.rows.iter().all(|&r| t.reference[r].is_some()));
}

#[test]
fn semicolons_and_decimal_commas_read_like_the_original() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(d.join("source.csv")).unwrap();
    let european: String = text
        .lines()
        .map(|l| l.replace(',', ";").replace('.', ","))
        .collect::<Vec<_>>()
        .join("\n");
    let path = dir.path().join("eu.csv");
    std::fs::write(&path, european).unwrap();
    let mut eu = schema("co");
    eu.format.delimiter = ";".into();
    eu.format.decimal = ",".into();
    let a = data::read_series(&d.join("source.csv"), &schema("co")).unwrap();
    let mut b = data::read_series(&path, &eu).unwrap();
    b.source = a.source.clone();
    assert_eq!(a, b);
    // Read with the default separator, the one-field header says what to set.
    let err = data::read_series(&path, &schema("co"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("delimiter = \";\""), "{err}");
    // Without the sentinel, -200 is refused as data only if asked: here it is a number, and
    // an empty cell in an input is refused naming the row and the remedy.
    let mut strict = schema("co");
    strict.format.missing = vec!["-200".into()];
    let holed = text.replacen("13.6,48.9", "13.6,", 1);
    std::fs::write(&path, holed).unwrap();
    let err = data::read_series(&path, &strict).unwrap_err().to_string();
    assert!(err.contains("row 2") && err.contains("missing"), "{err}");
}

#[test]
fn the_uci_record_through_the_cli_ships_within_a_few_percent_of_the_best_classical_correction() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    for (gas, reference) in [("co", "CO_GT"), ("no2", "NO2_GT")] {
        let run = dir.path().join(format!("run-{gas}"));
        let schema_path = d.join(format!("{gas}.toml"));
        let (ok, stdout, stderr) = train_cli(
            &[&d.join("source.csv")],
            &schema_path,
            &run,
            &[
                "--label-fraction",
                "0.08",
                "--seed",
                "0",
                "--preset",
                "tiny",
            ],
        );
        assert!(ok, "{stderr}");
        assert!(stdout.contains("ships: "), "{stdout}");
        // The simulator's 8 % protocol on a real record says how many references it sets aside.
        assert!(
            stderr.contains("warning: the label budget (8 % of the referenced rows) keeps")
                && stderr.contains("--labels all"),
            "{stderr}"
        );
        let eval = run.join("eval");
        let (ok, stdout, stderr) = cli(&["evaluate", "--run", run.to_str().unwrap()]);
        assert!(ok, "{stderr}");
        assert!(stdout.contains("<- shipped"), "{stdout}");
        let r = report_of(&eval);
        // Evaluating again replaces evaluate's own outputs in the run's eval folder, and the
        // same report comes out.
        let (ok, stdout2, stderr) = cli(&["evaluate", "--run", run.to_str().unwrap()]);
        assert!(ok, "a second evaluate: {stderr}");
        assert_eq!(stdout2, stdout);
        assert_eq!(report_of(&eval), r);
        // --json prints the same report on stdout.
        let json_out = dir.path().join(format!("eval-json-{gas}"));
        let (ok, stdout, stderr) = cli(&[
            "evaluate",
            "--run",
            run.to_str().unwrap(),
            "--out",
            json_out.to_str().unwrap(),
            "--json",
        ]);
        assert!(ok, "{stderr}");
        let printed: serde_json::Value = serde_json::from_str(&stdout).expect("one JSON document");
        assert_eq!(printed, report_of(&json_out));
        assert_eq!(printed["chosen"], r["chosen"]);
        let names = [
            "uncorrected",
            "slope_bias",
            "mlr_labels",
            "mlr_selected",
            "source_mlr",
            "source_mlr_slope_bias",
            "pds",
        ];
        let best = names
            .iter()
            .map(|n| r["baselines"][n]["rmse"].as_f64().unwrap())
            .fold(f64::INFINITY, f64::min);
        let shipped = r["rmse"].as_f64().unwrap();
        // The best single correction on test is an oracle; what the folds cannot tell apart
        // ships as a mean, which may trail it by a few percent (CO: 3.4 %), never by more.
        assert!(
            shipped <= 1.05 * best,
            "{gas}: shipped {} {shipped} vs best classical {best}",
            r["chosen"]
        );
        if r["chosen"] == "classical_blend" {
            let reason = r["reason"].as_str().unwrap();
            assert!(
                reason.contains("cannot tell apart") && reason.contains(" + "),
                "{reason}"
            );
        }
        assert!(r["neural"]["rmse"].as_f64().unwrap().is_finite());
        assert_eq!(
            r["referenced"]["labels"],
            if gas == "co" { 185 } else { 173 }
        );
        let coverage = r["interval"]["coverage"].as_f64().unwrap();
        assert!(
            (0.75..=0.99).contains(&coverage),
            "{gas}: coverage {coverage}"
        );

        // predict: one row per input row, missing inputs have no value, and the test part
        // scores what evaluate scored.
        let out = dir.path().join(format!("{gas}.csv"));
        let (ok, _, stderr) = predict_cli(&run, &d.join("target.csv"), None, &out);
        assert!(ok, "{stderr}");
        let mut pred = csv::Reader::from_path(&out).unwrap();
        assert_eq!(
            pred.headers().unwrap().iter().collect::<Vec<_>>(),
            [
                "Date Time",
                "time",
                "value",
                "lower",
                "upper",
                "confidence",
                "alarms"
            ]
        );
        let rows: Vec<csv::StringRecord> = pred.records().map(Result::unwrap).collect();
        let mut input = csv::Reader::from_path(d.join("target.csv")).unwrap();
        let ref_col = input
            .headers()
            .unwrap()
            .iter()
            .position(|h| h == reference)
            .unwrap();
        let refs: Vec<String> = input
            .records()
            .map(|r| r.unwrap()[ref_col].to_string())
            .collect();
        assert_eq!(rows.len(), refs.len());
        let valued: Vec<usize> = (0..rows.len())
            .filter(|&i| !rows[i][2].is_empty())
            .collect();
        assert_eq!(rows.len() - valued.len(), 237);
        assert!(
            rows.iter()
                .all(|r| r[2].is_empty() == (&r[5] == "missing_input"))
        );
        let split = Split::chronological(valued.len(), &SplitFractions::default());
        let errors: Vec<f64> = valued[split.test]
            .iter()
            .filter(|&&i| refs[i] != "-200")
            .map(|&i| rows[i][2].parse::<f64>().unwrap() - refs[i].parse::<f64>().unwrap())
            .collect();
        let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        assert!(
            (rmse - shipped).abs() < 1e-4 * shipped,
            "{gas}: predict {rmse} vs evaluate {shipped}"
        );
        // An input far outside what the source saw is flagged with its channel's name.
        if gas == "co" {
            let text = std::fs::read_to_string(d.join("target.csv")).unwrap();
            let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
            let t_col = lines[0].split(',').position(|h| h == "T").unwrap();
            let mut cells: Vec<String> = lines[100].split(',').map(str::to_string).collect();
            cells[t_col] = "900".into();
            lines[100] = cells.join(",");
            let hot = dir.path().join("hot.csv");
            std::fs::write(&hot, lines.join("\n") + "\n").unwrap();
            let hot_out = dir.path().join("hot-pred.csv");
            let (ok, _, stderr) = predict_cli(&run, &hot, None, &hot_out);
            assert!(ok, "{stderr}");
            let hot_rows: Vec<csv::StringRecord> = records(&hot_out);
            assert!(
                hot_rows[99][6].split('|').any(|a| a == "out_of_range:T"),
                "{:?}",
                &hot_rows[99]
            );
            assert!(
                !hot_rows[98][6].contains("out_of_range"),
                "{:?}",
                &hot_rows[98]
            );
            // A European file (";" and decimal commas) comes out in its own format, with the
            // same values.
            let european: String = text
                .lines()
                .map(|l| l.replace(',', ";").replace('.', ",") + "\n")
                .collect();
            let eu = dir.path().join("eu.csv");
            std::fs::write(&eu, european).unwrap();
            let eu_schema = dir.path().join("eu.toml");
            let toml = std::fs::read_to_string(&schema_path).unwrap();
            std::fs::write(&eu_schema, toml + "delimiter = \";\"\ndecimal = \",\"\n").unwrap();
            let eu_out = dir.path().join("eu-pred.csv");
            let (ok, _, stderr) = predict_cli(&run, &eu, Some(&eu_schema), &eu_out);
            assert!(ok, "{stderr}");
            let eu_rows: Vec<csv::StringRecord> = csv::ReaderBuilder::new()
                .delimiter(b';')
                .from_path(&eu_out)
                .unwrap()
                .records()
                .map(Result::unwrap)
                .collect();
            assert_eq!(eu_rows.len(), rows.len());
            let first_valued = valued[0];
            assert!(
                eu_rows[first_valued][2].contains(','),
                "{:?}",
                &eu_rows[first_valued]
            );
            for (e, p) in eu_rows.iter().zip(&rows) {
                for col in 2..5 {
                    assert_eq!(e[col].replace(',', "."), p[col]);
                }
            }
            // Four unusable input cells do not stop predict: those rows have no value
            // (bad_input), every one is counted and named, the rest are corrected as before.
            let mut bad: Vec<String> = text.lines().map(str::to_string).collect();
            for (k, cell) in [(20, "abc"), (40, "n/a?"), (60, "inf"), (80, "12..5")] {
                let mut cells: Vec<String> = bad[k].split(',').map(str::to_string).collect();
                cells[t_col] = cell.into();
                bad[k] = cells.join(",");
            }
            let bad_csv = dir.path().join("bad.csv");
            std::fs::write(&bad_csv, bad.join("\n") + "\n").unwrap();
            let bad_out = dir.path().join("bad-pred.csv");
            let (ok, stdout, stderr) = cli(&[
                "--json",
                "predict",
                "--run",
                run.to_str().unwrap(),
                "--csv",
                bad_csv.to_str().unwrap(),
                "--out",
                bad_out.to_str().unwrap(),
            ]);
            assert!(ok, "{stderr}");
            let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
            assert_eq!(v["bad_inputs"], 4, "{v}");
            let named = v["first_bad_inputs"].as_array().unwrap();
            assert_eq!(named.len(), 4);
            assert!(named[0].as_str().unwrap().contains("row 21"), "{named:?}");
            assert!(stderr.contains("4 row(s) with an input cell"), "{stderr}");
            let bad_rows: Vec<csv::StringRecord> = records(&bad_out);
            assert_eq!(bad_rows.len(), rows.len());
            for k in [19, 39, 59, 79] {
                assert_eq!(&bad_rows[k][5], "bad_input", "{:?}", &bad_rows[k]);
                assert!(bad_rows[k][2].is_empty());
            }
            assert_eq!(bad_rows.last().unwrap()[2], rows.last().unwrap()[2]);
        }
        // verify sizes its injected steps in the sensor's own spread (about 230 units for the
        // CO sensor, where the simulator's absolute +0.6 went unseen), and the step detector
        // catches at least one size.
        let blob = dir.path().join(format!("{gas}.blob"));
        common::export(&run, &blob);
        let (_, stdout, stderr) = cli(&[
            "--json",
            "verify",
            "--run",
            run.to_str().unwrap(),
            "--blob",
            blob.to_str().unwrap(),
        ]);
        let v: serde_json::Value = serde_json::from_str(&stdout).expect(&stderr);
        let spread = v["spread"].as_f64().unwrap();
        assert!(spread > 10.0, "{gas}: spread {spread}");
        let sizes: Vec<&serde_json::Value> = std::iter::once(&v["injected"])
            .chain(v["sweep"].as_array().unwrap())
            .collect();
        for i in &sizes {
            let ratio = i["offset"].as_f64().unwrap() / i["offset_spreads"].as_f64().unwrap();
            assert!((ratio / spread - 1.0).abs() < 1e-5, "{gas}: {i}");
        }
        assert!(
            sizes.iter().any(|i| i["kinds"][4].as_u64().unwrap() > 0),
            "{gas}: no size caught by the step detector: {stdout}"
        );
        // --sweep scores every candidate, draws them, and writes the blob it would choose
        // anyway (the students kept from the export above).
        let swept = dir.path().join(format!("{gas}-sweep.blob"));
        let (ok, stdout, stderr) = cli(&[
            "--json",
            "export",
            "--run",
            run.to_str().unwrap(),
            "--out",
            swept.to_str().unwrap(),
            "--sweep",
        ]);
        assert!(ok, "{stderr}");
        let v: serde_json::Value = serde_json::from_str(&stdout).expect(&stderr);
        let candidates = v["compression"]["candidates"].as_array().unwrap();
        assert_eq!(candidates.len(), 3, "{v}");
        assert!(
            candidates
                .iter()
                .all(|c| c["test_ratio"].as_f64().is_some())
        );
        assert_eq!(
            std::fs::read(&swept).unwrap(),
            std::fs::read(&blob).unwrap()
        );
        let png = dir.path().join(format!("{gas}-sweep.sweep.png"));
        assert_eq!(v["figure"].as_str(), png.to_str());
        let bytes = std::fs::read(&png).unwrap();
        assert!(
            bytes.len() > 5_000 && bytes.starts_with(b"\x89PNG"),
            "{}",
            bytes.len()
        );
    }
}

#[test]
fn predict_does_not_depend_on_where_blocks_start() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut settings = host_trainer::train::TrainSettings::for_preset(
        host_trainer::model::Preset::Tiny,
        host_trainer::train::Method::PiLongnetCnn,
    );
    settings.steps = [20, 10, 5];
    settings.grid_align = vec![0.1];
    settings.grid_physics = vec![0.1];
    let req = host_trainer::pipeline::TrainRequest {
        source: d.join("source.csv"),
        target: d.join("target.csv"),
        schema: schema("co"),
        settings,
        out: run.clone(),
        preset_reason: None,
        more_sources: Vec::new(),
        force: false,
    };
    host_trainer::pipeline::run_training(Some(&req), None, None, &host_trainer::train::NoProgress)
        .unwrap();
    let loaded = host_trainer::pipeline::load_run(&RunDir(run)).unwrap();
    let write = |block_rows: usize, name: &str| {
        let out = dir.path().join(name);
        let options = PredictOptions {
            coverage: 0.9,
            block_rows,
            ..Default::default()
        };
        predict_file(
            &loaded,
            &d.join("target.csv"),
            &schema("co"),
            &out,
            &options,
            None,
            &|_| {},
        )
        .unwrap();
        std::fs::read_to_string(out).unwrap()
    };
    let whole = write(1 << 20, "whole.csv");
    // Blocks of 333 rows cut segments at many places, with and without gaps nearby.
    let blocks = write(333, "blocks.csv");
    // Same rows, times, confidences and alarms; values equal up to float summation order
    // (a chunk's shape changes how the matrix products accumulate).
    for (i, (a, b)) in whole.lines().zip(blocks.lines()).enumerate() {
        let (a, b): (Vec<&str>, Vec<&str>) = (a.split(',').collect(), b.split(',').collect());
        let same_text = [0, 1, 5, 6].iter().all(|&k| a[k] == b[k]);
        let close = (2..5).all(|k| match (a[k].parse::<f64>(), b[k].parse::<f64>()) {
            (Ok(x), Ok(y)) => (x - y).abs() <= 1e-5 * x.abs().max(1.0),
            _ => a[k] == b[k],
        });
        assert!(
            same_text && close,
            "line {}: whole file {a:?}, blocks of 333 {b:?}",
            i + 1
        );
    }
    assert_eq!(whole.lines().count(), blocks.lines().count());
    let bad = PredictOptions {
        coverage: 1.5,
        block_rows: 10,
        ..Default::default()
    };
    let err = predict_file(
        &loaded,
        &d.join("target.csv"),
        &schema("co"),
        &dir.path().join("x.csv"),
        &bad,
        None,
        &|_| {},
    )
    .unwrap_err();
    assert!(err.to_string().contains("coverage"), "{err}");
    assert!(!dir.path().join("x.csv").exists());
}

#[test]
fn one_sensor_alone_trains_without_a_source_and_keeps_every_reference() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let quick = ["--preset", "tiny", "--steps", "10,5,5"];
    let (ok, _, stderr) = train_cli(&[], &d.join("co.toml"), &run, &quick);
    assert!(ok, "{stderr}");
    assert!(stderr.contains("one sensor alone"), "{stderr}");
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).unwrap()).unwrap();
    let target = info["target"]["path"].as_str().unwrap();
    assert!(target.ends_with("target.csv"), "{target}");
    assert_eq!(info["source"]["path"].as_str().unwrap(), target);
    let (ok, stdout, stderr) = cli(&["evaluate", "--run", run.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    assert!(
        stdout.contains("train 2318 (2318 used as labels)"),
        "{stdout}"
    );
    // A label budget would not hold when the target's training part is the source.
    let (ok, _, stderr) = train_cli(
        &[],
        &d.join("co.toml"),
        &dir.path().join("budget"),
        &["--preset", "tiny", "--label-fraction", "0.08"],
    );
    assert!(!ok && stderr.contains("need --source"), "{stderr}");
}

#[test]
fn several_source_units_make_one_source_domain() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(d.join("source.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let (a, b) = (dir.path().join("unit-a.csv"), dir.path().join("unit-b.csv"));
    std::fs::write(&a, lines[..1000].join("\n")).unwrap();
    std::fs::write(&b, [&lines[..1], &lines[1000..]].concat().join("\n")).unwrap();
    let run = dir.path().join("run");
    let quick = ["--preset", "tiny", "--steps", "10,5,5"];
    let (ok, _, stderr) = train_cli(&[&a, &b], &d.join("co.toml"), &run, &quick);
    assert!(ok, "{stderr}");
    let info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("run.json")).unwrap()).unwrap();
    assert_eq!(info["more_sources"].as_array().unwrap().len(), 1);
    assert!(
        info["more_sources"][0]["path"]
            .as_str()
            .unwrap()
            .ends_with("unit-b.csv")
    );
    // A unit with other channels is refused naming both files.
    let odd = dir.path().join("odd.csv");
    std::fs::write(&odd, "time_s,raw,temp_body,reference\n0,1,20,1\n1,1,20,1\n").unwrap();
    let (ok, _, stderr) = train_cli(
        &[&a, &odd],
        &d.join("co.toml"),
        &dir.path().join("bad"),
        &quick,
    );
    assert!(!ok && stderr.contains("odd.csv"), "{stderr}");
}

#[test]
fn predict_refuses_other_channels_and_its_own_input_as_output() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_co_run(dir.path());
    // A schema with one auxiliary less: the run was trained on four channels.
    let schema = dir.path().join("three.toml");
    let text = std::fs::read_to_string(d.join("co.toml"))
        .unwrap()
        .replace("[\"RH\", \"AH\"]", "[\"RH\"]");
    std::fs::write(&schema, text).unwrap();
    let out = dir.path().join("out.csv");
    let (ok, _, stderr) = predict_cli(&run, &d.join("target.csv"), Some(&schema), &out);
    assert!(
        !ok && stderr.contains("trained on [PT08_S1_CO, T, RH, AH]"),
        "{stderr}"
    );
    assert!(!out.exists());
    // New data without a reference column is what predict is for.
    let bare = dir.path().join("bare.csv");
    let text = std::fs::read_to_string(d.join("target.csv")).unwrap();
    let bare_text: Vec<String> = text
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(2); // CO_GT
            f.join(",")
        })
        .collect();
    std::fs::write(&bare, bare_text.join("\n")).unwrap();
    let (ok, stdout, stderr) = predict_cli(&run, &bare, None, &out);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("5175 rows, 4938 with a value"), "{stdout}");
    // The input itself as --out is refused and left alone.
    let copy = dir.path().join("target.csv");
    std::fs::copy(d.join("target.csv"), &copy).unwrap();
    let before = std::fs::read(&copy).unwrap();
    let (ok, _, stderr) = predict_cli(&run, &copy, None, &copy);
    assert!(!ok && stderr.contains("is the input file"), "{stderr}");
    assert_eq!(std::fs::read(&copy).unwrap(), before);
}

/// Half the interval's width of each row of a `predict` output with a value.
fn half_widths(out: &Path) -> Vec<f64> {
    let mut r = csv::Reader::from_path(out).unwrap();
    r.records()
        .map(|rec| rec.unwrap())
        .filter(|rec| !rec[2].is_empty())
        .map(|rec| (rec[4].parse::<f64>().unwrap() - rec[3].parse::<f64>().unwrap()) / 2.0)
        .collect()
}

/// The `time` and `value` columns of a `predict` output (rows with a value only).
fn predicted_values(out: &Path) -> Vec<(String, f64)> {
    let mut r = csv::Reader::from_path(out).unwrap();
    r.records()
        .map(|rec| rec.unwrap())
        .filter(|rec| !rec[2].is_empty())
        .map(|rec| (rec[1].to_string(), rec[2].parse().unwrap()))
        .collect()
}

#[test]
fn predict_re_anchors_from_reference_points_like_the_device() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_co_run(dir.path());
    let plain_out = dir.path().join("plain.csv");
    let (ok, _, stderr) = predict_cli(&run, &d.join("target.csv"), None, &plain_out);
    assert!(ok, "{stderr}");
    let plain = predicted_values(&plain_out);
    let with_refs = |name: &str, refs: &str| {
        let path = dir.path().join(format!("{name}-refs.csv"));
        std::fs::write(&path, refs).unwrap();
        let out = dir.path().join(format!("{name}.csv"));
        let args = vec![
            "--json".to_string(),
            "predict".into(),
            "--run".into(),
            run.display().to_string(),
            "--csv".into(),
            d.join("target.csv").display().to_string(),
            "--out".into(),
            out.display().to_string(),
            "--references".into(),
            path.display().to_string(),
        ];
        let (ok, stdout, stderr) = cli(&args.iter().map(String::as_str).collect::<Vec<_>>());
        (ok, stdout, stderr, out)
    };
    // One point three interval half-widths off: the offset moves by that, less one point's
    // noise squared over it (sigma: the 90 % half-width / 1.645), from the next row on.
    let halves = half_widths(&plain_out);
    let k = 1000;
    let (t_k, v_k) = plain[k].clone();
    let shrunk = |o: f64, half: f64| o - (half / 1.6449).powi(2) / o;
    let off = 3.0 * halves[k];
    let moved = shrunk(off, halves[k]);
    let (ok, stdout, stderr, out) =
        with_refs("one", &format!("time,reference\n{t_k},{}\n", v_k + off));
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(summary["references_used"], 1);
    let (gain, offset) = (
        summary["recalibration"][0].as_f64().unwrap(),
        summary["recalibration"][1].as_f64().unwrap(),
    );
    assert_eq!(gain, 1.0);
    assert!((offset - moved).abs() < 1e-3, "{offset} vs {moved}");
    let anchored = predicted_values(&out);
    assert_eq!(anchored.len(), plain.len());
    for (i, ((_, a), (_, p))) in anchored.iter().zip(&plain).enumerate() {
        let expected = if i <= k { *p } else { p + moved };
        assert!((a - expected).abs() < 2e-3, "row {i}: {a} vs {expected}");
    }
    // One point within its noise leaves the calibration alone.
    let (ok, stdout, stderr, _) = with_refs(
        "calm",
        &format!("time,reference\n{t_k},{}\n", v_k + 0.3 * halves[k]),
    );
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(summary["recalibration"][1].as_f64().unwrap(), 0.0);
    // Two points: CO's whole range is about five of the interval's half-widths, fewer than
    // the 16 a gain needs (points closer than that fit it from their noise), so the gain stays
    // and the offset is the two points' mean error, shrunk.
    let j = (k + 1..plain.len())
        .find(|&j| (plain[j].1 - v_k).abs() > 0.5)
        .expect("a value far enough from row k's");
    let (t_j, v_j) = plain[j].clone();
    let second = off + 4.0 * halves[j];
    let refs = format!(
        "time,reference\n{t_k},{}\n{t_j},{}\n",
        v_k + off,
        v_j + second
    );
    let (ok, stdout, stderr, _) = with_refs("two", &refs);
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let r = &summary["recalibration"];
    let (gain, offset, width) = (
        r[0].as_f64().unwrap(),
        r[1].as_f64().unwrap(),
        r[2].as_f64().unwrap(),
    );
    assert_eq!(gain, 1.0);
    let expected = shrunk((off + second) / 2.0, halves[j]);
    assert!((offset - expected).abs() < 1e-3, "{offset} vs {expected}");
    // Both points fell outside their intervals: widened twice by 1/8 of the coverage.
    assert!((width - 1.1125 * 1.1125).abs() < 1e-3, "{width}");
    // A point no row was taken with is refused, naming the file; nothing is written.
    let (ok, _, stderr, out) = with_refs("late", "time,reference\n2030-01-01T00:00:00Z,1\n");
    assert!(
        !ok && stderr.contains("late-refs.csv") && stderr.contains("matches no row"),
        "{stderr}"
    );
    assert!(!out.exists());
    let (ok, _, stderr, _) = with_refs("bad", "when,value\n1,2\n");
    assert!(!ok && stderr.contains("time,reference"), "{stderr}");
}

/// The UCI target's CSV with its lines changed by `edit`, written as `name` in `dir`, and the
/// reader's refusal of it (the test fails if it reads).
fn edited_target(dir: &Path, name: &str, edit: impl FnOnce(&mut Vec<&str>)) -> (PathBuf, String) {
    let text = std::fs::read_to_string(uci().join("target.csv")).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    edit(&mut lines);
    let path = dir.join(name);
    std::fs::write(&path, lines.join("\n") + "\n").unwrap();
    let err = data::read_series(&path, &schema("co"))
        .unwrap_err()
        .to_string();
    (path, err)
}

#[test]
fn a_time_going_backwards_is_named_in_the_files_own_words() {
    let dir = tempfile::tempdir().unwrap();
    let (_, err) = edited_target(dir.path(), "swapped.csv", |lines| lines.swap(1, 2));
    // The times as the file writes them (date and clock), not epoch seconds.
    assert!(
        err.contains("time \"1/09/2004 0:00:00\" does not come after the previous row's \"1/09/2004 1:00:00\""),
        "{err}"
    );
    assert!(err.contains("row 3"), "{err}");
}

#[test]
fn predict_goes_on_past_a_time_fault_as_the_engine_does() {
    // A swapped pair of rows (the second goes back an hour) and a repeated row: `check`
    // refuses the file with both named, `predict` writes one row per input row, no value on
    // the two faulty ones (`bad_time`), and restarts its history after the one that went
    // back, as the engine restarts (that row's successor warms up again).
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_co_run(dir.path());
    let (path, err) = edited_target(dir.path(), "faults.csv", |lines| {
        lines.swap(100, 101);
        lines.insert(300, lines[299]);
    });
    assert!(
        err.contains("2 unusable rows") && err.contains("row 102,") && err.contains("row 301,"),
        "{err}"
    );
    let out = dir.path().join("out.csv");
    let (ok, _, stderr) = predict_cli(&run, &path, None, &out);
    assert!(ok, "{stderr}");
    assert!(
        stderr.contains("2 row(s)") && stderr.contains("bad_time"),
        "{stderr}"
    );
    let rows = records(&out);
    let lines = std::fs::read_to_string(&path).unwrap().lines().count();
    assert_eq!(rows.len(), lines - 1);
    let at = |file_row: usize| &rows[file_row - 2];
    for faulty in [102, 301] {
        assert_eq!(
            (&at(faulty)[2], &at(faulty)[5]),
            ("", "bad_time"),
            "{:?}",
            at(faulty)
        );
    }
    assert_eq!(&at(103)[5], "warming_up", "{:?}", at(103));
    // The repeated time does not restart: the row after it is valued as before.
    let plain = dir.path().join("plain.csv");
    let (ok, _, stderr) = predict_cli(&run, &d.join("target.csv"), None, &plain);
    assert!(ok, "{stderr}");
    let clean = records(&plain);
    assert_eq!(
        &at(302)[2],
        &clean[299][2],
        "{:?} vs {:?}",
        at(302),
        clean[299]
    );
}

#[test]
fn bad_cells_say_what_to_write_in_the_schema() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(d.join("target.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let header: Vec<&str> = lines[0].split(',').collect();
    let t_col = header.iter().position(|h| *h == "T").unwrap();
    let with = |k: usize, line: String| {
        let mut v: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
        v[k] = line;
        let path = dir.path().join(format!("bad-{k}.csv"));
        std::fs::write(&path, v.join("\n") + "\n").unwrap();
        data::read_series(&path, &schema("co"))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_else(|| "read without error".into())
    };
    // A decimal comma in a file read with the decimal point.
    let mut cells: Vec<String> = lines[5].split(',').map(str::to_string).collect();
    cells[t_col] = "\"20,8\"".into();
    let err = with(5, cells.join(","));
    assert!(
        err.contains("\"20,8\" is not a number") && err.contains("decimal = \",\""),
        "{err}"
    );
    // An empty time ("" is a missing-value sentinel here, but a time is never optional).
    let err = with(7, lines[7].replacen("1/09/2004", "", 1));
    assert!(
        err.contains("the time is empty") && err.contains("row 8"),
        "{err}"
    );
    // A whitespace-only line.
    let err = with(9, "   ".into());
    assert!(
        err.contains("fields where the header has 15") && err.contains("blank"),
        "{err}"
    );
}

#[test]
fn a_quantity_in_the_schema_reaches_the_report_the_header_and_clamps_host_and_engine() {
    // The CO schema with a unit and a lower limit (2 mg/m3 here, about the median, so that a
    // few-step run has values below it to clamp; a concentration's would be 0).
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let toml = std::fs::read_to_string(d.join("co.toml")).unwrap()
        + "\n[quantity]\nunit = \"mg/m3\"\nlower_limit = 2.0\n";
    let schema = dir.path().join("co-q.toml");
    std::fs::write(&schema, toml).unwrap();
    let run = tiny_co_run_with(dir.path(), &schema);
    let eval = dir.path().join("eval");
    let run_s = run.display().to_string();
    let (ok, _, stderr) = cli(&[
        "evaluate",
        "--run",
        &run_s,
        "--out",
        &eval.display().to_string(),
    ]);
    assert!(ok, "{stderr}");
    assert_eq!(report_of(&eval)["unit"], "mg/m3");
    // predict: no value below the limit, the clamped ones flagged and counted.
    let out = dir.path().join("pred.csv");
    let args = ["--json", "predict", "--run", &run_s, "--csv"];
    let target = d.join("target.csv").display().to_string();
    let out_s = out.display().to_string();
    let (ok, stdout, stderr) = cli(&[&args[..], &[&target, "--out", &out_s]].concat());
    assert!(ok, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let clamped = summary["clamped"].as_u64().unwrap();
    assert!(clamped > 0, "{summary}");
    let rows = records(&out);
    let flagged = rows
        .iter()
        .filter(|r| r[6].contains("clamped:lower_limit"))
        .count();
    assert_eq!(flagged as u64, clamped);
    for r in rows.iter().filter(|r| !r[2].is_empty()) {
        for col in 2..5 {
            assert!(r[col].parse::<f64>().unwrap() >= 2.0, "{r:?}");
        }
    }
    // The blob carries the limit: the engine's outputs never go below it, and model.h says
    // the unit and the limit.
    let blob = dir.path().join("co.blob");
    let header = dir.path().join("model.h");
    let blob_s = blob.display().to_string();
    let (ok, _, stderr) = cli(&[
        "export",
        "--run",
        &run_s,
        "--out",
        &blob_s,
        "--c-array",
        &header.display().to_string(),
    ]);
    assert!(ok, "{stderr}");
    let h = std::fs::read_to_string(&header).unwrap();
    assert!(h.contains("#define CALIB_MODEL_UNIT \"mg/m3\""), "{h}");
    assert!(
        h.contains("#define CALIB_MODEL_VALUE_MIN 2.000000e0f"),
        "{h}"
    );
    let rec = dir.path().join("rec");
    let (ok, _, stderr) = cli(&[
        "record",
        "--run",
        &run_s,
        "--blob",
        &blob_s,
        "--out",
        &rec.display().to_string(),
    ]);
    assert!(ok, "{stderr}");
    let expected = std::fs::read_to_string(rec.join("expected.txt")).unwrap();
    let values: Vec<i64> = expected
        .lines()
        .filter(|l| l.starts_with("o "))
        .map(|l| l.split(' ').nth(2).unwrap().parse().unwrap())
        .collect();
    assert!(values.len() > 100);
    assert!(
        values.iter().all(|&v| v >= 131_072),
        "a value below the limit"
    );
    assert!(
        values.contains(&131_072),
        "nothing was clamped: the test says nothing"
    );
}

#[test]
fn predict_keep_columns_appends_the_inputs_and_the_reference_as_written() {
    let d = uci();
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_co_run(dir.path());
    let out = dir.path().join("kept.csv");
    let run_s = run.display().to_string();
    let target = d.join("target.csv");
    let target_s = target.display().to_string();
    let out_s = out.display().to_string();
    let (ok, _, stderr) = cli(&[
        "predict",
        "--run",
        &run_s,
        "--csv",
        &target_s,
        "--out",
        &out_s,
        "--keep-columns",
    ]);
    assert!(ok, "{stderr}");
    let mut r = csv::Reader::from_path(&out).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    assert_eq!(
        header[7..],
        ["PT08_S1_CO", "T", "RH", "AH", "CO_GT"].map(String::from)
    );
    let input: Vec<csv::StringRecord> = records(&target);
    let output: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(input.len(), output.len());
    // Every row keeps its cells exactly as written: a missing reading or reference (-200)
    // included, where the row has no value.
    let mut missing = 0;
    for (i, o) in input.iter().zip(&output) {
        let kept: Vec<&str> = o.iter().skip(7).collect();
        assert_eq!(
            kept,
            [&i[3], &i[12], &i[13], &i[14], &i[2]],
            "{o:?} vs {i:?}"
        );
        missing += usize::from(o[2].is_empty() && &i[3] == "-200");
    }
    assert!(
        missing > 0,
        "some rows without a reading keep their sentinel"
    );
    // Without the option the output keeps its seven columns.
    let plain = dir.path().join("plain.csv");
    let (ok, _, stderr) = predict_cli(&run, &target, None, &plain);
    assert!(ok, "{stderr}");
    assert_eq!(records(&plain)[0].len(), 7);
}

//! Every bad input is refused with a typed error that names the file, the row (1-based line
//! number, header = 1) and the column; the CLI prints it and exits non-zero.

use std::path::{Path, PathBuf};
use std::process::Command;

use host_trainer::data::{DataError, LabelPolicy, Schema, label_mask, read_series};

const HEADER: &str =
    "time_s,raw,temp_body,load_cmd,line_speed,vibration,temp_ambient,reference,regime";

fn row(t: &str, raw: &str) -> String {
    format!("{t},{raw},25.0,0.3,50.0,0.7,22.0,3.8,steady_low_load")
}

fn file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A simulator-format file whose third data row (file row 4) has `raw = cell`.
fn with_bad_raw(dir: &Path, cell: &str) -> PathBuf {
    let text = [
        HEADER.to_string(),
        row("0", "3.1"),
        row("2", "3.2"),
        row("4", cell),
        row("6", "3.3"),
    ]
    .join("\n");
    file(dir, "bad.csv", &text)
}

fn read_sim(path: &Path) -> Result<host_trainer::data::Series, DataError> {
    read_series(path, &Schema::simulator())
}

#[test]
fn non_numeric_and_non_finite_cells_name_row_and_column() {
    let dir = tempfile::tempdir().unwrap();
    match read_sim(&with_bad_raw(dir.path(), "n/a")) {
        Err(DataError::NotNumeric {
            row,
            column,
            value,
            path,
        }) => {
            assert_eq!((row, column.as_str(), value.as_str()), (4, "raw", "n/a"));
            assert!(path.ends_with("bad.csv"));
        }
        other => panic!("expected NotNumeric, got {other:?}"),
    }
    for cell in ["NaN", "inf", "-inf", "1e999"] {
        match read_sim(&with_bad_raw(dir.path(), cell)) {
            Err(DataError::NotFinite { row: 4, column, .. }) => assert_eq!(column, "raw"),
            other => panic!("{cell}: expected NotFinite, got {other:?}"),
        }
    }
    match read_sim(&with_bad_raw(dir.path(), "")) {
        Err(DataError::EmptyCell { row: 4, column, .. }) => assert_eq!(column, "raw"),
        other => panic!("expected EmptyCell, got {other:?}"),
    }
}

#[test]
fn missing_column_is_named_with_its_role() {
    let dir = tempfile::tempdir().unwrap();
    let text = "time_s,raw,temp_body,load_cmd,line_speed,temp_ambient,reference,regime\n0,3,25,0.3,50,22,3.8,cyclic\n";
    match read_sim(&file(dir.path(), "m.csv", text)) {
        Err(DataError::MissingColumn {
            column,
            role,
            present,
            ..
        }) => {
            assert_eq!(column, "vibration");
            assert_eq!(role, "auxiliary[2]");
            assert!(present.contains("line_speed"));
        }
        other => panic!("expected MissingColumn, got {other:?}"),
    }
}

#[test]
fn a_repeated_column_name_is_refused_not_read_as_its_first_copy() {
    let dir = tempfile::tempdir().unwrap();
    let text = format!("{HEADER},raw\n{},9\n", row("0", "3"));
    let err = read_sim(&file(dir.path(), "dup.csv", &text)).unwrap_err();
    assert!(
        matches!(&err, DataError::DuplicateColumn { column, .. } if column == "raw"),
        "{err:?}"
    );
    assert!(err.to_string().contains("appears more than once"), "{err}");
}

#[test]
fn schema_naming_an_absent_column_is_refused_before_reading_rows() {
    let dir = tempfile::tempdir().unwrap();
    let csv = file(
        dir.path(),
        "u.csv",
        "timestamp,volts,body,ref\n0,1,2,3\n1,1,2,oops\n",
    );
    let schema = Schema::from_toml_str(
        "[columns]\ntime = \"timestamp\"\nprincipal = \"volts\"\ntemperature = \"body\"\nreference = \"ref\"\nregime = \"mode\"\n",
        Path::new("schema.toml"),
    )
    .unwrap();
    match read_series(&csv, &schema) {
        Err(DataError::MissingColumn { column, role, .. }) => {
            assert_eq!((column.as_str(), role.as_str()), ("mode", "regime"))
        }
        other => panic!("expected MissingColumn, got {other:?}"),
    }
}

#[test]
fn time_that_does_not_increase_names_the_row() {
    let dir = tempfile::tempdir().unwrap();
    for t in ["2", "1"] {
        let text = [
            HEADER.to_string(),
            row("0", "3"),
            row("2", "3"),
            row(t, "3"),
        ]
        .join("\n");
        match read_sim(&file(dir.path(), "t.csv", &text)) {
            Err(DataError::TimeNotIncreasing {
                row,
                column,
                previous,
                value,
                ..
            }) => {
                assert_eq!(
                    (row, column.as_str(), previous.as_str()),
                    (4, "time_s", "2")
                );
                assert_eq!(value, t);
            }
            other => panic!("expected TimeNotIncreasing, got {other:?}"),
        }
    }
}

#[test]
fn bad_and_mixed_time_forms_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let text = [HEADER.to_string(), row("0", "3"), row("tomorrow", "3")].join("\n");
    assert!(matches!(
        read_sim(&file(dir.path(), "a.csv", &text)),
        Err(DataError::BadTime { row: 3, .. })
    ));
    let text = [
        HEADER.to_string(),
        row("2025-01-01T00:00:00", "3"),
        row("60", "3"),
    ]
    .join("\n");
    match read_sim(&file(dir.path(), "b.csv", &text)) {
        Err(DataError::BadTime {
            row: 3, expected, ..
        }) => assert!(expected.contains("ISO 8601")),
        other => panic!("expected BadTime, got {other:?}"),
    }
}

#[test]
fn empty_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    for text in ["", "\n", HEADER] {
        assert!(
            matches!(
                read_sim(&file(dir.path(), "e.csv", text)),
                Err(DataError::Empty { .. })
            ),
            "{text:?}"
        );
    }
    assert!(matches!(
        read_sim(&dir.path().join("absent.csv")),
        Err(DataError::Io { .. })
    ));
    // One row: no sampling interval (it used to read as "every 0 s").
    let one = format!("{HEADER}\n{}\n", row("0", "3"));
    let err = read_sim(&file(dir.path(), "one.csv", &one)).unwrap_err();
    assert!(matches!(err, DataError::OneRow { .. }), "{err:?}");
    assert!(err.to_string().contains("at least two rows"), "{err}");
}

#[test]
fn ragged_rows_are_malformed_csv_with_their_row() {
    let dir = tempfile::tempdir().unwrap();
    let text = format!("{HEADER}\n{}\n{},extra\n", row("0", "3"), row("2", "3"));
    match read_sim(&file(dir.path(), "r.csv", &text)) {
        Err(DataError::Csv { row, .. }) => assert_eq!(row, 3),
        other => panic!("expected Csv, got {other:?}"),
    }
}

/// A user's file: ISO datetimes each minute, no regime column, sparse references.
fn user_file(dir: &Path) -> PathBuf {
    let mut text = String::from("timestamp,volts,body,load,humidity,ref\n");
    for i in 0..120 {
        let reference = if i % 10 == 0 {
            format!("{:.3}", 3.0 + 0.01 * f64::from(i))
        } else {
            String::new()
        };
        text.push_str(&format!(
            "2025-03-01T{:02}:{:02}:00,{:.3},{:.2},{:.2},0.4,{reference}\n",
            8 + i / 60,
            i % 60,
            2.9 + 0.01 * f64::from(i),
            30.0 + 0.05 * f64::from(i),
            0.2 + 0.001 * f64::from(i)
        ));
    }
    file(dir, "user.csv", &text)
}

fn user_schema() -> Schema {
    Schema::from_toml_str(
        "[columns]\ntime = \"timestamp\"\nprincipal = \"volts\"\ntemperature = \"body\"\nauxiliary = [\"load\", \"humidity\"]\nreference = \"ref\"\n",
        Path::new("schema.toml"),
    )
    .unwrap()
}

#[test]
fn a_users_file_reads_with_its_schema() {
    let dir = tempfile::tempdir().unwrap();
    let s = read_series(&user_file(dir.path()), &user_schema()).unwrap();
    assert_eq!(s.len(), 120);
    assert_eq!(s.dt_s, 60.0);
    assert_eq!(s.channel_names, ["volts", "body", "load", "humidity"]);
    assert_eq!(s.reference.iter().filter(|r| r.is_some()).count(), 12);
    assert!(s.strata_derived);
    assert_eq!(s.segments, vec![0..120]);
}

#[test]
fn label_fraction_outside_zero_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let s = read_series(&user_file(dir.path()), &user_schema()).unwrap();
    for f in [0.0, -0.1, 1.5, f64::NAN] {
        match label_mask(&s, 0..100, f, LabelPolicy::RandomStratified, 0) {
            Err(DataError::LabelFraction { value }) => assert!(value.is_nan() || value == f),
            other => panic!("{f}: expected LabelFraction, got {other:?}"),
        }
    }
    // A fraction counts the referenced rows (10 of these 100), not every row: real targets
    // have references on some rows only.
    let count = |b: host_trainer::data::LabelBudget| {
        label_mask(&s, 0..100, b, LabelPolicy::RandomStratified, 0)
            .unwrap()
            .rows
            .len()
    };
    assert_eq!(count(1.0.into()), 10);
    assert_eq!(count(0.1.into()), 1);
    assert_eq!(count(host_trainer::data::LabelBudget::All), 10);
    assert_eq!(count(host_trainer::data::LabelBudget::Max(3)), 3);
    // Rows 1..10 have no reference at all.
    assert!(matches!(
        label_mask(&s, 1..10, 0.5, LabelPolicy::RandomStratified, 0),
        Err(DataError::NoLabels { .. })
    ));
}

#[test]
fn policy_needing_an_absent_regime_says_which() {
    let dir = tempfile::tempdir().unwrap();
    let text = "t,p,T,y,mode\n0,1,20,1,A\n1,1,20,1,B\n2,1,20,1,A\n3,1,20,1,B\n";
    let schema = Schema::from_toml_str(
        "[columns]\ntime = \"t\"\nprincipal = \"p\"\ntemperature = \"T\"\nreference = \"y\"\nregime = \"mode\"\n",
        Path::new("s.toml"),
    )
    .unwrap();
    let s = read_series(&file(dir.path(), "m.csv", text), &schema).unwrap();
    match label_mask(&s, 0..4, 0.5, LabelPolicy::SteadyOnly, 0) {
        Err(DataError::MissingStratum {
            stratum, present, ..
        }) => {
            assert_eq!(stratum, "steady_low_load");
            assert_eq!(present, "A, B");
        }
        other => panic!("expected MissingStratum, got {other:?}"),
    }
    assert_eq!(
        label_mask(&s, 0..4, 0.5, LabelPolicy::RandomStratified, 0)
            .unwrap()
            .per_stratum,
        vec![1, 1]
    );
}

#[test]
fn every_unusable_row_is_counted_and_the_first_few_named_in_one_refusal() {
    // Twelve bad rows of three kinds: text in a reading, a time that does not increase, an
    // empty time. One refusal counts them all and names the first ten, in file order.
    let dir = tempfile::tempdir().unwrap();
    let mut lines = vec![HEADER.to_string()];
    for i in 0..40 {
        let t = (2 * i).to_string();
        lines.push(match i {
            3 | 9 | 12 | 15 | 18 | 21 | 24 | 27 | 30 => row(&t, "n/a"),
            33 => row("10", "3.0"),
            36 | 39 => row("", "3.0"),
            _ => row(&t, "3.0"),
        });
    }
    let path = file(dir.path(), "many.csv", &lines.join("\n"));
    match read_sim(&path) {
        Err(DataError::ManyBadRows { count, first, .. }) => {
            assert_eq!(count, 12);
            assert_eq!(first.len(), 10);
            assert!(
                matches!(first[0], DataError::NotNumeric { row: 5, .. }),
                "{first:?}"
            );
            assert!(matches!(
                first[9],
                DataError::TimeNotIncreasing { row: 35, .. }
            ));
        }
        other => panic!("expected ManyBadRows, got {other:?}"),
    }
    // One bad row is refused as itself.
    assert!(matches!(
        read_sim(&with_bad_raw(dir.path(), "n/a")),
        Err(DataError::NotNumeric { row: 4, .. })
    ));
    // check and train say the same, in one pass, exit 2.
    let (ok, _, err) = cli(&["check", path.to_str().unwrap()]);
    assert!(
        !ok && err.contains("12 unusable rows") && err.contains("the first 10"),
        "{err}"
    );
    assert!(err.contains("row 5,") && err.contains("row 35,") && !err.contains("row 38,"));
    let (ok, _, err) = cli(&[
        "train",
        "--source",
        path.to_str().unwrap(),
        "--target",
        path.to_str().unwrap(),
        "--out",
        dir.path().join("run").to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("12 unusable rows"), "{err}");
}

fn cli(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_calib"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn cli_reports_bad_data_and_exits_non_zero() {
    let dir = tempfile::tempdir().unwrap();
    let bad = with_bad_raw(dir.path(), "n/a");
    let (ok, _, err) = cli(&["check", bad.to_str().unwrap()]);
    assert!(!ok);
    assert!(
        err.contains("row 4") && err.contains("\"raw\"") && err.contains("n/a"),
        "{err}"
    );

    let user = user_file(dir.path());
    let schema = file(
        dir.path(),
        "schema.toml",
        "[columns]\ntime = \"timestamp\"\nprincipal = \"volts\"\ntemperature = \"body\"\nauxiliary = [\"load\", \"humidity\"]\nreference = \"ref\"\n",
    );
    let (ok, out, err) = cli(&[
        "check",
        user.to_str().unwrap(),
        "--schema",
        schema.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(out.contains("120 rows") && out.contains("derived"), "{out}");

    let lines = file(dir.path(), "lines.toml", "seed = 1\n");
    let out_dir = dir.path().join("sim");
    let (ok, _, err) = cli(&[
        "simulate",
        "--out",
        out_dir.to_str().unwrap(),
        "--lines",
        lines.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("lines.toml"), "{err}");
    assert!(
        !out_dir.exists(),
        "a refused run must not create its output folder"
    );
}

#[test]
fn cli_simulate_writes_every_line_and_the_parameters() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("sim");
    let (ok, out, err) = cli(&[
        "simulate",
        "--out",
        out_dir.to_str().unwrap(),
        "--seed",
        "3",
        "--source-hours",
        "1",
        "--target-hours",
        "0.5",
    ]);
    assert!(ok, "{err}");
    assert!(out.contains("T4"), "{out}");
    let mut names: Vec<String> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            ".calib-manifest.json",
            "S.csv",
            "T1.csv",
            "T2.csv",
            "T3.csv",
            "T4.csv",
            "T5.csv",
            "lines.toml"
        ]
    );
    let written = std::fs::read_to_string(out_dir.join("lines.toml")).unwrap();
    assert!(
        written.contains("seed = 3") && written.contains("target_hours = 0.5"),
        "{written}"
    );
    let t1 = std::fs::read_to_string(out_dir.join("T1.csv")).unwrap();
    assert_eq!(t1.lines().next(), Some(HEADER));
    assert_eq!(t1.lines().count(), 1 + 900);
    // A line too short for the regime schedule is refused, naming the line.
    let (ok, _, err) = cli(&[
        "simulate",
        "--out",
        out_dir.to_str().unwrap(),
        "--target-hours",
        "0.01",
    ]);
    assert!(
        !ok && err.contains("line T1") && err.contains("raise its hours"),
        "{err}"
    );
}

#[test]
fn outputs_never_replace_a_users_file() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let sim = d.join("sim");
    let simulate = |extra: &[&str]| {
        let mut args = vec!["simulate", "--out", sim.to_str().unwrap()];
        args.extend(["--source-hours", "3", "--target-hours", "2"]);
        args.extend(extra);
        cli(&args)
    };
    let (ok, _, err) = simulate(&[]);
    assert!(ok, "{err}");
    // Again into the same folder: refused without --force; with it, only simulate's files are
    // replaced and a user's file beside them stays.
    let (ok, _, err) = simulate(&[]);
    assert!(
        !ok && err.contains("is not empty") && err.contains("--force"),
        "{err}"
    );
    std::fs::write(sim.join("notes.txt"), "keep").unwrap();
    let (ok, _, err) = simulate(&["--force"]);
    assert!(ok, "{err}");
    assert_eq!(
        std::fs::read_to_string(sim.join("notes.txt")).unwrap(),
        "keep"
    );

    // train --out a folder holding a user's checkpoint/notes.txt: refused, and even with
    // --force (the checkpoint folder is not a train's), the note kept.
    let x = d.join("x");
    std::fs::create_dir_all(x.join("checkpoint")).unwrap();
    std::fs::write(x.join("checkpoint/notes.txt"), "keep").unwrap();
    let train = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "train".to_string(),
            "--data".into(),
            s(&sim),
            "--source".into(),
            "S".into(),
            "--target".into(),
            "T4".into(),
            "--preset".into(),
            "tiny".into(),
            "--steps".into(),
            "2,1,1".into(),
            "--out".into(),
            s(out),
        ];
        args.extend(extra.iter().map(|e| e.to_string()));
        cli(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let (ok, _, err) = train(&x, &[]);
    assert!(!ok && err.contains("is not empty"), "{err}");
    let (ok, _, err) = train(&x, &["--force"]);
    assert!(
        !ok && err.contains("checkpoint") && err.contains("not written by calib train"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_to_string(x.join("checkpoint/notes.txt")).unwrap(),
        "keep"
    );

    // A run trained into a new folder; export may not replace its model, nor a CSV.
    let run = d.join("run");
    let (ok, _, err) = train(&run, &[]);
    assert!(ok, "{err}");
    let model = std::fs::read(run.join("model.bpk")).unwrap();
    let export = |out: &Path, extra: &[&str]| {
        let mut args = vec![
            "export".to_string(),
            "--run".into(),
            s(&run),
            "--out".into(),
            s(out),
        ];
        args.extend(extra.iter().map(|e| e.to_string()));
        cli(&args.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let (ok, _, err) = export(&run.join("model.bpk"), &["--force"]);
    assert!(!ok && err.contains("but by calib train"), "{err}");
    assert_eq!(std::fs::read(run.join("model.bpk")).unwrap(), model);
    let csv = sim.join("T4.csv");
    let before = std::fs::read(&csv).unwrap();
    let (ok, _, err) = export(&csv, &[]);
    assert!(!ok && err.contains("exists"), "{err}");
    let (ok, _, err) = export(&csv, &["--force"]);
    assert!(!ok && err.contains("not written by calib export"), "{err}");
    assert_eq!(std::fs::read(&csv).unwrap(), before);
    // A blob export wrote may be replaced with --force, and only then.
    let blob = d.join("t4.blob");
    assert!(export(&blob, &[]).0);
    assert!(!export(&blob, &[]).0);
    assert!(export(&blob, &["--force"]).0);
    // A run finished in a folder: training into it again needs --force, and then replaces
    // only the run's own files.
    let (ok, _, err) = train(&run, &[]);
    assert!(!ok && err.contains("--resume"), "{err}");
    std::fs::write(run.join("mine.txt"), "keep").unwrap();
    let (ok, _, err) = train(&run, &["--force"]);
    assert!(ok, "{err}");
    assert_eq!(
        std::fs::read_to_string(run.join("mine.txt")).unwrap(),
        "keep"
    );
}

#[test]
fn more_channels_than_the_edge_engines_hold_are_refused_at_train_and_flagged_at_check() {
    let dir = tempfile::tempdir().unwrap();
    let aux: Vec<String> = (1..=7).map(|i| format!("a{i}")).collect();
    let header = format!("t,p,temp,{},ref", aux.join(","));
    let rows: Vec<String> = (0..20)
        .map(|i| format!("{i},{}.5,20,{},1", i % 3, ["0.1"; 7].join(",")))
        .collect();
    let csv = file(
        dir.path(),
        "wide.csv",
        &format!("{header}\n{}\n", rows.join("\n")),
    );
    let schema = file(
        dir.path(),
        "wide.toml",
        &format!(
            "[columns]\ntime = \"t\"\nprincipal = \"p\"\ntemperature = \"temp\"\nauxiliary = [{}]\nreference = \"ref\"\n",
            aux.iter()
                .map(|a| format!("\"{a}\""))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    );
    let (ok, _, err) = cli(&[
        "check",
        csv.to_str().unwrap(),
        "--schema",
        schema.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        err.contains("9 input channels") && err.contains("at most 8"),
        "{err}"
    );
    let out = dir.path().join("run");
    let (ok, _, err) = cli(&[
        "train",
        "--source",
        csv.to_str().unwrap(),
        "--target",
        csv.to_str().unwrap(),
        "--schema",
        schema.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("at most 8"), "{err}");
    assert!(!out.exists());
}

#[test]
fn a_huge_cell_or_a_file_without_line_breaks_is_refused_in_bounded_memory() {
    let dir = tempfile::tempdir().unwrap();
    // A 3 MB cell: refused at the line limit, not read whole; the message does not echo it.
    let huge = format!(
        "{HEADER}\n{}\n0,{},25,0.3,50,0.7,22,3.8,cyclic\n",
        row("0", "3"),
        "9".repeat(3 << 20)
    );
    let err = read_sim(&file(dir.path(), "huge.csv", &huge)).unwrap_err();
    assert!(
        matches!(err, DataError::LineTooLong { row: 3, .. }),
        "{err:?}"
    );
    assert!(err.to_string().len() < 400, "{err}");
    // A long but bounded bad cell is cut in the message.
    let long = format!("{HEADER}\n{}\n", row("0", &"x".repeat(5000)));
    let err = read_sim(&file(dir.path(), "long.csv", &long))
        .unwrap_err()
        .to_string();
    assert!(err.contains("(5000 bytes)") && err.len() < 400, "{err}");
    // A device that never ends a line (what /dev/zero does to a reader): refused.
    let (ok, _, err) = cli(&["check", "/dev/zero"]);
    assert!(!ok && err.contains("longer than"), "{err}");
}

#[test]
fn check_flags_an_outlier_and_a_stuck_channel_with_robust_statistics() {
    let dir = tempfile::tempdir().unwrap();
    let mut rows: Vec<String> = (0..1000)
        .map(|i| {
            format!(
                "{},{:.3},25.0,0.3,50.0,0.7,22.0,3.8,steady_low_load",
                2 * i,
                3.0 + 0.01 * f64::from(i % 17)
            )
        })
        .collect();
    rows[120] = row("240", "10000");
    // A second regime, without references.
    for (i, r) in rows.iter_mut().enumerate().skip(750) {
        *r = format!("{},3.0,25.0,0.3,50.0,0.7,22.0,,cyclic", 2 * i);
    }
    let csv = file(
        dir.path(),
        "spiky.csv",
        &format!("{HEADER}\n{}\n", rows.join("\n")),
    );
    let (ok, out, err) = cli(&["--json", "check", csv.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(
        err.contains("column \"raw\": 1 value(s) beyond 20") && err.contains("10000"),
        "{err}"
    );
    // line_speed is 50.0 on every row: stuck.
    assert!(err.contains("column \"line_speed\" is stuck"), "{err}");
    // Every reference in one regime.
    assert!(
        err.contains("every reference is in the stratum \"steady_low_load\""),
        "{err}"
    );
    let report: serde_json::Value = serde_json::from_str(&out).unwrap();
    let raw = &report["columns"][0];
    assert_eq!(raw["name"], "raw");
    assert_eq!(raw["outliers"], 1);
    assert!(
        (raw["median"].as_f64().unwrap() - 3.05).abs() < 0.01,
        "{raw}"
    );
}

/// A hand-made line of `rows` hourly rows whose principal reads around `principal_center`
/// (engineering units), with a reference on every fourth row.
fn pressure_line(dir: &Path, name: &str, rows: usize, principal_center: f64) -> PathBuf {
    let body: Vec<String> = (0..rows)
        .map(|i| {
            let x = (i as f64 * 0.37).sin() + 0.3 * (i as f64 * 0.05).cos();
            let temp = 20.0 + 3.0 * (i as f64 * 0.02).sin();
            let reference = if i % 4 == 0 {
                format!("{:.4}", 2.0 * x + 0.05 * (temp - 20.0))
            } else {
                String::new()
            };
            format!(
                "{},{:.3},{temp:.3},{:.3},{reference}",
                3600 * i,
                principal_center * (1.0 + 0.01 * x),
                0.5 + 0.1 * x
            )
        })
        .collect();
    file(
        dir,
        name,
        &format!("t,p,temp,load,ref\n{}\n", body.join("\n")),
    )
}

const PRESSURE_SCHEMA: &str = "[columns]\ntime = \"t\"\nprincipal = \"p\"\ntemperature = \"temp\"\nauxiliary = [\"load\"]\nreference = \"ref\"\n";

#[test]
fn a_line_too_short_to_split_is_refused_saying_how_many_rows_it_needs() {
    let dir = tempfile::tempdir().unwrap();
    let schema = file(dir.path(), "p.toml", PRESSURE_SCHEMA);
    let source = pressure_line(dir.path(), "source.csv", 300, 100.0);
    let target = pressure_line(dir.path(), "target.csv", 2, 100.0);
    let out = dir.path().join("run");
    let train = |preset: &[&str]| {
        let mut args = vec![
            "train",
            "--source",
            source.to_str().unwrap(),
            "--target",
            target.to_str().unwrap(),
            "--schema",
            schema.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(preset);
        cli(&args)
    };
    // A fixed preset: the line is refused before any split, with the rows it needs.
    let (ok, _, err) = train(&["--preset", "tiny"]);
    assert!(!ok, "{err}");
    assert!(
        err.contains("target.csv") && err.contains("2 rows") && err.contains("at least 30"),
        "{err}"
    );
    assert!(!err.contains("reference column is empty"), "{err}");
    // The default (auto) preset says which window needs how many rows.
    let (ok, _, err) = train(&[]);
    assert!(!ok && err.contains("too short for any model"), "{err}");
    assert!(!out.exists());
}

#[test]
fn a_column_beyond_the_edge_engines_reach_is_flagged_at_check_and_refused_at_export() {
    // A principal in Pa (around 1e5): the float model trains (robust normalisation), but the
    // engine takes engineering values as Q16.16 (|v| < 32768), so no blob can hold it.
    let dir = tempfile::tempdir().unwrap();
    let schema = file(dir.path(), "p.toml", PRESSURE_SCHEMA);
    let line = pressure_line(dir.path(), "pa.csv", 400, 1.0e5);
    let (ok, _, err) = cli(&[
        "check",
        line.to_str().unwrap(),
        "--schema",
        schema.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(
        err.contains("column \"p\" reaches") && err.contains("kPa"),
        "{err}"
    );
    let run = dir.path().join("run");
    let (ok, _, err) = cli(&[
        "train",
        "--source",
        line.to_str().unwrap(),
        "--target",
        line.to_str().unwrap(),
        "--schema",
        schema.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--preset",
        "tiny",
        "--steps",
        "5,3,3",
        "--method",
        "pi-longnet-cnn",
    ]);
    assert!(ok, "{err}");
    let info = std::fs::read_to_string(run.join("run.json")).unwrap();
    assert!(
        info.contains("beyond the ±32767"),
        "run.json keeps the warning"
    );
    let blob = dir.path().join("pa.blob");
    let (ok, _, err) = cli(&[
        "export",
        "--run",
        run.to_str().unwrap(),
        "--out",
        blob.to_str().unwrap(),
    ]);
    assert!(!ok, "{err}");
    assert!(
        err.contains("column \"p\" reaches") && err.contains("Q16.16"),
        "{err}"
    );
    assert!(!blob.exists());
}

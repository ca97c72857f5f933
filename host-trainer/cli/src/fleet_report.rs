//! `calib fleet report`: one row per unit (what it ships, how it does against the best
//! classical correction, its blob) as CSV, JSON and a page, and the blobs gathered for
//! provisioning the devices.

use std::fmt::Write as _;
use std::path::Path;

use host_trainer::files::write_bytes;
use host_trainer::fleet::{Outcome, Plan, ReportRow as Row, UnitStatus, unit_dir};
use host_trainer::stats::quantile;
use serde::Serialize;

use crate::error::{CliError, io};
use crate::output::Output;

/// One blob of the provisioning manifest.
#[derive(Serialize)]
struct Provisioned {
    unit: String,
    file: String,
    crc32: String,
    bytes: u64,
    run: String,
    format: String,
}

/// `report.json`.
#[derive(Serialize)]
struct FleetReport {
    units: usize,
    ok: usize,
    failed: usize,
    not_run: usize,
    refused_at_plan: usize,
    /// Median of shipped / best classical test RMSE over the units that ended well.
    median_ratio: f64,
    /// Units whose shipped model is more than 2 % worse on test than their best classical.
    worse_than_classical: Vec<String>,
    rows: Vec<Row>,
}

fn row(fleet: &Path, id: &str, status: Option<&UnitStatus>, key: &str) -> Row {
    let folder = unit_dir(fleet, id);
    let mut r = Row {
        unit: id.into(),
        status: "not_run".into(),
        stage: String::new(),
        message: String::new(),
        ships: String::new(),
        test_rmse: f64::NAN,
        best_classical_rmse: f64::NAN,
        uncorrected_rmse: f64::NAN,
        ratio_to_best_classical: f64::NAN,
        coverage: f64::NAN,
        blob_bytes: 0,
        int_float_ratio: f64::NAN,
        test_alarms: 0,
        seconds: f64::NAN,
        folder,
    };
    let Some(s) = status else {
        return r;
    };
    r.seconds = s.seconds;
    match (&s.outcome, &s.figures) {
        (Outcome::Failed { stage, message, .. }, _) => {
            r.status = "failed".into();
            r.stage = stage.clone();
            r.message = message.clone();
        }
        (Outcome::Ok, Some(f)) => {
            r.status = if s.inputs == key { "ok" } else { "stale" }.into();
            r.ships = f.ships.clone();
            r.test_rmse = f.test_rmse;
            r.best_classical_rmse = f.best_classical_rmse;
            r.uncorrected_rmse = f.uncorrected_rmse;
            r.ratio_to_best_classical = f.test_rmse / f.best_classical_rmse;
            r.coverage = f.coverage;
            r.blob_bytes = f.blob_bytes;
            r.int_float_ratio = f.int_float_ratio;
            r.test_alarms = f.test_alarms;
            r.message = f.warnings.join("; ");
        }
        (Outcome::Ok, None) => r.status = "ok".into(),
    }
    r
}

/// A CSV cell: quoted when it holds a separator, a quote or a line break.
fn cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn number(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.6}")
    } else {
        String::new()
    }
}

fn csv(rows: &[Row]) -> String {
    let mut out = String::from(
        "unit,status,stage,ships,test_rmse,best_classical_rmse,uncorrected_rmse,ratio_to_best_classical,coverage,blob_bytes,int_float_ratio,test_alarms,seconds,message\n",
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            cell(&r.unit),
            r.status,
            r.stage,
            cell(&r.ships),
            number(r.test_rmse),
            number(r.best_classical_rmse),
            number(r.uncorrected_rmse),
            number(r.ratio_to_best_classical),
            number(r.coverage),
            r.blob_bytes,
            number(r.int_float_ratio),
            r.test_alarms,
            number(r.seconds),
            cell(&r.message)
        );
    }
    out
}

/// Writes `FLEET/fleet.csv`, `FLEET/report.json` and `FLEET/blobs/` (one blob per unit that
/// ended well, and `manifest.json`).
pub fn report(fleet: &Path, output: Output) -> Result<(), CliError> {
    let plan = Plan::load(fleet)?;
    let rows: Vec<Row> = plan
        .units
        .iter()
        .enumerate()
        .map(|(i, u)| {
            let status = UnitStatus::load(&unit_dir(fleet, &u.id));
            row(fleet, &u.id, status.as_ref(), &plan.inputs_key(i))
        })
        .collect();
    let blobs = fleet.join("blobs");
    std::fs::create_dir_all(&blobs).map_err(io(&blobs))?;
    let mut manifest = Vec::new();
    for (i, r) in rows.iter().enumerate().filter(|(_, r)| r.status == "ok") {
        let from = r.folder.join("model.blob");
        let file = format!("{}.blob", r.unit);
        let bytes = std::fs::read(&from).map_err(io(&from))?;
        write_bytes(&blobs.join(&file), &bytes)?;
        manifest.push(Provisioned {
            unit: r.unit.clone(),
            file,
            crc32: format!("{:08x}", host_trainer::fleet::crc32(&bytes)),
            bytes: bytes.len() as u64,
            run: plan.inputs_key(i),
            format: format!("calib blob v{}", firmware_core::blob::FORMAT_VERSION),
        });
    }
    let count = |s: &str| rows.iter().filter(|r| r.status == s).count();
    let report = FleetReport {
        units: rows.len(),
        ok: count("ok"),
        failed: count("failed"),
        not_run: rows.len() - count("ok") - count("failed"),
        refused_at_plan: plan.refused.len(),
        median_ratio: quantile(
            &rows
                .iter()
                .map(|r| r.ratio_to_best_classical)
                .filter(|v| v.is_finite())
                .collect::<Vec<_>>(),
            0.5,
        ),
        worse_than_classical: rows
            .iter()
            .filter(|r| r.ratio_to_best_classical > 1.02)
            .map(|r| r.unit.clone())
            .collect(),
        rows,
    };
    let write = |name: &str, text: &[u8]| write_bytes(&fleet.join(name), text);
    write("fleet.csv", csv(&report.rows).as_bytes())?;
    write("report.json", pretty(&report).as_bytes())?;
    let name = std::fs::canonicalize(fleet)
        .ok()
        .and_then(|p| p.file_name().map(|f| f.to_string_lossy().into_owned()))
        .unwrap_or_else(|| "fleet".into());
    let summary = format!(
        "{} units: {} ok, {} failed, {} not run ({} refused at plan); median shipped / best classical test RMSE {:.3}; {} more than 2 % worse than their best classical correction",
        report.units,
        report.ok,
        report.failed,
        report.not_run,
        report.refused_at_plan,
        report.median_ratio,
        report.worse_than_classical.len()
    );
    write(
        "report.html",
        crate::fleet_html::page(&name, &report.rows, &plan.refused, &summary).as_bytes(),
    )?;
    write("blobs/manifest.json", pretty(&manifest).as_bytes())?;
    output.emit(&report, || {
        println!("{summary}");
        for r in report.rows.iter().filter(|r| r.status != "ok") {
            println!("  {} {}: {} {}", r.unit, r.status, r.stage, r.message);
        }
        println!(
            "wrote {0}/fleet.csv, {0}/report.json, {0}/report.html and {0}/blobs/ ({1} blobs, manifest.json)",
            fleet.display(),
            manifest.len()
        );
    });
    Ok(())
}

/// Pretty JSON of a report.
fn pretty<T: Serialize>(value: &T) -> String {
    serde_json::to_string_pretty(value).unwrap_or_else(|_| "null".into())
}

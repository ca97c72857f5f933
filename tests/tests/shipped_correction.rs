//! A run that ships a classical correction, or its network on top of one (`--method auto` on
//! the real UCI record), exports to a blob whose integer engine computes what the run ships,
//! within the same bounds as the network alone; the principal's history terms (PDS) included.

use std::path::{Path, PathBuf};

use export::build::{self, BuildRequest};
use export::verify;
use firmware_core::EdgeEngine;
use host_trainer::classical::Linear;
use host_trainer::data::Schema;
use host_trainer::model::Preset;
use host_trainer::pipeline::{self, TrainRequest};
use host_trainer::run::{RunDir, write_json};
use host_trainer::select::Shipped;
use host_trainer::train::{Method, NoProgress, TrainSettings};

fn uci() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/air-quality-uci")
}

#[test]
fn blobs_of_runs_shipping_a_correction_compute_what_the_run_ships() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut settings = TrainSettings::for_preset(Preset::Tiny, Method::Auto);
    settings.steps = [30, 15, 10];
    settings.grid_align = vec![0.1];
    settings.grid_physics = vec![1.0];
    settings.labels = 0.08.into();
    let d = uci();
    pipeline::run_training(
        Some(&TrainRequest {
            source: d.join("source.csv"),
            target: d.join("target.csv"),
            schema: Schema::from_file(&d.join("co.toml")).unwrap(),
            settings,
            out: run.clone(),
            preset_reason: None,
            more_sources: Vec::new(),
            force: false,
        }),
        None,
        None,
        &NoProgress,
    )
    .unwrap();
    let dir_ = RunDir(run.clone());
    // A correction in every input channel and two past principal readings (PDS's shape).
    let lin = Linear {
        name: "pds".into(),
        intercept: -1.5,
        weights: vec![0.002, 0.01, -0.004, 0.3],
        lags: vec![0.0008, 0.0004],
    };
    for (name, shipped) in [
        (
            "classical",
            Shipped::Classical {
                correction: lin.clone(),
            },
        ),
        (
            "residual",
            Shipped::Residual {
                base: lin.clone(),
                weight: 0.5,
            },
        ),
    ] {
        let mut info = dir_.load_info().unwrap();
        let sel = info.selection.as_mut().unwrap();
        sel.shipped = shipped.clone();
        sel.chosen = name.into();
        write_json(&dir_.info(), &info).unwrap();
        let bytes = build::build(&BuildRequest::of(&run)).unwrap();
        let engine = EdgeEngine::load(&bytes).unwrap();
        let c = engine.model().correction;
        assert_eq!(c.weights.len(), 4, "{name}");
        assert_eq!(c.lags.len(), 2, "{name}");
        assert_eq!(c.linear_q15, 1 << 15);
        assert_eq!(c.network_q15, if name == "residual" { 1 << 14 } else { 0 });
        let path = dir.path().join(format!("{name}.blob"));
        std::fs::write(&path, &bytes).unwrap();
        let r = verify::verify(&run, &path).unwrap();
        assert!(r.passed, "{name}: {}", r.text());
        // The float side of the comparison is what the run ships, as evaluate scores it.
        let (_, report) = pipeline::test_report(&dir_).unwrap();
        assert!(
            (r.rmse_float - report.rmse).abs() < 1e-9 * report.rmse.max(1.0),
            "{name}: verify's float {} vs evaluate {}",
            r.rmse_float,
            report.rmse
        );
    }
}

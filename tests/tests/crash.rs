//! Crash consistency of training: a run killed at any file operation of any checkpoint commit
//! resumes to exactly the blob an uninterrupted run exports. The kill is a failpoint
//! (`host_trainer::train::checkpoint::failpoint`): the armed operation fails as if the process
//! had died just before it, nothing after it runs, and the next `--resume` starts from what is
//! on disk.

use std::path::{Path, PathBuf};

use export::build::{self, BuildRequest};
use host_trainer::data::Schema;
use host_trainer::model::Preset;
use host_trainer::pipeline::{self, PipelineError, TrainRequest};
use host_trainer::sim::{Plant, simulate_into};
use host_trainer::train::checkpoint::failpoint;
use host_trainer::train::{Method, NoProgress, TrainError, TrainSettings};

fn request(data: &Path, out: PathBuf) -> TrainRequest {
    let mut settings = TrainSettings::for_preset(Preset::Tiny, Method::PiLongnetCnn);
    settings.steps = [4, 2, 2];
    settings.eval_every = 2;
    settings.grid_align = vec![0.1];
    settings.grid_physics = vec![0.1];
    TrainRequest {
        source: data.join("S.csv"),
        target: data.join("T4.csv"),
        schema: Schema::simulator(),
        settings,
        out,
        preset_reason: None,
        more_sources: Vec::new(),
        force: false,
    }
}

#[test]
fn a_kill_at_every_checkpoint_operation_resumes_to_the_same_blob() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let mut plant = Plant::builtin();
    plant.source_hours = 2.0;
    plant.target_hours = 2.0;
    simulate_into(&plant, &data, &|_| {}).unwrap();

    let straight = dir.path().join("straight");
    failpoint::disarm();
    pipeline::run_training(
        Some(&request(&data, straight.clone())),
        None,
        None,
        &NoProgress,
    )
    .unwrap();
    let operations = failpoint::count();
    let blob = build::build(&BuildRequest::of(&straight)).unwrap();
    // Phase 1 and one grid cell's phases 2 and 3, a commit at every validation and at every
    // stage's end: dozens of operations, each of which a kill may precede.
    assert!(operations >= 60, "{operations} checkpoint operations");
    // The cross-fitted picks live in the checkpoint's state: a resumed run has the same.
    let picks = |run: &Path| {
        let text = std::fs::read_to_string(run.join("run.json")).unwrap();
        let info: serde_json::Value = serde_json::from_str(&text).unwrap();
        (
            info["cross_fitted"].clone(),
            info["selection"]["interval"].clone(),
        )
    };
    let straight_picks = picks(&straight);
    assert!(
        straight_picks.0.as_array().is_some_and(|a| !a.is_empty()),
        "no cross-fitted values"
    );
    eprintln!("{operations} checkpoint operations: killing the run at each in turn");

    for n in 0..operations {
        let run = dir.path().join(format!("killed-{n}"));
        failpoint::arm(n);
        let killed =
            pipeline::run_training(Some(&request(&data, run.clone())), None, None, &NoProgress);
        failpoint::disarm();
        assert!(
            matches!(killed, Err(PipelineError::Train(TrainError::Checkpoint(ref e))) if e.to_string().contains("failpoint")),
            "operation {n}: {killed:?}"
        );
        pipeline::run_training(None, Some(&run), None, &NoProgress)
            .unwrap_or_else(|e| panic!("resume after a kill at operation {n}: {e}"));
        assert!(
            build::build(&BuildRequest::of(&run)).unwrap() == blob,
            "the blob after a kill at operation {n} differs"
        );
        assert_eq!(picks(&run), straight_picks, "operation {n}");
        assert!(!run.join("checkpoint").exists(), "operation {n}");
        std::fs::remove_dir_all(&run).unwrap();
    }
}

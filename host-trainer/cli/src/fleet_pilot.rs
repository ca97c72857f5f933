//! The fleet's pilot: a few units trained over the whole adaptation grid while the source
//! phase runs, so that every unit then trains only the grid cell that did best on them.
//!
//! A grid of four (lambda_a, lambda_p) cells costs four adaptations per unit, and the
//! adaptation is nearly all of a unit's time; the units of one sensor type rank the cells
//! alike, so the fleet searches the grid on a few of them once. The pilot units are spread
//! over the plan's order; the cell with the lowest mean relative validation score wins
//! ([`host_trainer::fleet::pilot_cell`]). Nothing of the test part is used.

use std::path::Path;

use host_trainer::fleet::Outcome;
use host_trainer::fleet::{PilotUnit, Plan, pilot_cell, relative_scores, source_dir};
use host_trainer::run::RunDir;

use crate::error::{CliError, io};
use crate::fleet_child::{TrainOnly, stage, train_command};

/// The pilot's unit indices: `plan.pilot` of them spread evenly over the plan, or none where
/// the pilot would cost as much as it saves (no fewer units than pilots) or the training
/// options name a grid themselves.
pub fn pilot_units(plan: &Plan) -> Vec<usize> {
    let n = plan.units.len();
    let names_grid = TrainOnly::parse(&plan.train_args)
        .map(|t| t.cmd.train.grid_align.is_some() || t.cmd.train.grid_physics.is_some())
        .unwrap_or(true);
    if names_grid || plan.pilot == 0 || plan.pilot >= n {
        return Vec::new();
    }
    (0..plan.pilot).map(|j| j * n / plan.pilot).collect()
}

/// Trains the pilot units (as many at once as there are cores) into `FLEET/source/pilot/`
/// and returns their cells' relative scores and the options every unit trains with (none
/// when no pilot unit trained or the method has no grid).
pub fn pilot(fleet: &Path, plan: &Plan) -> Result<(Vec<PilotUnit>, Vec<String>), CliError> {
    let indices = pilot_units(plan);
    if indices.is_empty() {
        return Ok((Vec::new(), Vec::new()));
    }
    let dir = source_dir(fleet).join("pilot");
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(io(&dir))?;
    }
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let ids: Vec<&str> = indices.iter().map(|&i| plan.units[i].id.as_str()).collect();
    eprintln!(
        "pilot: units {} over the whole adaptation grid",
        ids.join(", ")
    );
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut units = Vec::new();
    for batch in indices.chunks(cores) {
        let ran: Vec<Result<PilotUnit, CliError>> = std::thread::scope(|scope| {
            let handles: Vec<_> = batch
                .iter()
                .map(|&i| scope.spawn(move || pilot_unit(fleet, plan, i)))
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Err(panicked())))
                .collect()
        });
        // A pilot unit that fails is left out (its unit fails or not in its own task later);
        // with none left, every unit searches the grid itself.
        for unit in ran {
            match unit {
                Ok(u) => units.push(u),
                Err(e) => eprintln!("{e}; left out of the pilot"),
            }
        }
    }
    let args = match pilot_cell(&units) {
        Some((a, p)) if units.iter().all(|u| u.cells.len() > 1) => vec![
            "--grid-align".to_string(),
            a.to_string(),
            "--grid-physics".into(),
            p.to_string(),
        ],
        _ => Vec::new(),
    };
    Ok((units, args))
}

fn panicked() -> CliError {
    CliError::Usage("its thread panicked".into())
}

/// Trains pilot unit `i` over the whole grid; its cells' relative validation scores.
fn pilot_unit(fleet: &Path, plan: &Plan, i: usize) -> Result<PilotUnit, CliError> {
    let id = &plan.units[i].id;
    let dir = source_dir(fleet).join("pilot");
    let run = dir.join(id);
    let log = dir.join(format!("{id}.log"));
    // Before the source phase finished, the plan holds no pilot's choice: the whole grid.
    let args = train_command(fleet, plan, i, &run);
    if let Err(Outcome::Failed { message, .. }) = stage("train", &args, &log)? {
        return Err(CliError::Usage(format!(
            "pilot unit {id} failed: {message} (see {})",
            log.display()
        )));
    }
    let info = RunDir(run.clone())
        .load_finished()
        .map_err(host_trainer::pipeline::PipelineError::from)?;
    let cells = relative_scores(&info.settings.cell_scores(&info.stage_scores));
    eprintln!(
        "pilot {id}: {}",
        cells
            .iter()
            .map(|((a, p), r)| format!("({a}, {p}) {r:.4}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(PilotUnit {
        unit: id.clone(),
        cells,
    })
}

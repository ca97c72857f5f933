//! Options shared by several commands: the training settings of `train`, `compare` and the
//! demo, and the parsers of values clap does not know.

use std::path::PathBuf;

use clap::Args;
use host_trainer::backend::Backend;
use host_trainer::data::{LabelBudget, LabelPolicy, Schema};
use host_trainer::model::{Preset, Sizing};
use host_trainer::pipeline;
use host_trainer::train::{Method, TrainSettings};

use crate::error::CliError;

/// `--steps`: exactly three numbers, phases 1, 2 and 3, not all zero (a run of no steps would
/// ship its random starting weights as a finished model).
pub fn three_steps(s: Vec<usize>) -> Result<[usize; 3], CliError> {
    let steps: [usize; 3] = s.try_into().map_err(|s: Vec<usize>| {
        CliError::Usage(format!(
            "--steps takes three numbers (phases 1, 2, 3), got {}",
            s.len()
        ))
    })?;
    if steps.iter().all(|&n| n == 0) {
        return Err(CliError::Usage(
            "--steps 0,0,0 trains nothing: the run would ship its random starting weights; give each phase at least one step (e.g. --steps 300,150,60)".into(),
        ));
    }
    Ok(steps)
}

/// Why `channels` input channels cannot run on the edge, if they cannot: the engines are built
/// for at most `firmware_core::capacity::CHANNELS`.
pub fn channels_over_capacity(channels: usize) -> Option<String> {
    let cap = firmware_core::capacity::CHANNELS;
    (channels > cap).then(|| {
        format!(
            "{channels} input channels, but the edge engines hold at most {cap} (firmware_core::capacity::CHANNELS, both presets): a model of these could not be exported; keep the principal, the temperature and at most {} auxiliaries",
            cap - 2
        )
    })
}

/// The schema in `path`, or the simulator's column names.
pub fn schema_or_simulator(path: Option<&std::path::Path>) -> Result<Schema, CliError> {
    Ok(match path {
        Some(p) => Schema::from_file(p)?,
        None => Schema::simulator(),
    })
}

/// `--labels`: which referenced rows keep their label.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum LabelsArg {
    /// Every reference present in the target's training part.
    All,
}

/// `--preset`: a named size, or None for `auto` (one chosen for the data).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PresetArg(pub Option<Preset>);

pub fn parse_preset(s: &str) -> Result<PresetArg, String> {
    if s == "auto" {
        return Ok(PresetArg(None));
    }
    <Preset as clap::ValueEnum>::from_str(s, false)
        .map(|p| PresetArg(Some(p)))
        .map_err(|_| format!("{s:?} is not auto, paper, edge or tiny"))
}

/// `--force`, on the commands that write (the read-only ones do not take it).
#[derive(clap::Args, Clone, Copy, Debug, Default)]
pub struct Overwrite {
    /// Let the command write into an output that exists: only the files calib's same command
    /// wrote there (listed in the folder's `.calib-manifest.json`) are replaced, never any
    /// other file. Without it an existing output file or non-empty folder is refused.
    #[arg(long, global = true)]
    pub force: bool,
}

/// Training settings shared by `train` and `compare`.
#[derive(Args, Clone)]
pub struct TrainArgs {
    /// Labels: every reference in the target's training part (the default).
    #[arg(long, value_enum, conflicts_with_all = ["label_fraction", "max_labels"])]
    pub labels: Option<LabelsArg>,
    /// Keep a seeded share F in (0, 1] of the referenced training rows (the simulator
    /// protocol uses 0.08).
    #[arg(long, conflicts_with = "max_labels")]
    pub label_fraction: Option<f64>,
    /// Keep at most N referenced training rows (seeded, spread by --label-policy).
    #[arg(long)]
    pub max_labels: Option<usize>,
    /// How the labels are spread over the regimes.
    #[arg(long, value_enum, default_value = "random-stratified")]
    pub label_policy: LabelPolicy,
    /// Seed of initialisation, label masks and sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Model size: auto (sizes it to the data: the largest preset whose window fits the record
    /// and whose capacity its referenced rows support; a record too short for tiny gets tiny
    /// with its window cut to fit, down to 5 samples), paper, edge or tiny.
    #[arg(long, default_value = "auto", value_parser = parse_preset)]
    pub preset: PresetArg,
    /// Compute backend (default: the faster one measured, see README).
    #[arg(long, value_enum)]
    pub backend: Option<Backend>,
    /// Steps of phases 1, 2, 3 (default: the preset's), e.g. 400,200,100.
    #[arg(long, value_delimiter = ',')]
    pub steps: Option<Vec<usize>>,
    /// Grid of alignment weights lambda_a tried in phases 2-3, e.g. 0.1,1.
    #[arg(long, value_delimiter = ',')]
    pub grid_align: Option<Vec<f64>>,
    /// Grid of physics weights lambda_p tried in phases 2-3, e.g. 0.1,1.
    #[arg(long, value_delimiter = ',')]
    pub grid_physics: Option<Vec<f64>>,
}

impl TrainArgs {
    /// The preset: the named one (no reason), or `--preset auto`'s choice for the source and
    /// target files (with its reason).
    pub fn preset(
        &self,
        sources: &[PathBuf],
        target: &std::path::Path,
        schema: &Schema,
    ) -> Result<(Sizing, bool), CliError> {
        Ok(match self.preset.0 {
            Some(preset) => (
                Sizing {
                    preset,
                    window: None,
                    outputs: None,
                    reason: String::new(),
                },
                false,
            ),
            None => {
                let (size, channels) = pipeline::data_size(sources, target, schema)?;
                (Preset::auto(&size, channels)?, true)
            }
        })
    }

    /// The settings these arguments describe for `method` at `sizing`.
    pub fn settings(&self, method: Method, sizing: &Sizing) -> Result<TrainSettings, CliError> {
        let mut settings = TrainSettings::for_preset(sizing.preset, method);
        if self.preset.0.is_none() && sizing.preset == Preset::Tiny {
            settings.steps = host_trainer::train::AUTO_TINY_STEPS;
        }
        settings.window = sizing.window;
        if let Some(outputs) = sizing.outputs {
            settings.outputs = outputs;
        }
        settings.labels = match (self.labels, self.label_fraction, self.max_labels) {
            (_, Some(f), _) => LabelBudget::Fraction(f),
            (_, None, Some(n)) => LabelBudget::Max(n),
            _ => LabelBudget::All,
        };
        if self.max_labels == Some(0) {
            return Err(CliError::Usage("--max-labels must be at least 1".into()));
        }
        settings.label_policy = self.label_policy;
        settings.seed = self.seed;
        if let Some(b) = self.backend {
            settings.backend = b;
        }
        if let Some(s) = self.steps.clone() {
            settings.steps = three_steps(s)?;
        }
        for (name, grid, slot) in [
            ("--grid-align", &self.grid_align, &mut settings.grid_align),
            (
                "--grid-physics",
                &self.grid_physics,
                &mut settings.grid_physics,
            ),
        ] {
            if let Some(g) = grid {
                if g.is_empty() || g.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                    return Err(CliError::Usage(format!(
                        "{name} takes non-negative weights, e.g. 0.1,1"
                    )));
                }
                *slot = g.clone();
            }
        }
        Ok(settings)
    }
}

//! Model sizes: the `paper`, `edge` and `tiny` presets.
//!
//! Every size is fixed here, before training, because the integer engine on the MCU must hold
//! the same network in compile-time buffers. The receptive field (the "window") follows from
//! the kernels and the attention branches: `max kernel - 1 + sum over blocks of the largest
//! branch span + 1`.

use burn::config::Config;

/// One dilated-attention branch: the current position plus the `span / dilation` most recent
/// positions whose absolute sample index is a multiple of `dilation`.
#[derive(Config, Debug, PartialEq, Eq)]
pub struct BranchConfig {
    /// How far back the branch reaches, samples (a multiple of `dilation`).
    pub span: usize,
    /// Stride between its keys, samples.
    pub dilation: usize,
}

impl BranchConfig {
    /// Number of past keys the branch holds.
    pub fn keys(&self) -> usize {
        self.span / self.dilation
    }
}

/// One attention block: its branches share one softmax over the union of their keys.
#[derive(Config, Debug, PartialEq, Eq)]
pub struct BlockConfig {
    /// The branches, near before far.
    pub branches: Vec<BranchConfig>,
}

impl BlockConfig {
    /// Samples the block looks back.
    pub fn reach(&self) -> usize {
        self.branches.iter().map(|b| b.span).max().unwrap_or(0)
    }
}

/// Sizes of a PI-LongNet-CNN model.
#[derive(Config, Debug, PartialEq)]
pub struct ModelConfig {
    /// Input channels (principal, temperature, auxiliaries): follows the schema.
    pub channels: usize,
    /// Width of each CNN stream.
    pub cnn_width: usize,
    /// Causal kernel sizes of the CNN streams.
    #[config(default = "vec![3, 7, 15]")]
    pub kernels: Vec<usize>,
    /// Hidden width `d`.
    pub d_model: usize,
    /// Attention heads per block.
    pub heads: usize,
    /// The dilated attention blocks.
    pub blocks: Vec<BlockConfig>,
    /// Hidden width of the residual head `r(z)`.
    pub residual_hidden: usize,
    /// Devices with their own correction vector (0 = source, 1 = target).
    #[config(default = 2)]
    pub devices: usize,
    /// Sampling interval, seconds (for `exp(-dt / tau)`).
    pub dt_s: f64,
    /// Lower bound of the learnable relaxation constant `tau_d`, seconds.
    #[config(default = 60.0)]
    pub tau_min_s: f64,
    /// Upper bound of `tau_d`, seconds.
    #[config(default = 7200.0)]
    pub tau_max_s: f64,
    /// Samples of context of the LSTM that replaces the attention blocks in the
    /// `lstm-transfer` baseline; 0 = no LSTM (every other model).
    #[config(default = 0)]
    pub lstm_context: usize,
}

/// What carries the long context after the CNN: the method's architecture.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Backbone {
    /// Dilated (LongNet) attention blocks: the product's model.
    LongNet,
    /// Dense causal attention over the same reach (every key, dilation 1).
    DenseAttention,
    /// The multi-scale CNN alone (no long context).
    Cnn,
    /// An LSTM over as many samples of context as the LongNet model sees.
    Lstm,
}

/// Named model sizes.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The paper's size: window 256, d = 128, four attention blocks.
    Paper,
    /// Sized for a Cortex-M4: d = 32, three blocks, window 239.
    Edge,
    /// For tests: trains in seconds.
    Tiny,
}

/// Attention blocks as lists of `(span, dilation)` branches.
type BlockSpec<'a> = &'a [&'a [(usize, usize)]];

fn blocks(spec: BlockSpec<'_>) -> Vec<BlockConfig> {
    spec.iter()
        .map(|branches| {
            BlockConfig::new(
                branches
                    .iter()
                    .map(|&(span, dilation)| BranchConfig::new(span, dilation))
                    .collect(),
            )
        })
        .collect()
}

impl Preset {
    /// The preset's model for `channels` inputs sampled every `dt_s` seconds.
    pub fn config(self, channels: usize, dt_s: f64) -> ModelConfig {
        match self {
            // Near branch of 8 samples in every block; the far branch doubles its span and
            // dilation block by block: 8 + 8 keys per block whatever the reach.
            Preset::Paper => ModelConfig::new(
                channels,
                32,
                128,
                4,
                blocks(&[
                    &[(8, 1), (16, 2)],
                    &[(8, 1), (32, 4)],
                    &[(8, 1), (64, 8)],
                    &[(8, 1), (128, 16)],
                ]),
                32,
                dt_s,
            ),
            Preset::Edge => ModelConfig::new(
                channels,
                16,
                32,
                2,
                blocks(&[&[(8, 1), (32, 4)], &[(8, 1), (64, 8)], &[(8, 1), (128, 16)]]),
                16,
                dt_s,
            ),
            Preset::Tiny => ModelConfig::new(
                channels,
                8,
                16,
                1,
                blocks(&[&[(4, 1), (16, 4)], &[(4, 1), (32, 8)]]),
                8,
                dt_s,
            ),
        }
    }

    /// The preset's command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Edge => "edge",
            Preset::Tiny => "tiny",
        }
    }
}

/// What `--preset auto` sizes the model by.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DataSize {
    /// Sampling interval, seconds.
    pub dt_s: f64,
    /// Rows of the source's training part.
    pub source_train_rows: usize,
    /// Rows of the target's training part.
    pub target_train_rows: usize,
    /// Referenced rows of the source's training part (what phase 1 learns from).
    pub source_referenced: usize,
}

/// Receptive fields a training part must hold at least, for a preset to be chosen.
pub const MIN_WINDOWS: usize = 8;

/// Referenced source training rows the `edge` preset (about 40k weights) needs to be chosen.
pub const EDGE_MIN_REFERENCED: usize = 20_000;

/// A duration in the unit that reads best.
pub fn human_duration(seconds: f64) -> String {
    match seconds {
        s if s < 120.0 => format!("{s:.3} s").replace(".000 s", " s"),
        s if s < 7200.0 => format!("{:.1} min", s / 60.0),
        s if s < 172_800.0 => format!("{:.1} h", s / 3600.0),
        s => format!("{:.1} days", s / 86_400.0),
    }
}

/// Receptive fields of the `tiny` preset cut down for short records, largest first: the
/// smallest is one causal kernel of 3 and one attention block over two past samples.
pub const SHORT_WINDOWS: [usize; 4] = [31, 15, 7, 5];

/// Most outputs per training chunk of a model sized for a short record.
const SHORT_MAX_OUTPUTS: usize = 64;

/// Fewest outputs per training chunk.
const SHORT_MIN_OUTPUTS: usize = 4;

/// What `--preset auto` chose for a record.
#[derive(Clone, Debug, PartialEq)]
pub struct Sizing {
    /// The preset whose training settings apply.
    pub preset: Preset,
    /// For a record too short for the preset's window: the receptive field of the cut-down
    /// model ([`SHORT_WINDOWS`]).
    pub window: Option<usize>,
    /// For such a record: outputs per training chunk, so that a chunk fits the training part.
    pub outputs: Option<usize>,
    /// Why, in words, with the numbers.
    pub reason: String,
}

impl Preset {
    /// `tiny`'s layout cut to the receptive field `window` (one of [`SHORT_WINDOWS`]; a
    /// larger one is `tiny` itself, a smaller one the smallest cut).
    pub fn short_config(channels: usize, dt_s: f64, window: usize) -> ModelConfig {
        let (kernels, spec): (Vec<usize>, BlockSpec<'_>) = match window {
            63.. => return Preset::Tiny.config(channels, dt_s),
            31..=62 => (vec![3, 7, 15], &[&[(4, 1), (16, 4)]]),
            15..=30 => (vec![3, 7], &[&[(4, 1), (8, 2)]]),
            7..=14 => (vec![3], &[&[(4, 1)]]),
            _ => (vec![3], &[&[(2, 1)]]),
        };
        ModelConfig {
            kernels,
            ..ModelConfig::new(channels, 8, 16, 1, blocks(spec), 8, dt_s)
        }
    }

    /// `--preset auto`: the largest preset whose receptive field fits [`MIN_WINDOWS`] times in
    /// both training parts and whose capacity the referenced source rows can support (`edge`
    /// needs [`EDGE_MIN_REFERENCED`]; `paper` is never chosen, it is the paper's size for the
    /// study); for a record too short for `tiny`, `tiny` cut to the largest of
    /// [`SHORT_WINDOWS`] that fits. Err: the record is too short even for the smallest.
    pub fn auto(size: &DataSize, channels: usize) -> Result<Sizing, RecordTooShort> {
        let shortest = size.source_train_rows.min(size.target_train_rows);
        let mut refused = Vec::new();
        let describe = |name: &str, window: usize, refused: &[String]| {
            let why = if refused.is_empty() {
                String::new()
            } else {
                format!(" (not {})", refused.join("; "))
            };
            format!(
                "{name}: window {window} samples = {} at dt {}; {} source / {} target training rows, {} referenced source rows{why}",
                human_duration(window as f64 * size.dt_s),
                human_duration(size.dt_s),
                size.source_train_rows,
                size.target_train_rows,
                size.source_referenced
            )
        };
        for preset in [Preset::Edge, Preset::Tiny] {
            let window = preset.config(channels, size.dt_s).receptive_field();
            let span = human_duration(window as f64 * size.dt_s);
            if window * MIN_WINDOWS > shortest {
                refused.push(format!(
                    "{}: its {window}-sample window ({span}) needs {} training rows in source and target, the shorter has {shortest}",
                    preset.name(),
                    window * MIN_WINDOWS
                ));
                continue;
            }
            if preset == Preset::Edge && size.source_referenced < EDGE_MIN_REFERENCED {
                refused.push(format!(
                    "edge: needs {EDGE_MIN_REFERENCED} referenced source training rows, the source has {}",
                    size.source_referenced
                ));
                continue;
            }
            return Ok(Sizing {
                preset,
                window: None,
                outputs: None,
                reason: describe(preset.name(), window, &refused),
            });
        }
        let smallest = SHORT_WINDOWS[SHORT_WINDOWS.len() - 1];
        let fitting = SHORT_WINDOWS
            .into_iter()
            .find(|w| w * MIN_WINDOWS <= shortest);
        let window = match fitting {
            Some(w) => w,
            // Fewer rows than the smallest cut needs eight times over: it is still trained
            // (the alarms need a network), and selection ships it only where it pays.
            None if shortest >= smallest - 1 + SHORT_MIN_OUTPUTS => {
                refused.push(format!(
                    "a {smallest}-sample window is checked on {} training rows, the shorter has {shortest}: a classical correction ships unless the network pays",
                    smallest * MIN_WINDOWS
                ));
                smallest
            }
            None => {
                refused.push(format!(
                    "the smallest cut of tiny: its {smallest}-sample window needs {} training rows, the shorter has {shortest}",
                    smallest - 1 + SHORT_MIN_OUTPUTS
                ));
                return Err(RecordTooShort {
                    refused: refused.join("; "),
                });
            }
        };
        // A chunk (window - 1 + outputs samples) fits twice into the shorter training part.
        let outputs = (shortest / 2 + 1)
            .saturating_sub(window)
            .clamp(SHORT_MIN_OUTPUTS, SHORT_MAX_OUTPUTS);
        Ok(Sizing {
            preset: Preset::Tiny,
            window: Some(window),
            outputs: Some(outputs),
            reason: describe(
                &format!("tiny cut for a short record ({outputs} outputs a chunk)"),
                window,
                &refused,
            ),
        })
    }
}

/// `--preset auto` found no preset the record can train: each preset's refusal, with the
/// numbers.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error(
    "the record is too short for any model: {refused}; give a longer record (source and target)"
)]
pub struct RecordTooShort {
    /// Why each preset was refused, joined.
    pub refused: String,
}

impl ModelConfig {
    /// This (LongNet) configuration with `backbone` in place of its attention blocks; widths,
    /// kernels and head stay the same.
    pub fn with_backbone(mut self, backbone: Backbone) -> ModelConfig {
        let reach: usize = self.blocks.iter().map(BlockConfig::reach).sum();
        match backbone {
            Backbone::LongNet => {}
            Backbone::DenseAttention => {
                for b in &mut self.blocks {
                    *b = BlockConfig::new(vec![BranchConfig::new(b.reach(), 1)]);
                }
            }
            Backbone::Cnn => self.blocks.clear(),
            Backbone::Lstm => {
                self.blocks.clear();
                self.lstm_context = reach;
            }
        }
        self
    }

    /// This configuration with its widths (CNN streams, `d`, residual head) divided by
    /// `2^halvings`, at least 2 each, and as many heads as keep 4 dimensions per head; kernels
    /// and attention blocks (so the window and the dilation pattern) stay. The students
    /// [`crate::train::distill`] trains; `None` when no width would change.
    pub fn narrowed(&self, halvings: u32) -> Option<ModelConfig> {
        let narrow = |w: usize| (w >> halvings).max(2);
        let mut c = self.clone();
        c.cnn_width = narrow(self.cnn_width);
        c.d_model = narrow(self.d_model);
        c.residual_hidden = narrow(self.residual_hidden);
        while c.heads > 1 && (!c.d_model.is_multiple_of(c.heads) || c.d_model / c.heads < 4) {
            c.heads -= 1;
        }
        (c != *self).then_some(c)
    }

    /// Samples of history one output depends on, itself included.
    pub fn receptive_field(&self) -> usize {
        let k = self.kernels.iter().copied().max().unwrap_or(1);
        k + self.blocks.iter().map(BlockConfig::reach).sum::<usize>() + self.lstm_context
    }

    /// Least common multiple of every dilation: the mask pattern repeats with this period
    /// of the absolute sample index.
    pub fn dilation_period(&self) -> usize {
        fn gcd(a: usize, b: usize) -> usize {
            if b == 0 { a } else { gcd(b, a % b) }
        }
        self.blocks
            .iter()
            .flat_map(|b| b.branches.iter().map(|br| br.dilation))
            .fold(1, |acc, r| acc / gcd(acc, r) * r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn students_keep_the_window_and_narrow_every_width() {
        let edge = Preset::Edge.config(6, 2.0);
        let half = edge.narrowed(1).unwrap();
        let quarter = edge.narrowed(2).unwrap();
        assert_eq!(
            (
                half.d_model,
                half.cnn_width,
                half.residual_hidden,
                half.heads
            ),
            (16, 8, 8, 2)
        );
        assert_eq!(
            (quarter.d_model, quarter.cnn_width, quarter.heads),
            (8, 4, 2)
        );
        for c in [&half, &quarter] {
            assert_eq!(c.receptive_field(), edge.receptive_field());
            assert_eq!(c.dilation_period(), edge.dilation_period());
            assert_eq!((&c.kernels, &c.blocks), (&edge.kernels, &edge.blocks));
        }
        // tiny's quarter: 4 dimensions, one head; nothing narrower than 2.
        let tiny = Preset::Tiny.config(4, 3600.0).narrowed(2).unwrap();
        assert_eq!((tiny.d_model, tiny.cnn_width, tiny.heads), (4, 2, 1));
        let floor = tiny.narrowed(3).unwrap();
        assert_eq!(
            (floor.d_model, floor.cnn_width, floor.residual_hidden),
            (2, 2, 2)
        );
        assert!(floor.narrowed(1).is_none());
    }

    #[test]
    fn preset_windows() {
        assert_eq!(Preset::Paper.config(6, 2.0).receptive_field(), 255);
        assert_eq!(Preset::Edge.config(6, 2.0).receptive_field(), 239);
        assert_eq!(Preset::Tiny.config(6, 2.0).receptive_field(), 63);
        assert_eq!(Preset::Paper.config(6, 2.0).dilation_period(), 16);
    }

    #[test]
    fn auto_sizes_the_model_to_the_record() {
        let sim = DataSize {
            dt_s: 2.0,
            source_train_rows: 77_760,
            target_train_rows: 25_920,
            source_referenced: 77_760,
        };
        assert_eq!(Preset::auto(&sim, 6).unwrap().preset, Preset::Edge);
        // An hourly co-location record: a few thousand rows, a thousand references.
        let hourly = DataSize {
            dt_s: 3600.0,
            source_train_rows: 1_150,
            target_train_rows: 3_000,
            source_referenced: 950,
        };
        let Sizing {
            preset: p,
            reason: why,
            window,
            ..
        } = Preset::auto(&hourly, 5).unwrap();
        assert_eq!((p, window), (Preset::Tiny, None));
        assert!(
            why.contains("63 samples = 2.6 days") && why.contains("not edge"),
            "{why}"
        );
        // Three weeks of hourly co-location: tiny cut to the record.
        let short = DataSize {
            source_train_rows: 400,
            target_train_rows: 302,
            ..hourly
        };
        let sized = Preset::auto(&short, 5).unwrap();
        assert_eq!((sized.preset, sized.window), (Preset::Tiny, Some(31)));
        let outputs = sized.outputs.unwrap();
        assert!(31 - 1 + outputs <= 302 / 2, "{outputs}");
        assert!(
            sized.reason.contains("short record") && sized.reason.contains("504"),
            "{}",
            sized.reason
        );
        for (rows, window) in [(248, 31), (247, 15), (120, 15), (56, 7), (40, 5)] {
            let size = DataSize {
                target_train_rows: rows,
                ..short
            };
            assert_eq!(
                Preset::auto(&size, 5).unwrap().window,
                Some(window),
                "{rows}"
            );
        }
        // Every cut has the receptive field it is named by.
        for w in SHORT_WINDOWS {
            assert_eq!(Preset::short_config(5, 3600.0, w).receptive_field(), w);
        }
        // Below what the smallest cut needs eight times over, it is still trained (a
        // classical correction ships unless it pays); below one chunk, nothing is.
        let few = DataSize {
            target_train_rows: 18,
            ..short
        };
        let sized = Preset::auto(&few, 5).unwrap();
        assert_eq!(sized.window, Some(5));
        assert!(
            sized.reason.contains("unless the network pays"),
            "{}",
            sized.reason
        );
        assert!(5 - 1 + sized.outputs.unwrap() <= 18);
        let none = DataSize {
            target_train_rows: 7,
            ..short
        };
        let err = Preset::auto(&none, 5).unwrap_err().to_string();
        assert!(
            err.contains("too short") && err.contains("needs 8") && err.contains("has 7"),
            "{err}"
        );
        assert_eq!(human_duration(0.1), "0.100 s");
        assert_eq!(human_duration(10.0), "10 s");
    }

    #[test]
    fn every_backbone_keeps_the_window_but_the_cnn() {
        let base = Preset::Edge.config(6, 2.0);
        for b in [Backbone::LongNet, Backbone::DenseAttention, Backbone::Lstm] {
            assert_eq!(
                base.clone().with_backbone(b).receptive_field(),
                239,
                "{b:?}"
            );
        }
        let dense = base.clone().with_backbone(Backbone::DenseAttention);
        assert!(
            dense
                .blocks
                .iter()
                .all(|b| b.branches.len() == 1 && b.branches[0].dilation == 1)
        );
        assert_eq!(dense.dilation_period(), 1);
        let cnn = base.with_backbone(Backbone::Cnn);
        assert_eq!((cnn.receptive_field(), cnn.blocks.len()), (15, 0));
    }
}

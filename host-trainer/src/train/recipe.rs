//! What each `--method` trains, as data: the backbone, which of the three phases run, which
//! losses phase 2 uses, and the classical correction fitted afterwards. Every method goes
//! through the same trainer, splits, label masks, seeds and validation score, so a difference
//! between two methods is a difference in these few fields.

use serde::{Deserialize, Serialize};

use crate::model::{Backbone, SensorId};

/// Which training procedure to run: the product's method, its baselines and its ablations.
/// `--help` lists the product's two (`auto`, `pi-longnet-cnn`); the study's baselines and
/// ablations are accepted too and listed in the option's text.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The product's default: scores the classical corrections by rolling-origin
    /// cross-validation over the target's references before its test part, trains the
    /// PI-LongNet-CNN network on what the best of them leaves over, and ships that correction,
    /// or the network on top of it (full or shrunk) where it beats it by more than the noise of
    /// the comparison (see `select`).
    Auto,
    /// All three phases with physics and alignment losses (the product).
    PiLongnetCnn,
    /// CNN trained on the source only, applied to the target with the source's correction.
    #[value(hide = true)]
    SourceOnly,
    /// CNN trained from scratch on the labelled target rows only.
    #[value(hide = true)]
    TargetOnly,
    /// Source CNN fine-tuned on the labelled target rows.
    #[value(hide = true)]
    FineTunedCnn,
    /// Source LSTM fine-tuned on source and labelled target rows.
    #[value(hide = true)]
    LstmTransfer,
    /// Dense causal attention pre-trained on the source, fine-tuned on source and labelled
    /// target rows; no physics, no alignment.
    #[value(hide = true)]
    TransferTransformer,
    /// Source CNN adapted with source, labelled target and the stratified MMD alignment.
    #[value(hide = true)]
    CnnMmd,
    /// Source CNN followed by a slope/bias line fitted on the labelled target rows.
    #[value(hide = true)]
    BiasSlope,
    /// Piecewise direct standardisation of the target's raw reading into the source's
    /// scale, then the source CNN.
    #[value(hide = true)]
    Pds,
    /// The product without the physics losses.
    #[value(hide = true)]
    NoPhysics,
    /// The product without the alignment loss.
    #[value(hide = true)]
    NoAlignment,
    /// The product with the CNN alone in place of the dilated attention.
    #[value(hide = true)]
    NoLongnet,
}

/// The losses phase 2 adds to the supervised target loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Adapt {
    /// Keeps the supervised source loss (mixed batches) instead of target labels alone.
    pub source: bool,
    /// Stratified MMD between source and target features, weighted by the `lambda_a` grid.
    pub align: bool,
    /// Monotonicity and relaxation residuals, weighted by the `lambda_p` grid.
    pub physics: bool,
}

/// A classical correction fitted after training on the labelled target rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CorrectionKind {
    /// `y' = a + b y` on the model's output.
    BiasSlope,
    /// A windowed linear map of the raw reading before the model.
    Pds,
}

/// The training procedure of a method.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Recipe {
    /// Architecture after the CNN.
    pub backbone: Backbone,
    /// Phase 1: supervised training on the source.
    pub pretrain: bool,
    /// Phase 2: adaptation to the target (from phase 1, or from scratch without it).
    pub adapt: Option<Adapt>,
    /// Phase 3: device-specific tuning (gain, offset, residual head, tau, kappa).
    pub device_tuning: bool,
    /// Correction fitted after training.
    pub correction: Option<CorrectionKind>,
}

const PI: Recipe = Recipe {
    backbone: Backbone::LongNet,
    pretrain: true,
    adapt: Some(Adapt {
        source: true,
        align: true,
        physics: true,
    }),
    device_tuning: true,
    correction: None,
};

const SOURCE_CNN: Recipe = Recipe {
    backbone: Backbone::Cnn,
    pretrain: true,
    adapt: None,
    device_tuning: false,
    correction: None,
};

/// Supervised fine-tuning, no physics and no alignment.
const fn fine_tune(backbone: Backbone, source: bool) -> Recipe {
    Recipe {
        backbone,
        pretrain: true,
        adapt: Some(Adapt {
            source,
            align: false,
            physics: false,
        }),
        device_tuning: false,
        correction: None,
    }
}

impl Method {
    /// Every method the bench trains: the product's network first, `auto` last (the product's
    /// default: the classical corrections and that network trained on top of the best of them,
    /// chosen on validation).
    pub const ALL: [Method; 13] = [
        Method::PiLongnetCnn,
        Method::SourceOnly,
        Method::TargetOnly,
        Method::FineTunedCnn,
        Method::LstmTransfer,
        Method::TransferTransformer,
        Method::CnnMmd,
        Method::BiasSlope,
        Method::Pds,
        Method::NoPhysics,
        Method::NoAlignment,
        Method::NoLongnet,
        Method::Auto,
    ];

    /// Command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Method::Auto => "auto",
            Method::PiLongnetCnn => "pi-longnet-cnn",
            Method::SourceOnly => "source-only",
            Method::TargetOnly => "target-only",
            Method::FineTunedCnn => "fine-tuned-cnn",
            Method::LstmTransfer => "lstm-transfer",
            Method::TransferTransformer => "transfer-transformer",
            Method::CnnMmd => "cnn-mmd",
            Method::BiasSlope => "bias-slope",
            Method::Pds => "pds",
            Method::NoPhysics => "no-physics",
            Method::NoAlignment => "no-alignment",
            Method::NoLongnet => "no-longnet",
        }
    }

    /// True for the ablations of the product (each removes one component).
    pub fn is_ablation(self) -> bool {
        matches!(
            self,
            Method::NoPhysics | Method::NoAlignment | Method::NoLongnet
        )
    }

    /// What the method trains.
    pub fn recipe(self) -> Recipe {
        let with_adapt = |align: bool, physics: bool| Recipe {
            adapt: Some(Adapt {
                source: true,
                align,
                physics,
            }),
            ..PI
        };
        match self {
            Method::Auto | Method::PiLongnetCnn => PI,
            Method::SourceOnly => SOURCE_CNN,
            Method::TargetOnly => Recipe {
                pretrain: false,
                ..fine_tune(Backbone::Cnn, false)
            },
            Method::FineTunedCnn => fine_tune(Backbone::Cnn, false),
            Method::LstmTransfer => fine_tune(Backbone::Lstm, true),
            Method::TransferTransformer => fine_tune(Backbone::DenseAttention, true),
            Method::CnnMmd => Recipe {
                backbone: Backbone::Cnn,
                device_tuning: false,
                ..with_adapt(true, false)
            },
            Method::BiasSlope => Recipe {
                correction: Some(CorrectionKind::BiasSlope),
                ..SOURCE_CNN
            },
            Method::Pds => Recipe {
                correction: Some(CorrectionKind::Pds),
                ..SOURCE_CNN
            },
            Method::NoPhysics => with_adapt(true, false),
            Method::NoAlignment => with_adapt(false, true),
            Method::NoLongnet => Recipe {
                backbone: Backbone::Cnn,
                ..PI
            },
        }
    }

    /// The sensor correction the method predicts the target with: the target's own vector
    /// when it adapts, else the source's.
    pub fn sensor(self) -> SensorId {
        if self.recipe().adapt.is_some() {
            SensorId::TARGET
        } else {
            SensorId::SOURCE
        }
    }

    /// The phase whose best stage is the final model.
    pub fn final_phase(self) -> u8 {
        let r = self.recipe();
        match (r.adapt, r.device_tuning) {
            (None, _) => 1,
            (Some(_), false) => 2,
            (Some(_), true) => 3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_ablation_removes_exactly_one_component_of_the_product() {
        for m in Method::ALL.into_iter().filter(|m| m.is_ablation()) {
            let r = m.recipe();
            let a = r.adapt.expect("ablations adapt");
            let removed = [
                r.backbone != Backbone::LongNet,
                !a.align,
                !a.physics,
                !a.source,
                !r.pretrain,
                !r.device_tuning,
            ];
            assert_eq!(removed.iter().filter(|&&x| x).count(), 1, "{m:?}");
        }
        let names: std::collections::BTreeSet<_> = Method::ALL.iter().map(|m| m.name()).collect();
        assert_eq!(names.len(), Method::ALL.len());
        assert_eq!(Method::SourceOnly.final_phase(), 1);
        assert_eq!(Method::TransferTransformer.final_phase(), 2);
        assert_eq!(Method::NoLongnet.final_phase(), 3);
        assert!(!Method::TargetOnly.recipe().pretrain);
    }
}

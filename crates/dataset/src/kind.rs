//! The two classifier kinds and what their ONNX models must look like.
//!
//! - `blink`: input `eyes` `[n, 2, 16, 40]`, float in [0, 1]: channel 0 is the
//!   subject's left eye, channel 1 the right eye mirrored left-right (as
//!   `face::align::eye_crop` cuts them), grey (BT.601 luma) / 255. Output
//!   `blink` `[n, 2]`: `blink_left`, `blink_right` in [0, 1]. One eye network
//!   serves both eyes: it sees each 1x16x40 crop on its own.
//! - `special`: input `face` `[n, 3, 128, 128]`, the aligned RGB face crop,
//!   channels first, / 255. Output `special` `[n, 2]`: `puff`, `sneer`.
//! - `l2w` (not a classifier, so not a [`ModelKind`]; see [`AnyKind`]): the
//!   landmarks-to-weights network. Input `landmarks` `[n, 68, 2]`, the 68
//!   iBUG points sRT-aligned to the 128x128 template (template pixels, x then
//!   y, as `face::align` and `synth` give them; the network normalises them
//!   itself). Output `weights` `[n, targets]` in (0, 1), in the order of the
//!   model's `facereel.targets` metadata.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use facereel_core::ort_env::{ModelSpec, TensorSpec};

/// The two classifier kinds.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Blink from the two 16x40 eye crops.
    Blink,
    /// Puff and sneer from the 128x128 face crop.
    Special,
}

const BLINK: ModelSpec = ModelSpec {
    what: "blink classifier",
    inputs: &[TensorSpec {
        shape: &[-1, 2, 16, 40],
    }],
    outputs: &[TensorSpec { shape: &[-1, 2] }],
};

const SPECIAL: ModelSpec = ModelSpec {
    what: "puff/sneer classifier",
    inputs: &[TensorSpec {
        shape: &[-1, 3, 128, 128],
    }],
    outputs: &[TensorSpec { shape: &[-1, 2] }],
};

const L2W: ModelSpec = ModelSpec {
    what: "landmarks-to-weights (l2w)",
    inputs: &[TensorSpec {
        shape: &[-1, 68, 2],
    }],
    outputs: &[TensorSpec { shape: &[-1, -1] }],
};

/// Every kind of model file facereel writes and lists: a classifier, or
/// the landmarks-to-weights network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum AnyKind {
    /// A blink or puff/sneer classifier.
    Classifier(ModelKind),
    /// The landmarks-to-weights network.
    L2w,
}

impl AnyKind {
    /// Every kind, in `facereel models`' order.
    pub const ALL: [AnyKind; 3] = [
        AnyKind::Classifier(ModelKind::Blink),
        AnyKind::Classifier(ModelKind::Special),
        AnyKind::L2w,
    ];

    /// `blink`, `special` or `l2w`.
    pub fn parse(s: &str) -> Result<AnyKind> {
        match s {
            "l2w" => Ok(AnyKind::L2w),
            "blink" | "special" => Ok(AnyKind::Classifier(ModelKind::parse(s)?)),
            other => bail!("unknown model kind {other:?}: use blink, special or l2w"),
        }
    }

    /// The name `parse` reads and model metadata records.
    pub fn name(self) -> &'static str {
        match self {
            AnyKind::Classifier(k) => k.name(),
            AnyKind::L2w => "l2w",
        }
    }

    /// What ort checks a model of this kind against when it is loaded.
    pub fn spec(self) -> &'static ModelSpec {
        match self {
            AnyKind::Classifier(k) => k.spec(),
            AnyKind::L2w => &L2W,
        }
    }
}

impl std::fmt::Display for AnyKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Serialize for AnyKind {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// How pixels become model input, as written into every model's metadata.
pub const NORMALISATION: &str = "x = pixel / 255 (u8 to [0, 1]), no mean or std";

impl ModelKind {
    /// `blink` or `special`.
    pub fn parse(s: &str) -> Result<ModelKind> {
        match s {
            "blink" => Ok(ModelKind::Blink),
            "special" => Ok(ModelKind::Special),
            "l2w" => bail!("an l2w (landmarks-to-weights) model is not a classifier: run it with facereel eval-retarget or retarget --l2w-model"),
            other => bail!("unknown model kind {other:?}: use blink or special"),
        }
    }

    /// The name `parse` reads and model metadata records.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Blink => "blink",
            ModelKind::Special => "special",
        }
    }

    /// Output names, in the model's output order; they are label-set outputs.
    pub fn outputs(self) -> [&'static str; 2] {
        match self {
            ModelKind::Blink => ["blink_left", "blink_right"],
            ModelKind::Special => ["puff", "sneer"],
        }
    }

    /// Input per sample: channels, height, width.
    pub fn input_chw(self) -> [usize; 3] {
        match self {
            ModelKind::Blink => [2, 16, 40],
            ModelKind::Special => [3, 128, 128],
        }
    }

    /// Input values per sample.
    pub fn input_len(self) -> usize {
        self.input_chw().iter().product()
    }

    /// The model's input tensor name (`eyes` or `face`).
    pub fn input_name(self) -> &'static str {
        match self {
            ModelKind::Blink => "eyes",
            ModelKind::Special => "face",
        }
    }

    /// What ort checks a model of this kind against when it is loaded.
    pub fn spec(self) -> &'static ModelSpec {
        match self {
            ModelKind::Blink => &BLINK,
            ModelKind::Special => &SPECIAL,
        }
    }

    /// The export crops this kind is trained on.
    pub fn export_kind(self) -> crate::Kind {
        match self {
            ModelKind::Blink => crate::Kind::Blink,
            ModelKind::Special => crate::Kind::Special,
        }
    }
}

impl std::fmt::Display for ModelKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

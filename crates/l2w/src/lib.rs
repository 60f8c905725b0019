//! The landmarks-to-weights network (paper §3.4, Fig. 3): 68 sRT-aligned
//! landmarks in, one weight per character target out. This module is what
//! runs a trained model and builds without the `train` feature:
//!
//! - [`grouping`]: the table of regions, groups and target sources;
//! - [`data`]: reading a `facereel synth` data set;
//! - `infer`: a trained model through ONNX Runtime (`infer::Landmarks2Weights`);
//! - [`eval`]: the landmark-similarity metric (§4.3.3) over a catalog's faces.
//!
//! Training (burn) is `train::l2w`, behind the `train` feature.
//!
//! Input convention: the 68 iBUG points aligned to the 128x128 template
//! (`models/template68.json`) by the face stage's similarity, in template
//! pixels, x then y: `FaceRecord::transform` applied to the record's
//! landmarks ([`aligned_landmarks`]), or `synth`'s `landmarks.f32`. The
//! network normalises them itself ([`NORMALISATION`]), so callers feed
//! them as they are.

#![warn(missing_docs)]

pub mod compare;
pub mod data;
pub mod eval;
pub mod grouping;
pub mod solver;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use facereel_face::record::FaceRecord;

pub use facereel_models::l2w::Aligned;

/// Template pixels to network units, applied inside the network: each
/// point's offset from its template position (`models/template68.json`,
/// the detector's mean shape), in units of [`SCALE`] template pixels. An
/// expression moves points by a few pixels of the 128-pixel frame; centred
/// on the mean shape, that is what the first layers see.
pub const SCALE: f32 = 4.0;
/// The input normalisation, in words, as trained models record it.
pub const NORMALISATION: &str = "inside the network: u = (p - t) / 4 per coordinate, p the aligned landmark and t its position in models/template68.json, both template pixels of the 128x128 frame; feed aligned landmarks as they are";

/// Which of the paper's ablation networks (§4.3.4, Table 2).
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// Per-region convolutions, a group MLP per group, one head per target.
    Full,
    /// Per-region convolutions, then one MLP for every target.
    Conv,
    /// One MLP over all the points (No-Grouping).
    None,
}

impl Variant {
    /// Every variant, in the ablation table's order.
    pub const ALL: [Variant; 3] = [Variant::None, Variant::Conv, Variant::Full];

    /// Its name on the command line and in model metadata.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Full => "full",
            Variant::Conv => "conv",
            Variant::None => "none",
        }
    }

    /// The paper's name for it.
    pub fn title(self) -> &'static str {
        match self {
            Variant::Full => "Full-Grouping",
            Variant::Conv => "Conv-Grouping",
            Variant::None => "No-Grouping",
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A face record's 68 landmarks in the template frame (its stored transform applied).
pub fn aligned_landmarks(record: &FaceRecord) -> Result<Aligned> {
    if record.landmarks.len() != 68 {
        bail!(
            "a face record holds {} landmarks, the network needs 68",
            record.landmarks.len()
        );
    }
    let mut out = [[0f32; 2]; 68];
    for (o, p) in out.iter_mut().zip(&record.landmarks) {
        *o = record.transform.apply(*p).0;
    }
    Ok(out)
}

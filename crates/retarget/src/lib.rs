//! Retargeting: from face records to blendshape weights (paper §3.2, §3.5).
//! This holds the model-free parts of the runtime: the online K-means eyelid
//! calibration, gaze from iris and eye corners, the Reasonable-Array and EMA
//! smoothing, with the blendshape set and the Reasonable-Array as data files.

#![warn(missing_docs)]

mod calibration;
pub mod classifiers;
pub mod eyes;
pub mod gaze;
pub mod runtime;
mod smoothing;
pub mod stats;
pub mod video;

use anyhow::{anyhow, bail, Result};
use facereel_core::schema::Schema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The schema of a blendshape-set file.
pub(crate) const BLENDSHAPE_SCHEMA: &str =
    include_str!("../../../schemas/blendshape-set.schema.json");
/// The schema of a Reasonable-Array file.
pub(crate) const REASONABLE_SCHEMA: &str =
    include_str!("../../../schemas/reasonable-array.schema.json");

fn validated<T: for<'de> Deserialize<'de>>(
    text: &str,
    schema: &str,
    schema_name: &str,
    what: &str,
) -> Result<T> {
    let json: serde_json::Value =
        serde_json::from_str(text).map_err(|e| anyhow!("{what}: not JSON: {e}"))?;
    Schema::compile(schema, schema_name)?.check(&json, what)?;
    Ok(serde_json::from_value(json)?)
}

/// The names of the character's targets, in output order.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct BlendshapeSet {
    /// The set's name.
    pub name: String,
    /// Where the names come from.
    #[serde(default)]
    pub source: String,
    /// The target names, in output order.
    pub blendshapes: Vec<String>,
}

impl BlendshapeSet {
    /// ARKit's 52 names (models/arkit52.json), which ARKit and Live Link rigs read.
    pub fn arkit52() -> Result<BlendshapeSet> {
        Self::from_json(include_str!("../../../models/arkit52.json"))
    }

    /// Read and check a blendshape-set file.
    pub fn from_json(text: &str) -> Result<BlendshapeSet> {
        validated(
            text,
            BLENDSHAPE_SCHEMA,
            "schemas/blendshape-set.schema.json",
            "blendshape set",
        )
    }
}

/// Pairs of targets that may not be on together (paper §3.2): of such a
/// pair, the smaller weight is zeroed.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ReasonableArray {
    /// The array's name.
    pub name: String,
    /// Where the pairs come from.
    #[serde(default)]
    pub source: String,
    /// The pairs that may not be on together.
    pub disallowed: Vec<[String; 2]>,
}

impl ReasonableArray {
    /// The array shipped in `models/reasonable-array.json`.
    pub fn default_array() -> Result<ReasonableArray> {
        Self::from_json(include_str!("../../../models/reasonable-array.json"))
    }

    /// Read and check a Reasonable-Array file.
    pub fn from_json(text: &str) -> Result<ReasonableArray> {
        validated(
            text,
            REASONABLE_SCHEMA,
            "schemas/reasonable-array.schema.json",
            "Reasonable-Array",
        )
    }

    /// Every name must be a target of `set`: a typo would silently never fire.
    pub fn check_against(&self, set: &BlendshapeSet) -> Result<()> {
        for pair in &self.disallowed {
            for n in pair {
                if !set.blendshapes.contains(n) {
                    bail!(
                        "Reasonable-Array {}: {n:?} is not a target of {}",
                        self.name,
                        set.name
                    );
                }
            }
        }
        Ok(())
    }

    /// Zero the smaller weight of every disallowed pair that is on together
    /// (both above zero). Pairs are applied in file order; on a tie the
    /// second of the pair is zeroed. Targets absent from `w` are left absent.
    pub fn apply(&self, w: &mut BTreeMap<String, f32>) {
        for [a, b] in &self.disallowed {
            let (Some(&wa), Some(&wb)) = (w.get(a), w.get(b)) else {
                continue;
            };
            if wa > 0.0 && wb > 0.0 {
                let loser = if wa >= wb { b } else { a };
                w.insert(loser.clone(), 0.0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_files_load_and_agree() {
        let set = BlendshapeSet::arkit52().unwrap();
        assert_eq!(set.blendshapes.len(), 52);
        let ra = ReasonableArray::default_array().unwrap();
        ra.check_against(&set).unwrap();
        let bad = r#"{"name":"x","disallowed":[["eyeBlinkLeft"]]}"#;
        assert!(ReasonableArray::from_json(bad).is_err());
        let typo = ReasonableArray::from_json(
            r#"{"name":"x","disallowed":[["eyeBlinkLeft","eyeWidLeft"]]}"#,
        )
        .unwrap();
        assert!(typo.check_against(&set).is_err());
    }

    #[test]
    fn reasonable_array_zeroes_the_smaller_of_a_pair_that_is_on_together() {
        let ra = ReasonableArray::from_json(
            r#"{"name":"t","disallowed":[["jawLeft","jawRight"],["mouthClose","jawOpen"],["a","b"]]}"#,
        )
        .unwrap();
        let mut w: BTreeMap<String, f32> = [
            ("jawLeft", 0.2),
            ("jawRight", 0.7),
            ("mouthClose", 0.0),
            ("jawOpen", 0.9),
            ("a", 0.5),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        ra.apply(&mut w);
        assert_eq!(w["jawLeft"], 0.0);
        assert_eq!(w["jawRight"], 0.7);
        // A pair with one side off is allowed; a missing target stays missing.
        assert_eq!(w["jawOpen"], 0.9);
        assert_eq!(w["a"], 0.5);
        assert!(!w.contains_key("b"));
    }
}

//! The character in landmark space (paper §3.3): a terminal tool renders no
//! meshes, so what the paper gets by rendering its character and detecting
//! the landmarks on the render, this gets by posing the character's 68
//! landmark points directly. A character file holds the neutral 3-D positions
//! of the 68 iBUG landmarks, one 3-D delta of those points per blendshape
//! target (linear blendshapes: posed = neutral + sum of weight x delta), and
//! the character's Reasonable-Array.
//!
//! Axes: x toward the character's left (the image's right when it faces the
//! camera), y up, z out of the face toward the viewer; millimetres.
//!
//! - [`default_rig`]: the default character's targets, built from rules;
//! - [`gltf`]: a character from a glTF mesh with morph targets;
//! - [`similarity`]: the landmark-similarity metric (§4.3.3).

#![warn(missing_docs)]

pub mod default_rig;
pub mod fit;
pub mod gltf;
pub mod similarity;
pub mod synth;

use anyhow::{anyhow, bail, Context, Result};
use facereel_core::schema::Schema;
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::path::Path;

/// The schema of a character file.
pub(crate) const CHARACTER_SCHEMA: &str = include_str!("../../../schemas/character.schema.json");

/// The character shipped in `models/character-default.json`.
pub(crate) const DEFAULT_CHARACTER_JSON: &str =
    include_str!("../../../models/character-default.json");

/// Number of landmarks a character carries (iBUG 68).
pub const LANDMARKS: usize = 68;

/// A 3-D point or delta, in the character's units.
pub type P3 = [f32; 3];

/// One target of the character: how far it moves each landmark at weight 1.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Blendshape {
    /// The target's name (`jawOpen`).
    pub name: String,
    /// What it does, in words.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub description: String,
    /// One 3-D delta per landmark.
    pub deltas: Vec<P3>,
}

/// A character in landmark space (a character file).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Character {
    /// Its name.
    pub name: String,
    /// Where it comes from.
    #[serde(default)]
    pub source: String,
    /// The coordinates' unit (`mm`).
    pub units: String,
    /// The 68 landmarks of the neutral face.
    pub neutral: Vec<P3>,
    /// Its targets, in output order.
    pub blendshapes: Vec<Blendshape>,
    /// Its Reasonable-Array: pairs of targets never on together.
    pub disallowed: Vec<[String; 2]>,
}

impl Character {
    /// The default character (`models/character-default.json`).
    pub fn default_character() -> Result<Character> {
        Self::from_json(DEFAULT_CHARACTER_JSON, "models/character-default.json")
    }

    /// Read and check a character file; `what` names it in errors.
    pub fn from_json(text: &str, what: &str) -> Result<Character> {
        let json: serde_json::Value = serde_json::from_str(text).map_err(|e| {
            anyhow!("character file {what} is not JSON ({e}); a character file is JSON, see schemas/character.schema.json")
        })?;
        let schema = Schema::compile(CHARACTER_SCHEMA, "schemas/character.schema.json")?;
        let errors = schema.violations(&json, 5);
        if !errors.is_empty() {
            bail!(
                "character file {what} does not match schemas/character.schema.json: {} (fix the field named; `facereel character validate FILE` checks a file)",
                errors.join("; ")
            );
        }
        let c: Character =
            serde_json::from_value(json).with_context(|| format!("character file {what}"))?;
        c.check()
            .with_context(|| format!("character file {what}"))?;
        Ok(c)
    }

    /// Read and check a character file; errors name it.
    pub fn load(path: &Path) -> Result<Character> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read character file {}", path.display()))?;
        Self::from_json(&text, &path.display().to_string())
    }

    /// What the schema cannot say: unique names, pairs naming real targets, finite numbers.
    pub fn check(&self) -> Result<()> {
        if self.neutral.len() != LANDMARKS {
            bail!(
                "neutral has {} points; it needs the {LANDMARKS} iBUG landmarks",
                self.neutral.len()
            );
        }
        let finite = |p: &P3| p.iter().all(|v| v.is_finite());
        if let Some(i) = self.neutral.iter().position(|p| !finite(p)) {
            bail!("neutral[{i}] is not a finite number");
        }
        let mut names = BTreeSet::new();
        for (k, b) in self.blendshapes.iter().enumerate() {
            if !names.insert(b.name.as_str()) {
                bail!(
                    "blendshapes[{k}]: the name {:?} is used twice; every target needs its own name",
                    b.name
                );
            }
            if b.deltas.len() != LANDMARKS {
                bail!(
                    "blendshapes[{k}] ({}): deltas has {} points; it needs one per landmark ({LANDMARKS})",
                    b.name,
                    b.deltas.len()
                );
            }
            if let Some(i) = b.deltas.iter().position(|p| !finite(p)) {
                bail!("blendshapes[{k}] ({}): deltas[{i}] is not finite", b.name);
            }
        }
        for (k, [a, b]) in self.disallowed.iter().enumerate() {
            for n in [a, b] {
                if !names.contains(n.as_str()) {
                    bail!(
                        "disallowed[{k}]: {n:?} is not a blendshape of this character (targets: {})",
                        short_list(self.names())
                    );
                }
            }
            if a == b {
                bail!("disallowed[{k}]: a pair needs two different targets, not {a:?} twice");
            }
        }
        Ok(())
    }

    /// The targets' names, in order.
    pub fn names(&self) -> Vec<&str> {
        self.blendshapes.iter().map(|b| b.name.as_str()).collect()
    }

    /// The position of target `name`.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.blendshapes.iter().position(|b| b.name == name)
    }

    /// SHA-256 of the canonical JSON: two files with the same content (any
    /// spacing) have one hash, and a data set records which character made it.
    pub fn hash(&self) -> String {
        let bytes = serde_json::to_vec(self).unwrap_or_default();
        facereel_core::hash::sha256_hex(&bytes)
    }

    /// `allowed[i][j]`: targets i and j may be on together.
    pub fn allowed_matrix(&self) -> Vec<Vec<bool>> {
        let n = self.blendshapes.len();
        let mut m = vec![vec![true; n]; n];
        for [a, b] in &self.disallowed {
            if let (Some(i), Some(j)) = (self.index(a), self.index(b)) {
                m[i][j] = false;
                m[j][i] = false;
            }
        }
        m
    }

    /// The 68 points posed with `weights` (one per blendshape, in file order).
    pub fn pose(&self, weights: &[f32]) -> Result<Vec<P3>> {
        if weights.len() != self.blendshapes.len() {
            bail!(
                "{} weights for a character with {} targets",
                weights.len(),
                self.blendshapes.len()
            );
        }
        let mut out = self.neutral.clone();
        for (w, b) in weights.iter().zip(&self.blendshapes) {
            if *w == 0.0 {
                continue;
            }
            for (p, d) in out.iter_mut().zip(&b.deltas) {
                for k in 0..3 {
                    p[k] += w * d[k];
                }
            }
        }
        Ok(out)
    }

    /// The JSON written to a file (one point per line, so diffs stay readable).
    pub fn to_pretty_json(&self) -> String {
        let pts = |v: &[P3], indent: &str| -> String {
            let rows: Vec<String> = v
                .iter()
                .map(|p| format!("{indent}[{}, {}, {}]", num(p[0]), num(p[1]), num(p[2])))
                .collect();
            format!("[\n{}\n{}]", rows.join(",\n"), &indent[..indent.len() - 2])
        };
        let s = |t: &str| serde_json::to_string(t).unwrap_or_default();
        let mut out = String::from("{\n");
        out.push_str(&format!(" \"name\": {},\n", s(&self.name)));
        out.push_str(&format!(" \"source\": {},\n", s(&self.source)));
        out.push_str(&format!(" \"units\": {},\n", s(&self.units)));
        out.push_str(&format!(" \"neutral\": {},\n", pts(&self.neutral, "  ")));
        out.push_str(" \"blendshapes\": [\n");
        let shapes: Vec<String> = self
            .blendshapes
            .iter()
            .map(|b| {
                let desc = if b.description.is_empty() {
                    String::new()
                } else {
                    format!("   \"description\": {},\n", s(&b.description))
                };
                format!(
                    "  {{\n   \"name\": {},\n{desc}   \"deltas\": {}\n  }}",
                    s(&b.name),
                    pts(&b.deltas, "     ")
                )
            })
            .collect();
        out.push_str(&shapes.join(",\n"));
        out.push_str("\n ],\n \"disallowed\": [\n");
        let pairs: Vec<String> = self
            .disallowed
            .iter()
            .map(|[a, b]| format!("  [{}, {}]", s(a), s(b)))
            .collect();
        out.push_str(&pairs.join(",\n"));
        out.push_str("\n ]\n}\n");
        out
    }
}

/// A number with at most 4 decimals and no trailing zeros (0.1 um is below any landmark's precision).
fn num(v: f32) -> String {
    let r = (v as f64 * 1e4).round() / 1e4;
    let r = if r == 0.0 { 0.0 } else { r };
    let s = format!("{r:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    s.to_string()
}

fn short_list(names: Vec<&str>) -> String {
    if names.len() <= 8 {
        names.join(", ")
    } else {
        format!("{}, ... ({} in all)", names[..8].join(", "), names.len())
    }
}

/// iBUG 68 regions, by the index ranges every 68-point tool uses. "Right"
/// and "left" are the subject's own: the right brow is on the image's left.
pub fn region_of(i: usize) -> &'static str {
    match i {
        0..=16 => "jaw",
        17..=21 => "brow-right",
        22..=26 => "brow-left",
        27..=30 => "nose",
        31..=35 => "nostril",
        36..=41 => "eye-right",
        42..=47 => "eye-left",
        48..=59 => "lips-outer",
        _ => "lips-inner",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_character_loads_and_poses_linearly() {
        let c = Character::default_character().unwrap();
        assert_eq!(c.neutral.len(), 68);
        let n = c.blendshapes.len();
        assert!(n >= 62, "{n} targets");
        assert_eq!(c.pose(&vec![0.0; n]).unwrap(), c.neutral);
        let j = c.index("jawOpen").unwrap();
        let mut w = vec![0.0; n];
        w[j] = 0.5;
        let half = c.pose(&w).unwrap();
        w[j] = 1.0;
        let full = c.pose(&w).unwrap();
        for i in 0..68 {
            for k in 0..3 {
                let d = c.blendshapes[j].deltas[i][k];
                assert!((half[i][k] - c.neutral[i][k] - 0.5 * d).abs() < 1e-4);
                assert!((full[i][k] - c.neutral[i][k] - d).abs() < 1e-4);
            }
        }
        assert!(c.pose(&[0.0]).is_err());
        let m = c.allowed_matrix();
        let (a, b) = (c.index("jawLeft").unwrap(), c.index("jawRight").unwrap());
        assert!(!m[a][b] && !m[b][a] && m[a][a]);
    }

    #[test]
    fn bad_files_say_which_field() {
        let good = Character::default_character().unwrap();
        let err = |c: &Character| {
            let e = Character::from_json(&serde_json::to_string(c).unwrap(), "t.json").unwrap_err();
            format!("{e:#}")
        };
        let mut c = good.clone();
        c.neutral.pop();
        assert!(err(&c).contains("/neutral"), "{}", err(&c));
        let mut c = good.clone();
        c.blendshapes[3].deltas.truncate(10);
        assert!(err(&c).contains("/blendshapes/3/deltas"), "{}", err(&c));
        let mut c = good.clone();
        c.blendshapes[4].name = c.blendshapes[5].name.clone();
        assert!(err(&c).contains("used twice"), "{}", err(&c));
        let mut c = good.clone();
        c.disallowed.push(["jawOpen".into(), "jawOpn".into()]);
        assert!(
            err(&c).contains("\"jawOpn\" is not a blendshape"),
            "{}",
            err(&c)
        );
        let e = Character::from_json("{not json", "x.json").unwrap_err();
        assert!(e.to_string().contains("not JSON"));
        let e = Character::from_json(r#"{"name":"x"}"#, "x.json").unwrap_err();
        assert!(e.to_string().contains("required"), "{e}");
        // The hash follows the content, not the spacing.
        let again = Character::from_json(&good.to_pretty_json(), "p").unwrap();
        assert_eq!(again.hash(), good.hash());
    }
}

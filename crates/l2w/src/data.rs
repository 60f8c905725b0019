//! Reading a synthetic data set written by `facereel synth` (see
//! `synth::write`), checking it against its manifest, and splitting it.
//!
//! Samples are independent draws, so a split by index is a fair held-out
//! split: the first share trains, the next validates, the last tests. The
//! ratios are written into every model, so its held-out samples can be
//! found again.

use anyhow::{anyhow, bail, Context, Result};
use std::ops::Range;
use std::path::{Path, PathBuf};

use facereel_character::LANDMARKS;

/// A synthetic data set in memory.
#[derive(Clone, Debug)]
pub struct SynthSet {
    /// The set's folder.
    pub dir: PathBuf,
    /// Samples.
    pub count: usize,
    /// Target names, in the character's (and the weights') order.
    pub targets: Vec<String>,
    /// The character's name.
    pub character: String,
    /// The character's hash.
    pub character_hash: String,
    /// SHA-256 of `manifest.json` (which holds the arrays' SHA-256s).
    pub dataset_hash: String,
    /// The seed it was written with.
    pub seed: u64,
    /// Drawn from synthetic identities and written through the neutral
    /// correction (`synth::identity`); sets written before identities
    /// existed have none.
    pub identities: bool,
    /// `[count, 68, 2]` aligned landmarks, template pixels.
    pub landmarks: Vec<f32>,
    /// `[count, targets]`.
    pub weights: Vec<f32>,
}

fn read_array(dir: &Path, entry: &serde_json::Value, want: &[u64]) -> Result<Vec<f32>> {
    let name = entry["path"]
        .as_str()
        .ok_or_else(|| anyhow!("the manifest names no file for an array"))?;
    let shape: Vec<u64> = entry["shape"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_u64()).collect())
        .unwrap_or_default();
    if shape != want {
        bail!("{name}: the manifest says shape {shape:?}, expected {want:?}");
    }
    let path = dir.join(name);
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let n: u64 = want.iter().product();
    if bytes.len() as u64 != n * 4 {
        bail!(
            "{} holds {} bytes, the manifest's shape {want:?} needs {}: the set is damaged or incomplete; write it again with facereel synth",
            path.display(),
            bytes.len(),
            n * 4
        );
    }
    let sha = facereel_core::hash::sha256_hex(&bytes);
    if entry["sha256"].as_str() != Some(sha.as_str()) {
        bail!(
            "{} does not match the SHA-256 in manifest.json: the set was changed after it was written; write it again with facereel synth",
            path.display()
        );
    }
    let v: Vec<f32> = bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if v.iter().any(|x| !x.is_finite()) {
        bail!(
            "{} holds a value that is not a finite number",
            path.display()
        );
    }
    Ok(v)
}

impl SynthSet {
    /// Read a set written by `facereel synth`, its arrays checked against
    /// the manifest's SHA-256s.
    pub fn load(dir: &Path) -> Result<SynthSet> {
        let mpath = dir.join("manifest.json");
        let mbytes = std::fs::read(&mpath).with_context(|| {
            format!(
                "cannot read {}: give a folder written by `facereel synth --out DIR`",
                mpath.display()
            )
        })?;
        let m: serde_json::Value = serde_json::from_slice(&mbytes)
            .with_context(|| format!("{} is not JSON", mpath.display()))?;
        if m["format"] != "facereel-synth" {
            bail!("{} is not a facereel synth manifest", mpath.display());
        }
        let count = m["count"]
            .as_u64()
            .ok_or_else(|| anyhow!("{}: no count", mpath.display()))?;
        let targets: Vec<String> = m["character"]["targets"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        if targets.is_empty() {
            bail!("{}: the manifest lists no targets", mpath.display());
        }
        let t = targets.len() as u64;
        let landmarks = read_array(dir, &m["files"]["landmarks"], &[count, LANDMARKS as u64, 2])?;
        let weights = read_array(dir, &m["files"]["weights"], &[count, t])?;
        Ok(SynthSet {
            dir: dir.to_path_buf(),
            count: count as usize,
            targets,
            character: m["character"]["name"].as_str().unwrap_or("").to_string(),
            character_hash: m["character"]["sha256"].as_str().unwrap_or("").to_string(),
            dataset_hash: facereel_core::hash::sha256_hex(&mbytes),
            seed: m["seed"].as_u64().unwrap_or(0),
            identities: m["identity"]["kind"] == "drawn",
            landmarks,
            weights,
        })
    }

    /// Sample `i`'s 68 aligned landmarks, x then y.
    pub fn sample_landmarks(&self, i: usize) -> &[f32] {
        &self.landmarks[i * LANDMARKS * 2..(i + 1) * LANDMARKS * 2]
    }

    /// Sample `i`'s weights, in target order.
    pub fn sample_weights(&self, i: usize) -> &[f32] {
        let t = self.targets.len();
        &self.weights[i * t..(i + 1) * t]
    }
}

/// Train, validation and test index ranges of `count` samples for `ratios`
/// (three non-negative shares summing to 1).
pub fn split(count: usize, ratios: [f64; 3]) -> Result<[Range<usize>; 3]> {
    let sum: f64 = ratios.iter().sum();
    if ratios.iter().any(|r| !(r.is_finite() && *r >= 0.0)) || (sum - 1.0).abs() > 1e-6 {
        bail!("--ratios must be three non-negative shares summing to 1, e.g. 0.8,0.1,0.1");
    }
    let a = (count as f64 * ratios[0]).round() as usize;
    let b = ((count as f64 * (ratios[0] + ratios[1])).round() as usize).min(count);
    if a == 0 {
        bail!("the train split of {count} samples is empty: write more samples or raise the train share");
    }
    Ok([0..a, a..b, b..count])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_by_index() {
        let [a, b, c] = split(100, [0.8, 0.1, 0.1]).unwrap();
        assert_eq!((a, b, c), (0..80, 80..90, 90..100));
        assert!(split(100, [0.8, 0.1, 0.2]).is_err());
        assert!(split(1, [0.1, 0.0, 0.9]).is_err());
    }
}

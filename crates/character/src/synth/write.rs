//! Writing a synthetic data set: three little-endian float32 arrays and a
//! manifest (`schemas/synth-dataset.schema.json`), written into a temporary
//! folder beside the target and renamed into place when complete, so an
//! interrupted run leaves nothing under the target's name. No timestamps:
//! the same seed and inputs give byte-identical files.
//!
//! ```text
//! DIR/manifest.json    what made the set: seed, count, character and its hash, poses, camera, noise
//! DIR/landmarks.f32    [count, 68, 2]  aligned landmarks, template pixels (128x128 frame), x then y
//! DIR/weights.f32      [count, targets] blendshape weights in [0, 1], the character's order
//! DIR/poses.f32        [count, 3]      yaw, pitch, roll drawn for the sample (degrees)
//! ```
//!
//! numpy reads them with `np.fromfile(p, "<f4").reshape(shape)`.

use anyhow::{bail, Context, Result};
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::{Generator, PoseSource, MAX_ACTIVE};

/// The schema of a synthetic data set's `manifest.json`.
pub const MANIFEST_SCHEMA: &str = include_str!("../../../../schemas/synth-dataset.schema.json");

/// One array file of a set, as its manifest lists it.
#[derive(Serialize, Debug, Clone)]
pub struct ArrayFile {
    /// Its path inside the set.
    pub path: String,
    /// Element type (`float32`).
    pub dtype: String,
    /// Dimensions.
    pub shape: Vec<u64>,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
}

/// What `facereel synth` wrote.
#[derive(Serialize, Debug, Clone)]
pub struct Outcome {
    /// The set's folder.
    pub out: PathBuf,
    /// Samples written.
    pub samples: u64,
    /// The seed.
    pub seed: u64,
    /// The character's name.
    pub character: String,
    /// The character's hash.
    pub character_hash: String,
    /// Targets per sample.
    pub targets: usize,
    /// Where the poses came from, in words.
    pub pose_source: String,
    /// How many samples have 0, 1, ... 5 targets on.
    /// Index k: samples with k targets on (0..=5 for the paper's
    /// expressions; measured ones can have more).
    pub active_counts: Vec<u64>,
    /// The array files.
    pub files: Vec<ArrayFile>,
}

struct ArrayWriter {
    w: BufWriter<File>,
    h: Sha256,
    name: String,
}

impl ArrayWriter {
    fn create(dir: &Path, name: &str) -> Result<ArrayWriter> {
        let f = File::create(dir.join(name))
            .with_context(|| format!("cannot create {}", dir.join(name).display()))?;
        Ok(ArrayWriter {
            w: BufWriter::new(f),
            h: Sha256::new(),
            name: name.into(),
        })
    }
    fn put(&mut self, v: f32) -> Result<()> {
        let b = v.to_le_bytes();
        self.h.update(b);
        self.w.write_all(&b)?;
        Ok(())
    }
    fn finish(self, shape: Vec<u64>) -> Result<ArrayFile> {
        let f = self.w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        Ok(ArrayFile {
            path: self.name,
            dtype: "<f4".into(),
            shape,
            sha256: facereel_core::hash::hex(&self.h.finalize()),
        })
    }
}

/// Where the poses and the landmark noise of a set came from, in words,
/// for its manifest.
#[derive(Clone, Copy, Debug)]
pub struct Sources<'a> {
    /// Where the poses came from.
    pub pose: &'a str,
    /// Where the noise level came from.
    pub noise: &'a str,
}

/// Generate `count` samples with `seed` into `out`.
pub fn write(
    gen: &Generator,
    out: &Path,
    count: u64,
    seed: u64,
    force: bool,
    from: Sources,
    progress: &mut dyn FnMut(u64),
) -> Result<Outcome> {
    if count == 0 {
        bail!("--samples must be at least 1");
    }
    let occupied = match std::fs::read_dir(out) {
        Ok(mut rd) => rd.next().is_some(),
        Err(_) if out.exists() => bail!(
            "{} exists and is not a folder; choose another --out",
            out.display()
        ),
        Err(_) => false,
    };
    if occupied && !force {
        bail!(
            "{} is not empty; choose another --out or pass --force to replace it once the new set is complete",
            out.display()
        );
    }
    out.file_name()
        .ok_or_else(|| anyhow::anyhow!("--out {} has no folder name", out.display()))?;
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !parent.is_dir() {
        bail!("{} does not exist: create it first", parent.display());
    }
    let (files, active_counts) = facereel_core::atomic::write_dir(out, |tmp| {
        write_into(gen, tmp, count, seed, from, progress)
    })?;
    Ok(Outcome {
        out: out.to_path_buf(),
        samples: count,
        seed,
        character: gen.character.name.clone(),
        character_hash: gen.character.hash(),
        targets: gen.character.blendshapes.len(),
        pose_source: match gen.poses {
            PoseSource::Catalog { .. } => "catalog".into(),
            PoseSource::Default { .. } => "default".into(),
        },
        active_counts,
        files,
    })
}

fn write_into(
    gen: &Generator,
    dir: &Path,
    count: u64,
    seed: u64,
    from: Sources,
    progress: &mut dyn FnMut(u64),
) -> Result<(Vec<ArrayFile>, Vec<u64>)> {
    let targets = gen.character.blendshapes.len() as u64;
    let mut lm = ArrayWriter::create(dir, "landmarks.f32")?;
    let mut wt = ArrayWriter::create(dir, "weights.f32")?;
    let mut ps = ArrayWriter::create(dir, "poses.f32")?;
    let mut active = vec![0u64; MAX_ACTIVE + 1];
    for i in 0..count {
        let s = gen.sample(seed, i)?;
        for p in &s.aligned {
            lm.put(p[0])?;
            lm.put(p[1])?;
        }
        for w in &s.weights {
            wt.put(*w)?;
        }
        for v in s.pose {
            ps.put(v)?;
        }
        let on = s.weights.iter().filter(|w| **w > 0.0).count();
        if active.len() <= on {
            active.resize(on + 1, 0);
        }
        active[on] += 1;
        if (i + 1) % 256 == 0 || i + 1 == count {
            progress(i + 1);
        }
    }
    let files = vec![
        lm.finish(vec![count, 68, 2])?,
        wt.finish(vec![count, targets])?,
        ps.finish(vec![count, 3])?,
    ];
    let template_sha =
        facereel_core::hash::sha256_hex(include_bytes!("../../../../models/template68.json"));
    let pose = match &gen.poses {
        PoseSource::Catalog { poses, mean, std } => serde_json::json!({
            "kind": "catalog",
            "from": from.pose,
            "frames": poses.len(),
            "sampling": "each sample takes the pose of one face record, drawn uniformly",
            "mean_deg": mean,
            "std_deg": std,
        }),
        PoseSource::Default { mean, std } => serde_json::json!({
            "kind": "default",
            "from": from.pose,
            "sampling": "independent Gaussians per axis, clipped at 2.5 standard deviations",
            "mean_deg": mean,
            "std_deg": std,
        }),
    };
    let manifest = serde_json::json!({
        "format": "facereel-synth",
        "version": 1,
        "facereel": env!("CARGO_PKG_VERSION"),
        "seed": seed,
        "count": count,
        "character": {
            "name": gen.character.name,
            "sha256": gen.character.hash(),
            "source": gen.character.source,
            "targets": gen.character.names(),
            "disallowed_pairs": gen.character.disallowed.len(),
        },
        "template": {"file": "models/template68.json", "sha256": template_sha, "frame": [128, 128]},
        "expression": {
            "max_active": MAX_ACTIVE,
            "active_count": "uniform in 0..=5",
            "weight": "uniform in (0, 1]",
            "reasonable_array": "every pair of active targets is allowed by the character's disallowed pairs",
            "active_counts": active,
            "measured": match &gen.expressions {
                Some(p) => serde_json::json!({
                    "share": 0.5,
                    "faces": p.len(),
                    "model": "half the samples (their own random stream) take the per-frame fit's weights of one real face of the catalog, measured from its actor's neutral, each weight scaled by a factor uniform in 0.8..1.2; of a disallowed pair both on, the weaker is set to 0. max_active and the rules above hold for the other half",
                }),
                None => serde_json::Value::Null,
            },
        },
        "pose": pose,
        "pose_gain": {
            "yaw_pitch_roll": gen.pose_gain,
            "meaning": "the face stage reads a character turned by a degrees as gain x a (its 3-D mean face is not the character's); each drawn angle is divided by its gain before posing, so the face stage reads the synthetic face's pose as drawn. poses.f32 holds the drawn angles",
        },
        "pose_convention": "degrees; yaw > 0 toward the image's left, pitch > 0 up, roll > 0 clockwise on screen; relative to the line of sight (facereel face::pose)",
        "camera": gen.camera,
        "noise": {
            "model": "per landmark, isotropic Gaussian in image pixels; sigma = nme x outer-eye-corner distance x region scale, normalised so the mean point error is nme",
            "nme": gen.noise.nme,
            "from": from.noise,
            "region_scale": {
                "jaw 0-16": gen.noise.region_scale[0],
                "brows 17-26": gen.noise.region_scale[1],
                "nose 27-35": gen.noise.region_scale[2],
                "eyes 36-47": gen.noise.region_scale[3],
                "mouth 48-67": gen.noise.region_scale[4],
            },
        },
        "alignment": "least-squares similarity (face::align::Similarity::fit) of the noisy image points onto the template, as for real landmarks",
        "identity": match &gen.identities {
            Some(i) => serde_json::json!({
                "kind": "drawn",
                "model": "per sample, the character's neutral reshaped per region (scale along x and y about the region's centre, a shift) and per point, Gaussian with these RMS spreads (template px; log scale); landmarks.f32 holds the aligned points minus the person's neutral (at rest, at the mean head pose, plus the estimate's error) plus the character's, as the solvers give the network",
                "spreads": i,
            }),
            None => serde_json::json!({"kind": "off", "model": "the character's own face; landmarks.f32 holds the aligned points"}),
        },
        "files": {
            "landmarks": files[0],
            "weights": files[1],
            "poses": files[2],
        },
    });
    let text = serde_json::to_string_pretty(&manifest)? + "\n";
    std::fs::write(dir.join("manifest.json"), text)?;
    Ok((files, active))
}

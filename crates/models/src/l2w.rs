//! Running a trained landmarks-to-weights model through ONNX Runtime.
//!
//! ```no_run
//! # fn main() -> anyhow::Result<()> {
//! use facereel_models::l2w::Landmarks2Weights;
//! let mut net = Landmarks2Weights::load(std::path::Path::new("models/l2w-default.onnx"))?;
//! let aligned = [[64.0f32; 2]; 68]; // facereel::l2w::aligned_landmarks(&record)?
//! let weights = net.predict(&aligned)?; // target name -> weight in (0, 1)
//! # let _ = weights; Ok(()) }
//! ```

use anyhow::{anyhow, bail, Context, Result};
use ort::session::Session;
use ort::value::TensorRef;
use std::collections::BTreeMap;
use std::path::Path;

use crate::infer::{metadata, open_session, KIND_KEY};
use facereel_core::ort_env;
use facereel_dataset::kind::AnyKind;

/// Aligned landmarks of one face: the 68 iBUG points in template pixels.
pub type Aligned = [[f32; 2]; 68];

/// Metadata key: the targets, a JSON array of names in output order.
pub const TARGETS_KEY: &str = "facereel.targets";
/// Metadata key: the SHA-256 of the character file the model was trained for.
pub const CHARACTER_HASH_KEY: &str = "facereel.character_hash";

/// A landmarks-to-weights model open in ONNX Runtime, with its targets.
pub struct Landmarks2Weights {
    session: Session,
    targets: Vec<String>,
    meta: BTreeMap<String, String>,
    input: Vec<f32>,
    path: std::path::PathBuf,
}

/// The targets an l2w model declares, checked against its output shape.
/// A model that is not an l2w model is refused, saying what it is.
pub fn check(session: &Session, path: &Path) -> Result<Vec<String>> {
    let meta = metadata(session)?;
    if let Some(k) = meta.get(KIND_KEY) {
        if k != "l2w" {
            bail!(
                "{} is a {k} model (metadata {KIND_KEY}), not an l2w (landmarks-to-weights) model",
                path.display()
            );
        }
    }
    ort_env::check_shapes(session, path, AnyKind::L2w.spec())?;
    let targets: Vec<String> = meta
        .get(TARGETS_KEY)
        .and_then(|t| serde_json::from_str(t).ok())
        .ok_or_else(|| {
            anyhow!(
                "{} names no targets (metadata {TARGETS_KEY}): give a model written by `facereel train l2w`",
                path.display()
            )
        })?;
    if let Some(ort::value::ValueType::Tensor { shape, .. }) =
        session.outputs().first().map(|o| o.dtype())
    {
        if let Some(&d) = shape.get(1) {
            if d >= 0 && d as usize != targets.len() {
                bail!(
                    "{} gives {d} weights but names {} targets: the file is damaged",
                    path.display(),
                    targets.len()
                );
            }
        }
    }
    Ok(targets)
}

impl Landmarks2Weights {
    /// Load with one ONNX Runtime thread (one frame at a time is what the
    /// retarget runtime does; more threads only add overhead for a net this small).
    pub fn load(path: &Path) -> Result<Landmarks2Weights> {
        Self::load_with_threads(path, 1)
    }

    /// [`Landmarks2Weights::load`] with `threads` intra-op threads.
    pub(crate) fn load_with_threads(path: &Path, threads: usize) -> Result<Landmarks2Weights> {
        let session = open_session(path, threads)?;
        let targets = check(&session, path)?;
        let meta = metadata(&session)?;
        let mut m = Landmarks2Weights {
            session,
            targets,
            meta,
            input: Vec::new(),
            path: path.to_path_buf(),
        };
        // A probe face (the unit circle): any non-finite weight refuses the model.
        let probe: Aligned = std::array::from_fn(|i| {
            let a = i as f32 / 68.0 * std::f32::consts::TAU;
            [a.cos() * 0.5, a.sin() * 0.5]
        });
        m.predict_batch(&[probe])
            .map_err(|e| e.context(format!("model {} fails its probe face", path.display())))?;
        Ok(m)
    }

    /// Target names, in output order.
    pub fn targets(&self) -> &[String] {
        &self.targets
    }

    /// The character the model was trained for (its file's SHA-256), if recorded.
    pub fn character_hash(&self) -> Option<&str> {
        self.meta.get(CHARACTER_HASH_KEY).map(String::as_str)
    }

    /// All `metadata_props`.
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.meta
    }

    /// Weights for a batch of faces, each in [`targets`](Self::targets) order.
    pub fn predict_batch(&mut self, faces: &[Aligned]) -> Result<Vec<Vec<f32>>> {
        if faces.is_empty() {
            return Ok(Vec::new());
        }
        self.input.clear();
        for f in faces {
            for p in f {
                if !(p[0].is_finite() && p[1].is_finite()) {
                    bail!("an aligned landmark is not a finite number");
                }
                self.input.extend_from_slice(p);
            }
        }
        let n = faces.len();
        let outputs = self
            .session
            .run(ort::inputs![TensorRef::from_array_view((
                [n, 68, 2],
                &self.input[..]
            ))?])
            .context("landmarks-to-weights inference failed")?;
        let (_, raw) = outputs[0]
            .try_extract_tensor::<f32>()
            .context("landmarks-to-weights output")?;
        let t = self.targets.len();
        if raw.len() != n * t {
            bail!(
                "the model returned {} values for {n} faces of {t} targets",
                raw.len()
            );
        }
        if let Some(i) = raw.iter().position(|v| !v.is_finite()) {
            bail!(
                "model {} gave a non-finite weight ({}) for target {:?}: its weights are \
                 damaged or overflow; train or copy it again",
                self.path.display(),
                raw[i],
                self.targets.get(i % t).map(String::as_str).unwrap_or("?")
            );
        }
        Ok(raw.chunks_exact(t).map(<[f32]>::to_vec).collect())
    }

    /// Weights of one face, by target name.
    pub fn predict(&mut self, aligned: &Aligned) -> Result<BTreeMap<String, f32>> {
        let w = self.predict_batch(std::slice::from_ref(aligned))?;
        Ok(self
            .targets
            .iter()
            .cloned()
            .zip(w[0].iter().copied())
            .collect())
    }
}

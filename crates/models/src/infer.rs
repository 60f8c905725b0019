//! Running a classifier model through ONNX Runtime: load with its kind's
//! shape check, feed batches of u8 crops, read `[n, 2]` outputs.

use anyhow::{anyhow, bail, Context, Result};
use ort::session::Session;
use ort::value::TensorRef;
use std::collections::BTreeMap;
use std::path::Path;

use facereel_core::ort_env;
use facereel_dataset::kind::ModelKind;

/// Metadata key naming the model kind.
pub const KIND_KEY: &str = "facereel.kind";
/// The actors and labels a model was trained on (JSON: `actors` and
/// `labels`, each name to its training frames).
pub const TRAINED_ON_KEY: &str = "facereel.trained_on";
/// Metadata key of the split rules a model was trained with: JSON with
/// `split_by`, `ratios` and `seed`, as `facereel export` takes them.
pub const SPLIT_KEY: &str = "facereel.split";

/// A blink or puff/sneer classifier open in ONNX Runtime, with its input
/// buffer kept between batches.
pub struct Classifier {
    /// What it classifies, read from its metadata or given when loading.
    pub kind: ModelKind,
    session: Session,
    input: Vec<f32>,
    path: std::path::PathBuf,
}

/// Read an ONNX file's `metadata_props` (ort's custom metadata).
pub fn metadata(session: &Session) -> Result<BTreeMap<String, String>> {
    let meta = session
        .metadata()
        .map_err(|e| anyhow!("cannot read the model's metadata: {e}"))?;
    let keys = meta
        .custom_keys()
        .map_err(|e| anyhow!("cannot read the model's metadata keys: {e}"))?;
    Ok(keys
        .into_iter()
        .filter_map(|k| meta.custom(&k).map(|v| (k, v)))
        .collect())
}

/// That `path` names a file: a folder or a missing file is an error saying so.
pub fn check_model_path(path: &Path) -> Result<()> {
    if path.is_dir() {
        bail!(
            "model {} is a folder: give the .onnx file (`facereel models list --dir {}` lists them)",
            path.display(),
            facereel_core::text::shell_quote(&path.display().to_string())
        );
    }
    if !path.is_file() {
        bail!("model {} does not exist", path.display());
    }
    Ok(())
}

/// Open `path` as an ONNX session; a file that is not ONNX, or whose stored
/// weights hold a NaN or an infinity, is an error saying so.
pub fn open_session(path: &Path, threads: usize) -> Result<Session> {
    check_model_path(path)?;
    let bytes =
        std::fs::read(path).map_err(|e| anyhow!("cannot read model {}: {e}", path.display()))?;
    super::weights::check_finite(&bytes)
        .map_err(|e| anyhow!("model {} is broken: {e:#}", path.display()))?;
    let mut b = ort_env::session_builder_with_threads(threads)?;
    b.commit_from_file(path).map_err(|e| {
        anyhow!(
            "{} is not a loadable ONNX model ({e}); give a model written by `facereel train`",
            path.display()
        )
    })
}

/// The kind a model declares in its metadata, if any.
pub(crate) fn declared_kind(meta: &BTreeMap<String, String>) -> Result<Option<ModelKind>> {
    meta.get(KIND_KEY).map(|k| ModelKind::parse(k)).transpose()
}

/// The smallest and largest value each output of `model` (serialized ONNX
/// taking `kind`'s input) takes over `n` crops of u8 pixels, run `batch`
/// crops at a time on two threads: the calibration of a quantised copy,
/// whose extra outputs are the tensors to quantise.
pub fn output_ranges(
    model: &[u8],
    kind: ModelKind,
    pixels: &[u8],
    n: usize,
    batch: usize,
) -> Result<Vec<(f32, f32)>> {
    let len = kind.input_len();
    if pixels.len() != n * len || n == 0 {
        bail!(
            "{} pixels for {n} calibration samples of {len}",
            pixels.len()
        );
    }
    let mut session = ort_env::session_builder_with_threads(2)?
        .commit_from_memory(model)
        .map_err(|e| anyhow!("cannot load the calibration model: {e}"))?;
    let [c, h, w] = kind.input_chw();
    let mut ranges: Vec<(f32, f32)> = Vec::new();
    let mut input = Vec::new();
    for chunk in pixels.chunks(batch.max(1) * len) {
        let m = chunk.len() / len;
        input.clear();
        input.extend(chunk.iter().map(|&p| p as f32 / 255.0));
        let outputs = session
            .run(ort::inputs![TensorRef::from_array_view((
                [m, c, h, w],
                &input[..]
            ))?])
            .context("calibration inference failed")?;
        if ranges.is_empty() {
            ranges = vec![(f32::INFINITY, f32::NEG_INFINITY); outputs.len()];
        }
        for (i, r) in ranges.iter_mut().enumerate() {
            let (_, v) = outputs[i]
                .try_extract_tensor::<f32>()
                .with_context(|| format!("calibration output {i}"))?;
            for &x in v {
                r.0 = r.0.min(x);
                r.1 = r.1.max(x);
            }
        }
    }
    Ok(ranges)
}

impl Classifier {
    /// Load `path` as a model of `kind` (or of the kind its metadata names),
    /// refusing it, with expected and found shapes, when it does not fit.
    pub fn load(path: &Path, kind: Option<ModelKind>, threads: usize) -> Result<Classifier> {
        let session = open_session(path, threads)?;
        let meta = metadata(&session)?;
        let declared = declared_kind(&meta)
            .with_context(|| format!("{}: bad {KIND_KEY} metadata", path.display()))?;
        let kind = match (kind, declared) {
            (Some(k), Some(d)) if k != d => bail!(
                "{} is a {d} model (metadata {KIND_KEY}), not a {k} model",
                path.display()
            ),
            (Some(k), _) | (None, Some(k)) => k,
            (None, None) => bail!(
                "{} does not say what kind of model it is (no {KIND_KEY} metadata): pass --kind blink or --kind special",
                path.display()
            ),
        };
        ort_env::check_shapes(&session, path, kind.spec())?;
        let mut c = Classifier {
            kind,
            session,
            input: Vec::new(),
            path: path.to_path_buf(),
        };
        c.probe()?;
        Ok(c)
    }

    /// Run a probe batch (black, mid-grey, white and a ramp) and refuse the
    /// model when any output is not finite: weights that are finite but
    /// overflow, or damage the weight check cannot see.
    fn probe(&mut self) -> Result<()> {
        let len = self.kind.input_len();
        let mut pixels = Vec::with_capacity(4 * len);
        for fill in [0u8, 128, 255] {
            pixels.extend(std::iter::repeat_n(fill, len));
        }
        pixels.extend((0..len).map(|i| (i * 251 % 256) as u8));
        self.predict(&pixels, 4).map(|_| ()).map_err(|e| {
            e.context(format!(
                "model {} fails its probe batch",
                self.path.display()
            ))
        })
    }

    /// Predictions for `n` samples of u8 pixels laid out as the kind's input
    /// (`n * input_len` values, channels first).
    pub fn predict(&mut self, pixels: &[u8], n: usize) -> Result<Vec<[f32; 2]>> {
        let len = self.kind.input_len();
        if pixels.len() != n * len {
            bail!("{} pixels for {n} samples of {len}", pixels.len());
        }
        if n == 0 {
            return Ok(Vec::new());
        }
        self.input.clear();
        self.input.extend(pixels.iter().map(|&p| p as f32 / 255.0));
        let [c, h, w] = self.kind.input_chw();
        let outputs = self
            .session
            .run(ort::inputs![TensorRef::from_array_view((
                [n, c, h, w],
                &self.input[..]
            ))?])
            .context("classifier inference failed")?;
        let (_, raw) = outputs[0]
            .try_extract_tensor::<f32>()
            .context("classifier output")?;
        if raw.len() != n * 2 {
            bail!(
                "the model returned {} values for {n} samples, expected {}",
                raw.len(),
                n * 2
            );
        }
        if let Some(i) = raw.iter().position(|v| !v.is_finite()) {
            bail!(
                "model {} gave a non-finite output ({}) for sample {} of {n}: its weights are \
                 damaged or overflow; train or copy it again",
                self.path.display(),
                raw[i],
                i / 2
            );
        }
        Ok(raw.chunks_exact(2).map(|p| [p[0], p[1]]).collect())
    }
}

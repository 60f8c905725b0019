//! Finding and describing model files: what `facereel models` lists and the
//! TUI's Models view shows. A file is checked when it is described: one that
//! is not ONNX, or whose shapes do not fit its kind, is reported with the
//! cause (expected against found), never loaded for use.

use anyhow::{bail, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::infer::{metadata, open_session, KIND_KEY};
use facereel_core::ort_env;
use facereel_dataset::kind::AnyKind;

/// What `facereel models` says about one model file.
#[derive(Clone, Debug, Serialize)]
pub struct ModelInfo {
    /// The file.
    pub path: PathBuf,
    /// Its size, bytes.
    pub size: u64,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
    /// Its kind, from its metadata or its shapes; `None` when neither tells.
    pub kind: Option<AnyKind>,
    /// Whether the file can be used as a model of its kind.
    pub ok: bool,
    /// Why it cannot.
    pub error: Option<String>,
    /// It is a model file, but its weights hold a NaN or an infinity, or it
    /// computes non-finite outputs on a probe batch.
    pub broken: bool,
    /// Inputs and outputs as ONNX Runtime reads them.
    pub inputs: Vec<String>,
    /// Outputs as ONNX Runtime reads them.
    pub outputs: Vec<String>,
    /// `metadata_props`; values that are JSON are parsed.
    pub metadata: BTreeMap<String, serde_json::Value>,
}

fn describe(outlets: &[ort::value::Outlet]) -> Vec<String> {
    outlets
        .iter()
        .map(|o| match o.dtype() {
            ort::value::ValueType::Tensor { ty, shape, .. } => {
                format!("{} {ty:?}{:?}", o.name(), &shape[..])
            }
            other => format!("{} {other:?}", o.name()),
        })
        .collect()
}

/// Look at one file. Fails only when it cannot be read at all; a file that
/// is not a usable model comes back with `ok: false` and the cause.
pub fn inspect(path: &Path) -> Result<ModelInfo> {
    let bytes =
        std::fs::read(path).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
    let mut info = ModelInfo {
        path: path.to_path_buf(),
        size: bytes.len() as u64,
        sha256: facereel_core::hash::sha256_hex(&bytes),
        kind: None,
        ok: false,
        error: None,
        broken: false,
        inputs: Vec::new(),
        outputs: Vec::new(),
        metadata: BTreeMap::new(),
    };
    let session = match open_session(path, 1) {
        Ok(s) => s,
        Err(e) => {
            info.error = Some(format!("{e:#}"));
            info.broken = is_broken(&info.error);
            return Ok(info);
        }
    };
    info.inputs = describe(session.inputs());
    info.outputs = describe(session.outputs());
    let meta = metadata(&session)?;
    info.metadata = meta
        .iter()
        .map(|(k, v)| {
            let val =
                serde_json::from_str(v).unwrap_or_else(|_| serde_json::Value::String(v.clone()));
            (k.clone(), val)
        })
        .collect();
    let kinds: Vec<AnyKind> = match meta.get(KIND_KEY).map(|k| AnyKind::parse(k)).transpose() {
        Ok(Some(k)) => vec![k],
        Ok(None) => AnyKind::ALL.to_vec(),
        Err(e) => {
            info.error = Some(format!("{KIND_KEY} metadata: {e:#}"));
            return Ok(info);
        }
    };
    let mut errors = Vec::new();
    for k in &kinds {
        let checked = match k {
            AnyKind::L2w => crate::l2w::check(&session, path).map(|_| ()),
            _ => ort_env::check_shapes(&session, path, k.spec()),
        };
        // Shapes fit: a probe run shows whether it computes finite numbers.
        let checked = checked.and_then(|()| match k {
            AnyKind::L2w => crate::l2w::Landmarks2Weights::load(path).map(|_| ()),
            AnyKind::Classifier(c) => super::infer::Classifier::load(path, Some(*c), 1).map(|_| ()),
        });
        match checked {
            Ok(()) => {
                info.kind = Some(*k);
                info.ok = true;
                return Ok(info);
            }
            Err(e) => errors.push(format!("{e:#}")),
        }
    }
    if kinds.len() == 1 {
        info.kind = Some(kinds[0]);
    }
    info.error = Some(errors.join("; "));
    info.broken = is_broken(&info.error);
    Ok(info)
}

fn is_broken(error: &Option<String>) -> bool {
    error
        .as_deref()
        .is_some_and(|e| e.contains("is broken") || e.contains("non-finite"))
}

/// [`inspect`], as an error when the file is not a usable model.
pub fn check(path: &Path) -> Result<ModelInfo> {
    let info = inspect(path)?;
    if let Some(e) = &info.error {
        bail!("{e}");
    }
    Ok(info)
}

/// The `.onnx` files of a folder, by name. A missing folder holds none.
pub fn model_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => bail!("cannot list {}: {e}", dir.display()),
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_file()
            && p.extension()
                .is_some_and(|x| x.eq_ignore_ascii_case("onnx"))
        {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

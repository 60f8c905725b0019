//! The one ONNX Runtime environment of the process, and the checks every model
//! goes through when it is loaded.
//!
//! ONNX Runtime is a shared library loaded at run time (`ort`'s `load-dynamic`
//! feature). `ort` allows a single environment per process, so every model in
//! this crate opens its session through [`load_session`] (or
//! `session_builder`) rather than calling `ort::init_from` itself.
//!
//! The library is looked up, in order, at: the `ORT_DYLIB_PATH` variable of the
//! running process; the `ORT_DYLIB_PATH` that `.cargo/config.toml` gave the
//! build; `.cache/onnxruntime/libonnxruntime.so` under the working directory;
//! the same under the crate's checkout. A missing or unloadable library is an
//! error that names the path and the setup step, never a panic: `ort` panics
//! when it has to dlopen a library nobody pointed it at, so the path is checked
//! before `ort` sees it.

use anyhow::{anyhow, bail, Context, Result};
use ort::environment::Environment;
use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};
use ort::session::Session;
use ort::value::{Outlet, TensorElementType, ValueType};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Relative place of the library inside a checkout, where `scripts/setup.sh` puts it.
const LOCAL_DYLIB: &str = ".cache/onnxruntime/libonnxruntime.so";

/// Where the ONNX Runtime library is expected, and why that place was chosen.
pub(crate) fn dylib_path() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        // An explicit setting wins, even when it is wrong: silently falling back
        // would hide a misconfiguration.
        let p = PathBuf::from(p);
        if !p.is_file() {
            bail!(
                "ORT_DYLIB_PATH is set to {}, which is not a file: point it at libonnxruntime.so \
                 (`bash scripts/setup.sh` puts one in {LOCAL_DYLIB})",
                p.display()
            );
        }
        return Ok(p);
    }
    let mut tried = Vec::new();
    let mut candidates = Vec::new();
    if let Some(p) = option_env!("ORT_DYLIB_PATH") {
        candidates.push(PathBuf::from(p));
    }
    candidates.push(PathBuf::from(LOCAL_DYLIB));
    candidates.push(crate::checkout_dir().join(LOCAL_DYLIB));
    for c in candidates {
        if c.is_file() {
            return Ok(c);
        }
        tried.push(c.display().to_string());
    }
    bail!(
        "ONNX Runtime library not found (looked at {}): run `bash scripts/setup.sh`, \
         or set ORT_DYLIB_PATH to a libonnxruntime.so of version 1.26 or newer",
        tried.join(", ")
    )
}

/// The process-wide environment, created on first use. A failure is remembered:
/// the library cannot be loaded twice, so later calls report the same cause.
pub(crate) fn environment() -> Result<&'static Environment> {
    static ENV: OnceLock<std::result::Result<Environment, String>> = OnceLock::new();
    ENV.get_or_init(|| {
        let path = dylib_path().map_err(|e| format!("{e:#}"))?;
        let builder = ort::init_from(&path)
            .map_err(|e| format!("cannot load ONNX Runtime from {}: {e}", path.display()))?;
        builder
            .with_name("facereel")
            .build()
            .map_err(|e| format!("cannot create the ONNX Runtime environment: {e}"))
    })
    .as_ref()
    .map_err(|e| anyhow!("{e}"))
}

/// A session builder with this crate's defaults: one intra-op and one inter-op
/// thread, so that decode threads and per-frame models do not fight for the
/// cores (frames are processed in parallel at a higher level, if at all), and
/// full graph optimisation.
pub(crate) fn session_builder() -> Result<SessionBuilder> {
    session_builder_with_threads(1)
}

/// As `session_builder` with `intra` intra-op threads.
pub fn session_builder_with_threads(intra: usize) -> Result<SessionBuilder> {
    let env = environment()?;
    let err = |e: ort::Error<SessionBuilder>| anyhow!("cannot configure the session: {e}");
    Session::builder(env)
        .map_err(|e| anyhow!("cannot create a session builder: {e}"))?
        .with_intra_threads(intra.max(1))
        .map_err(err)?
        .with_inter_threads(1)
        .map_err(err)?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(err)
}

/// Open `path` as a session. `what` names the model in errors ("BlazeFace
/// detector"); a missing file says which setup step provides it.
pub fn load_session(path: &Path, what: &str) -> Result<Session> {
    if !path.is_file() {
        bail!(
            "{what} model {} is missing: `bash scripts/setup.sh` (step scripts/setup.d/20-models.sh) provides it",
            path.display()
        );
    }
    let mut b = session_builder()?;
    b.commit_from_file(path)
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| {
            format!(
                "{} is not a loadable ONNX model for the {what}",
                path.display()
            )
        })
}

/// What one model input or output must look like: its element type is always
/// f32 here; `-1` in `shape` accepts any size in that dimension.
#[derive(Clone, Copy, Debug)]
pub struct TensorSpec {
    /// The dimensions; -1 for any size (the batch).
    pub shape: &'static [i64],
}

/// `inputs` / `outputs`, in the model's order, as the code that feeds and
/// reads the model assumes them.
#[derive(Clone, Copy, Debug)]
pub struct ModelSpec {
    /// What the model is, for errors (`blink classifier`).
    pub what: &'static str,
    /// Its inputs, in order.
    pub inputs: &'static [TensorSpec],
    /// Its outputs, in order.
    pub outputs: &'static [TensorSpec],
}

fn describe(outlets: &[Outlet]) -> String {
    let parts: Vec<String> = outlets
        .iter()
        .map(|o| match o.dtype() {
            ValueType::Tensor { ty, shape, .. } => format!("{} {ty:?}{:?}", o.name(), &shape[..]),
            other => format!("{} {other:?}", o.name()),
        })
        .collect();
    format!("[{}]", parts.join(", "))
}

fn expected(specs: &[TensorSpec]) -> String {
    let parts: Vec<String> = specs
        .iter()
        .map(|s| format!("Float32{:?}", s.shape))
        .collect();
    format!("[{}]", parts.join(", "))
}

fn matches(outlet: &Outlet, spec: &TensorSpec) -> bool {
    match outlet.dtype() {
        ValueType::Tensor { ty, shape, .. } => {
            *ty == TensorElementType::Float32
                && shape.len() == spec.shape.len()
                // A dynamic dimension in the model (-1) accepts what we feed; a
                // -1 in the spec accepts what the model declares.
                && shape
                    .iter()
                    .zip(spec.shape)
                    .all(|(&found, &want)| want < 0 || found < 0 || found == want)
        }
        _ => false,
    }
}

/// Compare a loaded session's inputs and outputs with `spec`; a mismatch is an
/// error naming the model file, what was expected and what was found, so that
/// a wrong or damaged file is refused at load rather than misread per frame.
pub fn check_shapes(session: &Session, path: &Path, spec: &ModelSpec) -> Result<()> {
    let ins = session.inputs();
    let outs = session.outputs();
    let ok = ins.len() == spec.inputs.len()
        && outs.len() == spec.outputs.len()
        && ins.iter().zip(spec.inputs).all(|(o, s)| matches(o, s))
        && outs.iter().zip(spec.outputs).all(|(o, s)| matches(o, s));
    if !ok {
        bail!(
            "{} is not a {} model: expected inputs {} and outputs {}, found inputs {} and outputs {}",
            path.display(),
            spec.what,
            expected(spec.inputs),
            expected(spec.outputs),
            describe(ins),
            describe(outs)
        );
    }
    Ok(())
}

/// [`load_session`] then [`check_shapes`].
pub fn load_checked(path: &Path, spec: &ModelSpec) -> Result<Session> {
    let session = load_session(path, spec.what)?;
    check_shapes(&session, path, spec)?;
    Ok(session)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_model_file_names_the_setup_step() {
        let err = load_session(Path::new("/nonexistent/model.onnx"), "test")
            .err()
            .map(|e| format!("{e:#}"))
            .unwrap_or_default();
        assert!(err.contains("/nonexistent/model.onnx"), "{err}");
        assert!(err.contains("setup"), "{err}");
    }
}

//! Where model files are found. Setup (`scripts/setup.sh`) fetches them into
//! `.cache/models/` of the checkout; `FACEREEL_MODELS` points elsewhere.

use anyhow::{bail, Result};
use std::path::PathBuf;

/// The folder model files are read from.
pub fn dir() -> PathBuf {
    if let Some(d) = std::env::var_os("FACEREEL_MODELS") {
        return PathBuf::from(d);
    }
    let local = PathBuf::from(".cache/models");
    if local.is_dir() {
        return local;
    }
    facereel_core::checkout_dir().join(".cache/models")
}

/// Path of a model file, or an error naming the file and the setup step that provides it.
pub fn require(path: PathBuf, provided_by: &str) -> Result<PathBuf> {
    if !path.is_file() {
        bail!(
            "model file {} is missing: {provided_by} provides it (run `bash scripts/setup.sh`)",
            path.display()
        );
    }
    Ok(path)
}

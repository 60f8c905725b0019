//! What every facereel crate shares: the label set ([`labels`]), the one
//! ONNX Runtime environment of the process ([`ort_env`]), free text on its
//! way to a terminal or a spreadsheet ([`text`]), Ctrl-C as a request to
//! stop ([`interrupt`]), and the one way each of these is done: SHA-256
//! ([`hash`]), JSON Schema checks ([`schema`]) and replacing files and
//! folders whole ([`atomic`]).
//!
//! The pipeline's crates depend on this one and on those before them, never
//! on those after: media -> face -> catalog -> dataset -> models -> eval ->
//! character -> l2w -> retarget, train -> the `facereel` binary.

#![warn(missing_docs)]

pub mod atomic;
pub mod fault;
pub mod hash;
pub mod interrupt;
pub mod labels;
pub mod ort_env;
pub mod schema;
pub mod text;

use std::path::{Path, PathBuf};

/// The checkout this build came from, where setup puts `.cache/` (the face
/// models, ONNX Runtime): the fallback when the binary runs from elsewhere.
pub fn checkout_dir() -> PathBuf {
    // This crate lives at crates/core inside the checkout.
    let here = Path::new(env!("CARGO_MANIFEST_DIR"));
    here.ancestors().nth(2).unwrap_or(here).to_path_buf()
}

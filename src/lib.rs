//! facereel: build and check real-footage data sets for facial-expression
//! retargeting, in the terminal. This crate is the `facereel` binary's
//! command line ([`cli`]) and terminal UI ([`tui`]); the pipeline lives in
//! the workspace's library crates, re-exported here under the names the
//! command line, the tests and the benchmarks use:
//!
//! | here | crate | what |
//! |---|---|---|
//! | [`labels`], [`ort_env`], [`text`], [`interrupt`] | `facereel-core` | shared ground |
//! | [`media`] | `facereel-media` | decoding at 30 fps |
//! | [`face`] | `facereel-face` | detection, landmarks, alignment, iris |
//! | [`catalog`], [`ingest`] | `facereel-catalog` | the SQLite catalog, filling it |
//! | [`dataset`] | `facereel-dataset` | labelled crops, model kinds |
//! | [`models`] | `facereel-models` | ONNX models through ort |
//! | [`eval`] | `facereel-eval` | classifier evaluation |
//! | [`character`], [`synth`] | `facereel-character` | the single character |
//! | [`l2w`] | `facereel-l2w` | landmarks-to-weights data and solver |
//! | [`retarget`] | `facereel-retarget` | weights from faces |
//! | `train` | `facereel-train` | training with burn (feature `train`) |

pub mod cli;
pub mod tui;

pub use facereel_catalog as catalog;
pub use facereel_catalog::ingest;
pub use facereel_character as character;
pub use facereel_character::synth;
pub use facereel_core::{atomic, fault, hash, interrupt, labels, ort_env, schema, text};
pub use facereel_dataset as dataset;
pub use facereel_eval as eval;
pub use facereel_face as face;
pub use facereel_l2w as l2w;
pub use facereel_media as media;
pub use facereel_models as models;
pub use facereel_retarget as retarget;
#[cfg(feature = "train")]
pub use facereel_train as train;

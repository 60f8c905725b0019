//! Trained classifier models: their kinds and the shapes those require,
//! labelling an ONNX file with metadata, and finding, checking and
//! describing model files (`facereel models`). Everything here runs through
//! ONNX Runtime and builds without the `train` feature.

pub mod infer;
pub mod l2w;
pub mod onnx_meta;
pub mod registry;
pub mod weights;

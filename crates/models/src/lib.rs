//! Trained models through ONNX Runtime: the classifiers ([`infer`]), the
//! landmarks-to-weights network ([`l2w`]), labelling an ONNX file with
//! metadata ([`onnx_meta`]), checking stored weights ([`weights`]), and
//! finding, checking and describing model files ([`registry`], `facereel
//! models`). The model kinds and the inputs they take are
//! `facereel_dataset::kind`. Nothing here needs the `train` feature.

#![warn(missing_docs)]

pub mod infer;
pub mod l2w;
pub mod onnx_meta;
pub mod registry;
pub mod weights;

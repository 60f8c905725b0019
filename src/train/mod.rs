//! Training the blink and puff/sneer classifiers (§3.5.1, §3.5.3, §4.2) and
//! the landmarks-to-weights network (§3.4, [`l2w`]) with burn on the CPU, and
//! exporting them to ONNX for ort. Behind the `train` cargo feature.

pub mod adam;
pub mod augment;
pub mod checkpoint;
pub mod conv;
pub mod fit;
pub mod l2w;
pub mod net;
pub mod onnx;
pub mod run;

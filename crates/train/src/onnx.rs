//! ONNX export of a trained network with burn-onnx, with a dynamic batch
//! axis, in the form ONNX Runtime runs fastest ([`Form`]), then labelled
//! with `metadata_props`.
//!
//! burn-onnx 0.22 leaves a BatchNorm model unusable for burn's own forward
//! pass once it has been captured ("Cannot move a tensor from a capture
//! device"), so export is the last thing done with a model: callers compute
//! whatever burn outputs they need first.

use anyhow::{anyhow, Result};
use burn::module::Module;
use burn::tensor::{Device, Tensor};
use burn_onnx::export::{AxisSpec, InputSpec, OnnxExporter};

use super::inference;
use super::net::{BlinkPair, ResNet, ResNet18};
use super::onnx_fuse;
use facereel_dataset::kind::ModelKind;
use facereel_models::onnx_meta;

/// The network of one model kind, as exported.
pub enum Exportable<'a> {
    /// The blink model: one eye network, both eyes.
    Blink(&'a BlinkPair),
    /// The puff/sneer model.
    Special(&'a ResNet18),
}

/// What the exported graph is made of. Both forms compute the same function
/// of the same weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Form {
    /// As trained: one `Conv` per convolution, and Leaky ReLU as burn-onnx
    /// writes it (four nodes).
    AsTrained,
    /// For ONNX Runtime to run fast: the convolutions over the tiniest maps
    /// as matrix products over the batch (`train::inference`), and Leaky
    /// ReLU as one node (`train::onnx_fuse`). What `facereel train` writes.
    Inference,
}

/// Serialized ONNX bytes of `net` (inference mode, [`Form::Inference`])
/// with `props` appended as `metadata_props`.
pub fn export(net: Exportable<'_>, kind: ModelKind, props: &[(String, String)]) -> Result<Vec<u8>> {
    export_as(net, kind, props, Form::Inference)
}

/// [`export`] in the given form.
pub fn export_as(
    net: Exportable<'_>,
    kind: ModelKind,
    props: &[(String, String)],
    form: Form,
) -> Result<Vec<u8>> {
    let [_, h, w] = kind.input_chw();
    let model = match (net, form) {
        (Exportable::Blink(m), Form::AsTrained) => trace(m, kind, BlinkPair::forward),
        (Exportable::Blink(m), Form::Inference) => {
            let pair = BlinkPair {
                eye: inference::for_inference(&m.eye, [h, w]),
            };
            trace(&pair, kind, BlinkPair::forward)
        }
        (Exportable::Special(m), Form::AsTrained) => trace(m, kind, ResNet::forward),
        (Exportable::Special(m), Form::Inference) => {
            trace(&inference::for_inference(m, [h, w]), kind, ResNet::forward)
        }
    }?;
    let bytes = match form {
        Form::AsTrained => model,
        Form::Inference => onnx_fuse::fuse_leaky_relu(&model)?.0,
    };
    Ok(onnx_meta::with_props(bytes, props))
}

/// The ONNX bytes of `forward` over `module`, with a dynamic batch axis.
fn trace<M: Module>(
    module: &M,
    kind: ModelKind,
    forward: fn(&M, Tensor<4>) -> Tensor<2>,
) -> Result<Vec<u8>> {
    let device = Device::flex();
    let [c, h, w] = kind.input_chw();
    // Two traces with different batch sizes tell the batch axis from constants.
    let sample = Tensor::<4>::zeros([3, c, h, w], &device);
    let validation = Tensor::<4>::zeros([5, c, h, w], &device);
    let specs = [InputSpec::new([
        AxisSpec::dynamic("batch"),
        AxisSpec::Static,
        AxisSpec::Static,
        AxisSpec::Static,
    ])];
    OnnxExporter::new()
        .export_dynamic(module, sample, validation, &specs, forward)
        .map(|m| m.into_bytes())
        .map_err(|e| anyhow!("ONNX export failed: {e}"))
}

/// How far ONNX Runtime's outputs may be from burn's before an exported
/// model is refused.
pub const PARITY_TOLERANCE: f64 = 1e-4;

/// Put an exported model written to `tmp` in place at `out` once `check`
/// (the largest difference between ort's and burn's outputs, over `probe`)
/// is within [`PARITY_TOLERANCE`]; otherwise remove it and say why (the
/// checkpoint in `ckpt` stays). Returns the difference.
pub(crate) fn accept_export(
    check: Result<f64>,
    probe: &str,
    tmp: &std::path::Path,
    out: &std::path::Path,
    ckpt: &std::path::Path,
) -> Result<f64> {
    use anyhow::Context;
    let worst = match check {
        Ok(w) if w <= PARITY_TOLERANCE => w,
        Ok(w) => {
            let _ = std::fs::remove_file(tmp);
            anyhow::bail!("the exported model differs from the trained network by {w:e} (more than {PARITY_TOLERANCE:e}) on {probe}; the checkpoint in {} is kept", ckpt.display());
        }
        Err(e) => {
            let _ = std::fs::remove_file(tmp);
            return Err(e.context("cannot check the exported model with ONNX Runtime"));
        }
    };
    facereel_core::atomic::replace_file(tmp, out)
        .with_context(|| format!("cannot put the model in place at {}", out.display()))?;
    Ok(worst)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::net::NetShape;
    use burn::module::Module;
    use burn::tensor::TensorData;
    use facereel_models::infer::{Classifier, KIND_KEY};

    /// How many nodes of each op type a serialized model has.
    pub(crate) fn op_counts(bytes: &[u8]) -> std::collections::HashMap<String, usize> {
        use onnx_ir::{Message, ModelProto};
        let model = ModelProto::parse_from_bytes(bytes).unwrap();
        let mut counts = std::collections::HashMap::new();
        for n in &model.graph.node {
            *counts.entry(n.op_type.clone()).or_default() += 1;
        }
        counts
    }

    /// Both forms of an eye model run in ort as burn runs the trained
    /// network (synthetic weights and pixels), for a batch size neither
    /// trace saw; the inference form has the rewrites it is for: 7 of the
    /// 20 convolutions as matrix products (one per output pixel: 3 x 3 on
    /// the 1x3 stage, 4 x 2 on the 1x2 one, besides the head's two), and
    /// 18 Leaky ReLUs as single nodes.
    #[test]
    fn blink_pair_exports_with_a_dynamic_batch_and_matches_ort() {
        let device = Device::flex();
        device.seed(7);
        let eye = ResNet18::new(
            NetShape {
                channels: 1,
                outputs: 1,
                width: 4,
            },
            &device,
        );
        let pair = BlinkPair { eye }.valid();
        let n = 5;
        let len = ModelKind::Blink.input_len();
        let pixels: Vec<u8> = (0..n * len).map(|i| ((i * 37) % 251) as u8).collect();
        let x: Vec<f32> = pixels.iter().map(|&p| p as f32 / 255.0).collect();
        let burn_out: Vec<f32> = pair
            .forward(Tensor::from_data(
                TensorData::new(x, [n, 2, 16, 40]),
                &device,
            ))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let spread = burn_out
            .iter()
            .fold(0f32, |m, v| m.max((v - burn_out[0]).abs()));
        assert!(spread > 1e-4, "the outputs hardly differ: {burn_out:?}");
        let dir = tempfile::tempdir().unwrap();
        for form in [Form::Inference, Form::AsTrained] {
            let bytes = export_as(
                Exportable::Blink(&pair),
                ModelKind::Blink,
                &[(KIND_KEY.to_string(), "blink".to_string())],
                form,
            )
            .unwrap();
            let ops = op_counts(&bytes);
            let count = |op: &str| ops.get(op).copied().unwrap_or(0);
            let expected = match form {
                Form::Inference => [13, 19, 18, 0],
                Form::AsTrained => [20, 2, 0, 18],
            };
            assert_eq!(
                [
                    count("Conv"),
                    count("MatMul"),
                    count("LeakyRelu"),
                    count("Relu")
                ],
                expected,
                "{form:?}: {ops:?}"
            );
            let path = dir.path().join(format!("{form:?}.onnx"));
            std::fs::write(&path, bytes).unwrap();
            let mut c = Classifier::load(&path, None, 1).unwrap();
            let ort_out = c.predict(&pixels, n).unwrap();
            for (i, p) in ort_out.iter().enumerate() {
                for k in 0..2 {
                    let d = (p[k] - burn_out[i * 2 + k]).abs();
                    assert!(
                        d < 1e-5,
                        "{form:?} sample {i} output {k}: {} vs {}",
                        p[k],
                        burn_out[i * 2 + k]
                    );
                }
            }
        }
    }
}

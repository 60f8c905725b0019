//! ONNX export of a trained network with burn-onnx, with a dynamic batch
//! axis, then labelled with `metadata_props`.
//!
//! burn-onnx 0.22 leaves a BatchNorm model unusable for burn's own forward
//! pass once it has been captured ("Cannot move a tensor from a capture
//! device"), so export is the last thing done with a model: callers compute
//! whatever burn outputs they need first.

use anyhow::{anyhow, Result};
use burn::tensor::{Device, Tensor};
use burn_onnx::export::{AxisSpec, InputSpec, OnnxExporter};

use super::net::{BlinkPair, ResNet18};
use crate::models::kind::ModelKind;
use crate::models::onnx_meta;

/// The network of one model kind, as exported.
pub enum Exportable<'a> {
    Blink(&'a BlinkPair),
    Special(&'a ResNet18),
}

/// Serialized ONNX bytes of `net` (inference mode) with `props` appended as
/// `metadata_props`.
pub fn export(net: Exportable<'_>, kind: ModelKind, props: &[(String, String)]) -> Result<Vec<u8>> {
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
    let exporter = OnnxExporter::new();
    let model = match net {
        Exportable::Blink(m) => {
            exporter.export_dynamic(m, sample, validation, &specs, BlinkPair::forward)
        }
        Exportable::Special(m) => {
            exporter.export_dynamic(m, sample, validation, &specs, ResNet18::forward)
        }
    }
    .map_err(|e| anyhow!("ONNX export failed: {e}"))?;
    Ok(onnx_meta::with_props(model.into_bytes(), props))
}

/// How far ONNX Runtime's outputs may be from burn's before an exported
/// model is refused.
pub const PARITY_TOLERANCE: f64 = 1e-4;

/// Put an exported model written to `tmp` in place at `out` once `check`
/// (the largest difference between ort's and burn's outputs, over `probe`)
/// is within [`PARITY_TOLERANCE`]; otherwise remove it and say why (the
/// checkpoint in `ckpt` stays). Returns the difference.
pub fn accept_export(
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
    std::fs::rename(tmp, out)
        .with_context(|| format!("cannot rename the model to {}", out.display()))?;
    Ok(worst)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::infer::{Classifier, KIND_KEY};
    use crate::train::net::NetShape;
    use burn::module::Module;
    use burn::tensor::TensorData;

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
        let bytes = export(
            Exportable::Blink(&pair),
            ModelKind::Blink,
            &[(KIND_KEY.to_string(), "blink".to_string())],
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("b.onnx");
        std::fs::write(&path, bytes).unwrap();
        let mut c = Classifier::load(&path, None, 1).unwrap();
        let ort_out = c.predict(&pixels, n).unwrap();
        for (i, p) in ort_out.iter().enumerate() {
            for k in 0..2 {
                let d = (p[k] - burn_out[i * 2 + k]).abs();
                assert!(
                    d < 1e-5,
                    "sample {i} output {k}: {} vs {}",
                    p[k],
                    burn_out[i * 2 + k]
                );
            }
        }
    }
}

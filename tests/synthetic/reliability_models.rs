//! Damaged models are refused at load, listed as broken, and never produce
//! a stored or written number. A small blink-shaped network (synthetic
//! weights) exported through the real ONNX path and run through ONNX Runtime.
#![cfg(feature = "train")]

use crate::common;

use common::*;
use facereel::dataset::kind::ModelKind;
use facereel::models::infer::Classifier;
use std::path::Path;

fn blink_model(path: &Path) {
    use burn::module::Module;
    use facereel::train::net::{BlinkPair, NetShape, ResNet18};
    use facereel::train::onnx::{export, Exportable};
    let eye = ResNet18::new(
        NetShape {
            channels: 1,
            outputs: 1,
            width: 2,
        },
        &burn::tensor::Device::flex(),
    );
    let pair = BlinkPair { eye }.valid();
    let props = vec![("facereel.kind".to_string(), "blink".to_string())];
    std::fs::write(
        path,
        export(Exportable::Blink(&pair), ModelKind::Blink, &props).unwrap(),
    )
    .unwrap();
}

/// `bytes` with every value of its largest float tensor set to `v`.
fn with_largest_tensor(bytes: &[u8], v: f32) -> (Vec<u8>, String) {
    let tensors = facereel::models::weights::float_tensors(bytes).unwrap();
    let t = tensors
        .iter()
        .filter(|t| t.width == 4)
        .max_by_key(|t| t.values.len())
        .unwrap();
    let mut b = bytes.to_vec();
    for c in b[t.values.clone()].chunks_exact_mut(4) {
        c.copy_from_slice(&v.to_le_bytes());
    }
    (b, t.name.clone())
}

/// `bytes` with every f32 weight set to +-3e38, the sign alternating.
fn with_every_tensor_huge(bytes: &[u8]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for t in facereel::models::weights::float_tensors(bytes).unwrap() {
        if t.width != 4 {
            continue;
        }
        for (i, c) in b[t.values.clone()].chunks_exact_mut(4).enumerate() {
            let v: f32 = if i % 2 == 0 { 3.0e38 } else { -3.0e38 };
            c.copy_from_slice(&v.to_le_bytes());
        }
    }
    b
}

#[test]
fn damaged_weights_and_overflowing_weights_are_refused_and_listed_as_broken() {
    let env = Env::new();
    let dir = env.path("models");
    std::fs::create_dir(&dir).unwrap();
    let good = dir.join("blink.onnx");
    blink_model(&good);
    Classifier::load(&good, Some(ModelKind::Blink), 1).unwrap();
    let bytes = std::fs::read(&good).unwrap();

    let (nan, name) = with_largest_tensor(&bytes, f32::NAN);
    let nan_path = dir.join("nan.onnx");
    std::fs::write(&nan_path, nan).unwrap();
    let e = format!(
        "{:#}",
        Classifier::load(&nan_path, Some(ModelKind::Blink), 1)
            .err()
            .unwrap()
    );
    assert!(
        e.contains("broken") && e.contains(&name) && e.contains("nan.onnx"),
        "{e}"
    );

    // Finite but huge, of both signs: the weights pass, the probe batch
    // overflows (+inf and -inf meet: NaN).
    let huge = with_every_tensor_huge(&bytes);
    let huge_path = dir.join("huge.onnx");
    std::fs::write(&huge_path, huge).unwrap();
    let e = format!(
        "{:#}",
        Classifier::load(&huge_path, Some(ModelKind::Blink), 1)
            .err()
            .unwrap()
    );
    assert!(e.contains("non-finite") && e.contains("huge.onnx"), "{e}");

    let o = env.run(&["models", "list", "--dir", dir.to_str().unwrap(), "--json"]);
    assert_eq!(o.status.code(), Some(2));
    let list: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for m in list.as_array().unwrap() {
        let is_good = m["path"].as_str().unwrap().ends_with("blink.onnx");
        assert_eq!(m["ok"], is_good, "{m}");
        assert_eq!(m["broken"], !is_good, "{m}");
    }
    let table = env.run(&["models", "list", "--dir", dir.to_str().unwrap()]);
    assert_eq!(
        String::from_utf8_lossy(&table.stdout)
            .matches("broken")
            .count(),
        2,
        "{}",
        String::from_utf8_lossy(&table.stdout)
    );

    // retarget refuses the damaged model before writing a row.
    let video = env.path("v.mp4");
    synthetic(&video, "30", 1.0, "64x48");
    let o = env.run(&[
        "retarget",
        video.to_str().unwrap(),
        "--blink-model",
        nan_path.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        o.stdout.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stdout)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("nan.onnx"));
    // The model loads while the face stage starts on the video; its failure still
    // leaves neither the weights file nor a part of it.
    let retarget_to = |model: &Path, out: &Path| {
        env.run(&[
            "retarget",
            video.to_str().unwrap(),
            "--blink-model",
            model.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let out = env.path("weights.jsonl");
    let o = retarget_to(&nan_path, &out);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("nan.onnx") && err.contains("--blink-model"),
        "{err}"
    );
    assert!(!out.exists() && !env.path("weights.jsonl.part").exists());
    // A run that fails while a good model is still loading ends with its own error
    // (and the exit code of an error, not of a crash at exit).
    let nowhere = env.path("no such folder").join("weights.jsonl");
    let o = retarget_to(&good, &nowhere);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("no such folder"), "{err}");
    // A folder given as the model says so.
    let o = env.run(&[
        "retarget",
        video.to_str().unwrap(),
        "--blink-model",
        dir.to_str().unwrap(),
    ]);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("is a folder"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

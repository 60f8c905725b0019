//! Evaluating a classifier model through ONNX Runtime on labelled crops:
//! predictions per frame, the metrics of `metrics`, and the run stored in
//! the catalog with every prediction (`catalog::eval_runs`).

#![warn(missing_docs)]

pub mod blink;
pub mod metrics;
pub mod split;

use anyhow::Result;
use std::path::Path;

use facereel_catalog::{Catalog, NewEvalRun, StoredPrediction};
use facereel_dataset::memory::{CropSet, FrameSample};
use facereel_models::infer::Classifier;
pub use metrics::{compute, FramePrediction, Metrics};

/// Run `model` over `samples`, `batch` frames at a time. `on_batch(done)`
/// reports frames done.
pub fn predict<'a>(
    model: &mut Classifier,
    samples: impl IntoIterator<Item = &'a FrameSample>,
    batch: usize,
    on_batch: &mut dyn FnMut(u64),
) -> Result<Vec<FramePrediction>> {
    let batch = batch.max(1);
    let samples: Vec<&FrameSample> = samples.into_iter().collect();
    let len = model.kind.input_len();
    let mut out = Vec::with_capacity(samples.len());
    let mut pixels = Vec::with_capacity(batch * len);
    for chunk in samples.chunks(batch) {
        pixels.clear();
        for s in chunk {
            pixels.extend_from_slice(&s.pixels);
        }
        let preds = model.predict(&pixels, chunk.len())?;
        for (s, pred) in chunk.iter().zip(preds) {
            out.push(FramePrediction {
                clip: s.clip,
                frame: s.frame,
                actor: s.actor.clone(),
                label: s.label.clone(),
                targets: s.targets,
                care: s.care,
                pred,
            });
        }
        on_batch(out.len() as u64);
    }
    Ok(out)
}

/// Store a run and its predictions (one row per frame and output; `None`
/// targets where the label does not care). Returns the run id.
pub fn store(
    cat: &Catalog,
    model_path: &Path,
    model_sha256: &str,
    set: &CropSet,
    split: &str,
    metrics: &Metrics,
    preds: &[FramePrediction],
) -> Result<i64> {
    let outputs = set.kind.outputs();
    let mut rows = Vec::with_capacity(preds.len() * 2);
    for p in preds {
        for (k, o) in outputs.iter().enumerate() {
            rows.push(StoredPrediction {
                clip: p.clip,
                frame: p.frame,
                actor: p.actor.clone(),
                label: p.label.clone(),
                output: o.to_string(),
                target: p.care[k].then_some(f64::from(p.targets[k])),
                prediction: f64::from(p.pred[k]),
            });
        }
    }
    let path = std::fs::canonicalize(model_path).unwrap_or_else(|_| model_path.to_path_buf());
    cat.insert_eval_run(
        &NewEvalRun {
            model_sha256: model_sha256.to_string(),
            model_path: path.display().to_string(),
            kind: set.kind.name().to_string(),
            dataset: set.provenance.dataset_hash.clone(),
            dataset_source: format!("{} {}", set.provenance.source, set.provenance.path),
            split: split.to_string(),
            threshold: metrics.threshold,
            frames: preds.len() as u64,
            metrics: serde_json::to_value(metrics)?,
        },
        &rows,
    )
}

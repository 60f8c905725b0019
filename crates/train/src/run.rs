//! A whole training run: fit, export the best epoch to ONNX with its
//! metadata, and check that ort reproduces burn on real crops before the
//! model is put in place.

use anyhow::{Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::fit::{fit, predict_frames, EpochReport, Event, TrainConfig};
use super::net::BlinkPair;
use super::onnx::{accept_export, export, Exportable};
use facereel_dataset::kind::{ModelKind, NORMALISATION};
use facereel_dataset::memory::{CropSet, FrameSample, Provenance};
use facereel_models::infer::{Classifier, KIND_KEY, SPLIT_KEY, TRAINED_ON_KEY};

/// Frames run through both burn and ort before a model is accepted.
const PARITY_FRAMES: usize = 32;
pub use crate::onnx::PARITY_TOLERANCE;

/// What `facereel train blink|special` did.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// The ONNX file written.
    pub model: PathBuf,
    /// Its SHA-256.
    pub sha256: String,
    /// What it classifies.
    pub kind: ModelKind,
    /// The settings.
    pub config: TrainConfig,
    /// Where the crops came from.
    pub dataset: Provenance,
    /// Training items (crops) per epoch.
    pub train_items: u64,
    /// Validation frames.
    pub val_frames: u64,
    /// The epoch kept (1-based).
    pub best_epoch: usize,
    /// Epochs run.
    pub epochs_run: usize,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
    /// The epochs a checkpoint already held, when resumed.
    pub resumed_from: Option<usize>,
    /// Every epoch.
    pub history: Vec<EpochReport>,
    /// Largest |burn - ort| over the parity frames.
    pub parity_max_abs_diff: f64,
    /// Frames that parity was measured on.
    pub parity_frames: usize,
    /// Wall time.
    pub seconds: f64,
}

fn architecture(config: &TrainConfig) -> String {
    format!(
        "ResNet-18 (BasicBlocks {}-{}-{}-{}, batch norm, Leaky ReLU {}, FC head + sigmoid){}",
        config.width,
        2 * config.width,
        4 * config.width,
        8 * config.width,
        super::net::LEAKY_SLOPE,
        if config.kind == ModelKind::Blink {
            "; one eye network run on both eyes"
        } else {
            ""
        }
    )
}

/// The `metadata_props` written into a trained model.
pub fn metadata(
    kind: ModelKind,
    config: &TrainConfig,
    set: &CropSet,
    best: Option<&EpochReport>,
    history: &[EpochReport],
) -> Result<Vec<(String, String)>> {
    let [c, h, w] = kind.input_chw();
    let input = serde_json::json!({
        "shape": [-1, c, h, w],
        "layout": match kind {
            ModelKind::Blink => "channel 0: the subject's left eye, channel 1: the right eye mirrored left-right; 16x40 grey (BT.601 luma) crops from face::align::eye_crop",
            ModelKind::Special => "RGB, channels first; the 128x128 aligned face crop from face::align::face_crop",
        },
        "dtype": "float32",
    });
    let split = serde_json::json!({
        "split_by": set.provenance.split_by,
        "ratios": set.provenance.ratios,
        "seed": set.provenance.seed,
    });
    let training = serde_json::json!({
        "config": config,
        "best": best,
        "history": history,
    });
    let v = |k: &str, v: String| (k.to_string(), v);
    Ok(vec![
        v(KIND_KEY, kind.name().to_string()),
        v(TRAINED_ON_KEY, trained_on(set).to_string()),
        v("facereel.version", env!("CARGO_PKG_VERSION").to_string()),
        v("facereel.outputs", serde_json::to_string(&kind.outputs())?),
        v("facereel.input", input.to_string()),
        v("facereel.normalisation", NORMALISATION.to_string()),
        v("facereel.architecture", architecture(config)),
        v(
            "facereel.label_set_hash",
            set.provenance.label_set_hash.clone(),
        ),
        v("facereel.dataset_hash", set.provenance.dataset_hash.clone()),
        v(
            "facereel.dataset_source",
            format!("{} {}", set.provenance.source, set.provenance.path),
        ),
        v(SPLIT_KEY, split.to_string()),
        v("facereel.training", training.to_string()),
    ])
}

/// Which actors and labels the training split held, with frame counts:
/// `facereel models show` prints them, so that a model's reach is plain (one
/// that has seen a single actor with eyes closed will not carry a new face).
pub fn trained_on(set: &CropSet) -> serde_json::Value {
    let mut actors: std::collections::BTreeMap<&str, u64> = Default::default();
    let mut labels: std::collections::BTreeMap<&str, u64> = Default::default();
    for s in set.split(0) {
        *actors.entry(&s.actor).or_default() += 1;
        *labels.entry(&s.label).or_default() += 1;
    }
    serde_json::json!({ "split": "train", "actors": actors, "labels": labels })
}

/// Train, export to `out` (written to a temporary file beside it and renamed
/// once ort has reproduced burn's outputs) and summarise.
pub fn train_model(
    set: &CropSet,
    config: &TrainConfig,
    out: &Path,
    ckpt: &Path,
    resume: bool,
    on: &mut dyn FnMut(Event<'_>),
) -> Result<Summary> {
    let t0 = Instant::now();
    if let Some(dir) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let fitted = fit(set, config, ckpt, resume, on)?;
    let kind = config.kind;
    // Parity frames: validation frames first (never trained on), else train.
    let mut probe: Vec<&FrameSample> = set.split(1).take(PARITY_FRAMES).collect();
    if probe.is_empty() {
        probe = set.samples.iter().take(PARITY_FRAMES).collect();
    }
    // burn first: after export the network cannot run in burn again.
    let burn_out = predict_frames(&fitted.net, kind, &probe, PARITY_FRAMES);
    let best = fitted.history.iter().find(|r| r.epoch == fitted.best_epoch);
    let props = metadata(kind, config, set, best, &fitted.history)?;
    let bytes = match kind {
        ModelKind::Blink => {
            let pair = BlinkPair { eye: fitted.net };
            export(Exportable::Blink(&pair), kind, &props)?
        }
        ModelKind::Special => export(Exportable::Special(&fitted.net), kind, &props)?,
    };
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "model.onnx".into());
    let tmp = out.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, &bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    let check = (|| -> Result<f64> {
        let mut c = Classifier::load(&tmp, Some(kind), 1)?;
        let mut pixels = Vec::new();
        for s in &probe {
            pixels.extend_from_slice(&s.pixels);
        }
        let ort_out = c.predict(&pixels, probe.len())?;
        let mut worst = 0f64;
        for (a, b) in ort_out.iter().zip(&burn_out) {
            for (x, y) in a.iter().zip(&b.pred) {
                worst = worst.max((f64::from(*x) - f64::from(*y)).abs());
            }
        }
        Ok(worst)
    })();
    let worst = accept_export(check, "real crops", &tmp, out, ckpt)?;
    Ok(Summary {
        model: out.to_path_buf(),
        sha256: facereel_core::hash::sha256_hex(&bytes),
        kind,
        config: config.clone(),
        dataset: set.provenance.clone(),
        train_items: fitted.train_items,
        val_frames: fitted.val_frames,
        best_epoch: fitted.best_epoch,
        epochs_run: fitted.history.len(),
        stopped_early: fitted.stopped_early,
        resumed_from: fitted.resumed_from,
        history: fitted.history,
        parity_max_abs_diff: worst,
        parity_frames: probe.len(),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

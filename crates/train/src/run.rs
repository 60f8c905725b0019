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
    /// The int8 copy and how far it is from the float model (absent with
    /// `--no-int8`).
    pub int8: Option<Int8Summary>,
    /// With `--no-int8`: the int8 copy of an earlier model found beside the
    /// new one and removed (it no longer matches the model at `model`).
    pub stale_int8_removed: Option<PathBuf>,
    /// Wall time.
    pub seconds: f64,
}

/// Training frames, evenly spaced, that set the int8 copy's activation ranges.
const CALIBRATION_FRAMES: usize = 128;
/// Frames the int8 copy is compared with the float model on: validation
/// frames (never trained on or calibrated with), else training frames.
const INT8_PARITY_FRAMES: usize = 256;
/// The int8 copy is kept when the decisions at 0.5 of at least this share
/// of its outputs over the parity frames are the float model's...
pub const INT8_MIN_AGREEMENT: f64 = 0.98;
/// ...and its outputs are on average at most this far from the float model's.
pub const INT8_MAX_MEAN_DIFF: f64 = 0.02;

/// The quantisation study of a trained model: its int8 copy (`train::quantize`)
/// against the float model, both through ONNX Runtime.
#[derive(Clone, Debug, Serialize)]
pub struct Int8Summary {
    /// The int8 model written, when kept.
    pub model: Option<PathBuf>,
    /// Its SHA-256, when kept.
    pub sha256: Option<String>,
    /// Why it was not kept.
    pub refused: Option<String>,
    /// Training frames that calibrated the activation ranges.
    pub calibration_frames: usize,
    /// Frames compared, and the split they come from.
    pub parity_frames: usize,
    /// `validation` or `train`.
    pub parity_split: &'static str,
    /// Largest and mean |float - int8| over every output of the parity frames.
    pub max_abs_diff: f64,
    /// See `max_abs_diff`.
    pub mean_abs_diff: f64,
    /// Share of outputs whose decision at 0.5 is the same.
    pub agreement: f64,
    /// Milliseconds a frame on one thread, float and int8, over the parity frames.
    pub float_ms_per_frame: f64,
    /// See `float_ms_per_frame`.
    pub int8_ms_per_frame: f64,
}

/// Where the int8 copy of `model` goes: `special.onnx` -> `special.int8.onnx`.
pub fn int8_path(model: &Path) -> PathBuf {
    model.with_extension("int8.onnx")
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
/// once ort has reproduced burn's outputs), make its int8 copy when `int8`
/// ([`int8_study`]) and summarise.
pub fn train_model(
    set: &CropSet,
    config: &TrainConfig,
    out: &Path,
    ckpt: &Path,
    resume: bool,
    int8: bool,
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
    let (int8, stale_int8_removed) = if int8 {
        (Some(int8_study(set, kind, &bytes, out)?), None)
    } else {
        (None, remove_stale_int8(out)?)
    };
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
        int8,
        stale_int8_removed,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Make the int8 copy of the float model `float` (written at `out`),
/// calibrated on training frames, and compare the two through ONNX Runtime
/// on the parity frames. The copy goes to [`int8_path`] when it agrees with
/// the float model ([`INT8_MIN_AGREEMENT`], [`INT8_MAX_MEAN_DIFF`]);
/// otherwise an int8 copy left there by an earlier run, which was made from
/// another model, is removed, and the summary says why. A copy that cannot
/// be made is refused in words: the float model stays.
pub fn int8_study(set: &CropSet, kind: ModelKind, float: &[u8], out: &Path) -> Result<Int8Summary> {
    let train: Vec<&FrameSample> = set.split(0).collect();
    let calibration = evenly(&train, CALIBRATION_FRAMES);
    let (parity, parity_split) = match evenly(&set.split(1).collect::<Vec<_>>(), INT8_PARITY_FRAMES)
    {
        v if v.is_empty() => (evenly(&train, INT8_PARITY_FRAMES), "train"),
        v => (v, "validation"),
    };
    let mut summary = Int8Summary {
        model: None,
        sha256: None,
        refused: None,
        calibration_frames: calibration.len(),
        parity_frames: parity.len(),
        parity_split,
        max_abs_diff: f64::NAN,
        mean_abs_diff: f64::NAN,
        agreement: f64::NAN,
        float_ms_per_frame: f64::NAN,
        int8_ms_per_frame: f64::NAN,
    };
    let dest = int8_path(out);
    let name = dest
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "model.int8.onnx".into());
    let tmp = dest.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let made = (|| -> Result<Vec<u8>> {
        if calibration.is_empty() {
            anyhow::bail!("the training split has no frames to calibrate with");
        }
        let prepared = super::quantize::prepare(float)?;
        let pixels: Vec<u8> = calibration
            .iter()
            .flat_map(|s| s.pixels.iter().copied())
            .collect();
        let ranges = facereel_models::infer::output_ranges(
            &prepared.calibration_model()?,
            kind,
            &pixels,
            calibration.len(),
            16,
        )?;
        let bytes = prepared.quantize(&ranges[prepared.outputs()..])?;
        std::fs::write(&tmp, &bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
        let pixels: Vec<u8> = parity
            .iter()
            .flat_map(|s| s.pixels.iter().copied())
            .collect();
        let timed = |path: &Path| -> Result<(Vec<[f32; 2]>, f64)> {
            let mut c = Classifier::load(path, Some(kind), 1)?;
            // The first run of a session allocates its buffers: not timed.
            if let Some(first) = parity.first() {
                c.predict(&first.pixels, 1)?;
            }
            let t = Instant::now();
            let p = c.predict(&pixels, parity.len())?;
            Ok((
                p,
                t.elapsed().as_secs_f64() * 1e3 / parity.len().max(1) as f64,
            ))
        };
        let (f, f_ms) = timed(out)?;
        let (q, q_ms) = timed(&tmp)?;
        let (mut worst, mut sum, mut same) = (0f64, 0f64, 0usize);
        for (a, b) in f.iter().zip(&q) {
            for (x, y) in a.iter().zip(b) {
                let d = (f64::from(*x) - f64::from(*y)).abs();
                worst = worst.max(d);
                sum += d;
                same += usize::from((*x >= 0.5) == (*y >= 0.5));
            }
        }
        let outputs = (2 * f.len()).max(1) as f64;
        summary.max_abs_diff = worst;
        summary.mean_abs_diff = sum / outputs;
        summary.agreement = same as f64 / outputs;
        summary.float_ms_per_frame = f_ms;
        summary.int8_ms_per_frame = q_ms;
        Ok(bytes)
    })();
    let kept = match made {
        Ok(_) if summary.parity_frames == 0 => Err("no frames to compare it with the float model on".to_string()),
        Ok(_) if summary.agreement < INT8_MIN_AGREEMENT || summary.mean_abs_diff > INT8_MAX_MEAN_DIFF => Err(format!(
            "it agrees with the float model on {:.1}% of the decisions (at least {:.0}% needed) and is {:.4} from it on average (at most {INT8_MAX_MEAN_DIFF} allowed)",
            100.0 * summary.agreement,
            100.0 * INT8_MIN_AGREEMENT,
            summary.mean_abs_diff
        )),
        Ok(bytes) => Ok(bytes),
        Err(e) => Err(format!("{e:#}")),
    };
    match kept {
        Ok(bytes) => {
            let meta = serde_json::json!({
                "float_sha256": facereel_core::hash::sha256_hex(float),
                "calibration_frames": summary.calibration_frames,
                "parity": {
                    "split": summary.parity_split,
                    "frames": summary.parity_frames,
                    "max_abs_diff": summary.max_abs_diff,
                    "mean_abs_diff": summary.mean_abs_diff,
                    "agreement": summary.agreement,
                },
            });
            let props = [
                ("facereel.precision".to_string(), "int8".to_string()),
                ("facereel.int8".to_string(), meta.to_string()),
            ];
            let labelled = facereel_models::onnx_meta::with_props(bytes, &props);
            std::fs::write(&tmp, &labelled)
                .with_context(|| format!("cannot write {}", tmp.display()))?;
            facereel_core::atomic::replace_file(&tmp, &dest).with_context(|| {
                format!("cannot put the int8 model in place at {}", dest.display())
            })?;
            summary.sha256 = Some(facereel_core::hash::sha256_hex(&labelled));
            summary.model = Some(dest);
        }
        Err(why) => {
            let _ = std::fs::remove_file(&tmp);
            let stale = match remove_stale_int8(out)? {
                Some(p) => format!(
                    "; the int8 model of an earlier run at {} was removed",
                    p.display()
                ),
                None => String::new(),
            };
            summary.refused = Some(format!("{why}{stale}"));
        }
    }
    Ok(summary)
}

/// Remove the int8 copy beside `out`, if any: it was made from the model
/// that `out` has just replaced. Returns its path when there was one.
fn remove_stale_int8(out: &Path) -> Result<Option<PathBuf>> {
    let stale = int8_path(out);
    if !stale.exists() {
        return Ok(None);
    }
    std::fs::remove_file(&stale)
        .with_context(|| format!("cannot remove the stale int8 model {}", stale.display()))?;
    Ok(Some(stale))
}

/// Up to `n` of `items`, evenly spaced.
fn evenly<'a>(items: &[&'a FrameSample], n: usize) -> Vec<&'a FrameSample> {
    if items.len() <= n {
        return items.to_vec();
    }
    (0..n).map(|i| items[i * items.len() / n]).collect()
}

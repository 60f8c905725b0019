//! The complementary classifiers in the retargeting pipeline (paper §3.5.1,
//! §3.5.3): the blink model on both aligned eye crops of a frame and the
//! puff/sneer model on its aligned face crop, through ONNX Runtime. The
//! crops are cut exactly as the export and training cut them: a catalogued
//! clip goes through the export's own crop pass, a video file's frames are
//! cropped by the face-stage workers as they go.

use anyhow::{Context, Result};
use image::RgbImage;
use std::collections::BTreeMap;
use std::path::Path;

use facereel_catalog::{Catalog, ClipFilter};
use facereel_core::labels::Side;
use facereel_dataset::crops::{visit_clip, Crop};
use facereel_dataset::kind::ModelKind;
use facereel_dataset::{PlannedClip, PlannedFrame, Sample};
use facereel_face::align::{eye_crop, face_crop, Template, EYE_H, EYE_W};
use facereel_face::record::FaceRecord;
use facereel_models::infer::Classifier;

/// What the models said about one frame: `[blink_left, blink_right]` and `[puff, sneer]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ModelOutputs {
    /// The blink model's, when one is loaded and the eyes were cut.
    pub blink: Option<[f32; 2]>,
    /// The puff/sneer model's, when one is loaded and the face was cut.
    pub special: Option<[f32; 2]>,
}

/// One frame's crops laid out as the models take them: the two eyes as two
/// 16x40 grey planes (the subject's left, then the right mirrored), the face
/// as three 128x128 planes (R, G, B).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameCrops {
    /// 2 x 16 x 40 grey bytes, when the blink model wants them.
    pub eyes: Option<Vec<u8>>,
    /// 3 x 128 x 128 bytes, when the puff/sneer model wants them.
    pub face: Option<Vec<u8>>,
}

/// Frames per ONNX Runtime call when several frames' crops are run
/// together: each call then feeds the network a batch, not one crop.
pub const BATCH: usize = 16;

/// The blink and puff/sneer models a retargeting run uses, either or both.
pub struct Classifiers {
    blink: Option<Classifier>,
    special: Option<Classifier>,
    template: Template,
}

impl Classifiers {
    /// Load the given models, each checked against its kind.
    pub fn load(blink: Option<&Path>, special: Option<&Path>) -> Result<Classifiers> {
        let load = |p: Option<&Path>, kind: ModelKind, flag: &str| -> Result<Option<Classifier>> {
            p.map(|p| {
                Classifier::load(p, Some(kind), 1)
                    .with_context(|| format!("--{flag} {}", p.display()))
            })
            .transpose()
        };
        Ok(Classifiers {
            blink: load(blink, ModelKind::Blink, "blink-model")?,
            special: load(special, ModelKind::Special, "special-model")?,
            template: Template::default_template()?,
        })
    }

    /// Whether no model is loaded.
    pub fn is_empty(&self) -> bool {
        self.blink.is_none() && self.special.is_none()
    }

    /// Which crops the loaded models need.
    pub fn wants(&self) -> (bool, bool) {
        (self.blink.is_some(), self.special.is_some())
    }

    /// The template the crops are aligned to.
    pub fn template(&self) -> &Template {
        &self.template
    }

    /// Run the models on one frame's crops.
    pub fn predict(&mut self, crops: &FrameCrops) -> Result<ModelOutputs> {
        Ok(self
            .predict_frames(std::slice::from_ref(crops), 1)?
            .pop()
            .unwrap_or_default())
    }

    /// Run the models on several frames' crops, up to `batch` frames per
    /// call (at least 1); one output per frame, in order.
    pub fn predict_frames(
        &mut self,
        frames: &[FrameCrops],
        batch: usize,
    ) -> Result<Vec<ModelOutputs>> {
        let mut out = vec![ModelOutputs::default(); frames.len()];
        if let Some(m) = self.blink.as_mut() {
            let eyes = frames.iter().map(|f| f.eyes.as_deref());
            run_batched(m, eyes, batch, &mut |i, v| out[i].blink = Some(v))?;
        }
        if let Some(m) = self.special.as_mut() {
            let faces = frames.iter().map(|f| f.face.as_deref());
            run_batched(m, faces, batch, &mut |i, v| out[i].special = Some(v))?;
        }
        Ok(out)
    }

    /// The models' outputs for every frame of a catalogued clip that has a
    /// face, from one decode of the clip, `batch` frames per model call.
    pub fn clip_outputs(
        &mut self,
        cat: &Catalog,
        clip: i64,
        batch: usize,
    ) -> Result<BTreeMap<u32, ModelOutputs>> {
        let (eyes, face) = self.wants();
        let mut out = BTreeMap::new();
        if !eyes && !face {
            return Ok(out);
        }
        let c = cat
            .clips(&ClipFilter {
                ids: vec![clip],
                ..Default::default()
            })?
            .into_iter()
            .next()
            .with_context(|| format!("no clip {clip}"))?;
        let frames = cat.frames(clip, 0, u32::MAX)?;
        let mut records: BTreeMap<u32, FaceRecord> = cat
            .faces(clip, 0, u32::MAX)?
            .into_iter()
            .filter(|f| f.found)
            .filter_map(|f| f.record.map(|r| (f.idx, r)))
            .collect();
        let sample = |kind: &'static str, eye: Option<Side>| Sample {
            kind,
            eye,
            class: String::new(),
        };
        let mut samples = Vec::new();
        if eyes {
            samples.push(sample("blink", Some(Side::Left)));
            samples.push(sample("blink", Some(Side::Right)));
        }
        if face {
            samples.push(sample("special", None));
        }
        let planned: Vec<PlannedFrame> = frames
            .into_iter()
            .filter_map(|f| {
                records.remove(&f.idx).map(|record| PlannedFrame {
                    idx: f.idx,
                    src_pts: f.src_pts,
                    src_time: f.src_time,
                    in_trim: f.in_trim,
                    excluded: f.excluded,
                    record,
                    samples: samples.clone(),
                })
            })
            .collect();
        if planned.is_empty() {
            return Ok(out);
        }
        let pc = PlannedClip {
            clip: c,
            group: String::new(),
            split: 0,
            targets: BTreeMap::new(),
            frames: planned,
        };
        let template = self.template.clone();
        let plane = (EYE_W * EYE_H) as usize;
        let mut current: Option<(u32, FrameCrops)> = None;
        let mut pending: Vec<(u32, FrameCrops)> = Vec::new();
        visit_clip(cat, &pc, &template, &mut |pf, s, crop| {
            if current.as_ref().map(|c| c.0) != Some(pf.idx) {
                if let Some(done) = current.take() {
                    pending.push(done);
                }
                current = Some((pf.idx, FrameCrops::default()));
            }
            let Some((_, crops)) = current.as_mut() else {
                return Ok(());
            };
            match crop {
                Crop::Eye(img) => {
                    let eyes = crops.eyes.get_or_insert_with(|| vec![0; 2 * plane]);
                    let ch = usize::from(s.eye == Some(Side::Right));
                    eyes[ch * plane..(ch + 1) * plane].copy_from_slice(img.as_raw());
                }
                Crop::Face(img) => crops.face = Some(planes(&img)),
            }
            Ok(())
        })?;
        pending.extend(current.take());
        let (idx, crops): (Vec<u32>, Vec<FrameCrops>) = pending.into_iter().unzip();
        let outputs = self.predict_frames(&crops, batch)?;
        out.extend(idx.into_iter().zip(outputs));
        Ok(out)
    }
}

/// Run `model` on the inputs that are there, `batch` at a time, and hand
/// each output to `put` with its input's position.
fn run_batched<'a>(
    model: &mut Classifier,
    inputs: impl Iterator<Item = Option<&'a [u8]>>,
    batch: usize,
    put: &mut dyn FnMut(usize, [f32; 2]),
) -> Result<()> {
    let batch = batch.max(1);
    let mut at: Vec<usize> = Vec::with_capacity(batch);
    let mut pixels: Vec<u8> = Vec::new();
    let mut flush = |at: &mut Vec<usize>, pixels: &mut Vec<u8>| -> Result<()> {
        for (i, v) in at.iter().zip(model.predict(pixels, at.len())?) {
            put(*i, v);
        }
        at.clear();
        pixels.clear();
        Ok(())
    };
    for (i, px) in inputs.enumerate() {
        let Some(px) = px else { continue };
        at.push(i);
        pixels.extend_from_slice(px);
        if at.len() == batch {
            flush(&mut at, &mut pixels)?;
        }
    }
    if !at.is_empty() {
        flush(&mut at, &mut pixels)?;
    }
    Ok(())
}

/// An RGB picture as three planes, R then G then B.
fn planes(img: &RgbImage) -> Vec<u8> {
    let n = (img.width() * img.height()) as usize;
    let mut out = vec![0; 3 * n];
    for (i, px) in img.as_raw().chunks_exact(3).enumerate() {
        for (ch, v) in px.iter().enumerate() {
            out[ch * n + i] = *v;
        }
    }
    out
}

/// The crops of one frame for the models that want them.
pub(crate) fn crops_of(
    img: &RgbImage,
    rec: &FaceRecord,
    template: &Template,
    eyes: bool,
    face: bool,
) -> FrameCrops {
    let t = &rec.transform;
    FrameCrops {
        eyes: eyes.then(|| {
            let mut v = eye_crop(img, t, template, false).into_raw();
            v.extend(eye_crop(img, t, template, true).into_raw());
            v
        }),
        face: face.then(|| planes(&face_crop(img, t))),
    }
}

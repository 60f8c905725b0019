//! The complementary classifiers in the retargeting pipeline (paper §3.5.1,
//! §3.5.3): the blink model on both aligned eye crops of a frame and the
//! puff/sneer model on its aligned face crop, through ONNX Runtime. The
//! crops are cut exactly as the export and training cut them: a catalogued
//! clip goes through the export's own crop pass, a video file's frames are
//! cropped by the face-stage workers as they go.

use anyhow::{Context, Result};
use image::RgbImage;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use facereel_catalog::{Catalog, ClipFilter};
use facereel_core::labels::Side;
use facereel_dataset::crops::{visit_clip, Crop};
use facereel_dataset::kind::ModelKind;
use facereel_dataset::{PlannedClip, PlannedFrame, Sample};
use facereel_face::align::{
    eye_crop, eye_crop_reads, face_crop, face_crop_reads, Template, EYE_H, EYE_W,
};
use facereel_face::record::FaceRecord;
use facereel_media::PixelRect;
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
    models: Models,
    /// Which models were asked for: known before they have loaded.
    wants: (bool, bool),
    template: Template,
}

/// The blink and puff/sneer sessions, or the thread still making them.
enum Models {
    Ready {
        blink: Option<Classifier>,
        special: Option<Classifier>,
    },
    Loading(std::thread::JoinHandle<Result<Loaded>>),
    /// Loading failed; the cause, for every later call.
    Failed(String),
}

type Loaded = (Option<Classifier>, Option<Classifier>);

impl Classifiers {
    /// Load the given models, each checked against its kind.
    pub fn load(blink: Option<&Path>, special: Option<&Path>) -> Result<Classifiers> {
        let (b, s) = load_both(blink, special)?;
        Ok(Classifiers {
            wants: (b.is_some(), s.is_some()),
            models: Models::Ready {
                blink: b,
                special: s,
            },
            template: Template::default_template()?,
        })
    }

    /// As [`load`](Self::load), the sessions made on a thread of their own while
    /// the caller goes on (a few tenths of a second, mostly on one core): the first
    /// call that runs a model waits for them and fails with their error, if any. A
    /// model file that is missing or a folder is an error here, at once.
    pub fn load_in_background(
        blink: Option<PathBuf>,
        special: Option<PathBuf>,
    ) -> Result<Classifiers> {
        for (p, flag) in [(&blink, "blink-model"), (&special, "special-model")] {
            if let Some(p) = p {
                facereel_models::infer::check_model_path(p)
                    .with_context(|| format!("--{flag} {}", p.display()))?;
            }
        }
        let wants = (blink.is_some(), special.is_some());
        let loading = std::thread::Builder::new()
            .name("load classifiers".into())
            .spawn(move || load_both(blink.as_deref(), special.as_deref()))
            .context("cannot start a thread to load the classifiers")?;
        Ok(Classifiers {
            models: Models::Loading(loading),
            wants,
            template: Template::default_template()?,
        })
    }

    /// The sessions, waiting for them if they are still loading.
    fn sessions(&mut self) -> Result<(&mut Option<Classifier>, &mut Option<Classifier>)> {
        // Only the first call finds the thread; every later one goes straight to the match.
        if matches!(self.models, Models::Loading(_)) {
            let pending = std::mem::replace(&mut self.models, Models::Failed(String::new()));
            if let Models::Loading(h) = pending {
                self.models = match h.join() {
                    Ok(Ok((blink, special))) => Models::Ready { blink, special },
                    Ok(Err(e)) => Models::Failed(format!("{e:#}")),
                    Err(_) => Models::Failed("loading the classifiers failed unexpectedly".into()),
                };
            }
        }
        match &mut self.models {
            Models::Ready { blink, special } => Ok((blink, special)),
            Models::Failed(e) => Err(anyhow::anyhow!("{e}")),
            Models::Loading(_) => Err(anyhow::anyhow!("the classifiers have not loaded")),
        }
    }

    /// Whether no model was asked for.
    pub fn is_empty(&self) -> bool {
        self.wants == (false, false)
    }

    /// Which crops the models need.
    pub fn wants(&self) -> (bool, bool) {
        self.wants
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
        let (blink, special) = self.sessions()?;
        if let Some(m) = blink.as_mut() {
            let eyes = frames.iter().map(|f| f.eyes.as_deref());
            run_batched(m, eyes, batch, &mut |i, v| out[i].blink = Some(v))?;
        }
        if let Some(m) = special.as_mut() {
            let faces = frames.iter().map(|f| f.face.as_deref());
            run_batched(m, faces, batch, &mut |i, v| out[i].special = Some(v))?;
        }
        Ok(out)
    }

    /// Run the models on a thread of their own, `batch` frames per call,
    /// while `produce` makes the frames on the caller's thread, so that
    /// decoding and the face stage go on while the models run. `produce`
    /// hands each frame's crops, with a tag, to the function it is given;
    /// `consume` gets each tag with its frame's outputs, in the order they
    /// were handed over, on the caller's thread.
    pub fn overlapped<T: Send>(
        &mut self,
        batch: usize,
        produce: impl FnOnce(&mut dyn FnMut(T, FrameCrops) -> Result<()>) -> Result<()>,
        consume: &mut dyn FnMut(T, ModelOutputs) -> Result<()>,
    ) -> Result<()> {
        let batch = batch.max(1);
        std::thread::scope(|s| {
            // Two batches in flight: one running, one filling.
            let (tx, rx) = std::sync::mpsc::sync_channel::<(T, FrameCrops)>(2 * batch);
            let (done_tx, done_rx) = std::sync::mpsc::channel::<(T, ModelOutputs)>();
            let models = &mut *self;
            let worker = s.spawn(move || -> Result<()> {
                let mut tags: Vec<T> = Vec::with_capacity(batch);
                let mut crops: Vec<FrameCrops> = Vec::with_capacity(batch);
                let mut flush = |tags: &mut Vec<T>, crops: &mut Vec<FrameCrops>| -> Result<()> {
                    let outputs = models.predict_frames(crops, batch)?;
                    crops.clear();
                    for pair in tags.drain(..).zip(outputs) {
                        // The caller has stopped reading: nothing left to do.
                        if done_tx.send(pair).is_err() {
                            break;
                        }
                    }
                    Ok(())
                };
                for (t, c) in rx.iter() {
                    tags.push(t);
                    crops.push(c);
                    if tags.len() == batch {
                        flush(&mut tags, &mut crops)?;
                    }
                }
                if !tags.is_empty() {
                    flush(&mut tags, &mut crops)?;
                }
                Ok(())
            });
            let produced = produce(&mut |t, c| {
                tx.send((t, c))
                    .map_err(|_| anyhow::anyhow!("the classifiers stopped"))?;
                while let Ok((t, o)) = done_rx.try_recv() {
                    consume(t, o)?;
                }
                Ok(())
            });
            drop(tx);
            let mut consumed = Ok(());
            if produced.is_ok() {
                for (t, o) in done_rx.iter() {
                    consumed = consume(t, o);
                    if consumed.is_err() {
                        break;
                    }
                }
            }
            drop(done_rx);
            let ran = worker
                .join()
                .map_err(|_| anyhow::anyhow!("the classifier thread panicked"))?;
            // The models' own error says more than that they stopped.
            ran?;
            produced?;
            consumed
        })
    }

    /// The models' outputs for every frame of a catalogued clip in `range` that has a
    /// face, from one decode of the clip, `batch` frames per model call on
    /// a thread of their own while the clip decodes.
    pub fn clip_outputs(
        &mut self,
        cat: &Catalog,
        clip: i64,
        range: std::ops::RangeInclusive<u32>,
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
            .filter(|f| range.contains(&f.idx))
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
        self.overlapped(
            batch,
            |send| {
                // A frame's crops arrive one sample at a time; it is whole
                // once the next frame's first one comes.
                let mut current: Option<(u32, FrameCrops)> = None;
                visit_clip(cat, &pc, &template, &mut |pf, s, crop| {
                    if current.as_ref().map(|c| c.0) != Some(pf.idx) {
                        if let Some((idx, crops)) = current.take() {
                            send(idx, crops)?;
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
                if let Some((idx, crops)) = current.take() {
                    send(idx, crops)?;
                }
                Ok(())
            },
            &mut |idx, m| {
                out.insert(idx, m);
                Ok(())
            },
        )?;
        Ok(out)
    }
}

impl Drop for Classifiers {
    /// Waits for a load still in progress: a process must not exit while another thread
    /// is inside ONNX Runtime's session set-up (a run that fails before its first model
    /// call returns here).
    fn drop(&mut self) {
        if let Models::Loading(h) =
            std::mem::replace(&mut self.models, Models::Failed(String::new()))
        {
            let _ = h.join();
        }
    }
}

/// Both models' sessions, each checked against its kind; an error names the flag and file.
fn load_both(blink: Option<&Path>, special: Option<&Path>) -> Result<Loaded> {
    let load = |p: Option<&Path>, kind: ModelKind, flag: &str| -> Result<Option<Classifier>> {
        p.map(|p| {
            Classifier::load(p, Some(kind), 1).with_context(|| format!("--{flag} {}", p.display()))
        })
        .transpose()
    };
    Ok((
        load(blink, ModelKind::Blink, "blink-model")?,
        load(special, ModelKind::Special, "special-model")?,
    ))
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

/// The pixels [`crops_of`] reads for these crops, in picture coordinates (not clipped to
/// it); `None` when none is asked for or a transform places no finite crop.
pub(crate) fn crops_reads(
    rec: &FaceRecord,
    template: &Template,
    eyes: bool,
    face: bool,
) -> Option<PixelRect> {
    let t = &rec.transform;
    let mut parts = Vec::with_capacity(3);
    if eyes {
        parts.push(eye_crop_reads(t, template, false)?);
        parts.push(eye_crop_reads(t, template, true)?);
    }
    if face {
        parts.push(face_crop_reads(t)?);
    }
    parts.into_iter().reduce(|a, b| a.union(&b))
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

#[cfg(test)]
mod tests {
    use super::*;

    fn none() -> Classifiers {
        Classifiers::load(None, None).unwrap()
    }

    /// Frames come back in the order they were handed over, every one,
    /// whatever the batch (none of these is a multiple of 100).
    #[test]
    fn overlapped_frames_come_back_in_order() {
        for batch in [1, 7, 16, 300] {
            let mut seen = Vec::new();
            none()
                .overlapped(
                    batch,
                    |send| (0..100u32).try_for_each(|i| send(i, FrameCrops::default())),
                    &mut |i, m| {
                        assert_eq!(m, ModelOutputs::default());
                        seen.push(i);
                        Ok(())
                    },
                )
                .unwrap();
            assert_eq!(seen, (0..100).collect::<Vec<_>>(), "batch {batch}");
        }
    }

    /// An error on either side ends the run with that error, and the
    /// classifier thread with it (the scope would hang otherwise).
    #[test]
    fn overlapped_stops_on_the_first_error_of_either_side() {
        let err = none()
            .overlapped(
                4,
                |send| {
                    for i in 0..10u32 {
                        send(i, FrameCrops::default())?;
                    }
                    anyhow::bail!("frame 10 is damaged")
                },
                &mut |_, _| Ok(()),
            )
            .unwrap_err();
        assert_eq!(err.to_string(), "frame 10 is damaged");
        let mut sent = 0;
        let err = none()
            .overlapped(
                2,
                |send| {
                    for i in 0..10_000u32 {
                        send(i, FrameCrops::default())?;
                        sent += 1;
                    }
                    Ok(())
                },
                &mut |i, _| {
                    if i == 5 {
                        anyhow::bail!("the output pipe closed at frame {i}")
                    }
                    Ok(())
                },
            )
            .unwrap_err();
        assert_eq!(err.to_string(), "the output pipe closed at frame 5");
        assert!(sent < 10_000, "frames went on after the error");
    }

    /// A missing model is an error at once, before any thread starts; one that is not
    /// ONNX is an error at the first model call, and at every one after it.
    #[test]
    fn background_loading_reports_each_failure_where_it_is_found() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.onnx");
        let e = Classifiers::load_in_background(Some(missing), None)
            .err()
            .unwrap();
        let e = format!("{e:#}");
        assert!(
            e.contains("--blink-model") && e.contains("missing.onnx"),
            "{e}"
        );

        let junk = dir.path().join("junk.onnx");
        std::fs::write(&junk, b"not a model").unwrap();
        let mut models = Classifiers::load_in_background(None, Some(junk)).unwrap();
        assert_eq!(models.wants(), (false, true));
        assert!(!models.is_empty());
        let crops = [FrameCrops::default()];
        for _ in 0..2 {
            let e = format!("{:#}", models.predict_frames(&crops, 1).unwrap_err());
            assert!(
                e.contains("--special-model") && e.contains("junk.onnx"),
                "{e}"
            );
        }

        // Nothing asked for: nothing to wait for, and empty outputs.
        let mut none = Classifiers::load_in_background(None, None).unwrap();
        assert!(none.is_empty());
        assert_eq!(
            none.predict_frames(&crops, 1).unwrap(),
            vec![ModelOutputs::default()]
        );
    }
}

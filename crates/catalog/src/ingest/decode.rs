//! Decoding a catalogued clip to 30 fps frame rows.

use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use std::path::Path;

use crate::{Catalog, Clip, FrameRow};
use facereel_face::record::FaceRecord;
use facereel_face::Analyzer;
use facereel_media::{Fps30Decoder, RgbConverter, Window};

/// What decoding one clip did.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DecodeOutcome {
    /// The clip.
    pub clip_id: i64,
    /// 30 fps frames stored.
    pub frames: u64,
    /// Source pictures decoded: from the file's start, so a segment's
    /// lead-in is counted too.
    pub source_frames: u64,
    /// Frames in which the face stage found a face (0 without a face stage).
    pub faces: u64,
    /// Wall time of the decode, seconds.
    pub seconds: f64,
}

/// Expected number of 30 fps frames of a clip, for progress bars.
pub fn expected_frames(cat: &Catalog, clip: &Clip) -> Result<u64> {
    let file = cat.file(clip.file_id)?;
    let end = clip
        .seg_to
        .unwrap_or(file.probe.duration_s)
        .min(file.probe.duration_s);
    Ok(((end - clip.seg_from).max(0.0) * 30.0).round() as u64)
}

/// Decode one clip into frame rows, running the face stage on every frame
/// in the same pass when `analyzers` is not empty (one per worker thread).
/// `on_frame` is called after every frame (for progress).
///
/// The new rows are staged and replace the clip's old frames and faces in
/// one commit, so an earlier decode stays whole until then. On error:
/// a clip that was decoded keeps its earlier decode; a clip stopped by
/// Ctrl-C or by a lack of resources (full disk) stays as it was, to be
/// decoded again as it is; any other clip is marked failed with the cause.
/// The error is returned in every case.
pub fn decode_clip(
    cat: &Catalog,
    clip: &Clip,
    analyzers: &mut [Box<dyn Analyzer>],
    on_frame: &mut dyn FnMut(u64),
) -> Result<DecodeOutcome> {
    match decode_inner(cat, clip, analyzers, false, on_frame) {
        Ok(o) => Ok(o),
        Err(e) => {
            let _ = cat.release_claim(clip.id);
            if facereel_core::interrupt::is_interrupted(&e) {
                return Err(e);
            }
            if clip.status == "decoded" {
                return Err(e.context(format!(
                    "clip {} keeps its earlier decode ({} frames)",
                    clip.id, clip.frame_count
                )));
            }
            if crate::is_resource_error(&e, cat.path()) {
                return Err(e.context(format!(
                    "clip {} stays {} (not failed): run `facereel decode` again once there is room",
                    clip.id, clip.status
                )));
            }
            let msg = format!("{e:#}");
            cat.mark_failed(clip.id, &msg).with_context(|| {
                format!("and recording the failure of clip {} failed too", clip.id)
            })?;
            Err(e)
        }
    }
}

/// Run the face stage again on a decoded clip, replacing its face rows only
/// (after a model change). The clip's frames and status are kept; on error
/// its old face rows stay.
pub fn refresh_faces(
    cat: &Catalog,
    clip: &Clip,
    analyzers: &mut [Box<dyn Analyzer>],
    on_frame: &mut dyn FnMut(u64),
) -> Result<DecodeOutcome> {
    decode_inner(cat, clip, analyzers, true, on_frame)
}

fn decode_inner(
    cat: &Catalog,
    clip: &Clip,
    analyzers: &mut [Box<dyn Analyzer>],
    faces_only: bool,
    on_frame: &mut dyn FnMut(u64),
) -> Result<DecodeOutcome> {
    let started = std::time::Instant::now();
    let file = cat.file(clip.file_id)?;
    let path = Path::new(&file.path);
    super::import::verify_media(cat, &file)?;
    let stop = || -> Result<()> {
        if facereel_core::interrupt::requested() {
            return Err(facereel_core::interrupt::Interrupted.into());
        }
        Ok(())
    };
    let window = Window {
        from: clip.seg_from,
        to: clip.seg_to,
    };
    let mut dec = Fps30Decoder::open(path, window).with_context(|| file.path.clone())?;
    let mut writer = if faces_only {
        cat.face_writer(clip.id)?
    } else {
        cat.frame_writer(clip.id)?
    };
    if let Some(a) = analyzers.first() {
        writer.set_face_models(a.models_id());
    }
    let mut n = 0u64;
    let mut found = 0u64;
    if analyzers.is_empty() {
        while let Some(f) = dec.next_frame().with_context(|| file.path.clone())? {
            writer.push(FrameRow {
                idx: f.slot.0,
                src_pts: f.src_pts,
                src_time: f.src_time,
            })?;
            n += 1;
            on_frame(n);
            stop()?;
        }
    } else {
        // The decoder runs here; RGB conversion and the face stage run on one
        // worker per analyzer, each with its own converter (the picture is then
        // read by the core that wrote it, and the buffers stay with the worker).
        // Results come back in any order (rows are keyed by frame index). The
        // bounded queue of decoded frames (references, not copies) keeps memory flat.
        //
        // A 30 fps frame that repeats the previous frame's source picture (every
        // fourth frame of a 24 fps file) is the same pixels, so it gets a copy of
        // that frame's record instead of a second, identical analysis.
        //
        // Each analyzer gets runs of consecutive pictures (`Runs`) on a queue of
        // its own, so that it can follow the face from one picture to the next.
        type Job = (u32, ffmpeg_next::frame::Video, u32, bool);
        type Done = (u32, Result<Option<FaceRecord>>);
        let mut runs = facereel_face::track::Runs::new(analyzers[0].run_length(), analyzers.len());
        let (res_tx, res_rx) = std::sync::mpsc::channel::<Done>();
        std::thread::scope(|s| -> Result<()> {
            let mut job_txs = Vec::with_capacity(analyzers.len());
            for a in analyzers.iter_mut() {
                let (job_tx, job_rx) = std::sync::mpsc::sync_channel::<Job>(runs.queue());
                job_txs.push(job_tx);
                let res_tx = res_tx.clone();
                s.spawn(move || {
                    let mut rgb = RgbConverter::new();
                    while let Ok((idx, frame, rotation, follows)) = job_rx.recv() {
                        // Converted as far as the face stage asks: a followed face needs
                        // only the part of the frame around it.
                        let face = a.analyze_source(
                            &mut facereel_media::LazyRgb::new(&mut rgb, &frame, rotation),
                            follows,
                        );
                        if res_tx.send((idx, face)).is_err() {
                            return;
                        }
                    }
                });
            }
            drop(res_tx);
            let mut repeats = Repeats::default();
            let drain = |writer: &mut crate::FrameWriter<'_>,
                         repeats: &mut Repeats,
                         found: &mut u64,
                         block: bool|
             -> Result<()> {
                loop {
                    let got = if block {
                        match res_rx.recv() {
                            Ok(r) => r,
                            Err(_) => return Ok(()),
                        }
                    } else {
                        match res_rx.try_recv() {
                            Ok(r) => r,
                            Err(_) => return Ok(()),
                        }
                    };
                    let (idx, face) = got;
                    let face = face.with_context(|| format!("face stage on frame {idx}"))?;
                    for i in repeats.analysed(idx, &face) {
                        if face.is_some() {
                            *found += 1;
                        }
                        writer.push_face(i, face.clone())?;
                    }
                    if face.is_some() {
                        *found += 1;
                    }
                    writer.push_face(idx, face)?;
                }
            };
            let result = (|| -> Result<()> {
                while let Some(f) = dec.next_frame().with_context(|| file.path.clone())? {
                    let idx = f.slot.0;
                    if !faces_only {
                        writer.push(FrameRow {
                            idx,
                            src_pts: f.src_pts,
                            src_time: f.src_time,
                        })?;
                    }
                    match repeats.frame(idx, f.src_index) {
                        Repeat::New => {
                            let frame = facereel_media::share_frame(f.frame)?;
                            let (w, follows) = runs.next_frame();
                            job_txs[w]
                                .send((idx, frame, f.rotation, follows))
                                .map_err(|_| anyhow!("the face stage stopped"))?;
                        }
                        Repeat::Waiting => {}
                        Repeat::Known(face) => {
                            if face.is_some() {
                                found += 1;
                            }
                            writer.push_face(idx, *face)?;
                        }
                    }
                    n += 1;
                    on_frame(n);
                    stop()?;
                    drain(&mut writer, &mut repeats, &mut found, false)?;
                }
                Ok(())
            })();
            drop(job_txs);
            // Wait for the workers to finish what is queued, even after an error.
            let rest = drain(&mut writer, &mut repeats, &mut found, true);
            result.and(rest)
        })?;
    }
    let stats = dec.stats().clone();
    if stats.corrupt > 0 {
        bail!(
            "{}: {} damaged packets or pictures; the file is corrupt (re-export or re-copy it, \
             then `facereel decode --retry-failed`)",
            file.path,
            stats.corrupt
        );
    }
    if n == 0 {
        bail!("{}: no frame falls inside the clip's segment", file.path);
    }
    let stored = writer.commit()?;
    Ok(DecodeOutcome {
        clip_id: clip.id,
        frames: if faces_only { n } else { stored },
        source_frames: stats.source_frames,
        faces: found,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// What to do with a 30 fps frame in the face pass.
#[derive(Debug, PartialEq)]
enum Repeat {
    /// A source picture not seen before: analyse it.
    New,
    /// The previous picture again, its analysis still running: the record follows it.
    Waiting,
    /// The previous picture again, with its record (boxed: a record is large, the
    /// other answers are nothing).
    Known(Box<Option<FaceRecord>>),
}

/// Frames that repeat the source picture of the frame before them. Repeats are
/// always consecutive (the 30 fps grid holds a picture until the next one), so
/// only the latest analysed picture is remembered.
#[derive(Default)]
struct Repeats {
    /// Source index and frame index of the latest picture sent for analysis.
    latest: Option<(u64, u32)>,
    /// Its record, once back.
    latest_face: Option<Option<FaceRecord>>,
    /// Repeating frames waiting for the record of the frame they repeat.
    waiting: std::collections::HashMap<u32, Vec<u32>>,
}

impl Repeats {
    /// Frame `idx` shows source picture `src`.
    fn frame(&mut self, idx: u32, src: u64) -> Repeat {
        match self.latest {
            Some((s, first)) if s == src => match &self.latest_face {
                Some(face) => Repeat::Known(Box::new(face.clone())),
                None => {
                    self.waiting.entry(first).or_default().push(idx);
                    Repeat::Waiting
                }
            },
            _ => {
                self.latest = Some((src, idx));
                self.latest_face = None;
                Repeat::New
            }
        }
    }

    /// The record of frame `idx` is back: the frames that repeat it, which get it too.
    fn analysed(&mut self, idx: u32, face: &Option<FaceRecord>) -> Vec<u32> {
        if matches!(self.latest, Some((_, first)) if first == idx) {
            self.latest_face = Some(face.clone());
        }
        self.waiting.remove(&idx).unwrap_or_default()
    }
}

/// Decode frame `idx` of a clip as an upright RGB picture.
pub fn frame_image(cat: &Catalog, clip: i64, idx: u32) -> Result<image::RgbImage> {
    let c = cat.clip(clip)?;
    let file = cat.file(c.file_id)?;
    super::import::verify_media(cat, &file)?;
    let window = Window {
        from: c.seg_from,
        to: c.seg_to,
    };
    let mut dec =
        Fps30Decoder::open(Path::new(&file.path), window).with_context(|| file.path.clone())?;
    while let Some(f) = dec.next_frame()? {
        if f.slot.0 == idx {
            return Ok(RgbConverter::new()
                .convert(f.frame, f.rotation)?
                .into_image());
        }
    }
    bail!("clip {clip} has no frame {idx}")
}

#[cfg(test)]
mod tests {
    use super::{Repeat, Repeats};

    #[test]
    fn repeated_pictures_share_one_analysis_whenever_it_comes_back() {
        let mut r = Repeats::default();
        // Pictures 0, 0, 1, 2, 2, 2 on frames 0..6; picture 0's record comes back late,
        // picture 2's between its repeats.
        assert_eq!(r.frame(0, 0), Repeat::New);
        assert_eq!(r.frame(1, 0), Repeat::Waiting);
        assert_eq!(r.frame(2, 1), Repeat::New);
        assert_eq!(r.analysed(0, &None), vec![1]);
        assert_eq!(r.analysed(2, &None), Vec::<u32>::new());
        assert_eq!(r.frame(3, 2), Repeat::New);
        assert_eq!(r.frame(4, 2), Repeat::Waiting);
        assert_eq!(r.analysed(3, &None), vec![4]);
        assert_eq!(r.frame(5, 2), Repeat::Known(Box::new(None)));
        // A later picture is analysed even when an earlier one had the same record.
        assert_eq!(r.frame(6, 3), Repeat::New);
    }
}

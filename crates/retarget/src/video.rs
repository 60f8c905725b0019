//! The face stage over any video file, outside the catalog: frames at 30 fps
//! through one analyzer per worker thread, handed back in frame order (for
//! `facereel retarget VIDEO`, which needs them in order for its calibration
//! and smoothing).

use anyhow::{anyhow, Context, Result};
use std::collections::BTreeMap;
use std::path::Path;

use crate::classifiers::{crops_of, crops_reads, FrameCrops};
use facereel_face::align::Template;
use facereel_face::record::FaceRecord;
use facereel_face::{Analyzer, FrameSource};
use facereel_media::{Fps30Decoder, LazyRgb, RgbConverter, Window};

/// Decoded pictures queued for one analyzer at most: a run of the tracker (each holds
/// one of the decoder's buffers, so the queue is kept short).
const QUEUE: usize = 10;

/// A frame as the workers leave it, waiting for its turn. The few waiting at a time are
/// held in place in a map, so the size of the empty variant costs nothing worth a box.
#[allow(clippy::large_enum_variant)]
enum Slot {
    /// A picture of its own: its face, if any, and the classifiers' crops.
    Analysed(Option<FaceRecord>, FrameCrops),
    /// The same source picture as the frame before it (a source below 30 fps).
    Repeat,
}

/// Run the face stage on every 30 fps frame of `path`; `on_face` gets them
/// in order. Returns the number of frames.
/// `crops` (the template, eyes?, face?) has the workers also cut the
/// classifiers' crops of each frame with a face. A frame that shows the same
/// source picture as the one before it is not analysed again, as in the
/// catalog's decode: it gets that frame's face, and no crops (`None`), for its
/// outputs are that frame's too.
pub fn faces_in_order(
    path: &Path,
    analyzers: &mut [Box<dyn Analyzer>],
    crops: Option<(&Template, bool, bool)>,
    on_face: &mut dyn FnMut(u32, Option<FaceRecord>, Option<FrameCrops>) -> Result<()>,
) -> Result<u32> {
    let name = path.display().to_string();
    let mut dec = Fps30Decoder::open(path, Window::whole()).with_context(|| name.clone())?;
    // Each analyzer gets runs of consecutive frames on a queue of its own, so
    // that it can follow the face from one frame to the next.
    let Some(first) = analyzers.first() else {
        anyhow::bail!("no face stage to run");
    };
    let mut runs = facereel_face::track::Runs::new(first.run_length(), analyzers.len());
    type Job = (u32, facereel_media::VideoFrame, u32, bool);
    type Done = (u32, Result<(Option<FaceRecord>, FrameCrops)>);
    let (res_tx, res_rx) = std::sync::mpsc::channel::<Done>();
    let mut n = 0u32;
    let mut next = 0u32;
    let mut waiting: BTreeMap<u32, Slot> = BTreeMap::new();
    // The face of the last frame handed on, for the frames that repeat its picture.
    let mut last: Option<FaceRecord> = None;
    std::thread::scope(|s| -> Result<()> {
        let mut job_txs = Vec::with_capacity(analyzers.len());
        for a in analyzers.iter_mut() {
            let (job_tx, job_rx) = std::sync::mpsc::sync_channel::<Job>(runs.queue().min(QUEUE));
            job_txs.push(job_tx);
            let res_tx = res_tx.clone();
            s.spawn(move || {
                // Each worker turns its own pictures to RGB, as the catalog's decode does,
                // and only as far as asked: a followed face and its crops need only the
                // part of the frame around them.
                let mut rgb = RgbConverter::new();
                while let Ok((idx, frame, rotation, follows)) = job_rx.recv() {
                    let mut pic = LazyRgb::new(&mut rgb, &frame, rotation);
                    let done = analyse(&mut **a, &mut pic, follows, crops);
                    if res_tx.send((idx, done)).is_err() {
                        return;
                    }
                }
            });
        }
        drop(res_tx);
        let mut take = |idx: u32, slot: Result<Slot>| -> Result<()> {
            let slot = slot.with_context(|| format!("face stage on frame {idx}"))?;
            waiting.insert(idx, slot);
            while let Some(slot) = waiting.remove(&next) {
                match slot {
                    Slot::Analysed(face, cut) => {
                        last.clone_from(&face);
                        on_face(next, face, Some(cut))?;
                    }
                    Slot::Repeat => on_face(next, last.clone(), None)?,
                }
                next += 1;
            }
            Ok(())
        };
        let analysed = |(idx, done): Done| (idx, done.map(|(face, cut)| Slot::Analysed(face, cut)));
        let result = (|| -> Result<()> {
            let mut last_picture = None;
            while let Some(f) = dec.next_frame().with_context(|| name.clone())? {
                n += 1;
                if last_picture.replace(f.src_index) == Some(f.src_index) {
                    take(f.slot.0, Ok(Slot::Repeat))?;
                    continue;
                }
                let frame = facereel_media::share_frame(f.frame)?;
                let (w, follows) = runs.next_frame();
                job_txs[w]
                    .send((f.slot.0, frame, f.rotation, follows))
                    .map_err(|_| anyhow!("the face stage stopped"))?;
                while let Ok(got) = res_rx.try_recv() {
                    let (idx, slot) = analysed(got);
                    take(idx, slot)?;
                }
            }
            Ok(())
        })();
        drop(job_txs);
        // Let the workers finish what is queued, even after an error.
        let mut rest = Ok(());
        for got in res_rx.iter() {
            if rest.is_ok() {
                let (idx, slot) = analysed(got);
                rest = take(idx, slot);
            }
        }
        result.and(rest)
    })?;
    if dec.stats().corrupt > 0 {
        anyhow::bail!(
            "{name}: {} damaged packets or pictures; the file is corrupt",
            dec.stats().corrupt
        );
    }
    if n == 0 {
        anyhow::bail!("{name}: no video frames");
    }
    Ok(n)
}

/// One picture through the face stage, then the classifiers' crops of its face, if any,
/// cut from a picture that holds the pixels they read.
fn analyse(
    a: &mut dyn Analyzer,
    pic: &mut LazyRgb<'_>,
    follows: bool,
    crops: Option<(&Template, bool, bool)>,
) -> Result<(Option<FaceRecord>, FrameCrops)> {
    let face = a.analyze_source(pic, follows)?;
    let cut = match (&face, crops) {
        (Some(rec), Some((t, eyes, want_face))) => {
            let (w, h) = pic.dims();
            let reads = crops_reads(rec, t, eyes, want_face).map(|r| r.clipped(w, h));
            let img = match reads {
                Some(r) if !pic.is_whole() && !r.is_empty() => FrameSource::part(pic, r)?.0,
                _ => FrameSource::whole(pic)?,
            };
            crops_of(img, rec, t, eyes, want_face)
        }
        _ => FrameCrops::default(),
    };
    Ok((face, cut))
}

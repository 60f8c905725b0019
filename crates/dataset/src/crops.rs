//! The aligned crops of a planned clip, rebuilt from its video: the clip is
//! decoded once, in order, and each planned sample's crop is made through the
//! stored transform. The export writes them as PNG; training and evaluation
//! take them in memory, so all three see the same pixels.

use anyhow::{bail, Context, Result};
use image::{GrayImage, RgbImage};
use std::collections::BTreeMap;
use std::path::Path;

use super::{PlannedClip, PlannedFrame, Sample};
use facereel_catalog::Catalog;
use facereel_core::labels::Side;
use facereel_face::align::{eye_crop, face_crop, Template};
use facereel_media::{Fps30Decoder, RgbConverter, Window};

/// One crop: a 16x40 grey eye (the subject's right eye mirrored) or a
/// 128x128 RGB face.
pub enum Crop {
    /// An eye crop.
    Eye(GrayImage),
    /// A face crop.
    Face(RgbImage),
}

/// Decode `pc`'s clip and call `f` with every planned sample's crop, frame by
/// frame. Fails, naming the fix, when the video moved, changed or lacks a
/// planned frame.
pub fn visit_clip(
    cat: &Catalog,
    pc: &PlannedClip,
    template: &Template,
    f: &mut dyn FnMut(&PlannedFrame, &Sample, Crop) -> Result<()>,
) -> Result<()> {
    let clip = &pc.clip;
    let file = cat.file(clip.file_id)?;
    let path = Path::new(&file.path);
    facereel_catalog::ingest::verify_media(cat, &file)?;
    let wanted: BTreeMap<u32, &PlannedFrame> = pc.frames.iter().map(|f| (f.idx, f)).collect();
    let last = wanted.keys().next_back().copied().unwrap_or(0);
    let mut found = 0usize;
    let window = Window {
        from: clip.seg_from,
        to: clip.seg_to,
    };
    // One pass through the clip, stopping after its last wanted frame.
    let mut dec = Fps30Decoder::open(path, window).with_context(|| file.path.clone())?;
    let mut rgb = RgbConverter::new();
    while let Some(fr) = dec.next_frame().with_context(|| file.path.clone())? {
        let idx = fr.slot.0;
        if idx > last {
            break;
        }
        let Some(pf) = wanted.get(&idx) else { continue };
        found += 1;
        let img = rgb.convert(fr.frame, fr.rotation)?.into_image();
        let t = &pf.record.transform;
        for s in &pf.samples {
            let crop = match s.eye {
                Some(eye) => Crop::Eye(eye_crop(&img, t, template, eye == Side::Right)),
                None => Crop::Face(face_crop(&img, t)),
            };
            f(pf, s, crop)?;
        }
        // The next frame's conversion reuses the buffer rather than new pages.
        rgb.recycle(img.into_raw());
    }
    if found != wanted.len() {
        bail!(
            "clip {}: {} of its frames were not in the video; decode it again (`facereel decode --force {}`)",
            clip.id,
            wanted.len() - found,
            clip.id
        );
    }
    Ok(())
}

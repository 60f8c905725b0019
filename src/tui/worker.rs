//! The slow work, off the UI thread: decoding frames for the player and
//! retargeting whole clips. One thread with its own catalog connection; it
//! serves the newest picture request first and drops the ones overtaken, so
//! holding a key down never builds a queue.

use anyhow::{Context, Result};
use image::RgbImage;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::sync::Arc;

use super::state::{Look, Track};
use crate::catalog::Catalog;
use crate::face::draw;
use crate::face::record::FaceRecord;
use crate::face::TemplatePoint;
use crate::l2w::solver::{catalog_neutral, ExpressionSolver, Neutral, Solver};
use crate::media::{PtsReader, RgbConverter};
use crate::models::l2w::Landmarks2Weights;
use crate::retarget::classifiers::Classifiers;
use crate::retarget::runtime::{RetargetConfig, Retargeter};
use crate::retarget::ReasonableArray;

pub enum Request {
    Track(i64),
    /// Frame `idx` of `clip`, fitted into `px` pixels; `cells` is echoed back.
    Picture {
        clip: i64,
        idx: u32,
        cells: (u16, u16),
        px: (u32, u32),
        look: Look,
    },
    HashModels(Vec<String>),
}

pub enum Reply {
    Track(Arc<Track>),
    Picture {
        clip: i64,
        idx: u32,
        cells: (u16, u16),
        look: Look,
        image: RgbImage,
    },
    Models(Vec<super::state::ModelFacts>),
    Failed(String),
}

/// The face records of every frame of a clip (`None`: no face, or not run).
pub fn clip_faces(cat: &Catalog, clip: i64) -> Result<Vec<Option<FaceRecord>>> {
    let n = cat.clip(clip)?.frame_count as usize;
    let mut out = vec![None; n];
    for f in cat.faces(clip, 0, u32::MAX)? {
        if let Some(slot) = out.get_mut(f.idx as usize) {
            *slot = f.record.filter(|_| f.found);
        }
    }
    Ok(out)
}

/// The models the player's weights come from, as `facereel retarget` takes them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrackModels {
    pub blink: Option<PathBuf>,
    pub special: Option<PathBuf>,
    pub l2w: Option<PathBuf>,
    /// The network (needs `l2w`) or the per-frame fit (needs no model).
    pub solver: Solver,
    /// What the expression weights are measured from.
    pub neutral: Neutral,
}

/// The player's models, loaded once and kept for every clip opened.
pub struct LoadedModels {
    classifiers: Option<Classifiers>,
    /// The network or the fit, measured from the neutral `TrackModels`
    /// names, as `facereel retarget` does.
    l2w: Option<ExpressionSolver>,
    /// ARKit's names: the l2w targets the player shows.
    keep: std::collections::BTreeSet<String>,
    /// The neutral of each actor as the last track of one of their clips
    /// found it, which the pictures draw without estimating it again.
    neutrals: HashMap<String, Option<crate::l2w::solver::ActorNeutral>>,
}

impl LoadedModels {
    pub fn load(models: &TrackModels) -> Result<LoadedModels> {
        let classifiers = if models.blink.is_some() || models.special.is_some() {
            Some(Classifiers::load(
                models.blink.as_deref(),
                models.special.as_deref(),
            )?)
        } else {
            None
        };
        let net = models
            .l2w
            .as_deref()
            .map(|p| {
                Landmarks2Weights::load(p).with_context(|| format!("--l2w-model {}", p.display()))
            })
            .transpose()?;
        let l2w = if net.is_some() || models.solver == Solver::Fit {
            Some(ExpressionSolver::new(
                net,
                &crate::character::Character::default_character()?,
                models.solver,
                models.neutral,
            )?)
        } else {
            None
        };
        let keep = crate::retarget::BlendshapeSet::arkit52()?
            .blendshapes
            .into_iter()
            .collect();
        Ok(LoadedModels {
            classifiers,
            l2w,
            keep,
            neutrals: HashMap::new(),
        })
    }
}

/// Retarget every frame of a clip, from its start, as `facereel retarget`
/// does (with the same models, when given).
pub fn track(
    cat: &Catalog,
    clip: i64,
    faces: &[Option<FaceRecord>],
    models: &mut LoadedModels,
) -> Result<Track> {
    let mut rt = Retargeter::new(RetargetConfig::default(), ReasonableArray::default_array()?);
    let outputs = match models.classifiers.as_mut() {
        Some(c) => c.clip_outputs(cat, clip, 0..=u32::MAX, crate::retarget::classifiers::BATCH)?,
        None => Default::default(),
    };
    let mut neutral = None;
    if let Some(solver) = models.l2w.as_mut() {
        let actor = cat.clip(clip)?.actor;
        let n = match solver.mode() {
            Neutral::Actor => catalog_neutral(cat, &actor, solver.fitter())?,
            _ => None,
        };
        models.neutrals.insert(actor.clone(), n.clone());
        let what = match (solver.mode(), &n) {
            (Neutral::Off, _) => "off".to_string(),
            (Neutral::Actor, Some(a)) if a.stored => format!("{actor}, stored"),
            (Neutral::Actor, Some(a)) => format!("{actor}, estimated from {} faces", a.faces),
            _ => "online, from the clip's first seconds".to_string(),
        };
        neutral = Some(format!("{what} · {}", solver.solver().name()));
        solver.start(n);
    }
    let mut frames = Vec::with_capacity(faces.len());
    let mut look = Vec::with_capacity(faces.len());
    for (i, f) in faces.iter().enumerate() {
        let others = match (models.l2w.as_mut(), f) {
            (Some(solver), Some(rec)) => {
                let mut w = solver.weights(rec)?;
                w.retain(|k, _| models.keep.contains(k));
                Some(w)
            }
            _ => None,
        };
        let m = outputs.get(&(i as u32)).copied().unwrap_or_default();
        frames.push(rt.frame_with(f.as_ref(), m, others.as_ref()));
        look.push(
            rt.last_eyes()
                .filter(|_| f.is_some())
                .map_or(0.0, |e| e.right.look.max(e.left.look)),
        );
    }
    let sum = rt.eye_summary();
    let eyes = match (sum.disagreement, sum.model_share) {
        (Some(d), Some(s)) => format!(
            "blink: {}; model and geometry disagree on {:.0}%, model share {:.2}",
            sum.blink_mode(),
            100.0 * d,
            s
        ),
        _ => format!("blink: {}", sum.blink_mode()),
    };
    Ok(Track {
        clip,
        frames,
        neutral,
        look,
        eyes,
    })
}

/// The models, loaded on first use; a load that failed is tried again on
/// the next clip (the error is shown for this one).
pub fn loaded<'a>(
    slot: &'a mut Option<LoadedModels>,
    models: &TrackModels,
) -> Result<&'a mut LoadedModels> {
    if slot.is_none() {
        *slot = Some(LoadedModels::load(models)?);
    }
    slot.as_mut()
        .ok_or_else(|| anyhow::anyhow!("internal: models not loaded"))
}

/// The neutral the player draws for `clip` with the marks: the actor's,
/// where the player's expression weights are measured from it (an l2w
/// model or the fit, with `Neutral::Actor`).
pub fn rest_of(
    cat: &Catalog,
    clip: i64,
    models: &TrackModels,
    loaded: Option<&LoadedModels>,
) -> Result<Option<Vec<TemplatePoint>>> {
    let solving = models.l2w.is_some() || models.solver == Solver::Fit;
    if !solving || models.neutral != Neutral::Actor {
        return Ok(None);
    }
    let actor = cat.clip(clip)?.actor;
    if let Some(n) = loaded.and_then(|m| m.neutrals.get(&actor)) {
        return Ok(n.as_ref().map(|n| n.points.clone()));
    }
    let character = crate::character::Character::default_character()?;
    let fitter = crate::character::fit::Fitter::new(
        &character,
        &crate::face::align::Template::default_template()?,
    )?;
    Ok(catalog_neutral(cat, &actor, &fitter)?.map(|n| n.points))
}

/// Pictures kept before the one asked for: a jump decodes from the keyframe
/// anyway, so the second before it is kept and stepping back costs nothing.
const KEEP_BEFORE: u32 = 30;
/// Pictures kept at most.
const CACHE: usize = 120;

/// The pictures of one clip, by frame index.
pub struct Pictures {
    pub clip: i64,
    reader: PtsReader,
    pts: Vec<i64>,
    /// Frame indices showing each source picture (several when the source
    /// rate is below 30 fps).
    by_pts: HashMap<i64, Vec<u32>>,
    faces: Vec<Option<FaceRecord>>,
    converter: RgbConverter,
    /// The picture's size as displayed (after rotation), in source pixels.
    size: (u32, u32),
    /// The region `z` zooms to: the clip's median face box, widened, in
    /// source pixels. One region for the whole clip, so the zoomed picture
    /// does not shake with the detector.
    face_region: Option<[f32; 4]>,
    /// Fitted pictures (without marks) and their scale, by frame and size.
    cache: HashMap<(u32, (u32, u32)), (RgbImage, f32)>,
    /// The actor's neutral (template frame), drawn with the marks where
    /// each frame's face would be at rest.
    rest: Option<Vec<TemplatePoint>>,
}

impl Pictures {
    pub fn open(cat: &Catalog, clip: i64, faces: Vec<Option<FaceRecord>>) -> Result<Pictures> {
        let c = cat.clip(clip)?;
        let file = cat.file(c.file_id)?;
        crate::ingest::verify_media(cat, &file)?;
        let pts: Vec<i64> = cat
            .frames(clip, 0, u32::MAX)?
            .into_iter()
            .map(|f| f.src_pts)
            .collect();
        let mut by_pts: HashMap<i64, Vec<u32>> = HashMap::new();
        for (i, p) in pts.iter().enumerate() {
            by_pts.entry(*p).or_default().push(i as u32);
        }
        let reader = PtsReader::open(Path::new(&file.path)).with_context(|| {
            format!(
                "{}: cannot open the clip's file (moved? `facereel relink` finds it)",
                file.path
            )
        })?;
        let face_region = face_region(&faces);
        Ok(Pictures {
            clip,
            reader,
            pts,
            by_pts,
            faces,
            converter: RgbConverter::new(),
            size: file.probe.display_size(),
            face_region,
            cache: HashMap::new(),
            rest: None,
        })
    }

    /// Draw `rest` (the neutral the weights are measured from, in the
    /// template's frame) with the marks.
    pub fn set_rest(&mut self, rest: Option<Vec<TemplatePoint>>) {
        self.rest = rest;
    }

    /// The marks of frame `idx` on a picture scaled by `scale`.
    fn marked(&self, img: &RgbImage, idx: u32, scale: f32) -> RgbImage {
        let Some(face) = self.faces.get(idx as usize).and_then(|f| f.as_ref()) else {
            return img.clone();
        };
        let mut out = draw::overlay_scaled(img, face, scale);
        if let Some(rest) = &self.rest {
            let pts: Vec<crate::face::Point> =
                rest.iter().map(|p| face.transform.invert(*p)).collect();
            draw::rest_scaled(&mut out, &pts, scale);
        }
        out
    }

    /// The frame as the player shows it: whole or zoomed to the face, with
    /// or without the face drawn on it, fitted into `px`.
    pub fn render_look(&mut self, idx: u32, px: (u32, u32), look: Look) -> Result<RgbImage> {
        let region = self
            .face_region
            .filter(|_| look.zoom)
            .map(|r| fit_region(r, self.size, px));
        let Some([x0, y0, x1, y1]) = region else {
            if look.dots {
                return self.render(idx, px);
            }
            return Ok(self.fitted(idx, px)?.0);
        };
        // Decode the whole frame at the size that gives the region `px`,
        // then cut the region out.
        let s = (px.0 as f32 / (x1 - x0)).min(px.1 as f32 / (y1 - y0));
        let big = (
            ((self.size.0 as f32 * s).ceil() as u32).max(1),
            ((self.size.1 as f32 * s).ceil() as u32).max(1),
        );
        let (frame, scale) = self.fitted(idx, big)?;
        let frame = if look.dots {
            self.marked(&frame, idx, scale)
        } else {
            frame
        };
        let cx = ((x0 * scale).floor().max(0.0) as u32).min(frame.width().saturating_sub(1));
        let cy = ((y0 * scale).floor().max(0.0) as u32).min(frame.height().saturating_sub(1));
        let cw = (((x1 - x0) * scale).round() as u32)
            .min(frame.width() - cx)
            .max(1);
        let ch = (((y1 - y0) * scale).round() as u32)
            .min(frame.height() - cy)
            .max(1);
        let cut = image::imageops::crop_imm(&frame, cx, cy, cw, ch).to_image();
        // The decoder does not enlarge; a small face is enlarged here so the
        // zoom fills the panel.
        let up = (px.0 as f32 / cw as f32).min(px.1 as f32 / ch as f32);
        if up > 1.01 {
            let (w, h) = (
                ((cw as f32 * up) as u32).min(px.0).max(1),
                ((ch as f32 * up) as u32).min(px.1).max(1),
            );
            return Ok(image::imageops::resize(
                &cut,
                w,
                h,
                image::imageops::FilterType::Triangle,
            ));
        }
        Ok(cut)
    }

    /// The frame fitted into `px` (keeping its shape), with its face drawn on it.
    pub fn render(&mut self, idx: u32, px: (u32, u32)) -> Result<RgbImage> {
        let (small, scale) = self.fitted(idx, px)?;
        Ok(self.marked(&small, idx, scale))
    }

    fn fitted(&mut self, idx: u32, px: (u32, u32)) -> Result<(RgbImage, f32)> {
        if let Some(hit) = self.cache.get(&(idx, px)) {
            return Ok(hit.clone());
        }
        let pts = *self
            .pts
            .get(idx as usize)
            .with_context(|| format!("clip {} has no frame {idx}", self.clip))?;
        let keep_from = self.pts[idx.saturating_sub(KEEP_BEFORE) as usize];
        let rotation = self.reader.rotation();
        let (by_pts, conv, cache) = (&self.by_pts, &mut self.converter, &mut self.cache);
        self.reader.decode_until(pts, keep_from, &mut |p, frame| {
            let Some(ids) = by_pts.get(&p) else {
                return Ok(());
            };
            let wanted: Vec<u32> = ids
                .iter()
                .copied()
                .filter(|&i| i <= idx && i + KEEP_BEFORE >= idx && !cache.contains_key(&(i, px)))
                .collect();
            if wanted.is_empty() {
                return Ok(());
            }
            let (rgb, scale) = conv.convert_fit(frame, rotation, px)?;
            let img = rgb.into_image();
            for i in wanted {
                cache.insert((i, px), (img.clone(), scale));
            }
            Ok(())
        })?;
        if self.cache.len() > CACHE {
            // Drop the pictures farthest from here.
            let mut keys: Vec<_> = self.cache.keys().copied().collect();
            keys.sort_by_key(|(i, _)| std::cmp::Reverse(i.abs_diff(idx)));
            for k in keys.into_iter().take(self.cache.len() - CACHE) {
                self.cache.remove(&k);
            }
        }
        self.cache
            .get(&(idx, px))
            .cloned()
            .with_context(|| format!("clip {}: frame {idx} was not decoded", self.clip))
    }

    pub fn seeks(&self) -> u64 {
        self.reader.seeks
    }
}

/// The clip's median face box, widened by half on each axis (forehead and
/// chin stay in), in source pixels; `None` when no frame has a face.
pub fn face_region(faces: &[Option<FaceRecord>]) -> Option<[f32; 4]> {
    let boxes: Vec<_> = faces.iter().flatten().map(|f| f.bbox).collect();
    if boxes.is_empty() {
        return None;
    }
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    let x0 = median(boxes.iter().map(|b| b.x0).collect());
    let y0 = median(boxes.iter().map(|b| b.y0).collect());
    let x1 = median(boxes.iter().map(|b| b.x1).collect());
    let y1 = median(boxes.iter().map(|b| b.y1).collect());
    let (w, h) = (x1 - x0, y1 - y0);
    if !(w.is_finite() && h.is_finite() && w > 0.0 && h > 0.0) {
        return None;
    }
    Some([x0 - w / 4.0, y0 - h / 4.0, x1 + w / 4.0, y1 + h / 4.0])
}

/// The region grown to the shape of `px` (so the zoom fills the panel) and
/// moved inside the picture; never larger than the picture.
pub fn fit_region(r: [f32; 4], size: (u32, u32), px: (u32, u32)) -> [f32; 4] {
    let (fw, fh) = (size.0.max(1) as f32, size.1.max(1) as f32);
    let aspect = px.0.max(1) as f32 / px.1.max(1) as f32;
    let (mut w, mut h) = ((r[2] - r[0]).max(1.0), (r[3] - r[1]).max(1.0));
    if w / h < aspect {
        w = h * aspect;
    } else {
        h = w / aspect;
    }
    // Keep the shape when the picture is too small for it.
    let shrink = (fw / w).min(fh / h).min(1.0);
    let (w, h) = (w * shrink, h * shrink);
    let (cx, cy) = ((r[0] + r[2]) / 2.0, (r[1] + r[3]) / 2.0);
    // `min` then `max`, not `clamp`: rounding can leave `fw - w` a hair
    // below zero, which `clamp` refuses.
    let x0 = (cx - w / 2.0).min(fw - w).max(0.0);
    let y0 = (cy - h / 2.0).min(fh - h).max(0.0);
    [x0, y0, (x0 + w).min(fw), (y0 + h).min(fh)]
}

/// Start the worker thread on its own connection to the catalog.
pub fn spawn(db: PathBuf, models: TrackModels) -> (Sender<Request>, Receiver<Reply>) {
    let (req_tx, req_rx) = std::sync::mpsc::channel::<Request>();
    let (rep_tx, rep_rx) = std::sync::mpsc::channel::<Reply>();
    std::thread::spawn(move || {
        let cat = match Catalog::open(&db) {
            Ok(c) => c,
            Err(e) => {
                let _ = rep_tx.send(Reply::Failed(format!("{e:#}")));
                return;
            }
        };
        // A panic here must not take the UI down with it: the UI says
        // that the pictures and weights stopped, and edits go on.
        let served = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            serve(&cat, &req_rx, &rep_tx, &models)
        }));
        if let Err(p) = served {
            let _ = rep_tx.send(Reply::Failed(format!(
                "the picture and weights worker stopped on an internal error ({}): \
                 edits still work; restart the TUI for pictures",
                super::panic_text(p.as_ref())
            )));
        }
    });
    (req_tx, rep_rx)
}

/// What serving requests keeps between them: the open clip's pictures and
/// faces, and the player's models once loaded. The worker thread and the
/// inline mode of tests and benchmarks both answer through it, so the
/// protocol has one implementation.
#[derive(Default)]
pub struct Server {
    pictures: Option<Pictures>,
    faces: Option<(i64, Vec<Option<FaceRecord>>)>,
    loaded: Option<LoadedModels>,
}

impl Server {
    /// The reply to one request, errors included as [`Reply::Failed`].
    pub fn reply(&mut self, cat: &Catalog, req: Request, models: &TrackModels) -> Reply {
        let reply = match req {
            Request::Track(clip) => (|| {
                let f = clip_faces(cat, clip)?;
                let t = track(cat, clip, &f, loaded(&mut self.loaded, models)?)?;
                self.faces = Some((clip, f));
                Ok(Reply::Track(Arc::new(t)))
            })(),
            Request::Picture {
                clip,
                idx,
                cells,
                px,
                look,
            } => (|| {
                if self.pictures.as_ref().map(|p| p.clip) != Some(clip) {
                    let f = match self.faces.take() {
                        Some((c, f)) if c == clip => f,
                        _ => clip_faces(cat, clip)?,
                    };
                    let mut p = Pictures::open(cat, clip, f.clone())?;
                    p.set_rest(rest_of(cat, clip, models, self.loaded.as_ref())?);
                    self.pictures = Some(p);
                    self.faces = Some((clip, f));
                }
                let image = match self.pictures.as_mut() {
                    Some(p) => p.render_look(idx, px, look)?,
                    None => anyhow::bail!("internal: no pictures open"),
                };
                Ok(Reply::Picture {
                    clip,
                    idx,
                    cells,
                    look,
                    image,
                })
            })(),
            Request::HashModels(paths) => Ok(Reply::Models(inspect_all(paths))),
        };
        reply.unwrap_or_else(|e: anyhow::Error| Reply::Failed(format!("{e:#}")))
    }
}

fn serve(cat: &Catalog, rx: &Receiver<Request>, tx: &Sender<Reply>, models: &TrackModels) {
    let mut server = Server::default();
    while let Ok(first) = rx.recv() {
        // Take everything waiting; of the picture requests only the last counts.
        let mut batch = vec![first];
        loop {
            match rx.try_recv() {
                Ok(r) => batch.push(r),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => return,
            }
        }
        let last_picture = batch
            .iter()
            .rposition(|r| matches!(r, Request::Picture { .. }));
        for (i, req) in batch.into_iter().enumerate() {
            let reply = match req {
                Request::Picture { .. } if Some(i) != last_picture => continue,
                Request::HashModels(paths) => {
                    // Hashing 100 MB of models must not hold up the player.
                    let tx = tx.clone();
                    std::thread::spawn(move || {
                        let _ = tx.send(Reply::Models(inspect_all(paths)));
                    });
                    continue;
                }
                req => server.reply(cat, req, models),
            };
            if tx.send(reply).is_err() {
                return;
            }
        }
    }
}

/// Hash and inspect each readable model file.
pub fn inspect_all(paths: Vec<String>) -> Vec<super::state::ModelFacts> {
    paths
        .iter()
        .filter_map(|p| super::data::model_facts(p))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn property_the_zoom_region_stays_inside_the_picture_with_the_panels_shape() {
        let mut seed = 0x1234_5678_9abc_def1u64;
        let mut next = |n: u32| {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed % n.max(1) as u64) as u32
        };
        for _ in 0..20_000 {
            let size = (1 + next(2000), 1 + next(2000));
            let px = (next(400), next(400));
            let (x, y) = (next(3000) as f32 - 500.0, next(3000) as f32 - 500.0);
            let r = [x, y, x + next(2500) as f32, y + next(2500) as f32];
            let [x0, y0, x1, y1] = fit_region(r, size, px);
            let (fw, fh) = (size.0 as f32, size.1 as f32);
            assert!(0.0 <= x0 && x0 <= x1 && x1 <= fw, "{r:?} {size:?} {px:?}");
            assert!(0.0 <= y0 && y0 <= y1 && y1 <= fh, "{r:?} {size:?} {px:?}");
            if px.0 > 0 && px.1 > 0 && x1 - x0 > 1.0 && y1 - y0 > 1.0 {
                let shape = (x1 - x0) / (y1 - y0);
                let want = px.0 as f32 / px.1 as f32;
                assert!((shape / want - 1.0).abs() < 0.02, "{r:?} {size:?} {px:?}");
            }
        }
    }
}

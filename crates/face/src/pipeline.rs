//! The face stage for one frame: detect, map the box to the landmark model's
//! convention, 68 landmarks, sRT alignment, iris, openness, head pose.

use anyhow::{bail, Context, Result};
use facereel_media::PixelRect;
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

use super::align::{Similarity, Template};
use super::detect::{Detection, Detector, DetectorConfig};
use super::iris::{IrisModel, IrisPrecision};
use super::landmarks::{DlibRect, ShapePredictor};
use super::pose::head_pose;
use super::record::{flags, FaceRecord};
use super::track::{self, Anchor, DetectMode, Gate, RelBox, Track};
use super::{Point, TemplatePoint};

/// How a BlazeFace detection becomes the box dlib's landmark model was
/// trained on (dlib's HOG detector boxes), from the detection's keypoints.
/// With E the eye midpoint, N the nose, M the mouth, d_e the eye distance and
/// d_v the eye-mouth distance:
/// centre x = E.x + cx . (N.x - E.x, M.x - E.x, d_v),
/// centre y = E.y + cy . (N.y - E.y, M.y - E.y, d_v),
/// side = side . (d_e, d_v).
/// Keypoints follow the features when the head turns; the detector's box
/// follows the whole head, which moves the landmark model off the face.
/// Fitted on real footage by `scripts/fit-box-mapping.sh`; see models/box-mapping.json.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoxMapping {
    /// The centre's x from (N.x - E.x, M.x - E.x, d_v).
    pub cx: [f32; 3],
    /// The centre's y from (N.y - E.y, M.y - E.y, d_v).
    pub cy: [f32; 3],
    /// The side from (d_e, d_v).
    pub side: [f32; 2],
}

impl BoxMapping {
    /// The mapping shipped in `models/box-mapping.json`.
    pub fn default_mapping() -> Result<BoxMapping> {
        Ok(serde_json::from_str(include_str!(
            "../../../models/box-mapping.json"
        ))?)
    }

    /// The landmark model's box for a detection.
    pub fn apply(&self, d: &Detection) -> DlibRect {
        let k = &d.keypoints;
        let e = [(k[0][0] + k[1][0]) / 2.0, (k[0][1] + k[1][1]) / 2.0];
        let (n, m) = (k[2], k[3]);
        let de = (k[1][0] - k[0][0]).hypot(k[1][1] - k[0][1]);
        let dv = (m[0] - e[0]).hypot(m[1] - e[1]);
        let cx = e[0] + self.cx[0] * (n[0] - e[0]) + self.cx[1] * (m[0] - e[0]) + self.cx[2] * dv;
        let cy = e[1] + self.cy[0] * (n[1] - e[1]) + self.cy[1] * (m[1] - e[1]) + self.cy[2] * dv;
        DlibRect::square(cx, cy, self.side[0] * de + self.side[1] * dv)
    }
}

/// Which face a frame keeps when the detector finds several.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pick {
    /// The highest detector score (the default).
    #[default]
    Confident,
    /// The largest box: the actor nearest the camera.
    Largest,
}

/// Settings of the face stage.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageOptions {
    /// Which face of several the stage keeps.
    pub pick: Pick,
    /// The back (far-face) BlazeFace model with tiles instead of the front one.
    pub far: bool,
    /// Run the iris model (over half of the stage's time); without it records carry NO_IRIS.
    pub iris: bool,
    /// Detect on every frame, or follow the face between checks.
    pub detect: DetectMode,
    /// The float iris model or its int8 quantisation.
    pub iris_precision: IrisPrecision,
}

impl Default for StageOptions {
    fn default() -> Self {
        StageOptions {
            pick: Pick::Confident,
            far: false,
            iris: true,
            detect: DetectMode::Track,
            iris_precision: IrisPrecision::Float,
        }
    }
}

/// The landmarks found in a box and their alignment to the template.
struct Fit {
    landmarks: Vec<Point>,
    transform: Similarity,
    rms: f32,
}

/// Frames a stage followed, and the frames where a gate sent it back to the detector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct GateCounts {
    /// Frames whose landmarks came from the previous frame's, not a detection.
    pub tracked: u64,
    /// Detections because the box would leave the picture.
    pub border: u64,
    /// Detections because the fit residual was too large.
    pub fit: u64,
    /// Detections because the box moved or resized too much.
    pub moved: u64,
    /// Detections because the picture in the box changed (a cut).
    pub changed: u64,
}

impl GateCounts {
    fn note(&mut self, g: Gate) {
        match g {
            Gate::Border => self.border += 1,
            Gate::Fit => self.fit += 1,
            Gate::Moved => self.moved += 1,
            Gate::Changed => self.changed += 1,
        }
    }
}

/// The face stage of one worker: BlazeFace, the landmark model (shared
/// between workers), the iris model and the tracker's state.
pub struct FaceStage {
    detector: Detector,
    predictor: Arc<ShapePredictor>,
    iris: Option<IrisModel>,
    template: Vec<TemplatePoint>,
    mapping: BoxMapping,
    pick: Pick,
    models_id: String,
    detect: DetectMode,
    track: Option<Track>,
    gates: GateCounts,
}

impl FaceStage {
    /// Load the models from their default places. The iris model is optional:
    /// without it records carry the NO_IRIS flag.
    pub fn load(predictor: Arc<ShapePredictor>) -> Result<FaceStage> {
        Self::load_with(predictor, StageOptions::default())
    }

    /// Load the models `opts` asks for.
    pub fn load_with(predictor: Arc<ShapePredictor>, opts: StageOptions) -> Result<FaceStage> {
        Ok(StageModels::load(opts)?.with(predictor, opts))
    }

    /// Load the landmark model (100 MB; share it between stages with the Arc), through
    /// its flat copy in the models folder (`ShapePredictor::load_cached`).
    pub fn load_predictor() -> Result<Arc<ShapePredictor>> {
        let p = ShapePredictor::default_path();
        Ok(Arc::new(
            ShapePredictor::load_cached(&p, &super::models::dir())
                .with_context(|| format!("loading {}", p.display()))?,
        ))
    }

    /// Which models and settings made the records (stored with each decode).
    pub fn models_id(&self) -> &str {
        &self.models_id
    }

    /// Analyse one upright frame on its own; `None` when no face is found.
    pub fn analyze(&mut self, img: &RgbImage) -> Result<Option<FaceRecord>> {
        self.analyze_next(img, false)
    }

    /// Analyse the next frame of a run: `follows` says it comes right after
    /// the frame this stage saw last, so the face found there may be followed
    /// instead of detected (see [`super::track`]).
    pub fn analyze_next(&mut self, img: &RgbImage, follows: bool) -> Result<Option<FaceRecord>> {
        if follows && self.detect == DetectMode::Track {
            if let Followed::Face(rec) = self.follow(img, None)? {
                return Ok(Some(*rec));
            }
        }
        self.detected(img)
    }

    /// As [`analyze_next`](Self::analyze_next), with the frame's picture made on demand:
    /// a followed face asks only for the part of the frame around it. The records are
    /// the same as from the whole picture: when the face turns out to need pixels beyond
    /// that part, the whole picture is made and the frame analysed again from the start.
    pub fn analyze_source(
        &mut self,
        src: &mut dyn super::FrameSource,
        follows: bool,
    ) -> Result<Option<FaceRecord>> {
        if follows && self.detect == DetectMode::Track {
            if let Some(t) = self.track.as_ref() {
                let want = track::reads_around(t.rel.place(&t.last));
                let (img, valid) = src.part(want)?;
                match self.follow(img, Some(valid))? {
                    Followed::Face(rec) => return Ok(Some(*rec)),
                    Followed::Lost => return self.detected(src.whole()?),
                    Followed::Outside => {}
                }
            }
        }
        self.analyze_next(src.whole()?, follows)
    }

    /// Detection, then the landmarks of the face it picks (tracking starts afresh).
    fn detected(&mut self, img: &RgbImage) -> Result<Option<FaceRecord>> {
        self.track = None;
        let dets = self.detector.detect(img)?;
        let area = |d: &&Detection| d.bbox.width() * d.bbox.height();
        let best = match self.pick {
            // Detections come sorted by score.
            Pick::Confident => dets.first(),
            Pick::Largest => dets.iter().max_by(|a, b| area(a).total_cmp(&area(b))),
        };
        let Some(best) = best else {
            return Ok(None);
        };
        let mut fl = 0;
        if dets.len() > 1 {
            fl |= flags::SEVERAL_FACES;
        }
        let rect = self.mapping.apply(best);
        let fit = self.fit(img, rect)?;
        if self.detect == DetectMode::Track {
            if let Some(anchor) = Anchor::of(&fit.landmarks) {
                self.track = Some(Track {
                    rel: RelBox::measure(rect, &anchor),
                    detection: *best,
                    detection_anchor: anchor,
                    several: dets.len() > 1,
                    last: anchor,
                    thumb: track::thumbnail(img, rect),
                });
            }
        }
        self.describe(img, best, rect, fit, fl).map(Some)
    }

    /// The tracked face of this frame, or `Lost` when a gate sends it to the detector.
    /// With `valid`, only the pixels inside it are the frame's: a face that needs any
    /// other is `Outside`, and nothing about the stage has changed.
    fn follow(&mut self, img: &RgbImage, valid: Option<PixelRect>) -> Result<Followed> {
        let Some(t) = self.track.as_ref() else {
            return Ok(Followed::Lost);
        };
        let rect = t.rel.place(&t.last);
        if !track::inside(rect, img.width(), img.height()) {
            self.gates.note(Gate::Border);
            return Ok(Followed::Lost);
        }
        let mut rect = rect;
        let Some(mut fit) = self.fit_in(img, rect, valid)? else {
            return Ok(Followed::Outside);
        };
        let mut passes = 0;
        let found = loop {
            let Some(found) = Anchor::of(&fit.landmarks) else {
                self.gates.note(Gate::Fit);
                return Ok(Followed::Lost);
            };
            let own = t.rel.place(&found);
            let (shift, scale) = track::moved(rect, own);
            if passes == track::REFINE_PASSES
                || (shift <= track::REFINE_SHIFT && scale <= track::REFINE_SHIFT)
                || !track::inside(own, img.width(), img.height())
            {
                break found;
            }
            rect = own;
            let Some(refit) = self.fit_in(img, rect, valid)? else {
                return Ok(Followed::Outside);
            };
            fit = refit;
            passes += 1;
        };
        if let Some(v) = valid {
            // The thumbnail reads inside the box; the iris model around the eye corners.
            let (w, h) = (img.width(), img.height());
            let boxed = track::thumbnail_reads(rect, w, h);
            let l = &fit.landmarks;
            let eyes_inside = self.iris.is_none()
                || super::iris::pair_reads((l[36], l[39]), (l[42], l[45]), w, h)
                    .is_some_and(|e| v.contains(&e));
            if !v.contains(&boxed) || !eyes_inside {
                return Ok(Followed::Outside);
            }
        }
        let thumb = track::thumbnail(img, rect);
        if let Some(g) = t.gate(rect, &found, fit.rms, &thumb) {
            self.gates.note(g);
            return Ok(Followed::Lost);
        }
        let det = t.carried(&found);
        let mut fl = flags::TRACKED;
        if t.several {
            fl |= flags::SEVERAL_FACES;
        }
        if let Some(t) = self.track.as_mut() {
            t.last = found;
            t.thumb = thumb;
        }
        self.gates.tracked += 1;
        self.describe(img, &det, rect, fit, fl)
            .map(|r| Followed::Face(Box::new(r)))
    }

    /// How often tracking kept the face and why it went back to the detector.
    pub fn gate_counts(&self) -> GateCounts {
        self.gates
    }

    /// The 68 landmarks in `rect` and their alignment.
    fn fit(&self, img: &RgbImage, rect: DlibRect) -> Result<Fit> {
        match self.fit_in(img, rect, None)? {
            Some(fit) => Ok(fit),
            None => bail!("internal: the landmark model read outside the whole picture"),
        }
    }

    /// As [`fit`](Self::fit), reading only pixels inside `valid` when it is given:
    /// `None` when the landmark model needed one outside.
    fn fit_in(
        &self,
        img: &RgbImage,
        rect: DlibRect,
        valid: Option<PixelRect>,
    ) -> Result<Option<Fit>> {
        // Sub-pixel points: openness, the alignment and the crops all read them.
        let landmarks = match valid {
            None => self.predictor.predict_rgb_unrounded(img, rect),
            Some(v) => match self.predictor.predict_rgb_unrounded_within(img, rect, v) {
                Some(l) => l,
                None => return Ok(None),
            },
        };
        let transform = Similarity::fit(&landmarks, &self.template)?;
        let rms = {
            let s: f32 = landmarks
                .iter()
                .zip(&self.template)
                .map(|(p, t)| {
                    let a = transform.apply(*p);
                    (a.0[0] - t.0[0]).powi(2) + (a.0[1] - t.0[1]).powi(2)
                })
                .sum();
            (s / landmarks.len() as f32).sqrt()
        };
        Ok(Some(Fit {
            landmarks,
            transform,
            rms,
        }))
    }

    fn describe(
        &mut self,
        img: &RgbImage,
        det: &Detection,
        rect: DlibRect,
        fit: Fit,
        mut fl: u32,
    ) -> Result<FaceRecord> {
        let (w, h) = (img.width() as i64, img.height() as i64);
        if rect.left < 0 || rect.top < 0 || rect.right >= w || rect.bottom >= h {
            fl |= flags::AT_BORDER;
        }
        let Fit {
            landmarks,
            transform,
            rms: fit_rms,
        } = fit;
        // Beyond about 6 template px the points no longer look like a face.
        if fit_rms > 6.0 {
            fl |= flags::POOR_FIT;
        }
        let (iris_right, iris_left, lids_right, lids_left) = match self.iris.as_mut() {
            Some(m) => {
                // The model reads the image-left eye as is; the other is mirrored (see iris.rs).
                let (r, l) = m.predict_pair(
                    img,
                    (landmarks[36], landmarks[39]),
                    (landmarks[42], landmarks[45]),
                )?;
                (
                    Some(r.iris.to_vec()),
                    Some(l.iris.to_vec()),
                    Some(r.lids().to_vec()),
                    Some(l.lids().to_vec()),
                )
            }
            None => {
                fl |= flags::NO_IRIS;
                (None, None, None, None)
            }
        };
        let pose =
            head_pose(&landmarks, img.width(), img.height()).unwrap_or(super::pose::HeadPose {
                yaw: f32::NAN,
                pitch: f32::NAN,
                roll: f32::NAN,
                rms_px: f32::NAN,
            });
        Ok(FaceRecord {
            score: det.score,
            bbox: det.bbox,
            keypoints: det.keypoints.to_vec(),
            dlib_rect: [rect.left, rect.top, rect.right, rect.bottom],
            openness_right: super::align::openness(&landmarks, true),
            openness_left: super::align::openness(&landmarks, false),
            landmarks,
            iris_right,
            iris_left,
            lids_right,
            lids_left,
            transform,
            fit_rms,
            pose,
            flags: fl,
        })
    }
}

/// A stage's own models, everything but the shared landmark model (which loads on its
/// own thread meanwhile: see [`FaceStage::per_worker`]).
struct StageModels {
    detector: Detector,
    iris: Option<IrisModel>,
    template: Vec<TemplatePoint>,
    mapping: BoxMapping,
    models_id: String,
}

impl StageModels {
    fn load(opts: StageOptions) -> Result<StageModels> {
        let (det_path, cfg) = if opts.far {
            (Detector::back_path(), DetectorConfig::far())
        } else {
            (Detector::default_path(), DetectorConfig::default())
        };
        let detector = Detector::load(&det_path, cfg)?;
        let iris_path = IrisModel::path_for(opts.iris_precision);
        let iris = if opts.iris && opts.iris_precision == IrisPrecision::Int8 {
            // Asked for by name: missing is an error, not a stage without iris.
            if !iris_path.is_file() {
                bail!(
                    "{} is missing: run scripts/setup.sh, which makes it from the float iris model",
                    iris_path.display()
                );
            }
            Some(IrisModel::load(&iris_path)?)
        } else if opts.iris && iris_path.is_file() {
            Some(IrisModel::load(&iris_path)?)
        } else {
            None
        };
        let template = Template::default_template()?.points();
        let mapping = BoxMapping::default_mapping()?;
        let name = |p: &std::path::Path| {
            p.file_name()
                .map(|f| f.to_string_lossy().to_string())
                .unwrap_or_default()
        };
        let models_id = format!(
            "{} + {} + {}",
            name(&det_path),
            name(&ShapePredictor::default_path()),
            if iris.is_some() {
                name(&iris_path)
            } else {
                "no iris".into()
            }
        );
        Ok(StageModels {
            detector,
            iris,
            template,
            mapping,
            models_id,
        })
    }

    fn with(self, predictor: Arc<ShapePredictor>, opts: StageOptions) -> FaceStage {
        FaceStage {
            detector: self.detector,
            predictor,
            iris: self.iris,
            template: self.template,
            mapping: self.mapping,
            pick: opts.pick,
            models_id: self.models_id,
            detect: opts.detect,
            track: None,
            gates: GateCounts::default(),
        }
    }
}

impl FaceStage {
    /// One face stage per worker thread (`workers`, else one per core that
    /// the caller's other threads leave: `busy` cores), sharing one copy of
    /// the landmark model.
    pub fn per_worker(
        workers: Option<usize>,
        busy: usize,
        opts: StageOptions,
    ) -> Result<Vec<Box<dyn super::Analyzer>>> {
        let n = workers
            .unwrap_or_else(|| {
                let cores = std::thread::available_parallelism()
                    .map(|n| n.get())
                    .unwrap_or(1);
                cores.saturating_sub(busy)
            })
            .max(1);
        // The landmark model can take most of the loading time (parsing 100 MB when its
        // flat copy is missing or stale), so the other models load beside it.
        let (predictor, models) = std::thread::scope(|s| {
            let predictor = s.spawn(FaceStage::load_predictor);
            let models: Result<Vec<StageModels>> =
                (0..n).map(|_| StageModels::load(opts)).collect();
            let predictor = predictor
                .join()
                .map_err(|_| anyhow::anyhow!("loading the landmark model failed unexpectedly"))?;
            anyhow::Ok((predictor?, models?))
        })?;
        Ok(models
            .into_iter()
            .map(|m| Box::new(m.with(predictor.clone(), opts)) as Box<dyn super::Analyzer>)
            .collect())
    }
}

/// What following the face into a frame gave.
enum Followed {
    /// The face, tracked.
    Face(Box<FaceRecord>),
    /// A gate says the detector should look again.
    Lost,
    /// The face needs pixels beyond the part of the picture that was made.
    Outside,
}

impl super::Analyzer for FaceStage {
    fn analyze(&mut self, img: &RgbImage) -> Result<Option<FaceRecord>> {
        FaceStage::analyze(self, img)
    }

    fn analyze_next(&mut self, img: &RgbImage, follows: bool) -> Result<Option<FaceRecord>> {
        FaceStage::analyze_next(self, img, follows)
    }

    fn analyze_source(
        &mut self,
        src: &mut dyn super::FrameSource,
        follows: bool,
    ) -> Result<Option<FaceRecord>> {
        FaceStage::analyze_source(self, src, follows)
    }

    fn run_length(&self) -> u32 {
        match self.detect {
            DetectMode::Track => track::CHECK_EVERY,
            DetectMode::EveryFrame => 1,
        }
    }

    fn models_id(&self) -> String {
        self.models_id.clone()
    }
}

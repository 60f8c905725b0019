//! The face stage for one frame: detect, map the box to the landmark model's
//! convention, 68 landmarks, sRT alignment, iris, openness, head pose.

use anyhow::{Context, Result};
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

use super::align::{Similarity, Template};
use super::detect::{Detection, Detector, DetectorConfig};
use super::iris::IrisModel;
use super::landmarks::{DlibRect, ShapePredictor};
use super::pose::head_pose;
use super::record::{flags, FaceRecord};
use super::TemplatePoint;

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
    pub cx: [f32; 3],
    pub cy: [f32; 3],
    pub side: [f32; 2],
}

impl BoxMapping {
    pub fn default_mapping() -> Result<BoxMapping> {
        Ok(serde_json::from_str(include_str!(
            "../../models/box-mapping.json"
        ))?)
    }

    pub fn apply(&self, d: &Detection) -> DlibRect {
        let k = &d.keypoints;
        let e = [(k[0][0] + k[1][0]) / 2.0, (k[0][1] + k[1][1]) / 2.0];
        let (n, m) = (k[2], k[3]);
        let de = (k[1][0] - k[0][0]).hypot(k[1][1] - k[0][1]);
        let dv = (m[0] - e[0]).hypot(m[1] - e[1]);
        let cx = e[0] + self.cx[0] * (n[0] - e[0]) + self.cx[1] * (m[0] - e[0]) + self.cx[2] * dv;
        let cy = e[1] + self.cy[0] * (n[1] - e[1]) + self.cy[1] * (m[1] - e[1]) + self.cy[2] * dv;
        let side = (self.side[0] * de + self.side[1] * dv).max(1.0);
        let left = (cx - side / 2.0).round() as i64;
        let top = (cy - side / 2.0).round() as i64;
        let s = side.round() as i64;
        // dlib rectangles are inclusive: right = left + width - 1.
        DlibRect {
            left,
            top,
            right: left + s - 1,
            bottom: top + s - 1,
        }
    }
}

/// Which face a frame keeps when the detector finds several.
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
    pub pick: Pick,
    /// The back (far-face) BlazeFace model with tiles instead of the front one.
    pub far: bool,
    /// Run the iris model (over half of the stage's time); without it records carry NO_IRIS.
    pub iris: bool,
}

impl Default for StageOptions {
    fn default() -> Self {
        StageOptions {
            pick: Pick::Confident,
            far: false,
            iris: true,
        }
    }
}

pub struct FaceStage {
    detector: Detector,
    predictor: Arc<ShapePredictor>,
    iris: Option<IrisModel>,
    template: Vec<TemplatePoint>,
    mapping: BoxMapping,
    pick: Pick,
    models_id: String,
}

impl FaceStage {
    /// Load the models from their default places. The iris model is optional:
    /// without it records carry the NO_IRIS flag.
    pub fn load(predictor: Arc<ShapePredictor>) -> Result<FaceStage> {
        Self::load_with(predictor, StageOptions::default())
    }

    pub fn load_with(predictor: Arc<ShapePredictor>, opts: StageOptions) -> Result<FaceStage> {
        let (det_path, cfg) = if opts.far {
            (Detector::back_path(), DetectorConfig::far())
        } else {
            (Detector::default_path(), DetectorConfig::default())
        };
        let detector = Detector::load(&det_path, cfg)?;
        let iris_path = IrisModel::default_path();
        let iris = if opts.iris && iris_path.is_file() {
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
        Ok(FaceStage {
            detector,
            predictor,
            iris,
            template,
            mapping,
            pick: opts.pick,
            models_id,
        })
    }

    /// Load the landmark model (100 MB; share it between stages with the Arc).
    pub fn load_predictor() -> Result<Arc<ShapePredictor>> {
        let p = ShapePredictor::default_path();
        Ok(Arc::new(
            ShapePredictor::load(&p).with_context(|| format!("loading {}", p.display()))?,
        ))
    }

    pub fn models_id(&self) -> &str {
        &self.models_id
    }

    /// Analyse one upright frame; `None` when no face is found.
    pub fn analyze(&mut self, img: &RgbImage) -> Result<Option<FaceRecord>> {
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
        self.describe(img, best, fl).map(Some)
    }

    fn describe(&mut self, img: &RgbImage, det: &Detection, mut fl: u32) -> Result<FaceRecord> {
        let rect = self.mapping.apply(det);
        let (w, h) = (img.width() as i64, img.height() as i64);
        if rect.left < 0 || rect.top < 0 || rect.right >= w || rect.bottom >= h {
            fl |= flags::AT_BORDER;
        }
        // Sub-pixel points: openness, the alignment and the crops all read them.
        let landmarks = self.predictor.predict_rgb_unrounded(img, rect);
        let transform = Similarity::fit(&landmarks, &self.template)?;
        let fit_rms = {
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
        // Beyond about 6 template px the points no longer look like a face.
        if fit_rms > 6.0 {
            fl |= flags::POOR_FIT;
        }
        let (iris_right, iris_left, lids_right, lids_left) = match self.iris.as_mut() {
            Some(m) => {
                // The model reads the image-left eye as is; the other is mirrored (see iris.rs).
                let r = m.predict(img, (landmarks[36], landmarks[39]), false)?;
                let l = m.predict(img, (landmarks[42], landmarks[45]), true)?;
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

impl super::Analyzer for FaceStage {
    fn analyze(&mut self, img: &RgbImage) -> Result<Option<FaceRecord>> {
        FaceStage::analyze(self, img)
    }

    fn models_id(&self) -> String {
        self.models_id.clone()
    }
}

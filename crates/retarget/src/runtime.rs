//! The per-frame retargeting pipeline over face records: the eyes (blink
//! told apart from a downward look, calibrated gaze, a blink model fused with
//! the geometry: see [`super::eyes`]), puff/sneer, landmarks-to-weights,
//! Reasonable-Array, EMA, head pose. Targets no stage produces are absent,
//! never zero-filled.

use serde::Serialize;
use std::collections::BTreeMap;

use super::calibration::CalibrationConfig;
use super::classifiers::ModelOutputs;
use super::eyes::{EyeFrame, EyeSummary, Eyes, EyesFrame, FusionStats};
use super::smoothing::Ema;
use super::ReasonableArray;
use facereel_face::record::FaceRecord;

/// Settings of a retargeting run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RetargetConfig {
    /// The eyelid calibration's settings.
    pub calibration: CalibrationConfig,
    /// EMA factor in (0, 1]; 1 = no smoothing.
    pub ema_alpha: f32,
    /// Learn each eye's open and closed centroids (online K-means), the gaze's
    /// primary position and range and the lids' open positions from the
    /// frames; `false` keeps the priors throughout.
    pub calibrate: bool,
}

impl Default for RetargetConfig {
    fn default() -> Self {
        RetargetConfig {
            calibration: CalibrationConfig::default(),
            ema_alpha: 0.5,
            calibrate: true,
        }
    }
}

/// One frame's output.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FrameWeights {
    /// Whether the frame had a face; without one the weights ease to neutral.
    pub face: bool,
    /// Where the blink weights came from: "geometric" (eyelid openness and
    /// the look evidence) or "fused" (a blink model, re-ranged by the
    /// calibration, blended with the geometry).
    pub blink_source: Option<&'static str>,
    /// Smoothed weights, each in [0, 1].
    pub weights: BTreeMap<String, f32>,
    /// The same before smoothing.
    pub raw: BTreeMap<String, f32>,
    /// Head yaw, degrees (face frames).
    pub yaw: Option<f32>,
    /// Head pitch, degrees.
    pub pitch: Option<f32>,
    /// Head roll, degrees.
    pub roll: Option<f32>,
}

/// Face records in, blendshape weights out, frame by frame: the eyes
/// (calibration, gaze, blink with a model or without), the Reasonable-Array
/// and the EMA.
pub struct Retargeter {
    cfg: RetargetConfig,
    ra: ReasonableArray,
    eyes: Eyes,
    /// The eyes' workings on the last frame (None without a face).
    last_eyes: Option<EyesFrame>,
    ema: Ema,
    names: Vec<String>,
}

impl Retargeter {
    /// A retargeter that has seen no frame.
    pub fn new(cfg: RetargetConfig, ra: ReasonableArray) -> Retargeter {
        Retargeter {
            eyes: Eyes::new(cfg.calibration, cfg.calibrate),
            last_eyes: None,
            ema: Ema::new(cfg.ema_alpha),
            cfg,
            ra,
            names: Vec::new(),
        }
    }

    /// Forget the calibration and smoothing (a new clip or actor).
    pub fn reset(&mut self) {
        *self = Retargeter::new(self.cfg, self.ra.clone());
    }

    /// Forget the smoothing only (a new clip of the same actor): the
    /// calibration carries on, the fusion's per-clip count starts over.
    pub fn reset_smoothing(&mut self) {
        self.ema.reset();
        self.eyes.lost();
        self.eyes.reset_fusion();
    }

    /// How model and geometry have agreed so far in this clip.
    pub fn fusion(&self) -> FusionStats {
        self.eyes.fusion()
    }

    /// The eyes over this clip so far: closed frames, blinks, downward
    /// looks, and the model/geometry disagreement with the blend it led to.
    pub fn eye_summary(&self) -> EyeSummary {
        self.eyes.summary()
    }

    /// The eyes' workings on the last frame: closure, look evidence,
    /// geometric, model and fused blink, calibrated gaze (None without a face).
    pub fn last_eyes(&self) -> Option<EyesFrame> {
        self.last_eyes
    }

    /// Each eye's open and closed openness centroids (subject's right, left).
    pub fn centroids(&self) -> [(f32, f32); 2] {
        self.eyes.centroids()
    }

    /// The weights of the next frame (`None`: no face in it), with no blink model.
    pub fn frame(&mut self, face: Option<&FaceRecord>) -> FrameWeights {
        self.frame_with_blink(face, None)
    }

    /// As [`frame`](Self::frame), with a blink model's `[blink_left,
    /// blink_right]` for the frame: re-ranged by each eye's calibrated low
    /// edge, they replace the geometric blink.
    pub(crate) fn frame_with_blink(
        &mut self,
        face: Option<&FaceRecord>,
        model_blink: Option<[f32; 2]>,
    ) -> FrameWeights {
        self.frame_with(
            face,
            ModelOutputs {
                blink: model_blink,
                special: None,
            },
            None,
        )
    }

    /// One frame with what the classifiers said about it: the blink model's
    /// weights replace the geometric blink; the puff/sneer model gives
    /// `cheekPuff` and `noseSneerLeft`/`noseSneerRight` (one sneer output
    /// drives both sides); `others` (the landmarks-to-weights network) gives
    /// every target none of those modules owns.
    pub fn frame_with(
        &mut self,
        face: Option<&FaceRecord>,
        models: ModelOutputs,
        others: Option<&BTreeMap<String, f32>>,
    ) -> FrameWeights {
        let Some(f) = face else {
            // The face is lost: a new face must not inherit the old one's smoothing.
            self.ema.reset();
            self.eyes.no_face();
            self.last_eyes = None;
            return FrameWeights {
                face: false,
                blink_source: None,
                weights: BTreeMap::new(),
                raw: BTreeMap::new(),
                yaw: None,
                pitch: None,
                roll: None,
            };
        };
        let eyes = self.eyes.frame(f, models.blink);
        self.last_eyes = Some(eyes);
        let source = if models.blink.is_some() {
            "fused"
        } else {
            "geometric"
        };
        let mut raw = BTreeMap::new();
        raw.insert("eyeBlinkRight".to_string(), eyes.right.blink);
        raw.insert("eyeBlinkLeft".to_string(), eyes.left.blink);
        for (name, v) in others.into_iter().flatten() {
            // The complementary modules own the eyes, puff and sneer (§3.2).
            let owned = name.starts_with("eyeBlink")
                || name.starts_with("eyeLook")
                || (models.special.is_some()
                    && (name == "cheekPuff" || name.starts_with("noseSneer")));
            if !owned {
                raw.insert(name.clone(), v.clamp(0.0, 1.0));
            }
        }
        if let Some([puff, sneer]) = models.special {
            raw.insert("cheekPuff".to_string(), puff.clamp(0.0, 1.0));
            let sneer = sneer.clamp(0.0, 1.0);
            raw.insert("noseSneerLeft".to_string(), sneer);
            raw.insert("noseSneerRight".to_string(), sneer);
        }
        if let (Some(r), Some(l)) = (gaze_of(&eyes.right, true), gaze_of(&eyes.left, false)) {
            raw.extend(r);
            raw.extend(l);
        }
        self.ra.apply(&mut raw);
        // Smooth in a fixed order of names; a change of the set restarts the average.
        let names: Vec<String> = raw.keys().cloned().collect();
        if names != self.names {
            self.ema.reset();
            self.names = names;
        }
        let values: Vec<f32> = raw.values().copied().collect();
        let smooth = self.ema.update(&values);
        let weights = self
            .names
            .iter()
            .cloned()
            .zip(smooth.into_iter().map(|v| v.clamp(0.0, 1.0)))
            .collect();
        let finite = |v: f32| v.is_finite().then_some(v);
        FrameWeights {
            face: true,
            blink_source: Some(source),
            weights,
            raw,
            yaw: finite(f.pose.yaw),
            pitch: finite(f.pose.pitch),
            roll: finite(f.pose.roll),
        }
    }
}

/// ARKit's four gaze weights of one eye from its calibrated gaze. Left and
/// right are the subject's: the right eye is on the image's left, so the
/// iris toward the image's right is toward its nose ("In"); for the left
/// eye it is "Out". A clear downward look (the look evidence) reads down
/// even where the lids hide most of the iris.
fn gaze_of(e: &EyeFrame, right: bool) -> Option<Vec<(String, f32)>> {
    let [h, v] = e.gaze?;
    // Never -0.0: a weight reads 0.00, not "-0.00".
    let pos = |x: f32| if x > 0.0 { x } else { 0.0 };
    let side = if right { "Right" } else { "Left" };
    let (toward_right, toward_left) = (pos(h), pos(-h));
    let (inward, outward) = if right {
        (toward_right, toward_left)
    } else {
        (toward_left, toward_right)
    };
    let down = pos(v).max(if e.held { 0.0 } else { e.look });
    let up = pos(-v) * (1.0 - e.look);
    Some(vec![
        (format!("eyeLookIn{side}"), inward),
        (format!("eyeLookOut{side}"), outward),
        (format!("eyeLookUp{side}"), up),
        (format!("eyeLookDown{side}"), down),
    ])
}

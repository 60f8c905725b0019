//! The eyes of one face over a clip: blink told apart from a downward look,
//! gaze calibrated to the actor, a blink model fused with the geometry.
//!
//! Everything here is learned online, per clip or per actor (the
//! `--calibration` scope), from the face records in frame order, so it runs
//! frame by frame with no look-ahead.
//!
//! **Openness.** Each eye's openness (the eye aspect ratio of the sub-pixel
//! 68 points) goes through the online K-means of `EyeCalibration`
//! (paper §3.5.1): the *closure* `c` is 0 at the open centroid and 1 at the
//! closed one. The iris model's own eyelid contour gives a second closure
//! the same way; the two are averaged where both exist, which halves the
//! noise of either on a small face.
//!
//! **A downward look is not a blink.** In a downward look the upper lid
//! follows the iris down, so the closure rises, often for a second or more.
//! What tells it from a blink or a closure:
//! - the iris centre below its primary position (`LOOK_IRIS`), read while
//!   the lids still leave it visible (`TRUST`): under a nearly shut lid the
//!   iris model guesses;
//! - the lower lid below its open position (`LOOK_LID`, worth `LID_SHARE`):
//!   in a blink or a squeeze it stays or rises;
//! - how the closure came on: within `FAST_ONSET` frames is a blink or a
//!   deliberate closure (the look evidence is dropped), `SLOW_ONSET` frames
//!   or more is the lids following a look;
//! - the head pitched down from its running centre (`LOOK_PITCH`, raising
//!   the evidence by up to `PITCH_BOOST`);
//! - both eyes: the lids move together in a vertical look, so while the
//!   more closed eye shuts (`ONE_SHUT`) the other eye's iris loses its say,
//!   and once it is shut the evidence fades at the closure's rate.
//!
//! The look evidence `L` in [0, 1] follows trusted frames and fades on the
//! others (`LOOK_TAU_S` while the lids are lowered, `SHUT_TAU_S` once one
//! of them is fully shut), and it caps the blink: `eyeBlink = c * (1 - LOOK_CAP *
//! L)`. A clear look with the lids nearly shut reads `eyeBlink` about
//! 0.3-0.45 and `eyeLookDown` high; a closure that shut fast, or that went
//! fully shut, reads closed throughout.
//!
//! **Gaze.** Per eye, the iris offsets from the corner line (paper §3.5.2)
//! are compensated for head pose (a head pitched down moves the iris down
//! the image by about `PITCH_GAIN` eye lengths per radian, as the iris sits
//! in front of the corners), then taken relative to the actor's primary
//! position: the running median of open-eye frames, with the running
//! spread setting the dead zone and the range of a full look. While the
//! lids are shut the gaze holds its last open reading and eases to neutral
//! (time constant `HOLD_TAU_S`); the iris model's guess under a closed lid
//! is never read.
//!
//! **Fusion with a blink model.** The model's output is re-ranged by the
//! eyelid calibration (its low edge, §3.5.1), then by its own level on the
//! frames the geometry reads open (a model that never saw this actor may
//! read an open eye as half closed). Per clip the fraction of eye readings where
//! model and geometry disagree (one at or above 0.5, the other below) is
//! counted; the model's share of the blend is `MODEL_SHARE` while they
//! disagree on at most `AGREE` of the frames, and falls linearly to none at
//! `DISAGREE`, so a model that reads a new face closed throughout ends up
//! ignored. The look evidence caps the fused weight the same way.

use serde::Serialize;

use super::calibration::{CalibrationConfig, EyeCalibration};
use super::gaze::{eye_offsets, EyeOffsets};
use super::stats::{Prior, RunningStat};
use facereel_face::record::FaceRecord;
use facereel_face::Point;

/// Open-eye samples the running statistics keep (15 s at 30 fps).
pub(crate) const WINDOW: usize = 450;
/// How many frames a prior is worth: the data take over within about a second.
pub(crate) const PRIOR_FRAMES: f32 = 30.0;
/// A frame feeds the gaze and lid statistics when its closure is under this.
pub(crate) const OPEN_GATE: f32 = 0.35;
/// Gaze prior: the primary position is on the corner line's mid-point,
/// horizontally, and above the line vertically (the corners sit low: on real
/// faces looking at the camera the iris centre is 0.05-0.14 eye lengths above).
pub(crate) const PRIMARY_H: f32 = 0.0;
/// The vertical primary position (eye lengths, negative is up); see [`PRIMARY_H`].
pub(crate) const PRIMARY_V: f32 = -0.10;
/// Prior spreads of the offsets on open-eye frames, in eye lengths.
pub(crate) const SPREAD_H: f32 = 0.02;
/// The vertical prior spread; see [`SPREAD_H`].
pub(crate) const SPREAD_V: f32 = 0.015;
/// The dead zone of the primary position, in spreads, and never under this (eye lengths).
pub(crate) const DEAD_SPREADS: f32 = 1.5;
/// The dead zone's least half-width, eye lengths; see [`DEAD_SPREADS`].
pub(crate) const DEAD_MIN: f32 = 0.01;
/// A full look is this far from the primary position (eye lengths), at least,
/// or `FULL_SPREADS` spreads where the actor's gaze ranges wider.
pub(crate) const FULL_H: f32 = 0.12;
/// The vertical full look; see [`FULL_H`].
pub(crate) const FULL_V: f32 = 0.07;
/// A full look is at least this many of the actor's spreads away; see [`FULL_H`].
pub(crate) const FULL_SPREADS: f32 = 4.0;
/// Iris offset per radian of head pitch or yaw away from its running centre.
pub(crate) const PITCH_GAIN: f32 = 0.15;
/// The same for yaw; see [`PITCH_GAIN`].
pub(crate) const YAW_GAIN: f32 = 0.15;
/// A held gaze eases to neutral with this time constant (seconds).
pub(crate) const HOLD_TAU_S: f32 = 0.5;
/// The gaze holds while the blink weight is at or above this.
pub(crate) const HOLD_AT: f32 = 0.5;
/// Look evidence ramps (from, to): the iris below primary and the lower
/// lid below its open position in eye lengths, the head pitched down in degrees.
pub(crate) const LOOK_IRIS: (f32, f32) = (0.02, 0.06);
/// The lower lid's ramp; see [`LOOK_IRIS`].
pub(crate) const LOOK_LID: (f32, f32) = (0.02, 0.06);
/// The head pitch's ramp, degrees; see [`LOOK_IRIS`].
pub(crate) const LOOK_PITCH: (f32, f32) = (4.0, 12.0);
/// A head pitched down by `LOOK_PITCH` raises the look evidence by up to this share.
pub(crate) const PITCH_BOOST: f32 = 0.3;
/// How much a clear look takes off the blink weight.
pub(crate) const LOOK_CAP: f32 = 0.7;
/// Fusion: the model's share while model and geometry agree, and the
/// disagreement (fraction of eye readings) where the share starts to fall and where it is gone.
pub(crate) const MODEL_SHARE: f32 = 0.5;
/// The disagreement below which the model keeps its full share; see [`MODEL_SHARE`].
pub(crate) const AGREE: f32 = 0.10;
/// The disagreement at which the model's share is gone; see [`MODEL_SHARE`].
pub(crate) const DISAGREE: f32 = 0.30;
/// Frames before the disagreement is trusted (before that it counts as none).
pub(crate) const FUSION_WARMUP: u32 = 15;

fn ramp(x: f32, (from, to): (f32, f32)) -> f32 {
    ((x - from) / (to - from)).clamp(0.0, 1.0)
}

/// The mean signed distance of the upper and of the lower lid points from
/// the corner line (down positive), over the corner distance.
fn lid_positions(a: Point, b: Point, upper: &[Point], lower: &[Point]) -> Option<(f32, f32)> {
    let v = |pts: &[Point]| -> Option<f32> {
        let mut s = 0.0;
        for p in pts {
            s += eye_offsets(a, b, *p)?.vertical;
        }
        Some(s / pts.len().max(1) as f32)
    };
    Some((v(upper)?, v(lower)?))
}

/// What the face record says about one eye.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub(crate) struct EyeObs {
    /// Eye aspect ratio of the 68 points.
    pub openness: f32,
    /// The iris model's lid gap over the eye length, if the record has the contour.
    pub contour_gap: Option<f32>,
    /// The 68 points' lower lid, below the corner line, in eye lengths.
    pub lower_lid: f32,
    /// The iris centre's offsets, if the record has an iris.
    pub iris: Option<EyeOffsets>,
}

impl EyeObs {
    /// `right`: the subject's right eye (iBUG 36-41).
    pub fn of(rec: &FaceRecord, right: bool) -> Option<EyeObs> {
        let lm = &rec.landmarks;
        if lm.len() < 68 {
            return None;
        }
        let o = if right { 36 } else { 42 };
        let (a, b) = (lm[o], lm[o + 3]);
        let (_, lower_lid) = lid_positions(a, b, &[lm[o + 1], lm[o + 2]], &[lm[o + 4], lm[o + 5]])?;
        let (iris, lids) = if right {
            (&rec.iris_right, &rec.lids_right)
        } else {
            (&rec.iris_left, &rec.lids_left)
        };
        let iris = iris
            .as_ref()
            .and_then(|i| i.first())
            .and_then(|c| eye_offsets(a, b, *c));
        let contour_gap = lids
            .as_ref()
            .filter(|l| l.len() >= 16)
            .and_then(|l| lid_positions(a, b, &l[11..14], &l[3..6]))
            .map(|(up, lo)| (lo - up).max(0.0));
        Some(EyeObs {
            openness: facereel_face::align::openness(lm, right),
            contour_gap,
            lower_lid,
            iris,
        })
    }
}

/// One eye's output for a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EyeFrame {
    /// Closure from the lids alone, 0 open to 1 shut.
    pub closure: f32,
    /// The look-down evidence, 0 to 1.
    pub look: f32,
    /// The geometric blink weight (closure capped by the look).
    pub geometric: f32,
    /// The blink model's weight, re-ranged; absent without a model.
    pub model: Option<f32>,
    /// The blink weight given out.
    pub blink: f32,
    /// Calibrated gaze, in full looks: horizontal toward the image's right,
    /// vertical down; `None` without an iris.
    pub gaze: Option<[f32; 2]>,
    /// The gaze is held from the last open frame.
    pub held: bool,
}

/// Per clip (or actor) bookkeeping of the fusion, for the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct FusionStats {
    /// Frames (with a face) that had a model output.
    pub model_frames: u32,
    /// Of those, eye readings where model and geometry disagree (two per frame).
    pub disagree: u32,
    /// Eye readings that had a model output (two per frame).
    pub readings: u32,
    /// The model's share of the blend on the last frame.
    pub model_share: f32,
}

/// What the eyes did over a clip: the figures `retarget` reports per
/// clip (its summary and `--json`) and the TUI can show beside the bars.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EyeSummary {
    /// Frames seen, and of those with a face.
    pub frames: u32,
    /// Frames seen with a face.
    pub face_frames: u32,
    /// Face frames read closed (the mean blink weight at or above 0.5).
    pub closed_frames: u32,
    /// Runs of closed frames: blinks and closures.
    pub blinks: u32,
    /// Face frames read as a downward look (mean look evidence at or above 0.5).
    pub look_frames: u32,
    /// Frames with a blink model's output.
    pub model_frames: u32,
    /// Fraction of eye readings where model and geometry disagree (None without a model).
    pub disagreement: Option<f32>,
    /// The model's share of the fused blink at the clip's end (None without a model).
    pub model_share: Option<f32>,
}

impl EyeSummary {
    /// How the blink was made, in words: the model blended in, or the
    /// geometry alone (no model, or a model that disagreed too often).
    pub fn blink_mode(&self) -> &'static str {
        match self.model_share {
            None => "geometry (no blink model)",
            Some(s) if s <= f32::EPSILON => {
                "geometry (the model disagreed too often and is not used)"
            }
            Some(s) if s < MODEL_SHARE => {
                "model and geometry, the model's share lowered by disagreement"
            }
            Some(_) => "model and geometry blended",
        }
    }
}

impl FusionStats {
    /// `disagree / readings`; `None` before any reading.
    pub fn disagreement(&self) -> Option<f32> {
        (self.readings > 0).then(|| self.disagree as f32 / self.readings as f32)
    }
}

#[derive(Clone, Debug)]
struct Eye {
    lids: EyeCalibration,
    contour: EyeCalibration,
    h: RunningStat,
    v: RunningStat,
    lower: RunningStat,
    /// The model's output on open frames.
    model_open: RunningStat,
    /// Last open gaze (calibrated), and frames since.
    last_gaze: Option<[f32; 2]>,
    since_open: u32,
}

fn prior(centre: f32, spread: f32) -> Prior {
    Prior {
        centre,
        spread,
        weight: PRIOR_FRAMES,
    }
}

/// Typical open gap of the iris model's lid contour, over the eye length.
pub(crate) const CONTOUR_OPEN: f32 = 0.30;
/// Typical lower lid of an open eye below the corner line (eye lengths).
pub(crate) const LOWER_LID: f32 = 0.06;

impl Eye {
    fn new(cal: CalibrationConfig) -> Eye {
        let contour_cfg = CalibrationConfig {
            reference_open: CONTOUR_OPEN,
            ..cal
        };
        Eye {
            lids: EyeCalibration::new(cal),
            contour: EyeCalibration::new(contour_cfg),
            h: RunningStat::new(prior(PRIMARY_H, SPREAD_H), WINDOW),
            v: RunningStat::new(prior(PRIMARY_V, SPREAD_V), WINDOW),
            lower: RunningStat::new(prior(LOWER_LID, SPREAD_V), WINDOW),
            model_open: RunningStat::new(prior(0.0, 0.05), WINDOW),
            last_gaze: None,
            since_open: 0,
        }
    }
}

/// A face's two eyes for one frame: subject's right, then left.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EyesFrame {
    /// The subject's right eye.
    pub right: EyeFrame,
    /// The subject's left eye.
    pub left: EyeFrame,
}

/// What one eye's frame says before the two eyes are combined.
struct Seen {
    closure: f32,
    /// Look-down evidence of this frame alone (iris below primary, lower lid
    /// below its open position), and how far the frame can be trusted on it
    /// (an iris under a nearly shut lid is the model's guess).
    target: f32,
    trust: f32,
    gaze: Option<[f32; 2]>,
}

/// The eyes of one face: call [`Eyes::frame`] in frame order.
#[derive(Clone, Debug)]
pub struct Eyes {
    learn: bool,
    /// Frames per second of the series (the hold's easing).
    fps: f32,
    right: Eye,
    left: Eye,
    pitch: RunningStat,
    yaw: RunningStat,
    fusion: FusionStats,
    model_share: f32,
    summary: EyeSummary,
    was_closed: bool,
    /// The look evidence carried from frame to frame.
    look: f32,
    /// Mean closure of the last frames (newest last), for the onset.
    recent: Vec<f32>,
    /// The current closure episode: frames its onset took, or None when open.
    onset: Option<u32>,
    /// Frames since the mean closure was last under `ONSET_FROM`.
    since_low: Option<u32>,
}

/// A closure episode starts when the mean closure reaches `ONSET_TO`; its
/// onset is the number of frames since it was last under `ONSET_FROM`, and
/// it ends when the closure falls back under `ONSET_FROM`.
pub(crate) const ONSET_FROM: f32 = 0.15;
/// The closure that starts an episode; see [`ONSET_FROM`].
pub(crate) const ONSET_TO: f32 = 0.65;
/// A closure that came on within this many frames (67 ms at 30 fps) is a blink (or a deliberate
/// closure): the look evidence is dropped for the episode.
pub(crate) const FAST_ONSET: u32 = 2;
/// The onset of an episode under way when the clip (or the face) began.
const ONSET_UNKNOWN: u32 = u32::MAX;
/// An onset this slow (frames, from, to) is the lids following a look down.
pub(crate) const SLOW_ONSET: (f32, f32) = (6.0, 14.0);
/// The iris reading is trusted for the look while the closure is under the
/// first value, not at all above the second.
pub(crate) const TRUST: (f32, f32) = (0.4, 0.75);
/// Untrusted frames let the look evidence fade with this time constant (s)
/// while the lids are lowered, and with `SHUT_TAU_S` once they are fully
/// shut (closure at or above `SHUT`): a look lowers the lids nearly shut, a
/// closure shuts them.
pub(crate) const LOOK_TAU_S: f32 = 8.0;
/// The look evidence's fade once the lids are shut (s); see [`LOOK_TAU_S`].
pub(crate) const SHUT_TAU_S: f32 = 0.3;
/// The closure at which the lids count as shut; see [`LOOK_TAU_S`].
pub(crate) const SHUT: f32 = 0.95;
/// The closure of the more closed eye over which the look evidence loses its trust
/// (from, to): a look lowers both lids nearly shut, a closure shuts them.
pub(crate) const ONE_SHUT: (f32, f32) = (0.85, SHUT);

impl Eyes {
    /// `learn = false` keeps every prior (`--calibration off`).
    pub fn new(cal: CalibrationConfig, learn: bool) -> Eyes {
        Eyes {
            learn,
            fps: 30.0,
            right: Eye::new(cal),
            left: Eye::new(cal),
            pitch: RunningStat::new(prior(0.0, 5.0), WINDOW),
            yaw: RunningStat::new(prior(0.0, 5.0), WINDOW),
            fusion: FusionStats {
                model_share: MODEL_SHARE,
                ..Default::default()
            },
            model_share: MODEL_SHARE,
            summary: EyeSummary::default(),
            was_closed: false,
            look: 0.0,
            recent: Vec::new(),
            onset: None,
            since_low: None,
        }
    }

    /// The clip so far (since the last `reset_fusion`).
    pub fn summary(&self) -> EyeSummary {
        let mut s = self.summary;
        if self.fusion.model_frames > 0 {
            s.model_frames = self.fusion.model_frames;
            s.disagreement = self.fusion.disagreement();
            s.model_share = Some(self.fusion.model_share);
        }
        s
    }

    /// Count a frame without a face.
    pub(crate) fn no_face(&mut self) {
        self.summary.frames += 1;
        self.was_closed = false;
        self.lost();
    }

    /// The fusion's bookkeeping so far.
    pub fn fusion(&self) -> FusionStats {
        self.fusion
    }

    /// Start the fusion's count over (a new clip of the same actor keeps the calibration).
    pub(crate) fn reset_fusion(&mut self) {
        self.fusion = FusionStats {
            model_share: self.model_share,
            ..Default::default()
        };
        self.summary = EyeSummary::default();
        self.was_closed = false;
    }

    /// The face was lost: the next face starts its onset, look and hold afresh.
    pub fn lost(&mut self) {
        for e in [&mut self.right, &mut self.left] {
            e.last_gaze = None;
            e.since_open = 0;
        }
        self.look = 0.0;
        self.recent.clear();
        self.onset = None;
        self.since_low = None;
    }

    /// The open and closed centroids of each eye's openness (right, left).
    pub fn centroids(&self) -> [(f32, f32); 2] {
        [self.right.lids.centroids(), self.left.lids.centroids()]
    }

    /// One frame. `model` is the blink model's `[left, right]`, raw.
    pub fn frame(&mut self, rec: &FaceRecord, model: Option<[f32; 2]>) -> EyesFrame {
        let (pitch, yaw) = (rec.pose.pitch, rec.pose.yaw);
        let (pitch_c, yaw_c) = (self.pitch.centre(), self.yaw.centre());
        let head_down = if pitch.is_finite() {
            pitch_c - pitch
        } else {
            0.0
        };
        // Head pose moves the iris on the image: take that off before calibrating.
        let comp = [
            if yaw.is_finite() {
                -YAW_GAIN * (yaw - yaw_c).to_radians().sin()
            } else {
                0.0
            },
            if pitch.is_finite() {
                PITCH_GAIN * head_down.to_radians().sin()
            } else {
                0.0
            },
        ];
        let obs = [EyeObs::of(rec, true), EyeObs::of(rec, false)];
        let learn = self.learn;
        // Frames of a look teach the lids' K-means nothing: they are neither
        // open nor closed, and a long look would drag the closed centroid up.
        let learn_lids = learn && self.look < 0.5;
        let seen: Vec<Option<Seen>> = [&mut self.right, &mut self.left]
            .into_iter()
            .zip(obs)
            .map(|(eye, o)| o.map(|o| eye.observe(&o, comp, learn, learn_lids)))
            .collect();
        let present: Vec<&Seen> = seen.iter().flatten().collect();
        let n = present.len().max(1) as f32;
        let closure = present.iter().map(|s| s.closure).sum::<f32>() / n;
        // The onset of a closure episode.
        self.since_low = match self.since_low {
            _ if closure < ONSET_FROM => Some(0),
            Some(k) => Some(k + 1),
            None => None,
        };
        if closure < ONSET_FROM {
            self.onset = None;
        } else if closure >= ONSET_TO && self.onset.is_none() {
            // A clip that starts closed has no onset to measure: neither fast nor slow.
            self.onset = Some(self.since_low.map_or(ONSET_UNKNOWN, |k| k));
            if self.since_low.is_some_and(|k| k <= FAST_ONSET) {
                self.look = 0.0;
            }
        }
        let fast = self.onset.is_some_and(|k| k <= FAST_ONSET);
        // Look evidence: trusted frames move it toward what they see; the
        // rest let it fade.
        // The lids move together in a vertical look: with one of them shut the eyes are
        // closed, and what the other eye's iris model sees is no look.
        let most_shut = present.iter().map(|s| s.closure).fold(0.0f32, f32::max);
        let trust =
            present.iter().map(|s| s.trust).sum::<f32>() / n * (1.0 - ramp(most_shut, ONE_SHUT));
        let target = present.iter().map(|s| s.target).sum::<f32>() / n;
        let tau = if most_shut >= SHUT {
            SHUT_TAU_S
        } else {
            LOOK_TAU_S
        };
        let fade = (-1.0 / (tau * self.fps)).exp();
        if !fast {
            self.look = self.look * fade * (1.0 - trust) + trust * target;
        }
        let slow = match self.onset {
            Some(k) if k != ONSET_UNKNOWN => ramp(k as f32, SLOW_ONSET),
            _ => 0.0,
        };
        let e_pitch = ramp(head_down, LOOK_PITCH);
        // The head pitched down with it makes a look the likelier reading.
        let look = (self.look.max(slow) * (1.0 + PITCH_BOOST * e_pitch)).min(1.0);
        let mut out = [EyeFrame::default(); 2];
        let mut any_open = false;
        for (k, s) in seen.iter().enumerate() {
            let Some(s) = s else { continue };
            let geometric = s.closure * (1.0 - LOOK_CAP * look);
            any_open |= s.closure < OPEN_GATE;
            out[k] = EyeFrame {
                closure: s.closure,
                look,
                geometric,
                model: None,
                blink: geometric,
                gaze: s.gaze,
                held: false,
            };
        }
        // Fusion: the model re-ranged by the lids' low edge and by its own
        // level on open frames, capped by the look like the geometry.
        if let Some([l, r]) = model {
            self.fusion.model_frames += 1;
            for (k, (eye, m)) in [(&mut self.right, r), (&mut self.left, l)]
                .into_iter()
                .enumerate()
            {
                let f = &mut out[k];
                let low_edge = eye.lids.adjust(m);
                let base = eye.model_open.centre().clamp(0.0, 0.9);
                let re = ((low_edge - base) / (1.0 - base)).clamp(0.0, 1.0);
                if learn && f.closure < OPEN_GATE {
                    eye.model_open.push(low_edge);
                }
                let capped = re * (1.0 - LOOK_CAP * f.look);
                f.model = Some(capped);
                self.fusion.readings += 1;
                if (capped >= 0.5) != (f.geometric >= 0.5) {
                    self.fusion.disagree += 1;
                }
            }
            let d = if self.fusion.model_frames < FUSION_WARMUP {
                0.0
            } else {
                self.fusion.disagreement().unwrap_or(0.0)
            };
            self.model_share = MODEL_SHARE * (1.0 - ramp(d, (AGREE, DISAGREE)));
            self.fusion.model_share = self.model_share;
            for f in out.iter_mut() {
                if let Some(m) = f.model {
                    f.blink = self.model_share * m + (1.0 - self.model_share) * f.geometric;
                }
            }
        }
        // Gaze: hold while shut, easing to neutral; a look down reads down.
        let fps = self.fps;
        for (k, eye) in [&mut self.right, &mut self.left].into_iter().enumerate() {
            let f = &mut out[k];
            if f.blink >= HOLD_AT || f.gaze.is_none() {
                eye.since_open += 1;
                if let Some(g) = eye.last_gaze {
                    let ease = (-(eye.since_open as f32) / (HOLD_TAU_S * fps)).exp();
                    f.gaze = Some([g[0] * ease, g[1] * ease]);
                    f.held = true;
                } else if f.gaze.is_some() {
                    // Shut since the clip began: neutral, not the guess under the lid.
                    f.gaze = Some([0.0, 0.0]);
                    f.held = true;
                }
            } else {
                eye.since_open = 0;
                eye.last_gaze = f.gaze;
            }
        }
        if learn && any_open {
            self.pitch.push(pitch);
            self.yaw.push(yaw);
        }
        let s = &mut self.summary;
        s.frames += 1;
        s.face_frames += 1;
        let closed = (out[0].blink + out[1].blink) / 2.0 >= 0.5;
        s.closed_frames += u32::from(closed);
        s.blinks += u32::from(closed && !self.was_closed);
        self.was_closed = closed;
        s.look_frames += u32::from(look >= 0.5);
        EyesFrame {
            right: out[0],
            left: out[1],
        }
    }
}

impl Eye {
    fn observe(&mut self, o: &EyeObs, comp: [f32; 2], learn: bool, learn_lids: bool) -> Seen {
        if learn_lids {
            self.lids.update(o.openness);
            if let Some(g) = o.contour_gap {
                self.contour.update(g);
            }
        } else {
            self.lids.start();
            self.contour.start();
        }
        let mut closure = self.lids.geometric(o.openness);
        if let Some(g) = o.contour_gap {
            closure = 0.5 * (closure + self.contour.geometric(g));
        }
        let (hc, vc) = (self.h.centre(), self.v.centre());
        let (hs, vs) = (self.h.spread(), self.v.spread());
        let lower_c = self.lower.centre();
        let iris = o
            .iris
            .map(|i| [i.horizontal - comp[0], i.vertical - comp[1]]);
        let e_iris = iris.map_or(0.0, |i| ramp(i[1] - vc, LOOK_IRIS));
        let e_lid = ramp(o.lower_lid - lower_c, LOOK_LID);
        let target = e_iris.max(LID_SHARE * e_lid);
        let trust = 1.0 - ramp(closure, TRUST);
        let gaze = iris.map(|i| {
            [
                calibrated(i[0] - hc, hs, FULL_H),
                calibrated(i[1] - vc, vs, FULL_V),
            ]
        });
        if learn && closure < OPEN_GATE {
            if let Some(i) = iris {
                self.h.push(i[0]);
                self.v.push(i[1]);
            }
            self.lower.push(o.lower_lid);
        }
        Seen {
            closure,
            target,
            trust,
            gaze,
        }
    }
}

/// How much the lower lid alone can say for a look (the iris says more).
pub(crate) const LID_SHARE: f32 = 0.6;

/// An offset from the primary position in full looks, signed, after the dead zone.
fn calibrated(d: f32, spread: f32, full_min: f32) -> f32 {
    let dead = (DEAD_SPREADS * spread).max(DEAD_MIN);
    let full = (FULL_SPREADS * spread).max(full_min).max(dead + 1e-3);
    let m = ((d.abs() - dead) / (full - dead)).clamp(0.0, 1.0);
    m.copysign(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use facereel_face::align::Similarity;
    use facereel_face::pose::HeadPose;
    use facereel_face::BoxPx;

    /// A synthetic face: both eyes 30 px wide with level corners; `open` is
    /// the lid gap over the eye width (the eye aspect ratio), `lower` how far
    /// the lower lid sits below the corner line and `iris_v` the iris centre
    /// (both in eye lengths, down positive), `iris_h` toward the image's right.
    fn face(open: f32, lower: f32, iris_h: f32, iris_v: f32, pitch: f32) -> FaceRecord {
        let mut lm = vec![[0.0f32, 0.0]; 68];
        let mut iris = Vec::new();
        for (o, x0) in [(36usize, 100.0f32), (42, 170.0)] {
            let y = 100.0;
            let (lo, up) = (lower * 30.0, (open - lower) * 30.0);
            lm[o] = [x0, y];
            lm[o + 1] = [x0 + 10.0, y - up];
            lm[o + 2] = [x0 + 20.0, y - up];
            lm[o + 3] = [x0 + 30.0, y];
            lm[o + 4] = [x0 + 20.0, y + lo];
            lm[o + 5] = [x0 + 10.0, y + lo];
            iris.push(vec![[x0 + 15.0 + 30.0 * iris_h, y + 30.0 * iris_v]; 5]);
        }
        FaceRecord {
            score: 1.0,
            bbox: BoxPx {
                x0: 80.0,
                y0: 60.0,
                x1: 220.0,
                y1: 200.0,
            },
            keypoints: vec![],
            dlib_rect: [80, 60, 220, 200],
            landmarks: lm,
            iris_right: Some(iris[0].clone()),
            iris_left: Some(iris[1].clone()),
            lids_right: None,
            lids_left: None,
            transform: Similarity {
                a: 1.0,
                b: 0.0,
                tx: 0.0,
                ty: 0.0,
            },
            fit_rms: 0.0,
            openness_right: open,
            openness_left: open,
            pose: HeadPose {
                yaw: 0.0,
                pitch,
                roll: 0.0,
                rms_px: 0.0,
            },
            flags: 0,
        }
    }

    /// An actor's open eye: aspect ratio 0.26, lower lid 0.06 below the line,
    /// iris 0.12 above it (this actor's primary position), small jitter.
    fn open_frame(i: usize) -> FaceRecord {
        let j = ((i * 37 % 11) as f32 - 5.0) * 0.002;
        face(0.26 + j, 0.06, j, -0.12 + j, 0.0)
    }

    fn mean_blink(f: &EyesFrame) -> f32 {
        (f.right.blink + f.left.blink) / 2.0
    }

    fn warm(eyes: &mut Eyes) {
        for i in 0..150 {
            eyes.frame(&open_frame(i), None);
        }
    }

    #[test]
    fn synthetic_gaze_learns_the_primary_position_and_range() {
        let mut eyes = Eyes::new(CalibrationConfig::default(), true);
        // The first frames read the prior: this actor's iris, 0.02 above the
        // prior's primary position, reads about level.
        let first = eyes.frame(&open_frame(0), None);
        let v = first.right.gaze.unwrap()[1];
        assert!(v.abs() < 0.2, "{v}");
        warm(&mut eyes);
        // Looking at the camera reads the primary position.
        let f = eyes.frame(&open_frame(3), None);
        let [h, v] = f.right.gaze.unwrap();
        assert!(h.abs() < 0.1 && v.abs() < 0.1, "{h} {v}");
        // The iris 0.07 lower with the lids still open: a full look down; 0.06 to the side: most of a look.
        let down = eyes.frame(&face(0.24, 0.07, 0.0, -0.05, 0.0), None);
        assert!(down.right.gaze.unwrap()[1] > 0.8, "{down:?}");
        let side = eyes.frame(&face(0.26, 0.06, 0.09, -0.12, 0.0), None);
        assert!(side.right.gaze.unwrap()[0] > 0.5, "{side:?}");
        // Without calibration the prior holds: the same open eye reads a little up.
        let mut off = Eyes::new(CalibrationConfig::default(), false);
        for i in 0..150 {
            off.frame(&open_frame(i), None);
        }
        let v_off = off
            .frame(&face(0.26, 0.06, 0.0, -0.17, 0.0), None)
            .right
            .gaze
            .unwrap()[1];
        assert!(v_off < -0.3, "{v_off}");
    }

    #[test]
    fn synthetic_blink_reads_closed_and_holds_the_gaze() {
        let mut eyes = Eyes::new(CalibrationConfig::default(), true);
        warm(&mut eyes);
        // A glance to the side, then a blink: shut within one frame, for four frames.
        let side = eyes.frame(&face(0.26, 0.06, 0.06, -0.12, 0.0), None);
        let g = side.right.gaze.unwrap();
        let mut peak: f32 = 0.0;
        for k in 0..4 {
            let f = eyes.frame(&face(0.03, 0.06, 0.0, -0.02, 0.0), None);
            peak = peak.max(mean_blink(&f));
            // The iris model's guess under the lid is not read: the gaze holds, easing.
            let held = f.right.gaze.unwrap();
            assert!(f.right.held, "frame {k}");
            assert!(held[0] <= g[0] && held[0] > 0.5 * g[0], "{held:?} {g:?}");
        }
        assert!(peak > 0.9, "{peak}");
        let after = eyes.frame(&open_frame(7), None);
        assert!(mean_blink(&after) < 0.2 && !after.right.held);
        // A clip that starts shut has no open reading to hold: neutral, not
        // the iris model's guess (here far to the side) under the lid.
        let mut shut = Eyes::new(CalibrationConfig::default(), true);
        for _ in 0..10 {
            let f = shut.frame(&face(0.03, 0.05, 0.1, 0.0, 0.0), None);
            assert_eq!(f.left.gaze, Some([0.0, 0.0]), "{f:?}");
        }
    }

    #[test]
    fn synthetic_downward_look_is_not_a_blink_and_a_closure_stays_closed() {
        let mut eyes = Eyes::new(CalibrationConfig::default(), true);
        warm(&mut eyes);
        // A look down: over six frames the iris goes down and the lids follow it
        // to nearly shut, then it holds for 1.4 s.
        let mut worst: f32 = 0.0;
        let mut down = Vec::new();
        for k in 0..48 {
            let t = (k as f32 / 6.0).min(1.0);
            let f = eyes.frame(
                &face(
                    0.26 - 0.19 * t,
                    0.06 + 0.03 * t,
                    0.0,
                    -0.12 + 0.12 * t,
                    -6.0 * t,
                ),
                None,
            );
            worst = worst.max(mean_blink(&f));
            down.push(f);
        }
        assert!(worst < 0.5, "the look read as a blink: {worst}");
        let weights_down = down[10..]
            .iter()
            .all(|f| f.right.look >= 0.4 && f.right.gaze.is_some());
        assert!(weights_down, "{:?}", down.last());
        // Back up, then a deliberate closure: shut fast and held for three seconds.
        for i in 0..30 {
            eyes.frame(&open_frame(i), None);
        }
        let shut: Vec<f32> = (0..90)
            .map(|_| mean_blink(&eyes.frame(&face(0.03, 0.05, 0.0, -0.03, 0.0), None)))
            .collect();
        assert!(shut.iter().all(|b| *b > 0.8), "{shut:?}");
        let s = eyes.summary();
        assert_eq!(s.blinks, 1, "{s:?}");
        assert!(s.look_frames >= 30, "{s:?}");
    }

    #[test]
    fn synthetic_one_eye_shut_is_no_look_whatever_the_other_eye_reads() {
        // A clip that starts with the eyes shut, where the landmarks read the
        // left eye open over an iris the model places low: the lids move
        // together in a look, so with the right one shut this is no look.
        let mut eyes = Eyes::new(CalibrationConfig::default(), true);
        let mut closed = 0;
        for _ in 0..60 {
            let mut rec = face(0.03, 0.06, 0.0, 0.02, 0.0);
            let open = face(0.18, 0.06, 0.0, 0.03, 0.0);
            rec.landmarks[42..48].copy_from_slice(&open.landmarks[42..48]);
            rec.iris_left = open.iris_left.clone();
            let f = eyes.frame(&rec, None);
            assert!(f.right.look < 0.2, "{f:?}");
            closed += usize::from(mean_blink(&f) >= 0.5);
        }
        assert!(closed >= 57, "{closed} of 60 frames read closed");
        // Both eyes lowered that far over an iris as low, after open frames, is a look.
        let mut look = Eyes::new(CalibrationConfig::default(), true);
        warm(&mut look);
        let mut last = EyesFrame::default();
        for k in 0..40 {
            let t = (k as f32 / 8.0).min(1.0);
            let rec = face(0.26 - 0.13 * t, 0.06 + 0.02 * t, 0.0, -0.12 + 0.15 * t, 0.0);
            last = look.frame(&rec, None);
        }
        assert!(
            last.right.look >= 0.5 && mean_blink(&last) < 0.5,
            "{last:?}"
        );
    }

    #[test]
    fn synthetic_model_that_reads_a_new_face_closed_is_outvoted() {
        let mut eyes = Eyes::new(CalibrationConfig::default(), true);
        // A model that never saw this face: 0.9 on open eyes, 1.0 on a blink.
        let mut last = EyesFrame::default();
        for i in 0..200 {
            last = eyes.frame(&open_frame(i), Some([0.9, 0.9]));
        }
        assert!(mean_blink(&last) < 0.5, "{last:?}");
        let f = eyes.fusion();
        assert!(f.model_share < MODEL_SHARE, "{f:?}");
        let blink = eyes.frame(&face(0.03, 0.06, 0.0, -0.1, 0.0), Some([1.0, 1.0]));
        assert!(mean_blink(&blink) > 0.8, "{blink:?}");
        assert!(eyes.summary().disagreement.is_some());
        // A model that agrees keeps its share.
        let mut agree = Eyes::new(CalibrationConfig::default(), true);
        for i in 0..200 {
            agree.frame(&open_frame(i), Some([0.05, 0.05]));
        }
        assert_eq!(agree.fusion().model_share, MODEL_SHARE);
        assert_eq!(agree.summary().blink_mode(), "model and geometry blended");
    }

    #[test]
    fn hostile_records_never_give_weights_outside_the_unit_range() {
        // Property-style: random, degenerate and non-finite geometry in any order.
        let mut eyes = Eyes::new(CalibrationConfig::default(), true);
        let mut x: u64 = 12345;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 10_000) as f32 / 10_000.0
        };
        for i in 0..600 {
            let mut rec = face(
                next() * 0.5,
                next() * 0.2 - 0.1,
                next() - 0.5,
                next() - 0.5,
                next() * 60.0 - 30.0,
            );
            if i % 17 == 0 {
                rec.landmarks[39] = rec.landmarks[36];
            }
            if i % 23 == 0 {
                rec.pose.pitch = f32::NAN;
                rec.iris_left = None;
            }
            if i % 29 == 0 {
                rec.landmarks[40] = [f32::NAN, f32::INFINITY];
            }
            let m = (i % 3 == 0).then(|| [next() * 2.0 - 0.5, f32::NAN.min(next())]);
            let f = eyes.frame(&rec, m);
            for e in [f.right, f.left] {
                for v in [e.blink, e.geometric, e.look, e.model.unwrap_or(0.0)] {
                    assert!((0.0..=1.0).contains(&v), "{e:?}");
                }
                if let Some([h, v]) = e.gaze {
                    assert!(
                        (-1.0..=1.0).contains(&h) && (-1.0..=1.0).contains(&v),
                        "{e:?}"
                    );
                }
            }
            if i % 50 == 0 {
                eyes.no_face();
            }
        }
    }
}

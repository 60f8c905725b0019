//! What the face stage stores for one frame.

use serde::{Deserialize, Serialize};

use super::align::Similarity;
use super::pose::HeadPose;
use super::{BoxPx, Point};

/// Quality flags of a face record (bits).
pub mod flags {
    /// More than one face was found; the most confident was kept.
    pub(crate) const SEVERAL_FACES: u32 = 1;
    /// The face box touches the frame's border: landmarks there are guesses.
    pub const AT_BORDER: u32 = 2;
    /// The landmarks fit the template badly (large alignment residual).
    pub const POOR_FIT: u32 = 4;
    /// No iris model was available; iris points are absent.
    pub const NO_IRIS: u32 = 8;
    /// The box came from the previous frame's landmarks, not from the
    /// detector; score, box and keypoints are the last detection's, carried
    /// along with the face.
    pub(crate) const TRACKED: u32 = 16;
}

/// The face of one frame: everything later stages read, in image pixels
/// unless named otherwise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FaceRecord {
    /// BlazeFace's score for the face, in (0, 1).
    pub score: f32,
    /// BlazeFace's box.
    pub bbox: BoxPx,
    /// BlazeFace keypoints: right eye, left eye, nose, mouth, right ear, left ear.
    pub keypoints: Vec<Point>,
    /// The box handed to the landmark predictor, in dlib's convention (left, top, right, bottom).
    pub dlib_rect: [i64; 4],
    /// The 68 iBUG landmarks, sub-pixel (the predictor's points before dlib's
    /// rounding to whole pixels).
    pub landmarks: Vec<Point>,
    /// Iris centre then 4 edge points, for the subject's right and left eye.
    pub iris_right: Option<Vec<Point>>,
    /// The same for the subject's left eye.
    pub iris_left: Option<Vec<Point>>,
    /// The iris model's eyelid contour for the subject's right and left eye
    /// (`LID_POINTS` points: a corner, the lower lid,
    /// the other corner, the upper lid); absent in records made before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lids_right: Option<Vec<Point>>,
    /// The same for the subject's left eye.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lids_left: Option<Vec<Point>>,
    /// Image pixels to the aligned 128x128 template.
    pub transform: Similarity,
    /// RMS distance in template pixels between the aligned landmarks and the template.
    pub fit_rms: f32,
    /// Eye aspect ratio of the subject's right eye (about 0.3 open, under 0.15 closed).
    pub openness_right: f32,
    /// The same for the left eye.
    pub openness_left: f32,
    /// Head pose from the landmarks.
    pub pose: HeadPose,
    /// [`flags`] bits.
    pub flags: u32,
}

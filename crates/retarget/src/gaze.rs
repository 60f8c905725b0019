//! Gaze from the iris and the eye corners (paper §3.5.2).
//!
//! Per eye: the eye line through the two corners (mid-point, direction,
//! length); the iris centre projected onto it. Left/right is the projection's
//! offset from the mid-point over the eye length; up/down is the iris's
//! distance from the line over the eye length. Offsets become ARKit's
//! `eyeLook{In,Out,Up,Down}{Left,Right}` in [0, 1] by dividing by the offset
//! of a full look (configurable) after a small dead zone for the primary
//! position. Left and right are the subject's: the subject's right eye is
//! iBUG 36-41, on the image's left, and looking toward the nose is "In".
//!
//! `eye_offsets` is what the retargeting reads; [`gaze_weights`] is the
//! uncalibrated mapping with fixed constants. The retargeter calibrates the
//! offsets to each actor instead (primary position, range, head pose, shut
//! lids: see [`super::eyes`]).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

use facereel_face::Point;

/// Settings of gaze from iris and eye corners.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GazeConfig {
    /// Horizontal offset (in eye lengths) of a full look to one side.
    pub horizontal_full: f32,
    /// Vertical offset (in eye lengths) of a full look up or down.
    pub vertical_full: f32,
    /// Offsets under this are the primary position.
    pub dead_zone: f32,
    /// Where the iris sits relative to the corner line when looking straight
    /// ahead (negative: above it), in eye lengths.
    pub vertical_rest: f32,
}

impl Default for GazeConfig {
    fn default() -> Self {
        GazeConfig {
            horizontal_full: 0.15,
            vertical_full: 0.10,
            dead_zone: 0.01,
            vertical_rest: 0.0,
        }
    }
}

/// Where an iris sits in its eye, in eye lengths: `horizontal > 0` toward the
/// image's right, `vertical > 0` below the eye line.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct EyeOffsets {
    /// Along the corner line, from its mid-point.
    pub horizontal: f32,
    /// Across it.
    pub vertical: f32,
}

/// The iris centre's offsets in the eye whose corners are `a` and `b` (in
/// either order); `None` when the corners coincide.
pub(crate) fn eye_offsets(a: Point, b: Point, iris: Point) -> Option<EyeOffsets> {
    // Orient the line from the image-left corner to the image-right one.
    let (l, r) = if a[0] <= b[0] { (a, b) } else { (b, a) };
    let (dx, dy) = (r[0] - l[0], r[1] - l[1]);
    let len = dx.hypot(dy);
    if len <= f32::EPSILON {
        return None;
    }
    let u = [dx / len, dy / len];
    // The normal pointing down the image (y grows downward).
    let n = [-u[1], u[0]];
    let m = [(l[0] + r[0]) / 2.0, (l[1] + r[1]) / 2.0];
    let d = [iris[0] - m[0], iris[1] - m[1]];
    Some(EyeOffsets {
        horizontal: (d[0] * u[0] + d[1] * u[1]) / len,
        vertical: (d[0] * n[0] + d[1] * n[1]) / len,
    })
}

fn ramp(x: f32, cfg: &GazeConfig, full: f32) -> f32 {
    ((x - cfg.dead_zone) / (full - cfg.dead_zone)).clamp(0.0, 1.0)
}

/// The eight gaze weights from the 68 landmarks and the two iris centres.
pub fn gaze_weights(
    landmarks: &[Point],
    iris_right: Point,
    iris_left: Point,
    cfg: &GazeConfig,
) -> Option<BTreeMap<String, f32>> {
    if landmarks.len() < 68 {
        return None;
    }
    let right = eye_offsets(landmarks[36], landmarks[39], iris_right)?;
    let left = eye_offsets(landmarks[42], landmarks[45], iris_left)?;
    let mut w = BTreeMap::new();
    let mut put = |k: &str, v: f32| {
        w.insert(k.to_string(), v);
    };
    // Subject's right eye, on the image's left: its nose side is the image's right.
    put(
        "eyeLookInRight",
        ramp(right.horizontal, cfg, cfg.horizontal_full),
    );
    put(
        "eyeLookOutRight",
        ramp(-right.horizontal, cfg, cfg.horizontal_full),
    );
    // Subject's left eye, on the image's right: its nose side is the image's left.
    put(
        "eyeLookInLeft",
        ramp(-left.horizontal, cfg, cfg.horizontal_full),
    );
    put(
        "eyeLookOutLeft",
        ramp(left.horizontal, cfg, cfg.horizontal_full),
    );
    for (eye, o) in [("Right", right), ("Left", left)] {
        let v = o.vertical - cfg.vertical_rest;
        put(&format!("eyeLookUp{eye}"), ramp(-v, cfg, cfg.vertical_full));
        put(
            &format!("eyeLookDown{eye}"),
            ramp(v, cfg, cfg.vertical_full),
        );
    }
    Some(w)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Landmarks with level eyes: the image-left eye 100..130, the image-right 170..200, at y = 100.
    fn eyes() -> Vec<Point> {
        let mut lm = vec![[0.0, 0.0]; 68];
        lm[36] = [100.0, 100.0];
        lm[39] = [130.0, 100.0];
        lm[42] = [170.0, 100.0];
        lm[45] = [200.0, 100.0];
        lm
    }

    fn weights(dx: f32, dy: f32) -> BTreeMap<String, f32> {
        gaze_weights(
            &eyes(),
            [115.0 + dx, 100.0 + dy],
            [185.0 + dx, 100.0 + dy],
            &GazeConfig::default(),
        )
        .unwrap()
    }

    #[test]
    fn the_five_positions() {
        let primary = weights(0.0, 0.0);
        assert!(primary.values().all(|v| *v == 0.0), "{primary:?}");
        // The iris toward the image's right: the subject looks to their left.
        let w = weights(3.0, 0.0);
        assert!(w["eyeLookInRight"] > 0.5 && w["eyeLookOutLeft"] > 0.5);
        assert_eq!(w["eyeLookOutRight"] + w["eyeLookInLeft"], 0.0);
        // Toward the image's left: the subject looks to their right.
        let w = weights(-3.0, 0.0);
        assert!(w["eyeLookOutRight"] > 0.5 && w["eyeLookInLeft"] > 0.5);
        assert_eq!(w["eyeLookInRight"] + w["eyeLookOutLeft"], 0.0);
        let w = weights(0.0, -2.5);
        assert!(w["eyeLookUpRight"] > 0.5 && w["eyeLookUpLeft"] > 0.5);
        assert_eq!(w["eyeLookDownRight"] + w["eyeLookDownLeft"], 0.0);
        let w = weights(0.0, 2.5);
        assert!(w["eyeLookDownRight"] > 0.5 && w["eyeLookDownLeft"] > 0.5);
        assert!(w.values().all(|v| (0.0..=1.0).contains(v)));
    }

    #[test]
    fn offsets_follow_a_tilted_eye_line() {
        // The same eye turned 30 degrees: an iris on the line reads no vertical offset.
        let (c, s) = (30f32.to_radians().cos(), 30f32.to_radians().sin());
        let a = [0.0, 0.0];
        let b = [30.0 * c, 30.0 * s];
        let on_line = [15.0 * c + 3.0 * c, 15.0 * s + 3.0 * s];
        let o = eye_offsets(a, b, on_line).unwrap();
        assert!(
            (o.horizontal - 0.1).abs() < 1e-5 && o.vertical.abs() < 1e-5,
            "{o:?}"
        );
        assert!(eye_offsets(a, a, on_line).is_none());
    }
}

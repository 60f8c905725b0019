//! Following a face from one frame to the next without the detector, the
//! way MediaPipe's face pipelines do: the previous frame's landmarks place
//! the landmark model's box on this frame, and BlazeFace runs again only
//! when tracking may be lost.
//!
//! The box is kept in the frame of the landmarks themselves: on a detected
//! frame, the box the detector's keypoints give (through the fitted box
//! mapping) is stored relative to the landmarks' centre and size, and on
//! the frames after it that relation is applied to the previous frame's
//! landmarks. The boxes a tracked frame gets are then the boxes detection
//! would give a face of that shape and place, which is what the landmark
//! model expects.
//!
//! Detection runs again (the *gates*) when:
//! - the run of frames ends: every [`CHECK_EVERY`] frames, and wherever the
//!   frames handed to a stage do not follow each other;
//! - the previous frame had no face;
//! - the box would leave the frame (a face at the border is detected, so its
//!   record is what detection would make);
//! - the fit is poor: the landmarks' alignment residual above `MAX_FIT_RMS`
//!   template pixels;
//! - the box moved: the landmarks found in it would place their own box more
//!   than `MAX_SHIFT` of its side away, or `MAX_SCALE` larger or smaller,
//!   which a face that moved faster than the box followed does;
//! - the picture inside the box changed: the mean difference of a 16x16 grey
//!   thumbnail of the box against the previous frame's above `MAX_CHANGE`
//!   grey levels, which a cut to another shot does (the landmark model finds
//!   a face-shaped set of points in anything).

use facereel_media::PixelRect;
use image::RgbImage;
use serde::{Deserialize, Serialize};

use super::detect::Detection;
use super::landmarks::DlibRect;
use super::Point;

/// How the face stage finds the box of each frame's face.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DetectMode {
    /// Detect on the first frame of each run and after a gate; follow the
    /// landmarks in between (the default).
    #[default]
    Track,
    /// Run the detector on every frame: the records of the detector's own
    /// box on each (see docs/pipeline.md for what tracking changes).
    EveryFrame,
}

/// Frames in a run: the detector runs on the first of each as a check.
/// A third of a second at 30 fps.
pub const CHECK_EVERY: u32 = 10;
/// Alignment residual, in template pixels, above which a tracked fit is
/// not trusted. Faces with strong expressions on the sample footage reach
/// about 4; POOR_FIT starts at 6.
pub(crate) const MAX_FIT_RMS: f32 = 5.0;
/// How far (a share of the box's side) the landmarks may move the box's centre in one frame.
pub(crate) const MAX_SHIFT: f32 = 0.08;
/// How much (a share) the landmarks may change the box's size in one frame.
pub(crate) const MAX_SCALE: f32 = 0.08;
/// When the landmarks found place their own box this far (a share of the
/// side) from the one they were found in, the face moved: they are found
/// again in their own box, up to [`REFINE_PASSES`] times. The landmark
/// model corrects only part of a shift of its box, so one pass lags a
/// moving face.
pub(crate) const REFINE_SHIFT: f32 = 0.015;
/// At most this many passes of finding the landmarks again (see [`REFINE_SHIFT`]).
pub(crate) const REFINE_PASSES: usize = 2;
/// Mean absolute difference, in grey levels, of the box's thumbnail between frames.
pub(crate) const MAX_CHANGE: f32 = 40.0;

const THUMB: usize = 16;

/// The centre and size of a set of landmarks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Anchor {
    /// The points' mean.
    pub centre: Point,
    /// RMS distance of the points from their centre.
    pub size: f32,
}

impl Anchor {
    /// The anchor of `points`; `None` for no points or a degenerate spread.
    pub fn of(points: &[Point]) -> Option<Anchor> {
        if points.is_empty() {
            return None;
        }
        let n = points.len() as f32;
        let (sx, sy) = points
            .iter()
            .fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
        let centre = [sx / n, sy / n];
        let ss: f32 = points
            .iter()
            .map(|p| (p[0] - centre[0]).powi(2) + (p[1] - centre[1]).powi(2))
            .sum();
        let size = (ss / n).sqrt();
        (size.is_finite() && size > 0.5).then_some(Anchor { centre, size })
    }

    /// A point of `from`'s frame moved into this one (scale about the centre, then shift).
    fn carry(&self, from: &Anchor, p: Point) -> Point {
        let k = self.size / from.size;
        [
            self.centre[0] + (p[0] - from.centre[0]) * k,
            self.centre[1] + (p[1] - from.centre[1]) * k,
        ]
    }
}

/// A square dlib box relative to an anchor: centre offset and side, in anchor sizes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RelBox {
    /// Centre offset along x.
    pub dx: f32,
    /// Centre offset along y.
    pub dy: f32,
    /// Side.
    pub side: f32,
}

impl RelBox {
    /// `rect` relative to `a`.
    pub fn measure(rect: DlibRect, a: &Anchor) -> RelBox {
        let side = (rect.right - rect.left + 1) as f32;
        let cx = rect.left as f32 + side / 2.0;
        let cy = rect.top as f32 + (rect.bottom - rect.top + 1) as f32 / 2.0;
        RelBox {
            dx: (cx - a.centre[0]) / a.size,
            dy: (cy - a.centre[1]) / a.size,
            side: side / a.size,
        }
    }

    /// The box at anchor `a`, rounded the way the box mapping rounds its boxes.
    pub fn place(&self, a: &Anchor) -> DlibRect {
        DlibRect::square(
            a.centre[0] + self.dx * a.size,
            a.centre[1] + self.dy * a.size,
            self.side * a.size,
        )
    }
}

/// How far box `b` lies from box `a`: the centre's shift and the change of
/// side, both as shares of `a`'s side.
pub fn moved(a: DlibRect, b: DlibRect) -> (f32, f32) {
    let side = (a.right - a.left + 1).max(1) as f32;
    let b_side = (b.right - b.left + 1) as f32;
    let shift = ((b.left + b.right - a.left - a.right) as f32 / 2.0)
        .hypot((b.top + b.bottom - a.top - a.bottom) as f32 / 2.0);
    (shift / side, (b_side / side - 1.0).abs())
}

/// Whether a box lies wholly inside a `w` x `h` frame.
pub fn inside(r: DlibRect, w: u32, h: u32) -> bool {
    r.left >= 0 && r.top >= 0 && r.right < w as i64 && r.bottom < h as i64
}

/// Why a tracked frame went back to the detector (for the benchmark and tests).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gate {
    /// The box would leave the picture.
    Border,
    /// The fit residual is above `MAX_FIT_RMS`.
    Fit,
    /// The box moved or resized by more than `MAX_SHIFT` or `MAX_SCALE`.
    Moved,
    /// The picture in the box changed by more than `MAX_CHANGE` (a cut).
    Changed,
}

/// What a stage remembers of the face it follows.
#[derive(Clone, Debug)]
pub struct Track {
    /// The box relative to the landmarks, from the last detected frame.
    pub rel: RelBox,
    /// The last detection (score, box and keypoints are carried from it).
    pub detection: Detection,
    /// The landmarks' anchor on that detected frame.
    pub detection_anchor: Anchor,
    /// The last detection saw more than one face.
    pub several: bool,
    /// The previous frame's landmarks and its box's thumbnail.
    pub last: Anchor,
    /// The previous frame's 16x16 grey thumbnail of its box.
    pub thumb: Vec<u8>,
}

impl Track {
    /// The detection's box and keypoints carried onto a face at anchor `now`.
    pub fn carried(&self, now: &Anchor) -> Detection {
        let from = &self.detection_anchor;
        let d = &self.detection;
        let p0 = now.carry(from, [d.bbox.x0, d.bbox.y0]);
        let p1 = now.carry(from, [d.bbox.x1, d.bbox.y1]);
        let mut keypoints = d.keypoints;
        for k in keypoints.iter_mut() {
            *k = now.carry(from, *k);
        }
        Detection {
            bbox: super::BoxPx {
                x0: p0[0],
                y0: p0[1],
                x1: p1[0],
                y1: p1[1],
            },
            score: d.score,
            keypoints,
        }
    }

    /// The gate a tracked fit fails, if any: `used` is the box the landmarks
    /// were found in, `found` their anchor, `thumb` this frame's thumbnail of `used`.
    pub fn gate(&self, used: DlibRect, found: &Anchor, fit_rms: f32, thumb: &[u8]) -> Option<Gate> {
        // A NaN residual fails too.
        if fit_rms.is_nan() || fit_rms > MAX_FIT_RMS {
            return Some(Gate::Fit);
        }
        let (shift, scale) = moved(used, self.rel.place(found));
        if shift > MAX_SHIFT || scale > MAX_SCALE {
            return Some(Gate::Moved);
        }
        if thumb_change(&self.thumb, thumb) > MAX_CHANGE {
            return Some(Gate::Changed);
        }
        None
    }
}

/// The pixels [`thumbnail`] of `r` reads in a `w` x `h` picture.
pub(crate) fn thumbnail_reads(r: DlibRect, w: u32, h: u32) -> PixelRect {
    let side = (r.right - r.left + 1).max(1);
    let span = |lo: i64, size: u32| {
        let last = i64::from(size.max(1)) - 1;
        (
            lo.clamp(0, last) as u32,
            (lo + side - 1).clamp(0, last) as u32 + 1,
        )
    };
    let (x0, x1) = span(r.left, w);
    let (y0, y1) = span(r.top, h);
    PixelRect { x0, y0, x1, y1 }
}

/// The part of the picture a followed face is looked for in, given the box the last
/// frame's landmarks place: the box and a quarter of its side around it, which holds what
/// the landmark model reads (its features lie a little outside the box), the iris crops
/// and the refined boxes of a face that moves by up to the gates' 8%. A face that needs
/// more is analysed again on the whole picture, so this is a matter of speed only (on
/// the face bench's clip, 1 tracked frame in 530 needs more; with an eighth, half do).
pub(crate) fn reads_around(r: DlibRect) -> PixelRect {
    let side = (r.right - r.left + 1).max(r.bottom - r.top + 1).max(1);
    let m = side / 4;
    let at = |v: i64| v.clamp(0, i64::from(u32::MAX)) as u32;
    PixelRect {
        x0: at(r.left - m),
        y0: at(r.top - m),
        x1: at(r.right + 1 + m),
        y1: at(r.bottom + 1 + m),
    }
}

/// A 16x16 grey thumbnail of the box (nearest samples, clamped to the frame).
pub(crate) fn thumbnail(img: &RgbImage, r: DlibRect) -> Vec<u8> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    if w == 0 || h == 0 {
        // Nothing to compare: the change gate reads an empty thumbnail as a cut.
        return Vec::new();
    }
    let side = (r.right - r.left + 1).max(1);
    let mut out = Vec::with_capacity(THUMB * THUMB);
    for j in 0..THUMB as i64 {
        let y = (r.top + (2 * j + 1) * side / (2 * THUMB as i64)).clamp(0, h - 1);
        for i in 0..THUMB as i64 {
            let x = (r.left + (2 * i + 1) * side / (2 * THUMB as i64)).clamp(0, w - 1);
            let p = img.get_pixel(x as u32, y as u32).0;
            out.push(((p[0] as u32 * 77 + p[1] as u32 * 150 + p[2] as u32 * 29) >> 8) as u8);
        }
    }
    out
}

/// Mean absolute difference of two thumbnails (infinite when their sizes differ).
pub(crate) fn thumb_change(a: &[u8], b: &[u8]) -> f32 {
    if a.len() != b.len() || a.is_empty() {
        return f32::INFINITY;
    }
    let s: u32 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as i32 - *y as i32).unsigned_abs())
        .sum();
    s as f32 / a.len() as f32
}

/// Hands the frames of a video to several analyzers in runs of consecutive
/// frames, so that each can follow the face within its run while the runs go
/// to the analyzers in turn.
#[derive(Clone, Debug)]
pub struct Runs {
    run: u64,
    workers: u64,
    seq: u64,
}

impl Runs {
    /// Runs of `run` frames over `workers` analyzers.
    pub fn new(run: u32, workers: usize) -> Runs {
        Runs {
            run: run.max(1) as u64,
            workers: workers.max(1) as u64,
            seq: 0,
        }
    }

    /// The analyzer for the next frame, and whether the frame follows the
    /// last one that analyzer got.
    pub fn next_frame(&mut self) -> (usize, bool) {
        let s = self.seq;
        self.seq += 1;
        (
            ((s / self.run) % self.workers) as usize,
            !s.is_multiple_of(self.run),
        )
    }

    /// How many frames each analyzer's queue should hold: a whole run, so the
    /// decoder can fill one analyzer's run while the others work.
    pub fn queue(&self) -> usize {
        self.run.max(2) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(cx: f32, cy: f32, r: f32) -> Vec<Point> {
        (0..68)
            .map(|i| {
                let t = i as f32 * std::f32::consts::TAU / 68.0;
                [cx + r * t.cos(), cy + r * t.sin()]
            })
            .collect()
    }

    #[test]
    fn synthetic_a_box_measured_on_one_face_is_placed_back_on_it_and_follows_a_moved_one() {
        let a = Anchor::of(&ring(100.0, 80.0, 30.0)).unwrap();
        let rect = DlibRect {
            left: 60,
            top: 50,
            right: 139,
            bottom: 129,
        };
        let rel = RelBox::measure(rect, &a);
        assert_eq!(rel.place(&a), rect);
        // The same face 10 px right and twice as large.
        let b = Anchor::of(&ring(110.0, 80.0, 60.0)).unwrap();
        let moved = rel.place(&b);
        assert_eq!(moved.right - moved.left + 1, 160);
        let cx = (moved.left + moved.right) as f32 / 2.0;
        assert!(
            (cx - (110.0 + 2.0 * (99.5 - 100.0))).abs() <= 1.0,
            "{moved:?}"
        );
    }

    #[test]
    fn synthetic_runs_hand_consecutive_frames_to_one_analyzer_and_start_each_run_afresh() {
        let mut r = Runs::new(3, 2);
        let got: Vec<_> = (0..8).map(|_| r.next_frame()).collect();
        assert_eq!(
            got,
            [
                (0, false),
                (0, true),
                (0, true),
                (1, false),
                (1, true),
                (1, true),
                (0, false),
                (0, true)
            ]
        );
        let mut one = Runs::new(1, 2);
        assert_eq!(
            (0..3).map(|_| one.next_frame()).collect::<Vec<_>>(),
            [(0, false), (1, false), (0, false)]
        );
        assert_eq!(Runs::new(0, 0).next_frame(), (0, false));
    }

    #[test]
    fn synthetic_degenerate_landmarks_have_no_anchor() {
        assert!(Anchor::of(&[]).is_none());
        assert!(Anchor::of(&[[5.0, 5.0]; 68]).is_none());
        assert!(Anchor::of(&[[f32::NAN, 1.0]; 68]).is_none());
    }

    #[test]
    fn synthetic_thumbnails_of_one_picture_match_and_of_another_differ() {
        let img = RgbImage::from_fn(64, 48, |x, y| image::Rgb([(x * 4) as u8, (y * 5) as u8, 0]));
        let other = RgbImage::from_fn(64, 48, |x, _| image::Rgb([255 - (x * 4) as u8, 0, 90]));
        let r = DlibRect {
            left: -10,
            top: 4,
            right: 40,
            bottom: 54,
        };
        let (a, b) = (thumbnail(&img, r), thumbnail(&other, r));
        assert_eq!(a.len(), 256);
        assert_eq!(thumb_change(&a, &thumbnail(&img, r)), 0.0);
        assert!(thumb_change(&a, &b) > MAX_CHANGE);
        assert_eq!(thumb_change(&a, &[]), f32::INFINITY);
        // An empty picture has no thumbnail, and a box far outside the frame repeats its edge.
        assert!(thumbnail(&RgbImage::new(0, 0), r).is_empty());
        let far = DlibRect {
            left: 1000,
            top: -500,
            right: 1100,
            bottom: -400,
        };
        assert_eq!(thumbnail(&img, far).len(), 256);
    }
}

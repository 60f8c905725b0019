//! Face stage: detection, 68 landmarks, iris, sRT alignment, aligned crops,
//! eyelid openness and head pose, per decoded frame.
//!
//! Conventions shared by every submodule:
//! - images are `image::RgbImage` / `image::GrayImage`, upright (rotation applied);
//! - a [`Point`] is `[x, y]` in image pixels, x to the right, y down, pixel
//!   centres at integer coordinates (dlib's convention);
//! - points in the aligned 128x128 template frame are [`TemplatePoint`]s, never mixed with image points.

#![warn(missing_docs)]

pub mod align;
pub mod detect;
pub mod draw;
pub mod iris;
pub mod landmarks;
pub mod models;
pub mod pipeline;
pub mod pose;
pub mod record;
#[cfg(test)]
mod test_rng;
pub mod track;

use serde::{Deserialize, Serialize};

/// A point in image pixels.
pub type Point = [f32; 2];

/// An axis-aligned box in image pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoxPx {
    /// Left edge.
    pub x0: f32,
    /// Top edge.
    pub y0: f32,
    /// Right edge.
    pub x1: f32,
    /// Bottom edge.
    pub y1: f32,
}

impl BoxPx {
    /// `x1 - x0`.
    pub fn width(&self) -> f32 {
        self.x1 - self.x0
    }
    /// `y1 - y0`.
    pub fn height(&self) -> f32 {
        self.y1 - self.y0
    }
    /// The middle of the box.
    pub fn center(&self) -> Point {
        [(self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0]
    }
}

/// A point in the aligned 128x128 template frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TemplatePoint(pub [f32; 2]);

/// A frame's upright RGB picture, made when asked for: whole, or only a part of it.
pub trait FrameSource {
    /// The whole picture.
    fn whole(&mut self) -> anyhow::Result<&image::RgbImage>;
    /// A picture of the frame's size whose pixels are the frame's inside the returned
    /// rectangle, which holds `want` clipped to the picture; outside it they are unspecified.
    fn part(
        &mut self,
        want: facereel_media::PixelRect,
    ) -> anyhow::Result<(&image::RgbImage, facereel_media::PixelRect)>;
}

impl FrameSource for facereel_media::LazyRgb<'_> {
    fn whole(&mut self) -> anyhow::Result<&image::RgbImage> {
        facereel_media::LazyRgb::whole(self)
    }
    fn part(
        &mut self,
        want: facereel_media::PixelRect,
    ) -> anyhow::Result<(&image::RgbImage, facereel_media::PixelRect)> {
        facereel_media::LazyRgb::part(self, want)
    }
}

/// Anything that turns an upright frame into a face record: the face stage,
/// or several copies of it, one per worker thread.
pub trait Analyzer: Send {
    /// `Ok(None)` when the frame shows no face.
    fn analyze(&mut self, img: &image::RgbImage) -> anyhow::Result<Option<record::FaceRecord>>;
    /// The next frame of a run; `follows` says it comes right after the last
    /// frame this analyzer saw, so the face found there may be followed.
    fn analyze_next(
        &mut self,
        img: &image::RgbImage,
        follows: bool,
    ) -> anyhow::Result<Option<record::FaceRecord>> {
        let _ = follows;
        self.analyze(img)
    }
    /// The same, with the frame's picture made on demand (the face stage asks only for
    /// the part around a followed face); the records are those of the whole picture.
    fn analyze_source(
        &mut self,
        src: &mut dyn FrameSource,
        follows: bool,
    ) -> anyhow::Result<Option<record::FaceRecord>> {
        self.analyze_next(src.whole()?, follows)
    }
    /// How many consecutive frames one analyzer should get at a time: the
    /// first of each run starts afresh (the tracker's check).
    fn run_length(&self) -> u32 {
        1
    }
    /// Which models produce the records (stored on the clip).
    fn models_id(&self) -> String;
}

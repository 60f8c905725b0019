//! Pictures for people: a frame with its face record drawn on it, and the
//! aligned crops beside it (`facereel show`, the TUI player).

use image::{imageops, GrayImage, Rgb, RgbImage};

use super::align::{eye_crop, face_crop, Template};
use super::record::FaceRecord;
use super::Point;

fn dot(img: &mut RgbImage, p: Point, r: i64, c: Rgb<u8>) {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (cx, cy) = (p[0].round() as i64, p[1].round() as i64);
    for y in cy - r..=cy + r {
        for x in cx - r..=cx + r {
            if x >= 0 && y >= 0 && x < w && y < h {
                img.put_pixel(x as u32, y as u32, c);
            }
        }
    }
}

fn rect(img: &mut RgbImage, x0: f32, y0: f32, x1: f32, y1: f32, c: Rgb<u8>, t: i64) {
    let steps = ((x1 - x0).abs().max((y1 - y0).abs()) as usize).max(1);
    for i in 0..=steps {
        let f = i as f32 / steps as f32;
        let (x, y) = (x0 + (x1 - x0) * f, y0 + (y1 - y0) * f);
        for p in [[x, y0], [x, y1], [x0, y], [x1, y]] {
            dot(img, p, t, c);
        }
    }
}

/// The frame with the detector box (green), the landmark box (yellow), the 68
/// landmarks (red) and the iris centres (cyan) drawn on it.
pub(crate) fn overlay(frame: &RgbImage, face: &FaceRecord) -> RgbImage {
    let mut img = frame.clone();
    let t = (frame.width().max(frame.height()) / 400).max(1) as i64;
    let b = face.bbox;
    rect(&mut img, b.x0, b.y0, b.x1, b.y1, Rgb([0, 220, 0]), t - 1);
    let [l, tp, r, bt] = face.dlib_rect;
    rect(
        &mut img,
        l as f32,
        tp as f32,
        r as f32,
        bt as f32,
        Rgb([230, 220, 0]),
        t - 1,
    );
    for p in &face.landmarks {
        dot(&mut img, *p, t, Rgb([255, 40, 40]));
    }
    for iris in [&face.iris_right, &face.iris_left].into_iter().flatten() {
        if let Some(c) = iris.first() {
            dot(&mut img, *c, t + 1, Rgb([0, 230, 230]));
        }
    }
    img
}

/// The same marks on a picture already scaled by `scale` from the frame,
/// one pixel wide: a terminal shows a frame at 100 or so pixels across, where
/// marks drawn at full size and scaled down would blur away.
pub fn overlay_scaled(small: &RgbImage, face: &FaceRecord, scale: f32) -> RgbImage {
    let mut img = small.clone();
    let s = |p: Point| [p[0] * scale, p[1] * scale];
    let b = face.bbox;
    rect(
        &mut img,
        b.x0 * scale,
        b.y0 * scale,
        b.x1 * scale,
        b.y1 * scale,
        Rgb([0, 220, 0]),
        0,
    );
    for p in &face.landmarks {
        dot(&mut img, s(*p), 0, Rgb([255, 40, 40]));
    }
    for iris in [&face.iris_right, &face.iris_left].into_iter().flatten() {
        if let Some(c) = iris.first() {
            dot(&mut img, s(*c), 0, Rgb([0, 230, 230]));
        }
    }
    img
}

/// A face at rest drawn as green marks on a picture scaled by `scale` from
/// the frame: `rest` is in image pixels, where this frame's face would be
/// were it at rest.
pub fn rest_scaled(img: &mut RgbImage, rest: &[Point], scale: f32) {
    for p in rest {
        dot(img, [p[0] * scale, p[1] * scale], 0, Rgb([60, 230, 60]));
    }
}

fn grey_to_rgb(g: &GrayImage) -> RgbImage {
    RgbImage::from_fn(g.width(), g.height(), |x, y| {
        let v = g.get_pixel(x, y)[0];
        Rgb([v, v, v])
    })
}

/// The overlaid frame scaled to `height`, with the 128x128 face crop and the
/// two eye crops (3x) in a column to its right.
pub fn composite(
    frame: &RgbImage,
    face: &FaceRecord,
    template: &Template,
    height: u32,
) -> RgbImage {
    let over = overlay(frame, face);
    let scale = height as f32 / over.height() as f32;
    let w = (over.width() as f32 * scale).round().max(1.0) as u32;
    let left = imageops::resize(&over, w, height, imageops::FilterType::Triangle);
    let fc = face_crop(frame, &face.transform);
    let up =
        |g: &GrayImage| imageops::resize(&grey_to_rgb(g), 120, 48, imageops::FilterType::Nearest);
    let right_eye = up(&eye_crop(frame, &face.transform, template, true));
    let left_eye = up(&eye_crop(frame, &face.transform, template, false));
    let col_w = 128;
    let col_h = 128 + 4 + 48 + 4 + 48;
    let mut out = RgbImage::from_pixel(w + 4 + col_w, height.max(col_h), Rgb([24, 24, 24]));
    imageops::overlay(&mut out, &left, 0, 0);
    let x = (w + 4) as i64;
    imageops::overlay(&mut out, &fc, x, 0);
    imageops::overlay(&mut out, &right_eye, x, 132);
    imageops::overlay(&mut out, &left_eye, x, 184);
    out
}

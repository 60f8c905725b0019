//! sRT alignment: the least-squares similarity (scale, rotation, translation)
//! from a face's 68 landmarks to a frontal template in a 128x128 frame
//! (Umeyama's method; in 2-D without reflection it has the closed form used
//! here), and the aligned crops read through it:
//! - the face, 128x128 RGB;
//! - each eye, 16x40 (height x width) grey. The subject's right eye (iBUG
//!   points 36-41, on the image's left) is mirrored left-right so it looks
//!   like a left eye: one eye network then serves both eyes, and its output
//!   for a mirrored crop is read as the right eye's.
//!
//! The transform is stored per frame, so crops can be rebuilt from the video.

use anyhow::{bail, Result};
use image::{GrayImage, Luma, Rgb, RgbImage};
use serde::{Deserialize, Serialize};

use super::{Point, TemplatePoint};
use facereel_media::PixelRect;

/// Side of the aligned face crop, pixels (the puff/sneer input).
pub(crate) const FACE_SIZE: u32 = 128;
/// Width of an eye crop, pixels (the blink input).
pub const EYE_W: u32 = 40;
/// Height of an eye crop, pixels.
pub const EYE_H: u32 = 16;

/// The similarity `t = [a -b; b a] p + (tx, ty)` from image pixels to template pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Similarity {
    /// Scale times the cosine of the rotation.
    pub a: f64,
    /// Scale times the sine of the rotation.
    pub b: f64,
    /// Shift along x, template pixels.
    pub tx: f64,
    /// Shift along y, template pixels.
    pub ty: f64,
}

impl Similarity {
    /// Template pixels per image pixel.
    pub fn scale(&self) -> f64 {
        self.a.hypot(self.b)
    }

    /// Rotation in degrees (counter-clockwise in image axes, y down).
    pub fn rotation_deg(&self) -> f64 {
        self.b.atan2(self.a).to_degrees()
    }

    /// An image point carried into the template's frame.
    pub fn apply(&self, p: Point) -> TemplatePoint {
        let (x, y) = (p[0] as f64, p[1] as f64);
        TemplatePoint([
            (self.a * x - self.b * y + self.tx) as f32,
            (self.b * x + self.a * y + self.ty) as f32,
        ])
    }

    /// From template pixels back to image pixels.
    pub fn invert(&self, t: TemplatePoint) -> Point {
        let d = self.a * self.a + self.b * self.b;
        let (x, y) = (t.0[0] as f64 - self.tx, t.0[1] as f64 - self.ty);
        [
            ((self.a * x + self.b * y) / d) as f32,
            ((-self.b * x + self.a * y) / d) as f32,
        ]
    }

    /// Least-squares similarity taking `src` onto `dst`.
    pub fn fit(src: &[Point], dst: &[TemplatePoint]) -> Result<Similarity> {
        if src.len() != dst.len() || src.len() < 2 {
            bail!(
                "alignment needs two equal sets of at least 2 points ({} and {})",
                src.len(),
                dst.len()
            );
        }
        let n = src.len() as f64;
        let (mut msx, mut msy, mut mdx, mut mdy) = (0.0, 0.0, 0.0, 0.0);
        for (s, d) in src.iter().zip(dst) {
            msx += s[0] as f64;
            msy += s[1] as f64;
            mdx += d.0[0] as f64;
            mdy += d.0[1] as f64;
        }
        let (msx, msy, mdx, mdy) = (msx / n, msy / n, mdx / n, mdy / n);
        let (mut num_a, mut num_b, mut den) = (0.0, 0.0, 0.0);
        for (s, d) in src.iter().zip(dst) {
            let (px, py) = (s[0] as f64 - msx, s[1] as f64 - msy);
            let (qx, qy) = (d.0[0] as f64 - mdx, d.0[1] as f64 - mdy);
            num_a += px * qx + py * qy;
            num_b += px * qy - py * qx;
            den += px * px + py * py;
        }
        if den <= f64::EPSILON {
            bail!("alignment: the landmarks are all at one point");
        }
        let (a, b) = (num_a / den, num_b / den);
        Ok(Similarity {
            a,
            b,
            tx: mdx - (a * msx - b * msy),
            ty: mdy - (b * msx + a * msy),
        })
    }
}

/// The frontal template: where the 68 landmarks sit in the 128x128 aligned frame.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Template {
    /// The 68 points, iBUG order, template pixels.
    pub points: Vec<[f32; 2]>,
}

impl Template {
    /// The template shipped in `models/template68.json`.
    pub fn default_template() -> Result<Template> {
        let t: Template = serde_json::from_str(include_str!("../../../models/template68.json"))?;
        if t.points.len() != 68 {
            bail!(
                "models/template68.json must hold 68 points, it holds {}",
                t.points.len()
            );
        }
        Ok(t)
    }

    /// The points as [`TemplatePoint`]s.
    pub fn points(&self) -> Vec<TemplatePoint> {
        self.points.iter().map(|p| TemplatePoint(*p)).collect()
    }

    /// Centre and width of an eye in the template (right: points 36-41, left: 42-47).
    fn eye(&self, right: bool) -> ([f64; 2], f64) {
        let r = if right { 36..42 } else { 42..48 };
        let pts = &self.points[r];
        let cx = pts.iter().map(|p| p[0] as f64).sum::<f64>() / 6.0;
        let cy = pts.iter().map(|p| p[1] as f64).sum::<f64>() / 6.0;
        let w = (pts[3][0] as f64 - pts[0][0] as f64).hypot(pts[3][1] as f64 - pts[0][1] as f64);
        ([cx, cy], w)
    }
}

/// Bilinear sample of an RGB image at a sub-pixel point (pixel centres at integers); black outside.
fn sample_rgb(img: &RgbImage, p: Point) -> [f32; 3] {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (x, y) = (p[0] as f64, p[1] as f64);
    let (x0, y0) = (x.floor() as i64, y.floor() as i64);
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let mut out = [0f32; 3];
    for (dx, dy, wgt) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        let (xx, yy) = (x0 + dx, y0 + dy);
        if wgt == 0.0 || xx < 0 || yy < 0 || xx >= w || yy >= h {
            continue;
        }
        let px = img.get_pixel(xx as u32, yy as u32);
        for c in 0..3 {
            out[c] += wgt * px[c] as f32;
        }
    }
    out
}

/// The aligned 128x128 RGB face crop.
pub fn face_crop(img: &RgbImage, t: &Similarity) -> RgbImage {
    let mut out = RgbImage::new(FACE_SIZE, FACE_SIZE);
    // Eight pixels at a time on a CPU with AVX2, to the same bytes: the crop is read for
    // every frame of `retarget` and `export`, and one sample at a time it takes as long
    // as the landmarks.
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && img.as_raw().len() < i32::MAX as usize {
        for y in 0..FACE_SIZE {
            for x in (0..FACE_SIZE).step_by(8) {
                // SAFETY: AVX2 is present and the picture's byte offsets fit in an i32
                // (both checked above); the kernel reads only inside the picture.
                let done = unsafe { avx2::eight_face_pixels(img, t, x, y, &mut out) };
                if !done {
                    for x in x..x + 8 {
                        out.put_pixel(x, y, face_pixel(img, t, x, y));
                    }
                }
            }
        }
        return out;
    }
    face_crop_one_sample_at_a_time(img, t)
}

/// [`face_crop`] one bilinear sample at a time, without the vector kernel: its
/// definition, the reference the benchmark times it against and the tests compare it to.
pub fn face_crop_one_sample_at_a_time(img: &RgbImage, t: &Similarity) -> RgbImage {
    RgbImage::from_fn(FACE_SIZE, FACE_SIZE, |x, y| face_pixel(img, t, x, y))
}

/// The pixels [`face_crop`] reads: the crop's square taken into the picture by `t`, grown
/// by each sample's bilinear neighbour and a pixel for rounding. Only what lies in the
/// picture is read (outside it the crop is black); `None` when `t` places no finite square.
pub fn face_crop_reads(t: &Similarity) -> Option<PixelRect> {
    let last = (FACE_SIZE - 1) as f32;
    template_square_reads(t, [0.0, 0.0], [last, last])
}

/// The pixels [`eye_crop`] of that eye reads (see [`face_crop_reads`]).
pub fn eye_crop_reads(t: &Similarity, template: &Template, right: bool) -> Option<PixelRect> {
    let (c, eye_w) = template.eye(right);
    let step = 2.0 * eye_w / EYE_W as f64;
    let (hx, hy) = (
        (EYE_W as f64 / 2.0 - 0.5) * step,
        (EYE_H as f64 / 2.0 - 0.5) * step,
    );
    template_square_reads(
        t,
        [(c[0] - hx) as f32, (c[1] - hy) as f32],
        [(c[0] + hx) as f32, (c[1] + hy) as f32],
    )
}

/// The pixels bilinear samples at the template points of `lo..=hi` read, through `t`.
/// The map is affine, so the samples lie in the hull of the four corners it takes.
fn template_square_reads(t: &Similarity, lo: [f32; 2], hi: [f32; 2]) -> Option<PixelRect> {
    let corners = [
        [lo[0], lo[1]],
        [hi[0], lo[1]],
        [lo[0], hi[1]],
        [hi[0], hi[1]],
    ]
    .map(|p| t.invert(TemplatePoint(p)));
    if !corners.iter().flatten().all(|v| v.is_finite()) {
        return None;
    }
    let min = |i: usize| corners.iter().map(|p| p[i]).fold(f32::INFINITY, f32::min);
    let max = |i: usize| {
        corners
            .iter()
            .map(|p| p[i])
            .fold(f32::NEG_INFINITY, f32::max)
    };
    // A sample at v reads floor(v) and floor(v) + 1.
    let at = |v: f32| v.clamp(0.0, u32::MAX as f32) as u32;
    Some(PixelRect {
        x0: at((min(0) - 1.0).floor()),
        y0: at((min(1) - 1.0).floor()),
        x1: at((max(0) + 1.0).floor() + 2.0),
        y1: at((max(1) + 1.0).floor() + 2.0),
    })
}

/// Pixel (`x`, `y`) of the face crop.
fn face_pixel(img: &RgbImage, t: &Similarity, x: u32, y: u32) -> Rgb<u8> {
    let p = t.invert(TemplatePoint([x as f32, y as f32]));
    let v = sample_rgb(img, p);
    Rgb([v[0].round() as u8, v[1].round() as u8, v[2].round() as u8])
}

/// The aligned 16x40 grey crop of one eye. The window is fixed in the
/// template (twice the template's eye width, centred on its eye), so how
/// open the eye is shows in the crop rather than being normalised away.
/// `right` = the subject's right eye, which is mirrored.
pub fn eye_crop(img: &RgbImage, t: &Similarity, template: &Template, right: bool) -> GrayImage {
    let (c, eye_w) = template.eye(right);
    let win_w = 2.0 * eye_w;
    let step = win_w / EYE_W as f64;
    let mut out = GrayImage::new(EYE_W, EYE_H);
    for y in 0..EYE_H {
        for x in 0..EYE_W {
            // Mirror by reading columns right to left.
            let col = if right { EYE_W - 1 - x } else { x };
            let tx = c[0] + (col as f64 + 0.5 - EYE_W as f64 / 2.0) * step;
            let ty = c[1] + (y as f64 + 0.5 - EYE_H as f64 / 2.0) * step;
            let v = sample_rgb(img, t.invert(TemplatePoint([tx as f32, ty as f32])));
            // ITU-R BT.601 luma, as FFmpeg's grey conversion.
            let g = 0.299 * v[0] + 0.587 * v[1] + 0.114 * v[2];
            out.put_pixel(x, y, Luma([g.round().clamp(0.0, 255.0) as u8]));
        }
    }
    out
}

/// Eyelid openness of one eye from its six landmarks: the mean distance
/// between the upper and lower lid over the eye's width (the eye aspect
/// ratio). Right eye: points 36-41; left: 42-47. About 0.25-0.35 open, below 0.15 closed.
pub fn openness(landmarks: &[Point], right: bool) -> f32 {
    let o = if right { 36 } else { 42 };
    let d = |i: usize, j: usize| {
        let (p, q) = (landmarks[o + i], landmarks[o + j]);
        (p[0] - q[0]).hypot(p[1] - q[1])
    };
    let width = d(0, 3);
    if width <= f32::EPSILON {
        return 0.0;
    }
    (d(1, 5) + d(2, 4)) / (2.0 * width)
}

/// The face crop eight pixels at a time, one per AVX2 lane. Each lane does
/// [`face_pixel`]'s operations in its order (no fused multiply-adds), so the bytes are
/// the same.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Similarity;
    use image::RgbImage;
    use std::arch::x86_64::*;

    /// Writes crop pixels `x..x + 8` of row `y` into `out` and returns true, or writes
    /// nothing and returns false when any of their samples has a neighbour outside the
    /// picture (or not a number), where the scalar code's black border applies.
    ///
    /// # Safety
    /// AVX2 must be present, and every byte offset into `img` must fit in an i32.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn eight_face_pixels(
        img: &RgbImage,
        t: &Similarity,
        x: u32,
        y: u32,
        out: &mut RgbImage,
    ) -> bool {
        let (w, h) = (img.width() as i32, img.height() as i32);
        let raw = img.as_raw();
        // `Similarity::invert`, in f64, four lanes at a time.
        let d = _mm256_set1_pd(t.a * t.a + t.b * t.b);
        let (a, b, nb) = (
            _mm256_set1_pd(t.a),
            _mm256_set1_pd(t.b),
            _mm256_set1_pd(-t.b),
        );
        let ty = _mm256_set1_pd((y as f32) as f64 - t.ty);
        let half = |from: u32| {
            let xs = _mm256_setr_pd(
                from as f64,
                (from + 1) as f64,
                (from + 2) as f64,
                (from + 3) as f64,
            );
            let tx = _mm256_sub_pd(xs, _mm256_set1_pd(t.tx));
            let px = _mm256_div_pd(_mm256_add_pd(_mm256_mul_pd(a, tx), _mm256_mul_pd(b, ty)), d);
            let py = _mm256_div_pd(
                _mm256_add_pd(_mm256_mul_pd(nb, tx), _mm256_mul_pd(a, ty)),
                d,
            );
            (_mm256_cvtpd_ps(px), _mm256_cvtpd_ps(py))
        };
        let (px0, py0) = half(x);
        let (px1, py1) = half(x + 4);
        let px = _mm256_set_m128(px1, px0);
        let py = _mm256_set_m128(py1, py0);
        // `sample_rgb`: its f64 floor and fraction are exact, as they are in f32.
        let x0f = _mm256_floor_ps(px);
        let y0f = _mm256_floor_ps(py);
        let x0 = _mm256_cvttps_epi32(x0f);
        let y0 = _mm256_cvttps_epi32(y0f);
        let three = _mm256_set1_epi32(3);
        let tl = _mm256_mullo_epi32(
            _mm256_add_epi32(_mm256_mullo_epi32(y0, _mm256_set1_epi32(w)), x0),
            three,
        );
        let tr = _mm256_add_epi32(tl, three);
        let bl = _mm256_add_epi32(tl, _mm256_set1_epi32(3 * w));
        let br = _mm256_add_epi32(bl, three);
        // All four neighbours inside, and four bytes readable at the last one. A sample
        // that is not a number converts to i32::MIN and fails the first test.
        let minus1 = _mm256_set1_epi32(-1);
        let inside = _mm256_and_si256(
            _mm256_and_si256(
                _mm256_cmpgt_epi32(x0, minus1),
                _mm256_cmpgt_epi32(_mm256_set1_epi32(w - 1), x0),
            ),
            _mm256_and_si256(
                _mm256_and_si256(
                    _mm256_cmpgt_epi32(y0, minus1),
                    _mm256_cmpgt_epi32(_mm256_set1_epi32(h - 1), y0),
                ),
                _mm256_cmpgt_epi32(_mm256_set1_epi32(raw.len() as i32 - 3), br),
            ),
        );
        if _mm256_movemask_epi8(inside) != -1 {
            return false;
        }
        let one = _mm256_set1_ps(1.0);
        let fx = _mm256_sub_ps(px, x0f);
        let fy = _mm256_sub_ps(py, y0f);
        let (gx, gy) = (_mm256_sub_ps(one, fx), _mm256_sub_ps(one, fy));
        let wgt = [
            _mm256_mul_ps(gx, gy),
            _mm256_mul_ps(fx, gy),
            _mm256_mul_ps(gx, fy),
            _mm256_mul_ps(fx, fy),
        ];
        let base = raw.as_ptr() as *const i32;
        let g = [
            _mm256_i32gather_epi32::<1>(base, tl),
            _mm256_i32gather_epi32::<1>(base, tr),
            _mm256_i32gather_epi32::<1>(base, bl),
            _mm256_i32gather_epi32::<1>(base, br),
        ];
        let byte = _mm256_set1_epi32(0xFF);
        let half_ = _mm256_set1_ps(0.5);
        let mut rgb = [[0i32; 8]; 3];
        for (ch, dst) in rgb.iter_mut().enumerate() {
            let shift = _mm_cvtsi32_si128(8 * ch as i32);
            let v =
                |x: __m256i| _mm256_cvtepi32_ps(_mm256_and_si256(_mm256_srl_epi32(x, shift), byte));
            // The scalar sum starts at zero and skips a zero weight; adding a
            // weight of zero times a pixel adds +0, which changes nothing here.
            let mut acc = _mm256_mul_ps(wgt[0], v(g[0]));
            for (&wk, &gk) in wgt.iter().zip(&g).skip(1) {
                acc = _mm256_add_ps(acc, _mm256_mul_ps(wk, v(gk)));
            }
            // `f32::round` (halves away from zero) of a sum that is never negative.
            let fl = _mm256_floor_ps(acc);
            let up = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_GE_OQ>(_mm256_sub_ps(acc, fl), half_),
                one,
            );
            let r = _mm256_min_ps(_mm256_add_ps(fl, up), _mm256_set1_ps(255.0));
            _mm256_storeu_si256(dst.as_mut_ptr() as *mut __m256i, _mm256_cvttps_epi32(r));
        }
        let [r, g, b] = &rgb;
        for (l, ((&r, &g), &b)) in r.iter().zip(g).zip(b).enumerate() {
            out.put_pixel(x + l as u32, y, image::Rgb([r as u8, g as u8, b as u8]));
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` random crops of random pictures, the same from run to run for one `seed`:
    /// (picture, transform). Pictures from 1x1 to 420x300; transforms at any turn
    /// putting the crop's centre up to `beyond` px outside the picture, mostly a crop of
    /// 4 pixels to a third more than the picture, else tiny and huge scales, zero and
    /// not-a-number ones.
    fn random_crops(seed: u64, n: u32, beyond: f64) -> Vec<(RgbImage, Similarity)> {
        let mut rng = crate::test_rng::Lcg::new(seed);
        let mut next = |lo: f64, hi: f64| rng.uniform(lo, hi);
        (0..n)
            .map(|k| {
                let (w, h) = match k % 5 {
                    0 => (1, 1),
                    1 => (3, 200),
                    _ => (next(8.0, 420.0) as u32, next(8.0, 300.0) as u32),
                };
                let img = RgbImage::from_fn(w, h, |x, y| {
                    image::Rgb([
                        ((x * 7 + y * 3 + k) % 256) as u8,
                        ((x * y + k) % 253) as u8,
                        ((x + y * 5) % 256) as u8,
                    ])
                });
                let side = next(4.0, 1.3 * w.min(h) as f64);
                let scale = match k % 7 {
                    0 => 0.0,
                    1 => f64::NAN,
                    2 => next(1e-4, 1e-2),
                    3 => next(50.0, 1e4),
                    _ => 128.0 / side,
                };
                let turn = next(-std::f64::consts::PI, std::f64::consts::PI);
                let (a, b) = (scale * turn.cos(), scale * turn.sin());
                let cx = next(-beyond, w as f64 + beyond);
                let cy = next(-beyond, h as f64 + beyond);
                // The crop's centre (64, 64) on (cx, cy).
                let t = Similarity {
                    a,
                    b,
                    tx: 64.0 - (a * cx - b * cy),
                    ty: 64.0 - (b * cx + a * cy),
                };
                (img, t)
            })
            .collect()
    }

    #[test]
    fn fit_recovers_a_known_similarity() {
        let truth = Similarity {
            a: 0.8,
            b: -0.3,
            tx: 12.0,
            ty: -4.0,
        };
        let src: Vec<Point> = (0..20)
            .map(|i| [(i * 7 % 13) as f32 * 10.0, (i * 5 % 11) as f32 * 9.0])
            .collect();
        let dst: Vec<TemplatePoint> = src.iter().map(|p| truth.apply(*p)).collect();
        let fit = Similarity::fit(&src, &dst).unwrap();
        assert!((fit.a - truth.a).abs() < 1e-6 && (fit.b - truth.b).abs() < 1e-6);
        assert!((fit.tx - truth.tx).abs() < 1e-4 && (fit.ty - truth.ty).abs() < 1e-4);
        let back = fit.invert(fit.apply([33.0, 44.0]));
        assert!((back[0] - 33.0).abs() < 1e-3 && (back[1] - 44.0).abs() < 1e-3);
        assert!(Similarity::fit(&src[..1], &dst[..1]).is_err());
    }

    #[test]
    fn template_is_frontal_and_inside_the_frame() {
        let t = Template::default_template().unwrap();
        assert!(t
            .points
            .iter()
            .all(|p| p[0] > 0.0 && p[0] < 128.0 && p[1] > 0.0 && p[1] < 128.0));
        // The subject's right eye is on the image's left; eyes level; nose tip on the midline.
        let (r, _) = t.eye(true);
        let (l, _) = t.eye(false);
        assert!(r[0] < l[0] && (r[1] - l[1]).abs() < 1.0);
        assert!((t.points[30][0] as f64 - (r[0] + l[0]) / 2.0).abs() < 2.0);
    }

    #[test]
    fn crops_follow_the_transform() {
        // A picture whose left half is dark and right half bright: an identity-like
        // transform keeps that, a half turn swaps it.
        let mut img = RgbImage::new(128, 128);
        for (x, _, p) in img.enumerate_pixels_mut() {
            *p = if x < 64 {
                Rgb([20, 20, 20])
            } else {
                Rgb([220, 220, 220])
            };
        }
        let id = Similarity {
            a: 1.0,
            b: 0.0,
            tx: 0.0,
            ty: 0.0,
        };
        let c = face_crop(&img, &id);
        assert_eq!(c.get_pixel(10, 64)[0], 20);
        assert_eq!(c.get_pixel(118, 64)[0], 220);
        let half = Similarity {
            a: -1.0,
            b: 0.0,
            tx: 127.0,
            ty: 127.0,
        };
        let c = face_crop(&img, &half);
        assert_eq!(c.get_pixel(10, 64)[0], 220);
        // On a left-to-right ramp the left eye's crop gets brighter to the
        // right; the right eye's crop is mirrored, so it gets darker.
        let mut ramp = RgbImage::new(128, 128);
        for (x, _, p) in ramp.enumerate_pixels_mut() {
            *p = Rgb([(x * 2) as u8; 3]);
        }
        let t = Template::default_template().unwrap();
        let le = eye_crop(&ramp, &id, &t, false);
        let re = eye_crop(&ramp, &id, &t, true);
        assert_eq!((le.width(), le.height()), (EYE_W, EYE_H));
        assert!(le.get_pixel(0, 8)[0] + 10 < le.get_pixel(39, 8)[0]);
        assert!(re.get_pixel(0, 8)[0] > re.get_pixel(39, 8)[0] + 10);
    }

    #[test]
    fn face_crop_equals_its_definition_for_random_transforms() {
        // Crops inside the picture take the eight-pixel path, crops across its edge fall
        // back to one sample at a time for the pixels whose neighbours leave it; both
        // must give the definition's bytes. Pictures of several sizes, down to one pixel;
        // transforms at any turn, tiny and huge scales, and degenerate ones whose
        // samples are not numbers.
        let mut inside = 0;
        for (img, t) in random_crops(0x9e37_79b9, 200, 0.0) {
            let (w, h) = img.dimensions();
            let got = face_crop(&img, &t);
            let want = face_crop_one_sample_at_a_time(&img, &t);
            assert!(got == want, "picture {w}x{h}, {t:?}");
            // How many crops lay wholly inside: the fast path must have been taken.
            let corners = [[0.0, 0.0], [127.0, 0.0], [0.0, 127.0], [127.0, 127.0]];
            inside += usize::from(corners.iter().all(|&[x, y]| {
                let p = t.invert(TemplatePoint([x, y]));
                p[0] >= 0.0 && p[1] >= 0.0 && p[0] < w as f32 - 1.0 && p[1] < h as f32 - 1.0
            }));
        }
        assert!(
            inside >= 10,
            "only {inside} of 200 crops inside their picture"
        );
    }

    #[test]
    fn property_the_crops_read_only_inside_their_reads() {
        // A picture whose pixels outside a crop's reads are replaced by others gives the
        // same crop: the part of a frame a followed face's crops are cut from can be
        // converted alone. Random pictures and transforms as above (edges, tiny and huge
        // scales, not-a-number ones), the face crop and both eye crops; the reads are
        // also no more than a few pixels wider than the square the samples span.
        let template = Template::default_template().unwrap();
        let mut partial = 0;
        for (img, t) in random_crops(0x5eed_cafe, 300, 50.0) {
            let (w, h) = img.dimensions();
            let (a, b) = (t.a, t.b);
            let elsewhere = |r: &PixelRect| {
                let mut other = img.clone();
                for (x, y, p) in other.enumerate_pixels_mut() {
                    if x < r.x0 || y < r.y0 || x >= r.x1 || y >= r.y1 {
                        *p = image::Rgb([p[0] ^ 0x5a, p[1].wrapping_add(77), !p[2]]);
                    }
                }
                other
            };
            let hull = |lo: [f32; 2], hi: [f32; 2]| {
                let c = [
                    [lo[0], lo[1]],
                    [hi[0], lo[1]],
                    [lo[0], hi[1]],
                    [hi[0], hi[1]],
                ]
                .map(|p| t.invert(TemplatePoint(p)));
                let w = |i: usize| {
                    let v = c.iter().map(|p| p[i]);
                    v.clone().fold(f32::NEG_INFINITY, f32::max) - v.fold(f32::INFINITY, f32::min)
                };
                (w(0), w(1))
            };
            let tight = |r: &PixelRect, (hw, hh): (f32, f32)| {
                let within = |lo: u32, hi: u32, span: f32| (hi - lo) as f32 <= span + 6.0;
                r.is_empty() || (within(r.x0, r.x1, hw) && within(r.y0, r.y1, hh))
            };
            match face_crop_reads(&t) {
                Some(r) => {
                    let clipped = r.clipped(w, h);
                    partial +=
                        usize::from(!clipped.is_empty() && clipped != PixelRect::whole(w, h));
                    assert!(
                        face_crop(&elsewhere(&r), &t) == face_crop(&img, &t),
                        "face crop, picture {w}x{h}, {t:?}, reads {r:?}"
                    );
                    assert!(tight(&r, hull([0.0, 0.0], [127.0, 127.0])), "{r:?}, {t:?}");
                }
                None => assert!(!(a.is_finite() && b.is_finite()) || a == 0.0 && b == 0.0),
            }
            for right in [true, false] {
                if let Some(r) = eye_crop_reads(&t, &template, right) {
                    assert!(
                        eye_crop(&elsewhere(&r), &t, &template, right)
                            == eye_crop(&img, &t, &template, right),
                        "eye crop (right {right}), picture {w}x{h}, {t:?}, reads {r:?}"
                    );
                }
            }
        }
        assert!(
            partial >= 50,
            "only {partial} crops read part of their picture"
        );
    }

    #[test]
    fn face_crop_of_a_real_sized_face_keeps_its_rounding() {
        // Half-way values: a picture of alternating 0 and 1 columns sampled half-way
        // between them gives 0.5 everywhere, which rounds up (away from zero), and
        // 254/255 columns give 254.5, up to 255.
        let img = RgbImage::from_fn(400, 300, |x, _| {
            let v = if x % 2 == 0 { 0 } else { 1 };
            image::Rgb([v, 254 + v, 0])
        });
        let t = Similarity {
            a: 1.0,
            b: 0.0,
            tx: -100.5,
            ty: -50.0,
        };
        let c = face_crop(&img, &t);
        assert!(c == face_crop_one_sample_at_a_time(&img, &t));
        assert!(
            c.pixels().all(|p| p.0 == [1, 255, 0]),
            "{:?}",
            c.get_pixel(0, 0)
        );
    }

    #[test]
    fn openness_of_open_and_closed_eyes() {
        let mut lm = vec![[0.0f32, 0.0]; 68];
        let eye = |lm: &mut Vec<Point>, o: usize, h: f32| {
            lm[o] = [0.0, 0.0];
            lm[o + 3] = [30.0, 0.0];
            lm[o + 1] = [10.0, -h];
            lm[o + 2] = [20.0, -h];
            lm[o + 4] = [20.0, h];
            lm[o + 5] = [10.0, h];
        };
        eye(&mut lm, 36, 5.0);
        eye(&mut lm, 42, 0.5);
        assert!((openness(&lm, true) - 10.0 / 30.0).abs() < 1e-6);
        assert!(openness(&lm, false) < 0.05);
    }
}

//! YUV 4:2:0 to RGB24 at the same size, computed directly and equal to the bit to what
//! the scaler gives (`BILINEAR | ACCURATE_RND`), in under a quarter of its time (0.62 ms
//! against 2.72 ms a 720p frame on the 2-core bench machine).
//!
//! The scaler's path for this case is its generic one: both planes widened to 15 bits,
//! the chroma lines filtered vertically, then per pixel three lookups in tables of the
//! colour space. What it computes comes down to:
//!
//! - each pixel takes the chroma sample of its column pair (no horizontal filtering);
//! - each row takes one chroma line or the rounded-up mean of two
//!   ([`chroma_lines`]);
//! - a channel is `clamp(((Y + d) * cy + base) >> 16)`, where the luma shift `d` depends
//!   on the chroma sample (V for red, U for blue, both for green) and steps along a
//!   straight line in it.
//!
//! None of the constants is written here: [`Yuv420Rgb::probe`] reads `cy`, `base` and the
//! shifts off the linked library by converting two probe pictures, and
//! [`Yuv420Rgb::matches_scaler`] checks the whole computation against the library on a
//! random picture of the size in use. Where either fails (another library build, another
//! colour range) the caller keeps the scaler.

use crate::rect::PixelRect;
use crate::scaler::scaler_rgb;
use ffmpeg_next as ff;

/// The two chroma lines whose rounded-up mean row `y` of a picture `h` rows high takes
/// (the same line twice where the row takes one): the scaler's vertical chroma filter
/// for a 2x upscale of a 4:2:0 picture, read off its output. `h` is even, at least 8.
fn chroma_lines(y: usize, h: usize) -> (usize, usize) {
    if y == 0 {
        (0, 0)
    } else if y + 1 == h {
        (h / 2 - 2, h / 2 - 1)
    } else if y % 2 == 1 {
        (y / 2, y / 2)
    } else {
        (y / 2 - 1, y / 2)
    }
}

/// The conversion's constants, as read off the scaler. A channel of a pixel of luma `Y` is
/// `clamp(((Y + d) * cy + base) >> 16)`, with `d` the channel's luma shift for the
/// pixel's chroma: `d_r[V]`, `d_b[U]`, `d_gu[U] + d_gv[V]`.
#[derive(Clone, Debug)]
pub(crate) struct Yuv420Rgb {
    /// The luma step, in 1/65536 levels.
    cy: i32,
    base: i32,
    d_r: [i32; 256],
    d_b: [i32; 256],
    d_gu: [i32; 256],
    d_gv: [i32; 256],
    /// Each shift table as `((c * k) >> 16) + off`, in the order r, b, gu, gv: the form
    /// the vector path computes.
    lines: [(i32, i32); 4],
}

/// Probe pictures: 256 columns with luma `x`, and chroma lines constant in pairs, so that
/// every row but a pair's edge rows takes that pair's value whatever the vertical filter.
const PROBE_W: u32 = 256;
const PROBE_H: u32 = 1024;

/// Which chroma plane a probe varies from row pair to row pair (the other is 128).
#[derive(Clone, Copy)]
enum Varied {
    U,
    V,
}

/// The RGB rows of a probe picture in which the varied plane holds `m`, for m in 0..256:
/// `out[m][x]` is the pixel with luma `x`.
fn probe_rows(fmt: ff::format::Pixel, varied: Varied) -> Option<Vec<[[u8; 3]; 256]>> {
    let mut f = ff::frame::Video::new(fmt, PROBE_W, PROBE_H);
    for plane in 0..3 {
        let stride = f.stride(plane);
        let data = f.data_mut(plane);
        let (pw, ph) = if plane == 0 {
            (PROBE_W as usize, PROBE_H as usize)
        } else {
            (PROBE_W as usize / 2, PROBE_H as usize / 2)
        };
        for y in 0..ph {
            for x in 0..pw {
                data[y * stride + x] = match (plane, varied) {
                    (0, _) => x as u8,
                    (1, Varied::U) | (2, Varied::V) => (y / 2) as u8,
                    _ => 128,
                };
            }
        }
    }
    let rgb = scaler_rgb(&f).ok()?;
    let stride = PROBE_W as usize * 3;
    Some(
        (0..256)
            .map(|m| {
                // Chroma lines 2m and 2m + 1 hold m: luma row 4m + 1 lies between them.
                let row = &rgb[(4 * m + 1) * stride..];
                std::array::from_fn(|x| [row[3 * x], row[3 * x + 1], row[3 * x + 2]])
            })
            .collect(),
    )
}

/// `clamp((i * cy + t) >> 16)`: one channel of one pixel.
#[inline(always)]
fn level(i: i32, cy: i32, t: i32) -> u8 {
    ((i * cy + t) >> 16).clamp(0, 255) as u8
}

/// `cy` and `base` with `level(i, cy, base) == ramp[i]` for every luma `i`, if the ramp
/// has that form: the scaler's luma table, which clamps a straight line.
fn fit_ramp(ramp: &[u8; 256]) -> Option<(i32, i32)> {
    let first = ramp.iter().position(|&v| v > 0)?;
    let last = ramp.iter().rposition(|&v| v < 255)?;
    if last <= first {
        return None;
    }
    let slope = f64::from(ramp[last] - ramp[first]) / (last - first) as f64;
    let estimate = (slope * 65536.0).round() as i64;
    // The base values that fit one step: the bounds each luma's level puts on it.
    let base_for = |cy: i64| -> Option<i64> {
        let (mut lo, mut hi) = (i64::MIN, i64::MAX);
        for (i, &v) in ramp.iter().enumerate() {
            let at = i as i64 * cy;
            let v = i64::from(v);
            if v > 0 {
                lo = lo.max((v << 16) - at);
            }
            if v < 255 {
                hi = hi.min((v << 16) + 65535 - at);
            }
        }
        (lo <= hi).then_some(lo)
    };
    // Outward from the estimate; the slope of a ramp with few steps is coarse.
    (0..2048i64)
        .flat_map(|d| [estimate + d, estimate - d - 1])
        .filter(|&cy| cy > 0 && cy < 1 << 20)
        .find_map(|cy| Some((i32::try_from(cy).ok()?, i32::try_from(base_for(cy)?).ok()?)))
}

impl Yuv420Rgb {
    /// Read the conversion of `fmt` (YUV 4:2:0, limited or full range) off the scaler;
    /// `None` where its output does not have the form described in the module doc.
    pub(crate) fn probe(fmt: ff::format::Pixel) -> Option<Yuv420Rgb> {
        let by_v = probe_rows(fmt, Varied::V)?;
        let by_u = probe_rows(fmt, Varied::U)?;
        let ramp: [u8; 256] = std::array::from_fn(|y| by_v[128][y][0]);
        if ramp[0] != 0 || ramp[255] != 255 || ramp.windows(2).any(|p| p[1] < p[0]) {
            return None;
        }
        let (cy, base) = fit_ramp(&ramp)?;
        // The luma shift `k` with level(y + k) == row[y] for every y: the scaler indexes
        // one luma table at luma plus a chroma-dependent offset. A row clamped throughout
        // would not tell its shift; the scaler's tables have none.
        let shift = |row: [u8; 256]| -> Option<i32> {
            let y0 = row.iter().position(|&v| v > 0 && v < 255)?;
            let guess = ((i64::from(row[y0]) << 16) - i64::from(base)) / i64::from(cy);
            let guess = i32::try_from(guess).ok()? - y0 as i32;
            (guess - 3..=guess + 3).find(|&k| {
                row.iter()
                    .enumerate()
                    .all(|(y, &v)| level(y as i32 + k, cy, base) == v)
            })
        };
        let g_at_128 = shift(std::array::from_fn(|y| by_v[128][y][1]))?;
        let (mut d_r, mut d_b, mut d_gu, mut d_gv) = ([0; 256], [0; 256], [0; 256], [0; 256]);
        for c in 0..256 {
            d_r[c] = shift(std::array::from_fn(|y| by_v[c][y][0]))?;
            d_gv[c] = shift(std::array::from_fn(|y| by_v[c][y][1]))? - g_at_128;
            d_b[c] = shift(std::array::from_fn(|y| by_u[c][y][2]))?;
            d_gu[c] = shift(std::array::from_fn(|y| by_u[c][y][1]))?;
        }
        let lines = [
            fit_line(&d_r)?,
            fit_line(&d_b)?,
            fit_line(&d_gu)?,
            fit_line(&d_gv)?,
        ];
        Some(Yuv420Rgb {
            cy,
            base,
            d_r,
            d_b,
            d_gu,
            d_gv,
            lines,
        })
    }

    /// Whether this conversion gives the scaler's pixels, every one, on a picture of
    /// random planes of `fmt` and size `w` x `h`.
    pub(crate) fn matches_scaler(&self, fmt: ff::format::Pixel, w: u32, h: u32) -> bool {
        if !supported(w, h) {
            return false;
        }
        let f = random_picture(fmt, w, h, u64::from(w) << 32 | u64::from(h));
        let Ok(want) = scaler_rgb(&f) else {
            return false;
        };
        let row = w as usize * 3;
        let mut got = vec![0u8; row * h as usize];
        self.convert(&f, PixelRect::whole(w, h), &mut got, row);
        got == want
    }

    /// Write the pixels of `rect` (inside the frame) of `frame`, a YUV 4:2:0 picture of a
    /// supported size, into `out` at `y * stride + 3 * x`.
    pub(crate) fn convert(
        &self,
        frame: &ff::frame::Video,
        rect: PixelRect,
        out: &mut [u8],
        stride: usize,
    ) {
        let h = frame.height() as usize;
        let (x0, x1) = (rect.x0 as usize, rect.x1 as usize);
        if x1 <= x0 || rect.y1 <= rect.y0 {
            return;
        }
        let (ys, us, vs) = (frame.stride(0), frame.stride(1), frame.stride(2));
        let (yp, up, vp) = (frame.data(0), frame.data(1), frame.data(2));
        let avx2 = simd_available();
        let pairs = x1.div_ceil(2);
        for y in rect.y0 as usize..rect.y1 as usize {
            let (a, b) = chroma_lines(y, h);
            let row = Row {
                luma: &yp[y * ys..y * ys + x1],
                u: [&up[a * us..a * us + pairs], &up[b * us..b * us + pairs]],
                v: [&vp[a * vs..a * vs + pairs], &vp[b * vs..b * vs + pairs]],
            };
            let dst = &mut out[y * stride..y * stride + 3 * x1];
            let mut x = x0;
            // An odd first column, then runs of 16 from an even one.
            if x % 2 == 1 {
                self.pixel(&row, x, dst);
                x += 1;
            }
            if avx2 {
                // SAFETY: AVX2 is present (checked above), `x` is even, and `row`'s slices
                // and `dst` reach column `x1`.
                x = unsafe { avx2::blocks(self, &row, x, x1, dst) };
            }
            while x < x1 {
                self.pixel(&row, x, dst);
                x += 1;
            }
        }
    }

    /// One pixel at column `x` of `row`.
    #[inline(always)]
    fn pixel(&self, row: &Row, x: usize, dst: &mut [u8]) {
        let c = x / 2;
        let mean = |p: [&[u8]; 2]| ((u32::from(p[0][c]) + u32::from(p[1][c]) + 1) >> 1) as usize;
        let (u, v) = (mean(row.u), mean(row.v));
        let y = i32::from(row.luma[x]);
        dst[3 * x] = level(y + self.d_r[v], self.cy, self.base);
        dst[3 * x + 1] = level(y + self.d_gu[u] + self.d_gv[v], self.cy, self.base);
        dst[3 * x + 2] = level(y + self.d_b[u], self.cy, self.base);
    }
}

/// One output row's inputs: its luma and the two chroma lines of each plane it takes the
/// mean of, from column 0 on.
struct Row<'a> {
    luma: &'a [u8],
    u: [&'a [u8]; 2],
    v: [&'a [u8]; 2],
}

/// `(k, off)` with `((c * k) >> 16) + off == d[c]` for every chroma value `c`, if the
/// table has that form (the scaler's offsets step by a fixed fraction of a luma step).
fn fit_line(d: &[i32; 256]) -> Option<(i32, i32)> {
    let off = d[0];
    let estimate = i64::from(d[255] - d[0]) * 65536 / 255;
    (0..4096i64)
        .flat_map(|e| [estimate + e, estimate - e - 1])
        .filter_map(|k| i32::try_from(k).ok())
        .find(|&k| (0..256i32).all(|c| ((c * k) >> 16) + off == d[c as usize]))
        .map(|k| (k, off))
}

/// A `w` x `h` picture of `fmt` whose plane bytes (padding included) come from a xorshift
/// generator started at `seed`.
fn random_picture(fmt: ff::format::Pixel, w: u32, h: u32, seed: u64) -> ff::frame::Video {
    let mut f = ff::frame::Video::new(fmt, w, h);
    let mut s = seed ^ 0x9e37_79b9_7f4a_7c15;
    for plane in 0..3 {
        for b in f.data_mut(plane).iter_mut() {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            *b = (s >> 24) as u8;
        }
    }
    f
}

/// Sizes the direct conversion takes: even, so that every pixel has its chroma sample and
/// the vertical filter has the form [`chroma_lines`] gives, and at least 8 rows (below
/// that the scaler's filter reaches across the whole picture and takes another form).
pub(crate) fn supported(w: u32, h: u32) -> bool {
    w >= 2 && h >= 8 && w.is_multiple_of(2) && h.is_multiple_of(2)
}

/// Whether the vector path runs here; without it the scaler is the faster of the two.
pub(crate) fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Row, Yuv420Rgb};
    use std::arch::x86_64::*;

    /// Shuffles that interleave one 128-bit lane's eight pixels, R and G in the low and high
    /// halves of one register and B in the low half of another, into 24 bytes R G B: the
    /// first 16 bytes and then the last 8. A set top bit writes zero.
    const fn masks(second: bool) -> ([i8; 16], [i8; 16]) {
        let mut rg = [-128i8; 16];
        let mut b = [-128i8; 16];
        let mut k = 0;
        while k < 16 {
            let j = if second { 16 + k } else { k };
            if j < 24 {
                let (p, ch) = ((j / 3) as i8, j % 3);
                match ch {
                    0 => rg[k] = p,
                    1 => rg[k] = 8 + p,
                    _ => b[k] = p,
                }
            }
            k += 1;
        }
        (rg, b)
    }
    const FIRST: ([i8; 16], [i8; 16]) = masks(false);
    const SECOND: ([i8; 16], [i8; 16]) = masks(true);

    /// Pixels `x..` of one row in blocks of 16 while a whole block fits before `x1`; the
    /// first column not written.
    ///
    /// # Safety
    /// AVX2 must be available; `x` is even; `row.luma` reaches `x1`, each chroma slice
    /// `x1 / 2`, and `dst` `3 * x1`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn blocks(
        t: &Yuv420Rgb,
        row: &Row,
        mut x: usize,
        x1: usize,
        dst: &mut [u8],
    ) -> usize {
        while x + 16 <= x1 {
            sixteen(t, row, x, dst);
            x += 16;
        }
        x
    }

    /// Pixels `x..x + 16` (`x` even) of one row, computed as `Yuv420Rgb::pixel` does,
    /// eight lanes at a time.
    ///
    /// # Safety
    /// AVX2 must be available; `x + 16 <= row.luma.len()`, `x / 2 + 8` at most each chroma
    /// slice's length, and `3 * (x + 16) <= dst.len()`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn sixteen(t: &Yuv420Rgb, row: &Row, x: usize, dst: &mut [u8]) {
        let c = x / 2;
        debug_assert!(
            x + 16 <= row.luma.len() && c + 8 <= row.u[1].len() && 3 * (x + 16) <= dst.len()
        );
        let eight = |p: &[u8]| _mm_loadl_epi64(p.as_ptr().add(c) as *const __m128i);
        // The rounded-up mean of the two lines: what `pixel` computes.
        let u = _mm256_cvtepu8_epi32(_mm_avg_epu8(eight(row.u[0]), eight(row.u[1])));
        let v = _mm256_cvtepu8_epi32(_mm_avg_epu8(eight(row.v[0]), eight(row.v[1])));
        let line = |c: __m256i, (k, off): (i32, i32)| {
            _mm256_add_epi32(
                _mm256_srai_epi32::<16>(_mm256_mullo_epi32(c, _mm256_set1_epi32(k))),
                _mm256_set1_epi32(off),
            )
        };
        let [lr, lb, lgu, lgv] = t.lines;
        let cyv = _mm256_set1_epi32(t.cy);
        let base = _mm256_set1_epi32(t.base);
        // Each channel's chroma term, d * cy + base, per chroma sample.
        let term = |d: __m256i| _mm256_add_epi32(_mm256_mullo_epi32(d, cyv), base);
        let tr = term(line(v, lr));
        let tb = term(line(u, lb));
        let tg = term(_mm256_add_epi32(line(u, lgu), line(v, lgv)));
        let lo = _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3);
        let hi = _mm256_setr_epi32(4, 4, 5, 5, 6, 6, 7, 7);
        let luma = |at: usize| {
            let y =
                _mm256_cvtepu8_epi32(_mm_loadl_epi64(row.luma.as_ptr().add(at) as *const __m128i));
            _mm256_mullo_epi32(y, cyv)
        };
        let (y0, y1) = (luma(x), luma(x + 8));
        // One channel of the 16 pixels as 16 words, in pixel order.
        let channel = |t: __m256i| {
            let a =
                _mm256_srai_epi32::<16>(_mm256_add_epi32(y0, _mm256_permutevar8x32_epi32(t, lo)));
            let b =
                _mm256_srai_epi32::<16>(_mm256_add_epi32(y1, _mm256_permutevar8x32_epi32(t, hi)));
            _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packs_epi32(a, b))
        };
        let (r, g, b) = (channel(tr), channel(tg), channel(tb));
        // Saturating to bytes is the clamp to 0..=255. Lane 0 holds pixels 0..8, lane 1 8..16.
        let rg = _mm256_packus_epi16(r, g);
        let bb = _mm256_packus_epi16(b, b);
        let mask = |m: &[i8; 16]| {
            _mm256_broadcastsi128_si256(_mm_loadu_si128(m.as_ptr() as *const __m128i))
        };
        let first = _mm256_or_si256(
            _mm256_shuffle_epi8(rg, mask(&FIRST.0)),
            _mm256_shuffle_epi8(bb, mask(&FIRST.1)),
        );
        let second = _mm256_or_si256(
            _mm256_shuffle_epi8(rg, mask(&SECOND.0)),
            _mm256_shuffle_epi8(bb, mask(&SECOND.1)),
        );
        let o = dst.as_mut_ptr().add(3 * x);
        _mm_storeu_si128(o as *mut __m128i, _mm256_castsi256_si128(first));
        _mm_storel_epi64(o.add(16) as *mut __m128i, _mm256_castsi256_si128(second));
        _mm_storeu_si128(
            o.add(24) as *mut __m128i,
            _mm256_extracti128_si256::<1>(first),
        );
        _mm_storel_epi64(
            o.add(40) as *mut __m128i,
            _mm256_extracti128_si256::<1>(second),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probed_conversion_gives_the_scalers_pixels_at_random_sizes_and_ranges() {
        // Synthetic pictures: random planes, both colour ranges, sizes from the smallest
        // supported up to 720p, widths that leave a tail after the 16-pixel blocks.
        crate::init();
        for fmt in [ff::format::Pixel::YUV420P, ff::format::Pixel::YUVJ420P] {
            let t = Yuv420Rgb::probe(fmt).expect("the scaler's conversion has the probed form");
            for (i, (w, h)) in [
                (2, 8),
                (16, 8),
                (18, 10),
                (34, 12),
                (176, 144),
                (250, 98),
                (1280, 720),
            ]
            .into_iter()
            .enumerate()
            {
                let f = random_picture(fmt, w, h, 77 + i as u64);
                let want = scaler_rgb(&f).unwrap();
                let row = w as usize * 3;
                let mut got = vec![0u8; row * h as usize];
                t.convert(&f, PixelRect::whole(w, h), &mut got, row);
                if let Some(at) = got.iter().zip(&want).position(|(a, b)| a != b) {
                    panic!(
                        "{fmt:?} {w}x{h}: pixel {} row {} channel {} is {} against {}",
                        at / 3 % w as usize,
                        at / row,
                        at % 3,
                        got[at],
                        want[at]
                    );
                }
                assert!(t.matches_scaler(fmt, w, h));
            }
            // Below 8 rows the scaler's filter takes another form: not taken.
            assert!(!t.matches_scaler(fmt, 64, 6));
        }
    }

    #[test]
    fn every_chroma_pair_gives_the_scalers_pixels() {
        // Synthetic: each (U, V) pair of the 65,536 fills a 2x2 block of chroma samples
        // (4x4 pixels) with random luma, so every pair is converted away from the blocks'
        // edges, where the vertical filter mixes lines of neighbouring blocks.
        crate::init();
        let fmt = ff::format::Pixel::YUV420P;
        let (w, h) = (1024u32, 1024u32);
        let t = Yuv420Rgb::probe(fmt).unwrap();
        let mut f = random_picture(fmt, w, h, 5);
        for plane in 1..3 {
            let stride = f.stride(plane);
            let data = f.data_mut(plane);
            for cy in 0..h as usize / 2 {
                for cx in 0..w as usize / 2 {
                    let pair = (cy / 2) * (w as usize / 4) + cx / 2;
                    data[cy * stride + cx] = if plane == 1 { pair % 256 } else { pair / 256 } as u8;
                }
            }
        }
        let want = scaler_rgb(&f).unwrap();
        let row = w as usize * 3;
        let mut got = vec![0u8; row * h as usize];
        t.convert(&f, PixelRect::whole(w, h), &mut got, row);
        let differ = got.iter().zip(&want).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 0, "{differ} values differ");
    }

    #[test]
    fn a_rectangle_gets_the_whole_conversions_pixels_and_nothing_outside_it_changes() {
        crate::init();
        let fmt = ff::format::Pixel::YUV420P;
        let (w, h) = (200u32, 120u32);
        let t = Yuv420Rgb::probe(fmt).unwrap();
        let f = random_picture(fmt, w, h, 9);
        let want = scaler_rgb(&f).unwrap();
        let row = w as usize * 3;
        let mut s = 12345u64;
        let mut next = |n: u32| {
            s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            ((s >> 33) % u64::from(n)) as u32
        };
        for _ in 0..300 {
            let (x0, y0) = (next(w), next(h));
            let rect = PixelRect {
                x0,
                y0,
                x1: x0 + next(w - x0 + 1),
                y1: y0 + next(h - y0 + 1),
            };
            let mut got = vec![7u8; row * h as usize];
            t.convert(&f, rect, &mut got, row);
            for y in 0..h {
                for x in 0..w {
                    let i = (y * w + x) as usize * 3;
                    let inside = x >= rect.x0 && x < rect.x1 && y >= rect.y0 && y < rect.y1;
                    let expect = if inside {
                        &want[i..i + 3]
                    } else {
                        &[7u8, 7, 7][..]
                    };
                    assert_eq!(&got[i..i + 3], expect, "({x}, {y}) of {rect:?}");
                }
            }
        }
    }

    #[test]
    fn a_ramp_that_is_no_clamped_line_is_not_fitted() {
        let line: [u8; 256] =
            std::array::from_fn(|i| ((i as i32 * 76309 - 1_337_600) >> 16).clamp(0, 255) as u8);
        let (cy, base) = fit_ramp(&line).unwrap();
        assert!((0..256).all(|i| level(i, cy, base) == line[i as usize]));
        let mut bent = line;
        bent[100] = bent[100].saturating_add(3);
        assert!(fit_ramp(&bent).is_none());
        assert!(fit_ramp(&[0; 256]).is_none());
    }
}

//! Turning decoded pictures into upright RGB images.

use crate::rect::PixelRect;
use crate::scaler::rgb_scaler;
use crate::yuv420::{self, Yuv420Rgb};
use anyhow::{anyhow, Result};
use ffmpeg_next as ff;

/// A packed RGB24 picture, rows top to bottom, no padding.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbFrame {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height * 3` bytes, R G B per pixel.
    pub data: Vec<u8>,
}

impl RgbFrame {
    /// As an `image` buffer (no copy).
    pub fn into_image(self) -> image::RgbImage {
        let (w, h) = (self.width, self.height);
        // The buffer is exactly w * h * 3 bytes by construction.
        image::RgbImage::from_raw(w, h, self.data).unwrap_or_else(|| image::RgbImage::new(w, h))
    }

    /// The pixel at column `x`, row `y` (inside the picture).
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * self.width + x) * 3) as usize;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Turn clockwise by 0, 90, 180 or 270 degrees (the CLI's `transpose=clock`,
    /// `hflip,vflip` and `transpose=cclock`).
    pub fn rotated(self, clockwise: u32) -> RgbFrame {
        let (w, h) = (self.width as usize, self.height as usize);
        let (ow, oh) = match clockwise {
            90 | 270 => (h, w),
            180 => (w, h),
            _ => return self,
        };
        // Allocated only once a turn is known to be needed: an upright frame (nearly
        // all of them) would otherwise pay for zeroing a picture-sized buffer it drops.
        let src = &self.data;
        let mut out = vec![0u8; src.len()];
        for oy in 0..oh {
            for ox in 0..ow {
                let (sx, sy) = match clockwise {
                    90 => (oy, h - 1 - ox),
                    180 => (w - 1 - ox, h - 1 - oy),
                    _ => (w - 1 - oy, ox),
                };
                let s = (sy * w + sx) * 3;
                let o = (oy * ow + ox) * 3;
                out[o..o + 3].copy_from_slice(&src[s..s + 3]);
            }
        }
        RgbFrame {
            width: ow as u32,
            height: oh as u32,
            data: out,
        }
    }
}

/// Bytes past the last row given to the scaler when it writes straight into a picture's
/// buffer: its SIMD writers may store a few pixels beyond a row's end, and on the last row
/// those must land inside the allocation.
const SCALER_SLACK: usize = 64;

/// At most this many buffers are kept for reuse (the decode pass has about as many
/// pictures in flight: a queue of four and one per worker).
const SPARE_BUFFERS: usize = 8;

/// Rows and columns converted beyond a region's edge and then not counted as valid: the
/// scaler's chroma filter reads the chroma line beyond a row, so the first and last rows of
/// a cut differ from the whole picture's (by a grey level or two); two pixels inside they
/// are the same to the bit.
const REGION_MARGIN: u32 = 2;

/// Region sizes are rounded up to this step, so that one scaler serves a face that moves.
const REGION_STEP: u32 = 32;

/// At most this many region scalers are kept (one per region size in use).
const REGION_SCALERS: usize = 4;

/// Converts decoded pictures to RGB, reusing its scaler while the input format stays the same.
#[derive(Default)]
pub struct RgbConverter {
    /// The direct 4:2:0 conversion for the last input format and size, `None` inside where
    /// it does not give the scaler's pixels there; never tried when `scaler_only`.
    direct: Option<(ff::format::Pixel, u32, u32, Option<Yuv420Rgb>)>,
    scaler_only: bool,
    scaler: Option<(ff::format::Pixel, u32, u32, ff::software::scaling::Context)>,
    out: Option<ff::frame::Video>,
    /// Scalers and output frames for regions, by input format and region size.
    regions: Vec<(
        ff::format::Pixel,
        u32,
        u32,
        ff::software::scaling::Context,
        ff::frame::Video,
    )>,
    /// Buffers of pictures the caller is done with (see [`RgbConverter::recycle`]).
    spare: Vec<Vec<u8>>,
}

impl RgbConverter {
    /// A converter with no scaler yet (made for the first picture's size).
    pub fn new() -> Self {
        Self::default()
    }

    /// A converter that always runs the scaler, never the direct 4:2:0 conversion (which
    /// gives the same pixels): the reference the benchmarks and tests compare with.
    pub fn scaler_only() -> Self {
        RgbConverter {
            scaler_only: true,
            ..Self::default()
        }
    }

    /// The direct conversion for `frame`'s format and size, where it runs and matches the
    /// scaler there (checked once per format and size).
    fn direct_for(&mut self, frame: &ff::frame::Video) -> Option<&Yuv420Rgb> {
        let (fmt, w, h) = (frame.format(), frame.width(), frame.height());
        if self.scaler_only
            || !matches!(
                fmt,
                ff::format::Pixel::YUV420P | ff::format::Pixel::YUVJ420P
            )
            || !yuv420::supported(w, h)
            || !yuv420::simd_available()
        {
            return None;
        }
        let known =
            matches!(&self.direct, Some((f, dw, dh, _)) if *f == fmt && *dw == w && *dh == h);
        if !known {
            let t = Yuv420Rgb::probe(fmt).filter(|t| t.matches_scaler(fmt, w, h));
            self.direct = Some((fmt, w, h, t));
        }
        self.direct.as_ref().and_then(|(_, _, _, t)| t.as_ref())
    }

    /// A buffer of `frame`'s size (a spare one where there is one) with the pixels of
    /// `rect` converted directly; the caller has checked that `direct_for(frame)` holds
    /// the conversion.
    fn direct_into(&mut self, frame: &ff::frame::Video, rect: PixelRect) -> Vec<u8> {
        let row = frame.width() as usize * 3;
        let mut data = self.spare.pop().unwrap_or_default();
        data.resize(row * frame.height() as usize, 0);
        if let Some((_, _, _, Some(direct))) = &self.direct {
            direct.convert(frame, rect, &mut data, row);
        }
        data
    }

    /// Give back the buffer of a picture no longer needed (`RgbImage::into_raw`), for a
    /// later conversion to fill. At 720p a fresh buffer per frame costs more than the
    /// copy into it: the kernel maps and zeroes 2.7 MB of new pages every time.
    pub fn recycle(&mut self, buf: Vec<u8>) {
        if self.spare.len() < SPARE_BUFFERS {
            self.spare.push(buf);
        }
    }

    /// Convert `frame` to upright RGB, applying `rotation` (clockwise degrees).
    pub fn convert(&mut self, frame: &ff::frame::Video, rotation: u32) -> Result<RgbFrame> {
        self.convert_to(frame, rotation, frame.width(), frame.height())
    }

    /// Convert only the part of `frame` around `want` (upright pixels), as fast as the
    /// region is small. The picture has the frame's size; the returned rectangle, which
    /// holds `want` (clipped to the picture), has the same pixels as [`convert`] gives
    /// there, and the pixels outside it are unspecified. The direct 4:2:0 conversion
    /// returns `want` itself; the scaler converts a cut a little larger, or the whole
    /// picture when the region is near it. Pictures that are turned, or not YUV 4:2:0, are
    /// converted whole.
    ///
    /// [`convert`]: RgbConverter::convert
    pub fn convert_region(
        &mut self,
        frame: &ff::frame::Video,
        rotation: u32,
        want: PixelRect,
    ) -> Result<(RgbFrame, PixelRect)> {
        let (fmt, w, h) = (frame.format(), frame.width(), frame.height());
        let whole = |conv: &mut Self| -> Result<(RgbFrame, PixelRect)> {
            let f = conv.convert(frame, rotation)?;
            let all = PixelRect::whole(f.width, f.height);
            Ok((f, all))
        };
        let yuv420 = matches!(
            fmt,
            ff::format::Pixel::YUV420P | ff::format::Pixel::YUVJ420P
        );
        if !rotation.is_multiple_of(360) || !yuv420 || w % 2 != 0 || h % 2 != 0 {
            return whole(self);
        }
        if self.direct_for(frame).is_some() {
            // The direct conversion computes any pixel as the whole picture's: no margin.
            let valid = want.clipped(w, h);
            let data = self.direct_into(frame, valid);
            let f = RgbFrame {
                width: w,
                height: h,
                data,
            };
            return Ok((f, valid));
        }
        // The cut: the region with its margin, to even coordinates (a chroma sample covers
        // two pixels each way, so the chroma planes are cut at the same place), its size
        // rounded up to the step.
        let span = |lo: u32, hi: u32, size: u32| -> (u32, u32) {
            let lo = lo.min(size).saturating_sub(REGION_MARGIN) & !1;
            let hi = hi.min(size).saturating_add(REGION_MARGIN).min(size);
            let len = (hi.saturating_sub(lo))
                .next_multiple_of(REGION_STEP)
                .min(size);
            // Grown past the far edge: moved back, still even (size is even).
            let lo = lo.min(size - len) & !1;
            (lo, len)
        };
        let (x0, rw) = span(want.x0, want.x1, w);
        let (y0, rh) = span(want.y0, want.y1, h);
        if rw == 0 || rh == 0 || u64::from(rw) * u64::from(rh) * 4 > u64::from(w) * u64::from(h) * 3
        {
            return whole(self);
        }
        let at = match self
            .regions
            .iter()
            .position(|(f, sw, sh, _, _)| *f == fmt && *sw == rw && *sh == rh)
        {
            Some(i) => i,
            None => {
                let ctx = rgb_scaler(fmt, (rw, rh), (rw, rh))?;
                if self.regions.len() == REGION_SCALERS {
                    self.regions.remove(0);
                }
                let out = ff::frame::Video::new(ff::format::Pixel::RGB24, rw, rh);
                self.regions.push((fmt, rw, rh, ctx, out));
                self.regions.len() - 1
            }
        };
        let (_, _, _, ctx, out) = &mut self.regions[at];
        // SAFETY: the frame is YUV 4:2:0 of size w x h (both even); the cut starts at even
        // (x0, y0) with x0 + rw <= w and y0 + rh <= h, so the offset plane pointers and the
        // frame's strides describe an rw x rh picture inside its planes (chroma at half
        // the offsets). The output is the region frame made for this scaler's size.
        let done = unsafe {
            let f = &*frame.as_ptr();
            let src = [
                f.data[0].add(y0 as usize * f.linesize[0] as usize + x0 as usize) as *const u8,
                f.data[1].add((y0 / 2) as usize * f.linesize[1] as usize + (x0 / 2) as usize)
                    as *const u8,
                f.data[2].add((y0 / 2) as usize * f.linesize[2] as usize + (x0 / 2) as usize)
                    as *const u8,
                std::ptr::null(),
            ];
            let o = &*out.as_ptr();
            ff::ffi::sws_scale(
                ctx.as_mut_ptr(),
                src.as_ptr(),
                f.linesize.as_ptr(),
                0,
                rh as std::ffi::c_int,
                o.data.as_ptr(),
                o.linesize.as_ptr(),
            )
        };
        if done != rh as std::ffi::c_int {
            return Err(anyhow!(
                "RGB conversion failed: the scaler wrote {done} of {rh} rows"
            ));
        }
        // The scaler wrote into a frame of its own, with aligned rows as in the whole
        // conversion; the rows are then copied into place in a picture of the frame's size.
        let row = w as usize * 3;
        let len = row * h as usize;
        let mut data = self.spare.pop().unwrap_or_default();
        data.resize(len, 0);
        let stride = out.stride(0);
        let plane = out.data(0);
        let cut = rw as usize * 3;
        for y in 0..rh as usize {
            let to = (y0 as usize + y) * row + x0 as usize * 3;
            data[to..to + cut].copy_from_slice(&plane[y * stride..y * stride + cut]);
        }
        // The margin is not valid where the cut is inside the picture.
        let inner = |lo: u32, len: u32, size: u32| {
            let a = if lo == 0 { 0 } else { lo + REGION_MARGIN };
            let b = if lo + len == size {
                size
            } else {
                lo + len - REGION_MARGIN
            };
            (a, b)
        };
        let (vx0, vx1) = inner(x0, rw, w);
        let (vy0, vy1) = inner(y0, rh, h);
        Ok((
            RgbFrame {
                width: w,
                height: h,
                data,
            },
            PixelRect {
                x0: vx0,
                y0: vy0,
                x1: vx1,
                y1: vy1,
            },
        ))
    }

    /// The same, scaled to fit inside `px` (upright pixels), keeping its
    /// shape; the scale is returned with it. Scaling inside the conversion
    /// costs about what converting alone does, far less than scaling after.
    pub fn convert_fit(
        &mut self,
        frame: &ff::frame::Video,
        rotation: u32,
        px: (u32, u32),
    ) -> Result<(RgbFrame, f32)> {
        let turned = rotation % 180 == 90;
        let (w, h) = if turned {
            (frame.height(), frame.width())
        } else {
            (frame.width(), frame.height())
        };
        let s = (px.0 as f64 / w.max(1) as f64)
            .min(px.1 as f64 / h.max(1) as f64)
            .min(1.0);
        let (nw, nh) = (
            ((w as f64 * s).round() as u32).max(1),
            ((h as f64 * s).round() as u32).max(1),
        );
        let (cw, ch) = if turned { (nh, nw) } else { (nw, nh) };
        let out = self.convert_to(frame, rotation, cw, ch)?;
        Ok((out, nw as f32 / w.max(1) as f32))
    }

    fn convert_to(
        &mut self,
        frame: &ff::frame::Video,
        rotation: u32,
        ow: u32,
        oh: u32,
    ) -> Result<RgbFrame> {
        let (fmt, w, h) = (frame.format(), frame.width(), frame.height());
        if (ow, oh) == (w, h) && self.direct_for(frame).is_some() {
            let data = self.direct_into(frame, PixelRect::whole(w, h));
            return Ok(RgbFrame {
                width: w,
                height: h,
                data,
            }
            .rotated(rotation));
        }
        let stale = !matches!(&self.scaler, Some((f, sw, sh, _))
            if *f == fmt && *sw == w && *sh == h)
            || !matches!(&self.out, Some(o) if o.width() == ow && o.height() == oh);
        if stale {
            let ctx = rgb_scaler(fmt, (w, h), (ow, oh))?;
            self.scaler = Some((fmt, w, h, ctx));
            self.out = Some(ff::frame::Video::new(ff::format::Pixel::RGB24, ow, oh));
        }
        let (Some((_, _, _, ctx)), Some(out)) = (self.scaler.as_mut(), self.out.as_mut()) else {
            return Err(anyhow!("internal: scaler missing"));
        };
        let row = ow as usize * 3;
        let len = row * oh as usize;
        let mut data = self.spare.pop().unwrap_or_default();
        if row.is_multiple_of(16) {
            // Rows whose length keeps every row start 16-byte aligned: the scaler writes
            // straight into the picture's buffer (the same pixels as through a frame,
            // without copying 2.7 MB a frame at 720p). A recycled buffer already holds
            // `len` bytes, so only the slack is written here.
            data.resize(len + SCALER_SLACK, 0);
            scale_into(ctx, frame, &mut data, row, oh)?;
            data.truncate(len);
        } else {
            ctx.run(frame, out)
                .map_err(|e| anyhow!("RGB conversion failed: {e}"))?;
            let stride = out.stride(0);
            let plane = out.data(0);
            data.clear();
            data.reserve(len);
            for y in 0..oh as usize {
                data.extend_from_slice(&plane[y * stride..y * stride + row]);
            }
        }
        Ok(RgbFrame {
            width: ow,
            height: oh,
            data,
        }
        .rotated(rotation))
    }
}

/// A decoded picture turned to RGB when, and as far as, it is asked for: a followed face
/// needs only the part of the frame around it. The buffer goes back to the converter
/// when this is dropped.
pub struct LazyRgb<'a> {
    conv: &'a mut RgbConverter,
    frame: &'a ff::frame::Video,
    rotation: u32,
    img: Option<(image::RgbImage, PixelRect)>,
}

impl<'a> LazyRgb<'a> {
    /// `frame`, to be turned by `rotation` (clockwise degrees), converted by `conv`.
    pub fn new(conv: &'a mut RgbConverter, frame: &'a ff::frame::Video, rotation: u32) -> Self {
        LazyRgb {
            conv,
            frame,
            rotation,
            img: None,
        }
    }

    /// The whole upright picture.
    pub fn whole(&mut self) -> Result<&image::RgbImage> {
        if !self.is_whole() {
            self.give_back();
            let f = self.conv.convert(self.frame, self.rotation)?;
            let all = PixelRect::whole(f.width, f.height);
            self.img = Some((f.into_image(), all));
        }
        match &self.img {
            Some((i, _)) => Ok(i),
            None => Err(anyhow!("internal: no picture after converting")),
        }
    }

    /// A picture of the frame's size whose pixels are the frame's inside the returned
    /// rectangle, which holds `want` clipped to the picture (see
    /// [`RgbConverter::convert_region`]).
    pub fn part(&mut self, want: PixelRect) -> Result<(&image::RgbImage, PixelRect)> {
        let have =
            matches!(&self.img, Some((i, v)) if v.contains(&want.clipped(i.width(), i.height())));
        if !have {
            self.give_back();
            let (f, v) = self.conv.convert_region(self.frame, self.rotation, want)?;
            self.img = Some((f.into_image(), v));
        }
        match &self.img {
            Some((i, v)) => Ok((i, *v)),
            None => Err(anyhow!("internal: no picture after converting")),
        }
    }

    /// The upright picture's width and height.
    pub fn dims(&self) -> (u32, u32) {
        let (w, h) = (self.frame.width(), self.frame.height());
        if self.rotation % 180 == 90 {
            (h, w)
        } else {
            (w, h)
        }
    }

    /// Whether the picture made last is the whole one.
    pub fn is_whole(&self) -> bool {
        matches!(&self.img, Some((i, v)) if *v == PixelRect::whole(i.width(), i.height()))
    }

    fn give_back(&mut self) {
        if let Some((img, _)) = self.img.take() {
            self.conv.recycle(img.into_raw());
        }
    }
}

impl Drop for LazyRgb<'_> {
    fn drop(&mut self) {
        self.give_back();
    }
}

/// A second reference to a decoded picture (no pixels are copied), for another thread
/// to convert while the decoder goes on to the next one.
pub fn share_frame(frame: &ff::frame::Video) -> Result<ff::frame::Video> {
    let mut out = ff::frame::Video::empty();
    // SAFETY: both frames are valid; av_frame_ref makes `out` share `frame`'s buffers
    // (taking references on them, or copying when they are not reference-counted) and
    // copies its properties. `out` owns what it got and frees it when dropped.
    let r = unsafe { ff::ffi::av_frame_ref(out.as_mut_ptr(), frame.as_ptr()) };
    if r < 0 {
        return Err(anyhow!(
            "cannot hand a decoded picture to a worker: {}",
            ff::Error::from(r)
        ));
    }
    Ok(out)
}

/// Run the scaler on `frame` with `buf` as the single RGB24 plane, rows `row` bytes apart.
/// The scaler's input format and size were checked against `frame` by the caller.
fn scale_into(
    ctx: &mut ff::software::scaling::Context,
    frame: &ff::frame::Video,
    buf: &mut [u8],
    row: usize,
    rows: u32,
) -> Result<()> {
    let needed = row * rows as usize + SCALER_SLACK;
    if buf.len() < needed {
        return Err(anyhow!(
            "internal: RGB buffer of {} bytes for {needed}",
            buf.len()
        ));
    }
    let stride = std::ffi::c_int::try_from(row)
        .map_err(|_| anyhow!("a picture row of {row} bytes is too long to convert"))?;
    let dst = [
        buf.as_mut_ptr(),
        std::ptr::null_mut(),
        std::ptr::null_mut(),
        std::ptr::null_mut(),
    ];
    let dst_stride = [stride, 0, 0, 0];
    // SAFETY: the input planes and strides are those of a decoded frame of the format
    // and size the context was made for; the output is one packed RGB24 plane of
    // `rows` rows of `row` bytes inside `buf`, with slack after the last row, and `buf`
    // is not touched by anything else during the call.
    let done = unsafe {
        ff::ffi::sws_scale(
            ctx.as_mut_ptr(),
            (*frame.as_ptr()).data.as_ptr() as *const *const _,
            (*frame.as_ptr()).linesize.as_ptr(),
            0,
            frame.height() as std::ffi::c_int,
            dst.as_ptr(),
            dst_stride.as_ptr(),
        )
    };
    if done != rows as std::ffi::c_int {
        return Err(anyhow!(
            "RGB conversion failed: the scaler wrote {done} of {rows} rows"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::RgbFrame;

    fn grid() -> RgbFrame {
        // 3 wide, 2 high; each pixel's red channel is its index.
        RgbFrame {
            width: 3,
            height: 2,
            data: (0..6u8).flat_map(|i| [i, 0, 0]).collect(),
        }
    }

    #[test]
    fn a_lazy_picture_has_the_upright_size_it_converts_to() {
        use super::{ff, LazyRgb, RgbConverter};
        crate::init();
        let mut frame = ff::frame::Video::new(ff::format::Pixel::YUV420P, 64, 32);
        for p in 0..3 {
            frame.data_mut(p).fill(128);
        }
        let mut conv = RgbConverter::new();
        for rotation in [0, 90, 180, 270] {
            let mut pic = LazyRgb::new(&mut conv, &frame, rotation);
            let dims = pic.dims();
            let img = pic.whole().unwrap();
            assert_eq!(dims, (img.width(), img.height()), "rotation {rotation}");
        }
    }

    #[test]
    fn clockwise_quarter_turn() {
        let r = grid().rotated(90);
        assert_eq!((r.width, r.height), (2, 3));
        // Top row after a clockwise turn is the left column read bottom-up.
        assert_eq!(r.pixel(0, 0)[0], 3);
        assert_eq!(r.pixel(1, 0)[0], 0);
        assert_eq!(r.pixel(0, 2)[0], 5);
    }

    #[test]
    fn half_turn_and_counter_clockwise() {
        let r = grid().rotated(180);
        assert_eq!(r.pixel(0, 0)[0], 5);
        let r = grid().rotated(270);
        assert_eq!((r.width, r.height), (2, 3));
        assert_eq!(r.pixel(0, 0)[0], 2);
        assert_eq!(r.pixel(1, 2)[0], 3);
    }
}

#[cfg(test)]
mod scaler_tests {
    use super::*;

    /// A YUV 4:2:0 picture with a different pattern in each plane.
    fn yuv(w: u32, h: u32) -> ff::frame::Video {
        let mut f = ff::frame::Video::new(ff::format::Pixel::YUV420P, w, h);
        for plane in 0..3 {
            let stride = f.stride(plane);
            let (pw, ph) = if plane == 0 {
                (w as usize, h as usize)
            } else {
                (w.div_ceil(2) as usize, h.div_ceil(2) as usize)
            };
            let data = f.data_mut(plane);
            for y in 0..ph {
                for x in 0..pw {
                    data[y * stride + x] = ((x * (7 + plane) + y * 13 + 40 * plane) % 256) as u8;
                }
            }
        }
        f
    }

    /// What the scaler gives through an RGB frame of its own, row by row.
    fn through_a_frame(f: &ff::frame::Video) -> Vec<u8> {
        crate::scaler::scaler_rgb(f).unwrap()
    }

    #[test]
    fn a_shared_frame_outlives_the_original_with_the_same_pixels() {
        let f = yuv(48, 20);
        let want = through_a_frame(&f);
        let shared = share_frame(&f).unwrap();
        drop(f);
        assert!(through_a_frame(&shared) == want);
    }

    #[test]
    fn a_region_has_the_whole_pictures_pixels_inside_its_valid_rectangle() {
        // Random regions, at the edges and inside, of a 4:2:0 picture; the rectangle said
        // to be valid covers the region asked for and matches the whole conversion there.
        let (w, h) = (320u32, 240u32);
        let f = yuv(w, h);
        let want_all = through_a_frame(&f);
        // The direct conversion (where this machine runs it) and the scaler's cut.
        for mut conv in [RgbConverter::new(), RgbConverter::scaler_only()] {
            let mut seed = 0x853c_49e6_u64;
            let mut next = |n: u32| {
                seed = seed
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1_442_695_040_888_963_407);
                ((seed >> 33) % u64::from(n)) as u32
            };
            let mut cut = 0;
            for _ in 0..200 {
                let (x0, y0) = (next(w), next(h));
                let want = PixelRect {
                    x0,
                    y0,
                    x1: (x0 + 1 + next(w / 2)).min(w),
                    y1: (y0 + 1 + next(h / 2)).min(h),
                };
                let (got, valid) = conv.convert_region(&f, 0, want).unwrap();
                assert_eq!((got.width, got.height), (w, h));
                assert!(valid.contains(&want), "{valid:?} does not hold {want:?}");
                assert!(PixelRect::whole(w, h).contains(&valid));
                cut += usize::from(valid != PixelRect::whole(w, h));
                for y in valid.y0..valid.y1 {
                    let (a, b) = (
                        (y * w + valid.x0) as usize * 3,
                        (y * w + valid.x1) as usize * 3,
                    );
                    assert!(
                        got.data[a..b] == want_all[a..b],
                        "row {y} of {valid:?} differs"
                    );
                }
                conv.recycle(got.data);
            }
            assert!(cut > 100, "only {cut} of 200 regions were cut");
        }
        let mut conv = RgbConverter::new();
        // A turned picture is converted whole.
        let want = PixelRect {
            x0: 10,
            y0: 10,
            x1: 50,
            y1: 50,
        };
        let (got, valid) = conv.convert_region(&f, 90, want).unwrap();
        assert_eq!((valid, got.width), (PixelRect::whole(h, w), h));
    }

    #[test]
    fn conversion_into_reused_buffers_equals_conversion_through_a_frame() {
        // 48 wide: rows of 144 bytes, written in place; 50 wide: 150 bytes, copied.
        for (w, h) in [(48, 20), (50, 21), (1280, 720)] {
            let f = yuv(w, h);
            let want = through_a_frame(&f);
            for mut conv in [RgbConverter::new(), RgbConverter::scaler_only()] {
                for _ in 0..3 {
                    let got = conv.convert(&f, 0).unwrap();
                    assert_eq!((got.width, got.height), (w, h));
                    assert!(got.data == want, "{w}x{h}: pixels differ");
                    // The next conversion gets a buffer of another size: resized, not misread.
                    conv.recycle(got.data);
                    conv.recycle(vec![7u8; 10]);
                }
            }
        }
    }
}

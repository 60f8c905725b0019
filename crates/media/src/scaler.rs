//! The FFmpeg scaler set up as every RGB conversion here uses it.

use anyhow::{anyhow, Result};
use ffmpeg_next as ff;

/// The scaler from `fmt` pictures of size `from` to RGB24 of size `to`. The whole picture,
/// its regions and the direct 4:2:0 conversion's probes and checks share it, so that all of
/// them give the pixels of the one conversion.
pub(crate) fn rgb_scaler(
    fmt: ff::format::Pixel,
    from: (u32, u32),
    to: (u32, u32),
) -> Result<ff::software::scaling::Context> {
    // Area averaging when shrinking: every source pixel counts, no aliasing.
    let flags = if from == to {
        ff::software::scaling::Flags::BILINEAR | ff::software::scaling::Flags::ACCURATE_RND
    } else {
        ff::software::scaling::Flags::AREA
    };
    ff::software::scaling::Context::get(
        fmt,
        from.0,
        from.1,
        ff::format::Pixel::RGB24,
        to.0,
        to.1,
        flags,
    )
    .map_err(|e| anyhow!("cannot convert {fmt:?} pictures to RGB: {e}"))
}

/// `frame` converted by the scaler at its own size, through an RGB frame of its own: packed
/// RGB24 rows, no padding. The reference the direct conversion is checked against.
pub(crate) fn scaler_rgb(frame: &ff::frame::Video) -> Result<Vec<u8>> {
    let (w, h) = (frame.width(), frame.height());
    let mut ctx = rgb_scaler(frame.format(), (w, h), (w, h))?;
    let mut out = ff::frame::Video::new(ff::format::Pixel::RGB24, w, h);
    ctx.run(frame, &mut out)
        .map_err(|e| anyhow!("RGB conversion failed: {e}"))?;
    let row = w as usize * 3;
    let (stride, plane) = (out.stride(0), out.data(0));
    Ok((0..h as usize)
        .flat_map(|y| &plane[y * stride..y * stride + row])
        .copied()
        .collect())
}

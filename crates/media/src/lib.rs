//! Media stage: probing video files and decoding them to exactly 30 fps.
//!
//! Nothing here knows about the catalog; it reads files and yields frames.

#![warn(missing_docs)]

mod decoder;
pub mod fps;
mod probe;
mod rect;
mod rgb;
mod scaler;
mod seek;
mod yuv420;

pub use decoder::{DecodeStats, Decoded, Fps30Decoder, Window};
pub use fps::{Frame30, Rational};
pub use probe::{probe, Probe};
pub use rect::PixelRect;
pub use rgb::{share_frame, LazyRgb, RgbConverter, RgbFrame};
pub use seek::PtsReader;

/// A decoded picture as FFmpeg holds it (what [`share_frame`] hands to another thread).
pub use ffmpeg_next::frame::Video as VideoFrame;

use std::sync::Once;

/// Initialise FFmpeg once per process and keep its own logging quiet:
/// failures reach the user as this crate's errors, which name the file.
pub fn init() {
    static INIT: Once = Once::new();
    INIT.call_once(|| {
        // `init` only registers codecs on old FFmpeg versions; it cannot fail on 5.x.
        let _ = ffmpeg_next::init();
        ffmpeg_next::util::log::set_level(ffmpeg_next::util::log::Level::Fatal);
    });
}

/// Version string of the linked libavcodec, for `doctor` and the manifest.
pub fn ffmpeg_version() -> String {
    let v = ffmpeg_next::codec::version();
    format!("libavcodec {}.{}.{}", v >> 16, (v >> 8) & 0xff, v & 0xff)
}

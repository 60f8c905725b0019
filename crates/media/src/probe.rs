//! What a video file holds, read by FFmpeg: codec, size, rotation, rates,
//! duration, and whether its frame timing is variable.

use anyhow::{anyhow, bail, Context, Result};
use ffmpeg_next as ff;
use serde::{Deserialize, Serialize};
use std::path::Path;

use super::fps::Rational;

/// What FFmpeg says about a file's video stream, read without decoding it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Probe {
    /// Container format, as FFmpeg names it (`mov,mp4,m4a,3gp,3g2,mj2`, `matroska,webm`).
    pub container: String,
    /// Video codec, as FFmpeg names it (`h264`).
    pub codec: String,
    /// Coded size, before rotation.
    pub width: u32,
    /// Coded height, before rotation.
    pub height: u32,
    /// Clockwise rotation the display matrix asks for: 0, 90, 180 or 270.
    pub rotation: u32,
    /// Seconds from the first to the end of the last video frame.
    pub duration_s: f64,
    /// The stream's average frame rate (`avg_frame_rate`).
    pub avg_fps: Rational,
    /// FFmpeg's guess of the base rate (`r_frame_rate`).
    pub real_fps: Rational,
    /// Frame durations differ by more than timestamp rounding.
    pub vfr: bool,
    /// Video packets read from the file.
    pub frames: u64,
    /// The stream's time base.
    pub time_base: Rational,
}

impl Probe {
    /// Size of the picture as displayed, after rotation.
    pub fn display_size(&self) -> (u32, u32) {
        if self.rotation % 180 == 90 {
            (self.height, self.width)
        } else {
            (self.width, self.height)
        }
    }
}

pub(crate) fn rational(r: ff::Rational) -> Rational {
    Rational::new(r.numerator() as i64, r.denominator() as i64)
}

/// Clockwise rotation in degrees (0, 90, 180, 270) from a stream's display matrix,
/// rounded the way the `ffmpeg` CLI rounds it before it inserts its transpose filters.
pub(crate) fn stream_rotation(stream: &ff::format::stream::Stream) -> u32 {
    for sd in stream.side_data() {
        if sd.kind() == ff::codec::packet::side_data::Type::DisplayMatrix && sd.data().len() >= 36 {
            // SAFETY: the side data is a 3x3 matrix of i32 (36 bytes), checked above;
            // av_display_rotation_get only reads it.
            let deg = unsafe { ff::ffi::av_display_rotation_get(sd.data().as_ptr() as *const i32) };
            if deg.is_nan() {
                return 0;
            }
            let theta = -deg.round();
            let theta = theta - 360.0 * (theta / 360.0 + 0.9 / 360.0).floor();
            return (((theta / 90.0).round() as i64 * 90).rem_euclid(360)) as u32;
        }
    }
    0
}

/// Probe a file: open it, read every video packet's timing (demuxing only,
/// no decoding, so it is fast), and decode the first frame to prove the codec works.
pub fn probe(path: &Path) -> Result<Probe> {
    super::init();
    let meta = std::fs::metadata(path).with_context(|| "cannot read the file".to_string())?;
    if !meta.is_file() {
        bail!("not a regular file");
    }
    if meta.len() == 0 {
        bail!("the file is empty (0 bytes)");
    }
    let mut input =
        ff::format::input(path).map_err(|e| anyhow!("FFmpeg cannot open it as media: {e}"))?;
    let container = input.format().name().to_string();
    let stream = input
        .streams()
        .best(ff::media::Type::Video)
        .ok_or_else(|| anyhow!("it has no video stream"))?;
    let index = stream.index();
    let tb = rational(stream.time_base());
    let avg_fps = rational(stream.avg_frame_rate());
    let real_fps = rational(stream.rate());
    let rotation = stream_rotation(&stream);
    let header_frames = stream.frames().max(0) as u64;
    let params = stream.parameters();
    let codec_ctx = ff::codec::context::Context::from_parameters(params.clone())
        .map_err(|e| anyhow!("unsupported codec parameters: {e}"))?;
    let mut decoder = codec_ctx
        .decoder()
        .video()
        .map_err(|e| anyhow!("no decoder for this video codec: {e}"))?;
    let codec = decoder
        .codec()
        .map(|c| c.name().to_string())
        .unwrap_or_else(|| format!("{:?}", params.id()).to_lowercase());
    let (width, height) = (decoder.width(), decoder.height());
    if width == 0 || height == 0 {
        bail!("the video stream has no picture size");
    }

    let mut pts = Vec::new();
    let mut last_duration = 0i64;
    let mut first_frame = false;
    let mut frame = ff::frame::Video::empty();
    loop {
        // A fresh packet per read: a reused one would leak the previous buffer.
        let mut packet = ff::Packet::empty();
        match packet.read(&mut input) {
            Ok(()) => {}
            Err(ff::Error::Eof) => break,
            Err(e) => bail!(
                "the file is damaged: read failed after {} video packets: {e}",
                pts.len()
            ),
        }
        if packet.stream() != index {
            continue;
        }
        if let Some(p) = packet.pts().or(packet.dts()) {
            pts.push(p);
        }
        last_duration = packet.duration();
        if !first_frame {
            // Errors on single packets are normal at a stream start; only the
            // absence of any picture is fatal, and that is checked below.
            if decoder.send_packet(&packet).is_ok() && decoder.receive_frame(&mut frame).is_ok() {
                first_frame = true;
            }
        }
    }
    if !first_frame {
        let _ = decoder.send_eof();
        first_frame = decoder.receive_frame(&mut frame).is_ok();
    }
    if pts.is_empty() {
        bail!("it has a video stream but no video frames");
    }
    if !first_frame {
        bail!("no frame of it could be decoded: the video data is corrupt");
    }
    if header_frames > 0 && (pts.len() as u64) < header_frames {
        bail!(
            "the file is truncated: its header lists {header_frames} frames, only {} are present",
            pts.len()
        );
    }
    pts.sort_unstable();
    let deltas: Vec<i64> = pts.windows(2).map(|w| w[1] - w[0]).collect();
    let vfr = is_variable(&deltas);
    let fallback = if last_duration > 0 {
        last_duration
    } else {
        deltas.last().copied().unwrap_or(0)
    };
    let span = pts[pts.len() - 1] - pts[0] + fallback;
    let duration_s = span as f64 * tb.as_f64();
    Ok(Probe {
        container,
        codec,
        width,
        height,
        rotation,
        duration_s,
        avg_fps,
        real_fps,
        vfr,
        frames: pts.len() as u64,
        time_base: tb,
    })
}

/// Frame timing is variable when some frame's duration differs from the
/// typical one by more than rounding (one tick, or 1 %, whichever is larger).
fn is_variable(deltas: &[i64]) -> bool {
    if deltas.len() < 2 {
        return false;
    }
    let mut sorted = deltas.to_vec();
    sorted.sort_unstable();
    let median = sorted[sorted.len() / 2];
    let tol = (median / 100).max(1);
    deltas.iter().any(|d| (d - median).abs() > tol)
}

#[cfg(test)]
mod tests {
    use super::is_variable;

    #[test]
    fn constant_deltas_with_rounding_jitter_are_cfr() {
        assert!(!is_variable(&[1001, 1001, 1002, 1001, 1000]));
        assert!(!is_variable(&[512; 30]));
    }

    #[test]
    fn mixed_deltas_are_vfr() {
        assert!(is_variable(&[512, 512, 1024, 512, 256]));
    }
}

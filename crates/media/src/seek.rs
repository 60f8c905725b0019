//! Random access to source pictures by presentation timestamp, for the player.
//!
//! The catalog stores, for every 30 fps frame, the pts of the source picture
//! it shows (`Decoded::src_pts`, with the container start offset applied). The
//! player turns a frame index into that pts and asks for it here: a jump seeks
//! to the keyframe at or before it and decodes forward; a step to a later
//! picture nearby decodes forward without seeking, so playback costs one
//! decode per source picture.

use anyhow::{anyhow, bail, Result};
use ffmpeg_next as ff;
use std::path::Path;

use super::decoder::{open_video, OpenedVideo};
use super::fps::{rescale_near, Rational, MICROS_TB};
use super::rgb::RgbConverter;

/// How far ahead (seconds) decoding on is cheaper than seeking: keyframes
/// are usually 1 to 10 s apart, so a short hop forward never seeks.
const FORWARD_WINDOW_S: f64 = 2.0;

/// Frames of a file by their stored source pts, for the TUI's player:
/// decodes on for short hops forward, seeks to the keyframe before for the rest.
pub struct PtsReader {
    input: ff::format::context::Input,
    stream_index: usize,
    decoder: ff::decoder::Video,
    tb: Rational,
    ts_offset: i64,
    rotation: u32,
    frame: ff::frame::Video,
    /// Offset pts of the picture in `frame`, if it holds one.
    current: Option<i64>,
    eof: bool,
    converter: RgbConverter,
    /// Pictures before this offset pts are not wanted: the decoder may drop
    /// the ones no other picture refers to (see [`PtsReader::decode_until`]).
    unwanted_before: i64,
    /// Seeks done so far (for the benchmark and tests).
    pub seeks: u64,
}

impl PtsReader {
    /// Open `path`; errors name the file.
    pub fn open(path: &Path) -> Result<PtsReader> {
        let OpenedVideo {
            input,
            stream_index,
            decoder,
            tb,
            rotation,
            ts_offset,
            ..
        } = open_video(path)?;
        Ok(PtsReader {
            input,
            stream_index,
            decoder,
            tb,
            ts_offset,
            rotation,
            frame: ff::frame::Video::empty(),
            current: None,
            eof: false,
            converter: RgbConverter::new(),
            unwanted_before: i64::MIN,
            seeks: 0,
        })
    }

    /// The upright RGB picture whose offset pts is `pts`.
    pub fn picture(&mut self, pts: i64) -> Result<image::RgbImage> {
        self.decode_until(pts, pts, &mut |_, _| Ok(()))?;
        Ok(self
            .converter
            .convert(&self.frame, self.rotation)?
            .into_image())
    }

    /// Clockwise degrees the pictures are turned for display.
    pub fn rotation(&self) -> u32 {
        self.rotation
    }

    /// Decode up to the picture at `pts`, handing `visit` every picture on
    /// the way from `wanted_from` (a caller may keep the ones before `pts`: a
    /// step back is then free). Before `wanted_from` the decoder drops the
    /// pictures no other picture refers to (non-reference B-frames): after a
    /// seek to a keyframe seconds back they cost time and show nothing, and
    /// every picture that is shown decodes exactly as without the skip. Ends
    /// with that picture in hand; an error if the stream has no picture at
    /// exactly `pts`.
    pub fn decode_until(
        &mut self,
        pts: i64,
        wanted_from: i64,
        visit: &mut dyn FnMut(i64, &ff::frame::Video) -> Result<()>,
    ) -> Result<()> {
        self.unwanted_before = wanted_from.min(pts);
        let res = self.decode_to(pts, visit);
        self.unwanted_before = i64::MIN;
        self.decoder.skip_frame(ff::Discard::Default);
        res
    }

    fn decode_to(
        &mut self,
        pts: i64,
        visit: &mut dyn FnMut(i64, &ff::frame::Video) -> Result<()>,
    ) -> Result<()> {
        let ahead = (pts - self.current.unwrap_or(i64::MIN / 2)) as f64 * self.tb.as_f64();
        let reusable = self.current.is_some() && (0.0..=FORWARD_WINDOW_S).contains(&ahead);
        if !reusable {
            self.seek(pts)?;
        }
        if self.current == Some(pts) {
            return visit(pts, &self.frame);
        }
        loop {
            match self.next_picture()? {
                Some(p) if p > pts => {
                    // Overshot: `pts` is not a picture of this stream (the
                    // catalog was made from another file than this one).
                    bail!("no picture at pts {pts} (the next one is at {p})");
                }
                Some(p) => {
                    if p >= self.unwanted_before {
                        visit(p, &self.frame)?;
                    }
                    if p == pts {
                        return Ok(());
                    }
                }
                None => bail!("the file ends before pts {pts}"),
            }
        }
    }

    fn seek(&mut self, pts: i64) -> Result<()> {
        let raw = pts - self.ts_offset;
        let us = rescale_near(raw, self.tb, MICROS_TB);
        // The range end is avformat's inclusive max_ts: the keyframe at or
        // before the target, never after it (+1 us absorbs the rounding).
        self.input
            .seek(us, ..us + 1)
            .map_err(|e| anyhow!("seeking to {:.3} s failed: {e}", us as f64 / 1e6))?;
        self.decoder.flush();
        self.current = None;
        self.eof = false;
        self.seeks += 1;
        Ok(())
    }

    /// Decode the next picture into `frame`; its offset pts, or `None` at the end.
    fn next_picture(&mut self) -> Result<Option<i64>> {
        loop {
            match self.decoder.receive_frame(&mut self.frame) {
                Ok(()) => {
                    let Some(p) = self.frame.timestamp().or(self.frame.pts()) else {
                        continue;
                    };
                    let p = p + self.ts_offset;
                    self.current = Some(p);
                    return Ok(Some(p));
                }
                Err(ff::Error::Eof) => return Ok(None),
                Err(ff::Error::Other { errno }) if errno == ff::util::error::EAGAIN => {}
                Err(ff::Error::InvalidData) => continue,
                Err(e) => bail!("decoding failed: {e}"),
            }
            if self.eof {
                return Ok(None);
            }
            let mut packet = ff::Packet::empty();
            match packet.read(&mut self.input) {
                Ok(()) => {
                    if packet.stream() == self.stream_index {
                        let unwanted = packet
                            .pts()
                            .is_some_and(|p| p + self.ts_offset < self.unwanted_before);
                        self.decoder.skip_frame(if unwanted {
                            ff::Discard::NonReference
                        } else {
                            ff::Discard::Default
                        });
                        // A damaged packet is skipped, as in the 30 fps decoder.
                        let _ = self.decoder.send_packet(&packet);
                    }
                }
                Err(ff::Error::Eof) => {
                    self.decoder
                        .send_eof()
                        .map_err(|e| anyhow!("decoder flush failed: {e}"))?;
                    self.eof = true;
                }
                Err(e) => bail!("reading the file failed: {e}"),
            }
        }
    }
}

//! Decoding a video file to exactly 30 fps, frame by frame, in bounded memory.
//!
//! The decoder holds at most two decoded pictures (the one being shown and the
//! next one, which decides how long the first stays on screen), so memory does
//! not grow with the clip's length. Timestamps go through the same offsets and
//! roundings as the `ffmpeg` CLI's `-vf fps=30`, so the frames chosen are the
//! same ones, frame for frame.

use anyhow::{anyhow, bail, Result};
use ffmpeg_next as ff;
use std::path::Path;

use super::fps::{rescale_near, Fps30Selector, Frame30, Rational, MICROS_TB};
use super::probe::{rational, stream_rotation};

/// The part of a file that a clip covers, in seconds of the 30 fps timeline
/// (0 = the file's first frame). `to = None` means to the end.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Window {
    /// Start, seconds.
    pub from: f64,
    /// End (exclusive), seconds; `None` to the end of the file.
    pub to: Option<f64>,
}

impl Window {
    /// The whole file.
    pub fn whole() -> Self {
        Window::default()
    }

    /// First and one-past-last file slot of the window on the 30 fps grid.
    /// A slot belongs to the window when its start time lies in `[from, to)`.
    fn slots(&self) -> (i64, i64) {
        // The epsilon keeps 1/30-aligned boundaries given as decimals
        // (`--from 0.1`) on the slot they name.
        let first = (self.from * 30.0 - 1e-6).ceil().max(0.0) as i64;
        let end = match self.to {
            Some(t) => (t * 30.0 - 1e-6).ceil().max(0.0) as i64,
            None => i64::MAX,
        };
        (first, end)
    }
}

/// One output frame. `frame` is the decoded picture in its coded orientation;
/// `rotation` says how to turn it for display (see [`super::RgbConverter`]).
pub struct Decoded<'a> {
    /// Index of this frame in the clip's 30 fps sequence.
    pub slot: Frame30,
    /// Ordinal of the source picture in presentation order, counted from the file start.
    pub src_index: u64,
    /// Presentation timestamp of the source picture, in the stream's time base.
    pub src_pts: i64,
    /// The same, in seconds from the file's start.
    pub src_time: f64,
    /// The decoded picture, in its coded orientation.
    pub frame: &'a ff::frame::Video,
    /// Clockwise degrees (0, 90, 180, 270) that turn it upright.
    pub rotation: u32,
}

/// What a decode went through, for the caller to judge.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DecodeStats {
    /// Pictures the file gave.
    pub source_frames: u64,
    /// 30 fps frames handed out (repeats and drops included).
    pub output_frames: u64,
    /// Packets the decoder rejected and pictures it flagged as damaged.
    pub corrupt: u64,
}

struct Held {
    src_index: u64,
    pts: i64,
}

/// Frames of one file at exactly 30 fps: each slot of the 30 fps grid gets
/// the source picture on screen at its start, repeated or dropped as the
/// source rate needs; memory stays bounded whatever the file's length.
pub struct Fps30Decoder {
    input: ff::format::context::Input,
    stream_index: usize,
    decoder: ff::decoder::Video,
    tb: Rational,
    /// Added to every pts: minus the container start time, as the CLI does.
    ts_offset: i64,
    /// One frame of the decoder's declared rate, in microseconds, as the CLI computes it.
    rate_tick_us: i64,
    sent_duration: i64,
    rotation: u32,
    selector: Fps30Selector,
    window: (i64, i64),
    held: ff::frame::Video,
    held_info: Option<Held>,
    incoming: ff::frame::Video,
    incoming_info: Option<Held>,
    /// File slots still to emit for the held picture.
    pending: std::ops::Range<i64>,
    last_end_us: Option<i64>,
    packet: ff::Packet,
    eof_sent: bool,
    finished: bool,
    stats: DecodeStats,
}

/// A video file opened for decoding: its best video stream, a decoder with
/// the `ffmpeg` CLI's threading, and the start offset the CLI applies to
/// every pts. The 30 fps decoder and the player's pts reader share it, so
/// the pts they see compare directly.
pub(super) struct OpenedVideo {
    pub input: ff::format::context::Input,
    pub stream_index: usize,
    pub decoder: ff::decoder::Video,
    pub tb: Rational,
    pub rotation: u32,
    /// Added to every pts: minus the container start time, as the CLI does.
    pub ts_offset: i64,
    pub has_parser: bool,
}

pub(super) fn open_video(path: &Path) -> Result<OpenedVideo> {
    super::init();
    let input =
        ff::format::input(path).map_err(|e| anyhow!("FFmpeg cannot open it as media: {e}"))?;
    let stream = input
        .streams()
        .best(ff::media::Type::Video)
        .ok_or_else(|| anyhow!("it has no video stream"))?;
    let stream_index = stream.index();
    let tb = rational(stream.time_base());
    let rotation = stream_rotation(&stream);
    // SAFETY: reading a pointer field of an open stream.
    let has_parser = unsafe { !ff::ffi::av_stream_get_parser(stream.as_ptr()).is_null() };
    let mut ctx = ff::codec::context::Context::from_parameters(stream.parameters())
        .map_err(|e| anyhow!("unsupported codec parameters: {e}"))?;
    // SAFETY: plain field writes on a codec context not yet opened.
    // thread_count 0 = one thread per core, frame and slice threading: the
    // `ffmpeg` CLI's defaults, so the two are compared on equal terms (and a
    // player's jump decodes dozens of pictures, where throughput counts).
    unsafe {
        let raw = ctx.as_mut_ptr();
        (*raw).thread_count = 0;
        (*raw).thread_type = ff::ffi::FF_THREAD_FRAME | ff::ffi::FF_THREAD_SLICE;
    }
    let decoder = ctx
        .decoder()
        .video()
        .map_err(|e| anyhow!("no decoder for this video codec: {e}"))?;
    // SAFETY: reading a field of an opened format context.
    let start_time = unsafe { (*input.as_ptr()).start_time };
    let ts_offset = if start_time == ff::ffi::AV_NOPTS_VALUE {
        0
    } else {
        rescale_near(-start_time, MICROS_TB, tb)
    };
    Ok(OpenedVideo {
        input,
        stream_index,
        decoder,
        tb,
        rotation,
        ts_offset,
        has_parser,
    })
}

impl Fps30Decoder {
    /// Open `path` for the frames of `window`; errors name the file.
    pub fn open(path: &Path, window: Window) -> Result<Self> {
        let OpenedVideo {
            input,
            stream_index,
            decoder,
            tb,
            rotation,
            ts_offset,
            has_parser,
        } = open_video(path)?;
        // SAFETY: reads of fields of the opened codec context.
        let rate_tick_us = unsafe {
            let raw = decoder.as_ptr();
            let fr = (*raw).framerate;
            let tpf = (*raw).ticks_per_frame.max(1) as i64;
            // With a parser the CLI counts `repeat_pict + 1` ticks, which is 1 for progressive video.
            let ticks = if has_parser { 1 } else { tpf };
            if fr.num > 0 && fr.den > 0 {
                1_000_000 * fr.den as i64 * ticks / fr.num as i64 / tpf
            } else {
                0
            }
        };
        Ok(Fps30Decoder {
            input,
            stream_index,
            decoder,
            tb,
            ts_offset,
            rate_tick_us,
            sent_duration: 0,
            rotation,
            selector: Fps30Selector::new(),
            window: window.slots(),
            held: ff::frame::Video::empty(),
            held_info: None,
            incoming: ff::frame::Video::empty(),
            incoming_info: None,
            pending: 0..0,
            last_end_us: None,
            packet: ff::Packet::empty(),
            eof_sent: false,
            finished: false,
            stats: DecodeStats::default(),
        })
    }

    /// What the decode has gone through so far.
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    /// The video stream's time base (the unit of `src_pts`).
    pub fn time_base(&self) -> Rational {
        self.tb
    }

    /// The next 30 fps frame, or `None` at the end of the clip.
    pub fn next_frame(&mut self) -> Result<Option<Decoded<'_>>> {
        loop {
            while let Some(grid) = self.pending.next() {
                let file_slot = self.selector.slot(grid).0 as i64;
                if file_slot < self.window.0 {
                    continue;
                }
                if file_slot >= self.window.1 {
                    // Past the window: nothing later can be in it.
                    self.pending = 0..0;
                    self.finished = true;
                    self.incoming_info = None;
                    break;
                }
                let info = self
                    .held_info
                    .as_ref()
                    .ok_or_else(|| anyhow!("internal: no held frame"))?;
                self.stats.output_frames += 1;
                return Ok(Some(Decoded {
                    slot: Frame30((file_slot - self.window.0) as u32),
                    src_index: info.src_index,
                    src_pts: info.pts,
                    src_time: info.pts as f64 * self.tb.as_f64(),
                    frame: &self.held,
                    rotation: self.rotation,
                }));
            }
            // The held picture is done: the one that came after it takes its place.
            if self.incoming_info.is_some() {
                std::mem::swap(&mut self.held, &mut self.incoming);
                self.held_info = self.incoming_info.take();
            }
            if self.finished {
                return Ok(None);
            }
            match self.receive()? {
                Some((pts, duration_us)) => {
                    let info = Held {
                        src_index: self.stats.source_frames,
                        pts,
                    };
                    self.stats.source_frames += 1;
                    // The CLI keeps this end time in microseconds, as the sum of
                    // the rounded pts and the rounded duration: round the same way.
                    self.last_end_us = Some(rescale_near(pts, self.tb, MICROS_TB) + duration_us);
                    let range = self.selector.push(pts, self.tb);
                    if self.held_info.is_none() {
                        std::mem::swap(&mut self.held, &mut self.incoming);
                        self.held_info = Some(info);
                    } else {
                        self.incoming_info = Some(info);
                        self.pending = range;
                    }
                }
                None => {
                    self.finished = true;
                    if let (Some(end_us), Some(_)) = (self.last_end_us, &self.held_info) {
                        let end = rescale_near(end_us, MICROS_TB, self.tb);
                        self.pending = self.selector.finish(end, self.tb);
                    }
                }
            }
        }
    }

    /// Decode the next source picture into `incoming`; returns its pts (with
    /// the start offset applied) and its duration in microseconds, or `None` at the end.
    fn receive(&mut self) -> Result<Option<(i64, i64)>> {
        loop {
            match self.decoder.receive_frame(&mut self.incoming) {
                Ok(()) => {
                    if self.incoming.has_decode_errors() {
                        self.stats.corrupt += 1;
                    }
                    let Some(pts) = self.incoming.timestamp().or(self.incoming.pts()) else {
                        // A picture with no time cannot be placed on the grid; the CLI drops it too.
                        continue;
                    };
                    return Ok(Some((pts + self.ts_offset, self.duration_us())));
                }
                Err(ff::Error::Eof) => return Ok(None),
                Err(ff::Error::Other { errno }) if errno == ff::util::error::EAGAIN => {}
                Err(ff::Error::InvalidData) => {
                    self.stats.corrupt += 1;
                    continue;
                }
                Err(e) => bail!("decoding failed: {e}"),
            }
            if self.eof_sent {
                return Ok(None);
            }
            self.feed()?;
        }
    }

    /// How long the picture just decoded lasts, the way the `ffmpeg` CLI
    /// reckons it when it advances its clock: the picture's own packet
    /// duration if known; else the duration of the packet being sent; else,
    /// and always while draining, one tick of the decoder's frame rate (0 when
    /// the stream declares none). The last picture's end, computed so, is where
    /// the CLI closes the 30 fps stream, so the frame count depends on it.
    fn duration_us(&self) -> i64 {
        let own = self.incoming.packet().duration;
        if own > 0 {
            return rescale_near(own, self.tb, MICROS_TB);
        }
        if !self.eof_sent && self.sent_duration > 0 {
            return rescale_near(self.sent_duration, self.tb, MICROS_TB);
        }
        self.rate_tick_us
    }

    /// Send the next packet of our stream to the decoder, or the end of stream.
    fn feed(&mut self) -> Result<()> {
        loop {
            // A fresh packet per read: av_read_frame does not release what a
            // reused packet still holds, so reusing one would leak every packet.
            self.packet = ff::Packet::empty();
            match self.packet.read(&mut self.input) {
                Ok(()) => {
                    if self.packet.stream() != self.stream_index {
                        continue;
                    }
                    self.sent_duration = self.packet.duration();
                    match self.decoder.send_packet(&self.packet) {
                        Ok(()) => return Ok(()),
                        Err(ff::Error::InvalidData) => {
                            // Like the CLI, skip a damaged packet and go on; the
                            // caller decides what a damaged clip is worth.
                            self.stats.corrupt += 1;
                            return Ok(());
                        }
                        Err(e) => {
                            self.stats.corrupt += 1;
                            bail!("decoder refused a packet: {e}")
                        }
                    }
                }
                Err(ff::Error::Eof) => {
                    self.decoder
                        .send_eof()
                        .map_err(|e| anyhow!("decoder flush failed: {e}"))?;
                    self.eof_sent = true;
                    return Ok(());
                }
                Err(e) => {
                    self.stats.corrupt += 1;
                    bail!("reading the file failed: {e}")
                }
            }
        }
    }
}

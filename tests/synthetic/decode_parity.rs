//! 30 fps decoding against the `ffmpeg` CLI's `-vf fps=30`, frame for frame.
//! Synthetic clips (lavfi test pattern, made here with the ffmpeg CLI) cover
//! every source rate, VFR and rotation; one test uses real footage.

use crate::common;

use common::*;
use facereel::media::{self, Fps30Decoder, RgbConverter, Window};
use std::path::Path;

fn our_selection(path: &Path) -> Vec<u64> {
    let mut d = Fps30Decoder::open(path, Window::whole()).unwrap();
    let mut out = Vec::new();
    let mut expect_slot = 0;
    while let Some(f) = d.next_frame().unwrap() {
        assert_eq!(f.slot.0, expect_slot, "slots are consecutive");
        expect_slot += 1;
        out.push(f.src_index);
    }
    assert_eq!(d.stats().corrupt, 0);
    out
}

fn assert_parity(path: &Path) {
    let theirs = ffmpeg_fps30_selection(path);
    let ours = our_selection(path);
    assert_eq!(
        ours.len(),
        theirs.len(),
        "{}: frame count differs from ffmpeg -vf fps=30",
        path.display()
    );
    assert_eq!(
        ours,
        theirs,
        "{}: selected source frames differ",
        path.display()
    );
}

#[test]
fn synthetic_constant_rates_match_ffmpeg_fps_filter() {
    let dir = tempfile::tempdir().unwrap();
    for rate in ["24", "25", "30000/1001", "30", "50", "60"] {
        let p = dir.path().join(format!("r{}.mp4", rate.replace('/', "_")));
        synthetic(&p, rate, 2.5, "96x64");
        assert_parity(&p);
        let n = our_selection(&p).len();
        assert!((74..=76).contains(&n), "{rate} fps, 2.5 s gave {n} frames");
    }
}

#[test]
fn synthetic_mkv_and_odd_durations_match() {
    let dir = tempfile::tempdir().unwrap();
    for (rate, secs) in [("24", 1.37), ("60", 0.9), ("15", 2.0)] {
        let p = dir.path().join(format!("r{rate}.mkv"));
        synthetic(&p, rate, secs, "96x64");
        assert_parity(&p);
    }
}

#[test]
fn synthetic_vfr_with_gaps_bursts_and_jitter_matches() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("vfr.mkv");
    // Jitter every frame, a 200 ms stall after frame 40, a burst around frame 60.
    ffmpeg(&[
        "-f", "lavfi", "-i", "testsrc2=rate=30:size=96x64:duration=3",
        "-vf", "settb=1/1000,setpts='N/30/TB+mod(N\\,3)*0.011/TB+gte(N\\,40)*0.2/TB-gte(N\\,60)*gte(70\\,N)*(N-60)*0.02/TB'",
        "-fps_mode", "passthrough", "-enc_time_base", "-1", "-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p",
        p.to_str().unwrap(),
    ]);
    assert!(
        media::probe(&p).unwrap().vfr,
        "the clip should probe as VFR"
    );
    assert_parity(&p);
}

#[test]
fn synthetic_rotated_clip_is_turned_like_ffmpeg_does() {
    let dir = tempfile::tempdir().unwrap();
    let plain = dir.path().join("plain.mp4");
    synthetic(&plain, "30", 1.0, "96x64");
    for rotate in ["90", "180", "270"] {
        let p = dir.path().join(format!("rot{rotate}.mp4"));
        let meta = format!("rotate={rotate}");
        ffmpeg(&[
            "-i",
            plain.to_str().unwrap(),
            "-c",
            "copy",
            "-metadata:s:v:0",
            &meta,
            p.to_str().unwrap(),
        ]);
        assert_parity(&p);
        let probe = media::probe(&p).unwrap();
        assert_ne!(probe.rotation, 0, "rotation metadata {rotate} was not read");
        // The CLI applies rotation (autorotate); compare the first picture.
        let raw = dir.path().join("f0.rgb");
        ffmpeg(&[
            "-i",
            p.to_str().unwrap(),
            "-vf",
            "fps=30",
            "-frames:v",
            "1",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            raw.to_str().unwrap(),
        ]);
        let theirs = std::fs::read(&raw).unwrap();
        let mut d = Fps30Decoder::open(&p, Window::whole()).unwrap();
        let f = d.next_frame().unwrap().unwrap();
        let ours = RgbConverter::new().convert(f.frame, f.rotation).unwrap();
        assert_eq!((ours.width, ours.height), probe.display_size());
        assert_eq!(
            ours.data.len(),
            theirs.len(),
            "rotate={rotate}: picture size differs"
        );
        let diff: f64 = ours
            .data
            .iter()
            .zip(&theirs)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / theirs.len() as f64;
        // Only chroma interpolation may differ; a wrong turn gives tens of levels.
        assert!(
            diff < 4.0,
            "rotate={rotate}: mean difference {diff:.2} levels from ffmpeg's picture"
        );
    }
}

#[test]
fn segments_pick_the_slots_of_the_whole_file_timeline() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("seg.mp4");
    synthetic(&p, "24", 3.0, "96x64");
    let whole = our_selection(&p);
    let mut d = Fps30Decoder::open(
        &p,
        Window {
            from: 1.0,
            to: Some(2.0),
        },
    )
    .unwrap();
    let mut seg = Vec::new();
    while let Some(f) = d.next_frame().unwrap() {
        seg.push(f.src_index);
    }
    assert_eq!(seg.len(), 30);
    assert_eq!(seg, whole[30..60].to_vec());
}

#[test]
fn real_footage_24fps_clip_decodes_to_ffmpeg_count() {
    // Real footage: py-feat's WolfgangLanger_Pexels.mp4, 472 frames at 23.976 fps.
    let p = real("WolfgangLanger_Pexels.mp4");
    let probe = media::probe(&p).unwrap();
    assert_eq!(probe.frames, 472);
    assert_eq!((probe.width, probe.height), (640, 360));
    let ours = our_selection(&p);
    // The CLI closes the stream at the last picture's pts (the file carries no
    // frame durations), 19.645 s -> 589 frames at 30 fps.
    assert_eq!(ours.len(), 589);
    assert_parity(&p);
}

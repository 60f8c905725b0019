//! Decode benchmark: `cargo bench --bench decode`.
//!
//! Prints, measured in the same run on the same files:
//! - decode to 30 fps, frames/s of facereel against `ffmpeg -i X -vf fps=30 -f null -`
//!   on 720p and 1080p H.264 clips, as a ratio (goal >= 0.9);
//! - frame-row insert rate into the catalog (goal >= 200,000 rows/s);
//! - peak RSS of `facereel decode` on a 1080p 60 s clip (goal < 300 MB).
//!
//! The clips are synthetic (lavfi testsrc2, x264 `veryfast`), made once into .cache/bench.

use facereel::catalog::{Catalog, FrameRow, NewClip};
use facereel::labels::LabelSet;
use facereel::media::{self, Fps30Decoder, Window};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

const BIN: &str = env!("CARGO_BIN_EXE_facereel");
const RUNS: usize = 3;

fn clip(dir: &Path, name: &str, size: &str, seconds: u32) -> PathBuf {
    let p = dir.join(name);
    if !p.exists() {
        eprintln!("making {} ({size}, {seconds} s)...", p.display());
        let src = format!("testsrc2=rate=30:size={size}:duration={seconds}");
        let tmp = dir.join(format!("tmp-{name}"));
        let ok = Command::new("ffmpeg")
            .args([
                "-v", "error", "-y", "-nostdin", "-f", "lavfi", "-i", &src, "-c:v", "libx264",
                "-preset", "veryfast",
            ])
            .args(["-pix_fmt", "yuv420p", tmp.to_str().unwrap()])
            .status()
            .expect("ffmpeg CLI (scripts/setup.sh installs it)")
            .success();
        assert!(ok, "ffmpeg could not make {name}");
        std::fs::rename(&tmp, &p).unwrap();
    }
    p
}

fn best<F: FnMut() -> u64>(mut f: F) -> (f64, u64) {
    let mut best = f64::MAX;
    let mut n = 0;
    for _ in 0..RUNS {
        let t = Instant::now();
        n = f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    (best, n)
}

fn ffmpeg_fps30(p: &Path) -> u64 {
    let o = Command::new("ffmpeg")
        .args([
            "-v",
            "error",
            "-nostdin",
            "-i",
            p.to_str().unwrap(),
            "-an",
            "-vf",
            "fps=30",
            "-f",
            "null",
            "-",
        ])
        .output()
        .unwrap();
    assert!(o.status.success());
    0
}

fn ours(p: &Path) -> u64 {
    let mut d = Fps30Decoder::open(p, Window::whole()).unwrap();
    let mut n = 0;
    while d.next_frame().unwrap().is_some() {
        n += 1;
    }
    n
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = root.join(".cache/bench");
    std::fs::create_dir_all(&dir).unwrap();
    let c720 = clip(&dir, "testsrc2_720p_30s.mp4", "1280x720", 30);
    let c1080 = clip(&dir, "testsrc2_1080p_60s.mp4", "1920x1080", 60);
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    println!("facereel decode benchmark ({cores} cores, best of {RUNS} runs each)\n");
    println!(
        "{:<28} {:>12} {:>16} {:>8}",
        "decode to 30 fps", "facereel f/s", "ffmpeg CLI f/s", "ratio"
    );
    for p in [&c720, &c1080] {
        let (t_ff, _) = best(|| ffmpeg_fps30(p));
        let (t_us, n) = best(|| ours(p));
        let (fs_us, fs_ff) = (n as f64 / t_us, n as f64 / t_ff);
        let name = p.file_name().unwrap().to_string_lossy();
        println!(
            "{name:<28} {fs_us:>12.0} {fs_ff:>16.0} {:>8.2}",
            fs_us / fs_ff
        );
    }

    // Frame-row inserts: stage and commit one million rows for one clip.
    let tmp = tempfile::tempdir().unwrap();
    let cat = Catalog::create(
        &tmp.path().join("bench.db"),
        &LabelSet::default_set().unwrap(),
    )
    .unwrap();
    cat.add_actor("bench", "").unwrap();
    cat.add_session("bench", "", "", None).unwrap();
    let probe = media::probe(&c720).unwrap();
    cat.add_clip(&NewClip {
        sha256: "0".repeat(64),
        path: c720.display().to_string(),
        size: 0,
        probe,
        actor: "bench".into(),
        session: "bench".into(),
        label: "open".into(),
        side: None,
        take: String::new(),
        seg_from: 0.0,
        seg_to: None,
    })
    .unwrap();
    const ROWS: u32 = 1_000_000;
    let t = Instant::now();
    let mut w = cat.frame_writer(1).unwrap();
    for i in 0..ROWS {
        w.push(FrameRow {
            idx: i,
            src_pts: i as i64 * 512,
            src_time: i as f64 / 30.0,
        })
        .unwrap();
    }
    w.commit().unwrap();
    let rate = ROWS as f64 / t.elapsed().as_secs_f64();
    println!(
        "\nframe rows: {ROWS} staged and committed at {rate:.0} rows/s (goal >= 200000: {:.2}x)",
        rate / 200_000.0
    );

    // Peak RSS of the real binary decoding the 1080p 60 s clip into a catalog.
    let db = tmp.path().join("rss.db");
    let run = |args: &[&str]| {
        let ok = Command::new(BIN)
            .args(args)
            .env("FACEREEL_DB", &db)
            .output()
            .unwrap();
        assert!(
            ok.status.success(),
            "{}",
            String::from_utf8_lossy(&ok.stderr)
        );
    };
    run(&["init"]);
    run(&["actor", "add", "bench"]);
    run(&["session", "add", "bench"]);
    run(&[
        "import",
        c1080.to_str().unwrap(),
        "--actor",
        "bench",
        "--session",
        "bench",
        "--label",
        "open",
    ]);
    let t = Instant::now();
    // Reaped by wait4 below, which std's Child::wait cannot replace: it gives no rusage.
    #[allow(clippy::zombie_processes)]
    let child = Command::new(BIN)
        .arg("decode")
        .env("FACEREEL_DB", &db)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // wait4 reports the resources of this one child (RUSAGE_CHILDREN would
    // include the ffmpeg CLI runs above).
    // SAFETY: waiting on our own child; wait4 fills the structs we pass.
    let (status, rss_kb) = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        let mut status = 0;
        libc::wait4(child.id() as i32, &mut status, 0, &mut u);
        (status, u.ru_maxrss)
    };
    assert_eq!(status, 0, "facereel decode failed");
    let secs = t.elapsed().as_secs_f64();
    let mb = rss_kb as f64 / 1024.0;
    println!(
        "facereel decode, 1080p 60 s (1800 frames into the catalog): {secs:.2} s, peak RSS {mb:.0} MB (goal < 300 MB: {:.2}x of the limit)",
        mb / 300.0
    );
}

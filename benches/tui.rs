//! TUI benchmark: `cargo bench --bench tui`.
//!
//! Prints, measured in the same run:
//! - frame step latency in the player at 720p (seek + decode + landmarks +
//!   fit + half-block encoding + a full draw of the 160x48 screen to ANSI
//!   bytes), median and 95th percentile, for a step forward, a step back and
//!   a random jump (goal < 50 ms), beside the `ffmpeg` CLI fetching the same
//!   random frames one at a time (`-ss T -frames:v 1`, a process per frame);
//! - startup on a 17,000-frame catalog (open, snapshot, first draw; goal
//!   < 300 ms), beside `facereel status --json` on the same catalog.
//!
//! The 720p clip is real footage (py-feat's WolfgangLanger_Pexels.mp4,
//! 640x360) scaled to 1280x720 with x264 keeping the source's keyframes (7
//! in 473 frames), decoded with the face stage. The
//! 17,000-frame catalog is 200 segments of a synthetic testsrc2 clip
//! (40 actors x 6 labels), decoded without the face stage. Both are made once
//! into .cache/bench.

use facereel::tui::update::Msg;
use facereel::tui::Driver;
use ratatui_image::picker::Picker;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

mod common;

use common::run;
use common::screen::{draw, terminal, Term};

fn ffmpeg(args: &[&str]) {
    let ok = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-nostdin"])
        .args(args)
        .status()
        .expect("ffmpeg CLI (scripts/setup.sh installs it)")
        .success();
    assert!(ok, "ffmpeg {args:?} failed");
}

fn pct(mut v: Vec<f64>, p: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn key(d: &mut Driver, c: char) {
    use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
    d.dispatch(Msg::Key(KeyEvent::new(
        KeyCode::Char(c),
        KeyModifiers::NONE,
    )));
}

fn catalog_720p(bench: &Path) -> PathBuf {
    let db = bench.join("tui-720p-gop.db");
    if db.exists() {
        return db;
    }
    let src =
        Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/data/py-feat/WolfgangLanger_Pexels.mp4");
    assert!(src.exists(), "run scripts/setup.sh first (real footage)");
    let clip = bench.join("wolfgang_720p_gop.mp4");
    if !clip.exists() {
        eprintln!("making {} ...", clip.display());
        ffmpeg(&[
            "-i",
            src.to_str().unwrap(),
            "-vf",
            "scale=1280:720",
            // The source's own keyframes (one every 2.8 s), as a camera would place them.
            "-force_key_frames",
            "source",
            "-c:v",
            "libx264",
            "-preset",
            "veryfast",
            "-pix_fmt",
            "yuv420p",
            "-an",
            clip.to_str().unwrap(),
        ]);
    }
    let tmp = bench.join("tui-720p-gop.db.tmp");
    let _ = std::fs::remove_file(&tmp);
    eprintln!("decoding it with the face stage ...");
    run(&tmp, &["init"]);
    run(&tmp, &["actor", "add", "pexels-woman"]);
    run(&tmp, &["session", "add", "bench"]);
    run(
        &tmp,
        &[
            "import",
            clip.to_str().unwrap(),
            "--actor",
            "pexels-woman",
            "--session",
            "bench",
            "--label",
            "open",
        ],
    );
    run(&tmp, &["decode"]);
    std::fs::rename(&tmp, &db).unwrap();
    db
}

fn catalog_17k(bench: &Path) -> PathBuf {
    let db = bench.join("tui-17k.db");
    if db.exists() {
        return db;
    }
    let clip = bench.join("testsrc2_160x120_60s.mp4");
    if !clip.exists() {
        ffmpeg(&[
            "-f",
            "lavfi",
            "-i",
            "testsrc2=rate=30:size=160x120:duration=60",
            "-c:v",
            "libx264",
            "-preset",
            "veryfast",
            "-pix_fmt",
            "yuv420p",
            clip.to_str().unwrap(),
        ]);
    }
    let tmp = bench.join("tui-17k.db.tmp");
    let _ = std::fs::remove_file(&tmp);
    eprintln!("making a 17,000-frame catalog ...");
    run(&tmp, &["init"]);
    run(&tmp, &["session", "add", "bench"]);
    let labels = ["closed", "open", "wink", "partial", "puff", "sneer"];
    let mut plan = String::from("path,actor,session,label,side,take,from,to\n");
    for a in 0..40 {
        run(&tmp, &["actor", "add", &format!("actor{a:02}")]);
    }
    for k in 0..200 {
        // 85 frames each: 200 x 85 = 17,000.
        let from = k as f64 * 0.25;
        let label = labels[k % labels.len()];
        let side = if label == "wink" { "left" } else { "" };
        plan.push_str(&format!(
            "{},actor{:02},bench,{label},{side},{k},{from:.2},{:.4}\n",
            clip.display(),
            k % 40,
            from + 85.0 / 30.0
        ));
    }
    let plan_path = bench.join("tui-17k-plan.csv");
    std::fs::write(&plan_path, plan).unwrap();
    run(&tmp, &["import", "--plan", plan_path.to_str().unwrap()]);
    run(&tmp, &["decode", "--no-faces"]);
    std::fs::rename(&tmp, &db).unwrap();
    db
}

fn main() {
    let bench = Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/bench");
    std::fs::create_dir_all(&bench).unwrap();

    // Frame step latency at 720p.
    let db = catalog_720p(&bench);
    let mut d = Driver::open(&db, Picker::halfblocks(), false).unwrap();
    let mut t = terminal();
    key(&mut d, '2');
    d.dispatch(Msg::Key(crossterm::event::KeyEvent::from(
        crossterm::event::KeyCode::Enter,
    )));
    draw(&mut t, &mut d);
    let n = d.app.player_len();
    let time = |d: &mut Driver, t: &mut Term, k: char| {
        let t0 = Instant::now();
        key(d, k);
        draw(t, d);
        t0.elapsed().as_secs_f64() * 1000.0
    };
    let forward: Vec<f64> = (0..150).map(|_| time(&mut d, &mut t, 'l')).collect();
    let back: Vec<f64> = (0..60).map(|_| time(&mut d, &mut t, 'h')).collect();
    // Random jumps: a fixed pseudo-random sequence, the same for ffmpeg.
    let mut x: u64 = 12345;
    let jumps: Vec<u32> = (0..40)
        .map(|_| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((x >> 33) % n as u64) as u32
        })
        .collect();
    let mut jump_ms = Vec::new();
    for &j in &jumps {
        let t0 = Instant::now();
        for c in format!(":#{j}").chars() {
            key(&mut d, c);
        }
        d.dispatch(Msg::Key(crossterm::event::KeyEvent::from(
            crossterm::event::KeyCode::Enter,
        )));
        draw(&mut t, &mut d);
        jump_ms.push(t0.elapsed().as_secs_f64() * 1000.0);
        assert_eq!(d.app.player.as_ref().unwrap().frame, j);
    }
    let clip = bench.join("wolfgang_720p_gop.mp4");
    let ff_ms: Vec<f64> = jumps
        .iter()
        .map(|&j| {
            let t0 = Instant::now();
            let o = Command::new("ffmpeg")
                .args(["-v", "error", "-nostdin", "-ss"])
                .arg(format!("{:.4}", j as f64 / 30.0))
                .arg("-i")
                .arg(&clip)
                .args(["-frames:v", "1", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
                .output()
                .unwrap();
            assert!(o.status.success());
            t0.elapsed().as_secs_f64() * 1000.0
        })
        .collect();
    println!("player frame step at 720p (real footage scaled up; 160x48 screen, half blocks), ms:");
    println!("{:<28} {:>8} {:>8}", "", "median", "p95");
    for (name, v) in [
        ("step forward (l)", &forward),
        ("step back (h)", &back),
        ("random jump (:#N)", &jump_ms),
        ("ffmpeg -ss T -frames:v 1", &ff_ms),
    ] {
        println!(
            "{name:<28} {:>8.1} {:>8.1}",
            pct(v.clone(), 0.5),
            pct(v.clone(), 0.95)
        );
    }
    println!(
        "random jump / ffmpeg CLI: {:.2} (median); goal < 50 ms per step",
        pct(jump_ms.clone(), 0.5) / pct(ff_ms.clone(), 0.5)
    );

    // Startup on 17,000 frames.
    let db = catalog_17k(&bench);
    let mut ours = Vec::new();
    for _ in 0..7 {
        let t0 = Instant::now();
        let mut d = Driver::open(&db, Picker::halfblocks(), false).unwrap();
        let mut t = terminal();
        draw(&mut t, &mut d);
        ours.push(t0.elapsed().as_secs_f64() * 1000.0);
        assert_eq!(d.app.data.status.frames, 17_000);
    }
    let mut status = Vec::new();
    for _ in 0..7 {
        let t0 = Instant::now();
        run(&db, &["status", "--json"]);
        status.push(t0.elapsed().as_secs_f64() * 1000.0);
    }
    println!();
    println!("startup on a 17,000-frame catalog (200 clips, 40 actors), ms:");
    println!(
        "tui open + snapshot + first draw {:>8.1} (median of 7)",
        pct(ours.clone(), 0.5)
    );
    println!(
        "facereel status --json (process) {:>8.1} (median of 7)",
        pct(status.clone(), 0.5)
    );
    println!(
        "tui / status: {:.2}; goal < 300 ms",
        pct(ours, 0.5) / pct(status, 0.5)
    );
}

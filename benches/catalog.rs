//! Catalog benchmark: `cargo bench --bench catalog`.
//!
//! Builds a million-frame catalog once into `.cache/bench/catalog-1m.db`: 400
//! actors, 2,000 clips of 500 frames (six labels), every frame with its face
//! record. The records are real: the first 16.7 s of py-feat's
//! WolfgangLanger_Pexels.mp4 are decoded with the face stage, and that clip's
//! frame and face rows are copied to the other 1,999 clips (a segment each of
//! the same file), in one transaction. Then it prints, beside a reference
//! measured in the same run:
//! - `facereel status --json` and `facereel clips --json` (a process each,
//!   median of 5), beside the least a query of the catalog costs:
//!   `SELECT count(*) FROM frames` in this process;
//! - TUI startup (open, snapshot, first draw of a 160x48 screen) and a
//!   player jump (filter the clips to one, open it, jump 400 frames in),
//!   median of 5; goal < 300 ms each;
//! - the file's size per frame, and what takes it (table and index sizes);
//! - `facereel export` on a 10,000-frame catalog made the same way (20
//!   clips): crops per second, goal >= 500.

use facereel::tui::update::Msg;
use facereel::tui::Driver;
use ratatui_image::picker::Picker;
use std::path::{Path, PathBuf};
use std::time::Instant;

mod common;

use common::screen::{draw, terminal};
use common::{median, run};

const FRAMES_PER_CLIP: i64 = 500;
const LABELS: [&str; 6] = ["closed", "open", "wink", "partial", "puff", "sneer"];

/// A catalog of `clips` clips of 500 real frames with faces, over `actors` actors.
fn build(bench: &Path, name: &str, clips: i64, actors: i64) -> PathBuf {
    let db = bench.join(name);
    if db.exists() {
        return db;
    }
    let src =
        Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/data/py-feat/WolfgangLanger_Pexels.mp4");
    assert!(src.exists(), "run scripts/setup.sh first (real footage)");
    let tmp = bench.join(format!("{name}.tmp"));
    for ext in ["", "-wal", "-shm"] {
        let _ = std::fs::remove_file(format!("{}{ext}", tmp.display()));
    }
    eprintln!("making {name}: {clips} clips of {FRAMES_PER_CLIP} frames, {actors} actors ...");
    run(&tmp, &["init"]);
    run(&tmp, &["session", "add", "bench"]);
    run(&tmp, &["actor", "add", "actor000"]);
    // Frames start at 0 s, 1/30 s apart: half a frame before the 501st.
    let to = format!("{:.4}", (FRAMES_PER_CLIP as f64 - 0.5) / 30.0);
    run(
        &tmp,
        &[
            "import",
            src.to_str().unwrap(),
            "--actor",
            "actor000",
            "--session",
            "bench",
            "--label",
            "closed",
            "--take",
            "0",
            "--from",
            "0",
            "--to",
            &to,
        ],
    );
    run(&tmp, &["decode"]);
    let mut conn = rusqlite::Connection::open(&tmp).unwrap();
    let tx = conn.transaction().unwrap();
    let n: i64 = tx
        .query_row("SELECT count(*) FROM faces WHERE clip_id = 1", [], |r| {
            r.get(0)
        })
        .unwrap();
    assert_eq!(n, FRAMES_PER_CLIP, "the decoded clip's frames");
    for a in 1..actors {
        tx.execute(
            "INSERT INTO actors (name) VALUES (?1)",
            [format!("actor{a:03}")],
        )
        .unwrap();
    }
    for k in 1..clips {
        let label = LABELS[k as usize % LABELS.len()];
        let side = (label == "wink").then_some("left");
        // A segment of its own (clips are unique by file and segment): an end
        // a few microseconds later, which keeps the same 500 frames.
        tx.execute(
            "INSERT INTO clips (file_id, actor_id, session_id, label, side, take, seg_from, seg_to,
                                status, frame_count, face_models, usable_frames, face_frames,
                                faces_found)
             SELECT file_id, ?1, session_id, ?2, ?3, ?4, seg_from, seg_to + ?5, status,
                    frame_count, face_models, usable_frames, face_frames, faces_found
             FROM clips WHERE id = 1",
            rusqlite::params![k % actors + 1, label, side, k.to_string(), k as f64 * 1e-6],
        )
        .unwrap();
    }
    tx.execute_batch(
        "INSERT INTO frames (clip_id, idx, src_pts, src_time, label, side, in_trim, excluded)
         SELECT c.id, f.idx, f.src_pts, f.src_time, c.label, c.side, f.in_trim, f.excluded
         FROM clips c JOIN frames f ON f.clip_id = 1 WHERE c.id > 1 ORDER BY c.id, f.idx;
         INSERT INTO faces (clip_id, idx, found, score, open_right, open_left, yaw, pitch, roll,
                            flags, record)
         SELECT c.id, fa.idx, fa.found, fa.score, fa.open_right, fa.open_left, fa.yaw, fa.pitch,
                fa.roll, fa.flags, fa.record
         FROM clips c JOIN faces fa ON fa.clip_id = 1 WHERE c.id > 1 ORDER BY c.id, fa.idx;",
    )
    .unwrap();
    tx.commit().unwrap();
    conn.execute_batch("PRAGMA wal_checkpoint(TRUNCATE); ANALYZE;")
        .unwrap();
    drop(conn);
    std::fs::rename(&tmp, &db).unwrap();
    db
}

fn time_ms(f: &mut dyn FnMut()) -> f64 {
    let t = Instant::now();
    f();
    t.elapsed().as_secs_f64() * 1000.0
}

fn key(d: &mut Driver, code: crossterm::event::KeyCode) {
    d.dispatch(Msg::Key(crossterm::event::KeyEvent::from(code)));
}

fn chars(d: &mut Driver, s: &str) {
    for c in s.chars() {
        key(d, crossterm::event::KeyCode::Char(c));
    }
}

fn main() {
    let bench = Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/bench");
    std::fs::create_dir_all(&bench).unwrap();
    let db = build(&bench, "catalog-1m.db", 2000, 400);
    let frames = 2000 * FRAMES_PER_CLIP;

    let floor = median(
        (0..5)
            .map(|_| {
                time_ms(&mut || {
                    let c = rusqlite::Connection::open(&db).unwrap();
                    let n: i64 = c
                        .query_row("SELECT count(*) FROM frames", [], |r| r.get(0))
                        .unwrap();
                    assert_eq!(n, frames);
                })
            })
            .collect(),
    );
    let cli = |args: &[&str]| {
        median(
            (0..5)
                .map(|_| time_ms(&mut || drop(run(&db, args))))
                .collect(),
        )
    };
    let status = cli(&["status", "--json"]);
    let clips = cli(&["clips", "--json"]);
    let st: serde_json::Value = serde_json::from_str(&run(&db, &["status", "--json"])).unwrap();
    assert_eq!(st["frames"], frames, "{st}");

    let startup = median(
        (0..5)
            .map(|_| {
                time_ms(&mut || {
                    let mut d = Driver::open(&db, Picker::halfblocks(), false).unwrap();
                    let mut t = terminal();
                    draw(&mut t, &mut d);
                    assert_eq!(d.app.data.status.frames as i64, frames);
                })
            })
            .collect(),
    );
    // The player: the clips filtered to clip 1000, opened, then a jump 400 frames in.
    let (mut open, mut jump) = (Vec::new(), Vec::new());
    for _ in 0..5 {
        let mut d = Driver::open(&db, Picker::halfblocks(), false).unwrap();
        let mut t = terminal();
        draw(&mut t, &mut d);
        chars(&mut d, "2/");
        chars(&mut d, "1000");
        key(&mut d, crossterm::event::KeyCode::Enter);
        draw(&mut t, &mut d);
        open.push(time_ms(&mut || {
            key(&mut d, crossterm::event::KeyCode::Enter);
            draw(&mut t, &mut d);
        }));
        assert_eq!(d.app.player.as_ref().map(|p| p.clip), Some(1000));
        jump.push(time_ms(&mut || {
            chars(&mut d, ":#400");
            key(&mut d, crossterm::event::KeyCode::Enter);
            draw(&mut t, &mut d);
        }));
        assert_eq!(d.app.player.as_ref().map(|p| p.frame), Some(400));
    }
    let (open, jump) = (median(open), median(jump));

    println!("a million-frame catalog: 400 actors, 2,000 clips, {frames} frames with faces, ms (median of 5):");
    println!("SELECT count(*) FROM frames (reference)  {floor:>8.1}");
    for (what, ms) in [
        ("facereel status --json (process)", status),
        ("facereel clips --json (process)", clips),
        ("tui open + snapshot + first draw", startup),
        ("tui player: open clip 1000", open),
        ("tui player: jump to frame 400", jump),
    ] {
        println!(
            "{what:<40} {ms:>8.1}   {:>6.2}x the reference, {:.2}x the 300 ms goal",
            ms / floor,
            ms / 300.0
        );
    }

    // What takes the space.
    let size = std::fs::metadata(&db).unwrap().len();
    println!();
    println!(
        "file: {:.2} GB, {:.0} bytes a frame",
        size as f64 / 1e9,
        size as f64 / frames as f64
    );
    let c = rusqlite::Connection::open(&db).unwrap();
    let stat: Result<Vec<(String, i64)>, _> = c
        .prepare("SELECT name, sum(pgsize) FROM dbstat GROUP BY name ORDER BY 2 DESC")
        .and_then(|mut s| {
            s.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
                .collect::<Result<Vec<_>, _>>()
        });
    match stat {
        Ok(rows) => {
            for (name, bytes) in rows.iter().take(6) {
                println!(
                    "  {name:<28} {:>7.1}%  {:>6.0} bytes a frame",
                    100.0 * *bytes as f64 / size as f64,
                    *bytes as f64 / frames as f64
                );
            }
        }
        Err(_) => {
            let (rec, lm): (i64, i64) = c
                .query_row(
                    "SELECT sum(length(record)), sum(length(json_extract(record, '$.landmarks'))) FROM faces",
                    [],
                    |r| Ok((r.get(0)?, r.get(1)?)),
                )
                .unwrap();
            println!(
                "  face records (JSON)   {:>7.1}%  {:>6.0} bytes a frame, of them the 68 landmarks {:.0}",
                100.0 * rec as f64 / size as f64,
                rec as f64 / frames as f64,
                lm as f64 / frames as f64
            );
        }
    }

    // Export on 10,000 frames of the same make.
    let small = build(&bench, "catalog-10k.db", 20, 4);
    let out = bench.join("catalog-10k-export");
    let _ = std::fs::remove_dir_all(&out);
    let t = Instant::now();
    let report = run(
        &small,
        &[
            "export",
            "--out",
            out.to_str().unwrap(),
            "--kind",
            "all",
            "--json",
        ],
    );
    let secs = t.elapsed().as_secs_f64();
    let v: serde_json::Value = serde_json::from_str(&report).unwrap();
    // Samples per kind and split.
    let samples: f64 = v["samples"]
        .as_object()
        .map(|kinds| {
            kinds
                .values()
                .filter_map(|per| per.as_object())
                .flat_map(|per| per.values())
                .filter_map(|n| n.as_f64())
                .sum()
        })
        .unwrap_or(f64::NAN);
    println!();
    println!(
        "export --kind all, 10,000 frames (20 clips): {samples} crops in {secs:.1} s = {:.0} crops/s ({:.2}x the 500 crops/s goal)",
        samples / secs,
        samples / secs / 500.0
    );
    let _ = std::fs::remove_dir_all(&out);
}

//! The TUI on a catalog of real footage (py-feat's WolfgangLanger_Pexels.mp4:
//! a `closed` and an `open` stretch of one actor; single_face.mp4 as a second
//! actor), decoded with the face stage. State and update are driven through
//! the same `Driver` the terminal loop uses, with no terminal; the views are
//! drawn into ratatui's `TestBackend` and compared with stored snapshots at
//! 80x24 and 160x48; one test runs the real binary inside tmux. The picture
//! seek test also uses a synthetic 720p clip (ffmpeg's testsrc2).

mod common;

use common::*;
use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use facereel::catalog::Catalog;
use facereel::tui::state::View;
use facereel::tui::update::Msg;
use facereel::tui::{view, Driver};
use ratatui::backend::TestBackend;
use ratatui::Terminal;
use ratatui_image::picker::Picker;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The decoded real-footage catalog, made once per test run; tests copy it.
fn sample() -> &'static Path {
    static DB: OnceLock<PathBuf> = OnceLock::new();
    DB.get_or_init(|| {
        let env = Env::new();
        let w = real("WolfgangLanger_Pexels.mp4");
        let w = w.to_str().unwrap();
        env.import_segment(w, "ana", "closed", "1.5", "3.5");
        env.import_segment(w, "ana", "open", "7.0", "9.0");
        let s = real("single_face.mp4");
        env.ok(&[
            "import",
            s.to_str().unwrap(),
            "--actor",
            "bo",
            "--session",
            "day1",
            "--label",
            "open",
        ]);
        env.ok(&["decode", "--workers", "2"]);
        let db = env.db();
        // The folder outlives the test binary's statics on purpose.
        std::mem::forget(env);
        db
    })
}

/// A private copy of the sample catalog.
fn copy() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("facereel.db");
    std::fs::copy(sample(), &db).unwrap();
    (dir, db)
}

/// A driver over the face models only: classifiers a developer trained into
/// `models/` must not change the snapshots.
fn driver(db: &Path) -> Driver {
    let dirs = vec![
        facereel::face::models::dir(),
        PathBuf::from("/usr/share/dlib"),
    ];
    Driver::open_in(db, Picker::halfblocks(), false, dirs).unwrap()
}

fn key(d: &mut Driver, code: KeyCode) {
    d.dispatch(Msg::Key(KeyEvent::new(code, KeyModifiers::NONE)));
}

fn keys(d: &mut Driver, s: &str) {
    for c in s.chars() {
        key(d, KeyCode::Char(c));
    }
}

/// Draw twice (the first draw tells the player its picture size), as text.
fn screen(d: &mut Driver, w: u16, h: u16) -> String {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    for _ in 0..2 {
        t.draw(|f| view::draw(f, &mut d.app)).unwrap();
        d.after_draw();
    }
    let buf = t.backend().buffer();
    let mut out = String::new();
    for y in 0..h {
        let line: String = (0..w).map(|x| buf[(x, y)].symbol().to_string()).collect();
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

fn label_of(db: &Path, clip: i64) -> (String, Option<String>) {
    let c = Catalog::open(db).unwrap().clip(clip).unwrap();
    (c.label, c.side.map(|s| s.to_string()))
}

#[test]
fn real_footage_every_view_at_80x24_and_160x48() {
    let (_dir, db) = copy();
    for (w, h) in [(80, 24), (160, 48)] {
        let mut d = driver(&db);
        insta::assert_snapshot!(format!("overview_{w}x{h}"), screen(&mut d, w, h));
        key(&mut d, KeyCode::Char('2'));
        insta::assert_snapshot!(format!("clips_{w}x{h}"), screen(&mut d, w, h));
        // The closed clip, one second in: eyes shut, blink bars near their targets.
        key(&mut d, KeyCode::Enter);
        keys(&mut d, "L");
        let s = screen(&mut d, w, h);
        assert!(s.contains("30/59"), "{s}");
        assert!(s.contains("▀") || s.contains("▄"), "no picture drawn:\n{s}");
        // The posed character beside it, on a braille canvas.
        assert!(
            s.contains("┐┌ facereel-") && s.chars().any(|c| ('\u{2801}'..='\u{28ff}').contains(&c)),
            "no character drawn:\n{s}"
        );
        insta::assert_snapshot!(format!("player_{w}x{h}"), s);
        key(&mut d, KeyCode::Char('4'));
        insta::assert_snapshot!(format!("models_{w}x{h}"), screen(&mut d, w, h));
        key(&mut d, KeyCode::Char('?'));
        insta::assert_snapshot!(format!("help_{w}x{h}"), screen(&mut d, w, h));
    }
}

#[test]
fn real_footage_every_view_survives_small_and_odd_sizes() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2");
    key(&mut d, KeyCode::Enter);
    for view in ["1", "2", "3", "4", "?"] {
        keys(&mut d, view);
        for (w, h) in [(1, 1), (10, 3), (20, 5), (40, 10), (81, 25), (203, 61)] {
            let s = screen(&mut d, w, h);
            assert_eq!(s.lines().count(), h as usize);
        }
        if view == "?" {
            keys(&mut d, " ");
        }
    }
}

#[test]
fn real_footage_label_side_actor_trim_exclude_and_undo() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2j");
    assert_eq!(d.app.selected_clip().unwrap().id, 2);
    // One key sets a label; a sided label asks for the side.
    keys(&mut d, "p");
    assert_eq!(label_of(&db, 2), ("partial".into(), None));
    keys(&mut d, "w");
    assert!(d.app.popup.is_some());
    keys(&mut d, "l");
    assert_eq!(label_of(&db, 2), ("wink".into(), Some("right".into())));
    keys(&mut d, "t");
    assert_eq!(label_of(&db, 2), ("wink".into(), Some("left".into())));
    // The actor chooser: bo is the second actor.
    keys(&mut d, "a");
    key(&mut d, KeyCode::Down);
    key(&mut d, KeyCode::Enter);
    assert_eq!(Catalog::open(&db).unwrap().clip(2).unwrap().actor, "bo");
    // Trim in the player at the current frame, and exclude a marked range.
    key(&mut d, KeyCode::Enter);
    assert_eq!(d.app.view, View::Player);
    keys(&mut d, "lllll[");
    keys(&mut d, "L]");
    let c = Catalog::open(&db).unwrap().clip(2).unwrap();
    assert_eq!((c.trim_in, c.trim_out), (Some(5), Some(35)));
    assert_eq!(c.usable_frames, 31);
    keys(&mut d, "ghhm");
    keys(&mut d, "lllx");
    keys(&mut d, "blink");
    key(&mut d, KeyCode::Enter);
    let ex = Catalog::open(&db).unwrap().exclusions(2).unwrap();
    assert_eq!(ex.len(), 1);
    assert_eq!(
        (ex[0].from, ex[0].to, ex[0].reason.as_str()),
        (0, 3, "blink")
    );
    // Undo walks back: the exclusion, the trims, the actor, the labels.
    for _ in 0..3 {
        keys(&mut d, "u");
    }
    let cat = Catalog::open(&db).unwrap();
    assert!(cat.exclusions(2).unwrap().is_empty());
    let c = cat.clip(2).unwrap();
    assert_eq!((c.trim_in, c.trim_out), (None, None));
    keys(&mut d, "uuuuu");
    let c = Catalog::open(&db).unwrap().clip(2).unwrap();
    assert_eq!(
        (c.label.as_str(), c.side, c.actor.as_str()),
        ("open", None, "ana")
    );
    keys(&mut d, "u");
    assert_eq!(d.app.message.as_deref(), Some("nothing to undo"));
    // Every edit and every undo is in the audit trail, made by this user.
    let audit = Catalog::open(&db).unwrap().audit_log(Some(2), 100).unwrap();
    let fields: Vec<&str> = audit.iter().map(|a| a.field.as_str()).collect();
    for f in ["label", "side", "actor", "trim_in", "trim_out", "exclude"] {
        assert!(fields.contains(&f), "no {f} in {fields:?}");
    }
    assert!(audit.len() >= 16, "{}", audit.len());
}

#[test]
fn real_footage_disagreeing_frames_marked_and_excluded_with_one_key() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2");
    key(&mut d, KeyCode::Enter);
    // Closed eyes agree with `closed`...
    assert_eq!(d.app.player.as_ref().unwrap().clip, 1);
    let agree = d.app.disagreements();
    assert_eq!(agree.len(), 60);
    assert!(
        agree.iter().filter(|x| **x).count() < 10,
        "closed eyes read as open: {agree:?}"
    );
    // ...and disagree with `open`: the geometric blink reads them as shut.
    keys(&mut d, "o");
    let dis = d.app.disagreements();
    let n = dis.iter().filter(|x| **x).count();
    assert!(
        n > 50,
        "only {n} of 60 closed-eye frames disagree with `open`"
    );
    let first = dis.iter().position(|x| *x).unwrap() as u32;
    keys(&mut d, "g");
    if first > 0 {
        keys(&mut d, "n");
    }
    assert_eq!(d.app.player.as_ref().unwrap().frame, first);
    let s = screen(&mut d, 100, 30);
    assert!(s.contains('!'), "timeline has no disagreement mark:\n{s}");
    keys(&mut d, "X");
    let ex = Catalog::open(&db).unwrap().exclusions(1).unwrap();
    assert_eq!(ex.len(), 1, "{ex:?}");
    assert_eq!(ex[0].from, first);
    assert!(ex[0].reason.contains("disagrees with label open"), "{ex:?}");
    let run = (first..60).take_while(|&i| dis[i as usize]).count() as u32;
    assert_eq!(ex[0].to, first + run - 1);
}

#[test]
fn real_footage_edits_by_another_writer_seen_on_refresh() {
    let (dir, db) = copy();
    let mut d = driver(&db);
    let env = Env { dir };
    env.ok(&["label", "3", "closed"]);
    assert_eq!(d.app.clip(3).unwrap().label, "open");
    d.refresh_if_changed();
    assert_eq!(d.app.clip(3).unwrap().label, "closed");
    // An edit here after it keeps the other writer's change.
    keys(&mut d, "2jp");
    assert_eq!(label_of(&db, 2).0, "partial");
    assert_eq!(label_of(&db, 3).0, "closed");
    std::mem::forget(env);
}

#[test]
fn playback_follows_the_clock_at_30_fps() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2j");
    key(&mut d, KeyCode::Enter);
    keys(&mut d, " ");
    let t0 = Instant::now();
    d.dispatch(Msg::Tick(t0));
    d.dispatch(Msg::Tick(t0 + Duration::from_millis(1000)));
    assert_eq!(d.app.player.as_ref().unwrap().frame, 30);
    // It stops at the last frame.
    d.dispatch(Msg::Tick(t0 + Duration::from_secs(10)));
    let p = d.app.player.as_ref().unwrap();
    assert_eq!((p.frame, p.playing), (59, false));
}

#[test]
fn seek_prompt_and_filters() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2/label=open");
    key(&mut d, KeyCode::Enter);
    let ids: Vec<i64> = d.app.visible_clips().iter().map(|c| c.id).collect();
    assert_eq!(ids, vec![2, 3]);
    // The prompt starts from the current filter; Esc clears it.
    key(&mut d, KeyCode::Esc);
    keys(&mut d, "/actor=bo label=open");
    key(&mut d, KeyCode::Enter);
    let ids: Vec<i64> = d.app.visible_clips().iter().map(|c| c.id).collect();
    assert_eq!(ids, vec![3]);
    key(&mut d, KeyCode::Esc);
    keys(&mut d, "/colour=red");
    key(&mut d, KeyCode::Enter);
    assert!(d.app.message.as_deref().unwrap().starts_with("error"));
    key(&mut d, KeyCode::Esc);
    assert_eq!(d.app.visible_clips().len(), 3);
    key(&mut d, KeyCode::Enter);
    keys(&mut d, ":1.5");
    key(&mut d, KeyCode::Enter);
    assert_eq!(d.app.player.as_ref().unwrap().frame, 45);
    keys(&mut d, ":#7");
    key(&mut d, KeyCode::Enter);
    assert_eq!(d.app.player.as_ref().unwrap().frame, 7);
    keys(&mut d, ":0:99");
    key(&mut d, KeyCode::Enter);
    assert_eq!(d.app.player.as_ref().unwrap().frame, 59);
}

/// Every 30 fps frame the player seeks to is the picture the sequential
/// decode gives, forwards, backwards and after long jumps.
fn pictures_match(db: &Path, clip: i64, order: &[u32]) {
    let cat = Catalog::open(db).unwrap();
    let n = cat.clip(clip).unwrap().frame_count as usize;
    let mut p = facereel::tui::worker::Pictures::open(&cat, clip, vec![None; n]).unwrap();
    for &i in order {
        let want = facereel::ingest::decode::frame_image(&cat, clip, i).unwrap();
        let got = p.render(i, (want.width(), want.height())).unwrap();
        assert!(
            got == want,
            "clip {clip} frame {i}: the seek gave another picture"
        );
    }
}

#[test]
fn real_footage_player_pictures_equal_the_sequential_decode() {
    // 23.976 fps source: some 30 fps frames repeat a picture.
    pictures_match(sample(), 2, &[0, 1, 2, 40, 13, 59, 58, 0]);
}

#[test]
fn synthetic_720p_player_pictures_equal_the_sequential_decode() {
    let env = Env::new();
    let clip = env.path("t.mp4");
    synthetic(&clip, "25", 6.0, "1280x720");
    env.ok(&[
        "import",
        clip.to_str().unwrap(),
        "--actor",
        "ana",
        "--session",
        "day1",
        "--label",
        "open",
    ]);
    env.ok(&["decode", "--no-faces"]);
    pictures_match(&env.db(), 1, &[0, 179, 91, 3, 150, 151, 152, 60, 2]);
}

#[test]
fn a_label_key_the_tui_needs_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let toml = facereel::labels::DEFAULT_TOML.replace("key = \"c\"", "key = \"q\"");
    let set = dir.path().join("labels.toml");
    std::fs::write(&set, toml).unwrap();
    let db = dir.path().join("x.db");
    let o = Command::new(BIN)
        .args(["--db", db.to_str().unwrap(), "init", "--labels"])
        .arg(&set)
        .output()
        .unwrap();
    assert!(o.status.success());
    let err = Driver::open(&db, Picker::halfblocks(), false)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("\"closed\"") && err.contains("\"q\""), "{err}");
}

#[test]
fn tui_without_a_terminal_says_what_to_use() {
    let (_dir, db) = copy();
    let o = Command::new(BIN)
        .args(["--db", db.to_str().unwrap(), "tui"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("needs a terminal") && err.contains("--json"),
        "{err}"
    );
}

fn tmux(args: &[&str]) {
    let o = Command::new("tmux")
        .args(args)
        .output()
        .expect("tmux is installed by scripts/setup.sh");
    assert!(
        o.status.success(),
        "tmux {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn real_binary_in_a_terminal_changes_a_label_and_quits() {
    let (dir, db) = copy();
    let session = format!("facereel-test-{}", std::process::id());
    let done = dir.path().join("exit");
    let cmd = format!(
        "USER=tmux-tester {BIN} --db {} tui; echo $? > {}",
        db.display(),
        done.display()
    );
    // A private tmux server, so no other tmux is touched.
    let sock = dir.path().join("tmux.sock");
    let s = sock.to_str().unwrap();
    tmux(&[
        "-S",
        s,
        "new-session",
        "-d",
        "-s",
        &session,
        "-x",
        "100",
        "-y",
        "30",
        &cmd,
    ]);
    let target = format!("{session}:0");
    let pane = |text: &str| {
        let t0 = Instant::now();
        loop {
            let o = Command::new("tmux")
                .args(["-S", s, "capture-pane", "-p", "-t", &target])
                .output()
                .unwrap();
            let out = String::from_utf8_lossy(&o.stdout).into_owned();
            if out.contains(text) {
                return out;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the TUI never showed {text:?}:\n{out}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let send = |k: &str| tmux(&["-S", s, "send-keys", "-t", &target, k]);
    pane("coverage");
    send("2");
    pane("clips: 3 of 3");
    send("j");
    send("j");
    send("c");
    pane("clip 3: label closed");
    send("q");
    let t0 = Instant::now();
    while !done.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the TUI did not quit"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = Command::new("tmux").args(["-S", s, "kill-server"]).output();
    assert_eq!(std::fs::read_to_string(&done).unwrap().trim(), "0");
    assert_eq!(label_of(&db, 3).0, "closed");
    let audit = Catalog::open(&db).unwrap().audit_log(Some(3), 10).unwrap();
    let a = &audit[0];
    assert_eq!(
        (
            a.field.as_str(),
            a.old.as_deref(),
            a.new.as_deref(),
            a.who.as_str()
        ),
        ("label", Some("open"), Some("closed"), "tmux-tester")
    );
}

//! The TUI on a catalog of real footage (py-feat's WolfgangLanger_Pexels.mp4:
//! a `closed` and an `open` stretch of one actor; single_face.mp4 as a second
//! actor), decoded with the face stage. State and update are driven through
//! the same `Driver` the terminal loop uses, with no terminal; the views are
//! drawn into ratatui's `TestBackend` and compared with stored snapshots at
//! 80x24 and 160x48; one test runs the real binary inside tmux. The picture
//! seek test also uses a synthetic 720p clip (ffmpeg's testsrc2).

use crate::common;

use common::*;
use crossterm::event::{KeyCode, KeyEvent, KeyModifiers};
use facereel::catalog::Catalog;
use facereel::tui::state::{Review, View};
use facereel::tui::update::Msg;
use facereel::tui::{view, Driver};
use ratatui::backend::TestBackend;
use ratatui::Terminal;
use ratatui_image::picker::Picker;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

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

/// The screen with the int8 iris model's checksum masked: setup quantises it
/// on each machine, and its calibration runs the float model, whose last bits
/// depend on the CPU (every other model's bytes are pinned by setup).
fn machine_independent(s: String) -> String {
    let mask = |line: &str| -> String {
        line.split(' ')
            .map(|w| {
                if w.len() == 12 && w.bytes().all(|b| b.is_ascii_hexdigit()) {
                    "<int8-sha256>".chars().take(12).collect()
                } else {
                    w.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join(" ")
    };
    s.lines()
        .map(|l| {
            if l.contains("iris_landmark_int8") {
                mask(l)
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn real_footage_every_view_at_40x12_80x24_and_160x48() {
    let (_dir, db) = copy();
    for (w, h) in [(40, 12), (80, 24), (160, 48)] {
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
        if w >= 160 {
            // How the blink is made, as retarget's summary says it.
            assert!(s.contains("blink: geometry (no blink model)"), "{s}");
        }
        // The title keeps the clip's label at every size.
        assert!(s.lines().nth(1).unwrap().contains("closed"), "{s}");
        if w >= 80 {
            // The posed character beside or under it, on a braille canvas.
            assert!(
                s.contains(" facereel-")
                    && s.chars().any(|c| ('\u{2801}'..='\u{28ff}').contains(&c)),
                "no character drawn:\n{s}"
            );
        }
        insta::assert_snapshot!(format!("player_{w}x{h}"), s);
        key(&mut d, KeyCode::Char('4'));
        let s = machine_independent(screen(&mut d, w, h));
        insta::assert_snapshot!(format!("models_{w}x{h}"), s);
        key(&mut d, KeyCode::Char('?'));
        let s = machine_independent(screen(&mut d, w, h));
        insta::assert_snapshot!(format!("help_{w}x{h}"), s);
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
    let agree = d.app.review();
    assert_eq!(agree.len(), 60);
    assert!(
        agree.iter().filter(|x| **x == Review::Disagrees).count() < 10,
        "closed eyes read as open: {agree:?}"
    );
    // ...and disagree with `open`: the geometric blink reads them as shut.
    keys(&mut d, "o");
    let dis: Vec<bool> = d
        .app
        .review()
        .iter()
        .map(|x| *x == Review::Disagrees)
        .collect();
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
    // A new filter starts afresh (nothing appended to the old one).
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
    env.import_take(clip.to_str().unwrap(), "ana", "open");
    env.ok(&["decode", "--no-faces"]);
    pictures_match(&env.db(), 1, &[0, 179, 91, 3, 150, 151, 152, 60, 2]);
}

/// The worker thread, as the TUI runs it, answers as the protocol does
/// inline (`worker::Server`, which the snapshot tests use): the same track
/// and the same picture; of picture requests that queue up while it works
/// only the last is answered; a clip that does not exist is answered in
/// words; the thread ends when the UI hangs up.
#[test]
fn real_footage_the_worker_thread_answers_as_the_inline_server() {
    use facereel::l2w::solver::Solver;
    use facereel::tui::state::Look;
    use facereel::tui::worker::{spawn, Reply, Request, Server, TrackModels};
    let (_dir, db) = copy();
    let models = TrackModels {
        solver: Solver::Fit,
        ..TrackModels::default()
    };
    let picture = |idx: u32| Request::Picture {
        clip: 2,
        idx,
        cells: (40, 10),
        px: (320, 180),
        look: Look::default(),
    };
    let cat = Catalog::open(&db).unwrap();
    let mut inline = Server::default();
    let Reply::Track(want_track) = inline.reply(&cat, Request::Track(2), &models) else {
        panic!("the inline server gave no track");
    };
    let Reply::Picture { image: want, .. } = inline.reply(&cat, picture(20), &models) else {
        panic!("the inline server gave no picture");
    };

    let (tx, rx) = spawn(db.clone(), models.clone());
    let wait = || rx.recv_timeout(Duration::from_secs(120)).unwrap();
    // The pictures are queued before the track is done: only idx 20 counts.
    tx.send(Request::Track(2)).unwrap();
    for idx in [0, 10, 20] {
        tx.send(picture(idx)).unwrap();
    }
    let Reply::Track(track) = wait() else {
        panic!("the worker did not answer the track first");
    };
    assert_eq!(track.clip, 2);
    assert_eq!(track.frames.len(), want_track.frames.len());
    for (got, want) in track.frames.iter().zip(&want_track.frames) {
        assert_eq!(got.weights, want.weights);
    }
    assert_eq!(track.look, want_track.look);
    assert_eq!(track.eyes, want_track.eyes);
    let Reply::Picture {
        clip,
        idx,
        cells,
        image,
        ..
    } = wait()
    else {
        panic!("the worker did not answer the picture");
    };
    assert_eq!(
        (clip, idx, cells),
        (2, 20, (40, 10)),
        "only the last picture request"
    );
    assert!(
        image == want,
        "the thread drew another picture than the inline server"
    );
    assert!(
        rx.recv_timeout(Duration::from_millis(500)).is_err(),
        "the superseded picture requests were answered too"
    );
    tx.send(Request::Track(9999)).unwrap();
    match wait() {
        Reply::Failed(text) => assert!(text.contains("9999"), "{text}"),
        _ => panic!("a clip that does not exist was not answered as a failure"),
    }
    drop(tx);
    assert!(matches!(
        rx.recv_timeout(Duration::from_secs(30)),
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected)
    ));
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
    // `init` refuses it at once...
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("TUI"));
    assert!(!db.exists());
    // ...and a catalog that holds such a set (made before init checked) is
    // refused by the TUI, naming the label and the key.
    let labels = facereel::labels::LabelSet::load(&set).unwrap();
    drop(facereel::catalog::Catalog::create(&db, &labels).unwrap());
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
    // $USER, with the OS account beside it when the two differ.
    let os = facereel::catalog::os_account().unwrap();
    let who = if os == "tmux-tester" {
        os.clone()
    } else {
        format!("tmux-tester (os: {os})")
    };
    assert_eq!(
        (
            a.field.as_str(),
            a.old.as_deref(),
            a.new.as_deref(),
            a.who.as_str()
        ),
        ("label", Some("open"), Some("closed"), who.as_str())
    );
}

/// A small seeded generator for the property tests (xorshift64*), so a
/// failing case is reproduced by its seed.
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            0
        } else {
            self.next() % n
        }
    }
    fn pick<'a, T>(&mut self, v: &'a [T]) -> &'a T {
        &v[self.below(v.len() as u64) as usize]
    }
    fn chance(&mut self, pct: u64) -> bool {
        self.below(100) < pct
    }
}

/// Names a catalog may hold: long ones, non-ASCII ones, wide ones, and
/// ones with terminal control sequences in them.
const HOSTILE: &[&str] = &[
    "ana",
    "Zoë-Łukasz",
    "李小龍",
    "🙂🙂🙂",
    "a\u{1b}[31mred\u{1b}[0m",
    "tab\there",
    "line\nbreak",
    "e\u{301}\u{301}\u{301}",
    "x",
];

fn hostile(r: &mut Rng) -> String {
    let base = r.pick(HOSTILE).to_string();
    if r.chance(20) {
        base.repeat(40)
    } else {
        base
    }
}

fn probe(r: &mut Rng) -> facereel::media::Probe {
    let rat = |num, den| facereel::media::Rational { num, den };
    let (w, h) = *r.pick(&[(640, 360), (176, 144), (1920, 1080), (360, 640), (1, 1)]);
    facereel::media::Probe {
        container: "mov,mp4,m4a,3gp,3g2,mj2".into(),
        codec: "h264".into(),
        width: w,
        height: h,
        rotation: *r.pick(&[0, 0, 90]),
        duration_s: 10.0,
        avg_fps: rat(30, 1),
        real_fps: rat(30, 1),
        vfr: false,
        frames: 300,
        time_base: rat(1, 15360),
    }
}

/// A random catalog: the decoded real-footage sample, or an empty one, with
/// clips added of every status (pending, failed, decoded with and without
/// faces), hostile names, sided labels, and random trims, exclusions and
/// relabels on top.
fn random_catalog(r: &mut Rng, faces: &[facereel::face::record::FaceRecord]) -> tempfile::TempDir {
    use facereel::catalog::NewClip;
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("facereel.db");
    if r.chance(25) {
        let set = facereel::labels::LabelSet::default_set().unwrap();
        let cat = Catalog::create(&db, &set).unwrap();
        if r.chance(50) {
            return dir;
        }
        cat.add_session("day1", "2026-12-12", "", None).unwrap();
    } else {
        std::fs::copy(sample(), &db).unwrap();
    }
    let cat = Catalog::open(&db).unwrap();
    let labels: Vec<String> = cat.labels().names().iter().map(|s| s.to_string()).collect();
    for _ in 0..r.below(6) {
        // Names the catalog refuses are fine: what it takes is drawn.
        let _ = cat.add_actor(&hostile(r), &hostile(r));
    }
    let actors: Vec<String> = cat.actors().unwrap().into_iter().map(|a| a.name).collect();
    let session = cat.sessions().unwrap()[0].name.clone();
    if !actors.is_empty() {
        for n in 0..r.below(8) {
            let label = r.pick(&labels).clone();
            let side =
                cat.labels().get(&label).unwrap().sided.then(|| {
                    *r.pick(&[facereel::labels::Side::Left, facereel::labels::Side::Right])
                });
            let added = cat.add_clip(&NewClip {
                sha256: format!("{:064x}", r.next() as u128 * 7 + n as u128),
                path: format!("/nonexistent/{}.mp4", hostile(r)),
                size: 1000,
                probe: probe(r),
                actor: r.pick(&actors).clone(),
                session: session.clone(),
                label,
                side,
                take: hostile(r),
                seg_from: 0.0,
                seg_to: None,
            });
            let Ok(facereel::catalog::NewOutcome::Added(id)) = added else {
                continue;
            };
            match r.below(3) {
                0 => {}
                1 => cat.mark_failed(id, &hostile(r)).unwrap(),
                _ => {
                    let n = r.below(400) as u32;
                    let mut w = cat.frame_writer(id).unwrap();
                    for i in 0..n {
                        w.push(facereel::catalog::FrameRow {
                            idx: i,
                            src_pts: i as i64 * 512,
                            src_time: i as f64 / 30.0,
                        })
                        .unwrap();
                        if !faces.is_empty() && r.chance(70) {
                            let face = r.chance(80).then(|| r.pick(faces).clone());
                            w.push_face(i, face).unwrap();
                        }
                    }
                    w.commit().unwrap();
                }
            }
        }
    }
    // Edits on whatever is there: trims (beyond the clip's end too),
    // exclusions, relabels.
    let clips = cat.clips(&Default::default()).unwrap();
    for _ in 0..r.below(10) {
        let Some(c) = clips.get(r.below(clips.len() as u64) as usize) else {
            break;
        };
        let n = c.frame_count.max(1) as u64 + 20;
        match r.below(3) {
            0 => {
                let a = r.chance(70).then(|| r.below(n) as u32);
                let b = r.chance(70).then(|| r.below(n) as u32);
                let _ = cat.set_trim(c.id, a, b, "prop");
            }
            1 => {
                let a = r.below(n) as u32;
                let b = a + r.below(40) as u32;
                let _ = cat.add_exclusion(c.id, a, b, &hostile(r), "prop");
            }
            _ => {
                let label = r.pick(&labels).clone();
                let side = cat
                    .labels()
                    .get(&label)
                    .unwrap()
                    .sided
                    .then_some(facereel::labels::Side::Left);
                let _ = cat.set_label(c.id, &label, side, "prop");
            }
        }
    }
    dir
}

/// The screen's cells hold no control character: stored text never reaches
/// the terminal as an escape sequence.
fn assert_clean(s: &str, what: &str) {
    assert!(
        !s.chars().any(|c| c.is_control() && c != '\n'),
        "{what}: a control character reached the screen:\n{s}"
    );
}

#[test]
fn property_random_catalogs_draw_every_view_at_random_sizes_without_panic() {
    let faces: Vec<_> = Catalog::open(sample())
        .unwrap()
        .faces(1, 0, 40)
        .unwrap()
        .into_iter()
        .filter_map(|f| f.record)
        .collect();
    assert!(!faces.is_empty(), "the sample has faces to copy");
    let keys_pool: Vec<KeyCode> = "jklhHLgGnNXzdmx[]Tuw o2345?"
        .chars()
        .map(KeyCode::Char)
        .chain([
            KeyCode::Enter,
            KeyCode::Esc,
            KeyCode::PageDown,
            KeyCode::PageUp,
            KeyCode::Tab,
            KeyCode::Down,
        ])
        .collect();
    for seed in 0..14 {
        let mut r = Rng::new(seed);
        let dir = random_catalog(&mut r, &faces);
        let db = dir.path().join("facereel.db");
        let mut d = driver(&db);
        for step in 0..6 {
            let view = *r.pick(&["1", "2", "3", "4", "?"]);
            keys(&mut d, view);
            if view == "2" && r.chance(60) {
                for _ in 0..r.below(4) {
                    key(&mut d, KeyCode::Down);
                }
                key(&mut d, KeyCode::Enter);
            }
            for _ in 0..r.below(6) {
                let k = *r.pick(&keys_pool);
                key(&mut d, k);
                // A prompt takes typed text, then goes.
                if d.app.prompt.is_some() {
                    keys(&mut d, &hostile(&mut r));
                    key(&mut d, *r.pick(&[KeyCode::Enter, KeyCode::Esc]));
                    if d.app.prompt.is_some() {
                        key(&mut d, KeyCode::Esc);
                    }
                }
            }
            for _ in 0..3 {
                let (w, h) = (20 + r.below(281) as u16, 6 + r.below(95) as u16);
                let s = screen(&mut d, w, h);
                assert_eq!(s.lines().count(), h as usize, "seed {seed} step {step}");
                assert_clean(&s, &format!("seed {seed} step {step} at {w}x{h}"));
            }
        }
    }
}

/// The sample catalog with a trim and an exclusion on every clip: the
/// catalog the Overview once could not draw.
fn trimmed_and_excluded() -> (tempfile::TempDir, PathBuf) {
    let (dir, db) = copy();
    let env = Env { dir };
    for clip in ["1", "2", "3"] {
        env.ok(&["trim", clip, "--in", "3", "--out", "40"]);
        env.ok(&["exclude", clip, "10", "12", "--reason", "blink"]);
    }
    let Env { dir } = env;
    (dir, db)
}

#[test]
fn real_footage_trimmed_and_excluded_catalog_draws_every_view() {
    let (_dir, db) = trimmed_and_excluded();
    let mut d = driver(&db);
    let s = screen(&mut d, 80, 24);
    // The face stage counts against every decoded frame, trimmed ones too.
    let st = &d.app.data.status;
    assert!(st.face_frames <= st.decoded_frames, "{st:?}");
    assert!(st.frames < st.decoded_frames, "{st:?}");
    assert!(
        s.contains(&format!("{}/{}", st.face_frames, st.decoded_frames)),
        "{s}"
    );
    insta::assert_snapshot!("overview_trimmed_excluded_80x24", s);
    for v in ["2", "3", "4", "?"] {
        keys(&mut d, v);
        if v == "2" {
            key(&mut d, KeyCode::Enter);
        }
        for (w, h) in [(40, 12), (80, 24), (160, 48)] {
            assert_eq!(screen(&mut d, w, h).lines().count(), h as usize);
        }
    }
}

#[test]
fn real_footage_review_follows_trims_and_exclusions_and_jumps_by_run() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2");
    key(&mut d, KeyCode::Enter);
    // Eyes shut under `open`: nearly every frame disagrees.
    keys(&mut d, "o");
    let before = d.app.review();
    let dis = |r: &[Review]| r.iter().filter(|x| **x == Review::Disagrees).count();
    let n0 = dis(&before);
    assert!(n0 > 50, "{before:?}");
    // Exclude frames 20..=29 and trim off the last 10 frames: those are no
    // longer counted, nor marked, nor stopped at.
    let cat = Catalog::open(&db).unwrap();
    cat.add_exclusion(1, 20, 29, "hand over the face", "t")
        .unwrap();
    cat.set_trim(1, None, Some(49), "t").unwrap();
    d.refresh_if_changed();
    let after = d.app.review();
    for i in (20..30).chain(50..60) {
        assert_ne!(after[i], Review::Disagrees, "frame {i} still counted");
    }
    let aside = after.iter().filter(|x| **x == Review::SetAside).count();
    assert_eq!(dis(&after) + aside, n0);
    let s = screen(&mut d, 120, 30);
    assert!(
        s.contains(&format!("{} disagree ({aside} excluded)", dis(&after))),
        "{s}"
    );
    // n jumps over a whole run to the start of the next one, N back.
    let first = after.iter().position(|x| *x == Review::Disagrees).unwrap() as u32;
    keys(&mut d, "g");
    if first > 0 {
        keys(&mut d, "n");
    }
    assert_eq!(d.app.player.as_ref().unwrap().frame, first);
    keys(&mut d, "n");
    let second = d.app.player.as_ref().unwrap().frame as usize;
    let end = (first as usize..)
        .take_while(|&i| after.get(i) == Some(&Review::Disagrees))
        .last()
        .unwrap();
    assert!(second > end + 1, "n stopped inside a run at {second}");
    assert_eq!(after[second], Review::Disagrees);
    assert!(after[end + 1..second]
        .iter()
        .all(|x| *x != Review::Disagrees));
    keys(&mut d, "N");
    assert_eq!(d.app.player.as_ref().unwrap().frame, first);
}

#[test]
fn real_footage_a_partial_clip_can_disagree() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2");
    key(&mut d, KeyCode::Enter);
    // `partial` aims at 0.5 with a tolerance of 0.25: fully shut eyes
    // (the closed stretch) are outside it.
    keys(&mut d, "p");
    let n = d
        .app
        .review()
        .iter()
        .filter(|x| **x == Review::Disagrees)
        .count();
    assert!(
        n > 30,
        "only {n} of 60 shut-eye frames disagree with partial"
    );
    let set = facereel::labels::LabelSet::default_set().unwrap();
    assert_eq!(set.tolerance("partial", 0.5), 0.25);
    assert_eq!(set.tolerance("open", 0.0), 0.5);
}

/// The style of the first cell of `text` on the screen.
fn style_of(d: &mut Driver, w: u16, h: u16, text: &str) -> ratatui::style::Style {
    let mut t = Terminal::new(TestBackend::new(w, h)).unwrap();
    for _ in 0..2 {
        t.draw(|f| view::draw(f, &mut d.app)).unwrap();
        d.after_draw();
    }
    let buf = t.backend().buffer();
    for y in 0..h {
        let line: String = (0..w).map(|x| buf[(x, y)].symbol().to_string()).collect();
        if let Some(byte) = line.find(text) {
            let x = line[..byte].chars().count() as u16;
            return buf[(x, y)].style();
        }
    }
    panic!("{text:?} is not on the screen");
}

#[test]
fn real_footage_no_disagreement_is_not_drawn_as_an_alarm() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2jj");
    key(&mut d, KeyCode::Enter);
    // single_face.mp4 under `open`: what disagrees (a blink) is excluded
    // run by run with n and X, until nothing does.
    assert_eq!(d.app.player.as_ref().unwrap().clip, 3);
    keys(&mut d, "g");
    for _ in 0..20 {
        let r = d.app.review();
        if !r.contains(&Review::Disagrees) {
            break;
        }
        let at = d.app.player.as_ref().unwrap().frame as usize;
        if r[at] != Review::Disagrees {
            keys(&mut d, "n");
        }
        keys(&mut d, "X");
    }
    let r = d.app.review();
    assert!(!r.contains(&Review::Disagrees), "{r:?}");
    let aside = r.iter().filter(|x| **x == Review::SetAside).count();
    let st = style_of(&mut d, 120, 30, &format!("0 disagree ({aside} excluded)"));
    assert_ne!(st.fg, Some(ratatui::style::Color::Red));
    keys(&mut d, "c");
    let st = style_of(&mut d, 120, 30, " disagree");
    assert_eq!(st.fg, Some(ratatui::style::Color::Red));
}

#[test]
fn real_footage_safer_edits_warn_undo_in_words_and_redo() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2j");
    key(&mut d, KeyCode::Enter);
    keys(&mut d, "lllll[L]");
    let trim = |db: &Path| {
        let c = Catalog::open(db).unwrap().clip(2).unwrap();
        (c.trim_in, c.trim_out)
    };
    assert_eq!(trim(&db), (Some(5), Some(35)));
    // An out point before the in point changes nothing, and says so.
    keys(&mut d, "gl]");
    assert_eq!(trim(&db), (Some(5), Some(35)));
    let m = d.app.message.clone().unwrap();
    assert!(m.contains("before the in point 5"), "{m}");
    // Undo says what came back; redo puts the edit back.
    keys(&mut d, "u");
    assert_eq!(trim(&db), (Some(5), None));
    assert_eq!(
        d.app.message.as_deref(),
        Some("undone: clip 2: restored trim 5..")
    );
    keys(&mut d, "U");
    assert_eq!(trim(&db), (Some(5), Some(35)));
    assert_eq!(d.app.message.as_deref(), Some("redone: clip 2: trim 5..35"));
    d.dispatch(Msg::Key(KeyEvent::new(
        KeyCode::Char('r'),
        KeyModifiers::CONTROL,
    )));
    assert_eq!(d.app.message.as_deref(), Some("nothing to redo"));
    // The mark and the range x would exclude are on the timeline.
    keys(&mut d, "gm");
    keys(&mut d, "llllllllll");
    let s = screen(&mut d, 120, 30);
    assert!(s.contains('M'), "no mark on the timeline:\n{s}");
    // An empty reason asks again; esc cancels, nothing is stored.
    keys(&mut d, "x");
    key(&mut d, KeyCode::Enter);
    let p = d.app.prompt.as_ref().expect("the reason is asked again");
    assert!(p.note.as_deref().unwrap().contains("reason is needed"));
    key(&mut d, KeyCode::Esc);
    assert!(Catalog::open(&db)
        .unwrap()
        .exclusions(2)
        .unwrap()
        .is_empty());
    // Popups show their keys.
    keys(&mut d, "w");
    let s = screen(&mut d, 120, 30);
    assert!(s.contains("esc    cancel"), "{s}");
    key(&mut d, KeyCode::Esc);
    // An unknown key says so; esc leaves the player for the clips.
    keys(&mut d, "y");
    assert!(
        d.app.message.as_deref().unwrap().contains("does nothing"),
        "{:?}",
        d.app.message
    );
    key(&mut d, KeyCode::Esc);
    assert_eq!(d.app.view, View::Clips);
}

#[test]
fn real_footage_filter_matches_substrings_as_typed_and_keeps_the_edited_clip() {
    let (_dir, db) = copy();
    let mut d = driver(&db);
    keys(&mut d, "2/an");
    // Applied while typing, before enter.
    let ids: Vec<i64> = d.app.visible_clips().iter().map(|c| c.id).collect();
    assert_eq!(ids, vec![1, 2]);
    // Esc goes back to the filter before (none).
    key(&mut d, KeyCode::Esc);
    assert_eq!(d.app.visible_clips().len(), 3);
    // A prefix of a label.
    keys(&mut d, "/label=op");
    key(&mut d, KeyCode::Enter);
    let ids: Vec<i64> = d.app.visible_clips().iter().map(|c| c.id).collect();
    assert_eq!(ids, vec![2, 3]);
    // Relabelled out of the filter, the clip stays listed and selected, so
    // the next key edits it again and not its neighbour.
    assert_eq!(d.app.selected_clip().unwrap().id, 2);
    keys(&mut d, "c");
    assert_eq!(d.app.selected_clip().unwrap().id, 2);
    keys(&mut d, "p");
    assert_eq!(label_of(&db, 2).0, "partial");
    assert_eq!(label_of(&db, 3).0, "open");
    let s = screen(&mut d, 120, 20);
    assert!(s.contains("clip 2 kept"), "{s}");
}

#[test]
fn the_models_view_lists_each_file_once_and_names_repeats_by_path() {
    let (_dir, db) = copy();
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    std::fs::write(a.path().join("blink.onnx"), b"not a model").unwrap();
    std::fs::write(b.path().join("blink.onnx"), b"another").unwrap();
    std::fs::write(a.path().join("l2w.onnx"), b"not a model").unwrap();
    // The same folder twice, once through a `..` detour.
    let again = a.path().join("..").join(a.path().file_name().unwrap());
    let dirs = vec![a.path().to_path_buf(), again, b.path().to_path_buf()];
    let d = Driver::open_in(&db, Picker::halfblocks(), false, dirs).unwrap();
    let m = &d.app.data.models;
    assert_eq!(m.len(), 3, "{m:?}");
    let blinks: Vec<&str> = m
        .iter()
        .filter(|e| e.kind == "blink")
        .map(|e| e.name.as_str())
        .collect();
    assert_eq!(blinks.len(), 2);
    assert!(blinks.iter().all(|n| n.contains('/')), "{blinks:?}");
    assert!(m.iter().any(|e| e.kind == "l2w" && e.name == "l2w.onnx"));
}

#[test]
fn real_footage_zoom_and_landmark_toggle_change_the_picture() {
    use facereel::tui::state::Look;
    let cat = Catalog::open(sample()).unwrap();
    let faces = facereel::tui::worker::clip_faces(&cat, 3).unwrap();
    let region = facereel::tui::worker::face_region(&faces).unwrap();
    let mut p = facereel::tui::worker::Pictures::open(&cat, 3, faces).unwrap();
    let px = (120, 100);
    let whole = p.render_look(10, px, Look::default()).unwrap();
    let bare = p
        .render_look(
            10,
            px,
            Look {
                zoom: false,
                dots: false,
            },
        )
        .unwrap();
    let zoom = p
        .render_look(
            10,
            px,
            Look {
                zoom: true,
                dots: true,
            },
        )
        .unwrap();
    assert_eq!(whole.dimensions(), bare.dimensions());
    assert!(whole != bare, "the landmarks are not drawn");
    // The face region fills the panel's shape, and is not the whole frame.
    assert!(zoom.width() <= px.0 && zoom.height() <= px.1);
    assert!(
        zoom.width() == px.0 || zoom.height() == px.1,
        "{:?}",
        zoom.dimensions()
    );
    assert!(
        (zoom.width() as f32 / zoom.height() as f32 - 1.2).abs() < 0.1,
        "{:?}",
        zoom.dimensions()
    );
    assert!(
        region[2] - region[0] < 640.0 && region[3] - region[1] < 360.0,
        "{region:?}"
    );
}

/// The real binary in a private tmux server, `cmd` run through the shell.
struct TmuxTui {
    sock: PathBuf,
    target: String,
}

impl TmuxTui {
    fn start(dir: &Path, w: u16, h: u16, cmd: &str) -> TmuxTui {
        let session = format!("facereel-test-{}-{w}", std::process::id());
        let sock = dir.join("tmux.sock");
        let (ws, hs) = (w.to_string(), h.to_string());
        tmux(&[
            "-S",
            sock.to_str().unwrap(),
            "new-session",
            "-d",
            "-s",
            &session,
            "-x",
            &ws,
            "-y",
            &hs,
            cmd,
        ]);
        TmuxTui {
            sock,
            target: format!("{session}:0"),
        }
    }

    /// Wait until the pane shows `text`; the pane's text.
    fn pane(&self, text: &str) -> String {
        let t0 = Instant::now();
        loop {
            let o = Command::new("tmux")
                .args([
                    "-S",
                    self.sock.to_str().unwrap(),
                    "capture-pane",
                    "-p",
                    "-t",
                ])
                .arg(&self.target)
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
    }

    fn send(&self, k: &str) {
        tmux(&[
            "-S",
            self.sock.to_str().unwrap(),
            "send-keys",
            "-t",
            &self.target,
            k,
        ]);
    }
}

impl Drop for TmuxTui {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-S", self.sock.to_str().unwrap(), "kill-server"])
            .output();
    }
}

fn wait_for(file: &Path) -> String {
    let t0 = Instant::now();
    while !file.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(15),
            "the TUI did not exit"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(100));
    std::fs::read_to_string(file).unwrap()
}

#[test]
fn real_binary_in_a_terminal_opens_a_trimmed_and_excluded_catalog() {
    let (dir, db) = trimmed_and_excluded();
    let done = dir.path().join("exit");
    let cmd = format!(
        "{BIN} --db {} tui --images halfblocks; echo $? > {}",
        db.display(),
        done.display()
    );
    let t = TmuxTui::start(dir.path(), 80, 24, &cmd);
    t.pane("coverage");
    t.send("2");
    t.pane("clips: 3 of 3");
    t.send("Enter");
    let s = t.pane("disagree");
    assert!(s.contains("closed"), "{s}");
    t.send("q");
    assert_eq!(wait_for(&done).trim(), "0");
}

#[test]
#[cfg_attr(
    not(feature = "fault-hooks"),
    ignore = "needs the fault hooks: cargo test --features fault-hooks"
)]
fn real_binary_a_crash_restores_the_terminal_and_keeps_the_edits() {
    let (dir, db) = copy();
    let done = dir.path().join("exit");
    let stty = dir.path().join("stty");
    let cmd = format!(
        "{PANIC}=y {BIN} --db {db} tui --images halfblocks; echo $? > {done}.part; \
         stty -a > {stty}; mv {done}.part {done}; sleep 30",
        PANIC = facereel::tui::PANIC_KEY_ENV,
        db = db.display(),
        done = done.display(),
        stty = stty.display(),
    );
    let t = TmuxTui::start(dir.path(), 100, 30, &cmd);
    t.pane("coverage");
    t.send("2");
    t.pane("clips: 3 of 3");
    t.send("j");
    t.send("j");
    t.send("c");
    t.pane("clip 3: label closed");
    t.send("y");
    let code = wait_for(&done);
    assert_ne!(code.trim(), "0", "a crash exited 0");
    // The terminal is back in its normal mode: line editing and echo on.
    let modes = std::fs::read_to_string(&stty).unwrap();
    assert!(
        modes.contains(" icanon") && modes.contains(" echo "),
        "the terminal was left raw:\n{modes}"
    );
    let s = t.pane("internal error");
    assert!(s.contains("Every edit made before it is saved"), "{s}");
    assert_eq!(label_of(&db, 3).0, "closed");
}

//! Reliability on real catalogs and real files: a file that is not a catalog
//! is left byte for byte as it was; read commands never migrate; a forced
//! decode that is killed or interrupted keeps the earlier decode; errors say
//! what happened in words; replaced files, stills and link loops are caught;
//! two decodes share the work. Synthetic clips (FFmpeg's test patterns)
//! unless a test says otherwise.

use crate::common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// The file and any SQLite side files next to it.
fn snapshot(p: &Path) -> (Vec<u8>, bool, bool) {
    let side = |s: &str| PathBuf::from(format!("{}{s}", p.display())).exists();
    (std::fs::read(p).unwrap(), side("-wal"), side("-shm"))
}

fn foreign_db(p: &Path) {
    let c = rusqlite::Connection::open(p).unwrap();
    c.execute_batch(
        "CREATE TABLE notes(id INTEGER PRIMARY KEY, body TEXT);
         INSERT INTO notes(body) VALUES ('keep me'), ('and me');
         PRAGMA user_version = 4;",
    )
    .unwrap();
}

/// Every command, read or write, refuses a foreign SQLite file, an empty
/// file and a file of random bytes, naming it, and leaves it byte-identical
/// with no -wal or -shm beside it.
#[test]
fn files_that_are_not_catalogs_are_refused_and_left_byte_identical() {
    let env = Env::new();
    let foreign = env.path("other.db");
    foreign_db(&foreign);
    let empty = env.path("empty.db");
    std::fs::write(&empty, b"").unwrap();
    let noise = env.path("noise.db");
    let mut st = 99u64;
    let bytes: Vec<u8> = (0..20_000)
        .map(|_| {
            st ^= st << 13;
            st ^= st >> 7;
            st ^= st << 17;
            st as u8
        })
        .collect();
    std::fs::write(&noise, bytes).unwrap();
    let commands: &[&[&str]] = &[
        &["clips"],
        &["status"],
        &["audit"],
        &["actor", "list"],
        &["actor", "add", "zoe"],
        &["label", "1", "open"],
        &["decode"],
        &["migrate"],
        &["plan", "--min-takes", "3"],
    ];
    for (file, words) in [
        (&foreign, "not a facereel catalog"),
        (&empty, "empty file"),
        (&noise, "not a SQLite database"),
    ] {
        let before = snapshot(file);
        for args in commands {
            let o = env.cmd(args).env("FACEREEL_DB", file).output().unwrap();
            let e = stderr(&o);
            assert_eq!(
                o.status.code(),
                Some(1),
                "{args:?} on {}: {e}",
                file.display()
            );
            assert!(
                e.contains(words) && e.contains(&file.display().to_string()),
                "{args:?} on {}: {e}",
                file.display()
            );
            assert_eq!(
                snapshot(file),
                before,
                "{args:?} changed {}",
                file.display()
            );
        }
    }
}

/// An older catalog (schema v4, as made before catalogs had an
/// application id) is read by nothing and changed by no read command; the
/// first write command backs it up beside itself, then migrates it.
#[test]
fn read_commands_never_migrate_and_a_migration_backs_up_first() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("old.db");
    {
        let conn = facereel::catalog::create_at_version(&db, 4).unwrap();
        let set = facereel::labels::LabelSet::default_set().unwrap();
        conn.execute(
            "INSERT INTO meta VALUES ('label_set.json', ?1), ('plan.min_takes', '1')",
            [set.canonical_json()],
        )
        .unwrap();
        conn.execute_batch("INSERT INTO actors(name) VALUES ('ana');")
            .unwrap();
    }
    let run = |args: &[&str]| {
        std::process::Command::new(BIN)
            .args(args)
            .env("FACEREEL_DB", &db)
            .output()
            .unwrap()
    };
    let before = snapshot(&db);
    for args in [&["clips"][..], &["status"], &["actor", "list"], &["audit"]] {
        let o = run(args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert!(
            e.contains("schema version 4") && e.contains("migrate"),
            "{e}"
        );
        assert_eq!(snapshot(&db).0, before.0, "{args:?} changed the catalog");
    }
    let o = run(&["migrate"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let backup = dir.path().join("old.db.v4.bak");
    assert!(
        stderr(&o).contains(&backup.display().to_string()),
        "{}",
        stderr(&o)
    );
    // The backup is the old catalog: v4, no application id, the same actor.
    let b = rusqlite::Connection::open(&backup).unwrap();
    let (v, app): (u32, i32) = b
        .query_row(
            "SELECT * FROM pragma_user_version, pragma_application_id",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert_eq!((v, app), (4, 0));
    let name: String = b
        .query_row("SELECT name FROM actors", [], |r| r.get(0))
        .unwrap();
    assert_eq!(name, "ana");
    let cat = facereel::catalog::Catalog::open_read(&db).unwrap();
    assert_eq!(
        cat.schema_version().unwrap(),
        facereel::catalog::schema::CURRENT
    );
    assert_eq!(cat.actors().unwrap().len(), 1);
    drop(cat);
    // Now the read commands work, and a second migrate has nothing to do.
    assert!(run(&["actor", "list"]).status.success());
    let o = run(&["migrate"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("nothing to do"));
    assert!(!dir.path().join("old.db.v5.bak").exists());
}

/// `backup FILE` writes a catalog that opens as one, with the same rows;
/// it refuses to overwrite a file.
#[test]
fn backup_writes_a_checked_copy_and_never_overwrites() {
    let env = Env::new();
    let copy = env.path("copy.db");
    let out = env.ok(&["backup", copy.to_str().unwrap()]);
    assert!(out.contains("integrity ok"), "{out}");
    let actors = std::process::Command::new(BIN)
        .args(["actor", "list", "--json"])
        .env("FACEREEL_DB", &copy)
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&actors.stdout).unwrap();
    assert_eq!(v.as_array().unwrap().len(), 2);
    let o = env.run(&["backup", copy.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("already exists"), "{}", stderr(&o));
}

/// Start `decode --force 1`, wait until it has started, then signal it.
fn signal_forced_decode(env: &Env, signal: i32) -> std::process::Output {
    use std::io::{BufRead, BufReader, Read};
    let mut child = env
        .cmd(&["decode", "--force", "--no-faces", "1"])
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        assert!(
            err.read_line(&mut line).unwrap() > 0,
            "decode ended: {seen}"
        );
        seen.push_str(&line);
        if line.contains("started") {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(400));
    assert!(child.try_wait().unwrap().is_none(), "decode finished first");
    // SAFETY: sending a signal to our own child process.
    unsafe { libc::kill(child.id() as i32, signal) };
    let mut rest = String::new();
    err.read_to_string(&mut rest).unwrap();
    let mut out = child.wait_with_output().unwrap();
    out.stderr = format!("{seen}{rest}").into_bytes();
    out
}

/// A forced decode killed with SIGKILL or stopped with SIGINT, or failing on
/// a moved file, keeps the earlier decode whole: status, frame rows, trim.
#[test]
fn sigkill_sigint_and_failure_during_decode_force_keep_the_earlier_decode() {
    let env = Env::new();
    let p = long_clip(&env);
    env.import_take(p.to_str().unwrap(), "ana", "open");
    assert_eq!(env.json(&["decode", "--no-faces"])["ok"][0]["frames"], 1800);
    env.ok(&["trim", "1", "--in", "10", "--out", "1700"]);
    let check = |what: &str| {
        let c = &env.json(&["clips"])[0];
        assert_eq!(c["status"], "decoded", "{what}: {c}");
        assert_eq!(c["frame_count"], 1800, "{what}: {c}");
        assert_eq!(c["usable_frames"], 1691, "{what}: {c}");
        let f = env.json(&["frames", "1", "--from", "1790", "--limit", "100"]);
        assert_eq!(f.as_array().unwrap().len(), 10, "{what}");
    };

    let o = signal_forced_decode(&env, libc::SIGKILL);
    assert!(!o.status.success());
    check("after SIGKILL");

    let o = signal_forced_decode(&env, libc::SIGINT);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert!(
        e.contains("keeps its earlier decode (1800 frames)") && !e.contains("panicked"),
        "{e}"
    );
    check("after SIGINT");

    let moved = env.path("moved.mp4");
    std::fs::rename(&p, &moved).unwrap();
    let o = env.run(&["decode", "--force", "--no-faces", "1"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("relink") && e.contains("keeps its earlier decode"),
        "{e}"
    );
    check("after a failed forced decode");
}

/// `--json | head -c 100`: a closed standard output ends the command with
/// status 0 and nothing on standard error.
#[test]
fn a_closed_pipe_ends_quietly_with_status_0() {
    let env = Env::new();
    let q = env.path("short.mp4");
    synthetic(&q, "30", 3.0, "64x48");
    env.import_take(q.to_str().unwrap(), "ana", "open");
    env.ok(&["decode", "--no-faces"]);
    let mut fds = [0i32; 2];
    // SAFETY: pipe() fills the two descriptors; the read end is closed at
    // once, so the child's first write meets a pipe with no reader.
    let write_end = unsafe {
        assert_eq!(libc::pipe(fds.as_mut_ptr()), 0);
        libc::close(fds[0]);
        <std::fs::File as std::os::fd::FromRawFd>::from_raw_fd(fds[1])
    };
    for args in [
        &["frames", "1", "--json"][..],
        &["clips"],
        &["status", "--json"],
    ] {
        let o = env
            .cmd(args)
            .stdout(write_end.try_clone().unwrap())
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(0), "{args:?}: {}", stderr(&o));
        assert_eq!(stderr(&o), "", "{args:?}");
    }
}

/// Catalog errors name the file and say what to do: not a database,
/// damaged, a missing folder, a folder given as the catalog.
#[test]
fn catalog_errors_are_said_in_words() {
    let env = Env::new();
    // Damaged: pages after the header overwritten.
    let damaged = env.path("damaged.db");
    env.ok(&["backup", damaged.to_str().unwrap()]);
    let mut b = std::fs::read(&damaged).unwrap();
    assert!(b.len() > 4096 * 3);
    for x in &mut b[4096..] {
        *x = 0x5a;
    }
    std::fs::write(&damaged, b).unwrap();
    let o = env
        .cmd(&["actor", "list"])
        .env("FACEREEL_DB", &damaged)
        .output()
        .unwrap();
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("damaged") && e.contains("integrity_check") && e.contains("damaged.db"),
        "{e}"
    );
    // A missing folder for init, and a folder as --db.
    let missing = env.path("no/such/dir/c.db");
    let o = env
        .cmd(&["init"])
        .env("FACEREEL_DB", &missing)
        .output()
        .unwrap();
    let e = stderr(&o);
    assert!(
        e.contains("does not exist") && e.contains("mkdir -p"),
        "{e}"
    );
    let o = env
        .cmd(&["clips"])
        .env("FACEREEL_DB", env.dir.path())
        .output()
        .unwrap();
    let e = stderr(&o);
    assert!(e.contains("is a folder"), "{e}");
    assert!(!e.contains("Error code"), "{e}");
}

/// A tmpfs of `size`, mounted for the life of the value (root only).
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: PathBuf, size: &str) -> Option<Tmpfs> {
        std::fs::create_dir_all(&at).unwrap();
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&at)
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Tmpfs(at))
    }

    fn remount(&self, opts: &str) {
        let s = std::process::Command::new("mount")
            .args(["-o", &format!("remount,{opts}")])
            .arg(&self.0)
            .status()
            .unwrap();
        assert!(s.success());
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg(&self.0).status();
    }
}

/// A catalog on read-only media (a tmpfs remounted read-only) is read by
/// every read command; a write command says it is read-only, in words.
/// Skipped, saying so, where tmpfs cannot be mounted (not root).
#[test]
fn a_catalog_on_read_only_media_is_readable() {
    let env = Env::new();
    let q = env.path("short.mp4");
    synthetic(&q, "30", 2.0, "64x48");
    env.import_take(q.to_str().unwrap(), "ana", "open");
    env.ok(&["decode", "--no-faces"]);
    let Some(fs) = Tmpfs::mount(env.path("ro"), "8m") else {
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    };
    let db = fs.0.join("facereel.db");
    // A plain copy, as onto a stick: in WAL mode like every catalog, with
    // no -wal or -shm beside it (the last connection removed them).
    std::fs::copy(env.db(), &db).unwrap();
    assert_eq!(std::fs::read(&db).unwrap()[18], 2, "WAL mode");
    fs.remount("ro");
    let before = snapshot(&db);
    let run = |args: &[&str]| env.cmd(args).env("FACEREEL_DB", &db).output().unwrap();
    for args in [
        &["clips", "--json"][..],
        &["status"],
        &["frames", "1"],
        &["audit"],
    ] {
        let o = run(args);
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    }
    let clips: serde_json::Value =
        serde_json::from_slice(&run(&["clips", "--json"]).stdout).unwrap();
    assert_eq!(clips[0]["frame_count"], 60);
    let o = run(&["label", "1", "closed"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("read-only") && e.contains("facereel.db"), "{e}");
    assert!(!e.contains("Error code"), "{e}");
    assert_eq!(snapshot(&db), before);
}

/// A disk that fills during a decode (the catalog on a small tmpfs) leaves
/// the clip pending, not failed; the report says why; once there is room a
/// plain `decode` finishes it. Skipped, saying so, where tmpfs cannot be
/// mounted.
#[test]
fn a_full_disk_leaves_the_clip_pending_and_the_next_decode_does_it() {
    let env = Env::new();
    let Some(fs) = Tmpfs::mount(env.path("small"), "1m") else {
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    };
    let db = fs.0.join("facereel.db");
    let run = |args: &[&str]| env.cmd(args).env("FACEREEL_DB", &db).output().unwrap();
    for args in [
        &["init"][..],
        &["actor", "add", "ana"],
        &["session", "add", "day1"],
    ] {
        assert!(run(args).status.success());
    }
    let q = env.path("clip.mp4");
    synthetic(&q, "30", 200.0, "32x32");
    let o = run(&[
        "import",
        q.to_str().unwrap(),
        "--actor",
        "ana",
        "--session",
        "day1",
        "--label",
        "open",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Fill the disk up to a few pages.
    let filler = fs.0.join("filler");
    let free = {
        let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
        let c = std::ffi::CString::new(fs.0.to_str().unwrap()).unwrap();
        // SAFETY: statvfs fills `s`.
        assert_eq!(unsafe { libc::statvfs(c.as_ptr(), &mut s) }, 0);
        s.f_bavail as u64 * s.f_frsize as u64
    };
    std::fs::write(&filler, vec![0u8; free.saturating_sub(96 * 1024) as usize]).unwrap();
    let o = run(&["decode", "--no-faces"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(e.contains("is full"), "{e}");
    assert!(String::from_utf8_lossy(&o.stdout).contains("left to retry"));
    assert!(!e.contains("Error code"), "{e}");
    std::fs::remove_file(&filler).unwrap();
    let clips: serde_json::Value =
        serde_json::from_slice(&run(&["clips", "--json"]).stdout).unwrap();
    assert_eq!(clips[0]["status"], "pending", "{clips}");
    let o = run(&["decode", "--no-faces", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["ok"][0]["frames"], 6000);
    drop(fs);
}

/// A file replaced by other content of the same size is refused on decode
/// (pointing to relink) and the clip keeps its decode; a file only touched
/// (same content, new time) is hashed once and used; relink finds the
/// original by content.
#[test]
fn a_replaced_file_of_the_same_size_is_refused_and_relink_finds_the_original() {
    let env = Env::new();
    let a = env.path("a.mp4");
    let b = env.path("b.mp4");
    synthetic(&a, "30", 1.0, "64x48");
    synthetic(&b, "30", 1.0, "33x17");
    let (la, lb) = (
        std::fs::metadata(&a).unwrap().len(),
        std::fs::metadata(&b).unwrap().len(),
    );
    env.import_take(a.to_str().unwrap(), "ana", "open");
    env.ok(&["decode", "--no-faces"]);
    let keep = env.path("keep");
    std::fs::create_dir(&keep).unwrap();
    std::fs::rename(&a, keep.join("a.mp4")).unwrap();
    // b padded to a's size (MP4 ignores trailing bytes), in a's place.
    let mut bytes = std::fs::read(&b).unwrap();
    assert!(lb < la, "{lb} {la}");
    bytes.resize(la as usize, 0);
    std::fs::write(&a, &bytes).unwrap();
    let o = env.run(&["decode", "--force", "--no-faces", "1"]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("not the file that was imported") && e.contains("relink"),
        "{e}"
    );
    assert_eq!(env.json(&["clips"])[0]["frame_count"], 30);
    let png = env.path("f.png");
    let o = env.run(&["show", "1:0", "--png", png.to_str().unwrap()]);
    assert!(
        stderr(&o).contains("not the file that was imported"),
        "{}",
        stderr(&o)
    );
    assert!(!png.exists());
    // relink sees the replaced file as lost and finds the original by content.
    let out = env.json(&["relink", keep.to_str().unwrap()]);
    assert_eq!(out["relinked"].as_array().unwrap().len(), 1, "{out}");
    env.ok(&["decode", "--force", "--no-faces", "1"]);
    // Touched only: same bytes, a new modification time.
    let moved = keep.join("a.mp4");
    let f = std::fs::File::options().append(true).open(&moved).unwrap();
    f.set_modified(std::time::SystemTime::now() + Duration::from_secs(5))
        .unwrap();
    drop(f);
    env.ok(&["decode", "--force", "--no-faces", "1"]);
}

/// A JPEG named .mp4 and a one-picture file are refused as takes unless
/// `--allow-stills` is given.
#[test]
fn stills_are_refused_as_takes_unless_allowed() {
    let env = Env::new();
    let still = env.path("still.mp4");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc2=size=64x48",
        "-frames:v",
        "1",
        "-f",
        "image2",
        "-c:v",
        "mjpeg",
        still.to_str().unwrap(),
    ]);
    let args = [
        "import",
        still.to_str().unwrap(),
        "--actor",
        "ana",
        "--session",
        "day1",
        "--label",
        "closed",
    ];
    let o = env.run(&args);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{e}");
    assert!(
        e.contains("still picture") && e.contains("--allow-stills"),
        "{e}"
    );
    assert_eq!(env.json(&["clips"]).as_array().unwrap().len(), 0);
    let one = env.path("one.mp4");
    synthetic(&one, "30", 1.0 / 30.0, "64x48");
    let o = env.run(&[
        "import",
        one.to_str().unwrap(),
        "--actor",
        "ana",
        "--session",
        "day1",
        "--label",
        "closed",
    ]);
    assert!(stderr(&o).contains("still picture"), "{}", stderr(&o));
    let mut allowed = args.to_vec();
    allowed.push("--allow-stills");
    env.ok(&allowed);
    assert_eq!(env.json(&["clips"]).as_array().unwrap().len(), 1);
}

/// A link to the parent folder and a link to the folder itself: the import
/// ends, takes the one video once, and says links were not followed; with
/// `--follow-links` each folder is still visited once.
#[test]
fn a_symlink_loop_ends_and_each_file_is_taken_once() {
    let env = Env::new();
    let top = env.path("takes");
    let sub = top.join("sub");
    std::fs::create_dir_all(&sub).unwrap();
    synthetic(&sub.join("ana_open_1.mp4"), "30", 1.0, "64x48");
    std::os::unix::fs::symlink(&top, sub.join("up")).unwrap();
    std::os::unix::fs::symlink(".", sub.join("self")).unwrap();
    for follow in [false, true] {
        let mut args = vec![
            "import",
            top.to_str().unwrap(),
            "--session",
            "day1",
            "--pattern",
            "{actor}_{label}_{take}",
            "--json",
        ];
        if follow {
            args.push("--follow-links");
        }
        let mut child = env
            .cmd(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let started = std::time::Instant::now();
        while child.try_wait().unwrap().is_none() {
            if started.elapsed() > Duration::from_secs(20) {
                child.kill().unwrap();
                panic!("import did not end (follow_links {follow})");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let o = child.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["ok"].as_array().unwrap().len(), 1, "follow {follow}: {v}");
        if !follow {
            assert!(
                stderr(&o).contains("2 links to folders not followed"),
                "{}",
                stderr(&o)
            );
        } else {
            assert!(stderr(&o).contains("reached twice"), "{}", stderr(&o));
        }
    }
    assert_eq!(env.json(&["clips"]).as_array().unwrap().len(), 1);
}

/// Stored free text with escape sequences and newlines (a take, from a
/// plan) is shown escaped: no ESC byte reaches the terminal, one line per clip.
#[test]
fn hostile_free_text_is_escaped_on_the_terminal() {
    let env = Env::new();
    let q = env.path("q.mp4");
    synthetic(&q, "30", 1.0, "64x48");
    let plan = env.path("plan.csv");
    std::fs::write(
        &plan,
        "path,actor,session,label,take\nq.mp4,ana,day1,open,\"=HYPERLINK(1)\x1b[2J\nnext\"\n",
    )
    .unwrap();
    env.ok(&["import", "--plan", plan.to_str().unwrap()]);
    let out = env.ok(&["clips"]);
    assert!(!out.contains('\x1b'), "{out:?}");
    assert_eq!(out.lines().count(), 2, "{out:?}");
    assert!(out.contains("\\e[2J\\nnext"), "{out:?}");
    // JSON keeps the exact text.
    assert_eq!(
        env.json(&["clips"])[0]["take"],
        "=HYPERLINK(1)\x1b[2J\nnext"
    );
}

/// Hints quote what they paste and never suggest a name `actor add` refuses;
/// a newline in a file name stays on the error's one line.
#[test]
fn hints_are_quoted_and_only_suggest_accepted_names() {
    let env = Env::new();
    let q = env.path("q.mp4");
    synthetic(&q, "30", 1.0, "64x48");
    let o = env.run(&[
        "import",
        q.to_str().unwrap(),
        "--actor",
        "$(touch pwned)",
        "--session",
        "day1",
        "--label",
        "open",
    ]);
    let e = stderr(&o);
    assert!(
        e.contains("cannot be registered") && !e.contains("actor add $("),
        "{e}"
    );
    let o = env.run(&[
        "import",
        q.to_str().unwrap(),
        "--actor",
        "zoe",
        "--session",
        "day1",
        "--label",
        "open",
    ]);
    assert!(
        stderr(&o).contains("`facereel actor add zoe`"),
        "{}",
        stderr(&o)
    );
    let odd = env.path("odd\nname.mp4");
    std::fs::write(&odd, b"not a video").unwrap();
    let o = env.run(&[
        "import",
        odd.to_str().unwrap(),
        "--actor",
        "ana",
        "--session",
        "day1",
        "--label",
        "open",
    ]);
    let e = stderr(&o);
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "{e}");
    assert!(lines[0].contains("odd\\nname.mp4"), "{e}");
}

/// `init --labels` refuses a key the TUI reserves; `labels set` replaces the
/// set under the same rules with an audit row, and refuses a set that lacks
/// a label in use, changing nothing.
#[test]
fn reserved_keys_are_refused_at_init_and_labels_set_migrates_with_an_audit_row() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    let toml = facereel::labels::DEFAULT_TOML;
    std::fs::write(&bad, toml.replace("key = \"c\"", "key = \"q\"")).unwrap();
    let db = dir.path().join("c.db");
    let o = std::process::Command::new(BIN)
        .args(["init", "--labels", bad.to_str().unwrap()])
        .env("FACEREEL_DB", &db)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("TUI"), "{}", stderr(&o));
    assert!(!db.exists());

    let env = Env::new();
    let q = env.path("q.mp4");
    synthetic(&q, "30", 1.0, "64x48");
    env.import_take(q.to_str().unwrap(), "ana", "closed");
    let renamed = env.path("renamed.toml");
    std::fs::write(&renamed, toml.replace("key = \"c\"", "key = \"e\"")).unwrap();
    let out = env.ok(&["labels", "set", renamed.to_str().unwrap()]);
    assert!(out.contains("replaces"), "{out}");
    let shown = env.json(&["labels", "show"]);
    assert_eq!(shown["labels"][0]["key"], "e");
    let audit = env.json(&["audit"]);
    assert!(
        audit
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["field"] == "label_set"),
        "{audit}"
    );
    let lacking = env.path("lacking.toml");
    std::fs::write(
        &lacking,
        toml.replace("name = \"closed\"", "name = \"shut\""),
    )
    .unwrap();
    let o = env.run(&["labels", "set", lacking.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("\"closed\""), "{}", stderr(&o));
    assert_eq!(env.json(&["labels", "show"])["labels"][0]["key"], "e");
    let reserved = env.path("reserved.toml");
    std::fs::write(&reserved, toml.replace("key = \"c\"", "key = \"j\"")).unwrap();
    assert_eq!(
        env.run(&["labels", "set", reserved.to_str().unwrap()])
            .status
            .code(),
        Some(1)
    );
}

/// Two decodes started together share the pending clips: every clip is
/// decoded once, by one of them.
#[test]
fn two_decodes_at_once_share_the_pending_clips() {
    let env = Env::new();
    for i in 0..6 {
        let p = env.path(&format!("c{i}.mp4"));
        quick_clip(&p, "320x180", 10 + i);
        env.import_take(p.to_str().unwrap(), "ana", "open");
    }
    let spawn = || {
        env.cmd(&["decode", "--no-faces", "--json"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert!(
        a.status.success() && b.status.success(),
        "{}{}",
        stderr(&a),
        stderr(&b)
    );
    let ids = |o: &std::process::Output| -> Vec<i64> {
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v["ok"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["clip_id"].as_i64().unwrap())
            .collect()
    };
    let (ia, ib) = (ids(&a), ids(&b));
    let mut all: Vec<i64> = ia.iter().chain(&ib).copied().collect();
    all.sort();
    assert_eq!(all, vec![1, 2, 3, 4, 5, 6], "{ia:?} {ib:?}");
    assert!(
        !ia.is_empty() && !ib.is_empty(),
        "one decode did everything: {ia:?} {ib:?}"
    );
    let clips = env.json(&["clips", "--status", "decoded"]);
    assert_eq!(clips.as_array().unwrap().len(), 6);
}

/// The audit trail names the OS account beside a different `$USER`, and the
/// OS account alone when `$USER` and `$LOGNAME` are unset.
#[test]
fn audit_who_records_the_os_account() {
    let env = Env::new();
    let os = facereel::catalog::os_account().unwrap();
    env.cmd(&["plan", "--min-takes", "2"])
        .env("USER", "someone-else")
        .output()
        .unwrap();
    let o = env
        .cmd(&["plan", "--min-takes", "3"])
        .env_remove("USER")
        .env_remove("LOGNAME")
        .output()
        .unwrap();
    assert!(o.status.success());
    let audit = env.json(&["audit"]);
    let who: Vec<&str> = audit
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["field"] == "plan.min_takes")
        .map(|r| r["who"].as_str().unwrap())
        .collect();
    assert!(
        who.contains(&format!("someone-else (os: {os})").as_str()),
        "{who:?}"
    );
    assert!(who.contains(&os.as_str()), "{who:?}");
}

/// A character whose name holds an escape sequence and a newline is shown
/// escaped by `character validate` and `character show`.
#[test]
fn a_hostile_character_name_is_escaped_on_the_terminal() {
    let env = Env::new();
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/character-default.json"),
    )
    .unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["name"] = serde_json::Value::String("rig\u{1b}]0;owned\u{7}\nline".into());
    let p = env.path("hostile.json");
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    for cmd in ["validate", "show"] {
        let out = env.ok(&["character", cmd, p.to_str().unwrap()]);
        assert!(!out.contains('\u{1b}') && !out.contains('\u{7}'), "{out:?}");
        assert!(out.contains("rig\\e]0;owned\\u{7}\\nline"), "{out:?}");
    }
}

/// An empty folder, or one with no video file, says what was searched and
/// which extensions are taken, instead of a generic message.
#[test]
fn an_empty_folder_says_what_was_searched() {
    let env = Env::new();
    let dir = env.path("takes");
    std::fs::create_dir(&dir).unwrap();
    std::fs::write(dir.join("notes.txt"), b"x").unwrap();
    let o = env.run(&[
        "import",
        dir.to_str().unwrap(),
        "--actor",
        "ana",
        "--session",
        "day1",
        "--label",
        "open",
    ]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("no video files in") && e.contains("1 entries looked at") && e.contains(".mp4"),
        "{e}"
    );
}

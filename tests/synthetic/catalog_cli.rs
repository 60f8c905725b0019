//! The catalog through the real binary on temporary SQLite files: import by
//! flags, pattern and plan; bookkeeping; edits with audit; bad input;
//! relink; schema migration. Synthetic clips unless a test says real footage.

use crate::common;

use common::*;
use serde_json::Value;

fn clip_by_id(env: &Env, id: i64) -> Value {
    let clips = env.json(&["clips"]);
    clips
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["id"] == id)
        .cloned()
        .unwrap()
}

#[test]
fn db_flag_and_env_choose_the_catalog() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.db");
    let o = std::process::Command::new(BIN)
        .args(["--db", a.to_str().unwrap(), "init"])
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(a.exists());
    // A missing catalog is an error that says how to make one.
    let o = std::process::Command::new(BIN)
        .args(["status"])
        .env("FACEREEL_DB", dir.path().join("none.db"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("none.db") && err.contains("facereel init"),
        "{err}"
    );
}

#[test]
fn import_by_flags_pattern_and_plan_then_status_shows_coverage() {
    let env = Env::new();
    let clips = env.path("clips");
    std::fs::create_dir(&clips).unwrap();
    synthetic(&clips.join("ana_closed_01.mp4"), "30", 1.0, "96x64");
    synthetic(&clips.join("ana_wink-left_02.mp4"), "25", 1.0, "96x64");
    synthetic(&clips.join("bo_open_01.mp4"), "60", 1.0, "96x64");
    let take = env.path("long_take.mkv");
    synthetic(&take, "24", 4.0, "96x64");

    // A folder, file names read by a pattern (wink's side from the name).
    let o = env.run(&[
        "import",
        clips.to_str().unwrap(),
        "--session",
        "day1",
        "--pattern",
        "{actor}_{label}_{take}",
    ]);
    // ana_wink-left_02 does not fit {label} alone: the label would be "wink-left".
    assert_eq!(o.status.code(), Some(2));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("2 added, 0 already present, 1 failed"),
        "{out}"
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown label \"wink-left\""));
    assert_eq!(env.json(&["clips"]).as_array().unwrap().len(), 2);
    let o = env.run(&[
        "import",
        clips.join("ana_wink-left_02.mp4").to_str().unwrap(),
        "--session",
        "day1",
        "--pattern",
        "{actor}_{label}-{side}_{take}",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // Segments of one long take from a CSV plan.
    let plan = env.path("plan.csv");
    std::fs::write(&plan, "path,actor,session,label,from,to\nlong_take.mkv,bo,day1,puff,0,1.5\nlong_take.mkv,bo,day1,sneer,2,3.5\n").unwrap();
    env.ok(&["import", "--plan", plan.to_str().unwrap()]);
    let clips = env.json(&["clips"]);
    let clips = clips.as_array().unwrap();
    assert_eq!(clips.len(), 5);
    let wink = clips.iter().find(|c| c["label"] == "wink").unwrap();
    assert_eq!(wink["side"], "left");
    assert_eq!(wink["actor"], "ana");
    assert_eq!(wink["take"], "02");
    assert!(clips.iter().all(|c| c["status"] == "pending"));

    // Same content again: a no-op that says so.
    let again = env.ok(&["import", "--plan", plan.to_str().unwrap()]);
    assert!(again.contains("0 added, 2 already present"), "{again}");
    assert_eq!(env.json(&["clips"]).as_array().unwrap().len(), 5);

    env.ok(&["decode", "--no-faces"]);
    let clips = env.json(&["clips"]);
    let by_label = |l: &str| {
        clips
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["label"] == l)
            .unwrap()
            .clone()
    };
    assert_eq!(by_label("closed")["frame_count"], 30);
    assert_eq!(by_label("open")["frame_count"], 30); // 60 fps source, 1 s
    assert_eq!(by_label("puff")["frame_count"], 45); // 0-1.5 s of a 24 fps take
    assert_eq!(by_label("sneer")["frame_count"], 45);

    // Every frame carries its clip's label.
    let id = by_label("puff")["id"].as_i64().unwrap().to_string();
    let frames = env.json(&["frames", &id, "--limit", "1000"]);
    assert_eq!(frames.as_array().unwrap().len(), 45);
    assert!(frames
        .as_array()
        .unwrap()
        .iter()
        .all(|f| f["label"] == "puff"));

    let st = env.json(&["status", "--min-takes", "1"]);
    assert_eq!(st["coverage"]["ana"]["closed"]["clips"], 1);
    assert_eq!(st["coverage"]["ana"]["closed"]["frames"], 30);
    assert_eq!(st["coverage"]["bo"]["puff"]["frames"], 45);
    assert!((st["coverage"]["bo"]["puff"]["duration_s"].as_f64().unwrap() - 1.5).abs() < 1e-9);
    let missing: Vec<String> = st["missing"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| format!("{}/{}", m[0].as_str().unwrap(), m[1].as_str().unwrap()))
        .collect();
    assert!(missing.contains(&"ana/puff".to_string()));
    assert!(!missing.contains(&"ana/closed".to_string()));
    assert_eq!(missing.len(), 12 - 5);
    assert_eq!(st["clips_decoded"], 5);
    // A stricter plan: everything is missing one more take.
    let st = env.json(&["status", "--min-takes", "2"]);
    assert_eq!(st["missing"].as_array().unwrap().len(), 12);
    let text = env.ok(&["status"]);
    assert!(
        text.contains("MISSING") && text.contains("ana") && text.contains("decode: 5 decoded"),
        "{text}"
    );
}

#[test]
fn relabel_trim_and_exclusions_propagate_in_one_step_with_audit() {
    let env = Env::new();
    let f = env.path("a.mp4");
    synthetic(&f, "30", 2.0, "96x64");
    env.import_take(f.to_str().unwrap(), "ana", "open");
    env.ok(&["decode", "--no-faces"]);
    env.ok(&["label", "1", "wink", "--side", "right"]);
    let frames = env.json(&["frames", "1", "--limit", "100"]);
    assert!(frames
        .as_array()
        .unwrap()
        .iter()
        .all(|f| f["label"] == "wink" && f["side"] == "right"));
    // A sided label without a side, and an unknown label, are refused and change nothing.
    let o = env.run(&["label", "1", "wink"]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--side"));
    let o = env.run(&["label", "1", "smile"]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(
        !o.status.success() && err.contains("closed, open, wink, partial, puff, sneer"),
        "{err}"
    );
    assert_eq!(clip_by_id(&env, 1)["label"], "wink");

    env.ok(&["trim", "1", "--in", "5", "--out", "54"]);
    assert_eq!(clip_by_id(&env, 1)["usable_frames"], 50);
    env.ok(&["exclude", "1", "10", "19", "--reason", "blink"]);
    assert_eq!(clip_by_id(&env, 1)["usable_frames"], 40);
    let frames = env.json(&["frames", "1", "--limit", "100"]);
    let f = frames.as_array().unwrap();
    assert_eq!(f[4]["in_trim"], false);
    assert_eq!(f[5]["in_trim"], true);
    assert_eq!(f[10]["excluded"], true);
    assert_eq!(f[20]["excluded"], false);
    let ex = env.json(&["exclude", "1", "--list"]);
    let ex_id = ex[0]["id"].as_i64().unwrap().to_string();
    env.ok(&["exclude", "--remove", &ex_id]);
    env.ok(&["trim", "1", "--clear"]);
    assert_eq!(clip_by_id(&env, 1)["usable_frames"], 60);

    let audit = env.json(&["audit", "--clip", "1"]);
    let fields: Vec<&str> = audit
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["field"].as_str().unwrap())
        .collect();
    for want in [
        "label", "side", "trim_in", "trim_out", "exclude", "status", "clip.add",
    ] {
        assert!(fields.contains(&want), "audit lacks {want}: {fields:?}");
    }
    let label_row = audit
        .as_array()
        .unwrap()
        .iter()
        .find(|a| a["field"] == "label")
        .unwrap();
    assert_eq!(label_row["old"], "open");
    assert_eq!(label_row["new"], "wink");
    // $USER, with the OS account beside it when the two differ.
    let os = facereel::catalog::os_account().unwrap();
    let expected = if os == "tester" {
        "tester".to_string()
    } else {
        format!("tester (os: {os})")
    };
    assert_eq!(label_row["who"], expected.as_str());
}

#[test]
fn bad_inputs_fail_one_by_one_with_the_file_named_and_nothing_written() {
    let env = Env::new();
    let good = env.path("good.mp4");
    synthetic(&good, "30", 1.0, "96x64");
    std::fs::write(env.path("notes.mp4"), "these are not frames\n").unwrap();
    std::fs::write(env.path("empty.mp4"), "").unwrap();
    let bytes = std::fs::read(&good).unwrap();
    // Truncated: the index (moov) is at the end, so half a file has none.
    std::fs::write(env.path("half.mp4"), &bytes[..bytes.len() / 2]).unwrap();
    // Truncated after the index: the header promises frames that are not there.
    let fast = env.path("fast.mp4");
    ffmpeg(&[
        "-i",
        good.to_str().unwrap(),
        "-c",
        "copy",
        "-movflags",
        "+faststart",
        fast.to_str().unwrap(),
    ]);
    let fb = std::fs::read(&fast).unwrap();
    std::fs::write(env.path("fast_cut.mp4"), &fb[..fb.len() * 2 / 3]).unwrap();
    let plan = env.path("plan.csv");
    std::fs::write(
        &plan,
        "path,actor,session,label\nnotes.mp4,ana,day1,open\nempty.mp4,ana,day1,open\nhalf.mp4,ana,day1,open\n\
         fast_cut.mp4,ana,day1,open\nmissing.mp4,ana,day1,open\ngood.mp4,ana,day1,smile\ngood.mp4,zed,day1,open\n\
         good.mp4,ana,day1,open\n",
    )
    .unwrap();
    let o = env.run(&["import", "--plan", plan.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "partial failure exits 2");
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 7, "{err}");
    let expect = [
        ("notes.mp4", "cannot open it as media"),
        ("empty.mp4", "empty"),
        ("half.mp4", "cannot open"),
        ("fast_cut.mp4", "truncated"),
        ("missing.mp4", "cannot read the file"),
        ("good.mp4", "unknown label \"smile\""),
        ("good.mp4", "unknown actor \"zed\""),
    ];
    for ((file, cause), line) in expect.iter().zip(&lines) {
        assert!(
            line.contains(file) && line.contains(cause),
            "expected {file} / {cause} in: {line}"
        );
    }
    assert!(
        out.contains("1 added, 0 already present, 7 failed"),
        "{out}"
    );
    // Only the good row was written.
    let clips = env.json(&["clips"]);
    assert_eq!(clips.as_array().unwrap().len(), 1);
    assert!(clips[0]["path"].as_str().unwrap().ends_with("good.mp4"));

    // Damage inside the stream shows at decode: the clip fails with no frames, others go on.
    let corrupt = env.path("corrupt.mp4");
    let mut cb = std::fs::read(&fast).unwrap();
    let n = cb.len();
    for (k, off) in (n / 3..2 * n / 3).step_by(401).enumerate() {
        for j in 0..48 {
            cb[off + j] = (k * 31 + j * 7) as u8;
        }
    }
    std::fs::write(&corrupt, &cb).unwrap();
    env.import_take(corrupt.to_str().unwrap(), "bo", "open");
    let o = env.run(&["decode", "--no-faces"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(
        err.contains("corrupt.mp4") && err.contains("corrupt"),
        "{err}"
    );
    let clips = env.json(&["clips"]);
    let bad = clips
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["path"].as_str().unwrap().ends_with("corrupt.mp4"))
        .unwrap();
    assert_eq!(bad["status"], "failed");
    assert_eq!(bad["frame_count"], 0);
    let bad_id = bad["id"].as_i64().unwrap().to_string();
    assert_eq!(env.json(&["frames", &bad_id]).as_array().unwrap().len(), 0);
    let good = clips
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["path"].as_str().unwrap().ends_with("good.mp4"))
        .unwrap();
    assert_eq!(good["status"], "decoded");
    assert_eq!(good["frame_count"], 30);
}

#[test]
fn relink_finds_moved_files_by_content() {
    let env = Env::new();
    let f = env.path("take.mp4");
    synthetic(&f, "30", 1.0, "96x64");
    env.import_take(f.to_str().unwrap(), "ana", "closed");
    let moved = env.path("archive");
    std::fs::create_dir(&moved).unwrap();
    std::fs::rename(&f, moved.join("renamed.mp4")).unwrap();
    let o = env.run(&["decode", "--no-faces"]);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("relink"),
        "a missing file suggests relink"
    );
    let r = env.json(&["relink", moved.to_str().unwrap()]);
    assert_eq!(r["relinked"].as_array().unwrap().len(), 1);
    assert!(r["relinked"][0]["new"]
        .as_str()
        .unwrap()
        .ends_with("renamed.mp4"));
    env.ok(&["decode", "--retry-failed", "--no-faces"]);
    assert_eq!(clip_by_id(&env, 1)["frame_count"], 30);
}

#[test]
fn real_footage_sample_catalog_segments_and_second_actor() {
    // Real footage: py-feat's WolfgangLanger_Pexels.mp4 cut into closed and open, single_face.mp4 as a second actor.
    let env = Env::new();
    let w = real("WolfgangLanger_Pexels.mp4");
    let s = real("single_face.mp4");
    env.ok(&[
        "import",
        w.to_str().unwrap(),
        "--actor",
        "ana",
        "--session",
        "day1",
        "--label",
        "closed",
        "--from",
        "1.0",
        "--to",
        "5.8",
    ]);
    env.ok(&[
        "import",
        w.to_str().unwrap(),
        "--actor",
        "ana",
        "--session",
        "day1",
        "--label",
        "open",
        "--from",
        "6.5",
        "--to",
        "17.9",
    ]);
    env.import_take(s.to_str().unwrap(), "bo", "open");
    env.ok(&["decode", "--no-faces"]);
    assert_eq!(clip_by_id(&env, 1)["frame_count"], 144);
    assert_eq!(clip_by_id(&env, 2)["frame_count"], 342);
    assert_eq!(clip_by_id(&env, 3)["frame_count"], 72);
    // Frame 0 of the closed segment shows the source picture at or before 1.0 s on the grid.
    let f = env.json(&["frames", "1", "--limit", "2"]);
    let t = f[0]["src_time"].as_f64().unwrap();
    assert!((0.95..=1.05).contains(&t), "{t}");
}

#[test]
fn migration_from_schema_v1_keeps_data() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("old.db");
    {
        let conn = facereel::catalog::create_at_version(&db, 1).unwrap();
        let set = facereel::labels::LabelSet::default_set().unwrap();
        conn.execute_batch(&format!(
            "INSERT INTO meta VALUES ('label_set.name', 'default'), ('label_set.hash', '{}'), ('plan.min_takes', '1');
             INSERT INTO actors(name) VALUES ('ana');
             INSERT INTO sessions(name) VALUES ('day1');
             INSERT INTO media_files(sha256, path, size, probe) VALUES ('abc', '/x.mp4', 10,
               '{{\"container\":\"mp4\",\"codec\":\"h264\",\"width\":2,\"height\":2,\"rotation\":0,\"duration_s\":1.0,\"avg_fps\":{{\"num\":30,\"den\":1}},\"real_fps\":{{\"num\":30,\"den\":1}},\"vfr\":false,\"frames\":30,\"time_base\":{{\"num\":1,\"den\":30}}}}');
             INSERT INTO clips(file_id, actor_id, session_id, label, status, frame_count) VALUES (1, 1, 1, 'open', 'decoded', 2);
             INSERT INTO frames VALUES (1, 0, 0, 0.0, 'open', NULL), (1, 1, 1, 0.033, 'open', NULL);",
            set.hash()
        ))
        .unwrap();
        conn.execute(
            "INSERT INTO meta VALUES ('label_set.json', ?1)",
            [set.canonical_json()],
        )
        .unwrap();
        let v: u32 = conn
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap();
        assert_eq!(v, 1);
    }
    let cat = facereel::catalog::Catalog::open(&db).unwrap();
    assert_eq!(
        cat.schema_version().unwrap(),
        facereel::catalog::schema::CURRENT
    );
    let clips = cat.clips(&Default::default()).unwrap();
    assert_eq!(clips.len(), 1);
    assert_eq!(
        clips[0].usable_frames, 2,
        "old frames become in-trim, not excluded"
    );
    cat.set_trim(1, Some(1), None, "tester").unwrap();
    assert_eq!(cat.clip(1).unwrap().usable_frames, 1);
    assert_eq!(cat.audit_log(Some(1), 10).unwrap().len(), 1);
}

/// Real footage (py-feat's single_face.mp4, 72 frames): the per-clip counts
/// the clip list reads from the clip's row (usable frames, face records,
/// faces found) equal the counts of the frame and face rows after every kind
/// of write: a decode with the face stage, a trim, an exclusion added and
/// removed, the face stage again, a forced decode without faces, a reset.
#[test]
fn real_footage_clip_counts_follow_every_write() {
    let env = Env::new();
    let v = real("single_face.mp4");
    env.import_take(v.to_str().unwrap(), "bo", "open");
    let check = |step: &str| {
        let conn = rusqlite::Connection::open(env.db()).unwrap();
        let (stored, counted): ((i64, i64, i64), (i64, i64, i64)) = conn
            .query_row(
                "SELECT usable_frames, face_frames, faces_found,
                        (SELECT count(*) FROM frames WHERE clip_id = 1 AND in_trim = 1 AND excluded = 0),
                        (SELECT count(*) FROM faces WHERE clip_id = 1),
                        (SELECT count(*) FROM faces WHERE clip_id = 1 AND found = 1)
                 FROM clips WHERE id = 1",
                [],
                |r| Ok(((r.get(0)?, r.get(1)?, r.get(2)?), (r.get(3)?, r.get(4)?, r.get(5)?))),
            )
            .unwrap();
        assert_eq!(stored, counted, "after {step}");
        let listed = env.json(&["clips"]);
        assert_eq!(listed[0]["usable_frames"], counted.0, "after {step}");
        assert_eq!(listed[0]["face_frames"], counted.1, "after {step}");
        stored
    };
    assert_eq!(check("import"), (0, 0, 0));
    env.ok(&["decode", "--no-iris", "--workers", "2"]);
    assert_eq!(check("decode"), (72, 72, 72));
    env.ok(&["trim", "1", "--in", "10", "--out", "49"]);
    assert_eq!(check("trim").0, 40);
    env.ok(&["exclude", "1", "20", "29", "--reason", "blink"]);
    assert_eq!(check("exclude").0, 30);
    let id = env.json(&["exclude", "1", "--list"])[0]["id"]
        .as_i64()
        .unwrap();
    env.ok(&["exclude", "--remove", &id.to_string()]);
    assert_eq!(check("exclusion removed").0, 40);
    env.ok(&["faces", "1", "--no-iris", "--detect", "track"]);
    assert_eq!(check("faces").1, 72);
    env.ok(&["decode", "1", "--force", "--no-faces"]);
    assert_eq!(check("forced decode without faces"), (40, 0, 0));
    // --force without clip ids is refused, naming what to give, and changes nothing.
    let o = env.run(&["decode", "--force"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--force") && err.contains("facereel clips"),
        "{err}"
    );
    assert_eq!(check("refused forced decode"), (40, 0, 0));
}

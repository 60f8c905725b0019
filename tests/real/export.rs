//! `facereel export` on a catalog of real footage (py-feat's
//! WolfgangLanger_Pexels.mp4 and single_face.mp4, decoded with the face
//! stage): the export loads with Hugging Face `datasets` with the expected
//! counts and labels, validates against the JSON Schemas, keeps actors in one
//! split, is byte-for-byte reproducible, atomic, honours trims and
//! exclusions, and never writes outside its folder whatever the names are.
//! Every test here uses real footage except the sanitiser one.

use crate::common;

use common::*;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// Actor ana: a closed and an open segment; bo: an open clip of another
/// face; cy: another closed and open segment. Closed is held by two actors
/// only, so one of three splits cannot get it (the tool must say so).
fn catalog() -> &'static Env {
    static CAT: OnceLock<Env> = OnceLock::new();
    CAT.get_or_init(|| {
        let env = Env::new();
        env.ok(&["actor", "add", "cy"]);
        let w = real("WolfgangLanger_Pexels.mp4");
        let s = real("single_face.mp4");
        let (w, s) = (w.to_str().unwrap(), s.to_str().unwrap());
        for (file, actor, label, from, to) in [
            (w, "ana", "closed", "1.5", "3.0"),
            (w, "ana", "open", "7.0", "8.5"),
            (s, "bo", "open", "0", "1"),
            (w, "cy", "closed", "3.0", "4.5"),
            (w, "cy", "open", "8.5", "10.0"),
        ] {
            env.import_segment(file, actor, label, from, to);
        }
        let out = env.json(&["decode", "--workers", "2"]);
        assert_eq!(out["errors"].as_array().unwrap().len(), 0, "{out}");
        env
    })
}

/// A private copy of the shared catalog, for tests that edit it.
fn copy_catalog() -> Env {
    let src = catalog();
    let env = Env {
        dir: tempfile::tempdir().unwrap(),
    };
    std::fs::copy(src.db(), env.db()).unwrap();
    env
}

/// Frames with a face, per clip, as the catalog reports them.
fn faces_per_clip(env: &Env, clip: i64) -> Vec<u32> {
    let frames = env.json(&["frames", &clip.to_string(), "--limit", "10000"]);
    frames
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["face"]["found"] == true)
        .map(|f| f["idx"].as_u64().unwrap() as u32)
        .collect()
}

fn export(env: &Env, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["export", "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    env.run(&args)
}

fn export_ok(env: &Env, out: &Path, extra: &[&str]) -> String {
    let o = export(env, out, extra);
    assert!(
        o.status.success(),
        "export failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn manifest(out: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap()
}

/// Every file under `dir`, relative, with its bytes.
fn tree(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                out.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn validate(schema: &str, v: &Value) {
    let schema: Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(schema)).unwrap(),
    )
    .unwrap();
    let validator = jsonschema::validator_for(&schema).unwrap();
    let errors: Vec<String> = validator
        .iter_errors(v)
        .take(5)
        .map(|e| format!("{}: {e}", e.instance_path))
        .collect();
    assert!(errors.is_empty(), "{schema}: {errors:?}");
}

fn python() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/venv-export/bin/python");
    assert!(
        p.exists(),
        "{} is missing: run scripts/setup.sh (the test command does)",
        p.display()
    );
    p
}

const LOAD_PY: &str = r#"
import collections, json, os, sys
from datasets import load_dataset
out = {}
for kind in sys.argv[2:]:
    ds = load_dataset("imagefolder", data_dir=os.path.join(sys.argv[1], kind))
    res = {}
    for split, d in ds.items():
        img = d[0]["image"]
        res[split] = {
            "rows": d.num_rows,
            "classes": dict(collections.Counter(d["class"])),
            "labels": dict(collections.Counter(d["clip_label"])),
            "actors": sorted(set(d["actor"])),
            "eyes": dict(collections.Counter(d["eye"])) if "eye" in d.column_names else {},
            "columns": sorted(d.column_names),
            "size": list(img.size),
            "mode": img.mode,
        }
    out[kind] = res
print(json.dumps(out, sort_keys=True))
"#;

#[test]
fn real_footage_export_loads_in_datasets_with_expected_counts_and_labels() {
    let env = catalog();
    let work = tempfile::tempdir().unwrap();
    let out = work.path().join("ds");
    let stderr = export_ok(env, &out, &[]);
    // closed belongs to two actors only: one split cannot have it, and the tool says so.
    assert!(
        stderr.contains("warning: split") && stderr.contains("\"closed\""),
        "{stderr}"
    );
    let m = manifest(&out);
    validate("schemas/dataset.schema.json", &m);
    let rows = m["samples"].as_array().unwrap();
    for r in rows {
        validate("schemas/dataset-row.schema.json", r);
    }

    // Expected from the catalog: every frame with a face gives one face crop
    // and two eye crops (closed and open care about both eyes).
    let clips = env.json(&["clips"]);
    let mut expect: BTreeMap<(String, String), u64> = BTreeMap::new(); // (actor, label) -> faces
    for c in clips.as_array().unwrap() {
        let n = faces_per_clip(env, c["id"].as_i64().unwrap()).len() as u64;
        let frames = c["frame_count"].as_u64().unwrap();
        assert!(
            frames >= 30 && n * 10 >= frames * 9,
            "clip {}: a face in {n} of {frames} frames",
            c["id"]
        );
        *expect
            .entry((
                c["actor"].as_str().unwrap().into(),
                c["label"].as_str().unwrap().into(),
            ))
            .or_default() += n;
    }
    let groups = m["groups"].as_object().unwrap();
    assert_eq!(groups.len(), 3);
    for kind in ["blink", "special"] {
        for ((actor, label), n) in &expect {
            let split = groups[actor].as_str().unwrap();
            let per = if kind == "blink" { 2 } else { 1 };
            assert_eq!(
                m["counts"][kind][split][label][actor].as_u64(),
                Some(n * per),
                "{kind} {split} {label} {actor}"
            );
        }
    }

    // Every file is listed with its SHA-256, and every sample file is in its class folder.
    let files = tree(&out);
    let listed = m["files"].as_object().unwrap();
    assert_eq!(listed.len() + 1, files.len(), "all but dataset.json listed");
    for (rel, bytes) in &files {
        let rel = rel.to_str().unwrap();
        if rel == "dataset.json" {
            continue;
        }
        use sha2::Digest;
        let sum: String = sha2::Sha256::digest(bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(listed[rel], sum, "{rel}");
    }
    for r in rows {
        let file = r["file"].as_str().unwrap();
        let parts: Vec<&str> = file.split('/').collect();
        assert_eq!(parts[0], r["kind"]);
        assert_eq!(parts[1], r["split"]);
        assert_eq!(parts[2], r["class"], "{file}");
        assert_eq!(r["landmarks"].as_array().unwrap().len(), 68);
        assert_eq!(r["split"], groups[r["actor"].as_str().unwrap()]);
    }
    let csv = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    assert_eq!(csv.lines().count(), rows.len() + 1);

    // Python's datasets reads it with no code of ours: splits, counts, labels, images.
    let o = Command::new(python())
        .arg("-c")
        .arg(LOAD_PY)
        .arg(&out)
        .args(["blink", "special"])
        .env("HF_HOME", work.path().join("hf"))
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_DATASETS_OFFLINE", "1")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "python: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let py: Value = serde_json::from_slice(&o.stdout).unwrap();
    for kind in ["blink", "special"] {
        for split in ["train", "validation", "test"] {
            let got = &py[kind][split];
            let want_actors: BTreeSet<&str> = groups
                .iter()
                .filter(|(_, s)| *s == split)
                .map(|(a, _)| a.as_str())
                .collect();
            let actors: BTreeSet<&str> = got["actors"]
                .as_array()
                .unwrap()
                .iter()
                .map(|a| a.as_str().unwrap())
                .collect();
            assert_eq!(actors, want_actors, "{kind} {split}");
            let mut want_labels: BTreeMap<&str, u64> = BTreeMap::new();
            for ((actor, label), n) in &expect {
                if want_actors.contains(actor.as_str()) {
                    *want_labels.entry(label).or_default() +=
                        n * if kind == "blink" { 2 } else { 1 };
                }
            }
            let labels: BTreeMap<&str, u64> = got["labels"]
                .as_object()
                .unwrap()
                .iter()
                .map(|(k, v)| (k.as_str(), v.as_u64().unwrap()))
                .collect();
            assert_eq!(labels, want_labels, "{kind} {split}: {got}");
            // closed/open eyes are classed closed/open; face crops by label.
            assert_eq!(got["classes"], got["labels"], "{kind} {split}");
            assert_eq!(
                got["rows"].as_u64().unwrap(),
                want_labels.values().sum::<u64>()
            );
            let columns: Vec<&str> = got["columns"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_str().unwrap())
                .collect();
            for c in [
                "image",
                "class",
                "clip_label",
                "actor",
                "target_blink_left",
                "dont_care_puff",
            ] {
                assert!(columns.contains(&c), "{columns:?}");
            }
            if kind == "blink" {
                assert_eq!(got["size"], serde_json::json!([40, 16]));
                assert_eq!(got["mode"], "L");
                assert_eq!(got["eyes"]["left"], got["eyes"]["right"]);
            } else {
                assert_eq!(got["size"], serde_json::json!([128, 128]));
                assert_eq!(got["mode"], "RGB");
            }
        }
    }
}

#[test]
fn real_footage_splits_keep_each_actor_in_one_split_for_every_seed() {
    let env = catalog();
    let work = tempfile::tempdir().unwrap();
    let mut assignments = BTreeSet::new();
    for seed in ["1", "2", "3"] {
        let out = work.path().join(format!("s{seed}"));
        export_ok(env, &out, &["--kind", "special", "--seed", seed]);
        let m = manifest(&out);
        let mut split_of: BTreeMap<String, String> = BTreeMap::new();
        for r in m["samples"].as_array().unwrap() {
            let (a, s) = (r["actor"].as_str().unwrap(), r["split"].as_str().unwrap());
            if let Some(prev) = split_of.insert(a.into(), s.into()) {
                assert_eq!(prev, s, "seed {seed}: actor {a} in two splits");
            }
        }
        // Three actors, three splits: open (held by all three) reaches every split.
        let splits: BTreeSet<&String> = split_of.values().collect();
        assert_eq!(splits.len(), 3, "seed {seed}: {split_of:?}");
        let mut actors_seen = BTreeSet::new();
        for s in ["train", "validation", "test"] {
            for a in m["splits"][s]["actors"].as_array().unwrap() {
                assert!(
                    actors_seen.insert(a.as_str().unwrap().to_string()),
                    "{a} twice"
                );
            }
        }
        assignments.insert(format!("{split_of:?}"));
        assert!(
            !out.join("blink").exists(),
            "--kind special writes no eye crops"
        );
    }
    // Splitting by session: the one session goes to one split, with a warning.
    let out = work.path().join("by-session");
    let stderr = export_ok(env, &out, &["--kind", "special", "--split-by", "session"]);
    assert!(stderr.contains("has no sessions at all"), "{stderr}");
    let m = manifest(&out);
    let splits: BTreeSet<&str> = m["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["split"].as_str().unwrap())
        .collect();
    assert_eq!(splits.len(), 1);
    // Bad options are refused with a message, not a panic.
    for bad in [
        &["--ratios", "0.7,0.3"][..],
        &["--ratios", "a,b,c"],
        &["--ratios", "0,0,0"],
        &["--ratios=-1,1,1"],
        &["--kind", "eyes"],
        &["--split-by", "take"],
    ] {
        let o = export(env, &work.path().join("bad"), bad);
        assert_eq!(o.status.code(), Some(1), "{bad:?}");
        assert!(String::from_utf8_lossy(&o.stderr).starts_with("error:"));
    }
}

#[test]
fn real_footage_export_is_byte_for_byte_reproducible() {
    let env = catalog();
    let work = tempfile::tempdir().unwrap();
    let (a, b) = (work.path().join("a"), work.path().join("b"));
    export_ok(env, &a, &["--seed", "5"]);
    export_ok(env, &b, &["--seed", "5"]);
    let (ta, tb) = (tree(&a), tree(&b));
    assert!(ta.len() > 500);
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    for (k, v) in &ta {
        assert!(tb[k] == *v, "{} differs", k.display());
    }
}

#[test]
#[cfg_attr(
    not(feature = "fault-hooks"),
    ignore = "needs the fault hooks: cargo test --features fault-hooks"
)]
fn real_footage_export_is_atomic() {
    let env = catalog();
    let work = tempfile::tempdir().unwrap();
    let out = work.path().join("ds");
    // A non-empty target is refused and left as it was.
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("keep.txt"), b"mine").unwrap();
    let o = export(env, &out, &["--kind", "special"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(std::fs::read(out.join("keep.txt")).unwrap(), b"mine");

    // An export that stops half way leaves the target as it was and no temp folder.
    let left = |dir: &Path| -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect()
    };
    let o = env
        .cmd(&["export", "--out", out.to_str().unwrap(), "--force"])
        .env("FACEREEL_EXPORT_FAIL_AFTER", "7")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("stopped after 7 files"));
    assert_eq!(left(&out), ["keep.txt"]);
    assert_eq!(left(work.path()), ["ds"], "no temp folder is left");
    let fresh = work.path().join("fresh");
    let o = env
        .cmd(&["export", "--out", fresh.to_str().unwrap()])
        .env("FACEREEL_EXPORT_FAIL_AFTER", "0")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(!fresh.exists());
    assert_eq!(left(work.path()), ["ds"]);

    // A temp folder left by a killed export (its process is gone) is cleared
    // by the next export to the same target; one of a live process is not.
    let stale = work.path().join(format!(".ds.tmp-{}", u32::MAX - 1));
    let live = work.path().join(".ds.tmp-1");
    std::fs::create_dir_all(stale.join("blink")).unwrap();
    std::fs::create_dir(&live).unwrap();
    // --force replaces the old folder once the new one is complete.
    let o = env
        .cmd(&[
            "export",
            "--out",
            out.to_str().unwrap(),
            "--kind",
            "special",
            "--force",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(summary["files"].as_u64().unwrap() > 100, "{summary}");
    assert!(!stale.exists());
    std::fs::remove_dir(&live).unwrap();
    assert!(!out.join("keep.txt").exists());
    assert!(out.join("dataset.json").exists());
    let mut names = left(work.path());
    names.sort();
    assert_eq!(names, ["ds"]);
    // An empty folder is fine without --force; a file is not a folder.
    let empty = work.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    export_ok(env, &empty, &["--kind", "special"]);
    let file = work.path().join("file");
    std::fs::write(&file, b"x").unwrap();
    assert_eq!(export(env, &file, &["--force"]).status.code(), Some(1));
    assert_eq!(std::fs::read(&file).unwrap(), b"x");
}

#[test]
fn real_footage_trims_and_exclusions_are_honoured_unless_included() {
    let env = copy_catalog();
    env.ok(&["trim", "1", "--in", "5", "--out", "30"]);
    env.ok(&["exclude", "2", "10", "19", "--reason", "blink"]);
    let work = tempfile::tempdir().unwrap();
    let out = work.path().join("ds");
    export_ok(&env, &out, &["--kind", "special"]);
    let m = manifest(&out);
    let rows = m["samples"].as_array().unwrap();
    let frames_of = |clip: i64| -> BTreeSet<u32> {
        rows.iter()
            .filter(|r| r["clip"] == clip)
            .map(|r| r["frame"].as_u64().unwrap() as u32)
            .collect()
    };
    let faces1: BTreeSet<u32> = faces_per_clip(&env, 1).into_iter().collect();
    let faces2: BTreeSet<u32> = faces_per_clip(&env, 2).into_iter().collect();
    let want1: BTreeSet<u32> = faces1
        .iter()
        .copied()
        .filter(|i| (5..=30).contains(i))
        .collect();
    let want2: BTreeSet<u32> = faces2
        .iter()
        .copied()
        .filter(|i| !(10..=19).contains(i))
        .collect();
    assert_eq!(frames_of(1), want1);
    assert_eq!(frames_of(2), want2);
    assert!(m["skipped"]["outside trim"].as_u64().unwrap() >= 19);
    assert_eq!(m["skipped"]["excluded"].as_u64(), Some(10));

    let all = work.path().join("all");
    export_ok(&env, &all, &["--kind", "special", "--include-excluded"]);
    let m = manifest(&all);
    let rows = m["samples"].as_array().unwrap();
    let got1: BTreeSet<u32> = rows
        .iter()
        .filter(|r| r["clip"] == 1)
        .map(|r| r["frame"].as_u64().unwrap() as u32)
        .collect();
    // Every frame with a face, none without: a frame with no face has no crop.
    assert_eq!(got1, faces1);
    assert!(rows
        .iter()
        .any(|r| r["clip"] == 2 && r["excluded"] == true && r["frame"] == 12));
    assert!(rows
        .iter()
        .any(|r| r["clip"] == 1 && r["in_trim"] == false && r["frame"] == 2));
    // The same catalog state, the same hash; the edits changed it from the shared catalog's.
    assert_eq!(m["catalog_hash"], manifest(&out)["catalog_hash"]);
    let shared = work.path().join("shared");
    export_ok(catalog(), &shared, &["--kind", "special"]);
    assert_ne!(m["catalog_hash"], manifest(&shared)["catalog_hash"]);
}

#[test]
fn real_footage_hostile_names_never_write_outside_the_export() {
    let env = copy_catalog();
    // The catalog refuses such names, but the export must not rely on that:
    // put them in behind its back.
    let conn = rusqlite::Connection::open(env.db()).unwrap();
    conn.execute_batch(
        "UPDATE actors SET name = '../../escape' WHERE name = 'ana';
         UPDATE actors SET name = '/abs/olute \"q\" it''s' WHERE name = 'bo';
         UPDATE actors SET name = 'Zoë名前\\..\\x' WHERE name = 'cy';
         UPDATE sessions SET name = '..' WHERE name = 'day1';",
    )
    .unwrap();
    drop(conn);
    let work = tempfile::tempdir().unwrap();
    let out = work.path().join("inner").join("ds");
    std::fs::create_dir(work.path().join("inner")).unwrap();
    export_ok(&env, &out, &["--kind", "special"]);
    // Nothing appeared anywhere but the export folder.
    let mut top: Vec<String> = std::fs::read_dir(work.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    top.sort();
    assert_eq!(top, ["inner"]);
    let inner: Vec<String> = std::fs::read_dir(work.path().join("inner"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(inner, ["ds"]);
    let m = manifest(&out);
    validate("schemas/dataset.schema.json", &m);
    let actors: BTreeSet<&str> = m["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["actor"].as_str().unwrap())
        .collect();
    assert!(
        actors.contains("../../escape"),
        "the manifest keeps the real names"
    );
    for (rel, _) in tree(&out) {
        let s = rel.to_str().unwrap();
        assert!(
            s.chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_./".contains(c)),
            "{s}"
        );
        assert!(!s.contains(".."), "{s}");
    }
}

#[test]
fn sanitiser_turns_hostile_names_into_single_plain_components() {
    use facereel::dataset::sanitize::{checked_relative, component};
    for name in [
        "..",
        "../x",
        "/etc/passwd",
        "a/b",
        "a\\b",
        "\"q\"",
        "it's",
        "Zoë",
        "名前",
        "",
        " ",
        "NUL",
    ] {
        let c = component(name);
        assert!(
            !c.is_empty() && !c.contains('/') && !c.contains('.'),
            "{name:?} -> {c}"
        );
        assert!(c.is_ascii(), "{name:?} -> {c}");
        assert!(checked_relative(&c).is_ok());
    }
    assert_eq!(component("ana"), "ana");
    assert_ne!(component("a/b"), component("a_b"));
    assert!(checked_relative("../x").is_err() && checked_relative("/x").is_err());
}

#[test]
fn real_footage_export_killed_mid_way_leaves_nothing_under_the_target() {
    let env = catalog();
    let work = tempfile::tempdir().unwrap();
    let out = work.path().join("ds");
    let mut child = env
        .cmd(&["export", "--out", out.to_str().unwrap()])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let tmp = work.path().join(format!(".ds.tmp-{}", child.id()));
    // Wait until it has written crops, then kill -9 it.
    let started = std::time::Instant::now();
    while !tmp.join("blink").exists() {
        assert!(
            started.elapsed().as_secs() < 60,
            "the export never started writing"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the export ended early"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!out.exists(), "nothing under the target's name");
    assert!(tmp.exists());
    // The next export completes and clears the dead one's temp folder.
    export_ok(env, &out, &["--kind", "special"]);
    assert!(!tmp.exists());
    assert!(out.join("dataset.json").exists());
}

/// A take that a spreadsheet would run as a formula lands in `samples.csv`
/// with a leading `'` (OWASP's advice), whatever its first character; the
/// other cells are as they were.
#[test]
fn real_footage_formula_takes_are_neutralised_in_samples_csv() {
    let env = copy_catalog();
    let conn = rusqlite::Connection::open(env.db()).unwrap();
    conn.execute_batch(
        "UPDATE clips SET take = '=HYPERLINK(\"http://x\",\"y\")' WHERE id = 1;
         UPDATE clips SET take = '+1' WHERE id = 2;
         UPDATE clips SET take = '@SUM(A1)' WHERE id = 3;
         UPDATE clips SET take = '-2+3' WHERE id = 4;
         UPDATE clips SET take = 'take 5' WHERE id = 5;",
    )
    .unwrap();
    drop(conn);
    let work = tempfile::tempdir().unwrap();
    let out = work.path().join("ds");
    export_ok(&env, &out, &["--kind", "blink"]);
    let mut rd = csv::Reader::from_path(out.join("samples.csv")).unwrap();
    let col = rd
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == "take")
        .unwrap();
    let clip = rd
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == "clip")
        .unwrap();
    let mut seen = BTreeMap::new();
    for r in rd.records() {
        let r = r.unwrap();
        seen.insert(r[clip].to_string(), r[col].to_string());
    }
    let want = [
        ("1", "'=HYPERLINK(\"http://x\",\"y\")"),
        ("2", "'+1"),
        ("3", "'@SUM(A1)"),
        ("4", "'-2+3"),
        ("5", "take 5"),
    ];
    for (c, t) in want {
        if let Some(got) = seen.get(c) {
            assert_eq!(got, t, "clip {c}");
        }
    }
    assert!(seen.len() >= 3, "{seen:?}");
    for t in seen.values() {
        assert!(!t.starts_with(['=', '+', '-', '@']), "{t}");
    }
}

//! Shared by the benchmarks: running the binary on a catalog, and the sample
//! catalog of real footage scripts/demo.sh makes (py-feat's
//! WolfgangLanger_Pexels.mp4 cut into a `closed` and an `open` clip of one
//! actor, single_face.mp4 as an `open` clip of a second actor).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

pub const BIN: &str = env!("CARGO_BIN_EXE_facereel");

pub mod screen;

/// The middle value of `v` (the upper of the two middle ones for an even
/// count); `v` is not empty.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Run `facereel ARGS` on the catalog `db`, requiring success; its standard output.
pub fn run(db: &Path, args: &[&str]) -> String {
    let o = Command::new(BIN)
        .args(args)
        .env("FACEREEL_DB", db)
        .output()
        .expect("the facereel binary runs");
    assert!(
        o.status.success(),
        "facereel {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Make a catalog at `db` holding each of `clips` whole, as `open` clips of
/// one actor in one session (clip ids 1, 2, ... in that order); not decoded.
pub fn catalog_of(db: &Path, clips: &[&Path]) {
    run(db, &["init"]);
    run(db, &["actor", "add", "a"]);
    run(db, &["session", "add", "s"]);
    for c in clips {
        let c = c.to_str().expect("a UTF-8 path");
        run(
            db,
            &[
                "import",
                c,
                "--actor",
                "a",
                "--session",
                "s",
                "--label",
                "open",
            ],
        );
    }
}

/// Make the sample catalog at `dir/facereel.db` and, unless `decode` is
/// `None`, decode it with those extra arguments (e.g. `--no-iris`).
pub fn sample_catalog(dir: &Path, decode: Option<&[&str]>) -> PathBuf {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/data/py-feat");
    let w = data.join("WolfgangLanger_Pexels.mp4");
    let s = data.join("single_face.mp4");
    assert!(
        w.exists() && s.exists(),
        "run scripts/setup.sh first (real footage)"
    );
    let (w, s) = (w.to_str().unwrap(), s.to_str().unwrap());
    let db = dir.join("facereel.db");
    run(&db, &["init"]);
    run(&db, &["actor", "add", "pexels-woman"]);
    run(&db, &["actor", "add", "py-feat-man"]);
    run(&db, &["session", "add", "sample"]);
    for (file, actor, label, seg) in [
        (w, "pexels-woman", "closed", Some(("1.0", "5.8"))),
        (w, "pexels-woman", "open", Some(("6.5", "17.9"))),
        (s, "py-feat-man", "open", None),
    ] {
        let mut args = vec![
            "import",
            file,
            "--actor",
            actor,
            "--label",
            label,
            "--session",
            "sample",
            "--take",
            "1",
        ];
        if let Some((from, to)) = seg {
            args.extend_from_slice(&["--from", from, "--to", to]);
        }
        run(&db, &args);
    }
    if let Some(extra) = decode {
        let mut args = vec!["decode"];
        args.extend_from_slice(extra);
        run(&db, &args);
    }
    db
}

/// Run `benches/SCRIPT ARGS` in the PyTorch venv (made by
/// scripts/torch-venv.sh on first use) and return its standard output, or
/// why there is none (`FACEREEL_BENCH_NO_TORCH` set, no PyPI, a failed run).
pub fn torch_script(script: &str, args: &[String]) -> Result<String, String> {
    if std::env::var_os("FACEREEL_BENCH_NO_TORCH").is_some() {
        return Err("skipped (FACEREEL_BENCH_NO_TORCH)".into());
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let made = Command::new("bash")
        .arg(root.join("scripts/torch-venv.sh"))
        .status()
        .map_err(|e| format!("cannot run scripts/torch-venv.sh: {e}"))?;
    if !made.success() {
        return Err("scripts/torch-venv.sh failed (is PyPI reachable?)".into());
    }
    let out = Command::new(root.join(".cache/venv-torch/bin/python"))
        .args(["-W", "ignore"])
        .arg(root.join("benches").join(script))
        .args(args)
        .output()
        .map_err(|e| format!("cannot run PyTorch: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "PyTorch run failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

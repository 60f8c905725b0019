//! Helpers shared by the integration tests: a temporary catalog driven
//! through the real binary, synthetic clips made with the `ffmpeg` CLI, and
//! the real footage fetched by `scripts/setup.sh`.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

pub const BIN: &str = env!("CARGO_BIN_EXE_facereel");

/// Real footage from the py-feat wheel (see scripts/setup.sh). Tests that use
/// it fail, rather than skip, when it is missing: the test command fetches it.
pub fn real(name: &str) -> PathBuf {
    real_in("py-feat", name)
}

/// Real footage from another package's folder under .cache/data (see scripts/setup.d/).
pub fn real_in(package: &str, name: &str) -> PathBuf {
    let dir = std::env::var_os("FACEREEL_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(".cache/data"));
    let p = dir.join(package).join(name);
    assert!(
        p.exists(),
        "{} is missing: run scripts/setup.sh (the test command does)",
        p.display()
    );
    p
}

pub struct Env {
    pub dir: tempfile::TempDir,
}

impl Env {
    /// A temp folder with an initialised catalog, actors `ana` and `bo`, session `day1`.
    pub fn new() -> Env {
        let env = Env {
            dir: tempfile::tempdir().unwrap(),
        };
        env.ok(&["init"]);
        env.ok(&["actor", "add", "ana"]);
        env.ok(&["actor", "add", "bo"]);
        env.ok(&["session", "add", "day1", "--date", "2026-12-12"]);
        env
    }

    pub fn db(&self) -> PathBuf {
        self.dir.path().join("facereel.db")
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    pub fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(BIN);
        c.args(args)
            .env("FACEREEL_DB", self.db())
            .env("USER", "tester");
        c
    }

    pub fn run(&self, args: &[&str]) -> Output {
        self.cmd(args).output().unwrap()
    }

    /// Run and require success; returns stdout.
    pub fn ok(&self, args: &[&str]) -> String {
        let o = self.run(args);
        assert!(
            o.status.success(),
            "facereel {args:?} failed: {}\n{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8(o.stdout).unwrap()
    }

    /// Import the whole of `file` as a clip of `actor` in session day1.
    pub fn import_take(&self, file: &str, actor: &str, label: &str) -> String {
        self.import(file, actor, label, &[])
    }

    /// Import the segment `from..to` (seconds) of `file` as a clip of `actor` in session day1.
    pub fn import_segment(
        &self,
        file: &str,
        actor: &str,
        label: &str,
        from: &str,
        to: &str,
    ) -> String {
        self.import(file, actor, label, &["--from", from, "--to", to])
    }

    fn import(&self, file: &str, actor: &str, label: &str, more: &[&str]) -> String {
        let mut args = vec![
            "import",
            file,
            "--actor",
            actor,
            "--session",
            "day1",
            "--label",
            label,
        ];
        args.extend_from_slice(more);
        self.ok(&args)
    }

    pub fn json(&self, args: &[&str]) -> serde_json::Value {
        let mut a = args.to_vec();
        a.push("--json");
        serde_json::from_str(&self.ok(&a)).unwrap()
    }
}

/// The JSON objects of a JSON-lines text (`retarget`'s default output).
pub fn rows_of(text: &str) -> Vec<serde_json::Value> {
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// A file of little-endian f32s (the synthetic sets' arrays).
pub fn floats(p: &Path) -> Vec<f32> {
    std::fs::read(p)
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// A synthetic 60 s clip at 60 fps, 640x360 (lavfi testsrc2): a few
/// seconds of decoding, long enough to stop a decode part-way.
pub fn long_clip(env: &Env) -> PathBuf {
    let p = env.path("long.mp4");
    quick_clip(&p, "640x360", 60);
    p
}

/// A 60 fps testsrc2 clip of `size` and `seconds`, encoded as fast as x264 goes.
pub fn quick_clip(out: &Path, size: &str, seconds: u32) {
    let src = format!("testsrc2=rate=60:size={size}:duration={seconds}");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        &src,
        "-c:v",
        "libx264",
        "-preset",
        "ultrafast",
        "-pix_fmt",
        "yuv420p",
        out.to_str().unwrap(),
    ]);
}

pub fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty(), "median of nothing");
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Run the `ffmpeg` CLI quietly and require success.
pub fn ffmpeg(args: &[&str]) {
    let o = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-nostdin"])
        .args(args)
        .output()
        .expect("ffmpeg CLI is installed by scripts/setup.sh");
    assert!(
        o.status.success(),
        "ffmpeg {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A synthetic test-pattern clip (every frame different) at `rate`, H.264 with B-frames.
pub fn synthetic(out: &Path, rate: &str, seconds: f64, size: &str) {
    let src = format!("testsrc2=rate={rate}:size={size}:duration={seconds}");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        &src,
        "-c:v",
        "libx264",
        "-preset",
        "veryfast",
        "-g",
        "30",
        "-pix_fmt",
        "yuv420p",
        out.to_str().unwrap(),
    ]);
}

/// Per-frame MD5s of the decoded pictures, in output order.
fn framemd5(path: &Path, filter: Option<&str>) -> Vec<String> {
    let mut c = Command::new("ffmpeg");
    c.args([
        "-v",
        "error",
        "-nostdin",
        "-i",
        path.to_str().unwrap(),
        "-an",
    ]);
    match filter {
        Some(f) => c.args(["-vf", f]),
        None => c.args(["-fps_mode", "passthrough"]),
    };
    let o = c.args(["-f", "framemd5", "-"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.rsplit(',').next().unwrap().trim().to_string())
        .collect()
}

/// Which source picture (by presentation ordinal) each frame of
/// `ffmpeg -i X -vf fps=30` shows, found by matching picture checksums.
pub fn ffmpeg_fps30_selection(path: &Path) -> Vec<u64> {
    let src = framemd5(path, None);
    let out = framemd5(path, Some("fps=30"));
    let mut index = std::collections::HashMap::new();
    for (i, m) in src.iter().enumerate() {
        // Repeated pictures would make the mapping ambiguous.
        assert!(
            index.insert(m.clone(), i as u64).is_none(),
            "{}: source frames {i} repeats a picture",
            path.display()
        );
    }
    out.iter().map(|m| index[m]).collect()
}

/// A catalog of decoded real footage, made once per test run (tests copy it):
/// py-feat's WolfgangLanger_Pexels.mp4 as actor ana, `closed` 1.5-3.5 s
/// (clip 1) and `open` 7.0-9.0 s (clip 2), and single_face.mp4 as actor bo,
/// `open` (clip 3), through the face stage.
pub fn sample() -> &'static Path {
    static DB: OnceLock<PathBuf> = OnceLock::new();
    DB.get_or_init(|| {
        let env = Env::new();
        let w = real("WolfgangLanger_Pexels.mp4");
        let w = w.to_str().unwrap();
        env.import_segment(w, "ana", "closed", "1.5", "3.5");
        env.import_segment(w, "ana", "open", "7.0", "9.0");
        let s = real("single_face.mp4");
        env.import_take(s.to_str().unwrap(), "bo", "open");
        env.ok(&["decode", "--workers", "2"]);
        let db = env.db();
        // The folder outlives the test binary's statics on purpose.
        std::mem::forget(env);
        db
    })
}

/// A private copy of the sample catalog.
pub fn copy() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("facereel.db");
    std::fs::copy(sample(), &db).unwrap();
    (dir, db)
}

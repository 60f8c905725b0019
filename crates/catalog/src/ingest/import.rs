//! Import: which files, and with which actor, session, label, side, take and
//! segment. Those come from command-line flags, from a file-name pattern
//! (`{actor}_{label}_{take}`), or from a CSV plan, in that order of
//! precedence: plan, then pattern, then flags.

use anyhow::{anyhow, bail, Context, Result};
use regex::Regex;
use serde::Serialize;
use std::path::{Path, PathBuf};

use crate::{Catalog, MediaFile, NewClip, NewOutcome};
use facereel_core::hash::sha256_file;
use facereel_core::labels::Side;
use facereel_media as media;

/// File extensions taken when a folder is imported (files named one by one are always tried).
pub const VIDEO_EXTENSIONS: &[&str] = &[
    "mp4", "mov", "m4v", "mkv", "webm", "avi", "mts", "m2ts", "mpg", "mpeg",
];

/// The fields of one clip to import; `None` where the source said nothing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImportRequest {
    /// The actor.
    pub actor: Option<String>,
    /// The session.
    pub session: Option<String>,
    /// The label.
    pub label: Option<String>,
    /// The side, for a sided label.
    pub side: Option<Side>,
    /// The take.
    pub take: Option<String>,
    /// Segment start, seconds.
    pub from: Option<f64>,
    /// Segment end, seconds.
    pub to: Option<f64>,
}

impl ImportRequest {
    /// Fill the fields this request leaves open from `fallback`.
    pub fn or(self, fallback: &ImportRequest) -> ImportRequest {
        ImportRequest {
            actor: self.actor.or_else(|| fallback.actor.clone()),
            session: self.session.or_else(|| fallback.session.clone()),
            label: self.label.or_else(|| fallback.label.clone()),
            side: self.side.or(fallback.side),
            take: self.take.or_else(|| fallback.take.clone()),
            from: self.from.or(fallback.from),
            to: self.to.or(fallback.to),
        }
    }
}

/// A file-name template such as `{actor}_{label}_{take}`, matched against the
/// file name without its extension. Fields: actor, session, label, side, take;
/// `{*}` matches anything and is ignored.
#[derive(Clone, Debug)]
pub struct Pattern {
    re: Regex,
    source: String,
}

impl Pattern {
    /// A pattern from a template such as `{actor}_{session}_{label}_{take}`;
    /// an unknown field is an error that lists the known ones.
    pub fn new(template: &str) -> Result<Pattern> {
        let mut re = String::from("^");
        let mut rest = template;
        let mut seen = Vec::new();
        while let Some(open) = rest.find('{') {
            re.push_str(&regex::escape(&rest[..open]));
            let close = rest[open..]
                .find('}')
                .ok_or_else(|| anyhow!("pattern {template:?}: a '{{' is not closed"))?
                + open;
            let name = &rest[open + 1..close];
            match name {
                "actor" | "session" | "label" | "side" | "take" => {
                    if seen.contains(&name) {
                        bail!("pattern {template:?} names {{{name}}} twice");
                    }
                    seen.push(name);
                    re.push_str(&format!("(?P<{name}>.+?)"));
                }
                "*" => re.push_str(".*?"),
                other => bail!(
                    "pattern {template:?}: unknown field {{{other}}}; use actor, session, label, side, take or *"
                ),
            }
            rest = &rest[close + 1..];
        }
        re.push_str(&regex::escape(rest));
        re.push('$');
        Ok(Pattern {
            re: Regex::new(&re)?,
            source: template.to_string(),
        })
    }

    /// The fields a file's name gives; an error when it does not match.
    pub fn apply(&self, path: &Path) -> Result<ImportRequest> {
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        let caps = self.re.captures(stem).ok_or_else(|| {
            anyhow!(
                "the file name {stem:?} does not match the pattern {:?}",
                self.source
            )
        })?;
        let get = |n: &str| caps.name(n).map(|m| m.as_str().to_string());
        Ok(ImportRequest {
            actor: get("actor"),
            session: get("session"),
            label: get("label"),
            side: get("side").map(|s| Side::parse(&s)).transpose()?,
            take: get("take"),
            from: None,
            to: None,
        })
    }
}

/// A CSV plan: one row per clip, with a header naming the columns
/// `path,actor,session,label,side,take,from,to` (all but `path` optional, in
/// any order). Paths are relative to the plan's folder.
#[derive(Clone, Debug, Default)]
pub struct ImportPlan {
    /// Each file, resolved against the plan's folder, and its fields.
    pub rows: Vec<(PathBuf, ImportRequest)>,
}

impl ImportPlan {
    /// Read a plan; errors name the file and the row.
    pub fn load(path: &Path) -> Result<ImportPlan> {
        let base = path.parent().unwrap_or(Path::new("."));
        let mut rd = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_path(path)
            .with_context(|| format!("cannot read plan {}", path.display()))?;
        let headers = rd.headers()?.clone();
        let known = [
            "path", "actor", "session", "label", "side", "take", "from", "to",
        ];
        if let Some(h) = headers.iter().find(|h| !known.contains(h)) {
            bail!(
                "plan {}: unknown column {h:?}; columns are {}",
                path.display(),
                known.join(",")
            );
        }
        if !headers.iter().any(|h| h == "path") {
            bail!("plan {}: it needs a `path` column", path.display());
        }
        let mut rows = Vec::new();
        for (i, rec) in rd.records().enumerate() {
            let line = i + 2;
            let rec = rec.with_context(|| format!("plan {} line {line}", path.display()))?;
            let get = |name: &str| -> Option<String> {
                headers
                    .iter()
                    .position(|h| h == name)
                    .and_then(|p| rec.get(p))
                    .filter(|v| !v.is_empty())
                    .map(str::to_string)
            };
            let num = |name: &str| -> Result<Option<f64>> {
                get(name)
                    .map(|v| {
                        parse_time(&v).with_context(|| {
                            format!("plan {} line {line}, column {name}", path.display())
                        })
                    })
                    .transpose()
            };
            let file = get("path")
                .ok_or_else(|| anyhow!("plan {} line {line}: empty path", path.display()))?;
            let req = ImportRequest {
                actor: get("actor"),
                session: get("session"),
                label: get("label"),
                side: get("side")
                    .map(|s| Side::parse(&s))
                    .transpose()
                    .with_context(|| format!("plan {} line {line}, column side", path.display()))?,
                take: get("take"),
                from: num("from")?,
                to: num("to")?,
            };
            rows.push((base.join(file), req));
        }
        Ok(ImportPlan { rows })
    }
}

/// Seconds, given as `12.5`, `1:02.5` or `0:01:02.5`.
pub fn parse_time(s: &str) -> Result<f64> {
    let mut total = 0.0;
    for part in s.split(':') {
        let v: f64 = part
            .parse()
            .map_err(|_| anyhow!("{s:?} is not a time: use seconds (12.5) or [h:]m:s (1:02.5)"))?;
        total = total * 60.0 + v;
    }
    if !total.is_finite() || total < 0.0 {
        bail!("{s:?} is not a time of day in a clip");
    }
    Ok(total)
}

/// How [`collect_files`] walks folders.
#[derive(Clone, Copy, Debug)]
pub struct WalkOptions {
    /// Follow symbolic links to folders (each folder is still visited once).
    pub follow_links: bool,
    /// Stop with an error after this many folder entries.
    pub max_entries: u64,
}

impl Default for WalkOptions {
    fn default() -> Self {
        WalkOptions {
            follow_links: false,
            max_entries: 1_000_000,
        }
    }
}

/// What a folder walk found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Walk {
    /// Files given by name, and the video files of the folders, sorted per folder.
    pub files: Vec<PathBuf>,
    /// Folder entries looked at.
    pub entries: u64,
    /// Symbolic links to folders that were not followed.
    pub links_skipped: u64,
    /// Folders reached a second time (a link loop or two links to one folder), skipped.
    pub repeats: u64,
}

/// Expand the given paths: files as they are, folders recursively (video
/// files only, sorted). Each folder is visited once, by device and inode, so
/// a link loop ends; links to folders are followed only when asked; the walk
/// stops with an error after `opts.max_entries` entries. `on_count` gets the
/// number of entries seen, every 256 entries.
pub fn collect_files(
    paths: &[PathBuf],
    opts: WalkOptions,
    on_count: &mut dyn FnMut(u64),
) -> Result<Walk> {
    use std::os::unix::fs::MetadataExt;
    struct State<'a> {
        opts: WalkOptions,
        seen: std::collections::HashSet<(u64, u64)>,
        walk: Walk,
        on_count: &'a mut dyn FnMut(u64),
    }
    fn walk(dir: &Path, st: &mut State<'_>) -> Result<()> {
        let Ok(meta) = std::fs::metadata(dir) else {
            st.walk.files.push(dir.to_path_buf()); // reported as unreadable when imported
            return Ok(());
        };
        if !st.seen.insert((meta.dev(), meta.ino())) {
            st.walk.repeats += 1;
            return Ok(());
        }
        let Ok(entries) = std::fs::read_dir(dir) else {
            st.walk.files.push(dir.to_path_buf());
            return Ok(());
        };
        let mut items: Vec<PathBuf> = Vec::new();
        for e in entries.flatten() {
            st.walk.entries += 1;
            if st.walk.entries.is_multiple_of(256) {
                (st.on_count)(st.walk.entries);
            }
            if st.walk.entries > st.opts.max_entries {
                bail!(
                    "stopped after {} entries under {}: the folders are larger than the \
                     search allows; import a smaller folder",
                    st.opts.max_entries,
                    dir.display()
                );
            }
            items.push(e.path());
        }
        items.sort();
        for p in items {
            let Ok(lmeta) = std::fs::symlink_metadata(&p) else {
                continue;
            };
            let is_link = lmeta.file_type().is_symlink();
            let is_dir = if is_link { p.is_dir() } else { lmeta.is_dir() };
            if is_dir {
                if is_link && !st.opts.follow_links {
                    st.walk.links_skipped += 1;
                    continue;
                }
                walk(&p, st)?;
            } else if p
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| VIDEO_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
            {
                st.walk.files.push(p);
            }
        }
        Ok(())
    }
    let mut st = State {
        opts,
        seen: Default::default(),
        walk: Walk::default(),
        on_count,
    };
    for p in paths {
        if p.is_dir() {
            walk(p, &mut st)?;
        } else {
            st.walk.files.push(p.clone());
        }
    }
    (st.on_count)(st.walk.entries);
    Ok(st.walk)
}

/// FFmpeg's demuxers for still pictures (`image2` and the `*_pipe` family).
fn is_picture_container(container: &str) -> bool {
    container
        .split(',')
        .any(|c| c == "image2" || c.ends_with("_pipe"))
}

/// A take is footage: a still picture, or a file holding one picture, is
/// refused (it would fill a label's coverage with one frame).
fn refuse_still(path: &Path, probe: &media::Probe) -> Result<()> {
    if is_picture_container(&probe.container) || probe.frames <= 1 {
        bail!(
            "{} is a still picture ({} {}, {} frame{}), not a video take; \
             give --allow-stills to import it as a one-frame clip anyway",
            path.display(),
            probe.container,
            probe.codec,
            probe.frames,
            if probe.frames == 1 { "" } else { "s" }
        );
    }
    Ok(())
}

/// A file's modification time in nanoseconds since the epoch (0 where the
/// file system has none), compared as a whole with the stored one.
pub(crate) fn mtime_ns(meta: &std::fs::Metadata) -> i64 {
    meta.modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// Check that the file behind `file` still holds what was imported: size
/// and modification time as recorded, or else its full SHA-256. A match by
/// hash is remembered (new modification time) on a writable catalog.
pub fn verify_media(cat: &Catalog, file: &MediaFile) -> Result<()> {
    let path = Path::new(&file.path);
    let meta = std::fs::metadata(path).map_err(|e| {
        anyhow!(
            "{}: {e}; if the file moved, run `facereel relink FOLDER` to find it by content",
            file.path
        )
    })?;
    if !meta.is_file() {
        bail!(
            "{} is not a file any more; run `facereel relink FOLDER` to find the imported file by content",
            file.path
        );
    }
    let mtime = mtime_ns(&meta);
    if meta.len() == file.size as u64 && file.mtime_ns == Some(mtime) {
        return Ok(());
    }
    let (sha, size) = sha256_file(path).with_context(|| format!("cannot read {}", file.path))?;
    if sha != file.sha256 {
        bail!(
            "{} is not the file that was imported: its content changed (SHA-256 {} now, {} at \
             import; {size} bytes now, {} then). Put the imported file back, or point the \
             catalog at it with `facereel relink FOLDER`; to use the new content, import it \
             as a new clip",
            file.path,
            &sha[..12],
            &file.sha256[..12.min(file.sha256.len())],
            file.size
        );
    }
    cat.set_file_mtime(file.id, mtime)?;
    Ok(())
}

/// Whether the file at `file.path` holds the imported content (`false` when
/// it is missing or changed), by the same check as [`verify_media`].
pub fn media_matches(file: &MediaFile) -> bool {
    let path = Path::new(&file.path);
    let Ok(meta) = std::fs::metadata(path) else {
        return false;
    };
    if !meta.is_file() || meta.len() != file.size as u64 {
        return false;
    }
    if file.mtime_ns == Some(mtime_ns(&meta)) {
        return true;
    }
    sha256_file(path).is_ok_and(|(sha, _)| sha == file.sha256)
}

/// What importing one file did.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ImportOutcome {
    /// The file.
    pub path: String,
    /// Added, or already there.
    #[serde(flatten)]
    pub outcome: NewOutcome,
    /// Its SHA-256.
    pub sha256: String,
}

/// Import one file as one clip: check the request, probe, hash, and register
/// in one transaction. Every check runs before anything is written.
pub fn import_file(
    cat: &Catalog,
    path: &Path,
    req: &ImportRequest,
    allow_stills: bool,
) -> Result<ImportOutcome> {
    let label = req.label.clone().ok_or_else(|| {
        anyhow!("no label: give --label, a {{label}} in --pattern, or a label column in the plan")
    })?;
    cat.labels().validate(&label, req.side)?;
    let actor = req.actor.clone().ok_or_else(|| {
        anyhow!("no actor: give --actor, an {{actor}} in --pattern, or an actor column in the plan")
    })?;
    cat.actor_id(&actor)?;
    let session = req.session.clone().ok_or_else(|| {
        anyhow!("no session: give --session, a {{session}} in --pattern, or a session column in the plan")
    })?;
    cat.session_id(&session)?;
    let probe = media::probe(path)?;
    if !allow_stills {
        refuse_still(path, &probe)?;
    }
    let mtime_ns = std::fs::metadata(path).ok().map(|m| mtime_ns(&m));
    let (sha256, size) = sha256_file(path).context("cannot read the file")?;
    let abs = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    let clip = NewClip {
        sha256: sha256.clone(),
        path: abs.display().to_string(),
        size,
        probe,
        actor,
        session,
        label,
        side: req.side,
        take: req.take.clone().unwrap_or_default(),
        seg_from: req.from.unwrap_or(0.0),
        seg_to: req.to,
    };
    let outcome = cat.add_clip(&clip)?;
    // The time the content was hashed at, so that the next check of an
    // unchanged file need not hash it again.
    if let (NewOutcome::Added(id), Some(t)) = (&outcome, mtime_ns) {
        let file = cat.file(cat.clip(*id)?.file_id)?;
        if file.path == clip.path && file.mtime_ns.is_none() {
            cat.set_file_mtime(file.id, t)?;
        }
    }
    Ok(ImportOutcome {
        path: abs.display().to_string(),
        outcome,
        sha256,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_extracts_fields() {
        let p = Pattern::new("{actor}_{label}_{take}").unwrap();
        let r = p.apply(Path::new("/x/ana_closed_03.mp4")).unwrap();
        assert_eq!(r.actor.as_deref(), Some("ana"));
        assert_eq!(r.label.as_deref(), Some("closed"));
        assert_eq!(r.take.as_deref(), Some("03"));
        let p = Pattern::new("{session}-{actor}-{label}-{side}-{*}").unwrap();
        let r = p
            .apply(Path::new("day1-bo-wink-left-extra-bits.mov"))
            .unwrap();
        assert_eq!(r.session.as_deref(), Some("day1"));
        assert_eq!(r.side, Some(Side::Left));
    }

    #[test]
    fn pattern_errors_are_clear() {
        assert!(Pattern::new("{actor}_{colour}")
            .unwrap_err()
            .to_string()
            .contains("colour"));
        assert!(Pattern::new("{actor").is_err());
        let p = Pattern::new("{actor}_{label}_{take}").unwrap();
        let e = p
            .apply(Path::new("nounderscores.mp4"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("nounderscores") && e.contains("does not match"),
            "{e}"
        );
    }

    #[test]
    fn times_parse() {
        assert_eq!(parse_time("12.5").unwrap(), 12.5);
        assert_eq!(parse_time("1:02.5").unwrap(), 62.5);
        assert_eq!(parse_time("1:00:00").unwrap(), 3600.0);
        assert!(parse_time("soon").is_err());
        assert!(parse_time("-3").is_err());
    }

    #[test]
    fn plan_rows_resolve_relative_paths() {
        let dir = tempfile::tempdir().unwrap();
        let plan = dir.path().join("plan.csv");
        std::fs::write(
            &plan,
            "path,actor,label,side,from,to\nclips/a.mp4,ana,wink,left,0:01,2.5\nb.mp4,bo,open,,,\n",
        )
        .unwrap();
        let p = ImportPlan::load(&plan).unwrap();
        assert_eq!(p.rows.len(), 2);
        assert_eq!(p.rows[0].0, dir.path().join("clips/a.mp4"));
        assert_eq!(p.rows[0].1.side, Some(Side::Left));
        assert_eq!(p.rows[0].1.from, Some(1.0));
        assert_eq!(p.rows[0].1.to, Some(2.5));
        assert_eq!(p.rows[1].1.label.as_deref(), Some("open"));
        assert_eq!(p.rows[1].1.side, None);
        std::fs::write(&plan, "path,side\na.mp4,left\nb.mp4,up\n").unwrap();
        let e = format!("{:#}", ImportPlan::load(&plan).unwrap_err());
        assert!(
            e.contains("line 3, column side") && e.contains("\"up\""),
            "{e}"
        );
        std::fs::write(&plan, "path,colour\na.mp4,red\n").unwrap();
        assert!(ImportPlan::load(&plan)
            .unwrap_err()
            .to_string()
            .contains("colour"));
    }

    /// A loop of links (to the parent and to the folder itself) ends: links
    /// are skipped unless asked, and when followed each folder is visited
    /// once; the bound stops a walk with its count.
    #[test]
    fn folder_walks_end_on_link_loops_and_stop_at_their_bound() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("a/b");
        std::fs::create_dir_all(&sub).unwrap();
        std::fs::write(sub.join("x.mp4"), b"").unwrap();
        std::fs::write(dir.path().join("a/y.MOV"), b"").unwrap();
        std::fs::write(dir.path().join("a/notes.txt"), b"").unwrap();
        std::os::unix::fs::symlink(dir.path(), sub.join("up")).unwrap();
        std::os::unix::fs::symlink(".", sub.join("self")).unwrap();
        let top = vec![dir.path().to_path_buf()];
        let mut counts = Vec::new();
        let w = collect_files(&top, WalkOptions::default(), &mut |n| counts.push(n)).unwrap();
        assert_eq!(w.files.len(), 2, "{w:?}");
        assert_eq!(w.links_skipped, 2);
        assert_eq!(w.repeats, 0);
        assert_eq!(counts.last(), Some(&w.entries));
        let opts = WalkOptions {
            follow_links: true,
            ..Default::default()
        };
        let w = collect_files(&top, opts, &mut |_| {}).unwrap();
        assert_eq!(w.files.len(), 2, "{w:?}");
        assert_eq!(w.repeats, 2);
        let tight = WalkOptions {
            follow_links: true,
            max_entries: 3,
        };
        let e = collect_files(&top, tight, &mut |_| {})
            .unwrap_err()
            .to_string();
        assert!(e.contains("stopped after 3 entries"), "{e}");
    }
}

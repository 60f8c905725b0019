//! Replacing files and folders so that a reader, a crash, a kill or a full
//! disk finds the old content or the new one, never part of either: the new
//! content is written beside its target and renamed over it (a rename within
//! one folder is atomic).

use anyhow::{anyhow, Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// A name beside `path` for its temporary stand-in (`.NAME.KIND-PID`): hidden,
/// in the same folder (so the rename is atomic), and per process (so two
/// writers do not share one).
pub fn beside(path: &Path, kind: &str) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{kind}-{}", std::process::id()))
}

/// Write `bytes` to `path`: into a temporary file beside it, flushed to the
/// disk, then renamed over `path`. On any failure `path` keeps what it held
/// and the temporary file is removed.
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = beside(path, "tmp");
    let written = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(anyhow!("cannot write {}: {e}", path.display()));
    }
    replace_file(&tmp, path)
}

/// Move the finished file `tmp` (beside `out`) over `out`. On failure `tmp`
/// is removed and `out` keeps what it held.
pub fn replace_file(tmp: &Path, out: &Path) -> Result<()> {
    std::fs::rename(tmp, out).map_err(|e| {
        let _ = std::fs::remove_file(tmp);
        anyhow!("cannot rename {} to {}: {e}", tmp.display(), out.display())
    })
}

/// Put the finished folder `tmp` (beside `out`) in place of `out`, which may
/// be missing or an empty folder. A folder with content is moved aside
/// first, put back if the rename fails, and removed only once the new one is
/// in place.
pub(crate) fn replace_dir(tmp: &Path, out: &Path) -> Result<()> {
    let empty = std::fs::read_dir(out).map(|mut d| d.next().is_none());
    match empty {
        Err(_) => {}
        Ok(true) => std::fs::remove_dir(out)
            .with_context(|| format!("cannot replace the empty folder {}", out.display()))?,
        Ok(false) => {
            let old = beside(out, "old");
            std::fs::rename(out, &old)
                .with_context(|| format!("cannot move the old {} aside", out.display()))?;
            if let Err(e) = std::fs::rename(tmp, out) {
                let _ = std::fs::rename(&old, out);
                return Err(anyhow!(
                    "cannot rename {} to {}: {e}",
                    tmp.display(),
                    out.display()
                ));
            }
            return std::fs::remove_dir_all(&old).with_context(|| {
                format!(
                    "{} is in place, but the old one is left in {}: remove it",
                    out.display(),
                    old.display()
                )
            });
        }
    }
    std::fs::rename(tmp, out)
        .with_context(|| format!("cannot rename {} to {}", tmp.display(), out.display()))
}

/// Write a folder whole: `fill` writes into a fresh temporary folder beside
/// `out`, which then takes `out`'s place (`replace_dir`). On any failure
/// the temporary folder is removed and `out` keeps what it held. Temporary
/// folders left beside `out` by runs that were killed are removed first.
pub fn write_dir<T>(out: &Path, fill: impl FnOnce(&Path) -> Result<T>) -> Result<T> {
    remove_dead_temps(out);
    let tmp = beside(out, "tmp");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)
            .with_context(|| format!("cannot clear the stale {}", tmp.display()))?;
    }
    std::fs::create_dir(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let done = fill(&tmp).and_then(|v| replace_dir(&tmp, out).map(|()| v));
    if done.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    done
}

/// Remove the `.NAME.tmp-PID` files and folders beside `path` whose process is
/// gone (a run killed with `kill -9`). Best effort: one that cannot be removed
/// only costs space.
pub fn remove_dead_temps(path: &Path) {
    if !Path::new("/proc/self").exists() {
        return;
    }
    let (Some(parent), Some(name)) = (path.parent(), path.file_name()) else {
        return;
    };
    let parent = if parent.as_os_str().is_empty() {
        Path::new(".")
    } else {
        parent
    };
    let prefix = format!(".{}.tmp-", name.to_string_lossy());
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(pid) = file
            .to_str()
            .and_then(|f| f.strip_prefix(&prefix))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !Path::new("/proc").join(pid.to_string()).exists() {
            let _ = match e.file_type() {
                Ok(t) if t.is_dir() => std::fs::remove_dir_all(e.path()),
                _ => std::fs::remove_file(e.path()),
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn write_replaces_and_leaves_nothing_beside() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.json");
        write(&p, b"one").unwrap();
        write(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        assert_eq!(names(d.path()), ["a.json"]);
    }

    #[test]
    fn a_failed_write_keeps_the_old_file() {
        let d = tempfile::tempdir().unwrap();
        // A folder in the file's place: the rename over it fails.
        let p = d.path().join("x");
        std::fs::create_dir(&p).unwrap();
        std::fs::write(p.join("kept"), b"k").unwrap();
        let e = write(&p, b"new").unwrap_err().to_string();
        assert!(e.contains("x"), "{e}");
        assert_eq!(names(d.path()), ["x"]);
        assert_eq!(std::fs::read(p.join("kept")).unwrap(), b"k");
        // A missing folder: the error names the file.
        let e = write(&d.path().join("no/such.json"), b"z")
            .unwrap_err()
            .to_string();
        assert!(e.contains("such.json"), "{e}");
    }

    #[test]
    fn replace_dir_into_missing_empty_and_full_targets() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("set");
        for (round, prepare) in ["missing", "empty", "full"].iter().enumerate() {
            match *prepare {
                "empty" => {
                    let _ = std::fs::remove_dir_all(&out);
                    std::fs::create_dir(&out).unwrap();
                }
                "full" => {} // the previous round's set
                _ => {}
            }
            let tmp = beside(&out, "tmp");
            std::fs::create_dir(&tmp).unwrap();
            std::fs::write(tmp.join("n"), round.to_string()).unwrap();
            replace_dir(&tmp, &out).unwrap();
            assert_eq!(
                std::fs::read_to_string(out.join("n")).unwrap(),
                round.to_string()
            );
            assert_eq!(names(d.path()), ["set"], "{prepare}");
        }
    }

    #[test]
    fn write_dir_fills_a_fresh_folder_and_cleans_up_after_a_failure() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("set");
        // A dead run's leftover (no process has pid u32::MAX - 1).
        let dead = d.path().join(format!(".set.tmp-{}", u32::MAX - 1));
        std::fs::create_dir(&dead).unwrap();
        let n = write_dir(&out, |tmp| {
            std::fs::write(tmp.join("a"), b"1")?;
            Ok(7)
        })
        .unwrap();
        assert_eq!(n, 7);
        assert_eq!(std::fs::read(out.join("a")).unwrap(), b"1");
        assert_eq!(names(d.path()), ["set"]);
        let e = write_dir(&out, |tmp| -> Result<()> {
            std::fs::write(tmp.join("b"), b"2")?;
            anyhow::bail!("stopped half-way")
        })
        .unwrap_err();
        assert!(e.to_string().contains("half-way"), "{e}");
        assert_eq!(names(d.path()), ["set"]);
        assert_eq!(names(&out), ["a"]);
    }

    #[test]
    fn a_failed_replace_dir_keeps_the_old_folder() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("set");
        std::fs::create_dir(&out).unwrap();
        std::fs::write(out.join("old"), b"o").unwrap();
        // The new folder does not exist: the rename fails after the old one moved aside.
        let e = replace_dir(&d.path().join(".missing"), &out)
            .unwrap_err()
            .to_string();
        assert!(e.contains("set"), "{e}");
        assert_eq!(std::fs::read(out.join("old")).unwrap(), b"o");
        assert_eq!(names(d.path()), ["set"]);
    }
}

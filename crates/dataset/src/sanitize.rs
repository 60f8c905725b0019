//! Path components made from catalog names (actors, sessions, labels).
//!
//! The catalog restricts actor and session names, but a label set is user
//! data and catalogs can be edited by other tools, so the export never trusts
//! a name: every component it writes goes through [`component`], and every
//! relative path is checked by [`checked_relative`] before it is joined to
//! the export folder.

use sha2::{Digest, Sha256};
use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Result};

/// Longest kept part of a name; the hash suffix keeps long names distinct.
const MAX_KEPT: usize = 48;

/// A safe file or folder name for `name`: ASCII letters, digits, '-' and '_'
/// only. A name that had to change (or is empty, or is a reserved device
/// name on Windows) gets `_x` and 8 hex digits of its SHA-256 appended, so two
/// different names never map to the same component ("a/b" and "a_b" stay
/// apart) and the result is the same on every run.
pub fn component(name: &str) -> String {
    let mut kept: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let reserved = is_windows_reserved(&kept);
    let changed = kept != name || kept.is_empty() || reserved || kept.len() > MAX_KEPT;
    kept.truncate(MAX_KEPT);
    if changed {
        let digest = Sha256::digest(name.as_bytes());
        kept.push_str("_x");
        kept.push_str(&facereel_core::hash::hex(&digest[..4]));
    }
    kept
}

fn is_windows_reserved(s: &str) -> bool {
    let u = s.to_ascii_uppercase();
    matches!(u.as_str(), "CON" | "PRN" | "AUX" | "NUL")
        || ((u.starts_with("COM") || u.starts_with("LPT"))
            && u.len() == 4
            && u.as_bytes()[3].is_ascii_digit())
}

/// `rel` as a path under the export folder, refused unless it is made of
/// plain components only (no root, no `..`, no `.`, nothing empty).
pub fn checked_relative(rel: &str) -> Result<PathBuf> {
    let p = Path::new(rel);
    if rel.is_empty() || p.components().any(|c| !matches!(c, Component::Normal(_))) {
        bail!("refusing to write {rel:?}: not a plain relative path inside the export");
    }
    Ok(p.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_names_stay_as_they_are() {
        assert_eq!(component("ana"), "ana");
        assert_eq!(component("day_1-b"), "day_1-b");
    }

    #[test]
    fn hostile_names_become_one_safe_component() {
        for name in [
            "..",
            ".",
            "",
            "../../etc/passwd",
            "/etc/passwd",
            "a/b",
            "a\\b",
            "C:\\x",
            "\"quoted\"",
            "it's",
            "Zoë",
            "名前",
            "con",
            "LPT1",
            "a\0b",
            "\n",
            &"x".repeat(300),
        ] {
            let c = component(name);
            assert!(
                !c.is_empty() && c.len() <= MAX_KEPT + 10,
                "{name:?} -> {c:?}"
            );
            assert!(
                c.chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_'),
                "{name:?} -> {c:?}"
            );
            assert!(checked_relative(&c).is_ok(), "{name:?} -> {c:?}");
            assert_eq!(component(name), c, "stable");
        }
        assert_ne!(component("a/b"), component("a_b"));
        assert_ne!(component("a.b"), component("a_b"));
    }

    #[test]
    fn relative_paths_must_stay_inside() {
        assert!(checked_relative("blink/train/open/a.png").is_ok());
        for bad in ["", "/abs", "../x", "a/../../x", "./a"] {
            assert!(checked_relative(bad).is_err(), "{bad:?}");
        }
    }
}

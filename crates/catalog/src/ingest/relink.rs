//! Finding moved media files again by their content (`facereel relink`):
//! a file the catalog names that is missing, or present but changed, is
//! looked for among candidate files of the same size, matched by SHA-256,
//! and the catalog pointed at it.

use anyhow::{Context, Result};
use serde::Serialize;
use std::path::PathBuf;

use super::import::{media_matches, mtime_ns};
use crate::{Catalog, MediaFile};

/// A file found again.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Relinked {
    /// The catalog's id of the file.
    pub file_id: i64,
    /// The path the catalog had.
    pub old: String,
    /// The path it has now.
    pub new: String,
}

/// What a relink did.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Relink {
    /// The files found again, each once.
    pub relinked: Vec<Relinked>,
    /// The paths of the lost files not found among the candidates.
    pub still_missing: Vec<String>,
}

/// The catalog's files that are missing or no longer what was imported.
pub fn lost_files(cat: &Catalog) -> Result<Vec<MediaFile>> {
    Ok(cat
        .files()?
        .into_iter()
        .filter(|f| !media_matches(f))
        .collect())
}

/// Look for each of `lost` among `candidates` and point the catalog at the
/// first file with its content. Only candidates of a lost file's size are
/// hashed. `on_candidate` is called once per candidate looked at.
pub fn relink(
    cat: &Catalog,
    lost: &[MediaFile],
    candidates: &[PathBuf],
    on_candidate: &mut dyn FnMut(),
) -> Result<Relink> {
    let mut done: Vec<Relinked> = Vec::new();
    for p in candidates {
        on_candidate();
        let Ok(meta) = std::fs::metadata(p) else {
            continue;
        };
        let wanted =
            |f: &&MediaFile| f.size as u64 == meta.len() && !done.iter().any(|d| d.file_id == f.id);
        if !lost.iter().any(|f| wanted(&f)) {
            continue;
        }
        let (sha, _) =
            facereel_core::hash::sha256_file(p).with_context(|| p.display().to_string())?;
        if let Some(f) = lost.iter().filter(wanted).find(|f| f.sha256 == sha) {
            let new = std::fs::canonicalize(p)
                .unwrap_or_else(|_| p.clone())
                .display()
                .to_string();
            cat.set_file_path(f.id, &new)?;
            cat.set_file_mtime(f.id, mtime_ns(&meta))?;
            done.push(Relinked {
                file_id: f.id,
                old: f.path.clone(),
                new,
            });
        }
    }
    let still_missing = lost
        .iter()
        .filter(|f| !done.iter().any(|d| d.file_id == f.id))
        .map(|f| f.path.clone())
        .collect();
    Ok(Relink {
        relinked: done,
        still_missing,
    })
}

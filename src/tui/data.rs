//! What the TUI reads from the catalog (a snapshot, reloaded when another
//! writer commits) and the edits it makes, each one catalog transaction with
//! its audit rows. Every edit returns its inverse, which is what undo applies.

use anyhow::{anyhow, Result};
use std::path::{Path, PathBuf};

use crate::catalog::{Catalog, Clip, ClipFilter, EvalRun, Exclusion, Status};
use crate::labels::Side;

/// A model file, for the Models view.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelEntry {
    pub name: String,
    pub kind: String,
    pub path: String,
    pub bytes: u64,
    pub sha256: Option<String>,
    /// Why the file cannot be used as its kind, once it has been looked at.
    pub error: Option<String>,
    /// Its metadata, one `key: value` line each (classifiers).
    pub metadata: Vec<String>,
}

/// What looking at a model file found (off the UI thread).
#[derive(Clone, Debug, PartialEq)]
pub struct ModelFacts {
    pub path: String,
    pub sha256: String,
    pub kind: Option<String>,
    pub error: Option<String>,
    pub metadata: Vec<String>,
}
#[derive(Clone, Debug)]
pub struct Snapshot {
    pub catalog: String,
    pub status: Status,
    pub clips: Vec<Clip>,
    pub actors: Vec<String>,
    /// Exclusions of every clip, by clip id.
    pub exclusions: Vec<Exclusion>,
    pub models: Vec<ModelEntry>,
    /// Evaluation runs of the classifiers, newest first.
    pub evals: Vec<EvalRun>,
    /// SQLite's data_version when this was read.
    pub version: i64,
    /// Width over height of each media file's picture as displayed, by file id.
    pub aspects: std::collections::BTreeMap<i64, f32>,
}

impl Snapshot {
    /// Width over height of a clip's picture (16:9 when unknown).
    pub fn aspect(&self, clip: i64) -> f32 {
        self.clips
            .iter()
            .find(|c| c.id == clip)
            .and_then(|c| self.aspects.get(&c.file_id))
            .copied()
            .filter(|a| a.is_finite() && *a > 0.0)
            .unwrap_or(16.0 / 9.0)
    }

    pub fn exclusions_of(&self, clip: i64) -> impl Iterator<Item = &Exclusion> {
        self.exclusions.iter().filter(move |e| e.clip_id == clip)
    }
}

pub fn load(cat: &Catalog, model_dirs: &[PathBuf]) -> Result<Snapshot> {
    let clips = cat.clips(&ClipFilter::default())?;
    let mut exclusions = Vec::new();
    for c in &clips {
        exclusions.extend(cat.exclusions(c.id)?);
    }
    let evals = cat.list_eval_runs(None, 500)?;
    let mut models = list_models(model_dirs);
    // Models evaluated elsewhere (another folder) are listed too, if still there.
    for r in &evals {
        let known = models.iter().any(|m| {
            std::fs::canonicalize(&m.path).ok() == std::fs::canonicalize(&r.model_path).ok()
        });
        if !known && Path::new(&r.model_path).is_file() {
            let p = Path::new(&r.model_path);
            models.push(ModelEntry {
                name: p
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                kind: r.kind.clone(),
                path: r.model_path.clone(),
                bytes: std::fs::metadata(p).map(|m| m.len()).unwrap_or(0),
                sha256: None,
                error: None,
                metadata: Vec::new(),
            });
        }
    }
    let aspects = cat
        .files()?
        .iter()
        .filter_map(|f| {
            let (w, h) = f.probe.display_size();
            (w > 0 && h > 0).then(|| (f.id, w as f32 / h as f32))
        })
        .collect();
    dedupe_models(&mut models);
    Ok(Snapshot {
        aspects,
        catalog: cat.path().display().to_string(),
        status: cat.status_of(&clips, None, None)?,
        actors: cat.actors()?.into_iter().map(|a| a.name).collect(),
        clips,
        exclusions,
        models,
        evals,
        version: cat.data_version()?,
    })
}

/// One row per file: the same file reached through two folders (`models`
/// and its absolute path, a model's own folder given again) is listed once.
/// Where two files share a name, their rows say which folder each is in.
pub fn dedupe_models(models: &mut Vec<ModelEntry>) {
    let mut seen = std::collections::HashSet::new();
    models.retain(|m| {
        let key = std::fs::canonicalize(&m.path).unwrap_or_else(|_| PathBuf::from(&m.path));
        seen.insert(key)
    });
    let names: Vec<String> = models.iter().map(|m| m.name.clone()).collect();
    for m in models.iter_mut() {
        if names.iter().filter(|n| **n == m.name).count() > 1 {
            m.name = m.path.clone();
        }
    }
}

/// The ONNX models and dlib predictors in the given folders, without hashing
/// them (hashes come later, off the UI thread).
pub fn list_models(dirs: &[PathBuf]) -> Vec<ModelEntry> {
    let mut out = Vec::new();
    for dir in dirs {
        let Ok(rd) = std::fs::read_dir(dir) else {
            continue;
        };
        let mut files: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
        files.sort();
        for p in files {
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let Some(kind) = model_kind(&name) else {
                continue;
            };
            out.push(ModelEntry {
                name,
                kind: kind.to_string(),
                path: p.display().to_string(),
                bytes: std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0),
                sha256: None,
                error: None,
                metadata: Vec::new(),
            });
        }
    }
    out
}

/// What a model file is for, from its name (the classifiers carry their
/// kind in their metadata too; the face models are known by name).
fn model_kind(name: &str) -> Option<&'static str> {
    let lower = name.to_ascii_lowercase();
    if lower.ends_with(".dat") && lower.contains("shape_predictor") {
        return Some("landmarks (dlib)");
    }
    if !lower.ends_with(".onnx") {
        return None;
    }
    Some(if lower.starts_with("face_detection") {
        "face detector"
    } else if lower.starts_with("iris") {
        "iris"
    } else if lower.contains("blink") {
        "blink"
    } else if lower.contains("special") {
        "special"
    } else if lower.contains("l2w") {
        // The spelling the model's own metadata uses (`models show`).
        "l2w"
    } else {
        "onnx"
    })
}

/// Hash a model file and, for an ONNX classifier, read its kind and
/// metadata and check its shapes (what `facereel models show` does).
pub fn model_facts(path: &str) -> Option<ModelFacts> {
    let p = Path::new(path);
    let is_face_model = p
        .file_name()
        .map(|n| n.to_string_lossy().to_ascii_lowercase())
        .is_some_and(|n| n.starts_with("face_detection") || n.starts_with("iris"));
    if p.extension().is_some_and(|x| x == "onnx") && !is_face_model {
        let info = crate::models::registry::inspect(p).ok()?;
        return Some(ModelFacts {
            path: path.to_string(),
            sha256: info.sha256,
            kind: info.kind.map(|k| k.name().to_string()),
            error: info.error,
            metadata: info
                .metadata
                .iter()
                .map(|(k, v)| match v {
                    serde_json::Value::String(s) => format!("{k}: {s}"),
                    other => format!("{k}: {other}"),
                })
                .collect(),
        });
    }
    Some(ModelFacts {
        path: path.to_string(),
        sha256: crate::hash::sha256_file(p).ok()?.0,
        kind: None,
        error: None,
        metadata: Vec::new(),
    })
}

/// One change to the catalog, as the TUI makes it.
#[derive(Clone, Debug, PartialEq)]
pub enum Edit {
    Label {
        clip: i64,
        label: String,
        side: Option<Side>,
    },
    Actor {
        clip: i64,
        actor: String,
    },
    Trim {
        clip: i64,
        trim_in: Option<u32>,
        trim_out: Option<u32>,
    },
    Exclude {
        clip: i64,
        from: u32,
        to: u32,
        reason: String,
    },
    RemoveExclusion {
        id: i64,
        /// What it covered, to say so.
        clip: i64,
        from: u32,
        to: u32,
    },
}

impl Edit {
    /// The clip the edit changes.
    pub fn clip(&self) -> i64 {
        match self {
            Edit::Label { clip, .. }
            | Edit::Actor { clip, .. }
            | Edit::Trim { clip, .. }
            | Edit::Exclude { clip, .. }
            | Edit::RemoveExclusion { clip, .. } => *clip,
        }
    }

    /// What the status bar says once it is done: `undo` when it puts back
    /// what an earlier edit changed (`clip 2: restored trim 20..300`).
    pub fn describe(&self, undo: bool) -> String {
        let again = if undo { "restored " } else { "" };
        match self {
            Edit::Label { clip, label, side } => match side {
                Some(s) => format!("clip {clip}: {again}label {label} ({s})"),
                None => format!("clip {clip}: {again}label {label}"),
            },
            Edit::Actor { clip, actor } => format!("clip {clip}: {again}actor {actor}"),
            Edit::Trim {
                clip,
                trim_in: None,
                trim_out: None,
            } => format!("clip {clip}: trim cleared"),
            Edit::Trim {
                clip,
                trim_in,
                trim_out,
            } => {
                let show = |v: &Option<u32>| v.map(|x| x.to_string()).unwrap_or_default();
                format!(
                    "clip {clip}: {again}trim {}..{}",
                    show(trim_in),
                    show(trim_out)
                )
            }
            Edit::Exclude {
                clip,
                from,
                to,
                reason,
            } => {
                if undo {
                    format!("clip {clip}: restored exclusion of frames {from}..={to} ({reason})")
                } else {
                    format!("clip {clip}: excluded frames {from}..={to}")
                }
            }
            Edit::RemoveExclusion { clip, from, to, .. } => {
                format!("clip {clip}: exclusion of frames {from}..={to} removed")
            }
        }
    }
}

/// Apply an edit in one transaction; returns the edit that undoes it.
pub fn apply(cat: &Catalog, edit: &Edit, who: &str) -> Result<Edit> {
    Ok(match edit {
        Edit::Label { clip, label, side } => {
            let old = cat.clip(*clip)?;
            cat.set_label(*clip, label, *side, who)?;
            Edit::Label {
                clip: *clip,
                label: old.label,
                side: old.side,
            }
        }
        Edit::Actor { clip, actor } => {
            let old = cat.clip(*clip)?;
            cat.set_actor(*clip, actor, who)?;
            Edit::Actor {
                clip: *clip,
                actor: old.actor,
            }
        }
        Edit::Trim {
            clip,
            trim_in,
            trim_out,
        } => {
            let old = cat.clip(*clip)?;
            cat.set_trim(*clip, *trim_in, *trim_out, who)?;
            Edit::Trim {
                clip: *clip,
                trim_in: old.trim_in,
                trim_out: old.trim_out,
            }
        }
        Edit::Exclude {
            clip,
            from,
            to,
            reason,
        } => {
            let id = cat.add_exclusion(*clip, *from, *to, reason, who)?;
            Edit::RemoveExclusion {
                id,
                clip: *clip,
                from: *from,
                to: *to,
            }
        }
        Edit::RemoveExclusion { id, .. } => {
            let ex = cat
                .exclusion(*id)?
                .ok_or_else(|| anyhow!("no exclusion {id}: it was removed already"))?;
            cat.remove_exclusion(*id, who)?;
            Edit::Exclude {
                clip: ex.clip_id,
                from: ex.from,
                to: ex.to,
                reason: ex.reason,
            }
        }
    })
}

//! The landmark-similarity metric (paper §4.3.3) of an l2w model on real
//! footage: per face record, the network's weights from the record's
//! aligned landmarks pose the character, and the actor's landmarks and the
//! posed character's (both aligned to the template) are compared by
//! `character::similarity::landmark_similarity`, in template pixels squared.
//! Reported per frame, per clip and per label.

use anyhow::{bail, Result};
use serde::Serialize;
use std::collections::BTreeMap;

use super::{aligned_landmarks, Aligned};
use facereel_character::similarity::{character_landmarks, landmark_similarity};
use facereel_character::Character;
use facereel_face::align::Template;
use facereel_face::record::FaceRecord;
use facereel_models::l2w::Landmarks2Weights;

/// A real face to score.
#[derive(Clone, Debug)]
pub struct Face {
    /// The clip's catalog id.
    pub clip: i64,
    /// The frame's index in the clip.
    pub frame: u32,
    /// The clip's actor.
    pub actor: String,
    /// The clip's label.
    pub label: String,
    /// The face stage's record.
    pub record: FaceRecord,
}

/// One face's landmark similarity.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FrameScore {
    /// The clip's catalog id.
    pub clip: i64,
    /// The frame's index in the clip.
    pub frame: u32,
    /// The clip's actor.
    pub actor: String,
    /// The clip's label.
    pub label: String,
    /// Landmark similarity (paper §4.3.3).
    pub similarity: f64,
}

/// The similarities of a group of frames.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct GroupScore {
    /// The clip id or label.
    pub key: String,
    /// Frames.
    pub frames: u64,
    /// Mean similarity.
    pub mean: f64,
    /// Median similarity.
    pub median: f64,
}

/// The similarities of every frame, and per clip and label.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Summary {
    /// Frames.
    pub frames: u64,
    /// Mean over all frames.
    pub mean: f64,
    /// Per clip.
    pub per_clip: Vec<GroupScore>,
    /// Per label.
    pub per_label: Vec<GroupScore>,
}

/// Map the model's outputs onto the character's target order; a model
/// trained for other targets is refused.
pub fn character_order(net: &Landmarks2Weights, c: &Character) -> Result<Vec<usize>> {
    let names = c.names();
    if net.targets().len() != names.len() {
        bail!(
            "the model gives {} targets, the character {} has {}: give the character it was trained for (--character)",
            net.targets().len(),
            c.name,
            names.len()
        );
    }
    names
        .iter()
        .map(|n| {
            net.targets().iter().position(|t| t == n).ok_or_else(|| {
                anyhow::anyhow!(
                    "the model has no target {n} of character {}: give the character it was trained for (--character)",
                    c.name
                )
            })
        })
        .collect()
}

/// Scores of `faces`, run through `net` in batches of `batch`.
pub fn score(
    net: &mut Landmarks2Weights,
    character: &Character,
    faces: &[Face],
    batch: usize,
    progress: &mut dyn FnMut(u64),
) -> Result<Vec<FrameScore>> {
    let order = character_order(net, character)?;
    let template = Template::default_template()?;
    let mut out = Vec::with_capacity(faces.len());
    for chunk in faces.chunks(batch.max(1)) {
        let aligned: Vec<Aligned> = chunk
            .iter()
            .map(|f| aligned_landmarks(&f.record))
            .collect::<Result<_>>()?;
        let preds = net.predict_batch(&aligned)?;
        for (f, p) in chunk.iter().zip(&preds) {
            let w: Vec<f32> = order.iter().map(|&i| p[i]).collect();
            let posed = character_landmarks(character, &w)?;
            out.push(FrameScore {
                clip: f.clip,
                frame: f.frame,
                actor: f.actor.clone(),
                label: f.label.clone(),
                similarity: landmark_similarity(&f.record.landmarks, &posed, &template)?,
            });
        }
        progress(out.len() as u64);
    }
    Ok(out)
}

fn group(scores: &[FrameScore], key: &dyn Fn(&FrameScore) -> String) -> Vec<GroupScore> {
    let mut by: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for s in scores {
        by.entry(key(s)).or_default().push(s.similarity);
    }
    by.into_iter()
        .map(|(k, mut v)| {
            v.sort_by(f64::total_cmp);
            let n = v.len();
            let median = if n % 2 == 1 {
                v[n / 2]
            } else {
                (v[n / 2 - 1] + v[n / 2]) / 2.0
            };
            GroupScore {
                key: k,
                frames: n as u64,
                mean: v.iter().sum::<f64>() / n as f64,
                median,
            }
        })
        .collect()
}

/// Means and medians of `scores`, overall, per clip and per label.
pub fn summarise(scores: &[FrameScore]) -> Summary {
    let n = scores.len();
    Summary {
        frames: n as u64,
        mean: if n == 0 {
            f64::NAN
        } else {
            scores.iter().map(|s| s.similarity).sum::<f64>() / n as f64
        },
        per_clip: group(scores, &|s| s.clip.to_string()),
        per_label: group(scores, &|s| s.label.clone()),
    }
}

/// The usable faces of decoded clips (all of them, or those of `clips`):
/// frames inside the trim and outside exclusions, with a face record that
/// is neither a poor fit nor at the border (their landmarks are guesses).
pub fn catalog_faces(cat: &facereel_catalog::Catalog, clips: &[i64]) -> Result<Vec<Face>> {
    use facereel_catalog::ClipFilter;
    use facereel_face::record::flags;
    let all = cat.clips(&ClipFilter {
        ids: clips.to_vec(),
        ..ClipFilter::default()
    })?;
    for id in clips {
        if !all.iter().any(|c| c.id == *id) {
            bail!("no clip {id} in the catalog: see `facereel clips`");
        }
    }
    let mut out = Vec::new();
    for c in all {
        if c.status != "decoded" {
            if !clips.is_empty() {
                bail!(
                    "clip {} is {}: decode it first (`facereel decode {}`)",
                    c.id,
                    c.status,
                    c.id
                );
            }
            continue;
        }
        let frames = cat.frames(c.id, 0, u32::MAX)?;
        let usable: std::collections::BTreeSet<u32> = frames
            .iter()
            .filter(|f| f.in_trim && !f.excluded)
            .map(|f| f.idx)
            .collect();
        for f in cat.faces(c.id, 0, u32::MAX)? {
            let Some(r) = f.record else { continue };
            if !usable.contains(&f.idx) || r.flags & (flags::POOR_FIT | flags::AT_BORDER) != 0 {
                continue;
            }
            out.push(Face {
                clip: c.id,
                frame: f.idx,
                actor: c.actor.clone(),
                label: c.label.clone(),
                record: r,
            });
        }
    }
    Ok(out)
}

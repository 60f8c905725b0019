//! The network against the per-frame fit and against all-zero weights, on
//! real footage: what `facereel eval-retarget` prints.
//!
//! For every face, three sets of weights pose the character: the network's,
//! the fit's (`character::fit`, the floor the network can reach) and zero
//! (the character's neutral, the ceiling). Each is scored by
//! - **landmark similarity** (paper §4.3.3): the actor's landmarks against
//!   the posed character's, both aligned to the template;
//! - **expression similarity**: the same on deltas, the actor's aligned
//!   landmarks minus the actor's neutral against the posed character's minus
//!   the character's neutral, so an actor's own face shape does not count;
//! - the **share of the fit's gain** over zero weights the network recovers,
//!   `(zero - net) / (zero - fit)`, for both similarities;
//! - the **mean weight on neutral frames** (per actor, the tenth of their
//!   frames nearest their neutral), overall and for the highest target;
//! - **jitter**: the mean absolute change of a weight from one frame to the
//!   next of a clip.
//!
//! The expression similarity and the neutral frames measure from each
//! actor's neutral estimated over the evaluated frames
//! (`Fitter::neutral_of`), whatever the solvers are given, so the figures of
//! every mode are on one scale. What the network and the fit see is the
//! solvers' own (`l2w::solver`): with `Neutral::Actor` the actor's
//! expression carried onto the character's neutral (aligned landmarks minus
//! the actor's neutral plus the character's), the neutral being the one
//! stored for the actor where given, else the estimate; with
//! `Neutral::Online` the same from a neutral learnt along each clip; with
//! `Neutral::Off` the landmarks as they are.

use anyhow::Result;
use serde::Serialize;
use std::collections::BTreeMap;

use super::eval::{character_order, Face};
pub use super::solver::Neutral;
use super::solver::{carry, OnlineNeutral};
use super::Aligned;
use facereel_character::fit::{mean_sq, Fitter};
use facereel_character::similarity::{aligned, character_landmarks};
use facereel_character::Character;
use facereel_face::align::Template;
use facereel_face::TemplatePoint;
use facereel_models::l2w::Landmarks2Weights;

/// One method's scores on one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Scores {
    /// Landmark similarity (paper §4.3.3).
    pub similarity: f64,
    /// Expression similarity (deltas from each neutral).
    pub expression: f64,
}

/// One frame, scored three ways.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FrameComparison {
    /// The clip's catalog id.
    pub clip: i64,
    /// The frame's index in the clip.
    pub frame: u32,
    /// The clip's actor.
    pub actor: String,
    /// The clip's label.
    pub label: String,
    /// The network's scores (when a network is given).
    pub net: Option<Scores>,
    /// The per-frame fit's.
    pub fit: Scores,
    /// All-zero weights'.
    pub zero: Scores,
    /// The frame is one of its actor's nearest to their neutral.
    pub neutral_frame: bool,
    /// The network's weights, for jitter.
    #[serde(skip)]
    pub net_weights: Option<Vec<f32>>,
    /// The fit's weights, for jitter.
    #[serde(skip)]
    pub fit_weights: Vec<f32>,
}

/// The figures of a group of frames.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Figures {
    /// The clip id or label the group is, or `all`.
    pub key: String,
    /// Frames in the group.
    pub frames: u64,
    /// Mean landmark similarity of the network's weights.
    pub similarity_net: Option<f64>,
    /// The same of the fit's.
    pub similarity_fit: f64,
    /// The same of zero weights.
    pub similarity_zero: f64,
    /// Mean expression similarity of the network's weights.
    pub expression_net: Option<f64>,
    /// The same of the fit's.
    pub expression_fit: f64,
    /// The same of zero weights.
    pub expression_zero: f64,
    /// `(zero - net) / (zero - fit)` of the two similarities.
    pub share_similarity: Option<f64>,
    /// The same of the two expression similarities.
    pub share_expression: Option<f64>,
    /// Mean weight over the group's neutral frames and every target, and
    /// the largest per-target mean there.
    pub neutral_frames: u64,
    /// The network's mean weight on the neutral frames.
    pub neutral_mean_net: Option<f64>,
    /// The network's largest per-target mean there.
    pub neutral_max_net: Option<f64>,
    /// The fit's mean weight on the neutral frames.
    pub neutral_mean_fit: Option<f64>,
    /// The fit's largest per-target mean there.
    pub neutral_max_fit: Option<f64>,
    /// Mean absolute frame-to-frame change of the network's weights.
    pub jitter_net: Option<f64>,
    /// The same of the fit's.
    pub jitter_fit: Option<f64>,
}

/// Every figure, overall and per clip and label.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// What the solvers measured from.
    pub neutral: Neutral,
    /// Over every frame.
    pub overall: Figures,
    /// Per clip.
    pub per_clip: Vec<Figures>,
    /// Per label.
    pub per_label: Vec<Figures>,
}

/// The fraction of each actor's frames counted as their neutral frames.
pub(crate) const NEUTRAL_FRACTION: f64 = 0.1;

/// Score `faces` (in clip and frame order) three ways; `net` is optional
/// (the fit and zero weights need no model). `stored` holds the neutrals
/// stored in the catalog, by actor, in the network's frame.
pub fn compare(
    mut net: Option<&mut Landmarks2Weights>,
    character: &Character,
    faces: &[Face],
    neutral: Neutral,
    stored: &BTreeMap<String, Vec<TemplatePoint>>,
    progress: &mut dyn FnMut(u64),
) -> Result<Vec<FrameComparison>> {
    let template = Template::default_template()?;
    let fitter = Fitter::new(character, &template)?;
    let order = match net.as_deref() {
        Some(n) => Some(character_order(n, character)?),
        None => None,
    };
    let n_targets = character.blendshapes.len();
    let zero_pose = character_landmarks(character, &vec![0.0; n_targets])?;
    let zero_aligned = aligned(&zero_pose, &template)?;
    let mut actor_frames: BTreeMap<&str, Vec<Vec<TemplatePoint>>> = BTreeMap::new();
    // The network reads the face stage's own alignment (the record's
    // transform); its neutral is taken in that frame too.
    let mut actor_net_frames: BTreeMap<&str, Vec<Vec<TemplatePoint>>> = BTreeMap::new();
    let mut face_aligned = Vec::with_capacity(faces.len());
    for f in faces {
        let a = aligned(&f.record.landmarks, &template)?;
        actor_frames.entry(&f.actor).or_default().push(a.clone());
        face_aligned.push(a);
        let b = super::aligned_landmarks(&f.record)?;
        actor_net_frames
            .entry(&f.actor)
            .or_default()
            .push(b.iter().map(|p| TemplatePoint(*p)).collect());
    }
    let neutrals: BTreeMap<&str, Vec<TemplatePoint>> = actor_frames
        .iter()
        .filter_map(|(k, v)| fitter.neutral_of(v).map(|n| (*k, n)))
        .collect();
    let net_neutrals: BTreeMap<&str, Vec<TemplatePoint>> = actor_net_frames
        .iter()
        .filter_map(|(k, v)| fitter.neutral_of(v).map(|n| (*k, n)))
        .collect();
    // What each face's solvers measure from.
    let mut online: Option<(i64, OnlineNeutral)> = None;
    let mut given: Vec<Option<Vec<TemplatePoint>>> = Vec::with_capacity(faces.len());
    for f in faces {
        given.push(match neutral {
            Neutral::Off => None,
            Neutral::Actor => stored
                .get(&f.actor)
                .or_else(|| net_neutrals.get(f.actor.as_str()))
                .cloned(),
            Neutral::Online => {
                if online.as_ref().is_none_or(|(c, _)| *c != f.clip) {
                    online = Some((f.clip, OnlineNeutral::default()));
                }
                let a = super::aligned_landmarks(&f.record)?;
                online
                    .as_mut()
                    .and_then(|(_, o)| o.push(&a, &fitter).map(|n| n.to_vec()))
            }
        });
    }
    // Each actor's frames nearest their neutral.
    let mut near: BTreeMap<&str, f64> = BTreeMap::new();
    for (actor, frames) in &actor_frames {
        let Some(n) = neutrals.get(actor) else {
            continue;
        };
        let mut d: Vec<f64> = frames.iter().map(|f| mean_sq(f, n)).collect();
        d.sort_by(f64::total_cmp);
        let k = ((d.len() as f64 * NEUTRAL_FRACTION).ceil() as usize).clamp(1, d.len());
        near.insert(actor, d[k - 1]);
    }
    let mut out = Vec::with_capacity(faces.len());
    for (chunk_i, chunk) in faces.chunks(64).enumerate() {
        let base = chunk_i * 64;
        let inputs: Vec<Aligned> = chunk
            .iter()
            .enumerate()
            .map(|(i, f)| {
                let a = super::aligned_landmarks(&f.record)?;
                Ok(match &given[base + i] {
                    Some(n) => carry(&a, n, &zero_aligned),
                    None => a,
                })
            })
            .collect::<Result<_>>()?;
        let preds = match net.as_deref_mut() {
            Some(n) => Some(n.predict_batch(&inputs)?),
            None => None,
        };
        for (i, f) in chunk.iter().enumerate() {
            let own = &face_aligned[base + i];
            let own_neutral = neutrals.get(f.actor.as_str());
            let fit_w = fitter.fit(&f.record.landmarks, &template, given[base + i].as_deref())?;
            let score = |w: &[f32]| -> Result<Scores> {
                let posed = aligned(&character_landmarks(character, w)?, &template)?;
                let similarity = mean_sq(own, &posed);
                let expression = match own_neutral {
                    Some(n) => {
                        let a: Vec<TemplatePoint> = own
                            .iter()
                            .zip(n)
                            .map(|(p, q)| TemplatePoint([p.0[0] - q.0[0], p.0[1] - q.0[1]]))
                            .collect();
                        let c: Vec<TemplatePoint> = posed
                            .iter()
                            .zip(&zero_aligned)
                            .map(|(p, q)| TemplatePoint([p.0[0] - q.0[0], p.0[1] - q.0[1]]))
                            .collect();
                        mean_sq(&a, &c)
                    }
                    None => similarity,
                };
                Ok(Scores {
                    similarity,
                    expression,
                })
            };
            let net_w: Option<Vec<f32>> = match (&preds, &order) {
                (Some(p), Some(o)) => Some(o.iter().map(|&k| p[i][k]).collect()),
                _ => None,
            };
            out.push(FrameComparison {
                clip: f.clip,
                frame: f.frame,
                actor: f.actor.clone(),
                label: f.label.clone(),
                net: net_w.as_deref().map(score).transpose()?,
                fit: score(&fit_w)?,
                zero: score(&vec![0.0; n_targets])?,
                neutral_frame: own_neutral
                    .zip(near.get(f.actor.as_str()))
                    .is_some_and(|(n, d)| mean_sq(own, n) <= *d),
                net_weights: net_w,
                fit_weights: fit_w,
            });
        }
        progress(out.len() as u64);
    }
    Ok(out)
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v {
        s += x;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

fn share(zero: f64, got: f64, floor: f64) -> Option<f64> {
    let gain = zero - floor;
    (gain.abs() > 1e-12).then(|| (zero - got) / gain)
}

/// The figures of a group of frames (in clip and frame order for jitter).
pub fn figures(key: String, frames: &[&FrameComparison]) -> Figures {
    let net = frames.iter().all(|f| f.net.is_some()) && !frames.is_empty();
    let m =
        |g: &dyn Fn(&FrameComparison) -> f64| mean(frames.iter().map(|f| g(f))).unwrap_or(f64::NAN);
    let sim_net = net.then(|| m(&|f| f.net.map_or(0.0, |s| s.similarity)));
    let exp_net = net.then(|| m(&|f| f.net.map_or(0.0, |s| s.expression)));
    let (sim_fit, sim_zero) = (m(&|f| f.fit.similarity), m(&|f| f.zero.similarity));
    let (exp_fit, exp_zero) = (m(&|f| f.fit.expression), m(&|f| f.zero.expression));
    let neutral: Vec<&&FrameComparison> = frames.iter().filter(|f| f.neutral_frame).collect();
    let on_neutral =
        |w: &dyn Fn(&FrameComparison) -> Option<&Vec<f32>>| -> (Option<f64>, Option<f64>) {
            let rows: Vec<&Vec<f32>> = neutral.iter().filter_map(|f| w(f)).collect();
            let Some(t) = rows.first().map(|r| r.len()) else {
                return (None, None);
            };
            let per_target: Vec<f64> = (0..t)
                .map(|k| rows.iter().map(|r| r[k] as f64).sum::<f64>() / rows.len() as f64)
                .collect();
            (
                mean(per_target.iter().copied()),
                per_target.iter().copied().reduce(f64::max),
            )
        };
    let (nm_net, nx_net) = on_neutral(&|f| f.net_weights.as_ref());
    let (nm_fit, nx_fit) = on_neutral(&|f| Some(&f.fit_weights));
    let jitter = |w: &dyn Fn(&FrameComparison) -> Option<&Vec<f32>>| -> Option<f64> {
        let mut diffs = Vec::new();
        for pair in frames.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            if a.clip != b.clip || b.frame != a.frame + 1 {
                continue;
            }
            if let (Some(x), Some(y)) = (w(a), w(b)) {
                diffs.extend(x.iter().zip(y).map(|(p, q)| (p - q).abs() as f64));
            }
        }
        mean(diffs.into_iter())
    };
    Figures {
        key,
        frames: frames.len() as u64,
        similarity_net: sim_net,
        similarity_fit: sim_fit,
        similarity_zero: sim_zero,
        expression_net: exp_net,
        expression_fit: exp_fit,
        expression_zero: exp_zero,
        share_similarity: sim_net.and_then(|n| share(sim_zero, n, sim_fit)),
        share_expression: exp_net.and_then(|n| share(exp_zero, n, exp_fit)),
        neutral_frames: neutral.len() as u64,
        neutral_mean_net: nm_net,
        neutral_max_net: nx_net,
        neutral_mean_fit: nm_fit,
        neutral_max_fit: nx_fit,
        jitter_net: jitter(&|f| f.net_weights.as_ref()),
        jitter_fit: jitter(&|f| Some(&f.fit_weights)),
    }
}

/// The figures overall, per clip and per label.
pub fn summarise(neutral: Neutral, frames: &[FrameComparison]) -> Comparison {
    let all: Vec<&FrameComparison> = frames.iter().collect();
    let group = |key: &dyn Fn(&FrameComparison) -> String| -> Vec<Figures> {
        let mut by: BTreeMap<String, Vec<&FrameComparison>> = BTreeMap::new();
        for f in frames {
            by.entry(key(f)).or_default().push(f);
        }
        by.into_iter().map(|(k, v)| figures(k, &v)).collect()
    };
    Comparison {
        neutral,
        overall: figures("all".into(), &all),
        per_clip: group(&|f| f.clip.to_string()),
        per_label: group(&|f| f.label.clone()),
    }
}

//! From a face record to the character's expression weights, the way
//! `retarget` and the TUI make them: by the landmarks-to-weights network or
//! by the per-frame fit (`character::fit`), relative to a neutral.
//!
//! **The neutral.** The network was trained on one character's face, so an
//! actor's own face shape reads to it as expression (a wide mouth as a
//! smile). Both solvers therefore see the actor's expression carried onto
//! the character: the frame's aligned landmarks minus the actor's neutral
//! plus the character's ([`carry`]); a neutral face then gives
//! weights near 0. Where the neutral comes from:
//! - `Neutral::Actor`: the actor's, from the catalog (`catalog_neutral`:
//!   the median of the least expressive half of every usable face of the
//!   actor's decoded clips). A video file has no actor and falls back to
//!   the online estimate.
//! - `Neutral::Online`: learnt from the clip itself, [`OnlineNeutral`]:
//!   nothing is corrected for the first `ONLINE_MIN` faces, then the
//!   estimate over the faces so far is used, re-estimated every
//!   `ONLINE_EVERY` faces, and fixed after `ONLINE_FRAMES` (3 s at 30 fps).
//!   An actor who starts a take at rest gets a neutral within a third of a
//!   second; one who starts mid-expression gets it once the resting frames
//!   outnumber the rest (the estimate keeps the least expressive half).
//! - `Neutral::Off`: the landmarks as they are.

use anyhow::{bail, Result};
use std::collections::BTreeMap;

use super::{aligned_landmarks, Aligned};
use facereel_character::fit::Fitter;
use facereel_character::Character;
use facereel_face::align::Template;
use facereel_face::record::{flags, FaceRecord};
use facereel_face::TemplatePoint;
use facereel_models::l2w::Landmarks2Weights;

/// The actor's expression carried onto the character: `face - actor + character`.
pub fn carry(face: &Aligned, actor: &[TemplatePoint], character: &[TemplatePoint]) -> Aligned {
    let mut out = *face;
    for ((o, a), c) in out.iter_mut().zip(actor).zip(character) {
        o[0] += c.0[0] - a.0[0];
        o[1] += c.0[1] - a.0[1];
    }
    out
}

/// Which solver turns landmarks into weights.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Solver {
    /// The landmarks-to-weights network.
    #[default]
    Network,
    /// The per-frame least-squares fit of the character (`character::fit`).
    Fit,
}

impl Solver {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Solver::Network => "network",
            Solver::Fit => "fit",
        }
    }
}

/// Where the neutral the weights are relative to comes from.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Neutral {
    /// The actor's, from the catalog (see the module's doc).
    #[default]
    Actor,
    /// Learnt from the clip itself.
    Online,
    /// None: the landmarks as they are.
    Off,
}

impl Neutral {
    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Neutral::Actor => "actor",
            Neutral::Online => "online",
            Neutral::Off => "off",
        }
    }
}

/// Faces before the online neutral is used at all.
pub(crate) const ONLINE_MIN: usize = 10;
/// Faces between two online estimates.
pub(crate) const ONLINE_EVERY: usize = 10;
/// Faces after which the online neutral is fixed.
pub(crate) const ONLINE_FRAMES: usize = 90;

/// The neutral learnt from a clip's first faces.
#[derive(Clone, Debug, Default)]
pub struct OnlineNeutral {
    frames: Vec<Vec<TemplatePoint>>,
    estimate: Option<Vec<TemplatePoint>>,
}

impl OnlineNeutral {
    /// Take one face's aligned landmarks; the neutral to use for it.
    pub fn push(&mut self, face: &Aligned, fitter: &Fitter) -> Option<&[TemplatePoint]> {
        if self.frames.len() < ONLINE_FRAMES {
            self.frames
                .push(face.iter().map(|p| TemplatePoint(*p)).collect());
            let n = self.frames.len();
            if n >= ONLINE_MIN && (n - ONLINE_MIN).is_multiple_of(ONLINE_EVERY)
                || n == ONLINE_FRAMES
            {
                self.estimate = fitter.neutral_of(&self.frames);
            }
        }
        self.estimate.as_deref()
    }

    /// The neutral learnt so far; `None` before enough faces.
    pub fn estimate(&self) -> Option<&[TemplatePoint]> {
        self.estimate.as_deref()
    }
}

/// An actor's neutral from the catalog, and what it was made from.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorNeutral {
    /// The neutral's 68 aligned points.
    pub points: Vec<TemplatePoint>,
    /// What it was made from, in words.
    pub source: String,
    /// Faces it was estimated from.
    pub faces: usize,
    /// Stored in the catalog (set by hand or fixed), rather than estimated now.
    pub stored: bool,
}

/// The usable faces (inside the trim, not excluded, neither a poor fit nor
/// at the border) of one decoded clip, by frame, aligned as the network
/// reads them.
pub fn usable_faces(
    cat: &facereel_catalog::Catalog,
    clip: i64,
) -> Result<Vec<(u32, Vec<TemplatePoint>)>> {
    let usable: std::collections::BTreeSet<u32> = cat
        .frames(clip, 0, u32::MAX)?
        .iter()
        .filter(|f| f.in_trim && !f.excluded)
        .map(|f| f.idx)
        .collect();
    let mut out = Vec::new();
    for f in cat.faces(clip, 0, u32::MAX)? {
        let Some(r) = f.record.filter(|_| f.found) else {
            continue;
        };
        if !usable.contains(&f.idx) || r.flags & (flags::POOR_FIT | flags::AT_BORDER) != 0 {
            continue;
        }
        if let Ok(a) = aligned_landmarks(&r) {
            out.push((f.idx, a.iter().map(|p| TemplatePoint(*p)).collect()));
        }
    }
    Ok(out)
}

/// The estimate of `actor`'s neutral over every usable face of their
/// decoded clips (`Fitter::neutral_of`); `None` without faces.
pub fn estimated_neutral(
    cat: &facereel_catalog::Catalog,
    actor: &str,
    fitter: &Fitter,
) -> Result<Option<ActorNeutral>> {
    let clips = cat.clips(&facereel_catalog::ClipFilter {
        actor: Some(actor.to_string()),
        status: Some("decoded".into()),
        ..Default::default()
    })?;
    let mut frames = Vec::new();
    let mut used = 0;
    for c in &clips {
        let faces = usable_faces(cat, c.id)?;
        used += usize::from(!faces.is_empty());
        frames.extend(faces.into_iter().map(|(_, f)| f));
    }
    Ok(fitter.neutral_of(&frames).map(|points| ActorNeutral {
        points,
        faces: frames.len(),
        source: format!(
            "estimate: median of the least expressive quarter of {} faces in {used} clip(s) of {actor}",
            frames.len()
        ),
        stored: false,
    }))
}

/// `actor`'s neutral: the one stored in the catalog (`facereel actor
/// neutral`), else the estimate over their takes.
pub fn catalog_neutral(
    cat: &facereel_catalog::Catalog,
    actor: &str,
    fitter: &Fitter,
) -> Result<Option<ActorNeutral>> {
    if let Some(s) = cat.actor_neutral(actor)? {
        return Ok(Some(ActorNeutral {
            points: s.points.iter().map(|p| TemplatePoint(*p)).collect(),
            source: format!("{} (set by {} at {})", s.source, s.set_by, s.set_at),
            faces: s.faces as usize,
            stored: true,
        }));
    }
    estimated_neutral(cat, actor, fitter)
}

/// Face records in, weights by target name out.
pub struct ExpressionSolver {
    net: Option<Landmarks2Weights>,
    fitter: Fitter,
    names: Vec<String>,
    template: Template,
    solver: Solver,
    mode: Neutral,
    actor: Option<ActorNeutral>,
    online: OnlineNeutral,
}

impl ExpressionSolver {
    /// `net` is needed for `Solver::Network`; the fit poses `character`.
    pub fn new(
        net: Option<Landmarks2Weights>,
        character: &Character,
        solver: Solver,
        mode: Neutral,
    ) -> Result<ExpressionSolver> {
        if solver == Solver::Network && net.is_none() {
            bail!("--solver network needs --l2w-model (or use --solver fit, which needs no model)");
        }
        let template = Template::default_template()?;
        Ok(ExpressionSolver {
            net,
            fitter: Fitter::new(character, &template)?,
            names: character.names().iter().map(|s| s.to_string()).collect(),
            template,
            solver,
            mode,
            actor: None,
            online: OnlineNeutral::default(),
        })
    }

    /// A new clip: the online neutral starts over; the actor's is set (or
    /// cleared) for it.
    pub fn start(&mut self, actor: Option<ActorNeutral>) {
        self.online = OnlineNeutral::default();
        self.actor = actor;
    }

    /// Where its neutral comes from.
    pub fn mode(&self) -> Neutral {
        self.mode
    }

    /// Which solver it runs.
    pub fn solver(&self) -> Solver {
        self.solver
    }

    /// Where the neutral in use comes from, in words.
    pub fn neutral_source(&self) -> String {
        match (self.mode, &self.actor) {
            (Neutral::Off, _) => "none".into(),
            (Neutral::Actor, Some(a)) => a.source.clone(),
            _ => format!("online, from the clip's first {} faces", ONLINE_FRAMES),
        }
    }

    /// The neutral the next face is measured from.
    fn neutral_for(&mut self, face: &Aligned) -> Option<Vec<TemplatePoint>> {
        match (self.mode, &self.actor) {
            (Neutral::Off, _) => None,
            (Neutral::Actor, Some(a)) => Some(a.points.clone()),
            _ => self.online.push(face, &self.fitter).map(|n| n.to_vec()),
        }
    }

    /// The fit this solver poses the character with.
    pub fn fitter(&self) -> &Fitter {
        &self.fitter
    }

    /// The weights of one face, by target name.
    pub fn weights(&mut self, rec: &FaceRecord) -> Result<BTreeMap<String, f32>> {
        let face = aligned_landmarks(rec)?;
        let neutral = self.neutral_for(&face);
        match self.solver {
            Solver::Network => {
                let input = match &neutral {
                    Some(n) => carry(&face, n, &self.fitter.neutral),
                    None => face,
                };
                match self.net.as_mut() {
                    Some(net) => net.predict(&input),
                    None => bail!("internal: no network loaded for --solver network"),
                }
            }
            Solver::Fit => {
                let w = self
                    .fitter
                    .fit(&rec.landmarks, &self.template, neutral.as_deref())?;
                Ok(self.names.iter().cloned().zip(w).collect())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use facereel_character::similarity::{aligned, character_landmarks};

    #[test]
    fn synthetic_the_online_neutral_waits_then_settles_on_the_resting_face() {
        let c = Character::default_character().unwrap();
        let tpl = Template::default_template().unwrap();
        let n = c.blendshapes.len();
        let jaw = c.index("jawOpen").unwrap();
        let face = |open: f32| -> Aligned {
            let mut w = vec![0.0; n];
            w[jaw] = open;
            let a = aligned(&character_landmarks(&c, &w).unwrap(), &tpl).unwrap();
            let mut out = [[0.0; 2]; 68];
            for (o, p) in out.iter_mut().zip(&a) {
                *o = p.0;
            }
            out
        };
        let fitter = Fitter::new(&c, &tpl).unwrap();
        let mut on = OnlineNeutral::default();
        for k in 0..ONLINE_MIN - 1 {
            assert!(on
                .push(&face(if k % 3 == 0 { 0.8 } else { 0.0 }), &fitter)
                .is_none());
        }
        // A third at rest is enough: the estimate is the resting face.
        for k in 0..ONLINE_FRAMES {
            on.push(&face(if k % 3 == 0 { 0.0 } else { 0.8 }), &fitter);
        }
        let rest = face(0.0);
        let est = on.estimate().unwrap();
        let d: f32 = est
            .iter()
            .zip(&rest)
            .map(|(p, q)| (p.0[0] - q[0]).abs() + (p.0[1] - q[1]).abs())
            .sum();
        assert!(d < 1e-3, "{d}");
        // Fixed after ONLINE_FRAMES: later faces do not move it.
        let before = est.to_vec();
        for _ in 0..50 {
            on.push(&face(1.0), &fitter);
        }
        assert_eq!(on.estimate().unwrap(), &before[..]);
    }
}

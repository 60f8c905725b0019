//! `facereel synth`: the synthetic landmark data set of a character.

use anyhow::{bail, Result};
use clap::Args;
use std::path::{Path, PathBuf};

use super::progress::Progress;
use crate::catalog::{Catalog, ClipFilter};
use crate::character::Character;
use crate::face::record::flags;
use crate::l2w::aligned_landmarks;
use crate::synth::identity::{default_identities, Identities, MeasuredActor};
use crate::synth::{jitter, write, Camera, Generator, Noise, PoseSource};

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// The folder to create (refused if not empty, unless --force).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 30000)]
    pub samples: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A character file (default: models/character-default.json).
    #[arg(long)]
    pub character: Option<PathBuf>,
    /// Head poses: auto (the catalog's face records if it has any, else the
    /// default), catalog (require them) or default.
    #[arg(long, value_enum, default_value_t = PoseFrom::Auto)]
    pub pose: PoseFrom,
    /// Landmark noise: mean point error over the eye-corner distance (NME).
    /// Default: measured on the catalog's footage (the face stage's
    /// frame-to-frame jitter), else 0.01.
    #[arg(long)]
    pub noise_nme: Option<f64>,
    /// Synthetic identities (the character's neutral reshaped as people's
    /// differ, seen through the run-time neutral correction): auto (spreads
    /// measured on the catalog's actors if it has faces, else the default),
    /// catalog (require them), default, or off (the character's own face).
    #[arg(long, value_enum, default_value_t = IdentitiesFrom::Auto)]
    pub identities: IdentitiesFrom,
    /// Expressions: auto (mixed where the catalog has usable faces, else
    /// paper), paper (k <= 5 random targets, §3.3.2) or mixed (half of the
    /// samples take the per-frame fit's weights of one of the catalog's real
    /// faces, varied; the other half the paper's).
    #[arg(long, value_enum, default_value_t = ExpressionsFrom::Auto)]
    pub expressions: ExpressionsFrom,
    /// Replace a non-empty --out, once the new set is complete.
    #[arg(long)]
    pub force: bool,
    #[arg(long)]
    pub json: bool,
}

/// `--pose`: where head poses come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseFrom {
    /// The catalog's face records if it has any, else the default.
    Auto,
    /// The catalog's face records, required.
    Catalog,
    /// The built-in spread.
    Default,
}

/// `--identities`: where the synthetic identities come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum IdentitiesFrom {
    /// Measured on the catalog's actors if it has faces, else the default.
    Auto,
    /// Measured on the catalog's actors, required.
    Catalog,
    /// The built-in spreads.
    Default,
    /// The character's own face only.
    Off,
}

/// `--expressions`: how the samples' weights are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ExpressionsFrom {
    /// Mixed where the catalog has usable faces, else paper.
    Auto,
    /// k <= 5 random targets (§3.3.2).
    Paper,
    /// Half from the per-frame fit of the catalog's real faces.
    Mixed,
}

/// What synth takes from the catalog's footage, read in one pass over the
/// decoded clips' good faces (poor fits and faces at the border left out:
/// their landmarks, so their poses, are guesses).
struct Footage {
    /// Head pose of every good face.
    poses: Vec<[f32; 3]>,
    /// Clips that gave at least one pose.
    pose_clips: usize,
    /// Runs of aligned landmarks over consecutive distinct source pictures,
    /// for measuring the face stage's jitter: a frame that repeats the
    /// picture before it (a source below 30 fps) adds nothing, and a frame
    /// without a good face ends a run.
    runs: Vec<Vec<jitter::Points>>,
}

fn catalog_footage(db: &Path) -> Result<Footage> {
    let cat = Catalog::open_read(db)?;
    let mut out = Footage {
        poses: Vec::new(),
        pose_clips: 0,
        runs: Vec::new(),
    };
    for c in cat.clips(&ClipFilter::default())? {
        if c.status != "decoded" {
            continue;
        }
        let pts: Vec<i64> = cat
            .frames(c.id, 0, u32::MAX)?
            .iter()
            .map(|f| f.src_pts)
            .collect();
        let mut faces = vec![None; pts.len()];
        for f in cat.faces(c.id, 0, u32::MAX)? {
            if let Some(slot) = faces.get_mut(f.idx as usize) {
                *slot = f
                    .record
                    .filter(|r| f.found && r.flags & (flags::POOR_FIT | flags::AT_BORDER) == 0);
            }
        }
        let before = out.poses.len();
        out.poses.extend(
            faces
                .iter()
                .flatten()
                .map(|r| [r.pose.yaw, r.pose.pitch, r.pose.roll])
                .filter(|p| p.iter().all(|v| v.is_finite())),
        );
        if out.poses.len() > before {
            out.pose_clips += 1;
        }
        let mut run: Vec<jitter::Points> = Vec::new();
        for (i, face) in faces.iter().enumerate() {
            if i > 0 && pts[i] == pts[i - 1] {
                continue;
            }
            match face.as_ref().map(aligned_landmarks).transpose()? {
                Some(p) => run.push(p),
                None => out.runs.push(std::mem::take(&mut run)),
            }
        }
        out.runs.push(run);
    }
    out.runs.retain(|r| r.len() >= 3);
    Ok(out)
}

/// The landmark noise to add and where it came from.
fn noise_for(footage: Option<&Footage>, asked: Option<f64>) -> Result<(Noise, String)> {
    if let Some(nme) = asked {
        return Ok((
            Noise {
                nme,
                ..Noise::default()
            },
            "--noise-nme".into(),
        ));
    }
    let Some(footage) = footage else {
        return Ok((
            Noise::default(),
            "the default: no catalog to measure it on".into(),
        ));
    };
    Ok(match jitter::measure(&footage.runs) {
        Some(m) => {
            let from = format!(
                "measured on the catalog: {} triples of consecutive pictures",
                m.triples
            );
            (m.noise, from)
        }
        None => (
            Noise::default(),
            format!(
                "the default: fewer than {} consecutive face pictures in the catalog to measure",
                jitter::MIN_TRIPLES
            ),
        ),
    })
}

/// Faces in one stretch of the split that measures the neutral estimate's
/// error (a second at 30 fps), and the fewest faces an actor needs for it.
const SPLIT_RUN: usize = 30;
const SPLIT_MIN_FACES: usize = 120;

/// The catalog's actors and their neutrals (stored or estimated), read
/// once for both the identities and the measured expressions.
struct Known {
    cat: Catalog,
    fitter: crate::character::fit::Fitter,
    neutrals: std::collections::BTreeMap<String, crate::l2w::solver::ActorNeutral>,
}

impl Known {
    fn read(db: &Path, character: &Character) -> Result<Known> {
        let cat = Catalog::open_read(db)?;
        let fitter = crate::character::fit::Fitter::new(
            character,
            &crate::face::align::Template::default_template()?,
        )?;
        let mut neutrals = std::collections::BTreeMap::new();
        for actor in cat.actors()? {
            if let Some(n) = crate::l2w::solver::catalog_neutral(&cat, &actor.name, &fitter)? {
                neutrals.insert(actor.name, n);
            }
        }
        Ok(Known {
            cat,
            fitter,
            neutrals,
        })
    }
}

/// Every actor's neutral and two estimates from alternate seconds of their
/// faces.
fn catalog_actors(known: &Known) -> Result<Vec<MeasuredActor>> {
    use crate::l2w::solver::usable_faces;
    let (cat, fitter) = (&known.cat, &known.fitter);
    let mut out = Vec::new();
    for (actor, n) in &known.neutrals {
        let mut faces = Vec::new();
        for c in cat.clips(&ClipFilter {
            actor: Some(actor.clone()),
            status: Some("decoded".into()),
            ..Default::default()
        })? {
            faces.extend(usable_faces(cat, c.id)?.into_iter().map(|(_, f)| f));
        }
        let halves = (faces.len() >= SPLIT_MIN_FACES)
            .then(|| {
                let (mut a, mut b) = (Vec::new(), Vec::new());
                for (k, run) in faces.chunks(SPLIT_RUN).enumerate() {
                    if k % 2 == 0 { &mut a } else { &mut b }.extend_from_slice(run);
                }
                fitter.neutral_of(&a).zip(fitter.neutral_of(&b))
            })
            .flatten();
        out.push(MeasuredActor {
            neutral: n.points.clone(),
            halves,
        });
    }
    Ok(out)
}

/// The per-frame fit's weights of every usable face of the catalog, each
/// measured from its actor's neutral.
fn catalog_expressions(
    db: &Path,
    known: Option<&Known>,
    character: &Character,
) -> Result<Vec<Vec<f32>>> {
    use crate::l2w::solver::{ExpressionSolver, Neutral, Solver};
    let Some(known) = known else {
        bail!(
            "--expressions mixed needs a catalog with decoded faces; {} does not exist",
            db.display()
        );
    };
    let faces = crate::l2w::eval::catalog_faces(&known.cat, &[])?;
    if faces.is_empty() {
        bail!("--expressions mixed: {} has no usable face to measure expressions on; decode clips first, or use --expressions paper", db.display());
    }
    let mut solver = ExpressionSolver::new(None, character, Solver::Fit, Neutral::Actor)?;
    let names = character.names();
    let mut out = Vec::with_capacity(faces.len());
    let mut actor = None;
    for f in &faces {
        if actor.as_deref() != Some(f.actor.as_str()) {
            actor = Some(f.actor.clone());
            solver.start(known.neutrals.get(&f.actor).cloned());
        }
        let w = solver.weights(&f.record)?;
        out.push(
            names
                .iter()
                .map(|n| w.get(*n).copied().unwrap_or(0.0))
                .collect(),
        );
    }
    Ok(out)
}

/// The identities to draw, from `--identities`.
fn identities_for(
    db: &Path,
    known: Option<&Known>,
    mode: IdentitiesFrom,
    character: &Character,
) -> Result<Option<Identities>> {
    if mode == IdentitiesFrom::Off {
        return Ok(None);
    }
    if mode == IdentitiesFrom::Default {
        return Ok(Some(default_identities()));
    }
    let measured = if let Some(known) = known {
        let n = character.blendshapes.len();
        let neutral = crate::character::similarity::aligned(
            &crate::character::similarity::character_landmarks(character, &vec![0.0; n])?,
            &crate::face::align::Template::default_template()?,
        )?;
        Identities::measure(&catalog_actors(known)?, &neutral)?
    } else {
        None
    };
    match measured {
        Some(m) => {
            m.check().map_err(|e| {
                e.context(format!(
                    "the neutrals of the actors in {} do not look like faces; check their face \
                     records (`facereel actor neutral ACTOR`), or use --identities default",
                    db.display()
                ))
            })?;
            Ok(Some(m))
        }
        None if mode == IdentitiesFrom::Catalog => bail!(
            "the catalog {} has no actor with usable faces to measure identities on: decode \
             clips with the face stage (`facereel decode`), or use --identities default",
            db.display()
        ),
        None => Ok(Some(default_identities())),
    }
}

pub fn run(db: &Path, a: SynthArgs) -> Result<i32> {
    let character = match &a.character {
        Some(p) => Character::load(p)?,
        None => Character::default_character()?,
    };
    let footage = if db.exists() && (a.pose != PoseFrom::Default || a.noise_nme.is_none()) {
        Some(catalog_footage(db)?)
    } else {
        None
    };
    let (poses, pose_from) = match a.pose {
        PoseFrom::Default => (
            PoseSource::default_source(),
            "the built-in default (asked for)".to_string(),
        ),
        mode => {
            match &footage {
                Some(f) if !f.poses.is_empty() => {
                    let (n, clips) = (f.poses.len(), f.pose_clips);
                    (PoseSource::from_poses(f.poses.clone())?, format!("the catalog: {n} face records in {clips} clips"))
                }
                _ if mode == PoseFrom::Catalog => bail!(
                    "the catalog {} has no face records to take head poses from: decode clips with the face stage (`facereel decode`), or use --pose default",
                    db.display()
                ),
                _ => {
                    eprintln!(
                        "note: no face records in {}; head poses come from the built-in default (yaw sd 12, pitch sd 8, roll sd 5 degrees)",
                        db.display()
                    );
                    (PoseSource::default_source(), "the built-in default (the catalog has no face records)".to_string())
                }
            }
        }
    };
    let (noise, noise_from) = noise_for(footage.as_ref(), a.noise_nme)?;
    let measures = !matches!(a.identities, IdentitiesFrom::Off | IdentitiesFrom::Default)
        || a.expressions != ExpressionsFrom::Paper;
    let known = if db.exists() && measures {
        Some(Known::read(db, &character)?)
    } else {
        None
    };
    let identities = identities_for(db, known.as_ref(), a.identities, &character)?;
    let pool = match a.expressions {
        ExpressionsFrom::Mixed => Some(catalog_expressions(db, known.as_ref(), &character)?),
        ExpressionsFrom::Auto if known.is_some() => {
            let p = catalog_expressions(db, known.as_ref(), &character).ok();
            if p.is_none() {
                eprintln!(
                    "note: no usable faces in {}; every expression is the paper's random one",
                    db.display()
                );
            }
            p
        }
        _ => None,
    };
    let gen = Generator::new(character, poses, Camera::default(), noise)?
        .with_identities(identities)?
        .with_expressions(pool)?;
    eprintln!(
        "synthesising {} samples of {} ({} targets), seed {}, poses from {pose_from}, landmark noise NME {:.4} ({noise_from}), identities: {}, expressions: {}, into {}",
        a.samples,
        gen.character.name,
        gen.character.blendshapes.len(),
        a.seed,
        gen.noise.nme,
        gen.identities.as_ref().map_or("off (the character's own face)", |i| i.from.as_str()),
        gen.expressions.as_ref().map_or("the paper's (up to 5 random targets)".to_string(), |p| format!("half the paper's, half from the fit of {} real faces", p.len())),
        a.out.display()
    );
    let progress = Progress::new(a.samples, "samples");
    progress.set_message("synth".into());
    let mut last = 0;
    let outcome = write::write(
        &gen,
        &a.out,
        a.samples,
        a.seed,
        a.force,
        write::Sources {
            pose: &pose_from,
            noise: &noise_from,
        },
        &mut |n| {
            progress.inc(n - last);
            last = n;
        },
    );
    progress.finish();
    let outcome = outcome?;
    if a.json {
        super::table::print_json(&outcome)?;
    } else {
        // Measured expressions can have many targets on: only the counts
        // that occur are listed.
        let counts: Vec<String> = outcome
            .active_counts
            .iter()
            .enumerate()
            .filter(|(_, n)| **n > 0)
            .map(|(k, n)| format!("{k}: {n}"))
            .collect();
        println!(
            "wrote {} samples to {} (manifest.json, landmarks.f32, weights.f32, poses.f32); samples by targets on: {}",
            outcome.samples,
            outcome.out.display(),
            counts.join(", ")
        );
    }
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_noise_says_where_it_came_from() {
        let (noise, from) = noise_for(None, None).unwrap();
        assert_eq!(noise.nme, Noise::default().nme);
        assert_eq!(from, "the default: no catalog to measure it on");
        let empty = Footage {
            poses: Vec::new(),
            pose_clips: 0,
            runs: Vec::new(),
        };
        let (_, from) = noise_for(Some(&empty), None).unwrap();
        assert!(from.starts_with("the default: fewer than"), "{from}");
        let (noise, from) = noise_for(Some(&empty), Some(0.02)).unwrap();
        assert_eq!((noise.nme, from.as_str()), (0.02, "--noise-nme"));
    }
}

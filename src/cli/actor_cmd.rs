//! `facereel actor`: add and list actors; show, set, fix or clear an
//! actor's neutral face.

use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use serde::Serialize;
use std::path::Path;

use super::table::{print_json, Table};
use crate::catalog::{Catalog, NeutralMethod, NewNeutral};
use crate::character::fit::{mean_sq, median_shape, Fitter};
use crate::character::Character;
use crate::face::align::Template;
use crate::face::TemplatePoint;
use crate::l2w::solver::{catalog_neutral, estimated_neutral, usable_faces};

/// `facereel actor`.
#[derive(Subcommand, Debug)]
pub enum ActorCmd {
    Add {
        name: String,
        #[arg(long, default_value = "")]
        notes: String,
    },
    List {
        #[arg(long)]
        json: bool,
    },
    /// Show or set the actor's neutral face, the rest their expressions are
    /// measured from (default: an estimate over their takes).
    Neutral(NeutralArgs),
}

/// `facereel actor neutral`.
#[derive(Args, Debug)]
pub struct NeutralArgs {
    actor: String,
    /// A take recorded at rest: the median of its usable faces (or, with
    /// --frame, that one frame).
    #[arg(long)]
    clip: Option<i64>,
    /// One frame of --clip.
    #[arg(long, requires = "clip")]
    frame: Option<u32>,
    /// Store the estimate over the actor's takes as it is now, so new
    /// takes do not move it.
    #[arg(long, conflicts_with_all = ["clip", "clear"])]
    estimate: bool,
    /// Forget the stored neutral; the estimate is used again.
    #[arg(long, conflicts_with = "clip")]
    clear: bool,
    #[arg(long)]
    json: bool,
}

/// Add or list actors, or see to one's neutral.
pub fn run(db: &Path, cmd: ActorCmd) -> Result<i32> {
    match cmd {
        ActorCmd::Add { name, notes } => {
            let id = Catalog::open(db)?.add_actor(&name, &notes)?;
            println!("actor {name} added (id {id})");
        }
        ActorCmd::List { json } => {
            let actors = Catalog::open_read(db)?.actors()?;
            if json {
                print_json(&actors)?;
                return Ok(0);
            }
            let mut t = Table::new(&["id", "actor", "clips", "notes"]);
            for a in actors {
                t.row(vec![a.id.to_string(), a.name, a.clips.to_string(), a.notes]);
            }
            print!("{}", t.render());
        }
        ActorCmd::Neutral(a) => neutral(db, a)?,
    }
    Ok(0)
}

impl NeutralArgs {
    fn writes(&self) -> bool {
        self.clip.is_some() || self.estimate || self.clear
    }
}

/// Faces below which a take at rest is a thin base for a neutral.
const FEW_FACES: usize = 15;

#[derive(Serialize)]
struct Shown {
    actor: String,
    /// Stored in the catalog (else the estimate over the actor's takes).
    stored: bool,
    method: Option<NeutralMethod>,
    clip: Option<i64>,
    frame: Option<u32>,
    faces: usize,
    source: String,
    /// Mean squared distance per landmark (template px²) from the
    /// character's neutral, after aligning the two.
    from_character: f64,
    /// The same from the estimate over the actor's takes, for a stored one.
    from_estimate: Option<f64>,
    points: Vec<[f32; 2]>,
}

fn aligned_to(points: &[TemplatePoint], to: &[TemplatePoint]) -> Result<Vec<TemplatePoint>> {
    let pts: Vec<crate::face::Point> = points.iter().map(|p| p.0).collect();
    let s = crate::face::align::Similarity::fit(&pts, to)?;
    Ok(pts.iter().map(|p| s.apply(*p)).collect())
}

fn neutral(db: &Path, a: NeutralArgs) -> Result<()> {
    let cat = if a.writes() {
        Catalog::open(db)?
    } else {
        Catalog::open_read(db)?
    };
    cat.actor_id(&a.actor)?;
    let character = Character::default_character()?;
    let fitter = Fitter::new(&character, &Template::default_template()?)?;
    if a.clear {
        if cat.clear_actor_neutral(&a.actor)? {
            eprintln!(
                "actor {}: the stored neutral is cleared; the estimate over their takes is used",
                a.actor
            );
        } else {
            eprintln!("actor {}: no neutral was stored", a.actor);
        }
    } else if a.estimate {
        let Some(n) = estimated_neutral(&cat, &a.actor, &fitter)? else {
            bail!(
                "actor {}: no usable face in their decoded clips to estimate a neutral from; \
                 decode a take of them first",
                a.actor
            );
        };
        cat.set_actor_neutral(
            &a.actor,
            &NewNeutral {
                points: n.points.iter().map(|p| p.0).collect(),
                method: NeutralMethod::Estimate,
                clip: None,
                frame: None,
                faces: n.faces as u64,
                source: format!("fixed {}", n.source),
            },
        )?;
    } else if let Some(clip) = a.clip {
        let c = cat.clip(clip)?;
        if c.actor != a.actor {
            bail!(
                "clip {clip} is of actor {:?}, not {:?}; give a clip of {:?}",
                c.actor,
                a.actor,
                a.actor
            );
        }
        if c.status != "decoded" {
            bail!(
                "clip {clip} is {}, not decoded; decode it first (`facereel decode {clip}`)",
                c.status
            );
        }
        let faces = usable_faces(&cat, clip)?;
        let new = match a.frame {
            Some(f) => {
                let Some((_, points)) = faces.iter().find(|(i, _)| *i == f) else {
                    bail!(
                        "frame {f} of clip {clip} has no usable face (none found, outside the \
                         trim, excluded, a poor fit or at the border); pick another frame \
                         (`facereel frames {clip}` lists them)"
                    );
                };
                NewNeutral {
                    points: points.iter().map(|p| p.0).collect(),
                    method: NeutralMethod::Frame,
                    clip: Some(clip),
                    frame: Some(f),
                    faces: 1,
                    source: format!("frame {f} of clip {clip}"),
                }
            }
            None => {
                let shapes: Vec<Vec<TemplatePoint>> = faces.into_iter().map(|(_, p)| p).collect();
                // A take at rest has no expression to leave out: every
                // frame counts.
                let Some(points) = median_shape(&shapes.iter().collect::<Vec<_>>()) else {
                    bail!("clip {clip} has no usable face to take a neutral from");
                };
                if shapes.len() < FEW_FACES {
                    eprintln!(
                        "note: clip {clip} has only {} usable faces; a neutral from a longer \
                         take at rest is steadier",
                        shapes.len()
                    );
                }
                NewNeutral {
                    points: points.iter().map(|p| p.0).collect(),
                    method: NeutralMethod::Take,
                    clip: Some(clip),
                    frame: None,
                    faces: shapes.len() as u64,
                    source: format!(
                        "take at rest: median of {} faces of clip {clip}",
                        shapes.len()
                    ),
                }
            }
        };
        cat.set_actor_neutral(&a.actor, &new)?;
    }
    let Some(n) = catalog_neutral(&cat, &a.actor, &fitter)? else {
        if a.json {
            print_json(&serde_json::Value::Null)?;
        } else {
            println!(
                "actor {}: no neutral: no stored one and no usable face to estimate one from",
                a.actor
            );
        }
        return Ok(());
    };
    let stored = cat.actor_neutral(&a.actor)?;
    let from_estimate = if n.stored {
        estimated_neutral(&cat, &a.actor, &fitter)?
            .map(|e| -> Result<f64> { Ok(mean_sq(&aligned_to(&e.points, &n.points)?, &n.points)) })
            .transpose()?
    } else {
        None
    };
    let shown = Shown {
        actor: a.actor.clone(),
        stored: n.stored,
        method: stored.as_ref().map(|s| s.method),
        clip: stored.as_ref().and_then(|s| s.clip),
        frame: stored.as_ref().and_then(|s| s.frame),
        faces: n.faces,
        from_character: mean_sq(&aligned_to(&n.points, &fitter.neutral)?, &fitter.neutral),
        from_estimate,
        source: n.source,
        points: n.points.iter().map(|p| p.0).collect(),
    };
    if a.json {
        return print_json(&shown);
    }
    let safe = crate::text::terminal_safe;
    println!(
        "actor {}: neutral{}: {}",
        safe(&shown.actor),
        if shown.stored { ", stored" } else { "" },
        safe(&shown.source)
    );
    println!(
        "  {} face(s); {:.2} px² from the character's neutral{}",
        shown.faces,
        shown.from_character,
        shown
            .from_estimate
            .map(|d| format!(", {d:.2} px² from the estimate over the actor's takes"))
            .unwrap_or_default()
    );
    if !shown.stored {
        println!(
            "  set one with `facereel actor neutral {} --clip N [--frame F]`, or fix this \
             estimate with --estimate",
            crate::text::shell_quote(&shown.actor)
        );
    }
    Ok(())
}

//! `facereel character show|validate|import`.

use anyhow::{Context, Result};
use clap::Subcommand;
use serde::Serialize;
use std::path::{Path, PathBuf};

use crate::character::gltf::{self, ImportOptions};
use crate::character::{region_of, Character};

#[derive(Subcommand, Debug)]
pub enum CharacterCmd {
    /// Describe a character file (default: the built-in default character).
    Show {
        file: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Check a character file against schemas/character.schema.json and its own rules.
    Validate {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Build a character file from a glTF 2.0 mesh (.gltf or .glb) with morph targets.
    Import {
        mesh: PathBuf,
        /// JSON file with the 68 landmark vertex indices, in iBUG order.
        #[arg(long)]
        landmarks: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// The character's name (default: the mesh file's name).
        #[arg(long)]
        name: Option<String>,
        /// Which mesh, by name or index (default: the first with morph targets).
        #[arg(long)]
        mesh_name: Option<String>,
        /// A blendshape set (e.g. models/arkit52.json): exactly its targets, in its order.
        #[arg(long)]
        blendshapes: Option<PathBuf>,
        /// A Reasonable-Array file (default: models/reasonable-array.json's pairs the character has).
        #[arg(long)]
        reasonable: Option<PathBuf>,
        /// Multiplies coordinates (glTF metres to millimetres).
        #[arg(long, default_value_t = 1000.0)]
        scale: f32,
        /// Replace an existing --out.
        #[arg(long)]
        force: bool,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Serialize)]
struct TargetInfo {
    name: String,
    description: String,
    /// Largest displacement per region at weight 1 (mm), regions moving more than 0.05 mm.
    moves: Vec<(String, f32)>,
}

#[derive(Serialize)]
struct Summary {
    name: String,
    source: String,
    sha256: String,
    units: String,
    targets: usize,
    disallowed_pairs: usize,
    blendshapes: Vec<TargetInfo>,
}

fn summary(c: &Character) -> Summary {
    let blendshapes = c
        .blendshapes
        .iter()
        .map(|b| {
            let mut moves: Vec<(String, f32)> = Vec::new();
            for (i, d) in b.deltas.iter().enumerate() {
                let m = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let r = region_of(i);
                match moves.iter_mut().find(|(n, _)| n == r) {
                    Some(e) => e.1 = e.1.max(m),
                    None => moves.push((r.to_string(), m)),
                }
            }
            moves.retain(|(_, m)| *m > 0.05);
            TargetInfo {
                name: b.name.clone(),
                description: b.description.clone(),
                moves,
            }
        })
        .collect();
    Summary {
        name: c.name.clone(),
        source: c.source.clone(),
        sha256: c.hash(),
        units: c.units.clone(),
        targets: c.blendshapes.len(),
        disallowed_pairs: c.disallowed.len(),
        blendshapes,
    }
}

/// The summary as text; names, units and source come from the file and are
/// shown with their control characters escaped.
fn print_summary(s: &Summary, full: bool) {
    let safe = crate::text::terminal_safe;
    println!(
        "{} ({} targets, {} disallowed pairs, {})",
        safe(&s.name),
        s.targets,
        s.disallowed_pairs,
        safe(&s.units)
    );
    println!("sha256 {}", s.sha256);
    if !s.source.is_empty() {
        println!("source: {}", safe(&s.source));
    }
    if full {
        for b in &s.blendshapes {
            let moves: Vec<String> = b
                .moves
                .iter()
                .map(|(r, m)| format!("{} {m:.1}", safe(r)))
                .collect();
            println!("  {:<20} {}", safe(&b.name), moves.join(", "));
        }
    }
}

fn names_from(path: &Path) -> Result<Vec<String>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(crate::retarget::BlendshapeSet::from_json(&text)
        .with_context(|| format!("blendshape set {}", path.display()))?
        .blendshapes)
}

fn pairs_from(path: &Path) -> Result<Vec<[String; 2]>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(crate::retarget::ReasonableArray::from_json(&text)
        .with_context(|| format!("Reasonable-Array {}", path.display()))?
        .disallowed)
}

pub fn run(cmd: CharacterCmd) -> Result<i32> {
    match cmd {
        CharacterCmd::Show { file, json } => {
            let c = match &file {
                Some(p) => Character::load(p)?,
                None => Character::default_character()?,
            };
            let s = summary(&c);
            if json {
                super::table::print_json(&s)?;
            } else {
                print_summary(&s, true);
            }
        }
        CharacterCmd::Validate { file, json } => {
            let c = Character::load(&file)?;
            let s = summary(&c);
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&serde_json::json!({
                        "valid": true, "file": file, "name": s.name, "sha256": s.sha256,
                        "targets": s.targets, "disallowed_pairs": s.disallowed_pairs,
                    }))?
                );
            } else {
                println!(
                    "{}: valid",
                    crate::text::terminal_safe(&file.display().to_string())
                );
                print_summary(&s, false);
            }
        }
        CharacterCmd::Import {
            mesh,
            landmarks,
            out,
            name,
            mesh_name,
            blendshapes,
            reasonable,
            scale,
            force,
            json,
        } => {
            if out.exists() && !force {
                anyhow::bail!("{} exists; pass --force to replace it", out.display());
            }
            let idx = gltf::read_landmark_indices(&landmarks)?;
            let opts = ImportOptions {
                name,
                mesh: mesh_name,
                blendshapes: blendshapes.as_deref().map(names_from).transpose()?,
                disallowed: reasonable.as_deref().map(pairs_from).transpose()?,
                scale,
            };
            let c = gltf::import(&mesh, &idx, &opts)?;
            // Written beside the target and renamed: a failed write leaves the old file.
            crate::atomic::write(&out, c.to_pretty_json().as_bytes())?;
            let s = summary(&c);
            if json {
                super::table::print_json(&s)?;
            } else {
                println!("wrote {}", out.display());
                print_summary(&s, false);
            }
        }
    }
    Ok(0)
}

//! `facereel show CLIP:FRAME`: the frame in the terminal (viuer: kitty, iTerm
//! or sixel where the terminal has them, half blocks everywhere else, which
//! works over plain SSH), with its face drawn on it and the crops beside it.

use anyhow::{anyhow, Context, Result};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use crate::catalog::Catalog;
use crate::face::{align::Template, draw};
use crate::ingest::frame_image;

fn parse_target(s: &str) -> Result<(i64, u32)> {
    let (c, f) = s
        .split_once(':')
        .ok_or_else(|| anyhow!("{s:?}: give CLIP:FRAME, e.g. 3:120"))?;
    let clip = c.parse().map_err(|_| anyhow!("{c:?} is not a clip id"))?;
    let frame = f
        .parse()
        .map_err(|_| anyhow!("{f:?} is not a frame number"))?;
    Ok((clip, frame))
}

/// `facereel show`.
#[derive(clap::Args, Debug)]
pub struct ShowArgs {
    /// CLIP:FRAME, e.g. 3:120.
    target: String,
    /// Print the frame's face record as JSON instead.
    #[arg(long)]
    json: bool,
    /// Also write the picture to this PNG file.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Width in terminal cells (default: the terminal's).
    #[arg(long)]
    width: Option<u32>,
}

/// Draw one frame with its face.
pub fn run(db: &Path, a: ShowArgs) -> Result<i32> {
    let (json, png, width) = (a.json, a.png.as_deref(), a.width);
    let (clip, idx) = parse_target(&a.target)?;
    let cat = Catalog::open_read(db)?;
    let face = cat.faces(clip, idx, 1)?.into_iter().find(|f| f.idx == idx);
    if json {
        let face = face.ok_or_else(|| {
            anyhow!("clip {clip} frame {idx} has no face record: run `facereel faces {clip}`")
        })?;
        super::table::print_json(&face)?;
        return Ok(0);
    }
    let frame = frame_image(&cat, clip, idx)?;
    let picture = match face.as_ref().and_then(|f| f.record.as_ref()) {
        Some(rec) => draw::composite(&frame, rec, &Template::default_template()?, 360),
        None => frame,
    };
    if let Some(p) = png {
        picture
            .save(p)
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    let note = match &face {
        Some(f) if f.found => "face found".to_string(),
        Some(_) => "no face in this frame".to_string(),
        None => "no face record (run `facereel faces`)".to_string(),
    };
    if std::io::stdout().is_terminal() {
        let conf = viuer::Config {
            absolute_offset: false,
            width,
            ..Default::default()
        };
        viuer::print(&image::DynamicImage::ImageRgb8(picture), &conf)
            .map_err(|e| anyhow!("cannot draw the picture in this terminal: {e}"))?;
    } else if png.is_none() {
        eprintln!("stdout is not a terminal: nothing drawn (use --png FILE or --json)");
    }
    println!("clip {clip} frame {idx}: {note}");
    Ok(0)
}

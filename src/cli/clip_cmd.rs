//! Clips and their frames: `clips`, `frames`, `label`, `trim` and `exclude`.

use anyhow::{anyhow, bail, Result};
use clap::{Args, ValueEnum};
use std::path::Path;

use super::table::{print_json, Table};
use crate::catalog::{current_user, Catalog, ClipFilter};
use crate::labels::Side;

/// A clip's decode status, as `clips --status` filters on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ClipStatus {
    /// Imported, not decoded yet.
    Pending,
    /// Decoded to 30 fps frames.
    Decoded,
    /// The decode failed (`clips` shows why).
    Failed,
}

impl ClipStatus {
    fn as_str(self) -> &'static str {
        match self {
            ClipStatus::Pending => "pending",
            ClipStatus::Decoded => "decoded",
            ClipStatus::Failed => "failed",
        }
    }
}

/// `facereel clips`.
#[derive(Args, Debug)]
pub struct ClipsArgs {
    #[arg(long)]
    actor: Option<String>,
    #[arg(long)]
    session: Option<String>,
    #[arg(long)]
    label: Option<String>,
    #[arg(long, value_enum)]
    status: Option<ClipStatus>,
    #[arg(long)]
    json: bool,
}

/// `facereel frames`.
#[derive(Args, Debug)]
pub struct FramesArgs {
    clip: i64,
    #[arg(long, default_value_t = 0)]
    from: u32,
    #[arg(long, default_value_t = 100)]
    limit: u32,
    #[arg(long)]
    json: bool,
}

/// `facereel label`.
#[derive(Args, Debug)]
pub struct LabelArgs {
    clip: i64,
    label: String,
    /// For sided labels (wink): the actor's own side.
    #[arg(long, value_enum, ignore_case = true)]
    side: Option<Side>,
}

/// `facereel trim`.
#[derive(Args, Debug)]
pub struct TrimArgs {
    clip: i64,
    #[arg(long = "in")]
    trim_in: Option<u32>,
    #[arg(long = "out")]
    trim_out: Option<u32>,
    /// Remove the trim.
    #[arg(long, conflicts_with_all = ["trim_in", "trim_out"])]
    clear: bool,
}

/// `facereel exclude`.
#[derive(Args, Debug)]
pub struct ExcludeArgs {
    clip: Option<i64>,
    from: Option<u32>,
    to: Option<u32>,
    #[arg(long)]
    reason: Option<String>,
    /// Remove the exclusion with this id instead.
    #[arg(long, conflicts_with_all = ["clip", "from", "to"])]
    remove: Option<i64>,
    /// List a clip's exclusions.
    #[arg(long)]
    list: bool,
    #[arg(long)]
    json: bool,
}

/// List clips.
pub fn clips(db: &Path, a: ClipsArgs) -> Result<i32> {
    let cat = Catalog::open_read(db)?;
    let clips = cat.clips(&ClipFilter {
        actor: a.actor,
        session: a.session,
        label: a.label,
        status: a.status.map(|s| s.as_str().to_string()),
        ids: vec![],
    })?;
    if a.json {
        print_json(&clips)?;
        return Ok(0);
    }
    let mut t = Table::new(&[
        "id", "actor", "session", "label", "take", "segment", "trim", "status", "frames", "usable",
        "file",
    ]);
    for c in clips {
        let label = match c.side {
            Some(s) => format!("{}:{s}", c.label),
            None => c.label.clone(),
        };
        let seg = match c.seg_to {
            Some(to) => format!("{:.2}-{:.2}s", c.seg_from, to),
            None if c.seg_from > 0.0 => format!("{:.2}s-end", c.seg_from),
            None => "whole".into(),
        };
        let trim = match (c.trim_in, c.trim_out) {
            (None, None) => "-".to_string(),
            (a, b) => format!(
                "{}..{}",
                a.map(|v| v.to_string()).unwrap_or_default(),
                b.map(|v| v.to_string()).unwrap_or_default()
            ),
        };
        let status = match &c.error {
            Some(e) if c.status == "failed" => {
                format!("failed: {}", e.chars().take(60).collect::<String>())
            }
            _ => c.status.clone(),
        };
        let file = Path::new(&c.path)
            .file_name()
            .map(|f| f.to_string_lossy().to_string())
            .unwrap_or_default();
        t.row(vec![
            c.id.to_string(),
            c.actor,
            c.session,
            label,
            c.take,
            seg,
            trim,
            status,
            c.frame_count.to_string(),
            c.usable_frames.to_string(),
            file,
        ]);
    }
    print!("{}", t.render());
    Ok(0)
}

/// List a clip's 30 fps frames.
pub fn frames(db: &Path, a: FramesArgs) -> Result<i32> {
    let cat = Catalog::open_read(db)?;
    cat.clip(a.clip)?;
    let frames = cat.frames(a.clip, a.from, a.limit)?;
    if a.json {
        print_json(&frames)?;
        return Ok(0);
    }
    let mut t = Table::new(&[
        "frame",
        "src pts",
        "src time",
        "label",
        "in trim",
        "excluded",
        "face",
        "open R/L",
        "yaw/pitch/roll",
    ]);
    for f in frames {
        let label = match &f.side {
            Some(s) => format!("{}:{s}", f.label),
            None => f.label.clone(),
        };
        let found = f.face.as_ref().filter(|x| x.found);
        t.row(vec![
            f.idx.to_string(),
            f.src_pts.to_string(),
            format!("{:.4}", f.src_time),
            label,
            if f.in_trim { "yes" } else { "no" }.into(),
            if f.excluded { "yes" } else { "no" }.into(),
            match (&f.face, found) {
                (None, _) => "-".into(),
                (Some(_), Some(x)) => format!("{:.2}", x.score.unwrap_or(0.0)),
                (Some(_), None) => "none".into(),
            },
            found.map_or_else(String::new, |x| {
                format!(
                    "{:.2}/{:.2}",
                    x.open_right.unwrap_or(f64::NAN),
                    x.open_left.unwrap_or(f64::NAN)
                )
            }),
            found.map_or_else(String::new, |x| {
                format!(
                    "{:.0}/{:.0}/{:.0}",
                    x.yaw.unwrap_or(f64::NAN),
                    x.pitch.unwrap_or(f64::NAN),
                    x.roll.unwrap_or(f64::NAN)
                )
            }),
        ]);
    }
    print!("{}", t.render());
    Ok(0)
}

/// Relabel a clip (every frame with it).
pub fn label(db: &Path, a: LabelArgs) -> Result<i32> {
    let cat = Catalog::open(db)?;
    cat.set_label(a.clip, &a.label, a.side, &current_user())?;
    let c = cat.clip(a.clip)?;
    println!(
        "clip {} is now {}{} ({} frames relabelled)",
        a.clip,
        c.label,
        a.side.map(|s| format!(":{s}")).unwrap_or_default(),
        c.frame_count
    );
    Ok(0)
}

/// Set or clear a clip's trim; a missing end keeps the one it had.
pub fn trim(db: &Path, a: TrimArgs) -> Result<i32> {
    let cat = Catalog::open(db)?;
    if !a.clear && a.trim_in.is_none() && a.trim_out.is_none() {
        bail!("give --in, --out or both (frame numbers), or --clear");
    }
    let c = cat.clip(a.clip)?;
    let (from, to) = if a.clear {
        (None, None)
    } else {
        (a.trim_in.or(c.trim_in), a.trim_out.or(c.trim_out))
    };
    cat.set_trim(a.clip, from, to, &current_user())?;
    let c = cat.clip(a.clip)?;
    println!(
        "clip {}: {} of {} frames kept",
        a.clip, c.usable_frames, c.frame_count
    );
    Ok(0)
}

/// Add, remove or list a clip's excluded ranges.
pub fn exclude(db: &Path, a: ExcludeArgs) -> Result<i32> {
    let cat = if a.list {
        Catalog::open_read(db)?
    } else {
        Catalog::open(db)?
    };
    if let Some(id) = a.remove {
        cat.remove_exclusion(id, &current_user())?;
        println!("exclusion {id} removed");
        return Ok(0);
    }
    let clip = a.clip.ok_or_else(|| anyhow!("give a clip id"))?;
    if a.list {
        let ex = cat.exclusions(clip)?;
        if a.json {
            print_json(&ex)?;
            return Ok(0);
        }
        let mut t = Table::new(&["id", "from", "to", "reason"]);
        for e in ex {
            t.row(vec![
                e.id.to_string(),
                e.from.to_string(),
                e.to.to_string(),
                e.reason,
            ]);
        }
        print!("{}", t.render());
        return Ok(0);
    }
    let (from, to) = a
        .from
        .zip(a.to)
        .ok_or_else(|| anyhow!("give the first and last frame to exclude"))?;
    let reason = a
        .reason
        .ok_or_else(|| anyhow!("give a --reason, e.g. --reason blink"))?;
    let id = cat.add_exclusion(clip, from, to, &reason, &current_user())?;
    let c = cat.clip(clip)?;
    println!(
        "exclusion {id}: clip {clip} frames {from}-{to}; {} of {} frames usable",
        c.usable_frames, c.frame_count
    );
    Ok(0)
}

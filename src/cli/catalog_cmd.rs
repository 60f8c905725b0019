//! The catalog itself: `init`, `migrate`, `backup`, `labels`, `session`,
//! `plan`, `status` and `audit`.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};

use super::table::{print_json, Table};
use crate::catalog::{current_user, Catalog, Status};
use crate::labels::LabelSet;

/// `facereel init`.
#[derive(Args, Debug)]
pub struct InitArgs {
    /// Label set to use (TOML); the built-in labels/default.toml if not given.
    #[arg(long)]
    labels: Option<PathBuf>,
    /// Takes each actor needs of each label.
    #[arg(long, default_value_t = 1)]
    min_takes: u32,
}

/// `facereel backup`.
#[derive(Args, Debug)]
pub struct BackupArgs {
    /// The copy to write; it must not exist yet.
    file: PathBuf,
}

/// `facereel labels`.
#[derive(Subcommand, Debug)]
pub enum LabelsCmd {
    /// Print the catalog's label set (name, hash, labels and keys).
    Show {
        #[arg(long)]
        json: bool,
    },
    /// Replace the label set with the one in FILE (TOML). Refused when a clip
    /// has a label the new set lacks, or a sided label changes sidedness.
    Set { file: PathBuf },
}

/// `facereel session`.
#[derive(Subcommand, Debug)]
pub enum SessionCmd {
    Add {
        name: String,
        /// Recording date, e.g. 2026-12-12.
        #[arg(long, default_value = "")]
        date: String,
        #[arg(long, default_value = "")]
        notes: String,
        /// Takes each actor needs of each label in this session.
        #[arg(long)]
        min_takes: Option<u32>,
    },
    List {
        #[arg(long)]
        json: bool,
    },
}

/// `facereel status`.
#[derive(Args, Debug)]
pub struct StatusArgs {
    #[arg(long)]
    session: Option<String>,
    /// Takes needed per actor and label (default: the session's or catalog's plan).
    #[arg(long)]
    min_takes: Option<u32>,
    #[arg(long)]
    json: bool,
}

/// `facereel plan`.
#[derive(Args, Debug)]
pub struct PlanArgs {
    #[arg(long)]
    min_takes: u32,
}

/// `facereel audit`.
#[derive(Args, Debug)]
pub struct AuditArgs {
    #[arg(long)]
    clip: Option<i64>,
    #[arg(long, default_value_t = 50)]
    limit: u32,
    #[arg(long)]
    json: bool,
}

/// Create the catalog with its label set and plan.
pub fn init(db: &Path, a: InitArgs) -> Result<i32> {
    let set = match a.labels {
        Some(p) => LabelSet::load(&p)?,
        None => LabelSet::default_set()?,
    };
    set.check_keys()
        .with_context(|| "the label set cannot be used by `facereel tui`".to_string())?;
    let cat = Catalog::create(db, &set)?;
    cat.set_min_takes(a.min_takes, &current_user())?;
    println!(
        "created catalog {} (label set {} {}, schema v{})",
        db.display(),
        set.name,
        &set.hash()[..12],
        cat.schema_version()?
    );
    Ok(0)
}

/// Bring the schema up to date (`Catalog::open` migrates, after a backup).
pub fn migrate(db: &Path) -> Result<i32> {
    let before = Catalog::open_read(db).err();
    let cat = Catalog::open(db)?;
    let version = cat.schema_version()?;
    match before {
        None => println!(
            "catalog {} is at schema v{version}: nothing to do",
            db.display()
        ),
        Some(_) => println!("catalog {} is now at schema v{version}", db.display()),
    }
    Ok(0)
}

/// Copy the catalog and check the copy.
pub fn backup(db: &Path, a: BackupArgs) -> Result<i32> {
    let file = a.file;
    let cat = Catalog::open_read(db)?;
    cat.backup(&file)?;
    let problems = Catalog::open_read(&file)
        .and_then(|c| c.integrity_check())
        .with_context(|| format!("checking the backup {}", file.display()))?;
    if !problems.is_empty() {
        bail!(
            "the backup {} fails SQLite's integrity check: {}",
            file.display(),
            problems.join("; ")
        );
    }
    println!(
        "backed up {} to {} ({} bytes, integrity ok)",
        db.display(),
        file.display(),
        std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0)
    );
    Ok(0)
}

/// Show or replace the label set.
pub fn labels(db: &Path, cmd: LabelsCmd) -> Result<i32> {
    match cmd {
        LabelsCmd::Show { json } => {
            let cat = Catalog::open_read(db)?;
            let set = cat.labels();
            if json {
                print_json(set)?;
                return Ok(0);
            }
            println!("label set {} ({})", set.name, &set.hash()[..12]);
            let mut t = Table::new(&["label", "key", "sided", "description"]);
            for l in &set.labels {
                t.row(vec![
                    l.name.clone(),
                    l.key.clone(),
                    if l.sided { "yes" } else { "no" }.into(),
                    l.description.clone(),
                ]);
            }
            print!("{}", t.render());
        }
        LabelsCmd::Set { file } => {
            let set = LabelSet::load(&file)?;
            let mut cat = Catalog::open(db)?;
            let old = cat.labels().hash();
            if old == set.hash() {
                println!("the catalog already has this label set ({})", &old[..12]);
            } else {
                cat.set_label_set(&set, &current_user())?;
                println!(
                    "label set {} ({}) replaces {}",
                    set.name,
                    &set.hash()[..12],
                    &old[..12]
                );
            }
        }
    }
    Ok(0)
}

/// Add or list capture sessions.
pub fn session(db: &Path, cmd: SessionCmd) -> Result<i32> {
    match cmd {
        SessionCmd::Add {
            name,
            date,
            notes,
            min_takes,
        } => {
            let id = Catalog::open(db)?.add_session(&name, &date, &notes, min_takes)?;
            println!("session {name} added (id {id})");
        }
        SessionCmd::List { json } => {
            let sessions = Catalog::open_read(db)?.sessions()?;
            if json {
                print_json(&sessions)?;
                return Ok(0);
            }
            let mut t = Table::new(&["id", "session", "date", "clips", "min takes", "notes"]);
            for s in sessions {
                let plan = s.min_takes.map_or_else(|| "-".into(), |n| n.to_string());
                t.row(vec![
                    s.id.to_string(),
                    s.name,
                    s.date,
                    s.clips.to_string(),
                    plan,
                    s.notes,
                ]);
            }
            print!("{}", t.render());
        }
    }
    Ok(0)
}

/// Coverage against the plan.
pub fn status(db: &Path, a: StatusArgs) -> Result<i32> {
    let cat = Catalog::open_read(db)?;
    let st = cat.status(a.session.as_deref(), a.min_takes)?;
    if a.json {
        print_json(&st)?;
    } else {
        print!("{}", render_status(&st));
    }
    Ok(0)
}

/// Set the plan.
pub fn plan(db: &Path, a: PlanArgs) -> Result<i32> {
    let cat = Catalog::open(db)?;
    cat.set_min_takes(a.min_takes, &current_user())?;
    println!("each actor now needs {} take(s) of each label", a.min_takes);
    Ok(0)
}

/// The audit trail.
pub fn audit(db: &Path, a: AuditArgs) -> Result<i32> {
    let cat = Catalog::open_read(db)?;
    let rows = cat.audit_log(a.clip, a.limit)?;
    if a.json {
        print_json(&rows)?;
        return Ok(0);
    }
    let mut t = Table::new(&["id", "at", "who", "clip", "field", "old", "new"]);
    for r in rows {
        t.row(vec![
            r.id.to_string(),
            r.at,
            r.who,
            r.clip_id.map(|c| c.to_string()).unwrap_or_default(),
            r.field,
            r.old.unwrap_or_default(),
            r.new.unwrap_or_default(),
        ]);
    }
    print!("{}", t.render());
    Ok(0)
}

/// `facereel status` as text: the actors x labels coverage table, what is
/// missing, and decode and face-stage progress.
fn render_status(st: &Status) -> String {
    let mut out = format!(
        "catalog {}  label set {} ({})  plan: {} take(s) per actor and label{}\n\n",
        st.catalog,
        st.label_set,
        &st.label_set_hash[..12],
        st.min_takes,
        st.session
            .as_ref()
            .map(|s| format!("  session {s}"))
            .unwrap_or_default()
    );
    let mut header = vec!["actor".to_string()];
    header.extend(st.labels.iter().cloned());
    let mut t = Table::new(&header);
    for actor in &st.actors {
        let mut row = vec![actor.clone()];
        for label in &st.labels {
            let cell = &st.coverage[actor][label];
            row.push(if cell.clips == 0 {
                format!("MISSING {}", cell.missing)
            } else {
                let mark = if cell.missing > 0 {
                    format!(" (+{} needed)", cell.missing)
                } else {
                    String::new()
                };
                format!(
                    "{}c {}f {:.1}s{mark}",
                    cell.clips, cell.frames, cell.duration_s
                )
            });
        }
        t.row(row);
    }
    out.push_str(&t.render());
    out.push_str("  (c = clips, f = usable frames at 30 fps, s = seconds)\n\n");
    if st.missing.is_empty() {
        out.push_str("plan complete: every actor has every label\n");
    } else {
        let list: Vec<String> = st
            .missing
            .iter()
            .map(|(a, l, n)| format!("{a}/{l} x{n}"))
            .collect();
        out.push_str(&format!(
            "missing takes ({}): {}\n",
            st.missing.len(),
            list.join(", ")
        ));
    }
    out.push_str(&format!(
        "decode: {} decoded, {} pending, {} failed; {} usable frames\n",
        st.clips_decoded, st.clips_pending, st.clips_failed, st.frames
    ));
    out.push_str(&format!(
        "faces: the face stage ran on {} frames, a face in {}\n",
        st.face_frames, st.faces_found
    ));
    out
}

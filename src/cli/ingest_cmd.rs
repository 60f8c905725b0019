//! Bringing footage in: `probe`, `import`, `decode`, `faces` (the face
//! stage again), `face` (on still images) and `relink`.

use anyhow::{anyhow, bail, Result};
use clap::Args;
use serde::Serialize;
use std::path::{Path, PathBuf};

use super::progress::Progress;
use super::stage::StageArgs;
use super::table::print_json;
use super::EXIT_PARTIAL;
use crate::catalog::{Catalog, ClipFilter};
use crate::face::pipeline::{FaceStage, StageOptions};
use crate::face::Analyzer;
use crate::ingest::{self, import, ImportPlan, ImportRequest, Pattern};
use crate::labels::Side;
use crate::media;

/// `facereel probe`.
#[derive(Args, Debug)]
pub struct ProbeArgs {
    file: PathBuf,
    #[arg(long)]
    json: bool,
}

/// `facereel import`.
#[derive(Args, Debug)]
pub struct ImportArgs {
    /// Files or folders (folders are searched for video files).
    paths: Vec<PathBuf>,
    #[arg(long)]
    actor: Option<String>,
    #[arg(long)]
    session: Option<String>,
    #[arg(long)]
    label: Option<String>,
    /// For sided labels (wink): the actor's own side.
    #[arg(long, value_enum, ignore_case = true)]
    side: Option<Side>,
    #[arg(long)]
    take: Option<String>,
    /// Start of the clip in the file, seconds or m:s.
    #[arg(long)]
    from: Option<String>,
    /// End of the clip in the file (exclusive), seconds or m:s.
    #[arg(long)]
    to: Option<String>,
    /// File-name template, e.g. '{actor}_{label}_{take}'.
    #[arg(long)]
    pattern: Option<String>,
    /// CSV plan with columns path,actor,session,label,side,take,from,to.
    #[arg(long)]
    plan: Option<PathBuf>,
    /// Accept still pictures and one-picture files as (one-frame) takes.
    #[arg(long)]
    allow_stills: bool,
    /// Follow symbolic links to folders when searching folders (each folder is still visited once).
    #[arg(long)]
    follow_links: bool,
    #[arg(long)]
    json: bool,
}

/// `facereel decode`.
#[derive(Args, Debug)]
pub struct DecodeArgs {
    /// Clip ids (default: every pending clip).
    clips: Vec<i64>,
    /// Also retry clips whose decode failed.
    #[arg(long)]
    retry_failed: bool,
    /// Decode the given clips again even if decoded (clip ids required).
    #[arg(long)]
    force: bool,
    /// Only frames: skip the face stage.
    #[arg(long)]
    no_faces: bool,
    /// Face-stage worker threads (default: one per core).
    #[arg(long)]
    workers: Option<usize>,
    #[command(flatten)]
    stage: StageArgs,
    #[arg(long)]
    json: bool,
}

/// `facereel faces`.
#[derive(Args, Debug)]
pub struct FacesArgs {
    /// Clip ids (default: every decoded clip).
    clips: Vec<i64>,
    #[arg(long)]
    workers: Option<usize>,
    #[command(flatten)]
    stage: StageArgs,
    #[arg(long)]
    json: bool,
}

/// `facereel face`.
#[derive(Args, Debug)]
pub struct FaceArgs {
    images: Vec<PathBuf>,
    #[command(flatten)]
    stage: StageArgs,
    #[arg(long)]
    json: bool,
}

/// `facereel relink`.
#[derive(Args, Debug)]
pub struct RelinkArgs {
    folders: Vec<PathBuf>,
    /// Follow symbolic links to folders (each folder is still visited once).
    #[arg(long)]
    follow_links: bool,
    #[arg(long)]
    json: bool,
}

/// What FFmpeg reads from a file.
pub fn probe(a: ProbeArgs) -> Result<i32> {
    let file = a.file;
    let p = media::probe(&file).map_err(|e| anyhow!("{}: {e:#}", file.display()))?;
    if a.json {
        print_json(&p)?;
    } else {
        let (dw, dh) = p.display_size();
        println!("{}", file.display());
        println!("  container  {}", p.container);
        println!(
            "  codec      {} {}x{} (shown {dw}x{dh}, rotation {})",
            p.codec, p.width, p.height, p.rotation
        );
        println!(
            "  rate       avg {:.3} fps, real {:.3} fps, {}",
            p.avg_fps.as_f64(),
            p.real_fps.as_f64(),
            if p.vfr { "variable (VFR)" } else { "constant" }
        );
        println!("  duration   {:.3} s, {} frames", p.duration_s, p.frames);
    }
    Ok(0)
}

/// Decode pending clips (or the given ones again).
pub fn decode(db: &Path, a: DecodeArgs) -> Result<i32> {
    let opts = DecodeOpts {
        retry_failed: a.retry_failed,
        force: a.force,
        faces: !a.no_faces,
        workers: a.workers,
        stage: a.stage.options(),
        json: a.json,
    };
    decode_cmd(db, a.clips, opts)
}

/// The face stage again on decoded clips.
pub fn faces(db: &Path, a: FacesArgs) -> Result<i32> {
    faces_cmd(db, a.clips, a.workers, a.stage.options(), a.json)
}

/// The face stage on still images.
pub fn face_images(a: FaceArgs) -> Result<i32> {
    face_images_cmd(&a.images, a.stage.options(), a.json)
}

/// Find moved files by content.
pub fn relink(db: &Path, a: RelinkArgs) -> Result<i32> {
    relink_cmd(db, a.folders, a.follow_links, a.json)
}

#[derive(Serialize)]
struct BatchReport<T: Serialize> {
    ok: Vec<T>,
    errors: Vec<ItemError>,
}

#[derive(Serialize)]
struct ItemError {
    item: String,
    error: String,
}

/// Import files, folders or a plan's rows.
pub fn import_files(db: &Path, a: ImportArgs) -> Result<i32> {
    let cat = Catalog::open(db)?;
    let flags = ImportRequest {
        actor: a.actor,
        session: a.session,
        label: a.label,
        side: a.side,
        take: a.take,
        from: a.from.as_deref().map(import::parse_time).transpose()?,
        to: a.to.as_deref().map(import::parse_time).transpose()?,
    };
    let pattern = a.pattern.as_deref().map(Pattern::new).transpose()?;
    let mut items: Vec<(PathBuf, ImportRequest)> = Vec::new();
    if let Some(plan) = &a.plan {
        items.extend(ImportPlan::load(plan)?.rows);
    }
    let walk = walk_folders(&a.paths, a.follow_links)?;
    items.extend(
        walk.files
            .into_iter()
            .map(|p| (p, ImportRequest::default())),
    );
    if items.is_empty() {
        if a.paths.iter().any(|p| p.is_dir()) {
            bail!(
                "no video files in {} ({} entries looked at{}; taken: {})",
                a.paths
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                walk.entries,
                if walk.links_skipped > 0 {
                    format!(
                        ", {} links to folders not followed: add --follow-links",
                        walk.links_skipped
                    )
                } else {
                    String::new()
                },
                ingest::import::VIDEO_EXTENSIONS
                    .iter()
                    .map(|e| format!(".{e}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            );
        }
        bail!("nothing to import: give files, folders or --plan FILE.csv");
    }
    let progress = Progress::new(items.len() as u64, "files");
    let mut report = BatchReport {
        ok: vec![],
        errors: vec![],
    };
    for (path, req) in items {
        progress.set_message(
            path.file_name()
                .map(|f| f.to_string_lossy().to_string())
                .unwrap_or_default(),
        );
        let result = (|| {
            let req = match &pattern {
                Some(p) => req.or(&p.apply(&path)?),
                None => req,
            }
            .or(&flags);
            ingest::import_file(&cat, &path, &req, a.allow_stills)
        })();
        match result {
            Ok(o) => {
                let line = match &o.outcome {
                    crate::catalog::NewOutcome::Added(id) => format!("added clip {id}: {}", path.display()),
                    crate::catalog::NewOutcome::AlreadyPresent(id) => format!(
                        "already present as clip {id} (same content, same segment): {}; nothing changed",
                        path.display()
                    ),
                };
                if !a.json {
                    progress.println(crate::text::terminal_safe(&line));
                }
                report.ok.push(o);
            }
            Err(e) => {
                let e = crate::catalog::in_words(e, cat.path());
                progress.println(crate::text::terminal_safe(&format!(
                    "error: {}: {}",
                    path.display(),
                    crate::catalog::error_text(&e)
                )));
                report.errors.push(ItemError {
                    item: path.display().to_string(),
                    error: format!("{e:#}"),
                });
            }
        }
        progress.inc(1);
    }
    progress.finish();
    let added = report
        .ok
        .iter()
        .filter(|o| matches!(o.outcome, crate::catalog::NewOutcome::Added(_)))
        .count();
    if a.json {
        print_json(&report)?;
    } else {
        println!(
            "import: {added} added, {} already present, {} failed",
            report.ok.len() - added,
            report.errors.len()
        );
    }
    Ok(if report.errors.is_empty() {
        0
    } else {
        EXIT_PARTIAL
    })
}

#[derive(Serialize)]
struct ImageFace {
    image: String,
    width: u32,
    height: u32,
    face: Option<crate::face::record::FaceRecord>,
}

fn face_images_cmd(images: &[PathBuf], opts: StageOptions, json: bool) -> Result<i32> {
    if images.is_empty() {
        bail!("give one or more image files");
    }
    let mut stage = FaceStage::load_with(FaceStage::load_predictor()?, opts)?;
    let mut out = Vec::new();
    let mut failed = 0;
    for p in images {
        let img = match image::open(p) {
            Ok(i) => i.to_rgb8(),
            Err(e) => {
                eprintln!("error: {}: cannot read it as an image: {e}", p.display());
                failed += 1;
                continue;
            }
        };
        let face = stage.analyze(&img)?;
        if !json {
            match &face {
                Some(f) => println!(
                    "{}: face {:.2} at ({:.0},{:.0})-({:.0},{:.0}), openness R {:.2} L {:.2}, \
                     yaw {:.0} pitch {:.0} roll {:.0}",
                    p.display(),
                    f.score,
                    f.bbox.x0,
                    f.bbox.y0,
                    f.bbox.x1,
                    f.bbox.y1,
                    f.openness_right,
                    f.openness_left,
                    f.pose.yaw,
                    f.pose.pitch,
                    f.pose.roll
                ),
                None => println!("{}: no face", p.display()),
            }
        }
        out.push(ImageFace {
            image: p.display().to_string(),
            width: img.width(),
            height: img.height(),
            face,
        });
    }
    if json {
        print_json(&out)?;
    }
    Ok(if failed == 0 { 0 } else { EXIT_PARTIAL })
}

struct DecodeOpts {
    retry_failed: bool,
    force: bool,
    faces: bool,
    workers: Option<usize>,
    stage: StageOptions,
    json: bool,
}

fn decode_cmd(db: &Path, ids: Vec<i64>, o: DecodeOpts) -> Result<i32> {
    // A stray --force must not redo a whole catalog, nor silently do nothing.
    if o.force && ids.is_empty() {
        bail!(
            "--force decodes again the clips it is given: name them (`facereel decode 3 4 --force`; `facereel clips` lists them)"
        );
    }
    let cat = Catalog::open(db)?;
    let all = cat.clips(&ClipFilter {
        ids: ids.clone(),
        ..Default::default()
    })?;
    if let Some(missing) = ids.iter().find(|id| !all.iter().any(|c| c.id == **id)) {
        bail!("no clip {missing}: `facereel clips` lists them");
    }
    let todo: Vec<_> = all
        .into_iter()
        .filter(|c| match c.status.as_str() {
            "pending" => true,
            "failed" => o.retry_failed || (o.force && !ids.is_empty()),
            _ => o.force && !ids.is_empty(),
        })
        .collect();
    let mut stages = if o.faces && !todo.is_empty() {
        FaceStage::per_worker(o.workers, 0, o.stage)?
    } else {
        Vec::new()
    };
    run_clips(&cat, &todo, &mut stages, false, o.json)
}

fn faces_cmd(
    db: &Path,
    ids: Vec<i64>,
    workers: Option<usize>,
    stage: StageOptions,
    json: bool,
) -> Result<i32> {
    let cat = Catalog::open(db)?;
    let all = cat.clips(&ClipFilter {
        ids: ids.clone(),
        ..Default::default()
    })?;
    if let Some(c) = all
        .iter()
        .find(|c| !ids.is_empty() && c.status != "decoded")
    {
        bail!("clip {} is {}: decode it first", c.id, c.status);
    }
    let todo: Vec<_> = all.into_iter().filter(|c| c.status == "decoded").collect();
    let mut stages = if todo.is_empty() {
        Vec::new()
    } else {
        FaceStage::per_worker(workers, 0, stage)?
    };
    run_clips(&cat, &todo, &mut stages, true, json)
}

fn run_clips(
    cat: &Catalog,
    todo: &[crate::catalog::Clip],
    stages: &mut [Box<dyn Analyzer>],
    faces_only: bool,
    json: bool,
) -> Result<i32> {
    let mut total = 0;
    for c in todo {
        total += ingest::decode::expected_frames(cat, c)?;
    }
    let progress = Progress::new(total, "frames");
    let mut report = BatchReport {
        ok: vec![],
        errors: vec![],
    };
    let verb = if faces_only { "faces" } else { "decode" };
    let mut skipped = 0;
    let mut interrupted = None;
    let mut resource = 0;
    for c in todo {
        if crate::interrupt::requested() {
            interrupted = Some(c.id);
            break;
        }
        // Another decode running at the same time takes other clips.
        if !faces_only && !cat.claim(c.id, &c.status)? {
            skipped += 1;
            progress.println(format!(
                "{verb} clip {}: skipped, another decode has it or has done it",
                c.id
            ));
            continue;
        }
        progress.set_message(format!("clip {}", c.id));
        progress.println(format!(
            "{verb} clip {} ({} {}): started",
            c.id, c.actor, c.label
        ));
        let mut last = 0;
        let mut tick = |n: u64| {
            progress.inc(n - last);
            last = n;
        };
        let result = if faces_only {
            ingest::decode::refresh_faces(cat, c, stages, &mut tick)
        } else {
            ingest::decode_clip(cat, c, stages, &mut tick)
        };
        match result {
            Ok(o) => {
                let faces = if stages.is_empty() {
                    String::new()
                } else {
                    format!(", a face in {},", o.faces)
                };
                progress.println(format!(
                    "{verb} clip {}: {} frames at 30 fps ({} source pictures decoded from the file's start){faces} in {:.2}s",
                    c.id, o.frames, o.source_frames, o.seconds
                ));
                report.ok.push(o);
            }
            Err(e) if crate::interrupt::is_interrupted(&e) => {
                let kept = match c.status.as_str() {
                    "decoded" if faces_only => "keeps its earlier faces".to_string(),
                    "decoded" => format!("keeps its earlier decode ({} frames)", c.frame_count),
                    other => format!("stays {other}"),
                };
                progress.println(format!("{verb} clip {}: stopped; it {kept}", c.id));
                interrupted = Some(c.id);
                break;
            }
            Err(e) => {
                if crate::catalog::is_resource_error(&e, cat.path()) {
                    resource += 1;
                }
                let e = crate::catalog::in_words(e, cat.path());
                progress.println(crate::text::terminal_safe(&format!(
                    "error: clip {}: {}",
                    c.id,
                    crate::catalog::error_text(&e)
                )));
                report.errors.push(ItemError {
                    item: format!("clip {}", c.id),
                    error: format!("{e:#}"),
                });
            }
        }
    }
    progress.finish();
    let frames: u64 = report.ok.iter().map(|o| o.frames).sum();
    let done = report.ok.len();
    let clips = if done == 1 { "clip" } else { "clips" };
    let mut summary = format!(
        "{verb}: {done} {clips} done ({frames} frames), {} failed",
        report.errors.len()
    );
    if resource > 0 {
        summary.push_str(&format!(
            " ({resource} for lack of space or memory, left to retry as they are)"
        ));
    }
    if skipped > 0 {
        summary.push_str(&format!(", {skipped} taken by another decode"));
    }
    if json {
        print_json(&report)?;
    } else {
        println!("{summary}");
    }
    if let Some(id) = interrupted {
        return Err(
            anyhow::Error::new(crate::interrupt::Interrupted).context(format!(
                "{summary}; stopped at clip {id}: every clip not done is as it was"
            )),
        );
    }
    Ok(if report.errors.is_empty() {
        0
    } else {
        EXIT_PARTIAL
    })
}

/// Walk the folders of `paths` for video files, showing the count as it runs.
fn walk_folders(paths: &[PathBuf], follow_links: bool) -> Result<ingest::Walk> {
    let spinner = Progress::spinner("entries");
    spinner.set_message("searching folders".into());
    let mut last = 0;
    let walk = ingest::collect_files(
        paths,
        ingest::WalkOptions {
            follow_links,
            ..Default::default()
        },
        &mut |n| {
            spinner.inc(n - last);
            last = n;
        },
    );
    spinner.finish();
    let walk = walk?;
    if walk.links_skipped > 0 || walk.repeats > 0 {
        eprintln!(
            "note: {} entries searched; {} links to folders not followed (--follow-links follows \
             them), {} folders reached twice and searched once",
            walk.entries, walk.links_skipped, walk.repeats
        );
    }
    Ok(walk)
}

fn relink_cmd(db: &Path, folders: Vec<PathBuf>, follow_links: bool, json: bool) -> Result<i32> {
    let cat = Catalog::open(db)?;
    if folders.is_empty() {
        bail!("give the folders to search for moved files");
    }
    let lost = ingest::lost_files(&cat)?;
    let candidates = if lost.is_empty() {
        Vec::new()
    } else {
        walk_folders(&folders, follow_links)?.files
    };
    let progress = Progress::new(candidates.len() as u64, "files");
    let found = ingest::relink(&cat, &lost, &candidates, &mut || progress.inc(1));
    progress.finish();
    let found = found?;
    if json {
        print_json(&found)?;
    } else {
        let safe = crate::text::terminal_safe;
        for d in &found.relinked {
            println!("relinked {} -> {}", safe(&d.old), safe(&d.new));
        }
        for s in &found.still_missing {
            println!("still missing or changed: {}", safe(s));
        }
        println!(
            "relink: {} found, {} still missing or changed",
            found.relinked.len(),
            found.still_missing.len()
        );
    }
    Ok(if found.still_missing.is_empty() {
        0
    } else {
        EXIT_PARTIAL
    })
}

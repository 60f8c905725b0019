//! Command handlers: parse arguments, call the library, print.

use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};

use super::progress::Progress;
use super::table::print_json;
use super::table::Table;
use super::EXIT_PARTIAL;
use super::{ActorCmd, Cli, Command, ImportArgs, LabelsCmd, SessionCmd};
use crate::catalog::{current_user, Catalog, ClipFilter, Status};
use crate::face::pipeline::{FaceStage, Pick, StageOptions};
use crate::face::Analyzer;
use crate::ingest::{self, import, ImportPlan, ImportRequest, Pattern};
use crate::labels::{LabelSet, Side};
use crate::media;

fn side(s: &Option<String>) -> Result<Option<Side>> {
    s.as_deref().map(Side::parse).transpose()
}

pub fn dispatch(cli: Cli) -> Result<i32> {
    let db = cli.db;
    match cli.command {
        Command::Tui {
            images,
            blink_model,
            special_model,
            l2w_model,
            character,
            solver,
            neutral,
        } => {
            let models = crate::tui::TrackModels {
                blink: blink_model,
                special: special_model,
                l2w: l2w_model,
                solver: crate::l2w::solver::Solver::parse(&solver)?,
                neutral: crate::l2w::solver::Neutral::parse(&neutral)?,
            };
            return crate::tui::run(&db, images, models, character.as_deref());
        }
        Command::Init { labels, min_takes } => {
            let set = match labels {
                Some(p) => LabelSet::load(&p)?,
                None => LabelSet::default_set()?,
            };
            set.check_keys()
                .with_context(|| "the label set cannot be used by `facereel tui`".to_string())?;
            let cat = Catalog::create(&db, &set)?;
            cat.set_min_takes(min_takes, &current_user())?;
            println!(
                "created catalog {} (label set {} {}, schema v{})",
                db.display(),
                set.name,
                &set.hash()[..12],
                cat.schema_version()?
            );
        }
        Command::Migrate => {
            let before = Catalog::open_read(&db).err();
            let cat = Catalog::open(&db)?;
            match before {
                None => println!(
                    "catalog {} is at schema v{}: nothing to do",
                    db.display(),
                    cat.schema_version()?
                ),
                Some(_) => println!(
                    "catalog {} is now at schema v{}",
                    db.display(),
                    cat.schema_version()?
                ),
            }
        }
        Command::Backup { file } => {
            let cat = Catalog::open_read(&db)?;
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
        }
        Command::Labels { cmd } => match cmd {
            LabelsCmd::Show { json } => {
                let cat = Catalog::open_read(&db)?;
                let set = cat.labels();
                if json {
                    print_json(set)?;
                } else {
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
            }
            LabelsCmd::Set { file } => {
                let set = LabelSet::load(&file)?;
                let mut cat = Catalog::open(&db)?;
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
        },
        Command::Actor { cmd } => match cmd {
            ActorCmd::Add { name, notes } => {
                let id = Catalog::open(&db)?.add_actor(&name, &notes)?;
                println!("actor {name} added (id {id})");
            }
            ActorCmd::Neutral {
                actor,
                clip,
                frame,
                estimate,
                clear,
                json,
            } => super::actor_cmd::run(
                &db,
                super::actor_cmd::NeutralArgs {
                    actor,
                    clip,
                    frame,
                    estimate,
                    clear,
                    json,
                },
            )?,
            ActorCmd::List { json } => {
                let actors = Catalog::open_read(&db)?.actors()?;
                if json {
                    print_json(&actors)?;
                } else {
                    let mut t = Table::new(&["id", "actor", "clips", "notes"]);
                    for a in actors {
                        t.row(vec![a.id.to_string(), a.name, a.clips.to_string(), a.notes]);
                    }
                    print!("{}", t.render());
                }
            }
        },
        Command::Session { cmd } => {
            let cat = match cmd {
                SessionCmd::Add { .. } => Catalog::open(&db)?,
                SessionCmd::List { .. } => Catalog::open_read(&db)?,
            };
            match cmd {
                SessionCmd::Add {
                    name,
                    date,
                    notes,
                    min_takes,
                } => {
                    let id = cat.add_session(&name, &date, &notes, min_takes)?;
                    println!("session {name} added (id {id})");
                }
                SessionCmd::List { json } => {
                    let sessions = cat.sessions()?;
                    if json {
                        print_json(&sessions)?;
                    } else {
                        let mut t =
                            Table::new(&["id", "session", "date", "clips", "min takes", "notes"]);
                        for s in sessions {
                            let plan = s
                                .min_takes
                                .map(|n| n.to_string())
                                .unwrap_or_else(|| "-".into());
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
            }
        }
        Command::Probe { file, json } => {
            let p = media::probe(&file).map_err(|e| anyhow!("{}: {e:#}", file.display()))?;
            if json {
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
        }
        Command::Import(args) => return import_cmd(&db, args),
        Command::Decode {
            clips,
            retry_failed,
            force,
            no_faces,
            workers,
            stage,
            json,
        } => {
            let opts = DecodeOpts {
                retry_failed,
                force,
                faces: !no_faces,
                workers,
                stage: stage_options(&stage),
                json,
            };
            return decode_cmd(&db, clips, opts);
        }
        Command::Faces {
            clips,
            workers,
            stage,
            json,
        } => return faces_cmd(&db, clips, workers, stage_options(&stage), json),
        Command::Face {
            images,
            stage,
            json,
        } => return face_images_cmd(&images, stage_options(&stage), json),
        Command::Retarget {
            targets,
            format,
            out,
            ema,
            calibration,
            landmarks,
            workers,
            stage,
            blink_model,
            special_model,
            l2w_model,
            solver,
            neutral,
            json,
        } => {
            use super::retarget_cmd::Options;
            let opts = stage_options(&stage);
            return super::retarget_cmd::retarget_cmd(
                &db,
                &targets,
                Options {
                    format,
                    out,
                    ema,
                    landmarks,
                    calibration,
                    analyzers: Box::new(move || FaceStage::per_worker(workers, opts)),
                    blink_model,
                    special_model,
                    l2w_model,
                    solver: crate::l2w::solver::Solver::parse(&solver)?,
                    neutral: crate::l2w::solver::Neutral::parse(&neutral)?,
                    json,
                },
            );
        }
        Command::Show {
            target,
            json,
            png,
            width,
        } => return super::show::show_cmd(&db, &target, json, png.as_deref(), width),
        Command::Clips {
            actor,
            session,
            label,
            status,
            json,
        } => {
            let cat = Catalog::open_read(&db)?;
            let clips = cat.clips(&ClipFilter {
                actor,
                session,
                label,
                status,
                ids: vec![],
            })?;
            if json {
                print_json(&clips)?;
            } else {
                let mut t = Table::new(&[
                    "id", "actor", "session", "label", "take", "segment", "trim", "status",
                    "frames", "usable", "file",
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
            }
        }
        Command::Frames {
            clip,
            from,
            limit,
            json,
        } => {
            let cat = Catalog::open_read(&db)?;
            cat.clip(clip)?;
            let frames = cat.frames(clip, from, limit)?;
            if json {
                print_json(&frames)?;
            } else {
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
                    t.row(vec![
                        f.idx.to_string(),
                        f.src_pts.to_string(),
                        format!("{:.4}", f.src_time),
                        label,
                        if f.in_trim { "yes" } else { "no" }.into(),
                        if f.excluded { "yes" } else { "no" }.into(),
                        match &f.face {
                            None => "-".into(),
                            Some(x) if x.found => format!("{:.2}", x.score.unwrap_or(0.0)),
                            Some(_) => "none".into(),
                        },
                        match &f.face {
                            Some(x) if x.found => format!(
                                "{:.2}/{:.2}",
                                x.open_right.unwrap_or(f64::NAN),
                                x.open_left.unwrap_or(f64::NAN)
                            ),
                            _ => String::new(),
                        },
                        match &f.face {
                            Some(x) if x.found => format!(
                                "{:.0}/{:.0}/{:.0}",
                                x.yaw.unwrap_or(f64::NAN),
                                x.pitch.unwrap_or(f64::NAN),
                                x.roll.unwrap_or(f64::NAN)
                            ),
                            _ => String::new(),
                        },
                    ]);
                }
                print!("{}", t.render());
            }
        }
        Command::Label {
            clip,
            label,
            side: s,
        } => {
            let cat = Catalog::open(&db)?;
            let sd = side(&s)?;
            cat.set_label(clip, &label, sd, &current_user())?;
            let c = cat.clip(clip)?;
            println!(
                "clip {clip} is now {}{} ({} frames relabelled)",
                c.label,
                sd.map(|s| format!(":{s}")).unwrap_or_default(),
                c.frame_count
            );
        }
        Command::Trim {
            clip,
            trim_in,
            trim_out,
            clear,
        } => {
            let cat = Catalog::open(&db)?;
            if !clear && trim_in.is_none() && trim_out.is_none() {
                bail!("give --in, --out or both (frame numbers), or --clear");
            }
            let c = cat.clip(clip)?;
            let (a, b) = if clear {
                (None, None)
            } else {
                (trim_in.or(c.trim_in), trim_out.or(c.trim_out))
            };
            cat.set_trim(clip, a, b, &current_user())?;
            let c = cat.clip(clip)?;
            println!(
                "clip {clip}: {} of {} frames kept",
                c.usable_frames, c.frame_count
            );
        }
        Command::Exclude {
            clip,
            from,
            to,
            reason,
            remove,
            list,
            json,
        } => {
            let cat = if list {
                Catalog::open_read(&db)?
            } else {
                Catalog::open(&db)?
            };
            if let Some(id) = remove {
                cat.remove_exclusion(id, &current_user())?;
                println!("exclusion {id} removed");
            } else {
                let clip = clip.ok_or_else(|| anyhow!("give a clip id"))?;
                if list {
                    let ex = cat.exclusions(clip)?;
                    if json {
                        print_json(&ex)?;
                    } else {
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
                    }
                } else {
                    let (from, to) = from
                        .zip(to)
                        .ok_or_else(|| anyhow!("give the first and last frame to exclude"))?;
                    let reason =
                        reason.ok_or_else(|| anyhow!("give a --reason, e.g. --reason blink"))?;
                    let id = cat.add_exclusion(clip, from, to, &reason, &current_user())?;
                    let c = cat.clip(clip)?;
                    println!(
                        "exclusion {id}: clip {clip} frames {from}-{to}; {} of {} frames usable",
                        c.usable_frames, c.frame_count
                    );
                }
            }
        }
        Command::Status {
            session,
            min_takes,
            json,
        } => {
            let cat = Catalog::open_read(&db)?;
            let st = cat.status(session.as_deref(), min_takes)?;
            if json {
                print_json(&st)?;
            } else {
                print!("{}", render_status(&st));
            }
        }
        Command::Plan { min_takes } => {
            let cat = Catalog::open(&db)?;
            cat.set_min_takes(min_takes, &current_user())?;
            println!("each actor now needs {min_takes} take(s) of each label");
        }
        Command::Audit { clip, limit, json } => {
            let cat = Catalog::open_read(&db)?;
            let rows = cat.audit_log(clip, limit)?;
            if json {
                print_json(&rows)?;
            } else {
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
            }
        }
        Command::Relink {
            folders,
            follow_links,
            json,
        } => return relink_cmd(&db, folders, follow_links, json),
        Command::Export(args) => return super::export_cmd::run(&db, args),
        #[cfg(feature = "train")]
        Command::Train(args) if args.kind == "l2w" => return super::l2w_cmd::train(args),
        Command::Train(args) => return super::train_cmd::run(&db, args),
        Command::Eval(args) => return super::eval_cmd::run(&db, args),
        Command::Models { cmd } => return super::models_cmd::run(&db, cmd),
        Command::Character { cmd } => return super::character_cmd::run(cmd),
        Command::Synth(args) => return super::synth_cmd::run(&db, args),
        Command::EvalRetarget(args) => return super::l2w_cmd::eval_retarget(&db, args),
        Command::EvalBlink(args) => {
            let stage = stage_options(&args.stage);
            return super::eval_blink_cmd::run(&db, args, stage);
        }
        Command::L2wAblation(args) => return super::l2w_cmd::ablation(&db, args),
    }
    Ok(0)
}

pub fn render_status(st: &Status) -> String {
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

fn import_cmd(db: &Path, a: ImportArgs) -> Result<i32> {
    let cat = Catalog::open(db)?;
    let flags = ImportRequest {
        actor: a.actor,
        session: a.session,
        label: a.label,
        side: side(&a.side)?,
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

pub(super) fn stage_options(a: &super::StageArgs) -> StageOptions {
    StageOptions {
        pick: if a.pick == "largest" {
            Pick::Largest
        } else {
            Pick::Confident
        },
        far: a.far,
        iris: !a.no_iris,
        detect: match a.detect {
            super::DetectArg::Track => crate::face::track::DetectMode::Track,
            super::DetectArg::EveryFrame => crate::face::track::DetectMode::EveryFrame,
        },
        iris_precision: match a.iris {
            super::IrisArg::Float => crate::face::iris::IrisPrecision::Float,
            super::IrisArg::Int8 => crate::face::iris::IrisPrecision::Int8,
        },
    }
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
        FaceStage::per_worker(o.workers, o.stage)?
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
        FaceStage::per_worker(workers, stage)?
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

#[derive(Serialize)]
struct Relinked {
    file_id: i64,
    old: String,
    new: String,
}

fn relink_cmd(db: &Path, folders: Vec<PathBuf>, follow_links: bool, json: bool) -> Result<i32> {
    let cat = Catalog::open(db)?;
    if folders.is_empty() {
        bail!("give the folders to search for moved files");
    }
    // Missing, and also present but changed (replaced by other content).
    let lost: Vec<_> = cat
        .files()?
        .into_iter()
        .filter(|f| !ingest::media_matches(f))
        .collect();
    let mut done = Vec::new();
    if !lost.is_empty() {
        let candidates = walk_folders(&folders, follow_links)?.files;
        let progress = Progress::new(candidates.len() as u64, "files");
        for p in candidates {
            progress.inc(1);
            let Ok(meta) = std::fs::metadata(&p) else {
                continue;
            };
            // Only files of a matching size are worth hashing.
            if !lost.iter().any(|f| {
                f.size as u64 == meta.len() && !done.iter().any(|d: &Relinked| d.file_id == f.id)
            }) {
                continue;
            }
            let (sha, _) = crate::hash::sha256_file(&p).with_context(|| p.display().to_string())?;
            if let Some(f) = lost.iter().find(|f| f.sha256 == sha) {
                let new = std::fs::canonicalize(&p)
                    .unwrap_or(p.clone())
                    .display()
                    .to_string();
                cat.set_file_path(f.id, &new)?;
                if let Ok(m) = std::fs::metadata(&p) {
                    cat.set_file_mtime(f.id, ingest::import::mtime_ns(&m))?;
                }
                done.push(Relinked {
                    file_id: f.id,
                    old: f.path.clone(),
                    new,
                });
            }
        }
        progress.finish();
    }
    let still: Vec<String> = lost
        .iter()
        .filter(|f| !done.iter().any(|d| d.file_id == f.id))
        .map(|f| f.path.clone())
        .collect();
    if json {
        print_json(&serde_json::json!({ "relinked": done, "still_missing": still }))?;
    } else {
        let safe = crate::text::terminal_safe;
        for d in &done {
            println!("relinked {} -> {}", safe(&d.old), safe(&d.new));
        }
        for s in &still {
            println!("still missing or changed: {}", safe(s));
        }
        println!(
            "relink: {} found, {} still missing or changed",
            done.len(),
            still.len()
        );
    }
    Ok(if still.is_empty() { 0 } else { EXIT_PARTIAL })
}

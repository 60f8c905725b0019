//! Writing a planned export: every clip decoded once, in order, its crops
//! encoded as PNG into a temporary folder beside the target, then the
//! metadata, CSV and manifest, and one rename at the end. Nothing is ever
//! written under the target's name until the export is complete.

use anyhow::{anyhow, bail, Context, Result};
use facereel_core::schema::Schema;
use image::codecs::png::PngEncoder;
use image::{ExtendedColorType, ImageEncoder};
use serde::Serialize;
use serde_json::{json, Map, Value};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::crops::{visit_clip, Crop};
use super::sanitize::{checked_relative, component};
use super::{Plan, PlannedClip, FAIL_AFTER_ENV, MANIFEST_SCHEMA, ROW_SCHEMA};
use super::{SCHEMA_VERSION, SPLITS};
use facereel_catalog::Catalog;
use facereel_core::hash::hex;
use facereel_core::labels::{Side, Target};
use facereel_face::align::Template;

/// One exported file, as listed in the manifest and the CSV.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// The PNG's path inside the export.
    pub file: String,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
    /// `blink` or `special`.
    pub kind: String,
    /// `train`, `validation` or `test`.
    pub split: String,
    /// Its class folder.
    pub class: String,
    /// The clip's actor.
    pub actor: String,
    /// The clip's session.
    pub session: String,
    /// The clip's take.
    pub take: String,
    /// The clip's catalog id.
    pub clip: i64,
    /// The clip's label.
    pub label: String,
    /// The side of a sided label.
    pub side: Option<String>,
    /// The subject's eye, for eye crops (the right one is mirrored).
    pub eye: Option<String>,
    /// The eye's own target, for eye crops.
    pub target: Option<f64>,
    /// The frame's index in the clip.
    pub frame: u32,
    /// The source picture's pts, in the stream's time base.
    pub src_pts: i64,
    /// The same in seconds.
    pub src_time: f64,
    /// Inside the clip's trim.
    pub in_trim: bool,
    /// Excluded by hand (exported with `--include-excluded`).
    pub excluded: bool,
    /// Per output: the target, or null where the label does not care.
    pub targets: BTreeMap<String, Option<f64>>,
    /// Per output: whether the label does not care about it.
    pub dont_care: BTreeMap<String, bool>,
    /// The 68 landmarks in source-image pixels.
    pub landmarks: Vec<[f32; 2]>,
}

/// What an export wrote.
#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    /// The export's folder.
    pub out: PathBuf,
    /// PNG files written.
    pub files: u64,
    /// `samples[kind][split]`
    pub samples: BTreeMap<String, BTreeMap<String, u64>>,
    /// Group -> split name.
    pub groups: BTreeMap<String, String>,
    /// What the user should know.
    pub warnings: Vec<String>,
    /// Frames left out, by reason.
    pub skipped: BTreeMap<String, u64>,
    /// The catalog's content hash.
    pub catalog_hash: String,
}

/// Write `plan` to `out`. A non-empty `out` is refused unless `force`; with
/// `force` it is replaced only once the new export is complete.
/// `on_file` is called with the number of files written so far.
pub fn write(
    cat: &Catalog,
    plan: &Plan,
    out: &Path,
    force: bool,
    on_file: &mut dyn FnMut(u64),
) -> Result<Outcome> {
    out.file_name()
        .ok_or_else(|| anyhow!("--out {}: name a folder", out.display()))?;
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !parent.is_dir() {
        bail!(
            "--out {}: {} is not a folder",
            out.display(),
            parent.display()
        );
    }
    let existing = target_state(out)?;
    if existing == TargetDir::NonEmpty {
        if !force {
            bail!(
                "{} exists and is not empty: choose another --out, or --force to replace it",
                out.display()
            );
        }
        // Replacing a folder that holds the catalog would delete the catalog.
        let db = std::fs::canonicalize(cat.path()).unwrap_or_else(|_| cat.path().to_path_buf());
        let dir = std::fs::canonicalize(out).unwrap_or_else(|_| out.to_path_buf());
        if db.starts_with(&dir) {
            bail!(
                "{} holds the catalog {}: refusing to replace it",
                out.display(),
                cat.path().display()
            );
        }
    }
    // Nothing is left behind on failure: the target is never touched.
    let (files, samples) =
        facereel_core::atomic::write_dir(out, |tmp| write_all(cat, plan, tmp, on_file))?;
    Ok(Outcome {
        out: out.to_path_buf(),
        files,
        samples,
        groups: plan
            .split_of
            .iter()
            .map(|(g, s)| (g.clone(), SPLITS[*s].to_string()))
            .collect(),
        warnings: plan.warnings.clone(),
        skipped: plan.skipped.clone(),
        catalog_hash: plan.catalog_hash.clone(),
    })
}

#[derive(PartialEq, Clone, Copy)]
enum TargetDir {
    Missing,
    Empty,
    NonEmpty,
}

fn target_state(out: &Path) -> Result<TargetDir> {
    match std::fs::symlink_metadata(out) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(TargetDir::Missing),
        Err(e) => Err(anyhow!("{}: {e}", out.display())),
        Ok(m) if !m.is_dir() => bail!(
            "{} exists and is not a folder: choose another --out",
            out.display()
        ),
        Ok(_) => {
            let mut it = std::fs::read_dir(out).with_context(|| out.display().to_string())?;
            Ok(if it.next().is_some() {
                TargetDir::NonEmpty
            } else {
                TargetDir::Empty
            })
        }
    }
}

struct Files<'a> {
    root: &'a Path,
    dirs: BTreeSet<PathBuf>,
    sha: BTreeMap<String, String>,
    written: u64,
    fail_after: Option<u64>,
}

impl Files<'_> {
    fn put(&mut self, rel: &str, bytes: &[u8]) -> Result<String> {
        let path = self.root.join(checked_relative(rel)?);
        if let Some(dir) = path.parent() {
            if !self.dirs.contains(dir) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
                self.dirs.insert(dir.to_path_buf());
            }
        }
        if self.fail_after.is_some_and(|n| self.written >= n) {
            bail!(
                "export stopped after {} files ({FAIL_AFTER_ENV})",
                self.written
            );
        }
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
        let sum = hex(&Sha256::digest(bytes));
        if self.sha.insert(rel.to_string(), sum.clone()).is_some() {
            bail!("two samples map to the same file {rel}");
        }
        self.written += 1;
        Ok(sum)
    }
}

fn png(raw: &[u8], w: u32, h: u32, ty: ExtendedColorType) -> Result<Vec<u8>> {
    // The encoder's defaults are fixed and it writes no time chunk, so the
    // same pixels always give the same bytes.
    let mut buf = Vec::new();
    PngEncoder::new(&mut buf).write_image(raw, w, h, ty)?;
    Ok(buf)
}

type Samples = BTreeMap<String, BTreeMap<String, u64>>;

fn write_all(
    cat: &Catalog,
    plan: &Plan,
    root: &Path,
    on_file: &mut dyn FnMut(u64),
) -> Result<(u64, Samples)> {
    let fail_after = match facereel_core::fault::setting(FAIL_AFTER_ENV) {
        Some(v) => Some(
            v.parse::<u64>()
                .map_err(|_| anyhow!("{FAIL_AFTER_ENV}={v:?}: not a number"))?,
        ),
        None => None,
    };
    let mut files = Files {
        root,
        dirs: BTreeSet::new(),
        sha: BTreeMap::new(),
        written: 0,
        fail_after,
    };
    let template = Template::default_template()?;
    let mut rows: Vec<Row> = Vec::new();
    for pc in &plan.clips {
        export_clip(cat, pc, &template, &mut files, &mut rows, on_file)?;
    }
    rows.sort_by(|a, b| a.file.cmp(&b.file));
    check_disjoint(plan, &rows)?;
    let outputs = &cat.labels().outputs;

    // metadata.jsonl per kind and split; file_name is relative to the split folder.
    let mut meta: BTreeMap<(String, String), String> = BTreeMap::new();
    let mut samples: Samples = BTreeMap::new();
    for r in &rows {
        let prefix = format!("{}/{}/", r.kind, r.split);
        let mut m = Map::new();
        m.insert(
            "file_name".into(),
            json!(r.file.strip_prefix(&prefix).unwrap_or(&r.file)),
        );
        m.insert("class".into(), json!(r.class));
        m.insert("clip_label".into(), json!(r.label));
        m.insert("side".into(), json!(r.side));
        if r.kind == "blink" {
            m.insert("eye".into(), json!(r.eye));
            m.insert("target".into(), json!(r.target));
        }
        m.insert("actor".into(), json!(r.actor));
        m.insert("session".into(), json!(r.session));
        m.insert("clip".into(), json!(r.clip));
        m.insert("frame".into(), json!(r.frame));
        m.insert("src_pts".into(), json!(r.src_pts));
        for o in outputs {
            m.insert(
                format!("target_{o}"),
                json!(r.targets.get(o).copied().flatten()),
            );
            m.insert(
                format!("dont_care_{o}"),
                json!(r.dont_care.get(o).copied().unwrap_or(true)),
            );
        }
        let line = meta.entry((r.kind.clone(), r.split.clone())).or_default();
        line.push_str(&serde_json::to_string(&Value::Object(m))?);
        line.push('\n');
        *samples
            .entry(r.kind.clone())
            .or_default()
            .entry(r.split.clone())
            .or_default() += 1;
    }
    for ((kind, split), text) in &meta {
        files.put(&format!("{kind}/{split}/metadata.jsonl"), text.as_bytes())?;
    }
    let csv = samples_csv(&rows, outputs)?;
    files.put("samples.csv", &csv)?;

    let manifest = manifest(cat, plan, &rows, &files.sha)?;
    validate(&manifest, &rows)?;
    let text = serde_json::to_string_pretty(&manifest)? + "\n";
    files.put("dataset.json", text.as_bytes())?;
    Ok((files.written, samples))
}

fn export_clip(
    cat: &Catalog,
    pc: &PlannedClip,
    template: &Template,
    files: &mut Files<'_>,
    rows: &mut Vec<Row>,
    on_file: &mut dyn FnMut(u64),
) -> Result<()> {
    let clip = &pc.clip;
    let actor = component(&clip.actor);
    let session = component(&clip.session);
    let split = SPLITS[pc.split];
    let targets: BTreeMap<String, Option<f64>> = pc
        .targets
        .iter()
        .map(|(k, t)| {
            (
                k.clone(),
                match t {
                    Target::Value(v) => Some(*v),
                    Target::DontCare(_) => None,
                },
            )
        })
        .collect();
    let dont_care: BTreeMap<String, bool> = targets
        .iter()
        .map(|(k, v)| (k.clone(), v.is_none()))
        .collect();
    visit_clip(cat, pc, template, &mut |pf, s, crop| {
        let idx = pf.idx;
        let (bytes, eye) = match crop {
            Crop::Eye(crop) => {
                let (w, h) = crop.dimensions();
                (png(crop.as_raw(), w, h, ExtendedColorType::L8)?, s.eye)
            }
            Crop::Face(crop) => {
                let (w, h) = crop.dimensions();
                (png(crop.as_raw(), w, h, ExtendedColorType::Rgb8)?, None)
            }
        };
        let eye_part = eye.map(|e| format!("_{e}")).unwrap_or_default();
        let rel = format!(
            "{}/{split}/{}/{actor}_{session}_c{:05}_f{idx:05}{eye_part}.png",
            s.kind,
            component(&s.class),
            clip.id
        );
        let sha = files.put(&rel, &bytes)?;
        on_file(files.written);
        let target = eye.and_then(|e| {
            targets
                .get(match e {
                    Side::Left => "blink_left",
                    Side::Right => "blink_right",
                })
                .copied()
                .flatten()
        });
        rows.push(Row {
            file: rel,
            sha256: sha,
            kind: s.kind.to_string(),
            split: split.to_string(),
            class: s.class.clone(),
            actor: clip.actor.clone(),
            session: clip.session.clone(),
            take: clip.take.clone(),
            clip: clip.id,
            label: clip.label.clone(),
            side: clip.side.map(|s| s.to_string()),
            eye: eye.map(|e| e.to_string()),
            target,
            frame: idx,
            src_pts: pf.src_pts,
            src_time: pf.src_time,
            in_trim: pf.in_trim,
            excluded: pf.excluded,
            targets: targets.clone(),
            dont_care: dont_care.clone(),
            landmarks: pf.record.landmarks.clone(),
        });
        Ok(())
    })
}

/// No group (and, splitting by actor, no actor) may be in two splits.
fn check_disjoint(plan: &Plan, rows: &[Row]) -> Result<()> {
    let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
    for r in rows {
        let g = match plan.options.split_by {
            super::SplitBy::Actor => &r.actor,
            super::SplitBy::Session => &r.session,
        };
        if let Some(prev) = seen.insert(g, &r.split) {
            if prev != r.split {
                bail!("{g:?} would be in splits {prev} and {}", r.split);
            }
        }
    }
    Ok(())
}

fn samples_csv(rows: &[Row], outputs: &[String]) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<String> = [
        "file", "sha256", "kind", "split", "class", "actor", "session", "take", "clip", "label",
        "side", "eye", "target", "frame", "src_pts", "src_time", "in_trim", "excluded",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    header.extend(outputs.iter().map(|o| format!("target_{o}")));
    header.extend(outputs.iter().map(|o| format!("dont_care_{o}")));
    header.push("landmarks".into());
    w.write_record(&header)?;
    let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
    for r in rows {
        let mut rec = vec![
            r.file.clone(),
            r.sha256.clone(),
            r.kind.clone(),
            r.split.clone(),
            r.class.clone(),
            // Free text a spreadsheet could run as a formula.
            facereel_core::text::csv_safe(&r.actor),
            facereel_core::text::csv_safe(&r.session),
            facereel_core::text::csv_safe(&r.take),
            r.clip.to_string(),
            facereel_core::text::csv_safe(&r.label),
            r.side.clone().unwrap_or_default(),
            r.eye.clone().unwrap_or_default(),
            opt(r.target),
            r.frame.to_string(),
            r.src_pts.to_string(),
            r.src_time.to_string(),
            r.in_trim.to_string(),
            r.excluded.to_string(),
        ];
        rec.extend(
            outputs
                .iter()
                .map(|o| opt(r.targets.get(o).copied().flatten())),
        );
        rec.extend(
            outputs
                .iter()
                .map(|o| r.dont_care.get(o).copied().unwrap_or(true).to_string()),
        );
        rec.push(serde_json::to_string(&r.landmarks)?);
        w.write_record(&rec)?;
    }
    w.into_inner()
        .map_err(|e| anyhow!("cannot write samples.csv: {e}"))
}

/// counts[kind][split][label][actor]
type Counts<'a> = BTreeMap<&'a str, BTreeMap<&'a str, BTreeMap<&'a str, BTreeMap<&'a str, u64>>>>;

fn manifest(
    cat: &Catalog,
    plan: &Plan,
    rows: &[Row],
    sha: &BTreeMap<String, String>,
) -> Result<Value> {
    let labels = cat.labels();
    // Targets and don't-care masks per label (per side for sided labels).
    let mut targets = Map::new();
    let mut masks = Map::new();
    for l in &labels.labels {
        let sides: Vec<Option<Side>> = if l.sided {
            vec![Some(Side::Left), Some(Side::Right)]
        } else {
            vec![None]
        };
        for side in sides {
            let key = match side {
                Some(s) => format!("{}:{s}", l.name),
                None => l.name.clone(),
            };
            let t = labels.targets(&l.name, side)?;
            let mut tv = Map::new();
            let mut mv = Map::new();
            for (o, v) in t {
                let (val, dc) = match v {
                    Target::Value(x) => (json!(x), false),
                    Target::DontCare(_) => (Value::Null, true),
                };
                tv.insert(o.clone(), val);
                mv.insert(o, json!(dc));
            }
            targets.insert(key.clone(), Value::Object(tv));
            masks.insert(key, Value::Object(mv));
        }
    }
    // counts[kind][split][label][actor]
    let mut counts: Counts<'_> = BTreeMap::new();
    let mut actors: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    let mut sessions: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for r in rows {
        *counts
            .entry(&r.kind)
            .or_default()
            .entry(&r.split)
            .or_default()
            .entry(&r.label)
            .or_default()
            .entry(&r.actor)
            .or_default() += 1;
        actors.entry(&r.split).or_default().insert(&r.actor);
        sessions.entry(&r.split).or_default().insert(&r.session);
    }
    let mut splits = Map::new();
    for (i, s) in SPLITS.iter().enumerate() {
        let n = rows.iter().filter(|r| r.split == *s).count();
        splits.insert(
            s.to_string(),
            json!({
                "ratio": plan.options.ratios[i],
                "actors": actors.get(s).cloned().unwrap_or_default(),
                "sessions": sessions.get(s).cloned().unwrap_or_default(),
                "files": n,
            }),
        );
    }
    let groups: BTreeMap<&str, &str> = plan
        .split_of
        .iter()
        .map(|(g, s)| (g.as_str(), SPLITS[*s]))
        .collect();
    Ok(json!({
        "schema_version": SCHEMA_VERSION,
        "facereel_version": env!("CARGO_PKG_VERSION"),
        "catalog_hash": plan.catalog_hash,
        "label_set": {
            "name": labels.name,
            "hash": labels.hash(),
            "outputs": labels.outputs,
            "targets": targets,
            "dont_care": masks,
        },
        "options": {
            "kind": plan.options.kind,
            "split_by": plan.options.split_by,
            "ratios": plan.options.ratios,
            "seed": plan.options.seed,
            "include_excluded": plan.options.include_excluded,
        },
        "layout": {
            "blink": "blink/<split>/<class>/<actor>_<session>_c<clip>_f<frame>_<eye>.png, 16x40 grey; class closed|open|partial from the eye's own target",
            "special": "special/<split>/<class>/<actor>_<session>_c<clip>_f<frame>.png, 128x128 RGB; class the clip's label",
            "metadata": "<kind>/<split>/metadata.jsonl, file_name relative to the split folder",
        },
        "groups": groups,
        "splits": splits,
        "counts": counts,
        "warnings": plan.warnings,
        "skipped": plan.skipped,
        "files": sha,
        "samples": rows,
    }))
}

/// Check the manifest and its rows against the schemas shipped in `schemas/`.
pub fn validate(manifest: &Value, rows: &[Row]) -> Result<()> {
    Schema::compile(MANIFEST_SCHEMA, "schemas/dataset.schema.json")?
        .check(manifest, "the export")?;
    let schema = Schema::compile(ROW_SCHEMA, "schemas/dataset-row.schema.json")?;
    for r in rows {
        let v = serde_json::to_value(r)?;
        if let Some(e) = schema.violations(&v, 1).first() {
            bail!(
                "sample {} does not match schemas/dataset-row.schema.json: {e}",
                r.file
            );
        }
    }
    Ok(())
}

//! The labelled data set in memory, one sample per frame, for training and
//! evaluation: read from the catalog through the export's plan (its split
//! rules, its crops) or from an exported folder (its manifest and PNGs).
//!
//! A blink sample holds both eyes of a frame (`[2, 16, 40]`: the subject's
//! left eye, then the right eye mirrored), a special sample the face crop
//! (`[3, 128, 128]`, channels first); pixels stay u8 until batching.
//! Targets and don't-care masks are per model output, from the label set.

use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use serde_json::Value;
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use super::crops::{visit_clip, Crop};
use super::{plan, Options, PlannedClip, SPLITS};
use crate::kind::ModelKind;
use facereel_catalog::Catalog;
use facereel_core::hash::hex;
use facereel_core::labels::{Side, Target};
use facereel_face::align::Template;

/// One frame's sample for one model kind.
#[derive(Clone, Debug)]
pub struct FrameSample {
    /// The clip's catalog id.
    pub clip: i64,
    /// The frame's index in the clip.
    pub frame: u32,
    /// The clip's actor.
    pub actor: String,
    /// The clip's label, with its side for sided labels (`wink:left`).
    pub label: String,
    /// Its split (index into `SPLITS`).
    pub split: usize,
    /// Per model output (`ModelKind::outputs` order); 0 where not cared for.
    pub targets: [f32; 2],
    /// Whether the label says anything about each output.
    pub care: [bool; 2],
    /// `ModelKind::input_chw` u8 pixels, channels first.
    pub pixels: Vec<u8>,
}

/// Where a crop set came from, as recorded in models and evaluation runs.
#[derive(Clone, Debug, Serialize)]
pub struct Provenance {
    /// `catalog` or `export`.
    pub source: String,
    /// The catalog file or the export folder.
    pub path: String,
    /// SHA-256 of the export's dataset.json; for a catalog, of its state hash
    /// and the split options, which decide the same samples an export would hold.
    pub dataset_hash: String,
    /// The label set's hash.
    pub label_set_hash: String,
    /// `actor` or `session`.
    pub split_by: String,
    /// train, validation, test.
    pub ratios: [f64; 3],
    /// The split seed.
    pub seed: u64,
}

/// Crops held in memory for training or evaluation.
pub struct CropSet {
    /// The model kind they feed.
    pub kind: ModelKind,
    /// One per frame.
    pub samples: Vec<FrameSample>,
    /// Where they came from.
    pub provenance: Provenance,
}

impl CropSet {
    /// The samples of one split.
    pub fn split(&self, split: usize) -> impl Iterator<Item = &FrameSample> {
        self.samples.iter().filter(move |s| s.split == split)
    }

    /// How many samples one split has.
    pub fn count(&self, split: usize) -> usize {
        self.split(split).count()
    }
}

/// Which samples to read.
#[derive(Clone, Debug, Default)]
pub struct Selection {
    /// Split indices (0 train, 1 validation, 2 test); empty = all.
    pub splits: Vec<usize>,
    /// Only this clip (any split).
    pub clip: Option<i64>,
}

impl Selection {
    fn wants(&self, split: usize, clip: i64) -> bool {
        self.clip.is_none_or(|c| c == clip)
            && (self.splits.is_empty() || self.splits.contains(&split))
    }
}

/// `train`, `validation` or `test` as an index into `SPLITS`.
pub(crate) fn split_index(name: &str) -> Result<usize> {
    SPLITS
        .iter()
        .position(|s| *s == name)
        .ok_or_else(|| anyhow!("unknown split {name:?}: use train, validation or test"))
}

fn label_key(label: &str, side: Option<&str>) -> String {
    match side {
        Some(s) => format!("{label}:{s}"),
        None => label.to_string(),
    }
}

fn outputs_of(
    kind: ModelKind,
    value: impl Fn(&str) -> Option<Option<f64>>,
) -> Result<([f32; 2], [bool; 2])> {
    let mut targets = [0f32; 2];
    let mut care = [false; 2];
    for (i, o) in kind.outputs().iter().enumerate() {
        match value(o) {
            Some(Some(v)) => {
                targets[i] = v as f32;
                care[i] = true;
            }
            Some(None) => {}
            None => bail!("the label set has no output {o:?}, which a {kind} model predicts"),
        }
    }
    Ok((targets, care))
}

/// Read the samples of `kind` from the catalog, split as `export` would with
/// `options` (its kind is set from `kind`). `on_frame(done, total)` reports
/// progress in frames.
pub fn from_catalog(
    cat: &Catalog,
    kind: ModelKind,
    options: &Options,
    sel: &Selection,
    on_frame: &mut dyn FnMut(u64, u64),
) -> Result<CropSet> {
    let options = Options {
        kind: kind.export_kind(),
        ..options.clone()
    };
    let plan = plan(cat, &options)?;
    let template = Template::default_template()?;
    let clips: Vec<&PlannedClip> = plan
        .clips
        .iter()
        .filter(|c| sel.wants(c.split, c.clip.id))
        .collect();
    if clips.is_empty() {
        match sel.clip {
            Some(c) => bail!("clip {c} has no frames with a face for a {kind} model (is it decoded, and is its label one a {kind} model learns?)"),
            None => {
                let names: Vec<&str> = sel.splits.iter().filter_map(|&i| SPLITS.get(i).copied()).collect();
                let others: Vec<String> = (0..SPLITS.len())
                    .filter(|i| !sel.splits.contains(i))
                    .map(|i| format!("--split {}", SPLITS[i]))
                    .collect();
                bail!(
                    "split {} holds no {kind} samples (the split rules put no actor with such clips there): evaluate another split ({}), one clip (--clip N), or add decoded clips of more actors (`facereel export` warns which splits lack which labels)",
                    names.join(", "),
                    others.join(" or ")
                )
            }
        }
    }
    let total: u64 = clips.iter().map(|c| c.frames.len() as u64).sum();
    let mut done = 0u64;
    let mut samples = Vec::new();
    let [c, h, w] = kind.input_chw();
    for pc in clips {
        let (targets, care) = outputs_of(kind, |o| {
            pc.targets.get(o).map(|t| match t {
                Target::Value(v) => Some(*v),
                Target::DontCare(_) => None,
            })
        })?;
        if !care.iter().any(|c| *c) {
            continue;
        }
        let label = label_key(&pc.clip.label, pc.clip.side.map(Side::as_str));
        let mut current: Option<FrameSample> = None;
        visit_clip(cat, pc, &template, &mut |pf, s, crop| {
            if current.as_ref().is_some_and(|cur| cur.frame != pf.idx) {
                if let Some(done_frame) = current.take() {
                    samples.push(done_frame);
                    done += 1;
                    on_frame(done, total);
                }
            }
            let cur = current.get_or_insert_with(|| FrameSample {
                clip: pc.clip.id,
                frame: pf.idx,
                actor: pc.clip.actor.clone(),
                label: label.clone(),
                split: pc.split,
                targets,
                care,
                pixels: vec![0; c * h * w],
            });
            match crop {
                Crop::Eye(img) => {
                    let ch = usize::from(s.eye == Some(Side::Right));
                    cur.pixels[ch * h * w..(ch + 1) * h * w].copy_from_slice(img.as_raw());
                }
                Crop::Face(img) => {
                    for (i, px) in img.as_raw().chunks_exact(3).enumerate() {
                        for (ch, v) in px.iter().enumerate() {
                            cur.pixels[ch * h * w + i] = *v;
                        }
                    }
                }
            }
            Ok(())
        })
        .with_context(|| format!("clip {}", pc.clip.id))?;
        if let Some(last) = current.take() {
            samples.push(last);
            done += 1;
            on_frame(done, total);
        }
    }
    let spec = serde_json::json!({
        "catalog_hash": plan.catalog_hash,
        "kind": kind.name(),
        "split_by": options.split_by,
        "ratios": options.ratios,
        "seed": options.seed,
        "include_excluded": options.include_excluded,
    });
    Ok(CropSet {
        kind,
        samples,
        provenance: Provenance {
            source: "catalog".into(),
            path: cat.path().display().to_string(),
            dataset_hash: hex(&Sha256::digest(spec.to_string().as_bytes())),
            label_set_hash: cat.labels().hash(),
            split_by: serde_json::to_value(options.split_by)?
                .as_str()
                .unwrap_or("actor")
                .to_string(),
            ratios: options.ratios,
            seed: options.seed,
        },
    })
}

/// An export folder's `dataset.json`: its path (for errors), its bytes (hashed into a model's
/// provenance) and the parsed manifest.
struct Manifest {
    path: PathBuf,
    bytes: Vec<u8>,
    value: Value,
}

impl Manifest {
    fn read(dir: &Path) -> Result<Manifest> {
        let path = dir.join("dataset.json");
        let bytes = std::fs::read(&path).with_context(|| {
            format!(
                "cannot read {}: point --from-export at a folder written by `facereel export`",
                path.display()
            )
        })?;
        let value: Value = serde_json::from_slice(&bytes)
            .with_context(|| format!("{} is not JSON", path.display()))?;
        Ok(Manifest { path, bytes, value })
    }

    fn samples(&self) -> Result<&Vec<Value>> {
        self.value["samples"]
            .as_array()
            .ok_or_else(|| anyhow!("{} has no samples list", self.path.display()))
    }
}

/// Frames of `kind` in each split (train, validation, test) of an export folder, from its
/// manifest alone (no PNG is opened): enough to tell which split an evaluation can read.
pub fn export_frames_per_split(dir: &Path, kind: ModelKind) -> Result<[usize; 3]> {
    let manifest = Manifest::read(dir)?;
    let mut frames: [BTreeSet<(i64, u64)>; 3] = Default::default();
    let rows = manifest.samples()?;
    for r in rows.iter().filter(|r| r["kind"] == kind.name()) {
        let split = split_index(r["split"].as_str().unwrap_or_default())?;
        if let (Some(clip), Some(frame)) = (r["clip"].as_i64(), r["frame"].as_u64()) {
            frames[split].insert((clip, frame));
        }
    }
    Ok(frames.map(|f| f.len()))
}

/// Read the samples of `kind` from an exported folder (`facereel export`):
/// the manifest's rows and their PNGs, each checked against its SHA-256.
pub fn from_export(dir: &Path, kind: ModelKind, sel: &Selection) -> Result<CropSet> {
    let m = Manifest::read(dir)?;
    let (manifest_path, manifest, bytes) = (&m.path, &m.value, &m.bytes);
    let rows = m.samples()?;
    let [c, h, w] = kind.input_chw();
    let mut by_frame: BTreeMap<(i64, u32), FrameSample> = BTreeMap::new();
    let text = |r: &Value, k: &str| -> Result<String> {
        r[k].as_str()
            .map(str::to_string)
            .ok_or_else(|| anyhow!("{}: a sample lacks {k:?}", manifest_path.display()))
    };
    for r in rows {
        if r["kind"].as_str() != Some(kind.name()) {
            continue;
        }
        let split = split_index(&text(r, "split")?)?;
        let clip = r["clip"]
            .as_i64()
            .ok_or_else(|| anyhow!("{}: a sample lacks its clip", manifest_path.display()))?;
        if !sel.wants(split, clip) {
            continue;
        }
        let frame = r["frame"]
            .as_u64()
            .ok_or_else(|| anyhow!("{}: a sample lacks its frame", manifest_path.display()))?
            as u32;
        let file = text(r, "file")?;
        let rel = super::sanitize::checked_relative(&file)?;
        let png = std::fs::read(dir.join(&rel))
            .with_context(|| format!("cannot read {} of the export", file))?;
        if text(r, "sha256")? != hex(&Sha256::digest(&png)) {
            bail!("{file} does not match its SHA-256 in dataset.json: the export was changed; export it again");
        }
        let img = image::load_from_memory(&png).with_context(|| format!("{file} is not a PNG"))?;
        let (targets, care) = outputs_of(kind, |o| r["targets"].get(o).map(|v| v.as_f64()))?;
        let label = label_key(&text(r, "label")?, r["side"].as_str());
        let entry = by_frame
            .entry((clip, frame))
            .or_insert_with(|| FrameSample {
                clip,
                frame,
                actor: r["actor"].as_str().unwrap_or_default().to_string(),
                label,
                split,
                targets,
                care,
                pixels: vec![0; c * h * w],
            });
        match kind {
            ModelKind::Blink => {
                let g = img.to_luma8();
                if g.dimensions() != (w as u32, h as u32) {
                    bail!(
                        "{file} is {}x{}, not a {w}x{h} eye crop",
                        g.width(),
                        g.height()
                    );
                }
                let ch = usize::from(r["eye"].as_str() == Some("right"));
                entry.pixels[ch * h * w..(ch + 1) * h * w].copy_from_slice(g.as_raw());
            }
            ModelKind::Special => {
                let rgb = img.to_rgb8();
                if rgb.dimensions() != (w as u32, h as u32) {
                    bail!(
                        "{file} is {}x{}, not a {w}x{h} face crop",
                        rgb.width(),
                        rgb.height()
                    );
                }
                for (i, px) in rgb.as_raw().chunks_exact(3).enumerate() {
                    for (ch, v) in px.iter().enumerate() {
                        entry.pixels[ch * h * w + i] = *v;
                    }
                }
            }
        }
    }
    let samples: Vec<FrameSample> = by_frame
        .into_values()
        .filter(|s| s.care.iter().any(|c| *c))
        .collect();
    if samples.is_empty() {
        bail!(
            "{} holds no {kind} samples in the selected splits (export with --kind {kind} or all)",
            dir.display()
        );
    }
    let opts = &manifest["options"];
    let ratios = opts["ratios"]
        .as_array()
        .map(|a| {
            let v: Vec<f64> = a.iter().filter_map(Value::as_f64).collect();
            [
                v.first().copied().unwrap_or(0.0),
                v.get(1).copied().unwrap_or(0.0),
                v.get(2).copied().unwrap_or(0.0),
            ]
        })
        .unwrap_or_default();
    Ok(CropSet {
        kind,
        samples,
        provenance: Provenance {
            source: "export".into(),
            path: dir.display().to_string(),
            dataset_hash: hex(&Sha256::digest(bytes)),
            label_set_hash: manifest["label_set"]["hash"]
                .as_str()
                .unwrap_or_default()
                .to_string(),
            split_by: opts["split_by"].as_str().unwrap_or("actor").to_string(),
            ratios,
            seed: opts["seed"].as_u64().unwrap_or(0),
        },
    })
}

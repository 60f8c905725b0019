//! The labelled data-set export: aligned eye and face crops as PNG, split by
//! actor (or session), with a manifest, a CSV of the samples and a
//! `metadata.jsonl` per split.
//!
//! [`kind`] holds the model kinds and the input each takes, which decide what
//! is cut; [`memory`] holds the same crops in memory for training and
//! evaluation, and retargeting cuts its crops through [`PlannedClip`] so that
//! they match the training crops.
//!
//! Layout (`DIR` is `--out`):
//!
//! ```text
//! DIR/dataset.json                          manifest (schemas/dataset.schema.json)
//! DIR/samples.csv                           the manifest's sample rows, one per PNG
//! DIR/blink/<split>/metadata.jsonl          eye crops: 16x40 grey, one per eye
//! DIR/blink/<split>/<class>/<file>.png      class: closed | open | partial
//! DIR/special/<split>/metadata.jsonl        face crops: 128x128 RGB
//! DIR/special/<split>/<class>/<file>.png    class: the clip's label
//! ```
//!
//! `load_dataset("imagefolder", data_dir="DIR/blink")` reads the splits
//! (train, validation, test) and every label field from `metadata.jsonl`;
//! torchvision's `ImageFolder("DIR/blink/train")` reads the class folders.
//!
//! An eye crop's class comes from that eye's own target (`blink_left` for
//! the subject's left eye, `blink_right` for the right one, which is mirrored
//! like every right-eye crop): 1 is `closed`, 0 `open`, anything between
//! `partial`. An eye whose target is don't-care (a puff take says nothing
//! about the eyes) gives no eye sample. A face crop's class is its clip's
//! label; its per-output targets and don't-care masks are in its row.

#![warn(missing_docs)]

pub mod crops;
pub mod kind;
pub mod memory;
pub mod sanitize;
pub mod split;
mod write;

use anyhow::{anyhow, bail, Context, Result};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};

use facereel_catalog::{Catalog, Clip, ClipFilter};
use facereel_core::labels::{Side, Target};
use facereel_face::record::FaceRecord;

pub use split::SPLITS;
pub use write::{write, Outcome};

/// The manifest's `schema_version`.
pub(crate) const SCHEMA_VERSION: u32 = 1;
/// The schema of `dataset.json`.
pub const MANIFEST_SCHEMA: &str = include_str!("../../../schemas/dataset.schema.json");
/// The schema of one sample row.
pub(crate) const ROW_SCHEMA: &str = include_str!("../../../schemas/dataset-row.schema.json");
/// A test hook (`facereel_core::fault`): fail after writing this many files,
/// as an interrupted export would.
pub(crate) const FAIL_AFTER_ENV: &str = "FACEREEL_EXPORT_FAIL_AFTER";

/// Which crops an export writes (`--kind`).
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// Eye crops only.
    Blink,
    /// Face crops only.
    Special,
    /// Both.
    All,
}

impl Kind {
    fn blink(self) -> bool {
        matches!(self, Kind::Blink | Kind::All)
    }
    fn special(self) -> bool {
        matches!(self, Kind::Special | Kind::All)
    }
}

/// What stays together in one split (`--split-by`).
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SplitBy {
    /// Every clip of an actor goes to one split.
    Actor,
    /// Every clip of a session goes to one split.
    Session,
}

impl SplitBy {
    /// `actor` or `session`.
    pub fn parse(s: &str) -> Result<SplitBy> {
        match s {
            "actor" => Ok(SplitBy::Actor),
            "session" => Ok(SplitBy::Session),
            other => bail!("unknown --split-by {other:?}: use actor or session"),
        }
    }
    fn noun(self) -> &'static str {
        match self {
            SplitBy::Actor => "actor",
            SplitBy::Session => "session",
        }
    }
}

/// How an export is cut.
#[derive(Clone, Debug, Serialize)]
pub struct Options {
    /// Which crops.
    pub kind: Kind,
    /// What stays together in a split.
    pub split_by: SplitBy,
    /// train, validation, test; normalised to sum to 1.
    pub ratios: [f64; 3],
    /// Seeds the assignment of groups to splits.
    pub seed: u64,
    /// Export excluded frames too (and trimmed-off ones).
    pub include_excluded: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            kind: Kind::All,
            split_by: SplitBy::Actor,
            ratios: [0.7, 0.15, 0.15],
            seed: 0,
            include_excluded: false,
        }
    }
}

/// `0.7,0.15,0.15` -> normalised ratios. Three finite, non-negative numbers,
/// not all zero; a zero leaves that split out.
pub fn parse_ratios(s: &str) -> Result<[f64; 3]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        bail!("--ratios {s:?}: give three numbers, train,validation,test (e.g. 0.7,0.15,0.15)");
    }
    let mut r = [0.0; 3];
    for (i, p) in parts.iter().enumerate() {
        let v: f64 = p
            .parse()
            .map_err(|_| anyhow!("--ratios {s:?}: {p:?} is not a number"))?;
        if !v.is_finite() || v < 0.0 {
            bail!("--ratios {s:?}: {p:?} must be a finite number >= 0");
        }
        r[i] = v;
    }
    let sum: f64 = r.iter().sum();
    if sum <= 0.0 {
        bail!("--ratios {s:?}: at least one ratio must be above 0");
    }
    Ok(r.map(|v| v / sum))
}

/// One PNG to write.
#[derive(Clone, Debug)]
pub struct Sample {
    /// "blink" or "special".
    pub kind: &'static str,
    /// The subject's eye, for eye crops.
    pub eye: Option<Side>,
    /// Its class folder (`closed`, `open`, `partial`, or the clip's label).
    pub class: String,
}

/// A frame to export and the crops taken from it.
#[derive(Clone, Debug)]
pub struct PlannedFrame {
    /// The frame's index in the clip's 30 fps sequence.
    pub idx: u32,
    /// The source picture's pts, in the stream's time base.
    pub src_pts: i64,
    /// The same in seconds.
    pub src_time: f64,
    /// Inside the clip's trim.
    pub in_trim: bool,
    /// Excluded by hand.
    pub excluded: bool,
    /// Its face.
    pub record: FaceRecord,
    /// The crops to cut.
    pub samples: Vec<Sample>,
}

/// A clip to export and its frames.
#[derive(Clone, Debug)]
pub struct PlannedClip {
    /// The catalog's clip.
    pub clip: Clip,
    /// Its actor or session (per `--split-by`).
    pub group: String,
    /// Its split (index into [`SPLITS`]).
    pub split: usize,
    /// Its label's targets, side included.
    pub targets: BTreeMap<String, Target>,
    /// Its frames to export.
    pub frames: Vec<PlannedFrame>,
}

/// What an export will write, worked out from the catalog before any file is.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The options it was made with.
    pub options: Options,
    /// The clips.
    pub clips: Vec<PlannedClip>,
    /// Group -> split.
    pub split_of: BTreeMap<String, usize>,
    /// What the user should know (an empty split, a group too large).
    pub warnings: Vec<String>,
    /// The catalog's content hash at planning time.
    pub catalog_hash: String,
    /// Frames left out, by reason.
    pub skipped: BTreeMap<String, u64>,
}

impl Plan {
    /// PNG files it will write.
    pub fn total_files(&self) -> u64 {
        self.clips
            .iter()
            .flat_map(|c| &c.frames)
            .map(|f| f.samples.len() as u64)
            .sum()
    }
}

/// The class of an eye crop from its eye's target; `None` for don't-care.
pub(crate) fn eye_class(t: Option<&Target>) -> Option<&'static str> {
    match t {
        Some(Target::Value(v)) if *v >= 1.0 => Some("closed"),
        Some(Target::Value(v)) if *v <= 0.0 => Some("open"),
        Some(Target::Value(_)) => Some("partial"),
        _ => None,
    }
}

/// Read the catalog and decide every sample and every group's split.
pub fn plan(cat: &Catalog, options: &Options) -> Result<Plan> {
    let labels = cat.labels();
    let mut warnings = Vec::new();
    let mut skipped: BTreeMap<String, u64> = BTreeMap::new();
    let mut clips = Vec::new();
    let mut all = cat.clips(&ClipFilter::default())?;
    all.sort_by_key(|c| c.id);
    for clip in all {
        if clip.status != "decoded" {
            warnings.push(format!(
                "clip {} is {}: not exported (decode it first)",
                clip.id, clip.status
            ));
            continue;
        }
        let targets = labels
            .targets(&clip.label, clip.side)
            .with_context(|| format!("clip {}", clip.id))?;
        let frames = cat.frames(clip.id, 0, u32::MAX)?;
        let faces = cat.faces(clip.id, 0, u32::MAX)?;
        let mut records: BTreeMap<u32, FaceRecord> = faces
            .into_iter()
            .filter_map(|f| f.record.map(|r| (f.idx, r)))
            .collect();
        let mut planned = Vec::new();
        for f in frames {
            if !options.include_excluded && !f.in_trim {
                *skipped.entry("outside trim".into()).or_default() += 1;
                continue;
            }
            if !options.include_excluded && f.excluded {
                *skipped.entry("excluded".into()).or_default() += 1;
                continue;
            }
            // No face, no crop: such frames cannot be exported at all.
            let Some(record) = records.remove(&f.idx) else {
                *skipped.entry("no face".into()).or_default() += 1;
                continue;
            };
            let mut samples = Vec::new();
            if options.kind.blink() {
                for (eye, output) in [(Side::Left, "blink_left"), (Side::Right, "blink_right")] {
                    if let Some(class) = eye_class(targets.get(output)) {
                        samples.push(Sample {
                            kind: "blink",
                            eye: Some(eye),
                            class: class.to_string(),
                        });
                    }
                }
            }
            if options.kind.special() {
                samples.push(Sample {
                    kind: "special",
                    eye: None,
                    class: clip.label.clone(),
                });
            }
            if samples.is_empty() {
                *skipped.entry("no crop of this kind".into()).or_default() += 1;
                continue;
            }
            planned.push(PlannedFrame {
                idx: f.idx,
                src_pts: f.src_pts,
                src_time: f.src_time,
                in_trim: f.in_trim,
                excluded: f.excluded,
                record,
                samples,
            });
        }
        if planned.is_empty() {
            continue;
        }
        let group = match options.split_by {
            SplitBy::Actor => clip.actor.clone(),
            SplitBy::Session => clip.session.clone(),
        };
        clips.push(PlannedClip {
            clip,
            group,
            split: 0,
            targets,
            frames: planned,
        });
    }
    let mut groups: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for c in &clips {
        groups
            .entry(c.group.clone())
            .or_default()
            .insert(c.clip.label.clone());
    }
    let a = split::assign(
        &groups,
        &options.ratios,
        options.seed,
        options.split_by.noun(),
    );
    for c in &mut clips {
        c.split = a.split_of[&c.group];
    }
    warnings.extend(a.warnings);
    if options.split_by == SplitBy::Session {
        // Sessions are kept apart, but an actor seen in several sessions can
        // then be in several splits: say so, since that leaks the person.
        let mut of_actor: BTreeMap<&str, BTreeSet<usize>> = BTreeMap::new();
        for c in &clips {
            of_actor.entry(&c.clip.actor).or_default().insert(c.split);
        }
        for (actor, s) in of_actor {
            if s.len() > 1 {
                let names: Vec<&str> = s.iter().map(|&i| SPLITS[i]).collect();
                warnings.push(format!(
                    "actor {actor:?} is in splits {} (split by session): the splits are not subject-independent",
                    names.join(", ")
                ));
            }
        }
    }
    if clips.is_empty() {
        bail!("nothing to export: no decoded clip has a frame with a face (run `facereel decode`)");
    }
    Ok(Plan {
        options: options.clone(),
        clips,
        split_of: a.split_of,
        warnings,
        catalog_hash: cat.state_hash()?,
        skipped,
    })
}

//! `facereel retarget CLIP|VIDEO...`: per-frame blendshape weights, from a
//! decoded clip's stored face records or from any video file through the face
//! stage, as JSON lines, CSV or Live Link Face's CSV take layout.

use anyhow::{bail, Context, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::progress::Progress;
use super::stage::StageArgs;
use crate::catalog::Catalog;
use crate::face::pipeline::FaceStage;
use crate::face::record::FaceRecord;
use crate::face::Analyzer;
use crate::l2w::solver::{catalog_neutral, ExpressionSolver, Neutral, Solver};
use crate::models::l2w::Landmarks2Weights;
use crate::retarget::classifiers::{Classifiers, ModelOutputs, BATCH};
use crate::retarget::eyes::{EyeSummary, EyesFrame};
use crate::retarget::runtime::{FrameWeights, RetargetConfig, Retargeter};
use crate::retarget::{BlendshapeSet, ReasonableArray};
use serde::Serialize;

/// Face rows read per query: a clip streams through in pages.
const PAGE: u32 = 1000;

/// `--format`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// One JSON object per frame.
    Jsonl,
    /// One row per frame.
    Csv,
    /// Live Link Face's CSV take layout.
    #[value(name = "livelink")]
    LiveLink,
}

/// Whose frames the eyelid calibration learns from before it starts over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CalibrationScope {
    /// Each clip or video starts from the prior.
    Clip,
    /// Clips of the same actor, in the order given, share one calibration.
    Actor,
    /// No calibration: the prior's centroids throughout.
    Off,
}

/// `facereel retarget`.
#[derive(clap::Args, Debug)]
pub struct RetargetArgs {
    /// Clip ids, or video files (run through the face stage at 30 fps).
    #[arg(required = true)]
    targets: Vec<String>,
    /// jsonl, csv or livelink (Live Link Face's CSV take layout).
    #[arg(long, value_enum, default_value_t = Format::Jsonl)]
    format: Format,
    /// Write to this file instead of standard output (with a progress bar).
    #[arg(long)]
    out: Option<PathBuf>,
    /// EMA smoothing factor in (0, 1]; 1 = none.
    #[arg(long, default_value_t = 0.5)]
    ema: f32,
    /// Eye calibration (the lids' K-means, the gaze's primary position and
    /// range): clip (start over for each target), actor (clips of one
    /// actor, in the order given, share it) or off (the priors only).
    #[arg(long, value_enum, default_value_t = CalibrationScope::Clip)]
    calibration: CalibrationScope,
    /// Add the face box, the 68 points and the iris centres per frame, in image pixels.
    #[arg(long)]
    landmarks: bool,
    /// Face-stage worker threads for video files (default: one per core, less
    /// the one the classifiers' thread keeps busy when a model is given).
    #[arg(long)]
    workers: Option<usize>,
    #[command(flatten)]
    stage: StageArgs,
    /// Blink weights from this blink model (`facereel train blink`), re-ranged
    /// by the eyelid calibration and fused with the eyelid geometry (the
    /// model's share falls where the two disagree on this clip).
    #[arg(long)]
    blink_model: Option<PathBuf>,
    /// Puff and sneer (cheekPuff, noseSneerLeft/Right) from this
    /// puff/sneer model (`facereel train special`).
    #[arg(long)]
    special_model: Option<PathBuf>,
    /// Every other target from this landmarks-to-weights model (`facereel train l2w`).
    #[arg(long)]
    l2w_model: Option<PathBuf>,
    /// Frames per classifier call: the eye and face crops of this many
    /// frames go through each model together (1: one frame at a time).
    #[arg(long, default_value_t = BATCH)]
    batch: usize,
    /// network (the --l2w-model) or fit: the per-frame least-squares fit
    /// of the character's targets, which needs no model.
    #[arg(long, value_enum, default_value_t = Solver::Network)]
    solver: Solver,
    /// What the expression is relative to: the actor's neutral (from the
    /// catalog; a video file learns one online), online (from the clip's
    /// first seconds) or off.
    #[arg(long, value_enum, default_value_t = Neutral::Actor)]
    neutral: Neutral,
    /// The closing per-target summary (closed frames, blinks, downward
    /// looks, model/geometry disagreement) as JSON: on standard output
    /// with --out, else on standard error.
    #[arg(long)]
    json: bool,
}

/// Retarget the targets the command line names.
pub fn run(db: &Path, a: RetargetArgs) -> Result<i32> {
    let stage = a.stage.options();
    let workers = a.workers;
    retarget_cmd(
        db,
        &a.targets,
        Options {
            format: a.format,
            out: a.out,
            ema: a.ema,
            landmarks: a.landmarks,
            calibration: a.calibration,
            analyzers: Box::new(move |busy| FaceStage::per_worker(workers, busy, stage)),
            blink_model: a.blink_model,
            special_model: a.special_model,
            l2w_model: a.l2w_model,
            batch: a.batch,
            solver: a.solver,
            neutral: a.neutral,
            json: a.json,
        },
    )
}

/// What one `retarget` run is asked for, its targets aside.
pub struct Options {
    pub format: Format,
    pub out: Option<PathBuf>,
    pub ema: f32,
    pub landmarks: bool,
    pub calibration: CalibrationScope,
    /// Makes the face stage, for video files (loading it costs a second),
    /// given how many cores the run's other threads keep busy.
    pub analyzers: AnalyzerFactory,
    pub blink_model: Option<PathBuf>,
    pub special_model: Option<PathBuf>,
    pub l2w_model: Option<PathBuf>,
    /// Frames per classifier call.
    pub batch: usize,
    pub solver: Solver,
    pub neutral: Neutral,
    /// The closing summary as JSON.
    pub json: bool,
}

pub type AnalyzerFactory = Box<dyn FnMut(usize) -> Result<Vec<Box<dyn Analyzer>>>>;

/// What one target is: a catalogued clip or a video file.
pub enum Source {
    /// A catalogued clip: the frames of its trim (`first..=last`), excluded ranges
    /// included, for they are left out of data sets, not out of the performance.
    Clip {
        id: i64,
        actor: String,
        first: u32,
        last: u32,
    },
    Video {
        path: PathBuf,
        frames: u64,
    },
}

impl Source {
    /// The frames it gives: a clip's trim, or a video's duration at 30 fps.
    pub fn frames(&self) -> u64 {
        match self {
            Source::Clip { first, last, .. } => u64::from(last.saturating_sub(*first)) + 1,
            Source::Video { frames, .. } => *frames,
        }
    }

    pub fn name(&self) -> String {
        match self {
            Source::Clip { id, .. } => id.to_string(),
            Source::Video { path, .. } => path.display().to_string(),
        }
    }
}

pub fn resolve(db: &Path, target: &str) -> Result<Source> {
    let p = Path::new(target);
    if p.is_file() {
        let probe = crate::media::probe(p).with_context(|| format!("{target}: not a video"))?;
        return Ok(Source::Video {
            path: p.to_path_buf(),
            frames: (probe.duration_s * 30.0).round().max(0.0) as u64,
        });
    }
    let Ok(id) = target.parse::<i64>() else {
        bail!("{target:?} is neither a video file nor a clip id (`facereel clips` lists them)");
    };
    let cat = Catalog::open_read(db)?;
    let c = cat.clip(id)?;
    if c.face_frames == 0 {
        bail!(
            "clip {id} has no face records: decode it (`facereel decode {id}`) or run `facereel faces {id}`"
        );
    }
    let (first, last) = trimmed(&c);
    if first > last {
        bail!(
            "clip {id}'s trim ({}..={}) holds none of its {} frames: `facereel trim {id}` sets it again",
            first,
            c.trim_out.map_or("end".to_string(), |t| t.to_string()),
            c.frame_count
        );
    }
    Ok(Source::Clip {
        id,
        actor: c.actor,
        first,
        last,
    })
}

/// The first and last frame of a clip's trim, within its decoded frames (`first > last`
/// when none is left).
fn trimmed(c: &crate::catalog::Clip) -> (u32, u32) {
    let Some(end) = c.frame_count.checked_sub(1) else {
        return (1, 0);
    };
    let last = c.trim_out.map_or(end, |t| t.min(end));
    (c.trim_in.unwrap_or(0), last)
}

pub fn retarget_cmd(db: &Path, targets: &[String], mut opts: Options) -> Result<i32> {
    if opts.batch == 0 {
        bail!("--batch must be at least 1 (1: one frame per classifier call)");
    }
    if !(opts.ema > 0.0 && opts.ema <= 1.0) {
        bail!(
            "--ema must be in (0, 1] (1 = no smoothing), got {}",
            opts.ema
        );
    }
    if targets.is_empty() {
        bail!("give a clip id or a video file to retarget");
    }
    if opts.format == Format::LiveLink && targets.len() > 1 {
        bail!("a Live Link take holds one clip: retarget one target per --format livelink file");
    }
    let sources = targets
        .iter()
        .map(|t| resolve(db, t))
        .collect::<Result<Vec<_>>>()?;
    match write_all(db, &sources, &mut opts) {
        // A reader that stops early (`| head`) is not an error.
        Err(e)
            if e.downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe) =>
        {
            Ok(0)
        }
        Err(e) => {
            // The rows of a run that stopped are not kept: the next run writes them all.
            if let Some(part) = opts.out.as_deref().map(part_path) {
                let _ = std::fs::remove_file(part);
            }
            Err(e)
        }
        Ok(()) => Ok(0),
    }
}

/// Where the weights are written before they are renamed to `out`.
fn part_path(out: &Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".part");
    out.with_file_name(name)
}

fn write_all(db: &Path, sources: &[Source], opts: &mut Options) -> Result<()> {
    let set = BlendshapeSet::arkit52()?;
    let ra = ReasonableArray::default_array()?;
    ra.check_against(&set)?;
    let cfg = RetargetConfig {
        ema_alpha: opts.ema,
        calibrate: opts.calibration != CalibrationScope::Off,
        ..Default::default()
    };
    let mut rt = Retargeter::new(cfg, ra);
    // The classifiers load on a thread of their own while the face stage of the first video
    // loads here and starts on its frames: they are first needed when its first frames'
    // crops are ready.
    let first_video = sources.iter().any(|s| matches!(s, Source::Video { .. }));
    let mut models =
        Classifiers::load_in_background(opts.blink_model.clone(), opts.special_model.clone())?;
    // The cores the classifiers' thread keeps busy, as `each_frame` counts them.
    let busy = usize::from(opts.blink_model.is_some() || opts.special_model.is_some());
    let mut preloaded = first_video.then(|| (opts.analyzers)(busy));
    let mut analyzers = |busy| preloaded.take().unwrap_or_else(|| (opts.analyzers)(busy));
    let net = opts
        .l2w_model
        .as_deref()
        .map(|p| Landmarks2Weights::load(p).with_context(|| format!("--l2w-model {}", p.display())))
        .transpose()?;
    // The expression weights: the network's when there is one, the fit's
    // when asked for; none otherwise (the eyes and classifiers still run).
    let mut l2w = if net.is_some() || opts.solver == Solver::Fit {
        let character = crate::character::Character::default_character()?;
        Some(ExpressionSolver::new(
            net,
            &character,
            opts.solver,
            opts.neutral,
        )?)
    } else {
        None
    };
    let cat_for_neutrals = sources
        .iter()
        .any(|s| matches!(s, Source::Clip { .. }))
        .then(|| Catalog::open_read(db))
        .transpose()?;
    let mut neutrals: std::collections::BTreeMap<String, Option<crate::l2w::solver::ActorNeutral>> =
        std::collections::BTreeMap::new();
    // Of the character's targets, those the output names (ARKit's): visemes stay out.
    let keep: std::collections::BTreeSet<String> = set.blendshapes.iter().cloned().collect();
    // A file is written beside its name and renamed at the end: a killed
    // run leaves no half file under the name asked for.
    let tmp = opts.out.as_deref().map(part_path);
    let mut sink: Box<dyn Write> = match &tmp {
        Some(p) => Box::new(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot write {}", p.display()))?,
        )),
        None => Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
    };
    let multi = sources.len() > 1;
    let mut out = Writer {
        sink: &mut sink,
        set: &set,
        format: opts.format,
        landmarks: opts.landmarks,
        multi,
    };
    out.header()?;
    let total: u64 = sources.iter().map(Source::frames).sum();
    // The bar only when the weights go to a file: on stdout they are the output.
    let progress = opts.out.as_ref().map(|_| Progress::new(total, "frames"));
    let mut last_actor: Option<String> = None;
    let mut summaries = Vec::new();
    for src in sources {
        let same_actor =
            matches!(src, Source::Clip { actor, .. } if last_actor.as_ref() == Some(actor));
        if opts.calibration == CalibrationScope::Actor && same_actor {
            rt.reset_smoothing();
        } else {
            rt.reset();
        }
        if let Some(p) = &progress {
            p.set_message(format!("retarget {}", src.name()));
        }
        if let Some(solver) = l2w.as_mut() {
            // A clip is measured from its actor's neutral; a video file has
            // none and learns one online.
            // One estimate per actor and run: it reads every face of theirs.
            let actor = match (src, solver.mode(), &cat_for_neutrals) {
                (Source::Clip { actor, .. }, Neutral::Actor, Some(cat)) => {
                    if !neutrals.contains_key(actor) {
                        let n = catalog_neutral(cat, actor, solver.fitter())?;
                        neutrals.insert(actor.clone(), n);
                    }
                    neutrals.get(actor).cloned().flatten()
                }
                _ => None,
            };
            solver.start(actor);
        }
        let name = src.name();
        let mut emit = |idx: u32, face: Option<&FaceRecord>, m: ModelOutputs| -> Result<()> {
            let others = match (l2w.as_mut(), face) {
                (Some(solver), Some(rec)) => {
                    let mut w = solver.weights(rec)?;
                    w.retain(|k, _| keep.contains(k));
                    Some(w)
                }
                _ => None,
            };
            let w = rt.frame_with(face, m, others.as_ref());
            out.row(&name, idx, &w, rt.last_eyes().as_ref(), face)?;
            if let Some(p) = &progress {
                p.inc(1);
            }
            Ok(())
        };
        each_frame(db, src, &mut models, opts.batch, &mut analyzers, &mut emit)?;
        last_actor = match src {
            Source::Clip { actor, .. } => Some(actor.clone()),
            Source::Video { .. } => None,
        };
        summaries.push(SourceSummary::new(name, rt.eye_summary()));
    }
    if let Some(p) = &progress {
        p.finish();
    }
    sink.flush()?;
    drop(sink);
    if let (Some(tmp), Some(dst)) = (&tmp, &opts.out) {
        crate::atomic::replace_file(tmp, dst)?;
    }
    // The summary goes to standard output when the weights went to a file,
    // else to standard error, after them.
    let text = if opts.json {
        serde_json::to_string_pretty(&serde_json::json!({ "sources": summaries }))?
    } else {
        summaries
            .iter()
            .map(SourceSummary::line)
            .collect::<Vec<_>>()
            .join("\n")
    };
    if opts.out.is_some() {
        println!("{text}");
    } else {
        eprintln!("{text}");
    }
    Ok(())
}

/// One target's line of the summary.
#[derive(Clone, Debug, Serialize)]
pub struct SourceSummary {
    pub source: String,
    #[serde(flatten)]
    pub eyes: EyeSummary,
    pub blink_mode: &'static str,
}

impl SourceSummary {
    pub fn new(source: String, eyes: EyeSummary) -> SourceSummary {
        SourceSummary {
            blink_mode: eyes.blink_mode(),
            source,
            eyes,
        }
    }

    pub fn line(&self) -> String {
        let e = &self.eyes;
        let mut s = format!(
            "{}: {} frames, {} with a face; eyes closed on {}, {} blink(s) or closure(s), downward look on {}; blink: {}",
            self.source, e.frames, e.face_frames, e.closed_frames, e.blinks, e.look_frames, self.blink_mode
        );
        if let (Some(d), Some(w)) = (e.disagreement, e.model_share) {
            s.push_str(&format!(
                " (model and geometry disagree on {:.1}% of eye readings; model share {:.2})",
                100.0 * d,
                w
            ));
        }
        s
    }
}

/// What [`each_frame`] hands each frame to.
pub type FrameSink<'a> = dyn FnMut(u32, Option<&FaceRecord>, ModelOutputs) -> Result<()> + 'a;

/// Every frame of one target in order, with what the classifiers said
/// about it; the classifiers take `batch` frames per call.
pub fn each_frame(
    db: &Path,
    src: &Source,
    models: &mut Classifiers,
    batch: usize,
    analyzers: &mut dyn FnMut(usize) -> Result<Vec<Box<dyn Analyzer>>>,
    emit: &mut FrameSink<'_>,
) -> Result<()> {
    match src {
        Source::Clip {
            id, first, last, ..
        } => {
            let cat = Catalog::open_read(db)?;
            // The models need the pixels: one decode of the clip first, for the trim's frames.
            let outputs = models.clip_outputs(&cat, *id, *first..=*last, batch)?;
            let mut from = *first;
            'pages: loop {
                let page = cat.faces(*id, from, PAGE)?;
                let Some(end) = page.last() else { break };
                from = end.idx + 1;
                for f in &page {
                    if f.idx > *last {
                        break 'pages;
                    }
                    let m = outputs.get(&f.idx).copied().unwrap_or_default();
                    emit(f.idx, f.record.as_ref().filter(|_| f.found), m)?;
                }
            }
        }
        Source::Video { path, .. } => {
            // The classifiers' thread keeps a core busy: on two cores one face-stage worker
            // beside it retargets faster (1.12-1.25x measured, docs/benchmarks.md) than two that
            // share the cores with it and the decoder.
            let mut analyzers = analyzers(usize::from(!models.is_empty()))?;
            if models.is_empty() {
                crate::retarget::video::faces_in_order(
                    path,
                    &mut analyzers,
                    None,
                    &mut |i, f, _| emit(i, f.as_ref(), ModelOutputs::default()),
                )?;
                return Ok(());
            }
            let (eyes, face) = models.wants();
            let template = models.template().clone();
            // A frame that repeats the picture before it takes that frame's outputs.
            let mut last = ModelOutputs::default();
            // The models run on a thread of their own, a batch at a time,
            // while this one decodes and the workers run the face stage.
            models.overlapped(
                batch,
                |send| {
                    crate::retarget::video::faces_in_order(
                        path,
                        &mut analyzers,
                        Some((&template, eyes, face)),
                        &mut |i, f, cut| {
                            let repeat = cut.is_none();
                            let cut = cut.filter(|_| f.is_some()).unwrap_or_default();
                            send((i, f, repeat), cut)
                        },
                    )
                    .map(|_| ())
                },
                &mut |(i, f, repeat): (u32, Option<FaceRecord>, bool), m| {
                    if !repeat {
                        last = m;
                    }
                    emit(i, f.as_ref(), last)
                },
            )?;
        }
    }
    Ok(())
}

struct Writer<'a> {
    sink: &'a mut Box<dyn Write>,
    set: &'a BlendshapeSet,
    format: Format,
    landmarks: bool,
    multi: bool,
}

/// Live Link Face's eye angles from the gaze weights: a full weight is this
/// many radians (30°), the range the gaze estimate covers.
const EYE_RANGE_RAD: f32 = std::f32::consts::PI / 6.0;

impl Writer<'_> {
    fn header(&mut self) -> Result<()> {
        match self.format {
            Format::Jsonl => {}
            Format::Csv => {
                let mut head = Vec::new();
                if self.multi {
                    head.push("source".to_string());
                }
                head.extend(["frame".to_string(), "time".into(), "face".into()]);
                head.extend(self.set.blendshapes.iter().cloned());
                head.extend(["yaw".into(), "pitch".into(), "roll".into()]);
                if self.landmarks {
                    // OpenFace's layout: the box, then all x, then all y, in image pixels.
                    head.extend(["box_x0", "box_y0", "box_x1", "box_y1"].map(String::from));
                    head.extend((0..68).map(|i| format!("x_{i}")));
                    head.extend((0..68).map(|i| format!("y_{i}")));
                    for eye in ["right", "left"] {
                        head.extend([format!("iris_{eye}_x"), format!("iris_{eye}_y")]);
                    }
                }
                writeln!(self.sink, "{}", head.join(","))?;
            }
            Format::LiveLink => {
                let mut head = vec!["Timecode".to_string(), "BlendShapeCount".into()];
                head.extend(self.set.blendshapes.iter().map(|n| capitalise(n)));
                head.extend(
                    [
                        "HeadYaw",
                        "HeadPitch",
                        "HeadRoll",
                        "LeftEyeYaw",
                        "LeftEyePitch",
                        "LeftEyeRoll",
                        "RightEyeYaw",
                        "RightEyePitch",
                        "RightEyeRoll",
                    ]
                    .map(String::from),
                );
                writeln!(self.sink, "{}", head.join(","))?;
            }
        }
        Ok(())
    }

    fn row(
        &mut self,
        source: &str,
        idx: u32,
        w: &FrameWeights,
        eyes: Option<&EyesFrame>,
        rec: Option<&FaceRecord>,
    ) -> Result<()> {
        let time = idx as f64 / 30.0;
        match self.format {
            Format::Csv => {
                let mut row = Vec::new();
                if self.multi {
                    row.push(csv_cell(source));
                }
                row.extend([
                    idx.to_string(),
                    format!("{time:.4}"),
                    (w.face as u8).to_string(),
                ]);
                // Absent targets stay empty, not zero: nothing predicted them.
                row.extend(self.set.blendshapes.iter().map(|n| {
                    w.weights
                        .get(n)
                        .map(|v| format!("{v:.4}"))
                        .unwrap_or_default()
                }));
                for v in [w.yaw, w.pitch, w.roll] {
                    row.push(v.map(|v| format!("{v:.2}")).unwrap_or_default());
                }
                if self.landmarks {
                    row.extend(landmark_cells(rec));
                }
                writeln!(self.sink, "{}", row.join(","))?;
            }
            Format::Jsonl => {
                let mut line = serde_json::json!({
                    "source": source,
                    "frame": idx,
                    "time": time,
                    "face": w.face,
                    "blink_source": w.blink_source,
                    "weights": w.weights,
                    "raw": w.raw,
                    "pose": { "yaw": w.yaw, "pitch": w.pitch, "roll": w.roll },
                });
                if let (true, Some(e)) = (self.landmarks, eyes) {
                    line["eyes"] = serde_json::to_value(e)?;
                }
                if let (true, Some(rec)) = (self.landmarks, rec) {
                    line["box"] = serde_json::to_value(rec.bbox)?;
                    line["landmarks"] = serde_json::to_value(&rec.landmarks)?;
                    line["iris_right"] = serde_json::to_value(&rec.iris_right)?;
                    line["iris_left"] = serde_json::to_value(&rec.iris_left)?;
                    line["lids_right"] = serde_json::to_value(&rec.lids_right)?;
                    line["lids_left"] = serde_json::to_value(&rec.lids_left)?;
                }
                writeln!(self.sink, "{line}")?;
            }
            Format::LiveLink => {
                // A take has a number in every cell: what nothing predicted is 0.
                let g = |n: &str| w.weights.get(n).copied().unwrap_or(0.0);
                let rad = |deg: Option<f32>| deg.unwrap_or(0.0).to_radians();
                let mut row = vec![timecode(idx), "61".to_string()];
                row.extend(self.set.blendshapes.iter().map(|n| format!("{:.4}", g(n))));
                let eye = |side: &str| {
                    [
                        (g(&format!("eyeLookOut{side}")) - g(&format!("eyeLookIn{side}")))
                            * EYE_RANGE_RAD,
                        (g(&format!("eyeLookUp{side}")) - g(&format!("eyeLookDown{side}")))
                            * EYE_RANGE_RAD,
                        0.0,
                    ]
                };
                let vals = [rad(w.yaw), rad(w.pitch), rad(w.roll)]
                    .into_iter()
                    .chain(eye("Left"))
                    .chain(eye("Right"));
                row.extend(vals.map(|v| format!("{v:.4}")));
                writeln!(self.sink, "{}", row.join(","))?;
            }
        }
        Ok(())
    }
}

/// `eyeBlinkLeft` -> `EyeBlinkLeft`, Live Link Face's column names.
fn capitalise(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().chain(c).collect(),
        None => String::new(),
    }
}

/// A 30 fps SMPTE-style timecode from the clip's start, `HH:MM:SS:FF.mmm`
/// as Live Link Face writes it (the part after the dot is the sub-frame).
pub fn timecode(idx: u32) -> String {
    let secs = idx / 30;
    format!(
        "{:02}:{:02}:{:02}:{:02}.000",
        secs / 3600,
        secs / 60 % 60,
        secs % 60,
        idx % 30
    )
}

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The CSV cells of `--landmarks` for one frame (empty without a face).
fn landmark_cells(rec: Option<&FaceRecord>) -> Vec<String> {
    let n = 4 + 68 * 2 + 4;
    let Some(r) = rec else {
        return vec![String::new(); n];
    };
    let f = |v: f32| format!("{v:.1}");
    let mut out = vec![f(r.bbox.x0), f(r.bbox.y0), f(r.bbox.x1), f(r.bbox.y1)];
    out.extend(r.landmarks.iter().map(|p| f(p[0])));
    out.extend(r.landmarks.iter().map(|p| f(p[1])));
    for iris in [&r.iris_right, &r.iris_left] {
        match iris.as_ref().and_then(|i| i.first()) {
            Some(c) => out.extend([f(c[0]), f(c[1])]),
            None => out.extend([String::new(), String::new()]),
        }
    }
    out
}

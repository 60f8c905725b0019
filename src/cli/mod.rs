//! The command line: argument definitions here, handlers in `commands`.
//! Handlers only parse, call library functions and print.

mod actor_cmd;
mod character_cmd;
mod commands;
mod eval_blink_cmd;
mod eval_cmd;
mod export_cmd;
mod l2w_cmd;
mod models_cmd;
mod progress;
mod retarget_cmd;
mod show;
mod synth_cmd;
mod table;
mod train_cmd;

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// Exit code when some items of a batch failed and the rest went through.
pub const EXIT_PARTIAL: i32 = 2;

#[derive(Parser, Debug)]
#[command(
    name = "facereel",
    version,
    about = "Capture sessions, 30 fps frame labels and checks for facial-expression retargeting data sets"
)]
pub struct Cli {
    /// The catalog (a SQLite file).
    #[arg(
        long,
        global = true,
        env = "FACEREEL_DB",
        default_value = "facereel.db"
    )]
    pub db: PathBuf,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Create a new catalog.
    Init {
        /// Label set to use (TOML); the built-in labels/default.toml if not given.
        #[arg(long)]
        labels: Option<PathBuf>,
        /// Takes each actor needs of each label.
        #[arg(long, default_value_t = 1)]
        min_takes: u32,
    },
    /// Bring the catalog's schema up to this facereel's version, after a backup beside it.
    Migrate,
    /// Write a consistent copy of the catalog to FILE (also while others use it).
    Backup {
        /// The copy to write; it must not exist yet.
        file: PathBuf,
    },
    /// The catalog's label set: show it, or replace it with another (with an audit row).
    Labels {
        #[command(subcommand)]
        cmd: LabelsCmd,
    },
    /// Register or list actors.
    Actor {
        #[command(subcommand)]
        cmd: ActorCmd,
    },
    /// Register or list capture sessions.
    Session {
        #[command(subcommand)]
        cmd: SessionCmd,
    },
    /// Show what FFmpeg reads from a video file.
    Probe {
        file: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Import video files or folders as labelled clips.
    Import(ImportArgs),
    /// Decode pending clips to 30 fps frame rows.
    Decode {
        /// Clip ids (default: every pending clip).
        clips: Vec<i64>,
        /// Also retry clips whose decode failed.
        #[arg(long)]
        retry_failed: bool,
        /// Decode the given clips again even if decoded.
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
    },
    /// Run the face stage again on decoded clips (after a model change).
    Faces {
        /// Clip ids (default: every decoded clip).
        clips: Vec<i64>,
        #[arg(long)]
        workers: Option<usize>,
        #[command(flatten)]
        stage: StageArgs,
        #[arg(long)]
        json: bool,
    },
    /// Run the face stage on still images (PNG, JPEG, PPM) and print what it finds.
    Face {
        images: Vec<PathBuf>,
        #[command(flatten)]
        stage: StageArgs,
        #[arg(long)]
        json: bool,
    },
    /// Per-frame blendshape weights (blink, gaze, Reasonable-Array, EMA, head
    /// pose) of decoded clips or of any video file, as JSON lines, CSV or a
    /// Live Link Face take.
    Retarget {
        /// Clip ids, or video files (run through the face stage at 30 fps).
        #[arg(required = true)]
        targets: Vec<String>,
        /// jsonl, csv or livelink (Live Link Face's CSV take layout).
        #[arg(long, value_enum, default_value_t = retarget_cmd::Format::Jsonl)]
        format: retarget_cmd::Format,
        /// Write to this file instead of standard output (with a progress bar).
        #[arg(long)]
        out: Option<PathBuf>,
        /// EMA smoothing factor in (0, 1]; 1 = none.
        #[arg(long, default_value_t = 0.5)]
        ema: f32,
        /// Eye calibration (the lids' K-means, the gaze's primary position and
        /// range): clip (start over for each target), actor (clips of one
        /// actor, in the order given, share it) or off (the priors only).
        #[arg(long, value_enum, default_value_t = retarget_cmd::CalibrationScope::Clip)]
        calibration: retarget_cmd::CalibrationScope,
        /// Add the face box, the 68 points and the iris centres per frame, in image pixels.
        #[arg(long)]
        landmarks: bool,
        /// Face-stage worker threads for video files (default: one per core).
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
        /// network (the --l2w-model) or fit: the per-frame least-squares fit
        /// of the character's targets, which needs no model.
        #[arg(long, default_value = "network", value_parser = ["network", "fit"])]
        solver: String,
        /// What the expression is relative to: the actor's neutral (from the
        /// catalog; a video file learns one online), online (from the clip's
        /// first seconds) or off.
        #[arg(long, default_value = "actor", value_parser = ["actor", "online", "off"])]
        neutral: String,
        /// The closing per-target summary (closed frames, blinks, downward
        /// looks, model/geometry disagreement) as JSON: on standard output
        /// with --out, else on standard error.
        #[arg(long)]
        json: bool,
    },
    /// Show a frame in the terminal with its face drawn on it, and its aligned crops.
    Show {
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
    },
    /// List clips.
    Clips {
        #[arg(long)]
        actor: Option<String>,
        #[arg(long)]
        session: Option<String>,
        #[arg(long)]
        label: Option<String>,
        /// pending, decoded or failed.
        #[arg(long)]
        status: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// List the 30 fps frames of a clip.
    Frames {
        clip: i64,
        #[arg(long, default_value_t = 0)]
        from: u32,
        #[arg(long, default_value_t = 100)]
        limit: u32,
        #[arg(long)]
        json: bool,
    },
    /// Set a clip's label (and side, for sided labels such as wink).
    Label {
        clip: i64,
        label: String,
        #[arg(long)]
        side: Option<String>,
    },
    /// Keep only the frames from --in to --out (inclusive) of a clip.
    Trim {
        clip: i64,
        #[arg(long = "in")]
        trim_in: Option<u32>,
        #[arg(long = "out")]
        trim_out: Option<u32>,
        /// Remove the trim.
        #[arg(long, conflicts_with_all = ["trim_in", "trim_out"])]
        clear: bool,
    },
    /// Exclude a range of frames of a clip (inclusive), or remove an exclusion.
    Exclude {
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
    },
    /// Coverage of actors x labels against the plan, and decode progress.
    Status {
        #[arg(long)]
        session: Option<String>,
        /// Takes needed per actor and label (default: the session's or catalog's plan).
        #[arg(long)]
        min_takes: Option<u32>,
        #[arg(long)]
        json: bool,
    },
    /// Set the catalog's plan: takes each actor needs of each label.
    Plan {
        #[arg(long)]
        min_takes: u32,
    },
    /// Show the audit trail of changes.
    Audit {
        #[arg(long)]
        clip: Option<i64>,
        #[arg(long, default_value_t = 50)]
        limit: u32,
        #[arg(long)]
        json: bool,
    },
    /// Find moved files by content in the given folders and update their paths.
    Relink {
        folders: Vec<PathBuf>,
        /// Follow symbolic links to folders (each folder is still visited once).
        #[arg(long)]
        follow_links: bool,
        #[arg(long)]
        json: bool,
    },
    /// Open the terminal UI: coverage, clips and labels, the player with the weights as bars.
    Tui {
        /// How frames are drawn: auto (kitty or sixel where the terminal has
        /// them, else half blocks) or halfblocks (any terminal, any SSH).
        #[arg(long, env = "FACEREEL_IMAGES", value_enum, default_value_t = crate::tui::ImageMode::Auto)]
        images: crate::tui::ImageMode,
        /// The player's blink weights from this blink model (as `retarget --blink-model`).
        #[arg(long)]
        blink_model: Option<PathBuf>,
        /// Puff and sneer from this puff/sneer model.
        #[arg(long)]
        special_model: Option<PathBuf>,
        /// The other targets from this landmarks-to-weights model.
        #[arg(long)]
        l2w_model: Option<PathBuf>,
        /// The character the player poses with each frame's weights (default: models/character-default.json).
        #[arg(long)]
        character: Option<PathBuf>,
        /// The player's expression weights from the network (the --l2w-model)
        /// or from the per-frame fit, which needs no model.
        #[arg(long, default_value = "network", value_parser = ["network", "fit"])]
        solver: String,
        /// What the expression weights are measured from: the actor's neutral
        /// (stored with `facereel actor neutral`, else estimated), online
        /// (learnt along the clip) or off.
        #[arg(long, default_value = "actor", value_parser = ["actor", "online", "off"])]
        neutral: String,
    },
    /// Export the labelled data set: eye and face crops as PNG, split by actor, with a manifest.
    Export(export_cmd::ExportArgs),
    /// Train the blink (eye crops) or puff/sneer (face crops) classifier and export it to ONNX.
    Train(train_cmd::TrainArgs),
    /// Evaluate a classifier model through ONNX Runtime on a split or a clip; stored in the catalog.
    Eval(eval_cmd::EvalArgs),
    /// List or show trained models, their metadata and evaluations.
    Models {
        #[command(subcommand)]
        cmd: models_cmd::ModelsCmd,
    },
    /// Character files (landmark-space blendshape rigs): show, validate, import from glTF.
    Character {
        #[command(subcommand)]
        cmd: character_cmd::CharacterCmd,
    },
    /// Write a synthetic data set of a character's aligned landmarks and weights.
    Synth(synth_cmd::SynthArgs),
    /// Score an l2w model on real footage by landmark similarity, per clip and per label; stored in the catalog.
    EvalRetarget(l2w_cmd::EvalRetargetArgs),
    /// Score the blink weights (geometric, a blink model, fused) against an
    /// annotated video: Eyeblink8 .tag or start,end CSV; stored as an eval run.
    EvalBlink(eval_blink_cmd::EvalBlinkArgs),
    /// The ablation of the l2w network (No-, Conv-, Full-Grouping): train each, compare on synthetic and real data.
    L2wAblation(l2w_cmd::AblationArgs),
}

/// Face-stage settings shared by decode, faces and face.
#[derive(Args, Debug, Clone)]
pub struct StageArgs {
    /// Which face a frame keeps when there are several: confident (highest score) or largest.
    #[arg(long, default_value = "confident", value_parser = ["confident", "largest"])]
    pub pick: String,
    /// Use the far-face detector (BlazeFace back model over tiles), for faces small in the frame.
    #[arg(long)]
    pub far: bool,
    /// Skip the iris model (over half of the stage's time); records are flagged NO_IRIS.
    #[arg(long)]
    pub no_iris: bool,
    /// How each frame's face is found: `every-frame` runs the detector on
    /// every frame; `track` detects every 10th frame and when tracking may
    /// be lost, following the landmarks in between (faster; see
    /// docs/pipeline.md for what it changes).
    #[arg(long, value_enum, default_value_t = DetectArg::EveryFrame)]
    pub detect: DetectArg,
    /// Which iris model: `float`, or `int8`, its quantisation (faster; see
    /// docs/pipeline.md for how far its points are from the float model's).
    #[arg(long, value_enum, default_value_t = IrisArg::Float)]
    pub iris: IrisArg,
}

/// `--iris`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum IrisArg {
    Float,
    Int8,
}

/// `--detect`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DetectArg {
    Track,
    EveryFrame,
}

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

#[derive(Subcommand, Debug)]
pub enum ActorCmd {
    Add {
        name: String,
        #[arg(long, default_value = "")]
        notes: String,
    },
    List {
        #[arg(long)]
        json: bool,
    },
    /// Show or set the actor's neutral face, the rest their expressions are
    /// measured from (default: an estimate over their takes).
    Neutral {
        actor: String,
        /// A take recorded at rest: the median of its usable faces (or, with
        /// --frame, that one frame).
        #[arg(long)]
        clip: Option<i64>,
        /// One frame of --clip.
        #[arg(long, requires = "clip")]
        frame: Option<u32>,
        /// Store the estimate over the actor's takes as it is now, so new
        /// takes do not move it.
        #[arg(long, conflicts_with_all = ["clip", "clear"])]
        estimate: bool,
        /// Forget the stored neutral; the estimate is used again.
        #[arg(long, conflicts_with = "clip")]
        clear: bool,
        #[arg(long)]
        json: bool,
    },
}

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

#[derive(Args, Debug)]
pub struct ImportArgs {
    /// Files or folders (folders are searched for video files).
    pub paths: Vec<PathBuf>,
    #[arg(long)]
    pub actor: Option<String>,
    #[arg(long)]
    pub session: Option<String>,
    #[arg(long)]
    pub label: Option<String>,
    /// left or right, for sided labels (wink): the actor's own side.
    #[arg(long)]
    pub side: Option<String>,
    #[arg(long)]
    pub take: Option<String>,
    /// Start of the clip in the file, seconds or m:s.
    #[arg(long)]
    pub from: Option<String>,
    /// End of the clip in the file (exclusive), seconds or m:s.
    #[arg(long)]
    pub to: Option<String>,
    /// File-name template, e.g. '{actor}_{label}_{take}'.
    #[arg(long)]
    pub pattern: Option<String>,
    /// CSV plan with columns path,actor,session,label,side,take,from,to.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// Accept still pictures and one-picture files as (one-frame) takes.
    #[arg(long)]
    pub allow_stills: bool,
    /// Follow symbolic links to folders when searching folders (each folder is still visited once).
    #[arg(long)]
    pub follow_links: bool,
    #[arg(long)]
    pub json: bool,
}

/// Exit code of a command stopped by Ctrl-C (128 + SIGINT, as shells report it).
pub const EXIT_INTERRUPTED: i32 = 130;

/// Run the CLI; returns the process exit code.
pub fn run(cli: Cli) -> i32 {
    // Ctrl-C stops long work between steps; the TUI reads it as a key.
    if !matches!(cli.command, Command::Tui { .. }) {
        crate::interrupt::install();
    }
    let db = cli.db.clone();
    match commands::dispatch(cli) {
        Ok(code) => code,
        Err(e) => {
            if crate::interrupt::is_interrupted(&e) {
                eprintln!("{}", crate::text::terminal_safe(&format!("{e:#}")));
                return EXIT_INTERRUPTED;
            }
            let e = crate::catalog::in_words(e, &db);
            // One line, whatever a file name or a stored text holds.
            eprintln!(
                "error: {}",
                crate::text::terminal_safe(&crate::catalog::error_text(&e))
            );
            1
        }
    }
}

/// A closed standard output (`facereel ... | head`) ends the program quietly
/// with status 0, as `head`'s other inputs do; any other panic is reported as usual.
pub fn quiet_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.contains("failed printing to std") && msg.contains("Broken pipe") {
            std::process::exit(0);
        }
        default(info);
    }));
}

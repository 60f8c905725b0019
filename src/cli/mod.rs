//! The command line, arranged by command group: each `*_cmd` module holds
//! a group's arguments (clap `Args` or `Subcommand`) and its handlers, which
//! parse, call the library and print through `table` and `progress`.
//! [`Command`] lists the commands and `dispatch` routes each to its handler.

mod actor_cmd;
mod catalog_cmd;
mod character_cmd;
mod clip_cmd;
mod eval_blink_cmd;
mod eval_cmd;
mod export_cmd;
mod ingest_cmd;
mod l2w_cmd;
mod models_cmd;
mod progress;
mod retarget_cmd;
mod show;
mod stage;
mod synth_cmd;
mod table;
mod train_cmd;
mod tui_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};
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
    Init(catalog_cmd::InitArgs),
    /// Bring the catalog's schema up to this facereel's version, after a backup beside it.
    Migrate,
    /// Write a consistent copy of the catalog to FILE (also while others use it).
    Backup(catalog_cmd::BackupArgs),
    /// The catalog's label set: show it, or replace it with another (with an audit row).
    Labels {
        #[command(subcommand)]
        cmd: catalog_cmd::LabelsCmd,
    },
    /// Register or list actors.
    Actor {
        #[command(subcommand)]
        cmd: actor_cmd::ActorCmd,
    },
    /// Register or list capture sessions.
    Session {
        #[command(subcommand)]
        cmd: catalog_cmd::SessionCmd,
    },
    /// Show what FFmpeg reads from a video file.
    Probe(ingest_cmd::ProbeArgs),
    /// Import video files or folders as labelled clips.
    Import(ingest_cmd::ImportArgs),
    /// Decode pending clips to 30 fps frame rows.
    Decode(ingest_cmd::DecodeArgs),
    /// Run the face stage again on decoded clips (after a model change).
    Faces(ingest_cmd::FacesArgs),
    /// Run the face stage on still images (PNG, JPEG, PPM) and print what it finds.
    Face(ingest_cmd::FaceArgs),
    /// Per-frame blendshape weights (blink, gaze, Reasonable-Array, EMA, head
    /// pose) of decoded clips or of any video file, as JSON lines, CSV or a
    /// Live Link Face take.
    Retarget(retarget_cmd::RetargetArgs),
    /// Show a frame in the terminal with its face drawn on it, and its aligned crops.
    Show(show::ShowArgs),
    /// List clips.
    Clips(clip_cmd::ClipsArgs),
    /// List the 30 fps frames of a clip.
    Frames(clip_cmd::FramesArgs),
    /// Set a clip's label (and side, for sided labels such as wink).
    Label(clip_cmd::LabelArgs),
    /// Keep only the frames from --in to --out (inclusive) of a clip.
    Trim(clip_cmd::TrimArgs),
    /// Exclude a range of frames of a clip (inclusive), or remove an exclusion.
    Exclude(clip_cmd::ExcludeArgs),
    /// Coverage of actors x labels against the plan, and decode progress.
    Status(catalog_cmd::StatusArgs),
    /// Set the catalog's plan: takes each actor needs of each label.
    Plan(catalog_cmd::PlanArgs),
    /// Show the audit trail of changes.
    Audit(catalog_cmd::AuditArgs),
    /// Find moved files by content in the given folders and update their paths.
    Relink(ingest_cmd::RelinkArgs),
    /// Open the terminal UI: coverage, clips and labels, the player with the weights as bars.
    Tui(tui_cmd::TuiArgs),
    /// Export the labelled data set: eye and face crops as PNG, split by actor, with a manifest.
    Export(export_cmd::ExportArgs),
    /// Train the blink (eye crops) or puff/sneer (face crops) classifier, or
    /// the landmarks-to-weights network, and export it to ONNX.
    Train {
        #[command(subcommand)]
        cmd: train_cmd::TrainCmd,
    },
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

/// Route a parsed command line to its handler; the exit code on success.
fn dispatch(cli: Cli) -> Result<i32> {
    let db = &cli.db;
    match cli.command {
        Command::Init(a) => catalog_cmd::init(db, a),
        Command::Migrate => catalog_cmd::migrate(db),
        Command::Backup(a) => catalog_cmd::backup(db, a),
        Command::Labels { cmd } => catalog_cmd::labels(db, cmd),
        Command::Session { cmd } => catalog_cmd::session(db, cmd),
        Command::Status(a) => catalog_cmd::status(db, a),
        Command::Plan(a) => catalog_cmd::plan(db, a),
        Command::Audit(a) => catalog_cmd::audit(db, a),
        Command::Actor { cmd } => actor_cmd::run(db, cmd),
        Command::Probe(a) => ingest_cmd::probe(a),
        Command::Import(a) => ingest_cmd::import_files(db, a),
        Command::Decode(a) => ingest_cmd::decode(db, a),
        Command::Faces(a) => ingest_cmd::faces(db, a),
        Command::Face(a) => ingest_cmd::face_images(a),
        Command::Relink(a) => ingest_cmd::relink(db, a),
        Command::Clips(a) => clip_cmd::clips(db, a),
        Command::Frames(a) => clip_cmd::frames(db, a),
        Command::Label(a) => clip_cmd::label(db, a),
        Command::Trim(a) => clip_cmd::trim(db, a),
        Command::Exclude(a) => clip_cmd::exclude(db, a),
        Command::Retarget(a) => retarget_cmd::run(db, a),
        Command::Show(a) => show::run(db, a),
        Command::Tui(a) => tui_cmd::run(db, a),
        Command::Export(a) => export_cmd::run(db, a),
        Command::Train { cmd } => train_cmd::run(db, cmd),
        Command::Eval(a) => eval_cmd::run(db, a),
        Command::EvalBlink(a) => eval_blink_cmd::run(db, a),
        Command::Models { cmd } => models_cmd::run(db, cmd),
        Command::Character { cmd } => character_cmd::run(cmd),
        Command::Synth(a) => synth_cmd::run(db, a),
        Command::EvalRetarget(a) => l2w_cmd::eval_retarget(db, a),
        Command::L2wAblation(a) => l2w_cmd::ablation(db, a),
    }
}

/// Exit code of a command stopped by Ctrl-C (128 + SIGINT, as shells report it).
pub const EXIT_INTERRUPTED: i32 = 130;

/// The command line of this process; on a usage error (an unknown flag, a
/// value outside a flag's set) clap's message, and the process ends.
pub fn parse_or_exit() -> Cli {
    match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            let _ = e.print();
            std::process::exit(usage_exit_code(&e));
        }
    }
}

/// The exit code of a command line clap did not accept: 0 for `--help` and
/// `--version`, else 1, "the command failed". (clap's own 2 would read as
/// [`EXIT_PARTIAL`], a batch that partly went through.)
pub fn usage_exit_code(e: &clap::Error) -> i32 {
    if e.use_stderr() {
        1
    } else {
        0
    }
}

/// Run the CLI; returns the process exit code.
pub fn run(cli: Cli) -> i32 {
    // Ctrl-C stops long work between steps; the TUI reads it as a key.
    if !matches!(cli.command, Command::Tui(_)) {
        crate::interrupt::install();
    }
    let db = cli.db.clone();
    match dispatch(cli) {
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

#[cfg(test)]
mod tests {
    use super::*;

    fn code(args: &[&str]) -> i32 {
        match Cli::try_parse_from(args) {
            Ok(_) => -1,
            Err(e) => usage_exit_code(&e),
        }
    }

    #[test]
    fn a_usage_error_exits_1_and_help_exits_0() {
        assert_eq!(
            code(&["facereel", "export", "--out", "x", "--kind", "eyes"]),
            1
        );
        assert_eq!(code(&["facereel", "clips", "--no-such-flag"]), 1);
        assert_eq!(code(&["facereel", "train", "l2w"]), 1, "--data is required");
        assert_eq!(code(&["facereel", "--help"]), 0);
        assert_eq!(code(&["facereel", "--version"]), 0);
        assert_eq!(
            code(&["facereel", "export", "--out", "x", "--kind", "special"]),
            -1
        );
    }

    #[test]
    fn the_old_spellings_still_parse() {
        for args in [
            &[
                "facereel",
                "train",
                "blink",
                "--epochs",
                "2",
                "--split-by",
                "session",
            ][..],
            &[
                "facereel",
                "train",
                "special",
                "--from-export",
                "d",
                "--width",
                "8",
            ],
            &[
                "facereel",
                "train",
                "l2w",
                "--data",
                "d",
                "--variant",
                "conv",
            ],
            &["facereel", "import", "a.mp4", "--side", "L"],
            &["facereel", "label", "3", "wink", "--side", "right"],
            &[
                "facereel",
                "decode",
                "--detect",
                "every-frame",
                "--iris",
                "int8",
                "--pick",
                "largest",
            ],
            &[
                "facereel",
                "retarget",
                "1",
                "--solver",
                "fit",
                "--neutral",
                "online",
                "--format",
                "livelink",
            ],
            &[
                "facereel",
                "eval",
                "--model",
                "m.onnx",
                "--split",
                "validation",
                "--kind",
                "blink",
            ],
            &[
                "facereel",
                "synth",
                "--out",
                "d",
                "--pose",
                "default",
                "--identities",
                "off",
                "--expressions",
                "paper",
            ],
            &[
                "facereel",
                "eval-blink",
                "v.mp4",
                "--truth",
                "t.csv",
                "--calibration",
                "off",
            ],
            &["facereel", "clips", "--status", "failed"],
        ] {
            assert!(Cli::try_parse_from(args).is_ok(), "{args:?}");
        }
    }
}

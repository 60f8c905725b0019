//! `facereel tui`: the flags of the terminal UI.

use anyhow::Result;
use clap::Args;
use std::path::{Path, PathBuf};

use crate::l2w::solver::{Neutral, Solver};
use crate::tui::{ImageMode, TrackModels};

/// `facereel tui`.
#[derive(Args, Debug)]
pub struct TuiArgs {
    /// How frames are drawn: auto (kitty or sixel where the terminal has
    /// them, else half blocks) or halfblocks (any terminal, any SSH).
    #[arg(long, env = "FACEREEL_IMAGES", value_enum, default_value_t = ImageMode::Auto)]
    images: ImageMode,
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
    #[arg(long, value_enum, default_value_t = Solver::Network)]
    solver: Solver,
    /// What the expression weights are measured from: the actor's neutral
    /// (stored with `facereel actor neutral`, else estimated), online
    /// (learnt along the clip) or off.
    #[arg(long, value_enum, default_value_t = Neutral::Actor)]
    neutral: Neutral,
}

/// Open the terminal UI on the catalog.
pub fn run(db: &Path, a: TuiArgs) -> Result<i32> {
    let models = TrackModels {
        blink: a.blink_model,
        special: a.special_model,
        l2w: a.l2w_model,
        solver: a.solver,
        neutral: a.neutral,
    };
    crate::tui::run(db, a.images, models, a.character.as_deref())
}

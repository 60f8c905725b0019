//! `facereel export`: parse the options, plan, write with a progress bar, report.

use anyhow::Result;
use clap::Args;
use std::path::{Path, PathBuf};

use super::progress::Progress;
use crate::catalog::Catalog;
use crate::dataset::{self, Kind, Options, SplitBy, SPLITS};

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The folder to create (refused if it exists and is not empty, unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Which crops: blink (16x40 eye crops), special (128x128 face crops) or all.
    #[arg(long, value_enum, default_value_t = Kind::All)]
    pub kind: Kind,
    /// Keep whole actors (or sessions) in one split.
    #[arg(long, value_enum, default_value_t = SplitBy::Actor)]
    pub split_by: SplitBy,
    /// train,validation,test shares of the actors (or sessions); 0 leaves a split out.
    #[arg(long, default_value = "0.7,0.15,0.15")]
    pub ratios: String,
    /// Seed of the split assignment; the same seed keeps everyone where they were.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also export frames outside the trim or in excluded ranges (never frames without a face).
    #[arg(long)]
    pub include_excluded: bool,
    /// Replace a non-empty --out, once the new export is complete.
    #[arg(long)]
    pub force: bool,
    #[arg(long)]
    pub json: bool,
}

pub fn run(db: &Path, a: ExportArgs) -> Result<i32> {
    let options = Options {
        kind: a.kind,
        split_by: a.split_by,
        ratios: dataset::parse_ratios(&a.ratios)?,
        seed: a.seed,
        include_excluded: a.include_excluded,
    };
    let cat = Catalog::open_read(db)?;
    let plan = dataset::plan(&cat, &options)?;
    for w in &plan.warnings {
        eprintln!("warning: {w}");
    }
    let total = plan.total_files();
    eprintln!(
        "exporting {total} crops from {} clips to {}",
        plan.clips.len(),
        a.out.display()
    );
    let progress = Progress::new(total, "files");
    progress.set_message("export".to_string());
    let mut last = 0u64;
    let outcome = dataset::write(&cat, &plan, &a.out, a.force, &mut |n| {
        progress.inc(n.saturating_sub(last));
        last = n;
    });
    progress.finish();
    let outcome = outcome?;
    if a.json {
        super::table::print_json(&outcome)?;
        return Ok(0);
    }
    for (kind, per) in &outcome.samples {
        let parts: Vec<String> = SPLITS
            .iter()
            .map(|s| format!("{s} {}", per.get(*s).copied().unwrap_or(0)))
            .collect();
        println!("{kind}: {}", parts.join(", "));
    }
    for s in SPLITS {
        let groups: Vec<&str> = outcome
            .groups
            .iter()
            .filter(|(_, v)| v.as_str() == s)
            .map(|(g, _)| g.as_str())
            .collect();
        println!("{s}: {}", groups.join(" "));
    }
    for (why, n) in &outcome.skipped {
        println!("skipped {n} frames: {why}");
    }
    println!(
        "wrote {} files to {} (manifest dataset.json)",
        outcome.files,
        outcome.out.display()
    );
    Ok(0)
}

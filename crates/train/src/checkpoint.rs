//! A training run's checkpoint folder, the same for the classifier trainer
//! (`train::fit`) and the landmarks-to-weights trainer (`train::l2w`).
//!
//! After every epoch the network and the optimiser are written as
//! `epoch-NNNN.model.bpk` / `epoch-NNNN.optim.bpk`, then `state.json`, which
//! is the commit point: until it is renamed into place a resume reads the
//! epoch before. Each trainer's state holds its own settings and data hash,
//! with this module's [`Progress`] flattened into it.

use anyhow::{anyhow, bail, Context, Result};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Bytes;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::Path;

use facereel_core::atomic;

/// One finished epoch.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EpochReport {
    /// 1-based.
    pub epoch: usize,
    /// The learning rate it ran at.
    pub lr: f64,
    /// Mean training loss.
    pub train_loss: f64,
    /// Training items (eye crops for blink, face crops for special) per second.
    pub samples_per_s: f64,
    /// Wall time of the epoch.
    pub seconds: f64,
    /// Mean validation loss, with a validation split.
    pub val_loss: Option<f64>,
    /// Mean of the outputs' MAE over the validation frames.
    pub val_mae: Option<f64>,
    /// Mean of the outputs' accuracy at 0.5 over the validation frames.
    pub val_accuracy: Option<f64>,
}

/// Write a network's weights to `path` (atomically).
pub fn save_module<M: Module>(net: &M, path: &Path) -> Result<()> {
    let bytes = net
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| anyhow!("cannot serialise the network: {e:?}"))?;
    facereel_core::atomic::write(path, &bytes)
}

/// The weights stored at `path` by [`save_module`], to load into a network of their shape.
pub fn read_record(path: &Path) -> Result<burn::store::ModuleRecord> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    burn::store::ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| anyhow!("{} is not a network checkpoint: {e:?}", path.display()))
}

/// Where a run stands: what the last finished epoch wrote, the best epoch
/// so far and the early-stopping count.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Progress {
    /// Epochs finished.
    pub epochs_done: usize,
    /// The last epoch's weights, in the checkpoint folder.
    pub model_file: String,
    /// The optimizer's state after it.
    pub optim_file: String,
    /// The best epoch's weights.
    pub best_file: Option<String>,
    /// The best epoch (1-based), by validation loss.
    pub best_epoch: Option<usize>,
    /// Its validation loss.
    pub best_loss: Option<f64>,
    /// Epochs since the best one (for early stopping).
    pub bad_epochs: usize,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
    /// Every finished epoch.
    pub history: Vec<EpochReport>,
}

impl Progress {
    /// The file of the network to export: the best epoch's, else the last.
    pub(crate) fn best_model(&self) -> &str {
        self.best_file.as_deref().unwrap_or(&self.model_file)
    }
}

/// A trainer's `state.json`.
pub(crate) trait RunState: Serialize + DeserializeOwned {
    /// Where the run stands.
    fn progress(&self) -> &Progress;
    /// The same, to update.
    fn progress_mut(&mut self) -> &mut Progress;
}

/// A checkpoint folder's state, if it has one.
pub(crate) fn read_state<S: DeserializeOwned>(dir: &Path) -> Result<Option<S>> {
    let p = dir.join("state.json");
    match std::fs::read(&p) {
        Ok(b) => Ok(Some(serde_json::from_slice(&b).with_context(|| {
            format!(
                "{} is damaged: remove the folder to start over",
                p.display()
            )
        })?)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(anyhow!("cannot read {}: {e}", p.display())),
    }
}

/// The state a run continues from: with `resume`, the folder's (refused by
/// `other_run` when it comes from other settings or data, with the reason);
/// without, none, and a folder that already holds one is refused rather
/// than overwritten. The folder is created.
pub fn open<S: RunState>(
    dir: &Path,
    resume: bool,
    other_run: impl Fn(&S) -> Option<String>,
) -> Result<Option<S>> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    match read_state::<S>(dir)? {
        Some(s) if resume => match other_run(&s) {
            Some(why) => bail!(
                "the checkpoint in {} is of another run ({why}): resume with the same settings, or pass --restart",
                dir.display()
            ),
            None => Ok(Some(s)),
        },
        Some(_) => bail!(
            "{} already holds a training checkpoint: pass --resume to continue it, or --restart to start over",
            dir.display()
        ),
        None => Ok(None),
    }
}

/// The optimiser state of the last finished epoch, loaded into `optim`.
pub(crate) fn load_optimizer(
    optim: ModuleOptimizer,
    dir: &Path,
    p: &Progress,
) -> Result<ModuleOptimizer> {
    let bytes = std::fs::read(dir.join(&p.optim_file))
        .with_context(|| format!("cannot read {}", p.optim_file))?;
    optim
        .from_bytes(Bytes::from_bytes_vec(bytes))
        .map_err(|e| anyhow!("{} is damaged: {e:?}", p.optim_file))
}

/// Write a finished epoch and commit it: the network and the optimiser,
/// then the state with the epoch's report, the best epoch (lowest
/// validation loss; without a validation split, training loss) and early stopping after `patience` epochs without a better one (0:
/// never); last, files the state no longer names are removed.
pub(crate) fn commit_epoch<S: RunState, M: Module>(
    dir: &Path,
    state: &mut S,
    net: &M,
    optim: &ModuleOptimizer,
    report: EpochReport,
    patience: usize,
) -> Result<()> {
    let score = report.val_loss.unwrap_or(report.train_loss);
    let tag = format!("epoch-{:04}", report.epoch);
    let model_file = format!("{tag}.model.bpk");
    let optim_file = format!("{tag}.optim.bpk");
    save_module(net, &dir.join(&model_file))?;
    let bytes = optim
        .into_bytes()
        .map_err(|e| anyhow!("cannot serialise the optimiser state: {e:?}"))?;
    atomic::write(&dir.join(&optim_file), &bytes)?;
    let p = state.progress_mut();
    if p.best_loss.is_none_or(|b| score < b) {
        p.best_loss = Some(score);
        p.best_epoch = Some(report.epoch);
        p.best_file = Some(model_file.clone());
        p.bad_epochs = 0;
    } else {
        p.bad_epochs += 1;
    }
    p.model_file = model_file;
    p.optim_file = optim_file;
    p.epochs_done = report.epoch;
    p.stopped_early = patience > 0 && p.bad_epochs >= patience;
    p.history.push(report);
    atomic::write(&dir.join("state.json"), &serde_json::to_vec_pretty(state)?)?;
    prune(dir, state.progress());
    Ok(())
}

/// Remove checkpoint files the state no longer names, and temporary files
/// of writes a kill cut short.
fn prune(dir: &Path, p: &Progress) {
    let keep: Vec<&str> = [
        Some(p.model_file.as_str()),
        Some(p.optim_file.as_str()),
        p.best_file.as_deref(),
    ]
    .into_iter()
    .flatten()
    .collect();
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let stale = name.ends_with(".bpk") || name.contains(".tmp-");
            if stale && !keep.contains(&name.as_str()) {
                // Best effort: a stale file only costs space.
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

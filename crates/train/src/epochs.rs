//! The one epoch loop both trainers run: the classifiers' (`train::fit`)
//! and the landmarks-to-weights network's (`train::l2w`).
//!
//! A run either starts fresh or continues a checkpoint folder
//! (`train::checkpoint`); then every epoch shuffles the training items,
//! steps through them in batches at §4.2's halving learning rate,
//! validates, and commits the epoch to the folder, which also keeps the
//! best epoch and decides on early stopping. A trainer supplies only what
//! differs: its network, its batches and step, its validation, and what
//! makes a checkpoint its own ([`Trainer`]).
//!
//! Reproducible: the order of epoch `e` comes from a generator derived from
//! (seed, e, 1) and the trainer's per-epoch generator (the augmentation)
//! from (seed, e, 2), so a resumed run draws exactly what the uninterrupted
//! one would have.

use anyhow::{bail, Result};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use std::path::Path;
use std::time::Instant;

use crate::augment::Rng;
use crate::checkpoint::{self, EpochReport, RunState};

/// A test hook (`facereel_core::fault`): abort the process (as a kill
/// would, with no cleanup) after this many training batches in this process.
pub const ABORT_AFTER_ENV: &str = "FACEREEL_TRAIN_ABORT_AFTER_BATCHES";

/// The settings the loop itself reads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Schedule {
    /// Epochs at most.
    pub epochs: usize,
    /// Training items per batch.
    pub batch: usize,
    /// Learning rate of the first epoch.
    pub lr: f64,
    /// Halve it every this many epochs (0: never).
    pub lr_halve_every: usize,
    /// Seeds the order of each epoch (and the trainer's generator).
    pub seed: u64,
    /// Stop after this many epochs without a better validation loss (0: never).
    pub patience: usize,
}

impl Schedule {
    /// Refuse settings under which no epoch can run.
    pub fn check(&self) -> Result<()> {
        if self.batch == 0 || self.epochs == 0 {
            bail!("--batch and --epochs must be at least 1");
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            bail!("--lr must be a positive number");
        }
        Ok(())
    }
}

/// §4.2's schedule: `lr` halved every `halve_every` epochs (0: never); `epoch` is 0-based.
pub fn lr_at(lr: f64, halve_every: usize, epoch: usize) -> f64 {
    match epoch.checked_div(halve_every) {
        None => lr,
        Some(halvings) => lr * 0.5f64.powi(halvings as i32),
    }
}

/// What happens during a run, for progress bars.
pub enum Event<'a> {
    /// A checkpoint was found and the run goes on from it.
    Resumed {
        /// Epochs it already held.
        epochs_done: usize,
    },
    /// An epoch begins.
    EpochStart {
        /// Its number (1-based).
        epoch: usize,
        /// Its batches.
        batches: u64,
        /// Its training items.
        items: u64,
    },
    /// A batch is done.
    Batch {
        /// Batches done in this epoch.
        done: u64,
        /// The mean loss of the epoch's batches so far.
        loss: f64,
    },
    /// An epoch is done.
    EpochEnd(&'a EpochReport),
}

/// Validation figures after an epoch; all `None` without a validation split.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Validation {
    /// The training loss on the validation items: it picks the best epoch.
    pub loss: Option<f64>,
    /// Mean absolute error of the outputs.
    pub mae: Option<f64>,
    /// Accuracy at 0.5, where the outputs are on/off.
    pub accuracy: Option<f64>,
}

/// A trainer's part of the loop.
pub(crate) trait Trainer {
    /// The network being trained.
    type Net: Module + Clone;
    /// One training item (the loop shuffles and batches them).
    type Item: Clone;
    /// The checkpoint's `state.json`: the trainer's settings and data
    /// hashes with the loop's `checkpoint::Progress`.
    type State: RunState;

    /// The state of a run that starts fresh.
    fn fresh_state(&self) -> Self::State;
    /// Why a checkpoint's state belongs to another run (other settings or
    /// data), if it does; `--resume` then refuses it.
    fn other_run(&self, state: &Self::State) -> Option<String>;
    /// A resumed state with this run's settings (the number of epochs and
    /// the patience may have grown).
    fn resumed(&self, state: Self::State) -> Self::State;
    /// The network stored at `path`, on `device`.
    fn load(&self, path: &Path, device: &Device) -> Result<Self::Net>;
    /// One optimiser step on `batch`: the network after it and the batch's
    /// mean loss. `rng` is this epoch's generator, for augmentation.
    fn step(
        &mut self,
        net: Self::Net,
        optim: &mut ModuleOptimizer,
        batch: &[Self::Item],
        lr: f64,
        rng: &mut Rng,
    ) -> (Self::Net, f64);
    /// Validation of `net` after an epoch.
    fn validate(&self, net: &Self::Net) -> Validation;
}

/// How a run ended.
pub(crate) struct Finished<S> {
    /// The final state: the history, the best epoch and its file.
    pub state: S,
    /// Epochs a resumed checkpoint already held.
    pub resumed_from: Option<usize>,
}

/// Train `net` with `optim` on `items`, with checkpoints in `ckpt`. With
/// `resume` a checkpoint there is continued (refused when
/// [`Trainer::other_run`] says it is another run's); without, an existing
/// checkpoint is refused rather than overwritten.
#[allow(clippy::too_many_arguments)]
pub fn run<T: Trainer>(
    trainer: &mut T,
    items: &[T::Item],
    schedule: &Schedule,
    (mut net, mut optim): (T::Net, ModuleOptimizer),
    device: &Device,
    ckpt: &Path,
    resume: bool,
    on: &mut dyn FnMut(Event<'_>),
) -> Result<Finished<T::State>> {
    schedule.check()?;
    let resumed = checkpoint::open(ckpt, resume, |s: &T::State| trainer.other_run(s))?;
    let mut state = match resumed {
        Some(s) => {
            net = trainer.load(&ckpt.join(&s.progress().model_file), device)?;
            optim = checkpoint::load_optimizer(optim, ckpt, s.progress())?;
            on(Event::Resumed {
                epochs_done: s.progress().epochs_done,
            });
            trainer.resumed(s)
        }
        None => trainer.fresh_state(),
    };
    let done = state.progress().epochs_done;
    let resumed_from = (done > 0).then_some(done);
    let abort_after: Option<u64> =
        facereel_core::fault::setting(ABORT_AFTER_ENV).and_then(|v| v.parse().ok());
    let mut batches_here = 0u64;
    while state.progress().epochs_done < schedule.epochs && !state.progress().stopped_early {
        let epoch = state.progress().epochs_done;
        let lr = lr_at(schedule.lr, schedule.lr_halve_every, epoch);
        let mut order = items.to_vec();
        Rng::derive(schedule.seed, epoch as u64, 1).shuffle(&mut order);
        let mut rng = Rng::derive(schedule.seed, epoch as u64, 2);
        on(Event::EpochStart {
            epoch: epoch + 1,
            batches: order.len().div_ceil(schedule.batch) as u64,
            items: order.len() as u64,
        });
        let t0 = Instant::now();
        let (mut sum, mut count) = (0f64, 0u64);
        for (bi, batch) in order.chunks(schedule.batch).enumerate() {
            let (stepped, value) = trainer.step(net, &mut optim, batch, lr, &mut rng);
            net = stepped;
            if !value.is_finite() {
                bail!("the loss became {value} in epoch {}: lower --lr", epoch + 1);
            }
            sum += value * batch.len() as f64;
            count += batch.len() as u64;
            on(Event::Batch {
                done: bi as u64 + 1,
                loss: sum / count as f64,
            });
            batches_here += 1;
            if abort_after.is_some_and(|n| batches_here >= n) {
                std::process::abort();
            }
        }
        let seconds = t0.elapsed().as_secs_f64();
        let v = trainer.validate(&net);
        let report = EpochReport {
            epoch: epoch + 1,
            lr,
            train_loss: sum / count.max(1) as f64,
            samples_per_s: count as f64 / seconds.max(1e-9),
            seconds,
            val_loss: v.loss,
            val_mae: v.mae,
            val_accuracy: v.accuracy,
        };
        checkpoint::commit_epoch(
            ckpt,
            &mut state,
            &net,
            &optim,
            report.clone(),
            schedule.patience,
        )?;
        on(Event::EpochEnd(&report));
    }
    Ok(Finished {
        state,
        resumed_from,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_learning_rate_halves_on_schedule() {
        assert_eq!(lr_at(1.0, 0, 10), 1.0);
        assert_eq!(lr_at(1.0, 3, 2), 1.0);
        assert_eq!(lr_at(1.0, 3, 3), 0.5);
        assert_eq!(lr_at(1.0, 3, 7), 0.25);
    }

    #[test]
    fn a_schedule_that_cannot_run_is_refused() {
        let ok = Schedule {
            epochs: 1,
            batch: 1,
            lr: 1e-3,
            lr_halve_every: 0,
            seed: 0,
            patience: 0,
        };
        assert!(ok.check().is_ok());
        for bad in [
            Schedule { epochs: 0, ..ok },
            Schedule { batch: 0, ..ok },
            Schedule { lr: 0.0, ..ok },
            Schedule { lr: f64::NAN, ..ok },
            Schedule {
                lr: f64::INFINITY,
                ..ok
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }
}

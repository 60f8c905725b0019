//! The classifiers' trainer: ResNet-18 batches of eye or face crops with
//! Adam as §4.2 sets it, run through the shared epoch loop
//! (`train::epochs`: the halving learning rate, validation after every
//! epoch, the best epoch kept, early stopping, and a checkpoint after every
//! epoch so a killed run resumes where its last finished epoch left off).
//!
//! Reproducible: the initial weights come from the seeded device, and the
//! order and augmentation of every epoch from generators derived from
//! (seed, epoch), so a resumed run draws exactly what the uninterrupted one
//! would have.

use anyhow::{anyhow, bail, Result};
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::adam::FusedAdam;
use super::augment::{Draw, Rng};
pub use super::checkpoint::{read_record, save_module, EpochReport};
use super::checkpoint::{read_state, Progress, RunState};
use super::epochs::{self, Schedule, Trainer, Validation};
pub use super::epochs::{lr_at, Event, ABORT_AFTER_ENV};
use super::net::{BlinkPair, NetShape, ResNet18};
use facereel_dataset::kind::ModelKind;
use facereel_dataset::memory::{CropSet, FrameSample};
use facereel_eval::metrics::{self, FramePrediction};

/// Every setting of a run. Defaults are §4.2's.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainConfig {
    /// What it trains.
    pub kind: ModelKind,
    /// Channels of the first stage; 64 is ResNet-18.
    pub width: usize,
    /// Epochs at most.
    pub epochs: usize,
    /// Frames per batch.
    pub batch: usize,
    /// Learning rate at the start.
    pub lr: f64,
    /// The learning rate is halved every this many epochs (0: never).
    pub lr_halve_every: usize,
    /// Adam's first-moment decay.
    pub beta1: f32,
    /// Adam's second-moment decay.
    pub beta2: f32,
    /// Adam's epsilon.
    pub eps: f32,
    /// L2 weight decay.
    pub weight_decay: f32,
    /// Seeds the initial weights, the batch order and the augmentation.
    pub seed: u64,
    /// Stop after this many epochs without a better validation loss (0: never).
    pub patience: usize,
    /// Augment the training crops (`augment`).
    pub augment: bool,
}

impl TrainConfig {
    /// The paper's settings (§4.2) for `kind`.
    pub fn paper(kind: ModelKind) -> TrainConfig {
        TrainConfig {
            kind,
            width: 64,
            epochs: 30,
            batch: 16,
            lr: 5e-5,
            lr_halve_every: 3,
            beta1: 0.5,
            beta2: 0.999,
            eps: 1e-10,
            weight_decay: 1e-7,
            seed: 0,
            patience: 5,
            augment: true,
        }
    }

    /// The learning rate of epoch `epoch` (0-based).
    pub fn lr_at(&self, epoch: usize) -> f64 {
        lr_at(self.lr, self.lr_halve_every, epoch)
    }

    fn shape(&self) -> NetShape {
        match self.kind {
            ModelKind::Blink => NetShape {
                channels: 1,
                outputs: 1,
                width: self.width,
            },
            ModelKind::Special => NetShape {
                channels: 3,
                outputs: 2,
                width: self.width,
            },
        }
    }

    /// Settings a checkpoint must share with the run that resumes it (the
    /// number of epochs and the patience may grow).
    fn same_run(&self, other: &TrainConfig) -> bool {
        TrainConfig {
            epochs: 0,
            patience: 0,
            ..self.clone()
        } == TrainConfig {
            epochs: 0,
            patience: 0,
            ..other.clone()
        }
    }
}

/// What a checkpoint folder's `state.json` holds (`train::checkpoint`).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    config: TrainConfig,
    dataset_hash: String,
    #[serde(flatten)]
    progress: Progress,
}

impl RunState for State {
    fn progress(&self) -> &Progress {
        &self.progress
    }
    fn progress_mut(&mut self) -> &mut Progress {
        &mut self.progress
    }
}

/// The result of [`fit`]: the best network, ready for export.
pub struct Fitted {
    /// The settings it ran with.
    pub config: TrainConfig,
    /// The best epoch's network.
    pub net: ResNet18,
    /// That epoch (1-based).
    pub best_epoch: usize,
    /// Every epoch.
    pub history: Vec<EpochReport>,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
    /// The epochs a checkpoint already held, when resumed.
    pub resumed_from: Option<usize>,
    /// Training items (crops) per epoch.
    pub train_items: u64,
    /// Validation frames.
    pub val_frames: u64,
}

/// Training items: (sample index, eye channel) for blink, where each eye is
/// its own item; (sample index, 0) for special.
fn items(kind: ModelKind, samples: &[&FrameSample]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for (i, s) in samples.iter().enumerate() {
        match kind {
            ModelKind::Blink => {
                for eye in 0..2 {
                    if s.care[eye] {
                        out.push((i, eye));
                    }
                }
            }
            ModelKind::Special => out.push((i, 0)),
        }
    }
    out
}

struct Batch {
    x: Tensor<4>,
    target: Tensor<2>,
    care: Tensor<2>,
    active: Tensor<2>,
    n_care: f32,
    n_active: f32,
}

fn make_batch(
    kind: ModelKind,
    samples: &[&FrameSample],
    picked: &[(usize, usize)],
    rng: Option<&mut Rng>,
    device: &Device,
) -> Batch {
    let [c_all, h, w] = kind.input_chw();
    let (c, outs) = match kind {
        ModelKind::Blink => (1, 1),
        ModelKind::Special => (c_all, 2),
    };
    let plane = c * h * w;
    // The draws in the crops' order, as one generator gives them; then the
    // crops on all threads (crop by crop, the batch was made on one thread
    // while the other waited).
    let draws: Vec<Option<Draw>> = match rng {
        Some(r) => picked.iter().map(|_| Some(Draw::new(h, r))).collect(),
        None => vec![None; picked.len()],
    };
    let mut x = vec![0f32; picked.len() * plane];
    x.par_chunks_mut(plane.max(1))
        .zip(picked.par_iter().zip(&draws))
        .for_each(|(dst, (&(si, eye), draw))| {
            let src = &samples[si].pixels[eye * plane..(eye + 1) * plane];
            for (d, v) in dst.iter_mut().zip(src) {
                *d = *v as f32 / 255.0;
            }
            if let Some(draw) = draw {
                draw.apply(dst, c, h, w);
            }
        });
    let (mut t, mut m, mut a) = (Vec::new(), Vec::new(), Vec::new());
    for &(si, eye) in picked {
        let s = samples[si];
        let ks: Vec<usize> = match kind {
            ModelKind::Blink => vec![eye],
            ModelKind::Special => vec![0, 1],
        };
        for k in ks {
            let care = s.care[k];
            t.push(if care { s.targets[k] } else { 0.0 });
            m.push(f32::from(u8::from(care)));
            a.push(f32::from(u8::from(care && s.targets[k] != 0.0)));
        }
    }
    let n = picked.len();
    let n_care = m.iter().sum();
    let n_active = a.iter().sum();
    Batch {
        x: Tensor::from_data(TensorData::new(x, [n, c, h, w]), device),
        target: Tensor::from_data(TensorData::new(t, [n, outs]), device),
        care: Tensor::from_data(TensorData::new(m, [n, outs]), device),
        active: Tensor::from_data(TensorData::new(a, [n, outs]), device),
        n_care,
        n_active,
    }
}

/// §4.2's Adam (the betas, epsilon and weight decay are the run's settings),
/// fused into one pass per parameter (`train::adam`).
pub(crate) fn adam(beta1: f32, beta2: f32, eps: f32, weight_decay: f32) -> ModuleOptimizer {
    FusedAdam {
        beta1,
        beta2,
        eps,
        weight_decay,
    }
    .into_optimizer()
}

/// §4.2's loss: MSE over every cared-for output plus 0.1 x MSE over the
/// active (non-zero) targets. `care` and `active` are 0/1 masks of `pred`'s
/// shape holding `n_care` and `n_active` ones.
pub(crate) fn paper_loss(
    pred: Tensor<2>,
    target: Tensor<2>,
    care: Tensor<2>,
    active: Tensor<2>,
    n_care: f32,
    n_active: f32,
) -> Tensor<1> {
    let se = (pred - target).powi_scalar(2);
    let cared = (se.clone() * care).sum().div_scalar(n_care.max(1.0));
    if n_active > 0.0 {
        cared + (se * active).sum().div_scalar(n_active) * 0.1
    } else {
        cared
    }
}

fn loss(pred: Tensor<2>, b: &Batch) -> Tensor<1> {
    paper_loss(
        pred,
        b.target.clone(),
        b.care.clone(),
        b.active.clone(),
        b.n_care,
        b.n_active,
    )
}

/// One training step on batch `b`: the network after it and the batch's
/// loss (NaN if it could not be read).
///
/// The step runs on one of rayon's threads, not the caller's: its hundreds
/// of parallel regions then start on a running worker, where from the
/// caller's thread each hands its work to the pool and sleeps until it is
/// done (steps alternated in one process, 2 cores: eye crops 6% faster,
/// face crops 2%).
fn step(net: ResNet18, optim: &mut ModuleOptimizer, b: &Batch, lr: f64) -> (ResNet18, f64) {
    rayon::scope(|_| {
        let l = loss(net.forward(b.x.clone()), b);
        let value = l
            .clone()
            .into_data()
            .try_to_vec::<f32>()
            .ok()
            .and_then(|v| v.first().copied())
            .map_or(f64::NAN, f64::from);
        let grads = GradientsParams::from_grads(l.backward(), &net);
        (optim.step(lr, net, grads), value)
    })
}

/// The same loss on plain numbers, for validation frames.
pub(crate) fn loss_value(preds: &[FramePrediction]) -> Option<f64> {
    let (mut se, mut n, mut se_a, mut n_a) = (0.0f64, 0u64, 0.0f64, 0u64);
    for p in preds {
        for k in 0..2 {
            if !p.care[k] {
                continue;
            }
            let e = (f64::from(p.pred[k]) - f64::from(p.targets[k])).powi(2);
            se += e;
            n += 1;
            if p.targets[k] != 0.0 {
                se_a += e;
                n_a += 1;
            }
        }
    }
    (n > 0).then(|| {
        se / n as f64
            + if n_a > 0 {
                0.1 * se_a / n_a as f64
            } else {
                0.0
            }
    })
}

/// Predictions of `net` (in inference mode) for whole frames: `[n, 2]` per
/// the kind's outputs, as the exported model gives them.
pub fn predict_frames(
    net: &ResNet18,
    kind: ModelKind,
    samples: &[&FrameSample],
    batch: usize,
) -> Vec<FramePrediction> {
    let device = Device::flex();
    let [c, h, w] = kind.input_chw();
    let len = c * h * w;
    let pair = match kind {
        ModelKind::Blink => Some(BlinkPair { eye: net.clone() }),
        ModelKind::Special => None,
    };
    let mut out = Vec::with_capacity(samples.len());
    for chunk in samples.chunks(batch.max(1)) {
        let mut x = Vec::with_capacity(chunk.len() * len);
        for s in chunk {
            x.extend(s.pixels.iter().map(|&p| p as f32 / 255.0));
        }
        let x = Tensor::<4>::from_data(TensorData::new(x, [chunk.len(), c, h, w]), &device);
        let y = match &pair {
            Some(p) => p.forward(x),
            None => net.forward(x),
        };
        let v: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap_or_default();
        for (s, p) in chunk.iter().zip(v.chunks_exact(2)) {
            out.push(FramePrediction {
                clip: s.clip,
                frame: s.frame,
                actor: s.actor.clone(),
                label: s.label.clone(),
                targets: s.targets,
                care: s.care,
                pred: [p[0], p[1]],
            });
        }
    }
    out
}

/// A network of `config`'s shape with the weights stored at `path`.
pub(crate) fn load_module(config: &TrainConfig, path: &Path, device: &Device) -> Result<ResNet18> {
    let record = read_record(path)?;
    ResNet18::new(config.shape(), device)
        .try_load_record(record)
        .map_err(|e| {
            anyhow!(
                "{} does not fit a {} network of width {}: {e:?}",
                path.display(),
                config.kind,
                config.width
            )
        })
}

/// The best network of a checkpoint folder and its settings, for tests and tools.
pub fn load_best(dir: &Path) -> Result<(TrainConfig, ResNet18)> {
    let state: State = read_state(dir)?
        .ok_or_else(|| anyhow!("{} holds no training checkpoint", dir.display()))?;
    let file = state.progress.best_model();
    let net = load_module(&state.config, &dir.join(file), &Device::flex())?;
    Ok((state.config, net.valid()))
}

/// The classifier's part of the shared epoch loop.
struct CropTrainer<'a> {
    config: &'a TrainConfig,
    dataset_hash: &'a str,
    train: Vec<&'a FrameSample>,
    val: Vec<&'a FrameSample>,
    device: Device,
}

impl Trainer for CropTrainer<'_> {
    type Net = ResNet18;
    type Item = (usize, usize);
    type State = State;

    fn fresh_state(&self) -> State {
        State {
            config: self.config.clone(),
            dataset_hash: self.dataset_hash.to_string(),
            progress: Progress::default(),
        }
    }

    fn other_run(&self, s: &State) -> Option<String> {
        (!s.config.same_run(self.config) || s.dataset_hash != self.dataset_hash).then(|| {
            format!(
                "other settings or data: {}",
                serde_json::to_string(&s.config).unwrap_or_default()
            )
        })
    }

    fn resumed(&self, s: State) -> State {
        State {
            config: self.config.clone(),
            ..s
        }
    }

    fn load(&self, path: &Path, device: &Device) -> Result<ResNet18> {
        load_module(self.config, path, device)
    }

    fn step(
        &mut self,
        net: ResNet18,
        optim: &mut ModuleOptimizer,
        picked: &[(usize, usize)],
        lr: f64,
        rng: &mut Rng,
    ) -> (ResNet18, f64) {
        let b = make_batch(
            self.config.kind,
            &self.train,
            picked,
            self.config.augment.then_some(rng),
            &self.device,
        );
        step(net, optim, &b, lr)
    }

    fn validate(&self, net: &ResNet18) -> Validation {
        if self.val.is_empty() {
            return Validation::default();
        }
        let preds = predict_frames(&net.valid(), self.config.kind, &self.val, 64);
        let m = metrics::compute(self.config.kind, &preds, 0.5);
        let mean = |f: &dyn Fn(&metrics::OutputMetrics) -> Option<f64>| {
            let v: Vec<f64> = m.outputs.iter().filter_map(f).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        };
        Validation {
            loss: loss_value(&preds),
            mae: mean(&|o| o.mae),
            accuracy: mean(&|o| o.accuracy),
        }
    }
}

impl TrainConfig {
    /// The settings the shared epoch loop reads.
    pub(crate) fn schedule(&self) -> Schedule {
        Schedule {
            epochs: self.epochs,
            batch: self.batch,
            lr: self.lr,
            lr_halve_every: self.lr_halve_every,
            seed: self.seed,
            patience: self.patience,
        }
    }
}

/// Train on `set`'s train split, validating on its validation split, with
/// checkpoints in `ckpt`. With `resume`, a checkpoint there is continued
/// (it must come from the same settings and data); without, an existing
/// checkpoint is refused rather than overwritten.
pub fn fit(
    set: &CropSet,
    config: &TrainConfig,
    ckpt: &Path,
    resume: bool,
    on: &mut dyn FnMut(Event<'_>),
) -> Result<Fitted> {
    if config.kind != set.kind {
        bail!("a {} model cannot train on {} crops", config.kind, set.kind);
    }
    if config.width == 0 {
        bail!("--width must be at least 1");
    }
    let schedule = config.schedule();
    schedule.check()?;
    let train: Vec<&FrameSample> = set.split(0).collect();
    let val: Vec<&FrameSample> = set.split(1).collect();
    let train_items = items(config.kind, &train);
    if train_items.is_empty() {
        bail!(
            "the train split holds no {} samples: add decoded clips or change --ratios",
            config.kind
        );
    }
    super::keep_freed_memory();
    let device = Device::flex().autodiff();
    device.seed(config.seed);
    let net = ResNet18::new(config.shape(), &device);
    let optim = adam(config.beta1, config.beta2, config.eps, config.weight_decay);
    let val_frames = val.len() as u64;
    let mut trainer = CropTrainer {
        config,
        dataset_hash: &set.provenance.dataset_hash,
        train,
        val,
        device: device.clone(),
    };
    let end = epochs::run(
        &mut trainer,
        &train_items,
        &schedule,
        (net, optim),
        &device,
        ckpt,
        resume,
        on,
    )?;
    let p = end.state.progress;
    let best = load_module(config, &ckpt.join(p.best_model()), &Device::flex())?.valid();
    Ok(Fitted {
        config: config.clone(),
        net: best,
        best_epoch: p.best_epoch.unwrap_or(p.epochs_done),
        history: p.history,
        stopped_early: p.stopped_early,
        resumed_from: end.resumed_from,
        train_items: train_items.len() as u64,
        val_frames,
    })
}

/// Time `steps` training batches of `config` over `samples` (no validation,
/// no checkpoints): training items per second, for benchmarks.
pub fn throughput(config: &TrainConfig, samples: &[&FrameSample], steps: usize) -> Result<f64> {
    let order = items(config.kind, samples);
    if order.is_empty() {
        bail!("no training items");
    }
    super::keep_freed_memory();
    let device = Device::flex().autodiff();
    device.seed(config.seed);
    let mut net = ResNet18::new(config.shape(), &device);
    let mut optim = adam(config.beta1, config.beta2, config.eps, config.weight_decay);
    let mut aug = Rng::new(config.seed);
    let mut run = |n: usize, net: ResNet18| -> (ResNet18, u64) {
        let mut net = net;
        let mut done = 0u64;
        for i in 0..n {
            let start = (i * config.batch) % order.len();
            let picked: Vec<(usize, usize)> = (0..config.batch)
                .map(|j| order[(start + j) % order.len()])
                .collect();
            let b = make_batch(config.kind, samples, &picked, Some(&mut aug), &device);
            net = step(net, &mut optim, &b, config.lr).0;
            done += picked.len() as u64;
        }
        (net, done)
    };
    // One warm-up step: first calls allocate and pick kernels.
    let (warm, _) = run(1, net);
    net = warm;
    let t = Instant::now();
    let (_, done) = run(steps, net);
    Ok(done as f64 / t.elapsed().as_secs_f64())
}

/// Where a model's checkpoints live unless told otherwise: beside it.
pub fn default_checkpoint_dir(model: &Path) -> PathBuf {
    let mut s = model.as_os_str().to_os_string();
    s.push(".ckpt");
    PathBuf::from(s)
}

//! Training the landmarks-to-weights network (paper §3.4, §4.2) on a
//! synthetic data set, and exporting it to ONNX for ort.
//!
//! The loss and Adam are the classifier trainer's (`train::fit`), and the
//! epochs run through the same loop (`train::epochs`): a checkpoint after
//! every epoch (`state.json` is the commit point), the epoch with the best
//! validation loss kept, early stopping after `patience` epochs without a
//! better one, and `--resume` continuing a stopped run from its last
//! finished epoch, drawing what the uninterrupted run would have drawn.

pub mod net;

use anyhow::{anyhow, Context, Result};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use burn_onnx::export::{AxisSpec, InputSpec, OnnxExporter};
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

use self::net::{Dims, L2wNet};
use crate::augment::Rng;
use crate::checkpoint::{Progress, RunState};
use crate::epochs::{self, Event, Schedule, Trainer, Validation};
use crate::fit::{adam, paper_loss, read_record, EpochReport};
use crate::onnx::accept_export;
use facereel_l2w::data::{split, SynthSet};
use facereel_l2w::grouping::{Grouping, Source};
use facereel_l2w::{Variant, NORMALISATION};
use facereel_models::infer::KIND_KEY;
use facereel_models::l2w::{Landmarks2Weights, CHARACTER_HASH_KEY, TARGETS_KEY};
use facereel_models::onnx_meta;

/// Every setting of a run. Optimiser defaults are §4.2's.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct L2wConfig {
    /// Which ablation network.
    pub variant: Variant,
    /// Its layer widths.
    pub dims: Dims,
    /// Epochs at most.
    pub epochs: usize,
    /// Samples per batch.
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
    /// Seeds the initial weights and the batch order.
    pub seed: u64,
    /// Stop after this many epochs without a better validation loss (0: never).
    pub patience: usize,
    /// Train, validation, test shares of the data set, by sample index.
    pub ratios: [f64; 3],
}

/// The learning rate of `facereel train l2w` unless told otherwise. §4.2's
/// 5e-5 (halved every 3 epochs) is for its ResNets; this net is small and
/// starts from scratch, and at 5e-5 it is still far from converged when the
/// schedule has taken the rate to nothing (docs/l2w.md has the figures).
pub const DEFAULT_LR: f64 = 1e-3;

/// Epochs between halvings of the learning rate. §4.2 halves every 3; from
/// 1e-3 that leaves the grouped network still learning when the rate has
/// gone (on 30,000 samples, 20 epochs: held-out weight MSE 0.0067 halving
/// every 3, 0.0062 every 6).
pub const DEFAULT_LR_HALVE_EVERY: usize = 6;

impl L2wConfig {
    /// The defaults for `variant`.
    pub fn new(variant: Variant) -> L2wConfig {
        L2wConfig {
            variant,
            dims: Dims::default(),
            epochs: 12,
            batch: 16,
            lr: DEFAULT_LR,
            lr_halve_every: DEFAULT_LR_HALVE_EVERY,
            beta1: 0.5,
            beta2: 0.999,
            eps: 1e-10,
            weight_decay: 1e-7,
            seed: 0,
            patience: 4,
            ratios: [0.8, 0.1, 0.1],
        }
    }

    fn same_run(&self, other: &L2wConfig) -> bool {
        L2wConfig {
            epochs: 0,
            patience: 0,
            ..self.clone()
        } == L2wConfig {
            epochs: 0,
            patience: 0,
            ..other.clone()
        }
    }
}

/// A data set with the grouping resolved against its targets.
pub struct Prepared<'a> {
    /// The data set.
    pub set: &'a SynthSet,
    /// The grouping table.
    pub grouping: &'a Grouping,
    /// Each target's source, in the set's target order.
    pub sources: Vec<Source>,
    /// Sample ranges of train, validation and test.
    pub splits: [Range<usize>; 3],
}

impl<'a> Prepared<'a> {
    /// Resolve `grouping` against `set`'s targets and cut the splits by `ratios`.
    pub fn new(
        set: &'a SynthSet,
        grouping: &'a Grouping,
        ratios: [f64; 3],
    ) -> Result<Prepared<'a>> {
        let names: Vec<&str> = set.targets.iter().map(String::as_str).collect();
        Ok(Prepared {
            set,
            grouping,
            sources: grouping.resolve(&names)?,
            splits: split(set.count, ratios)?,
        })
    }

    /// Trainable parameters of the network `config` builds on this data.
    pub fn parameter_count(&self, config: &L2wConfig) -> usize {
        self.net(config, &Device::flex()).num_params()
    }

    fn net(&self, config: &L2wConfig, device: &Device) -> L2wNet {
        L2wNet::new(
            config.variant,
            self.grouping,
            &self.sources,
            &config.dims,
            device,
        )
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    config: L2wConfig,
    dataset_hash: String,
    grouping_hash: String,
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

/// The result of a run: the best network.
pub struct Fitted {
    /// The best epoch's network.
    pub net: L2wNet,
    /// That epoch (1-based).
    pub best_epoch: usize,
    /// Every epoch.
    pub history: Vec<EpochReport>,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
    /// The epochs a checkpoint already held, when resumed.
    pub resumed_from: Option<usize>,
}

fn batch_tensors(
    set: &SynthSet,
    idx: &[usize],
    device: &Device,
) -> (Tensor<3>, Tensor<2>, Tensor<2>, f32) {
    let t = set.targets.len();
    let mut x = Vec::with_capacity(idx.len() * 136);
    let mut y = Vec::with_capacity(idx.len() * t);
    for &i in idx {
        x.extend_from_slice(set.sample_landmarks(i));
        y.extend_from_slice(set.sample_weights(i));
    }
    let a: Vec<f32> = y.iter().map(|w| f32::from(u8::from(*w > 0.0))).collect();
    let n_active = a.iter().sum();
    let n = idx.len();
    (
        Tensor::from_data(TensorData::new(x, [n, 68, 2]), device),
        Tensor::from_data(TensorData::new(y, [n, t]), device),
        Tensor::from_data(TensorData::new(a, [n, t]), device),
        n_active,
    )
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data()
        .try_to_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .map_or(f64::NAN, f64::from)
}

/// Weights `net` (inference mode) predicts for samples `idx`, `[len, targets]` flat.
pub fn predict(net: &L2wNet, set: &SynthSet, idx: &[usize]) -> Vec<f32> {
    let device = Device::flex();
    let mut out = Vec::with_capacity(idx.len() * set.targets.len());
    for chunk in idx.chunks(256) {
        let (x, _, _, _) = batch_tensors(set, chunk, &device);
        out.extend(
            net.forward(x)
                .into_data()
                .try_to_vec::<f32>()
                .unwrap_or_default(),
        );
    }
    out
}

/// Errors of predicted weights against a set's weights.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct WeightErrors {
    /// Samples compared.
    pub samples: usize,
    /// Mean over samples and targets of the squared error.
    pub mse: f64,
    /// Mean over samples and targets of the absolute error.
    pub mae: f64,
    /// §4.2's loss on these samples.
    pub loss: f64,
    /// The largest per-sample RMS error.
    pub worst_rms: f64,
}

/// The errors of `pred` (samples `idx` of `set`, in order, every target) against the set's weights.
pub fn weight_errors(set: &SynthSet, idx: &[usize], pred: &[f32]) -> WeightErrors {
    let t = set.targets.len();
    let (mut se, mut ae, mut se_a, mut n_a, mut worst) = (0f64, 0f64, 0f64, 0u64, 0f64);
    for (k, &i) in idx.iter().enumerate() {
        let mut s = 0f64;
        for (p, w) in pred[k * t..(k + 1) * t].iter().zip(set.sample_weights(i)) {
            let e = f64::from(*p) - f64::from(*w);
            s += e * e;
            ae += e.abs();
            if *w > 0.0 {
                se_a += e * e;
                n_a += 1;
            }
        }
        se += s;
        worst = worst.max((s / t as f64).sqrt());
    }
    let n = (idx.len() * t).max(1) as f64;
    WeightErrors {
        samples: idx.len(),
        mse: se / n,
        mae: ae / n,
        loss: se / n
            + if n_a > 0 {
                0.1 * se_a / n_a as f64
            } else {
                0.0
            },
        worst_rms: worst,
    }
}

fn load_net(p: &Prepared<'_>, config: &L2wConfig, path: &Path, device: &Device) -> Result<L2wNet> {
    p.net(config, device)
        .try_load_record(read_record(path)?)
        .map_err(|e| {
            anyhow!(
                "{} does not fit a {} network: {e:?}",
                path.display(),
                config.variant
            )
        })
}

impl L2wConfig {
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

/// The l2w network's part of the shared epoch loop.
struct WeightTrainer<'a, 'p> {
    p: &'a Prepared<'p>,
    config: &'a L2wConfig,
    val: Vec<usize>,
    device: Device,
}

impl Trainer for WeightTrainer<'_, '_> {
    type Net = L2wNet;
    type Item = usize;
    type State = State;

    fn fresh_state(&self) -> State {
        State {
            config: self.config.clone(),
            dataset_hash: self.p.set.dataset_hash.clone(),
            grouping_hash: self.p.grouping.hash.clone(),
            progress: Progress::default(),
        }
    }

    fn other_run(&self, s: &State) -> Option<String> {
        (!s.config.same_run(self.config)
            || s.dataset_hash != self.p.set.dataset_hash
            || s.grouping_hash != self.p.grouping.hash)
            .then(|| "other settings, data set or grouping table".to_string())
    }

    fn resumed(&self, s: State) -> State {
        State {
            config: self.config.clone(),
            ..s
        }
    }

    fn load(&self, path: &Path, device: &Device) -> Result<L2wNet> {
        load_net(self.p, self.config, path, device)
    }

    fn step(
        &mut self,
        net: L2wNet,
        optim: &mut burn::optim::ModuleOptimizer,
        idx: &[usize],
        lr: f64,
        _rng: &mut Rng,
    ) -> (L2wNet, f64) {
        let t = self.p.set.targets.len();
        let (x, y, active, n_active) = batch_tensors(self.p.set, idx, &self.device);
        let care = Tensor::ones([idx.len(), t], &self.device);
        let l = paper_loss(
            net.forward(x),
            y,
            care,
            active,
            (idx.len() * t) as f32,
            n_active,
        );
        let value = scalar(l.clone());
        let grads = GradientsParams::from_grads(l.backward(), &net);
        (optim.step(lr, net, grads), value)
    }

    fn validate(&self, net: &L2wNet) -> Validation {
        if self.val.is_empty() {
            return Validation::default();
        }
        let e = weight_errors(
            self.p.set,
            &self.val,
            &predict(&net.valid(), self.p.set, &self.val),
        );
        Validation {
            loss: Some(e.loss),
            mae: Some(e.mae),
            accuracy: None,
        }
    }
}

/// Train on the train split, validating on the validation split, with
/// checkpoints in `ckpt`.
pub fn fit(
    p: &Prepared<'_>,
    config: &L2wConfig,
    ckpt: &Path,
    resume: bool,
    on: &mut dyn FnMut(Event<'_>),
) -> Result<Fitted> {
    let schedule = config.schedule();
    schedule.check()?;
    let train: Vec<usize> = p.splits[0].clone().collect();
    crate::keep_freed_memory();
    let device = Device::flex().autodiff();
    device.seed(config.seed);
    let net = p.net(config, &device);
    let optim = adam(config.beta1, config.beta2, config.eps, config.weight_decay);
    let mut trainer = WeightTrainer {
        p,
        config,
        val: p.splits[1].clone().collect(),
        device: device.clone(),
    };
    let end = epochs::run(
        &mut trainer,
        &train,
        &schedule,
        (net, optim),
        &device,
        ckpt,
        resume,
        on,
    )?;
    let progress = end.state.progress;
    let net = load_net(
        p,
        config,
        &ckpt.join(progress.best_model()),
        &Device::flex(),
    )?
    .valid();
    Ok(Fitted {
        net,
        best_epoch: progress.best_epoch.unwrap_or(progress.epochs_done),
        history: progress.history,
        stopped_early: progress.stopped_early,
        resumed_from: end.resumed_from,
    })
}

/// Serialized ONNX of `net` with a dynamic batch axis and `props` as `metadata_props`.
/// Export is the last thing done with a network (see `train::onnx`).
pub fn export(net: &L2wNet, props: &[(String, String)]) -> Result<Vec<u8>> {
    let device = Device::flex();
    let sample = Tensor::<3>::full([3, 68, 2], 64.0, &device);
    let validation = Tensor::<3>::full([5, 68, 2], 64.0, &device);
    let specs = [InputSpec::new([
        AxisSpec::dynamic("batch"),
        AxisSpec::Static,
        AxisSpec::Static,
    ])];
    let model = OnnxExporter::new()
        .export_dynamic(net, sample, validation, &specs, L2wNet::forward)
        .map_err(|e| anyhow!("ONNX export failed: {e}"))?;
    Ok(onnx_meta::with_props(model.into_bytes(), props))
}

/// Test samples run through both burn and ort before a model is accepted.
const PARITY_SAMPLES: usize = 64;
pub use crate::onnx::PARITY_TOLERANCE;

/// What `facereel train l2w` did.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// The ONNX file written.
    pub model: PathBuf,
    /// Its SHA-256.
    pub sha256: String,
    /// Its size.
    pub bytes: u64,
    /// The network's parameters.
    pub parameters: usize,
    /// The settings.
    pub config: L2wConfig,
    /// The synthetic data set's folder.
    pub dataset: PathBuf,
    /// Its hash.
    pub dataset_hash: String,
    /// The character's name.
    pub character: String,
    /// The character's hash.
    pub character_hash: String,
    /// The grouping table's hash.
    pub grouping_hash: String,
    /// Sample ranges of train, validation and test.
    pub splits: [[usize; 2]; 3],
    /// The epoch kept (1-based).
    pub best_epoch: usize,
    /// Epochs run.
    pub epochs_run: usize,
    /// Whether early stopping ended the run.
    pub stopped_early: bool,
    /// The epochs a checkpoint already held, when resumed.
    pub resumed_from: Option<usize>,
    /// Every epoch.
    pub history: Vec<EpochReport>,
    /// Held-out (test split) weight errors of the best epoch, through burn.
    pub test: Option<WeightErrors>,
    /// Largest difference between the ONNX model through ort and burn.
    pub parity_max_abs_diff: f64,
    /// Samples that parity was measured on.
    pub parity_samples: usize,
    /// Wall time.
    pub seconds: f64,
}

fn architecture(config: &L2wConfig, g: &Grouping) -> String {
    let d = &config.dims;
    match config.variant {
        Variant::Full => format!(
            "Full-Grouping: per region ({}) two Conv1d (2->{c}->{c}, kernel 3) and a linear layer to {r}; per group ({}) a linear layer to {gr}; per target a head of {h} hidden units and a sigmoid; Leaky ReLU 0.01",
            g.regions.iter().map(|r| format!("{} {}", r.name, r.points.len())).collect::<Vec<_>>().join(", "),
            g.groups.iter().map(|x| x.name.as_str()).collect::<Vec<_>>().join(", "),
            c = d.conv, r = d.region, gr = d.group, h = d.head
        ),
        Variant::Conv => format!(
            "Conv-Grouping: per region two Conv1d (2->{c}->{c}, kernel 3) and a linear layer to {r}; the 8 vectors concatenated, one hidden layer of {m}, one output per target, sigmoid; Leaky ReLU 0.01",
            c = d.conv, r = d.region, m = d.mlp
        ),
        Variant::None => format!(
            "No-Grouping: the {} region points through two hidden layers of {m}, one output per target, sigmoid; Leaky ReLU 0.01",
            g.used_points().len(), m = d.mlp
        ),
    }
}

/// Train, check the held-out split, export to `out` (written beside it and
/// renamed once ort reproduces burn within [`PARITY_TOLERANCE`]) and summarise.
pub fn train_l2w(
    p: &Prepared<'_>,
    config: &L2wConfig,
    out: &Path,
    ckpt: &Path,
    resume: bool,
    on: &mut dyn FnMut(Event<'_>),
) -> Result<Summary> {
    let t0 = Instant::now();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let fitted = fit(p, config, ckpt, resume, on)?;
    let test_idx: Vec<usize> = p.splits[2].clone().collect();
    let test = (!test_idx.is_empty())
        .then(|| weight_errors(p.set, &test_idx, &predict(&fitted.net, p.set, &test_idx)));
    let mut probe: Vec<usize> = test_idx.iter().copied().take(PARITY_SAMPLES).collect();
    if probe.is_empty() {
        probe = (0..p.set.count.min(PARITY_SAMPLES)).collect();
    }
    let burn_out = predict(&fitted.net, p.set, &probe);
    let parameters = fitted.net.num_params();
    let best = fitted.history.iter().find(|r| r.epoch == fitted.best_epoch);
    let v = |k: &str, v: String| (k.to_string(), v);
    let props = vec![
        v(KIND_KEY, "l2w".into()),
        v("facereel.version", env!("CARGO_PKG_VERSION").into()),
        v(TARGETS_KEY, serde_json::to_string(&p.set.targets)?),
        v("facereel.character", p.set.character.clone()),
        v(CHARACTER_HASH_KEY, p.set.character_hash.clone()),
        v("facereel.variant", config.variant.name().into()),
        v("facereel.architecture", architecture(config, p.grouping)),
        v(
            "facereel.input",
            serde_json::json!({
                "shape": [-1, 68, 2],
                "layout": "the 68 iBUG landmarks aligned to the 128x128 template (models/template68.json) by the face stage's similarity, template pixels, x then y",
                "dtype": "float32",
                "relative_to": if p.set.identities {
                    "trained on synthetic identities through the neutral correction: give it the aligned landmarks minus the actor's neutral plus the character's (facereel's --neutral actor or online)"
                } else {
                    "trained on the character's own face"
                },
            })
            .to_string(),
        ),
        v("facereel.normalisation", NORMALISATION.into()),
        v("facereel.grouping_hash", p.grouping.hash.clone()),
        v("facereel.dataset_hash", p.set.dataset_hash.clone()),
        v("facereel.dataset_source", format!("synth {}", p.set.dir.display())),
        v(
            "facereel.split",
            serde_json::json!({"by": "sample index", "ratios": config.ratios, "train": p.splits[0], "validation": p.splits[1], "test": p.splits[2]}).to_string(),
        ),
        v(
            "facereel.metrics",
            serde_json::json!({"test": test, "best": best}).to_string(),
        ),
        v(
            "facereel.training",
            serde_json::json!({"config": config, "history": fitted.history}).to_string(),
        ),
    ];
    let bytes = export(&fitted.net, &props)?;
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "l2w.onnx".into());
    let tmp = out.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    std::fs::write(&tmp, &bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    let check = (|| -> Result<f64> {
        let mut m = Landmarks2Weights::load(&tmp)?;
        let faces: Vec<facereel_l2w::Aligned> = probe
            .iter()
            .map(|&i| {
                let s = p.set.sample_landmarks(i);
                std::array::from_fn(|k| [s[2 * k], s[2 * k + 1]])
            })
            .collect();
        let ort_out = m.predict_batch(&faces)?;
        let mut worst = 0f64;
        for (a, b) in ort_out.iter().flatten().zip(&burn_out) {
            worst = worst.max((f64::from(*a) - f64::from(*b)).abs());
        }
        Ok(worst)
    })();
    let worst = accept_export(check, "held-out samples", &tmp, out, ckpt)?;
    let r = |x: &Range<usize>| [x.start, x.end];
    Ok(Summary {
        model: out.to_path_buf(),
        sha256: facereel_core::hash::sha256_hex(&bytes),
        bytes: bytes.len() as u64,
        parameters,
        config: config.clone(),
        dataset: p.set.dir.clone(),
        dataset_hash: p.set.dataset_hash.clone(),
        character: p.set.character.clone(),
        character_hash: p.set.character_hash.clone(),
        grouping_hash: p.grouping.hash.clone(),
        splits: [r(&p.splits[0]), r(&p.splits[1]), r(&p.splits[2])],
        best_epoch: fitted.best_epoch,
        epochs_run: fitted.history.len(),
        stopped_early: fitted.stopped_early,
        resumed_from: fitted.resumed_from,
        history: fitted.history,
        test,
        parity_max_abs_diff: worst,
        parity_samples: probe.len(),
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Training samples per second over `steps` batches (no validation, no
/// checkpoints), for benchmarks.
pub fn throughput(p: &Prepared<'_>, config: &L2wConfig, steps: usize) -> Result<f64> {
    let train: Vec<usize> = p.splits[0].clone().collect();
    crate::keep_freed_memory();
    let device = Device::flex().autodiff();
    device.seed(config.seed);
    let mut net = p.net(config, &device);
    let mut optim = adam(config.beta1, config.beta2, config.eps, config.weight_decay);
    let t = p.set.targets.len();
    let mut run = |n: usize, mut net: L2wNet| -> (L2wNet, u64) {
        let mut done = 0u64;
        for i in 0..n {
            let idx: Vec<usize> = (0..config.batch)
                .map(|j| train[(i * config.batch + j) % train.len()])
                .collect();
            let (x, y, a, na) = batch_tensors(p.set, &idx, &device);
            let care = Tensor::ones([idx.len(), t], &device);
            let l = paper_loss(net.forward(x), y, care, a, (idx.len() * t) as f32, na);
            let grads = GradientsParams::from_grads(l.backward(), &net);
            net = optim.step(config.lr, net, grads);
            done += idx.len() as u64;
        }
        (net, done)
    };
    let (warm, _) = run(2, net);
    net = warm;
    let t0 = Instant::now();
    let (_, done) = run(steps, net);
    Ok(done as f64 / t0.elapsed().as_secs_f64())
}

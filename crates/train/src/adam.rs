//! Adam (§4.2's optimiser) as one pass over each parameter's memory.
//!
//! burn's own Adam builds the update from about ten whole-tensor operations,
//! each of which reads and writes every element of an 11-million-parameter
//! ResNet-18: it took 30% of an eye-crop training step. This one updates the
//! moments and the weights in a single loop over the raw buffers (borrowed
//! without a copy when burn holds the only reference), with the same formula
//! and the same state record as burn's `Adam`, so checkpoints written by
//! either one resume with the other.

use burn::optim::{AdamState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

/// Adam with L2 weight decay added to the gradient, as burn's
/// `AdamConfig::with_weight_decay` does.
#[derive(Clone, Debug)]
pub(crate) struct FusedAdam {
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Added to the root of the second moment.
    pub eps: f32,
    /// L2 weight decay.
    pub weight_decay: f32,
}

impl FusedAdam {
    /// As burn's optimizer type.
    pub(crate) fn into_optimizer(self) -> ModuleOptimizer {
        ModuleOptimizer::from(self)
    }
}

fn f32s(t: TensorData) -> Vec<f32> {
    // Zero-copy when the bytes are an f32 vector held once; a copy otherwise.
    t.try_into_vec::<f32>()
        .unwrap_or_else(|e| panic!("Adam works on f32 tensors only: {e:?}"))
}

/// Elements below which splitting the loop over threads costs more than it saves.
const PARALLEL_MIN: usize = 1 << 16;

/// One Adam step on raw buffers: `w -= lr * m_hat / (sqrt(v_hat) + eps)`,
/// written the way burn's `AdaptiveMomentum` computes it.
#[allow(clippy::too_many_arguments)]
fn step_slices(
    w: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    first: bool,
    cfg: &FusedAdam,
    lr: f32,
    combined: f32,
    eps_scaled: f32,
) {
    let (b1, b2, wd) = (cfg.beta1, cfg.beta2, cfg.weight_decay);
    for (((w, &g), m), v) in w.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        let g = if wd != 0.0 { g + *w * wd } else { g };
        if first {
            *m = g * (1.0 - b1);
            *v = g * g * (1.0 - b2);
        } else {
            *m = *m * b1 + g * (1.0 - b1);
            *v = *v * b2 + g * g * (1.0 - b2);
        }
        *w -= (*m * combined / (v.sqrt() + eps_scaled)) * lr;
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let device = tensor.device();
        let shape = tensor.shape();
        let mut w = f32s(tensor.into_data());
        let g = f32s(grad.into_data());
        let (time, mut m, mut v) = match state {
            Some(s) => (
                s.momentum.time + 1,
                f32s(s.momentum.moment_1.into_data()),
                f32s(s.momentum.moment_2.into_data()),
            ),
            None => (1, vec![0.0; w.len()], vec![0.0; w.len()]),
        };
        let first = time == 1;
        let t = time as i32;
        let bc2_sqrt = (1.0 - self.beta2.powi(t)).sqrt();
        let combined = bc2_sqrt / (1.0 - self.beta1.powi(t));
        let eps_scaled = self.eps * bc2_sqrt;
        let lr = lr as f32;
        if w.len() >= PARALLEL_MIN {
            // On rayon's threads, in runs small enough to balance them: a
            // thread spawned for each half of each large tensor made the
            // update of the face network's weights 1.25x as slow.
            let run = PARALLEL_MIN / 2;
            w.par_chunks_mut(run)
                .zip(g.par_chunks(run))
                .zip(m.par_chunks_mut(run))
                .zip(v.par_chunks_mut(run))
                .for_each(|(((w, g), m), v)| {
                    step_slices(w, g, m, v, first, self, lr, combined, eps_scaled);
                });
        } else {
            step_slices(
                &mut w, &g, &mut m, &mut v, first, self, lr, combined, eps_scaled,
            );
        }
        let back = |x: Vec<f32>| Tensor::<D>::from_data(TensorData::new(x, shape.clone()), &device);
        let momentum = AdaptiveMomentumState::new(time, back(m), back(v));
        (back(w), Some(AdamState::new(momentum)))
    }

    fn to_device<const D: usize>(mut state: Self::State<D>, device: &Device) -> Self::State<D> {
        state.momentum = state.momentum.to_device(device);
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flex::largest_difference;
    use burn::module::Param;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::decay::WeightDecayConfig;
    use burn::optim::{AdamConfig, GradientsParams};

    /// A value in [-1, 1) from an index: the test's data without the
    /// device's random generator, whose seed other tests share.
    fn wave(i: usize, salt: usize) -> f32 {
        (((i * 7919 + salt * 104_729) % 2001) as f32 / 1000.0) - 1.0
    }

    fn train(mut optim: ModuleOptimizer, steps: usize) -> Vec<f32> {
        let device = Device::flex().autodiff();
        // 300 x 300 weights: above PARALLEL_MIN, so the threaded path runs too.
        let mut net: Linear = LinearConfig::new(300, 300).init(&device);
        let w: Vec<f32> = (0..300 * 300).map(|i| 0.05 * wave(i, 1)).collect();
        net.weight = Param::from_tensor(Tensor::from_data(TensorData::new(w, [300, 300]), &device));
        let b: Vec<f32> = (0..300).map(|i| 0.05 * wave(i, 2)).collect();
        net.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(b, [300]),
            &device,
        )));
        for step in 0..steps {
            let x: Vec<f32> = (0..4 * 300).map(|i| wave(i, 3 + step)).collect();
            let x = Tensor::<2>::from_data(TensorData::new(x, [4, 300]), &device);
            let loss = net.forward(x).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(1e-2, net, grads);
        }
        let mut out: Vec<f32> = net.weight.val().into_data().try_into_vec().unwrap();
        out.extend(
            net.bias
                .map(|b| b.val().into_data().try_into_vec::<f32>().unwrap())
                .unwrap_or_default(),
        );
        out
    }

    /// The fused step follows burn's Adam (synthetic inputs): same betas,
    /// epsilon and weight decay, a few steps, weights equal to rounding.
    #[test]
    fn matches_burns_adam() {
        let (b1, b2, eps, wd) = (0.5, 0.999, 1e-10, 1e-3);
        let reference = AdamConfig::new()
            .with_beta_1(b1)
            .with_beta_2(b2)
            .with_epsilon(eps)
            .with_weight_decay(Some(WeightDecayConfig::new(wd)))
            .init();
        let fused = FusedAdam {
            beta1: b1,
            beta2: b2,
            eps,
            weight_decay: wd,
        }
        .into_optimizer();
        let a = train(reference, 5);
        let b = train(fused, 5);
        assert_eq!(a.len(), 300 * 300 + 300);
        let worst = largest_difference(&a, &b);
        assert!(worst < 1e-5, "largest weight difference {worst}");
        // The steps did move the weights (the comparison is not vacuous).
        let start = train(AdamConfig::new().init(), 0);
        let moved = largest_difference(&a, &start);
        assert!(moved > 1e-3, "weights moved only {moved}");
    }
}

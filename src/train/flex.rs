//! Reading and making burn-flex tensors for the training kernels
//! ([`super::conv`], [`super::norm`]), which work on plain `f32` slices.

use burn::backend::flex::FlexTensor;
use burn::tensor::{Shape, TensorData};

/// The four dimensions of a rank-4 tensor.
pub fn dims4(t: &FlexTensor) -> [usize; 4] {
    let s = t.layout().shape();
    [s[0], s[1], s[2], s[3]]
}

/// Run `f` on a flex tensor's elements in row-major order: borrowed when
/// the tensor is contiguous (weights and most activations), copied when it
/// is a view. Copying the 11 million weights on every call was a quarter of
/// an eye-crop training step.
pub fn with_f32<R>(t: &FlexTensor, f: impl FnOnce(&[f32]) -> R) -> R {
    match t.as_slice::<f32>() {
        Some(s) => f(s),
        None => {
            let c = t.to_contiguous();
            let s = c.as_slice::<f32>().unwrap_or_else(|| {
                panic!("the training kernels work on f32 only, not {:?}", t.dtype())
            });
            f(s)
        }
    }
}

/// The largest absolute difference between two equally long slices, for
/// the kernels' tests against burn's own operations.
#[cfg(test)]
pub fn largest_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "compared slices differ in length");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// A flex tensor holding `values` in the given shape.
pub fn tensor<const D: usize>(values: Vec<f32>, dims: [usize; D]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, Shape::new(dims)))
}

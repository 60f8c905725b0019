//! Reading and making burn-flex tensors for the training kernels
//! ([`super::conv`], [`super::norm`], [`super::pool`]), which work on plain
//! `f32` slices, and writing their outputs once, without a zeroing pass.

use burn::backend::flex::FlexTensor;
use burn::tensor::{Shape, TensorData};
use rayon::prelude::*;
use std::mem::MaybeUninit;

/// The four dimensions of a rank-4 tensor.
pub(crate) fn dims4(t: &FlexTensor) -> [usize; 4] {
    let s = t.layout().shape();
    [s[0], s[1], s[2], s[3]]
}

/// Run `f` on a flex tensor's elements in row-major order: borrowed when
/// the tensor is contiguous (weights and most activations), copied when it
/// is a view. Copying the 11 million weights on every call was a quarter of
/// an eye-crop training step.
pub(crate) fn with_f32<R>(t: &FlexTensor, f: impl FnOnce(&[f32]) -> R) -> R {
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
pub(crate) fn largest_difference(a: &[f32], b: &[f32]) -> f32 {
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

/// Writes a run of not yet initialised elements front to back, the way
/// `Vec` appends do: the column matrices and the kernels' outputs are
/// written once, with no zeroing pass before (a memset of every column
/// cost 2% of a face-crop step). Every method writes all it takes, which
/// [`filled`]'s safety rests on; `take` stays private to this module.
pub struct Fill<'a> {
    out: &'a mut [MaybeUninit<f32>],
    at: usize,
}

impl Fill<'_> {
    fn take(&mut self, n: usize) -> &mut [MaybeUninit<f32>] {
        let run = &mut self.out[self.at..self.at + n];
        self.at += n;
        run
    }
    /// Append `n` zeros.
    pub fn zeros(&mut self, n: usize) {
        // im2col appends runs of none or one zero at most rows' ends; a
        // `fill` of any length compiled to a call to `memset`.
        match self.take(n) {
            [] => {}
            [d] => {
                d.write(0.0);
            }
            run => run.fill(MaybeUninit::new(0.0)),
        }
    }
    /// Append `src`.
    pub fn copy(&mut self, src: &[f32]) {
        self.take(src.len()).write_copy_of_slice(src);
    }
    /// `f` of each element of `a`.
    pub fn map(&mut self, a: &[f32], f: impl Fn(f32) -> f32) {
        for (d, &u) in self.take(a.len()).iter_mut().zip(a) {
            d.write(f(u));
        }
    }
    /// `f` of the elements of `a` and `b` pairwise (as long as `a`).
    pub(crate) fn map2(&mut self, a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) {
        let b = &b[..a.len()];
        for ((d, &u), &v) in self.take(a.len()).iter_mut().zip(a).zip(b) {
            d.write(f(u, v));
        }
    }
    /// `f` of the elements of `a`, `b` and `c` (as long as `a`).
    pub(crate) fn map3(
        &mut self,
        a: &[f32],
        b: &[f32],
        c: &[f32],
        f: impl Fn(f32, f32, f32) -> f32,
    ) {
        let (b, c) = (&b[..a.len()], &c[..a.len()]);
        for (((d, &u), &v), &w) in self.take(a.len()).iter_mut().zip(a).zip(b).zip(c) {
            d.write(f(u, v, w));
        }
    }
    /// `f` of the elements of `a`, `b` and `c` (as long as `a`), its two
    /// results appended to `self` and to `second`.
    pub(crate) fn map3_pair(
        &mut self,
        second: &mut Fill,
        [a, b, c]: [&[f32]; 3],
        f: impl Fn(f32, f32, f32) -> (f32, f32),
    ) {
        let (b, c) = (&b[..a.len()], &c[..a.len()]);
        let (first, second) = (self.take(a.len()), second.take(a.len()));
        for ((((d, e), &u), &v), &w) in first.iter_mut().zip(second).zip(a).zip(b).zip(c) {
            let (p, q) = f(u, v, w);
            d.write(p);
            e.write(q);
        }
    }
    /// `len` elements of `plane` from index `first` on (which may start
    /// before or run past it), zeros outside it and outside columns
    /// `ox0..ox1` of each `width`-element row: a stride-1 kernel position
    /// over whole rows of an image, in one copy rather than one per row.
    pub fn shifted(
        &mut self,
        plane: &[f32],
        first: isize,
        len: usize,
        width: usize,
        ox: (usize, usize),
    ) {
        const ZERO: MaybeUninit<f32> = MaybeUninit::new(0.0);
        let run = self.take(len);
        let (lo, hi) = overlap(first, len, plane.len());
        run[..lo].fill(ZERO);
        if hi > lo {
            let at = first.saturating_add_unsigned(lo) as usize;
            run[lo..hi].write_copy_of_slice(&plane[at..at + (hi - lo)]);
        }
        run[hi..].fill(ZERO);
        for row in run.chunks_exact_mut(width.max(1)) {
            row[..ox.0].fill(ZERO);
            row[ox.1..].fill(ZERO);
        }
    }
    /// `count` elements of `line`, every `stride`-th from the first.
    ///
    /// `step_by(..).take(..)` compiled to a scalar loop through `try_fold`
    /// (13% of the convolution benchmark, in the stride-2 layers);
    /// fixed-size chunks let the stride-2 case vectorise.
    pub(crate) fn strided(&mut self, line: &[f32], stride: usize, count: usize) {
        if count == 0 {
            return;
        }
        let line = &line[..(count - 1) * stride + 1];
        match stride {
            1 => self.copy(line),
            2 => {
                // `line` ends on an element to take, which the pairs leave
                // as `last`: written alone, not by `copy`, which compiled to
                // a call to `memcpy` for it.
                let (pairs, last) = line.as_chunks::<2>();
                let (body, tail) = self.take(count).split_at_mut(pairs.len());
                for (d, p) in body.iter_mut().zip(pairs) {
                    d.write(p[0]);
                }
                if let (Some(d), Some(&v)) = (tail.first_mut(), last.first()) {
                    d.write(v);
                }
            }
            _ => {
                for (i, d) in self.take(count).iter_mut().enumerate() {
                    d.write(line[i * stride]);
                }
            }
        }
    }
}

/// The part `lo..hi` of a run of `len` elements, starting at index `first`
/// of a slice of `size`, that falls inside the slice.
pub fn overlap(first: isize, len: usize, size: usize) -> (usize, usize) {
    let lo = first.checked_neg().unwrap_or(0).clamp(0, len as isize) as usize;
    let hi = (size as isize)
        .saturating_sub(first)
        .clamp(lo as isize, len as isize) as usize;
    (lo, hi)
}

/// A buffer of `len` elements, written in runs of `run` elements by
/// `write(run index, fill)`, the runs on all threads when `parallel`.
pub fn filled(
    len: usize,
    run: usize,
    parallel: bool,
    write: impl Fn(usize, &mut Fill) + Sync,
) -> Vec<f32> {
    let mut v = Vec::with_capacity(len);
    let one = |(i, out): (usize, &mut [MaybeUninit<f32>])| {
        let mut fill = Fill { out, at: 0 };
        write(i, &mut fill);
        assert_eq!(fill.at, fill.out.len(), "run {i} left partly unwritten");
    };
    each_chunk(&mut v.spare_capacity_mut()[..len], run, parallel, one);
    // SAFETY: the first `len` elements were all written: every run of them
    // went through `one`, which panics (so this line is never reached)
    // unless its run was written in full.
    unsafe { v.set_len(len) };
    v
}

/// Two buffers of `len` elements, written in runs of `run` elements by
/// `write(run index, first's fill, second's fill)`, the runs on all
/// threads when `parallel`: [`filled`] for outputs computed together.
pub(crate) fn filled_pair(
    len: usize,
    run: usize,
    parallel: bool,
    write: impl Fn(usize, &mut Fill, &mut Fill) + Sync,
) -> (Vec<f32>, Vec<f32>) {
    type Runs<'a> = (&'a mut [MaybeUninit<f32>], &'a mut [MaybeUninit<f32>]);
    let (mut a, mut b) = (Vec::with_capacity(len), Vec::with_capacity(len));
    let one = |(i, (x, y)): (usize, Runs)| {
        let (mut fx, mut fy) = (Fill { out: x, at: 0 }, Fill { out: y, at: 0 });
        write(i, &mut fx, &mut fy);
        let full = fx.at == fx.out.len() && fy.at == fy.out.len();
        assert!(full, "run {i} left partly unwritten");
    };
    let (xs, ys) = (
        &mut a.spare_capacity_mut()[..len],
        &mut b.spare_capacity_mut()[..len],
    );
    let run = run.max(1);
    if parallel {
        xs.par_chunks_mut(run)
            .zip(ys.par_chunks_mut(run))
            .enumerate()
            .for_each(one);
    } else {
        xs.chunks_mut(run)
            .zip(ys.chunks_mut(run))
            .enumerate()
            .for_each(one);
    }
    // SAFETY: as in `filled`: every run of both went through `one`, which
    // panics unless both of its runs were written in full.
    unsafe {
        a.set_len(len);
        b.set_len(len);
    }
    (a, b)
}

/// `f((index, chunk))` over the `size`-element chunks of `s` (the last
/// may be shorter), on all threads when `parallel`.
pub(crate) fn each_chunk<T: Send>(
    s: &mut [T],
    size: usize,
    parallel: bool,
    f: impl Fn((usize, &mut [T])) + Sync + Send,
) {
    if parallel {
        s.par_chunks_mut(size.max(1)).enumerate().for_each(f);
    } else {
        s.chunks_mut(size.max(1)).enumerate().for_each(f);
    }
}

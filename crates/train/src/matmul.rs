//! The training kernels' GEMM (the `gemm` crate, split over threads by rows
//! of the product) and the scratch memory its outputs reuse, shared by the
//! direct convolution (`conv`) and the Winograd one (`winograd`).

use rayon::prelude::*;
use std::cell::RefCell;

thread_local! {
    /// Buffers a thread reuses for GEMM outputs that are written in full
    /// before they are read (input-gradient columns, the forward's
    /// `[cout, nb * p]` product): a fresh zeroed `Vec` for each cost a
    /// memset of every column. A stack, not one buffer, because a thread
    /// waiting inside a parallel GEMM may run another group's work.
    static SCRATCH: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// `f` on `len` elements of reused memory holding stale values: only for
/// outputs `f` overwrites before reading them (a GEMM with `accumulate`
/// off never reads its destination).
pub(crate) fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    let mut buf = SCRATCH.with(|s| s.borrow_mut().pop()).unwrap_or_default();
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    let out = f(&mut buf[..len]);
    SCRATCH.with(|s| s.borrow_mut().push(buf));
    out
}

/// `C = A B` for row-major `C` `[m, n]`, with `A` `[m, k]` and `B` `[k, n]`
/// read through the given (column, row) strides.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(
    c: &mut [f32],
    accumulate: bool,
    shape: [usize; 3],
    a: &[f32],
    a_strides: (usize, usize),
    b: &[f32],
    b_strides: (usize, usize),
    parallelism: gemm::Parallelism,
) {
    let n = shape[1];
    let c = (c, n);
    matmul_rows(
        c,
        accumulate,
        shape,
        a,
        a_strides,
        b,
        b_strides,
        parallelism,
    );
}

/// [`matmul`] with the rows of `C` `c_rs` (at least `n`) elements apart.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul_rows(
    (c, c_rs): (&mut [f32], usize),
    accumulate: bool,
    [m, n, k]: [usize; 3],
    a: &[f32],
    (a_cs, a_rs): (usize, usize),
    b: &[f32],
    (b_cs, b_rs): (usize, usize),
    parallelism: gemm::Parallelism,
) {
    let last = |cs: usize, rs: usize, rows: usize, cols: usize| {
        (rows.max(1) - 1) * rs + (cols.max(1) - 1) * cs
    };
    // The strides must stay inside the buffers; checked here so that the
    // GEMM's raw pointers below cannot read or write past them.
    assert!(c_rs >= n && (m == 0 || n == 0 || last(1, c_rs, m, n) < c.len()));
    assert!(m == 0 || k == 0 || last(a_cs, a_rs, m, k) < a.len());
    assert!(k == 0 || n == 0 || last(b_cs, b_rs, k, n) < b.len());
    if m == 0 || n == 0 {
        return;
    }
    // Split over threads by rows of C here rather than inside the GEMM:
    // on 2 cores the GEMM's own split ran the last stage's products
    // 5-25% slower than two single-threaded halves.
    let threads = rayon::current_num_threads();
    let rows = m.div_ceil(threads).next_multiple_of(16);
    if matches!(parallelism, gemm::Parallelism::Rayon(_)) && threads > 1 && rows < m {
        c[..(m - 1) * c_rs + n]
            .par_chunks_mut(rows * c_rs)
            .enumerate()
            .for_each(|(i, c)| {
                let a = &a[i * rows * a_rs..];
                let shape = [c.len().div_ceil(c_rs), n, k];
                let none = gemm::Parallelism::None;
                let c = (c, c_rs);
                matmul_rows(c, accumulate, shape, a, (a_cs, a_rs), b, (b_cs, b_rs), none);
            });
        return;
    }
    // SAFETY: the asserts above keep every element the GEMM touches
    // (row i, column j at i * rs + j * cs) inside `c`, `a` and `b`, and `c`
    // is borrowed mutably, so nothing else reads or writes it meanwhile.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            c_rs as isize,
            accumulate,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

//! The 3x3, stride-1, padding-1 convolutions of the training network by
//! Winograd's minimal filtering, F(2x2, 3x3) (Lavin and Gray, 2016): the
//! forward and the input gradient.
//!
//! Each 2x2 block of output pixels (a tile) is computed from the 4x4 input
//! block around it as `Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A`: 16 multiplications per
//! input and output channel pair instead of the direct convolution's 36.
//! Over a block of images, each of the 16 positions of the transformed
//! tiles is one GEMM, `[cout, cin]` times `[cin, tiles]`, so the GEMMs do
//! 2.25x fewer multiply-adds than im2col's. The transforms' coefficients are
//! 0, ±1 and ±1/2, so the results stay within a few units in the last place
//! of the direct convolution's. The input gradient is the same convolution
//! of the output gradient with the kernels turned 180 degrees and their
//! channels swapped.
//!
//! Alternating with im2col on the face-crop ResNet-18's layers, this was
//! faster on the 16x16 and 8x8 ones, and over a whole training step with
//! the 4x4 ones included; the weight gradient the same way (the sum over
//! tiles of `(A dY Aᵀ) ⊙ (Bᵀ d B)`) was slower than im2col's single GEMM,
//! so it stays in [`super::conv`].

use rayon::prelude::*;

use super::conv::{matmul_rows, with_scratch};
use super::flex::{each_chunk, filled, Fill};

/// Positions of a transformed 4x4 tile.
const POS: usize = 16;

/// How `n` images of `h x w` pixels are cut into 2x2 output tiles.
#[derive(Clone, Copy, Debug)]
struct Tiles {
    n: usize,
    h: usize,
    w: usize,
    /// Tile rows and columns per image: `ceil(h / 2)`, `ceil(w / 2)`.
    th: usize,
    tw: usize,
}

impl Tiles {
    fn new(n: usize, h: usize, w: usize) -> Tiles {
        Tiles {
            n,
            h,
            w,
            th: h.div_ceil(2),
            tw: w.div_ceil(2),
        }
    }
    fn per_image(&self) -> usize {
        self.th * self.tw
    }
    /// Tiles of all the images: the GEMMs' column count.
    fn count(&self) -> usize {
        self.n * self.per_image()
    }
    /// Elements from one row of a transformed matrix (`[channels, tiles]`
    /// per position) to the next: the tiles rounded up to whole cache
    /// lines, and an odd number of lines. The network's tile counts are
    /// powers of two, and rows a power of two apart put a GEMM's loads
    /// down a column into the same few L1 sets (as `conv::Plan::ld` says).
    fn ld(&self) -> usize {
        let lines = self.count().div_ceil(16);
        16 * (lines | 1)
    }
}

/// Whether a convolution is one this module computes.
pub fn applies(kernel: [usize; 2], stride: usize, padding: usize) -> bool {
    kernel == [3, 3] && stride == 1 && padding == 1
}

/// `plane` `[h, w]`, zero-padded by one row and column before it and to
/// the tiles' extent after it, into `even` and `odd`
/// `[2 th + 2, tw + 1]`: its even and its odd columns. Split so that the
/// transform's row pass reads each of them contiguously.
fn pad_split(t: &Tiles, plane: &[f32], even: &mut [f32], odd: &mut [f32]) {
    let half = t.tw + 1;
    even.fill(0.0);
    odd.fill(0.0);
    for (y, line) in plane.chunks_exact(t.w).enumerate() {
        let (e, o) = (
            &mut even[(y + 1) * half..][..half],
            &mut odd[(y + 1) * half..][..half],
        );
        // Padded column x + 1 holds plane column x.
        for (k, pair) in line.chunks(2).enumerate() {
            o[k] = pair[0];
            if let Some(v) = pair.get(1) {
                e[k + 1] = *v;
            }
        }
    }
}

/// `out` `[POS][c][ld]` cut into one set of `POS` rows per channel, so
/// that the channels can be written on different threads.
fn rows_by_channel(out: &mut [f32], c: usize, ld: usize) -> Vec<Vec<&mut [f32]>> {
    let mut rows: Vec<Vec<&mut [f32]>> = (0..c).map(|_| Vec::with_capacity(POS)).collect();
    for position in out[..POS * c * ld].chunks_exact_mut(c * ld) {
        for (ci, row) in position.chunks_exact_mut(ld).enumerate() {
            rows[ci].push(row);
        }
    }
    rows
}

/// `Bᵀ d B` of every tile of the channel planes `planes` (`[n, c, h, w]`)
/// into `out` `[POS][c][ld]`, the channels on all threads when `parallel`.
fn transform_input(t: &Tiles, planes: &[f32], c: usize, out: &mut [f32], parallel: bool) {
    let hw = t.h * t.w;
    let (tw, half) = (t.tw, t.tw + 1);
    let channel = |(ci, mut out): (usize, Vec<&mut [f32]>)| {
        let rows = 2 * t.th + 2;
        let (mut even, mut odd) = (vec![0f32; rows * half], vec![0f32; rows * half]);
        // B along each of a tile row's 4 padded rows: h[i][j] [tw].
        let mut h = vec![0f32; 4 * 4 * tw];
        let (quads, _) = out.as_chunks_mut::<4>();
        for b in 0..t.n {
            pad_split(t, &planes[(b * c + ci) * hw..][..hw], &mut even, &mut odd);
            for ty in 0..t.th {
                for (i, hi) in h.chunks_exact_mut(4 * tw).enumerate() {
                    let y = 2 * ty + i;
                    let (e, o) = (&even[y * half..][..half], &odd[y * half..][..half]);
                    let (h0, rest) = hi.split_at_mut(tw);
                    let (h1, rest) = rest.split_at_mut(tw);
                    let (h2, h3) = rest.split_at_mut(tw);
                    let (e0, e1) = (&e[..tw], &e[1..=tw]);
                    let (o0, o1) = (&o[..tw], &o[1..=tw]);
                    // Padded columns 2x .. 2x + 3 are e0[x], o0[x], e1[x], o1[x].
                    for x in 0..tw {
                        h0[x] = e0[x] - e1[x];
                        h1[x] = o0[x] + e1[x];
                        h2[x] = e1[x] - o0[x];
                        h3[x] = o0[x] - o1[x];
                    }
                }
                // Then Bᵀ down the 4 rows: position 4 i + j.
                let first = b * t.per_image() + ty * tw;
                let row = |i: usize, j: usize| &h[(4 * i + j) * tw..][..tw];
                for j in 0..4 {
                    let (d0, d1, d2, d3) = (row(0, j), row(1, j), row(2, j), row(3, j));
                    for (i, quad) in quads.iter_mut().enumerate() {
                        let o = &mut quad[j][first..first + tw];
                        match i {
                            0 => o
                                .iter_mut()
                                .zip(d0.iter().zip(d2))
                                .for_each(|(o, (a, b))| *o = a - b),
                            1 => o
                                .iter_mut()
                                .zip(d1.iter().zip(d2))
                                .for_each(|(o, (a, b))| *o = a + b),
                            2 => o
                                .iter_mut()
                                .zip(d2.iter().zip(d1))
                                .for_each(|(o, (a, b))| *o = a - b),
                            _ => o
                                .iter_mut()
                                .zip(d1.iter().zip(d3))
                                .for_each(|(o, (a, b))| *o = a - b),
                        }
                    }
                }
            }
        }
    };
    let rows = rows_by_channel(out, c, t.ld());
    if parallel {
        rows.into_par_iter().enumerate().for_each(channel);
    } else {
        rows.into_iter().enumerate().for_each(channel);
    }
}

/// `G g Gᵀ` of every kernel of `w` `[cout, cin, 3, 3]` into `out`
/// `[rows][POS][cols]`: rows `cout` and columns `cin`, or, with `flip`, the
/// kernels turned 180 degrees with rows `cin` and columns `cout` (the
/// input gradient's).
fn transform_weights(w: &[f32], [cout, cin]: [usize; 2], flip: bool, out: &mut [f32]) {
    let (rows, cols) = if flip { (cin, cout) } else { (cout, cin) };
    out[..rows * POS * cols]
        .par_chunks_mut(POS * cols)
        .enumerate()
        .for_each(|(r, out)| {
            for col in 0..cols {
                let (co, ci) = if flip { (col, r) } else { (r, col) };
                let mut k = [0f32; 9];
                k.copy_from_slice(&w[(co * cin + ci) * 9..][..9]);
                if flip {
                    k.reverse();
                }
                // G g: 4x3.
                let mut gg = [[0f32; 3]; 4];
                for x in 0..3 {
                    let (a, b, c) = (k[x], k[3 + x], k[6 + x]);
                    gg[0][x] = a;
                    gg[1][x] = 0.5 * (a + b + c);
                    gg[2][x] = 0.5 * (a - b + c);
                    gg[3][x] = c;
                }
                // (G g) Gᵀ: 4x4.
                for (i, [a, b, c]) in gg.into_iter().enumerate() {
                    let u = [a, 0.5 * (a + b + c), 0.5 * (a - b + c), c];
                    for (j, v) in u.into_iter().enumerate() {
                        out[(4 * i + j) * cols + col] = v;
                    }
                }
            }
        });
}

/// `out[p]` `[rows, tiles] = taps[.][p]` `[rows, cols]` times `v[p]`
/// `[cols, tiles]` for every position `p` (`taps` `[rows][POS][cols]`,
/// `v` and `out` with rows `ld` apart), each GEMM whole on one thread, the
/// positions on all threads when `parallel`.
fn products(
    taps: &[f32],
    [rows, cols]: [usize; 2],
    v: &[f32],
    t: &Tiles,
    out: &mut [f32],
    parallel: bool,
) {
    let (tiles, ld) = (t.count(), t.ld());
    let one = |(p, m): (usize, &mut [f32])| {
        let a = &taps[p * cols..];
        let b = &v[p * cols * ld..][..cols * ld];
        let none = gemm::Parallelism::None;
        let shape = [rows, tiles, cols];
        matmul_rows((m, ld), false, shape, a, (1, POS * cols), b, (1, ld), none);
    };
    each_chunk(&mut out[..POS * rows * ld], rows * ld, parallel, one);
}

/// `Aᵀ m A` of every tile of plane `plane` (image `plane / rows`, row
/// `plane % rows`) of `m` `[POS][rows][ld]`, written to `out` `[h, w]`.
fn transform_output(t: &Tiles, m: &[f32], rows: usize, plane: usize, out: &mut Fill) {
    let ld = t.ld();
    let tw = t.tw;
    let (b, r) = (plane / rows, plane % rows);
    // Aᵀ down the tiles' rows per column j, s[j] = m0 + m1 + m2 and
    // d[j] = m1 - m2 - m3, then along them into the output pixels
    // [[s0 + s1 + s2, s1 - s2 - s3], [d0 + d1 + d2, d1 - d2 - d3]].
    let mut sd = vec![0f32; 8 * tw];
    let mut line = vec![0f32; 4 * tw];
    for ty in 0..t.th {
        let first = r * ld + b * t.per_image() + ty * tw;
        let at = |p: usize| &m[p * rows * ld + first..][..tw];
        for (j, sd) in sd.chunks_exact_mut(2 * tw).enumerate() {
            let (m0, m1, m2, m3) = (at(j), at(4 + j), at(8 + j), at(12 + j));
            let (s, d) = sd.split_at_mut(tw);
            for x in 0..tw {
                s[x] = m0[x] + m1[x] + m2[x];
                d[x] = m1[x] - m2[x] - m3[x];
            }
        }
        let part = |j: usize, k: usize| &sd[(2 * j + k) * tw..][..tw];
        let (l0, l1) = line.split_at_mut(2 * tw);
        for (k, l) in [l0, l1].into_iter().enumerate() {
            let (v0, v1, v2, v3) = (part(0, k), part(1, k), part(2, k), part(3, k));
            let (pairs, _) = l.as_chunks_mut::<2>();
            for (x, pair) in pairs[..tw].iter_mut().enumerate() {
                *pair = [v0[x] + v1[x] + v2[x], v1[x] - v2[x] - v3[x]];
            }
        }
        let (l0, l1) = line.split_at(2 * tw);
        out.copy(&l0[..t.w]);
        if 2 * ty + 1 < t.h {
            out.copy(&l1[..t.w]);
        }
    }
}

/// Tiles per block of images: a block's transformed input and products
/// (`POS` values per tile and channel) stay in a core's L2 cache; the
/// whole batch of the first stage at once was 16 MB of each and ran at
/// memory speed.
const BLOCK_TILES: usize = 256;

/// Images per block, and the blocks of a batch of `n`.
fn blocks(n: usize, per_image: usize) -> (usize, usize) {
    let per = BLOCK_TILES.div_ceil(per_image.max(1)).clamp(1, n.max(1));
    (per, n.div_ceil(per))
}

/// `x` `[n, c, h, w]` convolved with the kernels `w` `[cout, cin, 3, 3]`
/// (`c = cin`, giving `[n, cout, h, w]`), or, with `flip`, with them turned
/// 180 degrees and their channels swapped (`c = cout`, giving `[n, cin, h,
/// w]`).
///
/// A batch of one block runs its transforms and GEMMs on all threads;
/// several blocks run on all threads, each block on one.
fn convolve(
    x: &[f32],
    [n, c, h, wd]: [usize; 4],
    w: &[f32],
    [cout, cin]: [usize; 2],
    flip: bool,
) -> Vec<f32> {
    let rows = if flip { cin } else { cout };
    let hw = h * wd;
    let (per, count) = blocks(n, Tiles::new(1, h, wd).per_image());
    let one = count == 1;
    // Block `bi`'s output planes, `fill` taking each in turn.
    let block = |taps: &[f32], bi: usize, fill: &mut dyn FnMut(&Tiles, &[f32])| {
        let b0 = bi * per;
        let t = Tiles::new(per.min(n - b0), h, wd);
        let ld = t.ld();
        with_scratch(POS * c * ld, |v| {
            transform_input(&t, &x[b0 * c * hw..], c, v, one);
            with_scratch(POS * rows * ld, |m| {
                products(taps, [rows, c], v, &t, m, one);
                fill(&t, m);
            })
        })
    };
    with_scratch(rows * POS * c, |taps| {
        transform_weights(w, [cout, cin], flip, taps);
        let taps = &*taps;
        if one {
            let mut y = Vec::new();
            block(taps, 0, &mut |t, m| {
                y = filled(n * rows * hw, hw, true, |plane, out| {
                    transform_output(t, m, rows, plane, out);
                });
            });
            return y;
        }
        filled(n * rows * hw, per * rows * hw, true, |bi, out| {
            block(taps, bi, &mut |t, m| {
                for plane in 0..t.n * rows {
                    transform_output(t, m, rows, plane, out);
                }
            });
        })
    })
}

/// The forward: `x` `[n, cin, h, w]` with `w` `[cout, cin, 3, 3]`, padding
/// 1: `[n, cout, h, w]`.
pub fn forward(x: &[f32], x_dims: [usize; 4], w: &[f32], cout: usize) -> Vec<f32> {
    convolve(x, x_dims, w, [cout, x_dims[1]], false)
}

/// The input gradient `[n, cin, h, w]` from the output gradient `dy`
/// `[n, cout, h, w]` and the weights `w` `[cout, cin, 3, 3]`.
pub fn input_grad(w: &[f32], dy: &[f32], [n, cin, h, wd]: [usize; 4], cout: usize) -> Vec<f32> {
    convolve(dy, [n, cout, h, wd], w, [cout, cin], true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::flex::largest_difference;

    /// Every (input, kernel, output) index triple of a direct 3x3 "same"
    /// convolution, for the transforms' tests: the forward adds
    /// `x[xi] * k[ki]` into `y[yi]`, its adjoint `dy[yi] * k[ki]` into `dx[xi]`.
    fn each_product(
        [n, cin, h, w]: [usize; 4],
        cout: usize,
        mut f: impl FnMut(usize, usize, usize),
    ) {
        for (b, co, oy, ox) in (0..n).flat_map(|b| {
            (0..cout).flat_map(move |co| {
                (0..h).flat_map(move |oy| (0..w).map(move |ox| (b, co, oy, ox)))
            })
        }) {
            let yi = ((b * cout + co) * h + oy) * w + ox;
            for ci in 0..cin {
                for ky in 0..3 {
                    for kx in 0..3 {
                        let (iy, ix) = (oy + ky, ox + kx);
                        if iy < 1 || ix < 1 || iy > h || ix > w {
                            continue;
                        }
                        let xi = ((b * cin + ci) * h + iy - 1) * w + ix - 1;
                        f(xi, ((co * cin + ci) * 3 + ky) * 3 + kx, yi);
                    }
                }
            }
        }
    }

    fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len)
            .map(|i| (((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.0) - 1.0)
            .collect()
    }

    /// Forward and input gradient (synthetic values) against the direct
    /// convolution and its adjoint, for even and odd sizes (odd ones leave
    /// half-empty tiles), single-pixel planes and batches of several blocks.
    #[test]
    fn transforms_match_the_direct_convolution() {
        for (n, cin, cout, h, w) in [
            (2, 3, 4, 6, 8),
            (3, 5, 2, 5, 7),
            (1, 2, 3, 1, 1),
            (2, 4, 3, 2, 3),
            // Batches of several blocks (`BLOCK_TILES`), the last one short.
            (5, 2, 3, 16, 16),
            (9, 3, 2, 12, 11),
        ] {
            let x = values(n * cin * h * w, 1);
            let k = values(cout * cin * 9, 2);
            let dy = values(n * cout * h * w, 3);
            let case = format!("{n}x{cin}x{h}x{w} -> {cout}");
            let dims = [n, cin, h, w];
            let (mut want_y, mut want_dx) = (vec![0f64; dy.len()], vec![0f64; x.len()]);
            each_product(dims, cout, |xi, ki, yi| {
                want_y[yi] += x[xi] as f64 * k[ki] as f64;
                want_dx[xi] += dy[yi] as f64 * k[ki] as f64;
            });
            let f32s = |v: Vec<f64>| -> Vec<f32> { v.into_iter().map(|v| v as f32).collect() };
            let e = largest_difference(&forward(&x, dims, &k, cout), &f32s(want_y));
            assert!(e < 1e-5, "forward off by {e}, {case}");
            let dx = input_grad(&k, &dy, dims, cout);
            let e = largest_difference(&dx, &f32s(want_dx));
            assert!(e < 1e-5, "input gradient off by {e}, {case}");
        }
    }
}

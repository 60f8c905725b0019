//! The 3x3, stride-1, padding-1 convolutions of the training network by
//! Winograd's minimal filtering (Lavin and Gray, 2016): the forward and the
//! input gradient, as F(2x2, 3x3) or F(4x4, 3x3), and the weight gradient.
//!
//! Each `m x m` block of output pixels (a tile) is computed from the
//! `a x a` input block around it (`a = m + 2`) as
//! `Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A`: `a²` multiplications per input and output
//! channel pair instead of the direct convolution's `9 m²`. Over a block of
//! images, each of the `a²` positions of the transformed tiles is one GEMM,
//! `[cout, cin]` times `[cin, tiles]`, so the GEMMs do 2.25x (F(2x2)) or 4x
//! (F(4x4)) fewer multiply-adds than im2col's. F(2x2)'s coefficients are 0,
//! ±1 and ±1/2, so its results stay within a few units in the last place of
//! the direct convolution's; F(4x4)'s reach 8 and 1/24, and its results
//! differ from the direct convolution's by up to a few 1e-5 of their
//! largest value, far below what a gradient step can tell. The input
//! gradient is the same convolution of the output gradient with the kernels
//! turned 180 degrees and their channels swapped.
//!
//! [`super::conv`] takes F(4x4) for images of 8 pixels a side and more and
//! F(2x2) for 4 to 7. Alternating on the face-crop network's layers (batch
//! 16, 2 cores), F(4x4) ran the 32x32 ones 1.6x faster than the shifted GEMMs
//! (one GEMM per kernel position over a padded image copy) they replaced,
//! and the 16x16 and 8x8 ones 1.2-1.3x faster than F(2x2); on the 4x4 ones
//! F(2x2) stays ahead (one tile an image: 36 positions for 16 pixels).
//!
//! The transforms run on [`L`] tiles at once, one per SIMD lane, with `Bᵀ`
//! and `Aᵀ` written out for each [`Variant`].
//!
//! The weight gradient is the sum over tiles of `(A dY Aᵀ) ⊙ (Bᵀ d B)`,
//! one GEMM per position with the tiles as its inner dimension, brought
//! back to 3x3 by `Gᵀ · G`. [`super::conv`] takes it for F(4x4)'s layers
//! (1.4-1.6x as fast as im2col's single GEMM on the face-crop network's);
//! on the 4x4 ones F(2x2) was 0.9x im2col's, whose 16 positions write a
//! `[cout, cin]` product each from a reduction over only 64 tiles.

use rayon::prelude::*;
use std::sync::Mutex;

use super::flex::{each_chunk, filled, Fill};
use super::matmul::{matmul_rows, with_scratch};

/// Tiles transformed together: 8 `f32` fill a 256-bit vector register.
const L: usize = 8;

/// One value of each of [`L`] tiles.
type Lanes = [f32; L];

/// Which Winograd algorithm a layer runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Algorithm {
    /// F(2x2, 3x3): 16 positions per 4 output pixels.
    F2,
    /// F(4x4, 3x3): 36 positions per 16 output pixels.
    F4,
}

/// One algorithm F(m x m, 3x3): its sizes, `G`, and `Bᵀ` and `Aᵀ` as
/// functions on [`L`] tiles at once, written out so that the zero
/// coefficients cost nothing and shared sums are computed once.
trait Variant {
    /// Output tile side.
    const M: usize;
    /// Input tile side, `M + 2`.
    const A: usize;
    /// `G`, `A x 3` (rows past `A` unused).
    const G: [[f32; 3]; 6];
    /// Tiles per block of images: a block's transformed input and its
    /// products (`A²` values per tile and channel) are meant to stay in a
    /// core's L2 cache; the whole batch of the first stage at once was
    /// 16 MB of each and ran at memory speed.
    const BLOCK_TILES: usize;
    /// `o = Bᵀ d` over the first `A` entries of each. In and out through
    /// references, not arrays by value: copies of whole arrays of lanes
    /// compiled to calls to `memmove`.
    fn bt(d: [&Lanes; 6], o: [&mut Lanes; 6]);
    /// `o = Aᵀ m` over the first `A` entries of `m` and `M` of `o`.
    fn at(m: [&Lanes; 6], o: [&mut Lanes; 4]);
    /// `o = A y` over the first `M` entries of `y` and `A` of `o`: the
    /// adjoint of [`at`](Self::at), for the weight gradient.
    fn a(y: [&Lanes; 4], o: [&mut Lanes; 6]);
}

#[inline(always)]
fn add(a: &Lanes, b: &Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] + b[l])
}

#[inline(always)]
fn sub(a: &Lanes, b: &Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] - b[l])
}

/// `a + k b`.
#[inline(always)]
fn add_k(a: &Lanes, k: f32, b: &Lanes) -> Lanes {
    std::array::from_fn(|l| a[l] + k * b[l])
}

struct F2;
struct F4;

impl Variant for F2 {
    const M: usize = 2;
    const A: usize = 4;
    const G: [[f32; 3]; 6] = [
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.0, 0.0, 1.0],
        [0.0; 3],
        [0.0; 3],
    ];
    const BLOCK_TILES: usize = 256;
    /// `Bᵀ` rows: `[1 0 -1 0]`, `[0 1 1 0]`, `[0 -1 1 0]`, `[0 1 0 -1]`.
    #[inline(always)]
    fn bt(d: [&Lanes; 6], o: [&mut Lanes; 6]) {
        let [o0, o1, o2, o3, ..] = o;
        *o0 = sub(d[0], d[2]);
        *o1 = add(d[1], d[2]);
        *o2 = sub(d[2], d[1]);
        *o3 = sub(d[1], d[3]);
    }
    /// `Aᵀ` rows: `[1 1 1 0]`, `[0 1 -1 -1]`.
    #[inline(always)]
    fn at(m: [&Lanes; 6], o: [&mut Lanes; 4]) {
        let [o0, o1, ..] = o;
        *o0 = add(&add(m[0], m[1]), m[2]);
        *o1 = sub(&sub(m[1], m[2]), m[3]);
    }
    /// `A` rows: `[1 0]`, `[1 1]`, `[1 -1]`, `[0 -1]`.
    #[inline(always)]
    fn a(y: [&Lanes; 4], o: [&mut Lanes; 6]) {
        let [o0, o1, o2, o3, ..] = o;
        *o0 = *y[0];
        *o1 = add(y[0], y[1]);
        *o2 = sub(y[0], y[1]);
        *o3 = std::array::from_fn(|l| -y[1][l]);
    }
}

/// The interpolation points 0, ±1, ±2 and infinity (Lavin and Gray's).
impl Variant for F4 {
    const M: usize = 4;
    const A: usize = 6;
    const G: [[f32; 3]; 6] = [
        [1.0 / 4.0, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ];
    /// Four images of the face network's 16x16 stage: with eight, its
    /// transformed block of 128 channels was 2.7 MB, and its forwards and
    /// input gradients ran 1.03-1.21x as fast with four. The 32x32 stage
    /// ran the same with 64 or 128, and the 8x8 stage's whole batch is 64
    /// tiles.
    const BLOCK_TILES: usize = 64;
    /// `Bᵀ` rows: `[4 0 -5 0 1 0]`, `[0 -4 -4 1 1 0]`, `[0 4 -4 -1 1 0]`,
    /// `[0 -2 -1 2 1 0]`, `[0 2 -1 -2 1 0]`, `[0 4 0 -5 0 1]`.
    #[inline(always)]
    fn bt(d: [&Lanes; 6], o: [&mut Lanes; 6]) {
        let a = add_k(d[4], -4.0, d[2]);
        let b = add_k(d[3], -4.0, d[1]);
        let c = sub(d[4], d[2]);
        let e = sub(d[3], d[1]);
        let [o0, o1, o2, o3, o4, o5] = o;
        *o0 = add_k(&add_k(d[4], 4.0, d[0]), -5.0, d[2]);
        *o1 = add(&a, &b);
        *o2 = sub(&a, &b);
        *o3 = add_k(&c, 2.0, &e);
        *o4 = add_k(&c, -2.0, &e);
        *o5 = add_k(&add_k(d[5], 4.0, d[1]), -5.0, d[3]);
    }
    /// `Aᵀ` rows: `[1 1 1 1 1 0]`, `[0 1 -1 2 -2 0]`, `[0 1 1 4 4 0]`,
    /// `[0 1 -1 8 -8 1]`.
    #[inline(always)]
    fn at(m: [&Lanes; 6], o: [&mut Lanes; 4]) {
        let (s12, d12) = (add(m[1], m[2]), sub(m[1], m[2]));
        let (s34, d34) = (add(m[3], m[4]), sub(m[3], m[4]));
        let [o0, o1, o2, o3] = o;
        *o0 = add(&add(m[0], &s12), &s34);
        *o1 = add_k(&d12, 2.0, &d34);
        *o2 = add_k(&s12, 4.0, &s34);
        *o3 = add(&add_k(&d12, 8.0, &d34), m[5]);
    }
    /// `A` rows: `[1 0 0 0]`, `[1 1 1 1]`, `[1 -1 1 -1]`, `[1 2 4 8]`,
    /// `[1 -2 4 -8]`, `[0 0 0 1]`.
    #[inline(always)]
    fn a(y: [&Lanes; 4], o: [&mut Lanes; 6]) {
        let (s02, s13) = (add(y[0], y[2]), add(y[1], y[3]));
        let even = add_k(y[0], 4.0, y[2]);
        let odd = add_k(&add(y[1], y[1]), 8.0, y[3]);
        let [o0, o1, o2, o3, o4, o5] = o;
        *o0 = *y[0];
        *o1 = add(&s02, &s13);
        *o2 = sub(&s02, &s13);
        *o3 = add(&even, &odd);
        *o4 = sub(&even, &odd);
        *o5 = *y[3];
    }
}

/// How `n` images of `h x w` pixels are cut into `m x m` output tiles.
#[derive(Clone, Copy, Debug)]
struct Tiles {
    n: usize,
    h: usize,
    w: usize,
    m: usize,
    /// Tile rows and columns per image: `ceil(h / m)`, `ceil(w / m)`.
    th: usize,
    tw: usize,
}

impl Tiles {
    fn new(n: usize, h: usize, w: usize, m: usize) -> Tiles {
        Tiles {
            n,
            h,
            w,
            m,
            th: h.div_ceil(m),
            tw: w.div_ceil(m),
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
    /// At least `L - 1` past the last tile, so that the transforms move
    /// whole lanes even at the end of a row: a copy of `len` of them
    /// compiled to a call to `memcpy`, 13% of a layer's time.
    fn ld(&self) -> usize {
        let lines = (self.count() + L - 1).div_ceil(16);
        16 * (lines | 1)
    }
    /// Elements from one position of a transformed matrix (`rows` rows
    /// `ld` apart) to the next: one cache line more than its rows. With
    /// 64 or more channels `rows * ld` is a multiple of 4 KB, and the
    /// transforms, which touch all `A²` positions of a tile at once, would
    /// find them all in one L1 set.
    fn stride(&self, rows: usize) -> usize {
        rows * self.ld() + 16
    }
    /// Rows of a padded plane: one of padding above, the tiles' extent,
    /// and the rows the last tile row's input block reaches below it.
    fn padded_rows(&self) -> usize {
        self.m * self.th + 2
    }
    /// Elements of one phase row of a padded plane (see [`pad_split`]).
    fn half(&self) -> usize {
        self.tw + 1
    }
    /// Elements of one image's padded, split plane.
    fn split_plane(&self) -> usize {
        self.m * self.padded_rows() * self.half()
    }
}

/// Whether a convolution is one this module computes.
pub fn applies(kernel: [usize; 2], stride: usize, padding: usize) -> bool {
    kernel == [3, 3] && stride == 1 && padding == 1
}

/// `fn name(args) = portable;`, one or more: `name`, generic over a
/// [`Variant`] `V`, runs `portable` (an `#[inline(always)]` function with
/// the same arguments) compiled for AVX2 where the CPU has it, else as the x86-64
/// baseline compiles it, with SSE's 128-bit vectors: two instructions for
/// each operation on [`Lanes`]. Rust never fuses a multiply and an add on
/// its own, so both give the same values to the bit. Only for work that
/// stays on the calling thread: a closure handed to another function is
/// compiled apart from it, without AVX2.
macro_rules! avx2_or_portable {
    ($($(#[$doc:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) = $portable:ident;)*) => {$(
        $(#[$doc])*
        fn $name<V: Variant>($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2<V: Variant>($($arg: $ty),*) {
                    $portable::<V>($($arg),*)
                }
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2, checked just above.
                    return unsafe { avx2::<V>($($arg),*) };
                }
            }
            $portable::<V>($($arg),*)
        }
    )*};
}

/// `plane` `[h, w]`, zero-padded by one row and column before it and to
/// the tiles' extent after it, into `out` `[m][rows][tw + 1]`: padded
/// column `X` goes to phase `X % m`, index `X / m`. Split so that input
/// element `j` of the tiles of a tile row is one contiguous run for every
/// `j` (phase `j % m`, from index `j / m`).
#[inline(always)]
fn pad_split<V: Variant>(t: &Tiles, plane: &[f32], out: &mut [f32]) {
    let (m, rows, half) = (V::M, t.padded_rows(), t.half());
    out.fill(0.0);
    for (y, line) in plane.chunks_exact(t.w).enumerate() {
        let row = |phase: usize| (phase * rows + y + 1) * half;
        // F(4x4): 16 pixels at a time by a transpose in registers, pixel
        // `4 k + i` of four chunks `k` going to phase `(i + 1) % 4`; the
        // store per pixel was 40% of the input transform.
        let done = if m == 4 {
            line.len() - line.len() % 16
        } else {
            0
        };
        for (g, sixteen) in line[..done].chunks_exact(16).enumerate() {
            let k = 4 * g;
            let [p1, p2, p3, p0] = transpose4(std::array::from_fn(|q| quad(sixteen, 4 * q)));
            out[row(1) + k..][..4].copy_from_slice(&p1);
            out[row(2) + k..][..4].copy_from_slice(&p2);
            out[row(3) + k..][..4].copy_from_slice(&p3);
            out[row(0) + k + 1..][..4].copy_from_slice(&p0);
        }
        for (k, chunk) in line.chunks(m).enumerate().skip(done / m) {
            for (q, &v) in chunk.iter().enumerate() {
                // Plane column k m + q is padded column k m + q + 1.
                let x = q + 1;
                out[((x % m) * rows + y + 1) * half + k + x / m] = v;
            }
        }
    }
}

/// `out` `[pos][c][ld]` (positions [`Tiles::stride`] apart) cut into one
/// set of `pos` rows per channel, so that the channels can be written on
/// different threads.
fn rows_by_channel<'a>(
    out: &'a mut [f32],
    pos: usize,
    c: usize,
    t: &Tiles,
) -> Vec<Vec<&'a mut [f32]>> {
    let (ld, stride) = (t.ld(), t.stride(c));
    let mut rows: Vec<Vec<&mut [f32]>> = (0..c).map(|_| Vec::with_capacity(pos)).collect();
    for position in out[..pos * stride].chunks_exact_mut(stride) {
        for (ci, row) in position[..c * ld].chunks_exact_mut(ld).enumerate() {
            rows[ci].push(row);
        }
    }
    rows
}

/// `Bᵀ d B` of every tile of the channel planes `planes` (`[n, c, h, w]`)
/// into `out` `[A²][c][ld]`, the channels on all threads when `parallel`.
fn transform_input<V: Variant>(
    t: &Tiles,
    planes: &[f32],
    c: usize,
    out: &mut [f32],
    parallel: bool,
) {
    let scratch = t.n * t.split_plane();
    each_channel(
        t,
        planes,
        c,
        out,
        [scratch, V::A * V::A],
        parallel,
        input_tiles::<V>,
    );
}

/// `tiles` on each channel of the planes `planes` (`[n, c, h, w]`), its
/// rows of `out` (`[pos][c][ld]`) and `scratch` elements of scratch memory
/// each, the channels on all threads when `parallel`.
fn each_channel(
    t: &Tiles,
    planes: &[f32],
    c: usize,
    out: &mut [f32],
    [scratch, pos]: [usize; 2],
    parallel: bool,
    tiles: fn(Channel<'_, '_>),
) {
    let hw = t.h * t.w;
    let channel = |(ci, mut rows): (usize, Vec<&mut [f32]>)| {
        with_scratch(scratch, |scratch| {
            let planes = &planes[ci * hw..];
            let out = &mut rows[..];
            tiles(Channel {
                t,
                planes,
                c,
                scratch,
                out,
            });
        })
    };
    let rows = rows_by_channel(out, pos, c, t);
    if parallel {
        rows.into_par_iter().enumerate().for_each(channel);
    } else {
        rows.into_iter().enumerate().for_each(channel);
    }
}

/// One channel of a block for a tile transform ([`input_tiles`],
/// [`grad_tiles`]).
struct Channel<'a, 'b> {
    t: &'a Tiles,
    /// The channel's planes, images `c` planes apart.
    planes: &'a [f32],
    c: usize,
    /// Room for the planes padded (and split).
    scratch: &'a mut [f32],
    /// The rows of its transformed tiles, one per position.
    out: &'a mut [&'b mut [f32]],
}

avx2_or_portable! {
    /// [`transform_input`] of one channel: its planes padded and split into
    /// phases, then its tiles.
    fn input_tiles(job: Channel<'_, '_>) = input_tiles_portable;
    /// [`transform_grad`] of one channel: its planes padded to whole tiles,
    /// then its tiles.
    fn grad_tiles(job: Channel<'_, '_>) = grad_tiles_portable;
    /// The tiles of [`transform_output`]'s plane, written into `pixels`
    /// (`M th x M tw`).
    fn output_tiles(t: &Tiles, m: &[f32], rows: usize, plane: usize, pixels: &mut [f32]) =
        output_tiles_portable;
}

/// [`input_tiles`] as the x86-64 baseline compiles it.
#[inline(always)]
fn input_tiles_portable<V: Variant>(job: Channel<'_, '_>) {
    let (t, planes, c) = (job.t, job.planes, job.c);
    let (phases, out) = (job.scratch, job.out);
    let hw = t.h * t.w;
    for (b, image) in phases.chunks_exact_mut(t.split_plane()).enumerate() {
        pad_split::<V>(t, &planes[b * c * hw..][..hw], image);
    }
    let phases = &*phases;
    let (m, a) = (V::M, V::A);
    let (count, per) = (t.count(), t.per_image());
    let (rows, half, split) = (t.padded_rows(), t.half(), t.split_plane());
    // Input element (i, j) of a tile, from the tile's first element.
    let offset = |i: usize, j: usize| ((j % m) * rows + i) * half + j / m;
    let start = |tile: usize| {
        let (b, r) = (tile / per, tile % per);
        b * split + m * (r / t.tw) * half + r % t.tw
    };
    let mut d = [[[0f32; L]; 6]; 6];
    for first in (0..count).step_by(L) {
        let len = L.min(count - first);
        let s0 = start(first);
        if first % t.tw + L <= t.tw {
            // All in one tile row: each element one run of L.
            for (i, di) in d.iter_mut().enumerate().take(a) {
                for (j, dij) in di.iter_mut().enumerate().take(a) {
                    dij.copy_from_slice(&phases[s0 + offset(i, j)..][..L]);
                }
            }
        } else {
            let mut starts = [s0; L];
            for (l, s) in starts.iter_mut().enumerate().take(len).skip(1) {
                *s = start(first + l);
            }
            // Four tiles of one tile row (the 16x16 stage's groups
            // span two): each element one run of 4.
            let whole = |l0: usize| l0 + 4 <= len && starts[l0 + 3] == starts[l0] + 3;
            let runs: [bool; L / 4] = std::array::from_fn(|h| whole(4 * h));
            for (i, di) in d.iter_mut().enumerate().take(a) {
                for (j, dij) in di.iter_mut().enumerate().take(a) {
                    let o = offset(i, j);
                    for (half, run) in runs.iter().enumerate() {
                        let l0 = 4 * half;
                        if *run {
                            let src = &phases[starts[l0] + o..][..4];
                            dij[l0..l0 + 4].copy_from_slice(src);
                        } else {
                            for l in l0..l0 + 4 {
                                dij[l] = phases[starts[l] + o];
                            }
                        }
                    }
                }
            }
        }
        // d B along the rows, then Bᵀ down the columns.
        let mut db = [[[0f32; L]; 6]; 6];
        for (dbi, di) in db.iter_mut().zip(&d).take(a) {
            V::bt(di.each_ref(), dbi.each_mut());
        }
        let mut column = [[0f32; L]; 6];
        for j in 0..a {
            V::bt(std::array::from_fn(|i| &db[i][j]), column.each_mut());
            for (i, v) in column.iter().enumerate().take(a) {
                out[i * a + j][first..first + L].copy_from_slice(v);
            }
        }
    }
}

/// Elements from one position of a row of transformed kernels to the
/// next: the columns and one cache line more. The input gradient reads an
/// F(2x2) forward's kept transform transposed, one of its rows every
/// `A²` positions: at 512 channels exactly 32 KB apart without the line,
/// which put the GEMM's reads down a column into one L1 set.
fn taps_ld(cols: usize) -> usize {
    cols + 16
}

/// `G g Gᵀ` of every kernel of `w` `[cout, cin, 3, 3]` into `out`
/// `[rows][A²][cols]` (positions [`taps_ld`] apart): rows `cout` and
/// columns `cin`, or, with `flip`, the kernels turned 180 degrees with
/// rows `cin` and columns `cout` (the input gradient's).
fn transform_weights<V: Variant>(w: &[f32], channels: [usize; 2], flip: bool, out: &mut [f32]) {
    transform_weights_by::<V>(w, channels, flip, out, true);
}

/// [`transform_weights`], its whole runs of 16 or 8 columns through
/// [`gathered::kernel_runs`] where `gathers` is set and the CPU has
/// AVX-512 or AVX2.
fn transform_weights_by<V: Variant>(
    w: &[f32],
    [cout, cin]: [usize; 2],
    flip: bool,
    out: &mut [f32],
    gathers: bool,
) {
    let (a, pos) = (V::A, V::A * V::A);
    let (rows, cols) = if flip { (cin, cout) } else { (cout, cin) };
    let cs = taps_ld(cols);
    // [L] kernels at a time, one per lane, so that each transformed
    // position is stored as one run: one kernel at a time, storing `A²`
    // values `cols` apart, was 38% of an 8x8 layer's time.
    out[..rows * pos * cs]
        .par_chunks_mut(pos * cs)
        .enumerate()
        .for_each(|(r, out)| {
            let done = match gathers {
                true => gathered::kernel_runs::<V>(w, cin, [r, cols], flip, out, cs),
                false => 0,
            };
            for first in (done..cols).step_by(L) {
                let len = L.min(cols - first);
                // Each lane's kernel as one bounds-checked run of 9; lanes
                // past the last kernel repeat it and are not stored. The
                // arrays are built by `from_fn`, not zeroed and then
                // filled: zeroing them compiled to calls to `memset`.
                let kernels: [&[f32; 9]; L] = std::array::from_fn(|l| {
                    let col = first + l.min(len - 1);
                    let (co, ci) = if flip { (col, r) } else { (r, col) };
                    let at = (co * cin + ci) * 9;
                    w[at..at + 9].try_into().expect("a 3x3 kernel")
                });
                let k: [Lanes; 9] = std::array::from_fn(|t| {
                    let t = if flip { 8 - t } else { t };
                    std::array::from_fn(|l| kernels[l][t])
                });
                // G g: A x 3, then (G g) Gᵀ: A x A.
                let gg: [[Lanes; 3]; 6] = std::array::from_fn(|i| {
                    std::array::from_fn(|x| dot3(&V::G[i], [&k[x], &k[3 + x], &k[6 + x]]))
                });
                for (i, row) in gg.iter().enumerate().take(a) {
                    // All six by `from_fn`, which unrolls, so that `G`'s
                    // zeros are skipped when compiling, not tested when
                    // running.
                    let vs: [Lanes; 6] = std::array::from_fn(|j| dot3(&V::G[j], row.each_ref()));
                    for (j, v) in vs.into_iter().enumerate().take(a) {
                        let dst = &mut out[(a * i + j) * cs + first..];
                        match dst.first_chunk_mut::<L>() {
                            Some(d) if len == L => *d = v,
                            _ => store_part(dst, &v[..len]),
                        }
                    }
                }
            }
        });
}

/// The kernel transform's whole runs of columns by the CPU's gathers, where
/// it has AVX-512 or AVX2. [`transform_weights`]'s lanes are kernels 9
/// values apart (or, turned, a row of kernels apart); built one value at a
/// time, they cost more than the arithmetic on them. Gathered 16 at a time
/// with AVX-512, the transforms of the face-crop network's layers ran
/// 1.3-1.6x (F(2x2), 512 channels) and 2.2-3.6x (F(4x4)) as fast on a Zen
/// 5; 8 at a time with AVX2, 2.1-4.5x on a Zen 3 (F(2x2) at 512 channels
/// 2.3-3.2 against 8.3-9.2 ms, F(4x4) at 256 0.8-1.6 against 3.0-3.6).
mod gathered {
    use super::Variant;

    /// The whole runs of columns (16 with AVX-512, else 8 with AVX2) of
    /// row `r` (of `cols`) of [`transform_weights`](super::transform_weights)'s
    /// output `out` (its positions `cs` apart), computed by the same
    /// operations in the same order (no fused multiply-adds), so to the same
    /// bit. Returns how many columns it wrote: none where the CPU has
    /// neither.
    pub(super) fn kernel_runs<V: Variant>(
        w: &[f32],
        cin: usize,
        [r, cols]: [usize; 2],
        flip: bool,
        out: &mut [f32],
        cs: usize,
    ) -> usize {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has AVX-512F, checked just above.
                return unsafe { x86::runs16::<V>(w, cin, [r, cols], flip, out, cs) };
            }
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2, checked just above.
                return unsafe { x86::runs8::<V>(w, cin, [r, cols], flip, out, cs) };
            }
        }
        let _ = (w, cin, r, cols, flip, out, cs);
        0
    }

    #[cfg(target_arch = "x86_64")]
    mod x86 {
        use super::Variant;
        use std::arch::x86_64::*;

        /// `runs16` and `runs8`, one body for both register widths:
        /// `$v` of `$run` lanes, `$i` its integer register, and the
        /// width's intrinsics.
        macro_rules! kernel_runs {
            ($name:ident, $feature:literal, $run:literal, $v:ty, $i:ty,
             $zero:ident, $add:ident, $mul:ident, $set1:ident, $load:ident, $store:ident,
             $gather:ident) => {
                #[target_feature(enable = $feature)]
                pub(super) fn $name<V: Variant>(
                    w: &[f32],
                    cin: usize,
                    [r, cols]: [usize; 2],
                    flip: bool,
                    out: &mut [f32],
                    cs: usize,
                ) -> usize {
                    const RUN: usize = $run;
                    /// `g · x` as [`dot3`](super::super::dot3) computes it:
                    /// the products of the non-zero coefficients added to
                    /// zero in turn.
                    #[inline]
                    #[target_feature(enable = $feature)]
                    fn dot3(g: &[f32; 3], x: [$v; 3]) -> $v {
                        let mut acc = $zero();
                        for (&gk, xk) in g.iter().zip(x) {
                            if gk != 0.0 {
                                acc = $add(acc, $mul($set1(gk), xk));
                            }
                        }
                        acc
                    }
                    let a = V::A;
                    let whole = cols / RUN * RUN;
                    // The lanes' kernels are 9 values apart, or, turned, a
                    // row of kernels apart; the gathers' offsets are 32-bit.
                    let step = if flip { cin * 9 } else { 9 };
                    let fits = (RUN - 1)
                        .checked_mul(step)
                        .is_some_and(|last| i32::try_from(last).is_ok());
                    if whole == 0 || !fits {
                        return 0;
                    }
                    let lanes: [i32; RUN] = std::array::from_fn(|l| (l * step) as i32);
                    // SAFETY: `lanes` holds RUN values.
                    let offsets = unsafe { $load(lanes.as_ptr().cast::<$i>()) };
                    for first in (0..whole).step_by(RUN) {
                        let base = if flip {
                            (first * cin + r) * 9
                        } else {
                            (r * cin + first) * 9
                        };
                        // The gathers read `base + t + l step` for the taps
                        // `t` under 9 and the lanes `l` under RUN.
                        assert!(
                            base + (RUN - 1) * step + 8 < w.len(),
                            "kernels past the weights"
                        );
                        let k: [$v; 9] = std::array::from_fn(|t| {
                            let t = if flip { 8 - t } else { t };
                            // SAFETY: every value read is inside `w`
                            // (asserted above), and the CPU has the feature.
                            unsafe { $gather(w.as_ptr().add(base + t), offsets) }
                        });
                        // G g: A x 3, then (G g) Gᵀ: A x A.
                        let gg: [[$v; 3]; 6] = std::array::from_fn(|i| {
                            std::array::from_fn(|x| dot3(&V::G[i], [k[x], k[3 + x], k[6 + x]]))
                        });
                        for (i, row) in gg.iter().enumerate().take(a) {
                            let vs: [$v; 6] = std::array::from_fn(|j| dot3(&V::G[j], *row));
                            for (j, v) in vs.into_iter().enumerate().take(a) {
                                let dst = &mut out[(a * i + j) * cs + first..][..RUN];
                                // SAFETY: `dst` holds RUN values.
                                unsafe { $store(dst.as_mut_ptr(), v) };
                            }
                        }
                    }
                    whole
                }
            };
        }

        /// The gathers with their arguments in one order.
        #[inline]
        #[target_feature(enable = "avx512f")]
        unsafe fn gather16(base: *const f32, offsets: __m512i) -> __m512 {
            // SAFETY: the caller's.
            unsafe { _mm512_i32gather_ps::<4>(offsets, base) }
        }

        #[inline]
        #[target_feature(enable = "avx2")]
        unsafe fn gather8(base: *const f32, offsets: __m256i) -> __m256 {
            // SAFETY: the caller's.
            unsafe { _mm256_i32gather_ps::<4>(base, offsets) }
        }

        kernel_runs!(
            runs16,
            "avx512f",
            16,
            __m512,
            __m512i,
            _mm512_setzero_ps,
            _mm512_add_ps,
            _mm512_mul_ps,
            _mm512_set1_ps,
            _mm512_loadu_si512,
            _mm512_storeu_ps,
            gather16
        );
        kernel_runs!(
            runs8,
            "avx2",
            8,
            __m256,
            __m256i,
            _mm256_setzero_ps,
            _mm256_add_ps,
            _mm256_mul_ps,
            _mm256_set1_ps,
            _mm256_loadu_si256,
            _mm256_storeu_ps,
            gather8
        );
    }
}

/// The last, partial run of lanes. Apart from the whole runs' stores: with
/// the two merged, LLVM called `memcpy` for every store of a position.
#[cold]
#[inline(never)]
fn store_part(dst: &mut [f32], v: &[f32]) {
    dst[..v.len()].copy_from_slice(v);
}

/// `g · x` lane by lane, skipping the zero coefficients (constants where
/// it is inlined).
#[inline(always)]
fn dot3(g: &[f32; 3], x: [&Lanes; 3]) -> Lanes {
    let mut acc = [0f32; L];
    for (&gk, xk) in g.iter().zip(x) {
        if gk != 0.0 {
            acc = add_k(&acc, gk, xk);
        }
    }
    acc
}

/// F(2x2)'s `G` with its kernel turned 180 degrees is its own rows in the
/// order 3, 1, 2, 0: position `(i, j)` of a turned kernel's transform is
/// position `(FLIP_F2[i], FLIP_F2[j])` of the kernel's.
const FLIP_F2: [usize; 4] = [3, 1, 2, 0];

/// The transformed kernels a convolution's GEMMs read.
#[derive(Clone, Copy)]
enum Taps<'a> {
    /// `[rows][A²][cols]`, as [`transform_weights`] writes them.
    Rows(&'a [f32]),
    /// The forward's F(2x2) transform `[cout][16][cin]`, read as the input
    /// gradient's `[cin][16][cout]` through [`FLIP_F2`].
    Flipped(&'a [f32]),
}

/// `out[p]` `[rows, tiles] = taps[.][p]` `[rows, cols]` times `v[p]`
/// `[cols, tiles]` for every one of the `pos` positions `p` (`taps`
/// `[rows][pos][cols]`, `v` and `out` with rows `ld` and positions
/// [`Tiles::stride`] apart), each GEMM whole on one thread, the positions
/// on all threads when `parallel`.
fn products(
    taps: &Taps,
    [pos, rows, cols]: [usize; 3],
    v: &[f32],
    t: &Tiles,
    out: &mut [f32],
    parallel: bool,
) {
    let (tiles, ld, vs, ms) = (t.count(), t.ld(), t.stride(cols), t.stride(rows));
    let one = |(p, m): (usize, &mut [f32])| {
        let (a, a_strides) = match *taps {
            Taps::Rows(taps) => (&taps[p * taps_ld(cols)..], (1, pos * taps_ld(cols))),
            Taps::Flipped(taps) => {
                let q = FLIP_F2[p / F2::A] * F2::A + FLIP_F2[p % F2::A];
                (&taps[q * taps_ld(rows)..], (pos * taps_ld(rows), 1))
            }
        };
        let b = &v[p * vs..][..cols * ld];
        let none = gemm::Parallelism::None;
        let shape = [rows, tiles, cols];
        matmul_rows((m, ld), false, shape, a, a_strides, b, (1, ld), none);
    };
    each_chunk(&mut out[..pos * ms], ms, parallel, one);
}

/// Elements `at..at + 4` of `v`.
#[inline(always)]
fn quad(v: &[f32], at: usize) -> [f32; 4] {
    [v[at], v[at + 1], v[at + 2], v[at + 3]]
}

/// The 4 x 4 transpose of `r`, in registers.
#[inline(always)]
fn transpose4(r: [[f32; 4]; 4]) -> [[f32; 4]; 4] {
    let mut out = [[0f32; 4]; 4];
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::*;
        // SAFETY: SSE is part of every x86_64 CPU; each load and store
        // moves one 4-element row of `r` or `out`.
        unsafe {
            let [a, b, c, d] = r.map(|row| _mm_loadu_ps(row.as_ptr()));
            let (t0, t1) = (_mm_unpacklo_ps(a, b), _mm_unpacklo_ps(c, d));
            let (t2, t3) = (_mm_unpackhi_ps(a, b), _mm_unpackhi_ps(c, d));
            let rows = [
                _mm_movelh_ps(t0, t1),
                _mm_movehl_ps(t1, t0),
                _mm_movelh_ps(t2, t3),
                _mm_movehl_ps(t3, t2),
            ];
            for (o, v) in out.iter_mut().zip(rows) {
                _mm_storeu_ps(o.as_mut_ptr(), v);
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    for (i, o) in out.iter_mut().enumerate() {
        *o = std::array::from_fn(|j| r[j][i]);
    }
    out
}

/// `Aᵀ m A` of every tile of plane `plane` (image `plane / rows`, row
/// `plane % rows`) of `m` `[A²][rows][ld]`, written to `out` `[h, w]`.
fn transform_output<V: Variant>(t: &Tiles, m: &[f32], rows: usize, plane: usize, out: &mut Fill) {
    // The plane's tiles cover `m th x m tw` pixels, written tile by tile
    // into a scratch plane and then copied out (`Fill` only appends),
    // dropping the rows and columns past `h x w`.
    let wide = V::M * t.tw;
    with_scratch(V::M * t.th * wide, |pixels| {
        output_tiles::<V>(t, m, rows, plane, pixels);
        if wide == t.w {
            // Whole rows: one copy, not one call per row.
            out.copy(&pixels[..t.h * t.w]);
        } else {
            for line in pixels.chunks_exact(wide).take(t.h) {
                out.copy(&line[..t.w]);
            }
        }
    });
}

/// [`output_tiles`] as the x86-64 baseline compiles it.
#[inline(always)]
fn output_tiles_portable<V: Variant>(
    t: &Tiles,
    m: &[f32],
    rows: usize,
    plane: usize,
    pixels: &mut [f32],
) {
    let (mt, a) = (V::M, V::A);
    let (ld, ms, per, tw) = (t.ld(), t.stride(rows), t.per_image(), t.tw);
    let (b, r) = (plane / rows, plane % rows);
    let wide = mt * tw;
    let zero = [0f32; L];
    for first in (0..per).step_by(L) {
        let len = L.min(per - first);
        let at = r * ld + b * per + first;
        // Each tile's first pixel.
        let mut bases = [0usize; L];
        for (l, base) in bases.iter_mut().enumerate().take(len) {
            let tile = first + l;
            *base = mt * ((tile / tw) * wide + tile % tw);
        }
        // Position `p` of the group's tiles, read in place.
        let lanes = |p: usize| -> &Lanes {
            m[p * ms + at..]
                .first_chunk::<L>()
                .expect("the transformed rows hold L lanes past their last tile")
        };
        // Aᵀ down the columns, then A along the rows: y[i][j] is pixel
        // (i, j) of each tile.
        let mut s = [[[0f32; L]; 6]; 4];
        for j in 0..a {
            let [s0, s1, s2, s3] = s.each_mut();
            let column = [&mut s0[j], &mut s1[j], &mut s2[j], &mut s3[j]];
            let v = std::array::from_fn(|i| if i < a { lanes(i * a + j) } else { &zero });
            V::at(v, column);
        }
        let mut y = [[0f32; L]; 4];
        for (i, si) in s.iter().enumerate().take(mt) {
            V::at(si.each_ref(), y.each_mut());
            // Four tiles' rows at a time by a transpose in registers:
            // scattered one value at a time, LLVM also computed this
            // `Aᵀ` lane by lane, and the transform took 1.3x as long.
            let mut l0 = 0;
            if mt == 4 {
                while l0 + 4 <= len {
                    let rows = transpose4(std::array::from_fn(|j| quad(&y[j], l0)));
                    for (q, row) in rows.iter().enumerate() {
                        pixels[bases[l0 + q] + i * wide..][..4].copy_from_slice(row);
                    }
                    l0 += 4;
                }
            }
            for (l, &base) in bases.iter().enumerate().take(len).skip(l0) {
                for (j, yj) in y.iter().enumerate().take(mt) {
                    pixels[base + i * wide + j] = yj[l];
                }
            }
        }
    }
}

/// Images per block, and the blocks of a batch of `n`.
fn blocks<V: Variant>(n: usize, per_image: usize) -> (usize, usize) {
    let per = V::BLOCK_TILES.div_ceil(per_image.max(1)).clamp(1, n.max(1));
    (per, n.div_ceil(per))
}

/// `x` `[n, c, h, w]` convolved with the kernels `w` `[cout, cin, 3, 3]`
/// (`c = cin`, giving `[n, cout, h, w]`), or, with `flip`, with them turned
/// 180 degrees and their channels swapped (`c = cout`, giving `[n, cin, h,
/// w]`).
///
/// A batch of one block runs its transforms and GEMMs on all threads;
/// several blocks run on all threads, each block on one.
fn convolve<V: Variant>(
    x: &[f32],
    [n, c, h, wd]: [usize; 4],
    w: &[f32],
    [cout, cin]: [usize; 2],
    flip: bool,
) -> Vec<f32> {
    let (rows, pos) = (if flip { cin } else { cout }, V::A * V::A);
    with_scratch(rows * pos * taps_ld(c), |taps| {
        transform_weights::<V>(w, [cout, cin], flip, taps);
        convolve_taps::<V>(x, [n, c, h, wd], &Taps::Rows(taps), rows)
    })
}

/// `x` `[n, c, h, w]` convolved with the transformed kernels `taps`, giving
/// `[n, rows, h, w]`.
fn convolve_taps<V: Variant>(
    x: &[f32],
    [n, c, h, wd]: [usize; 4],
    taps: &Taps,
    rows: usize,
) -> Vec<f32> {
    let (hw, pos) = (h * wd, V::A * V::A);
    let (per, count) = blocks::<V>(n, Tiles::new(1, h, wd, V::M).per_image());
    let one = count == 1;
    // Block `bi`'s output planes, `fill` taking each in turn.
    let block = |bi: usize, fill: &mut dyn FnMut(&Tiles, &[f32])| {
        let b0 = bi * per;
        let t = Tiles::new(per.min(n - b0), h, wd, V::M);
        with_scratch(pos * t.stride(c), |v| {
            transform_input::<V>(&t, &x[b0 * c * hw..], c, v, one);
            with_scratch(pos * t.stride(rows), |m| {
                products(taps, [pos, rows, c], v, &t, m, one);
                fill(&t, m);
            })
        })
    };
    if one {
        let mut y = Vec::new();
        block(0, &mut |t, m| {
            y = filled(n * rows * hw, hw, true, |plane, out| {
                transform_output::<V>(t, m, rows, plane, out);
            });
        });
        return y;
    }
    filled(n * rows * hw, per * rows * hw, true, |bi, out| {
        block(bi, &mut |t, m| {
            for plane in 0..t.n * rows {
                transform_output::<V>(t, m, rows, plane, out);
            }
        });
    })
}

/// What a forward keeps for its input gradient: an F(2x2) layer's
/// transformed kernels `[cout][16][cin]`, which the input gradient reads
/// turned (see `FLIP_F2`) instead of transforming the kernels again. On
/// the face-crop network's 4x4 layers (512 channels) the transform is
/// 16 MB written from 9.4 MB of kernels; reading the forward's ran their
/// input gradient 1.6-1.8x as fast. F(4x4)'s `G` has no such symmetry.
pub struct Kept {
    taps: Vec<f32>,
    channels: [usize; 2],
}

/// Kept transforms' buffers, handed back when a [`Kept`] is dropped and
/// taken again by the next forward: a fresh 16 MB `Vec` per layer and step
/// was zeroed each time, and faulted in before the allocator's top pad
/// (`keep_freed_memory`); with the top pad the pool still made three 4x4
/// layers' forwards and input gradients 1.06x as fast. The transform
/// writes every element the GEMMs read, so what a reused buffer held
/// before does not matter.
static KEPT_BUFFERS: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());

/// Buffers [`KEPT_BUFFERS`] holds at most: the face-crop network keeps one
/// per 4x4 layer, three a step.
const KEPT_POOL: usize = 4;

fn kept_buffer(len: usize) -> Vec<f32> {
    let reused = KEPT_BUFFERS.lock().ok().and_then(|mut pool| {
        let fits = pool.iter().position(|b| b.capacity() >= len)?;
        Some(pool.swap_remove(fits))
    });
    match reused {
        Some(mut b) => {
            b.resize(len, 0.0);
            b
        }
        None => vec![0f32; len],
    }
}

impl Drop for Kept {
    fn drop(&mut self) {
        if let Ok(mut pool) = KEPT_BUFFERS.lock() {
            if pool.len() < KEPT_POOL {
                pool.push(std::mem::take(&mut self.taps));
            }
        }
    }
}

impl std::fmt::Debug for Kept {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [cout, cin] = self.channels;
        write!(f, "Kept(F(2x2) kernels {cout}x{cin})")
    }
}

/// The forward: `x` `[n, cin, h, w]` with `w` `[cout, cin, 3, 3]`, padding
/// 1: `[n, cout, h, w]`, and, with `keep`, what the input gradient can
/// reuse.
pub fn forward(
    alg: Algorithm,
    x: &[f32],
    x_dims: [usize; 4],
    w: &[f32],
    cout: usize,
    keep: bool,
) -> (Vec<f32>, Option<Kept>) {
    let channels = [cout, x_dims[1]];
    match alg {
        Algorithm::F2 if keep => {
            let mut taps = kept_buffer(cout * F2::A * F2::A * taps_ld(channels[1]));
            transform_weights::<F2>(w, channels, false, &mut taps);
            let y = convolve_taps::<F2>(x, x_dims, &Taps::Rows(&taps), cout);
            (y, Some(Kept { taps, channels }))
        }
        Algorithm::F2 => (convolve::<F2>(x, x_dims, w, channels, false), None),
        Algorithm::F4 => (convolve::<F4>(x, x_dims, w, channels, false), None),
    }
}

/// The input gradient `[n, cin, h, w]` from the output gradient `dy`
/// `[n, cout, h, w]` and the weights `w` `[cout, cin, 3, 3]`, or what the
/// forward kept of them where it is of these channels.
pub(crate) fn input_grad(
    alg: Algorithm,
    w: &[f32],
    kept: Option<&Kept>,
    dy: &[f32],
    [n, cin, h, wd]: [usize; 4],
    cout: usize,
) -> Vec<f32> {
    let dims = [n, cout, h, wd];
    match (alg, kept) {
        (Algorithm::F2, Some(k)) if k.channels == [cout, cin] => {
            convolve_taps::<F2>(dy, dims, &Taps::Flipped(&k.taps), cin)
        }
        (Algorithm::F2, _) => convolve::<F2>(dy, dims, w, [cout, cin], true),
        (Algorithm::F4, _) => convolve::<F4>(dy, dims, w, [cout, cin], true),
    }
}

/// `A dY Aᵀ` of every `M x M` tile of the output-gradient planes `planes`
/// (`[n, c, h, w]`) into `out` `[A²][c][ld]`, the channels on all threads:
/// the weight gradient's counterpart of [`transform_input`]. Pixels past
/// `h x w` in the last tile row and column count as zero (the forward
/// dropped them).
fn transform_grad<V: Variant>(t: &Tiles, planes: &[f32], c: usize, out: &mut [f32]) {
    // Each image's plane padded with zeros to whole tiles.
    let scratch = t.n * V::M * t.th * V::M * t.tw;
    each_channel(
        t,
        planes,
        c,
        out,
        [scratch, V::A * V::A],
        true,
        grad_tiles::<V>,
    );
}

/// [`grad_tiles`] as the x86-64 baseline compiles it.
#[inline(always)]
fn grad_tiles_portable<V: Variant>(job: Channel<'_, '_>) {
    let (t, planes, c) = (job.t, job.planes, job.c);
    let (padded, out) = (job.scratch, job.out);
    let (m, a) = (V::M, V::A);
    let (hw, count, per) = (t.h * t.w, t.count(), t.per_image());
    let wide = m * t.tw;
    let plane = m * t.th * wide;
    for (b, image) in padded.chunks_exact_mut(plane).enumerate() {
        image.fill(0.0);
        let src = &planes[b * c * hw..][..hw];
        for (dst, line) in image.chunks_exact_mut(wide).zip(src.chunks_exact(t.w)) {
            dst[..t.w].copy_from_slice(line);
        }
    }
    let start = |tile: usize| {
        let (b, r) = (tile / per, tile % per);
        b * plane + m * ((r / t.tw) * wide + r % t.tw)
    };
    let zero = [0f32; L];
    let mut y = [[[0f32; L]; 4]; 4];
    for first in (0..count).step_by(L) {
        let len = L.min(count - first);
        let mut starts = [start(first); L];
        for (l, s) in starts.iter_mut().enumerate().take(len).skip(1) {
            *s = start(first + l);
        }
        for (i, yi) in y.iter_mut().enumerate().take(m) {
            for (j, yij) in yi.iter_mut().enumerate().take(m) {
                let o = i * wide + j;
                for (v, s) in yij.iter_mut().zip(starts) {
                    *v = padded[s + o];
                }
            }
        }
        // y Aᵀ along the rows, then A down the columns.
        let mut ya = [[[0f32; L]; 6]; 4];
        let row = |i: usize| -> [&Lanes; 4] {
            std::array::from_fn(|j| if j < m { &y[i][j] } else { &zero })
        };
        for (i, yai) in ya.iter_mut().enumerate().take(m) {
            V::a(row(i), yai.each_mut());
        }
        let mut column = [[0f32; L]; 6];
        for j in 0..a {
            let down: [&Lanes; 4] = std::array::from_fn(|i| if i < m { &ya[i][j] } else { &zero });
            V::a(down, column.each_mut());
            for (i, v) in column.iter().enumerate().take(a) {
                out[i * a + j][first..first + L].copy_from_slice(v);
            }
        }
    }
}

/// Tiles per block of images in the weight gradient: the transformed input
/// and output gradient of a block (`A²` values per tile and channel each)
/// and the GEMMs' reduction over its tiles. On the face-crop network's 32x32
/// stage (four blocks of a batch of 16), 128 took about 1.5x as long and 512 or
/// 1,024 no faster; the smaller stages fit one block.
const WEIGHT_GRAD_TILES: usize = 256;

/// The weight gradient `[cout, cin, 3, 3]` from the input `x` `[n, cin, h,
/// w]` and the output gradient `dy` `[n, cout, h, w]`: per block of images,
/// `dU[p] += (A dY Aᵀ)[p] (Bᵀ d B)[p]ᵀ` over its tiles for each of the `A²`
/// positions `p` (a GEMM `[cout, tiles]` times `[tiles, cin]`), then `Gᵀ dU
/// G` per kernel. The blocks add up in a fixed order and each GEMM runs on
/// one thread, so the result does not depend on the thread count.
fn weight_grad_of<V: Variant>(
    x: &[f32],
    [n, cin, h, wd]: [usize; 4],
    dy: &[f32],
    cout: usize,
) -> Vec<f32> {
    let pos = V::A * V::A;
    let per_image = Tiles::new(1, h, wd, V::M).per_image();
    let per = WEIGHT_GRAD_TILES
        .div_ceil(per_image.max(1))
        .clamp(1, n.max(1));
    if cin == 0 || cout == 0 {
        return Vec::new();
    }
    if n == 0 {
        return vec![0f32; cout * cin * 9];
    }
    // Reused memory: the first block's GEMMs write it in full. A zeroed
    // `Vec` cost a memset of up to 9.4 MB on one thread (the Winograd
    // layers' weight gradients ran 1.03x without it).
    with_scratch(pos * cout * cin, |du| {
        weight_grad_blocks::<V>(x, [n, cin, h, wd], dy, cout, per, du);
        kernels_of_positions::<V>(du, [cout, cin])
    })
}

/// [`weight_grad_of`]'s sums over the images' blocks of `per`, each
/// position's `[cout, cin]` into `du` (`[A²][cout][cin]`), the first
/// block's written over whatever `du` held.
fn weight_grad_blocks<V: Variant>(
    x: &[f32],
    [n, cin, h, wd]: [usize; 4],
    dy: &[f32],
    cout: usize,
    per: usize,
    du: &mut [f32],
) {
    let (pos, hw) = (V::A * V::A, h * wd);
    for (bi, b0) in (0..n).step_by(per).enumerate() {
        let t = Tiles::new(per.min(n - b0), h, wd, V::M);
        let (ld, tiles) = (t.ld(), t.count());
        let (vs, gs) = (t.stride(cin), t.stride(cout));
        with_scratch(pos * vs, |v| {
            transform_input::<V>(&t, &x[b0 * cin * hw..], cin, v, true);
            with_scratch(pos * gs, |g| {
                transform_grad::<V>(&t, &dy[b0 * cout * hw..], cout, g);
                let (v, g) = (&*v, &*g);
                du.par_chunks_mut(cout * cin)
                    .enumerate()
                    .for_each(|(p, du)| {
                        let none = gemm::Parallelism::None;
                        let gp = &g[p * gs..][..cout * ld];
                        let vp = &v[p * vs..][..cin * ld];
                        let shape = [cout, cin, tiles];
                        matmul_rows((du, cin), bi > 0, shape, gp, (1, ld), vp, (ld, 1), none);
                    });
            })
        });
    }
}

/// `Gᵀ dU G` per kernel of `du` `[A²][cout][cin]`, giving `[cout, cin, 3,
/// 3]`: `dg[ky][kx] = Σ G[i][ky] dU[i][j] G[j][kx]`, [`L`] input channels at
/// a time, reading the `A²` rows of an output channel front to back (one
/// kernel at a time read them `cout cin` apart).
fn kernels_of_positions<V: Variant>(du: &[f32], [cout, cin]: [usize; 2]) -> Vec<f32> {
    let (a, pos) = (V::A, V::A * V::A);
    let mut dw = vec![0f32; cout * cin * 9];
    dw.par_chunks_mut(cin * 9).enumerate().for_each(|(co, dw)| {
        let row = |p: usize| &du[(p * cout + co) * cin..][..cin];
        for first in (0..cin).step_by(L) {
            let len = L.min(cin - first);
            // Built by `from_fn`, which unrolls: zeroed and then filled,
            // with a copy of `len` values per position, these arrays
            // compiled to calls to `memset` and `memcpy`. Lanes past the
            // last kernel repeat it and are not stored.
            let u: [Lanes; 36] = std::array::from_fn(|p| {
                if p >= pos {
                    return [0.0; L];
                }
                let r = &row(p)[first..];
                match r.first_chunk::<L>() {
                    Some(whole) if len == L => *whole,
                    _ => std::array::from_fn(|l| r[l.min(len - 1)]),
                }
            });
            let gu: [[Lanes; 6]; 3] = std::array::from_fn(|ky| {
                std::array::from_fn(|j| {
                    let mut v = [0f32; L];
                    if j < a {
                        for (i, g) in V::G.iter().enumerate().take(a) {
                            v = add_k(&v, g[ky], &u[i * a + j]);
                        }
                    }
                    v
                })
            });
            for (ky, gk) in gu.iter().enumerate() {
                for kx in 0..3 {
                    let mut acc = [0f32; L];
                    for (j, g) in V::G.iter().enumerate().take(a) {
                        acc = add_k(&acc, g[kx], &gk[j]);
                    }
                    for (l, v) in acc.iter().enumerate().take(len) {
                        dw[(first + l) * 9 + ky * 3 + kx] = *v;
                    }
                }
            }
        }
    });
    dw
}

/// The weight gradient `[cout, cin, 3, 3]` from the input `x` `[n, cin, h,
/// w]` and the output gradient `dy` `[n, cout, h, w]`.
pub(crate) fn weight_grad(
    alg: Algorithm,
    x: &[f32],
    x_dims: [usize; 4],
    dy: &[f32],
    cout: usize,
) -> Vec<f32> {
    match alg {
        Algorithm::F2 => weight_grad_of::<F2>(x, x_dims, dy, cout),
        Algorithm::F4 => weight_grad_of::<F4>(x, x_dims, dy, cout),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flex::largest_difference;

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

    /// Forward and input gradient of both algorithms (synthetic values)
    /// against the direct convolution and its adjoint, for sizes that fill
    /// the tiles and ones that leave them partly empty, single-pixel
    /// planes, tile rows shorter and longer than the [`L`] lanes, and
    /// batches of several blocks.
    #[test]
    fn transforms_match_the_direct_convolution() {
        for (n, cin, cout, h, w) in [
            (2, 3, 4, 6, 8),
            (3, 5, 2, 5, 7),
            (1, 2, 3, 1, 1),
            (2, 4, 3, 2, 3),
            (2, 3, 2, 9, 40),
            // Kernels in whole runs of `L` lanes and a partial one.
            (2, 9, 10, 6, 8),
            // And in whole runs of the gathers' 16 or 8 and a partial one.
            (1, 17, 18, 4, 5),
            (2, 33, 20, 6, 6),
            // Batches of several blocks (`BLOCK_TILES`), the last one short.
            (5, 2, 3, 16, 16),
            (9, 3, 2, 12, 11),
            (3, 2, 2, 36, 34),
        ] {
            let x = values(n * cin * h * w, 1);
            let k = values(cout * cin * 9, 2);
            let dy = values(n * cout * h * w, 3);
            let dims = [n, cin, h, w];
            let (mut want_y, mut want_dx) = (vec![0f64; dy.len()], vec![0f64; x.len()]);
            let mut want_dw = vec![0f64; k.len()];
            each_product(dims, cout, |xi, ki, yi| {
                want_y[yi] += x[xi] as f64 * k[ki] as f64;
                want_dx[xi] += dy[yi] as f64 * k[ki] as f64;
                want_dw[ki] += x[xi] as f64 * dy[yi] as f64;
            });
            let f32s = |v: &[f64]| -> Vec<f32> { v.iter().map(|&v| v as f32).collect() };
            // F(4x4)'s larger coefficients cost a few more units in the
            // last place; a wrong coefficient or index is off by O(1).
            for (alg, tolerance) in [(Algorithm::F2, 1e-5), (Algorithm::F4, 4e-5)] {
                let case = format!("{alg:?} {n}x{cin}x{h}x{w} -> {cout}");
                let (y, kept) = forward(alg, &x, dims, &k, cout, true);
                let e = largest_difference(&y, &f32s(&want_y));
                assert!(e < tolerance, "forward off by {e}, {case}");
                assert_eq!(kept.is_some(), alg == Algorithm::F2, "{case}");
                // Without a backward step to keep for: the same output.
                let (plain, none) = forward(alg, &x, dims, &k, cout, false);
                assert_eq!(plain, y, "{case}");
                assert!(none.is_none(), "{case}");
                // From the kernels, and from what the forward kept of them.
                for kept in [None, kept.as_ref()] {
                    let dx = input_grad(alg, &k, kept, &dy, dims, cout);
                    let e = largest_difference(&dx, &f32s(&want_dx));
                    let from = if kept.is_some() { "kept" } else { "kernels" };
                    assert!(
                        e < tolerance,
                        "input gradient from the {from} off by {e}, {case}"
                    );
                }
                // A kernel's gradient sums over every pixel of the batch.
                let dw = weight_grad(alg, &x, dims, &dy, cout);
                let scale = want_dw.iter().fold(1.0f64, |m, v| m.max(v.abs())) as f32;
                let e = largest_difference(&dw, &f32s(&want_dw)) / scale;
                assert!(
                    e < tolerance,
                    "weight gradient off by {e} of its largest, {case}"
                );
            }
        }
    }

    /// The tile transforms compiled for AVX2 give the portable builds'
    /// values to the bit, on tile rows shorter and longer than the lanes
    /// and planes of whole and partial tiles. On a CPU without AVX2 both
    /// are the portable build, and this test checks nothing more than
    /// `transforms_match_the_direct_convolution`.
    #[test]
    fn avx2_builds_match_the_portable_ones() {
        #[cfg(target_arch = "x86_64")]
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here: the AVX2 builds are not run");
        }
        /// One channel's tile transform.
        type Tiling = fn(Channel<'_, '_>);
        fn check<V: Variant>([n, c, h, w]: [usize; 4], seed: usize) {
            let case = format!("F({m}x{m}) {n}x{c}x{h}x{w}", m = V::M);
            let t = Tiles::new(n, h, w, V::M);
            let pos = V::A * V::A;
            let planes = values(n * c * h * w, seed);
            let (split, padded) = (t.n * t.split_plane(), t.n * V::M * t.th * V::M * t.tw);
            let run = |tiles: Tiling, scratch: usize| {
                let mut out = vec![0f32; pos * t.stride(c)];
                let mut scratch = vec![0f32; scratch];
                let rows = rows_by_channel(&mut out, pos, c, &t);
                for (ci, mut rows) in rows.into_iter().enumerate() {
                    let planes = &planes[ci * h * w..];
                    let out = &mut rows;
                    tiles(Channel {
                        t: &t,
                        planes,
                        c,
                        scratch: &mut scratch,
                        out,
                    });
                }
                out
            };
            let pairs: [(&str, Tiling, Tiling, usize); 2] = [
                ("input", input_tiles::<V>, input_tiles_portable::<V>, split),
                (
                    "output-gradient",
                    grad_tiles::<V>,
                    grad_tiles_portable::<V>,
                    padded,
                ),
            ];
            for (what, fast, portable, scratch) in pairs {
                let same = run(fast, scratch) == run(portable, scratch);
                assert!(same, "{what} transform, {case}");
            }
            let m = values(pos * t.stride(c), seed + 1);
            for plane in 0..n * c {
                let [fast, portable] = [true, false].map(|fast| {
                    let mut pixels = vec![0f32; padded / t.n];
                    match fast {
                        true => output_tiles::<V>(&t, &m, c, plane, &mut pixels),
                        false => output_tiles_portable::<V>(&t, &m, c, plane, &mut pixels),
                    }
                    pixels
                });
                assert!(
                    fast == portable,
                    "output transform of plane {plane}, {case}"
                );
            }
        }
        for (seed, dims) in [
            [2, 3, 6, 8],
            [3, 2, 5, 7],
            [1, 2, 1, 1],
            [2, 3, 9, 40],
            [3, 2, 16, 16],
        ]
        .into_iter()
        .enumerate()
        {
            check::<F2>(dims, 20 + seed);
            check::<F4>(dims, 30 + seed);
        }
    }

    /// The kernel transform through the CPU's gathers (AVX-512's, else
    /// AVX2's) gives the portable one's values to the bit, for whole runs of
    /// 16 or 8 columns, partial ones, and kernels turned. On a CPU with
    /// neither both are the portable one, and this test checks nothing more
    /// than `transforms_match_the_direct_convolution`.
    #[test]
    fn gathered_kernel_transform_matches_the_portable_one() {
        #[cfg(target_arch = "x86_64")]
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here: the gathered kernel transform is not run");
        }
        fn both<V: Variant>(k: &[f32], channels: [usize; 2], flip: bool) -> [Vec<f32>; 2] {
            let rows = if flip { channels[1] } else { channels[0] };
            let cols = if flip { channels[0] } else { channels[1] };
            let len = rows * V::A * V::A * taps_ld(cols);
            [true, false].map(|gathers| {
                let mut out = vec![0.25f32; len];
                transform_weights_by::<V>(k, channels, flip, &mut out, gathers);
                out
            })
        }
        for (seed, [cout, cin]) in [[16, 16], [40, 24], [24, 40], [17, 64], [3, 31]]
            .into_iter()
            .enumerate()
        {
            let k = values(cout * cin * 9, 10 + seed);
            for flip in [false, true] {
                let case = format!("{cout}x{cin} kernels, turned {flip}");
                let [a, b] = both::<F2>(&k, [cout, cin], flip);
                assert!(a == b, "F(2x2) {case}");
                let [a, b] = both::<F4>(&k, [cout, cin], flip);
                assert!(a == b, "F(4x4) {case}");
            }
        }
    }
}

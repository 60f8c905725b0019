//! Light augmentation of training crops, drawn from a seeded generator so a
//! run is reproducible (and a resumed run draws what the killed one would):
//!
//! - brightness: add a uniform offset in [-0.08, 0.08] (pixels in [0, 1]);
//! - contrast: scale about the crop's mean by a factor in [0.85, 1.15];
//! - shift: move the crop by whole pixels, up to 1 px for 16x40 eye crops and
//!   4 px for 128x128 face crops, repeating the edge.
//!
//! No flips: an eye crop is always a left eye (the right one is mirrored),
//! and a flip would change which eye a face crop's outputs are about.
//! Validation and test crops are never augmented.

/// SplitMix64: small, fast, and the same on every platform.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator started from `seed`.
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    /// A generator for one purpose of one epoch, independent of the others.
    pub fn derive(seed: u64, epoch: u64, stream: u64) -> Rng {
        let mut r = Rng(seed ^ 0x9e37_79b9_7f4a_7c15u64.wrapping_mul(epoch + 1));
        r.0 ^= stream.wrapping_mul(0xd1b5_4a32_d192_ed03);
        r.next_u64();
        r
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in [-m, m].
    pub fn offset(&mut self, m: i64) -> i64 {
        (self.next_u64() % (2 * m as u64 + 1)) as i64 - m
    }

    /// Shuffle `v` in place (Fisher-Yates).
    pub(crate) fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = (self.next_u64() % (i as u64 + 1)) as usize;
            v.swap(i, j);
        }
    }
}

/// Largest shift in pixels for a crop of height `h`.
pub(crate) fn max_shift(h: usize) -> i64 {
    if h <= 16 {
        1
    } else {
        4
    }
}

/// One crop's augmentation: its brightness offset, contrast factor and
/// shift, drawn in that order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Draw {
    brightness: f32,
    contrast: f32,
    shift: (i64, i64),
}

impl Draw {
    /// The next crop's draws from `rng`, for a crop of height `h`.
    pub fn new(h: usize, rng: &mut Rng) -> Draw {
        let brightness = rng.range(-0.08, 0.08);
        let contrast = rng.range(0.85, 1.15);
        let m = max_shift(h);
        let shift = (rng.offset(m), rng.offset(m));
        Draw {
            brightness,
            contrast,
            shift,
        }
    }

    /// Applies them to one crop in place: `x` is `c` planes of `h` x `w`
    /// values in [0, 1]. The same brightness, contrast and shift apply to
    /// every plane.
    pub fn apply(&self, x: &mut [f32], c: usize, h: usize, w: usize) {
        let (b, k, (dx, dy)) = (self.brightness, self.contrast, self.shift);
        let plane = h * w;
        let mut tmp = vec![0f32; plane];
        for ch in 0..c {
            let p = &mut x[ch * plane..(ch + 1) * plane];
            let mean = p.iter().sum::<f32>() / plane as f32;
            for y in 0..h {
                let sy = (y as i64 - dy).clamp(0, h as i64 - 1) as usize;
                for xx in 0..w {
                    let sx = (xx as i64 - dx).clamp(0, w as i64 - 1) as usize;
                    let v = (p[sy * w + sx] - mean) * k + mean + b;
                    tmp[y * w + xx] = v.clamp(0.0, 1.0);
                }
            }
            p.copy_from_slice(&tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_draws_and_values_stay_in_range() {
        let mut a = Rng::derive(3, 1, 0);
        let mut b = Rng::derive(3, 1, 0);
        let mut c = Rng::derive(3, 2, 0);
        let (x, y, z) = (a.next_u64(), b.next_u64(), c.next_u64());
        assert_eq!(x, y);
        assert_ne!(x, z);
        let mut img: Vec<f32> = (0..2 * 16 * 40).map(|i| (i % 40) as f32 / 40.0).collect();
        let orig = img.clone();
        Draw::new(16, &mut a).apply(&mut img, 2, 16, 40);
        assert!(img.iter().all(|v| (0.0..=1.0).contains(v)));
        assert_ne!(img, orig);
        let mut v: Vec<u32> = (0..10).collect();
        a.shuffle(&mut v);
        let mut s = v.clone();
        s.sort();
        assert_eq!(s, (0..10).collect::<Vec<_>>());
    }
}

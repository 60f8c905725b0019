//! The face stage's landmark noise, measured on real footage, so synthetic
//! landmarks carry the error the network will meet (§3.3.2 gets it by
//! running the detector on rendered frames; here the character is posed in
//! landmark space, so the detector's error is added as noise).
//!
//! Over three consecutive source pictures of a clip, a point's second
//! difference `p1 - (p0 + p2) / 2` is what smooth motion does not explain;
//! for independent noise of standard deviation `s` per coordinate its
//! variance is `1.5 s^2`. Fast motion adds to it, so the measure errs on the
//! side of more noise. Points are taken in the aligned 128x128 frame and
//! measured in units of the outer-eye-corner distance, like the NME.

use super::Noise;

/// Aligned landmarks of one face (the 128x128 template frame).
pub type Points = [[f32; 2]; 68];

/// Consecutive pictures needed before a measurement is trusted.
pub const MIN_TRIPLES: usize = 30;

/// Region of a landmark, as [`Noise::region_scale`] orders them.
fn region(i: usize) -> usize {
    match i {
        0..=16 => 0,
        17..=26 => 1,
        27..=35 => 2,
        36..=47 => 3,
        _ => 4,
    }
}

/// What a measurement found.
#[derive(Clone, Debug, PartialEq)]
pub struct Measured {
    /// The landmark noise found.
    pub noise: Noise,
    /// Triples of consecutive pictures it rests on.
    pub triples: usize,
}

/// Measure the noise over runs of consecutive distinct source pictures (one
/// run per stretch of a clip with a face in every picture). `None` when the
/// runs hold fewer than [`MIN_TRIPLES`] triples.
pub fn measure(runs: &[Vec<Points>]) -> Option<Measured> {
    let mut sq = [0f64; 5];
    let mut count = [0usize; 5];
    let mut triples = 0;
    for run in runs {
        for w in run.windows(3) {
            let iod = dist(w[1][36], w[1][45]);
            if !(iod > 1.0 && iod.is_finite()) {
                continue;
            }
            triples += 1;
            for (i, ((a, b), c)) in w[0].iter().zip(&w[1]).zip(&w[2]).enumerate() {
                for k in 0..2 {
                    let r = (b[k] as f64 - (a[k] as f64 + c[k] as f64) / 2.0) / iod;
                    sq[region(i)] += r * r;
                    count[region(i)] += 1;
                }
            }
        }
    }
    if triples < MIN_TRIPLES {
        return None;
    }
    let sigma: Vec<f64> = (0..5)
        .map(|r| (sq[r] / count[r].max(1) as f64 / 1.5).sqrt())
        .collect();
    // Mean point error of an isotropic Gaussian: sigma sqrt(pi/2), averaged
    // over the 68 points with each region's share of them.
    let per_point: f64 = (0..68).map(|i| sigma[region(i)]).sum::<f64>() / 68.0;
    let nme = per_point * (std::f64::consts::PI / 2.0).sqrt();
    // No noise at all has no shape: keep the default one.
    let region_scale = if per_point > 1e-12 {
        std::array::from_fn(|r| sigma[r] / per_point)
    } else {
        Noise::default().region_scale
    };
    Some(Measured {
        noise: Noise { nme, region_scale },
        triples,
    })
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f64 {
    let (dx, dy) = ((a[0] - b[0]) as f64, (a[1] - b[1]) as f64);
    (dx * dx + dy * dy).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::rng::Rng;

    /// A face 60 px across the eye corners drifting smoothly, with noise of
    /// `s` (px) on the mouth and `s / 2` elsewhere.
    fn run(n: usize, s: f64, seed: u64) -> Vec<Points> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|t| {
                let drift = 0.3 * t as f32;
                std::array::from_fn(|i| {
                    let base = [(i % 17) as f32 * 4.0, (i / 17) as f32 * 10.0];
                    let base = match i {
                        36 => [34.0, 50.0],
                        45 => [94.0, 50.0],
                        _ => base,
                    };
                    let k = if region(i) == 4 { s } else { s / 2.0 };
                    [
                        base[0] + drift + (rng.normal() * k) as f32,
                        base[1] + (rng.normal() * k) as f32,
                    ]
                })
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_noise_and_its_shape() {
        let m = measure(&[run(400, 1.2, 1), run(300, 1.2, 2)]).unwrap();
        assert_eq!(m.triples, 398 + 298);
        // The exact value of this noise, computed as the generator states it.
        let truth = Noise {
            nme: 0.0,
            region_scale: [0.5, 0.5, 0.5, 0.5, 1.0],
        };
        let mean = (0..68)
            .map(|i| truth.region_scale[region(i)] * 1.2)
            .sum::<f64>()
            / 68.0;
        let want = mean * (std::f64::consts::PI / 2.0).sqrt() / 60.0;
        // The two eye corners carry noise too, so the scale wobbles a little.
        assert!(
            (m.noise.nme - want).abs() < 0.08 * want,
            "{} vs {want}",
            m.noise.nme
        );
        let ratio = m.noise.region_scale[4] / m.noise.region_scale[0];
        assert!((ratio - 2.0).abs() < 0.2, "mouth/jaw {ratio}");
        // Its sigmas are the measured ones again.
        let sig = m.noise.sigmas();
        assert!((sig[60] * 60.0 - 1.2).abs() < 0.15, "{}", sig[60] * 60.0);
    }

    #[test]
    fn too_little_footage_measures_nothing() {
        assert!(measure(&[]).is_none());
        assert!(measure(&[run(20, 1.0, 3), run(10, 1.0, 4)]).is_none());
        // Noise-free smooth motion measures (almost) no noise.
        let m = measure(&[run(100, 0.0, 5)]).unwrap();
        assert!(m.noise.nme < 1e-6, "{}", m.noise.nme);
    }
}

//! The per-frame fit: the character's blendshape weights that bring its 68
//! landmarks closest to a frame's, found directly rather than by a network.
//! It is the reference the landmarks-to-weights network is measured against
//! (its landmark similarity is the floor the network can reach) and a
//! fallback solver.
//!
//! Everything happens in the 128x128 template's frame, where the similarity
//! metric (paper §4.3.3) lives. The character's neutral face, seen from the
//! front, is aligned to the template once; the same similarity carries each
//! blendshape's deltas there, so the posed character is linear in the
//! weights: `C(w) = C0 + sum_i w_i E_i`. The fit solves the bounded,
//! regularised least squares
//!
//! ```text
//! min_w  |sum_i w_i E_i - r|^2 + LAMBDA s |w|^2 + MU s sum_{(a,b) disallowed} w_a w_b
//! 0 <= w_i <= 1
//! ```
//!
//! where `r` is what the weights must explain: the frame's aligned
//! landmarks minus the character's neutral (`Reference::Character`), or
//! minus the actor's own neutral (`Reference::Actor`, expression alone), and
//! `s` is the mean of the diagonal of `E^T E`, so the two constants do not
//! depend on the character's units. `LAMBDA` keeps targets that move no
//! landmark (the eyes' look targets) at 0 and ties near-duplicate targets;
//! `MU` is the Reasonable-Array (the character's `disallowed` pairs) as a
//! penalty on both being on at once. The solver is exact coordinate descent
//! (each weight in turn set to its clamped optimum), which converges for
//! box-constrained quadratics; `SWEEPS` sweeps leave changes below 1e-4 on
//! real faces.

use anyhow::{bail, Result};

use super::similarity::{aligned, character_landmarks};
use super::Character;
use facereel_face::align::{Similarity, Template};
use facereel_face::{Point, TemplatePoint};

/// The ridge term, relative to the mean diagonal of `E^T E`. Landmark
/// noise of a fraction of a pixel turns targets that move the landmarks
/// little fully on under a weak ridge: on a real resting face (its own
/// frame as the neutral) 1e-3 gave a mean weight of 0.057 (0.22 the
/// highest target) and 0.059 of change per frame; 0.1 gives 0.014 (0.04)
/// and 0.016, with the same landmark similarity on the sample catalog
/// (12.95 px² against 12.89) and a broad smile still at 0.98. Above it the
/// fit starts to shrink real expressions (1.0: the smile at 0.57).
pub(crate) const LAMBDA: f64 = 0.1;
/// The penalty on a disallowed pair both on, relative to the same scale.
pub(crate) const MU: f64 = 2.0;
/// Coordinate-descent sweeps.
pub(crate) const SWEEPS: usize = 60;

/// The character prepared for fitting: its neutral and deltas in the
/// template's frame, and the normal equations' matrix.
#[derive(Clone, Debug)]
pub struct Fitter {
    /// The neutral face aligned to the template (68 points).
    pub neutral: Vec<TemplatePoint>,
    /// Per target, its 68 deltas in the template's frame, as 136 numbers.
    deltas: Vec<Vec<f64>>,
    /// `E^T E + LAMBDA s I + MU s P` (P: the disallowed pairs, halved each side).
    gram: Vec<Vec<f64>>,
    /// The same with `RANK_LAMBDA`: the one [`Fitter::neutral_of`] ranks
    /// frames with.
    rank_gram: Vec<Vec<f64>>,
}

impl Fitter {
    /// A fitter for character `c`, its landmarks aligned to `template`.
    pub fn new(c: &Character, template: &Template) -> Result<Fitter> {
        let n = c.blendshapes.len();
        let zero = character_landmarks(c, &vec![0.0; n])?;
        let s = Similarity::fit(&zero, &template.points())?;
        let neutral: Vec<TemplatePoint> = zero.iter().map(|p| s.apply(*p)).collect();
        // The similarity's linear part carries a delta; its shift does not.
        let deltas: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                let mut w = vec![0.0; n];
                w[i] = 1.0;
                let posed = character_landmarks(c, &w)?;
                Ok(posed
                    .iter()
                    .zip(&zero)
                    .flat_map(|(p, q)| {
                        let (dx, dy) = ((p[0] - q[0]) as f64, (p[1] - q[1]) as f64);
                        [s.a * dx - s.b * dy, s.b * dx + s.a * dy]
                    })
                    .collect())
            })
            .collect::<Result<_>>()?;
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let mut gram: Vec<Vec<f64>> = (0..n)
            .map(|i| (0..n).map(|j| dot(&deltas[i], &deltas[j])).collect())
            .collect();
        let scale = (0..n).map(|i| gram[i][i]).sum::<f64>() / n.max(1) as f64;
        if !(scale.is_finite() && scale > 0.0) {
            bail!(
                "character {}: its targets move no landmark, there is nothing to fit",
                c.name
            );
        }
        for [a, b] in &c.disallowed {
            if let (Some(i), Some(j)) = (c.index(a), c.index(b)) {
                gram[i][j] += MU * scale / 2.0;
                gram[j][i] += MU * scale / 2.0;
            }
        }
        let ridged = |lambda: f64| {
            let mut g = gram.clone();
            for (i, row) in g.iter_mut().enumerate() {
                row[i] += lambda * scale;
            }
            g
        };
        Ok(Fitter {
            neutral,
            deltas,
            gram: ridged(LAMBDA),
            rank_gram: ridged(RANK_LAMBDA),
        })
    }

    /// How many targets it fits.
    pub fn targets(&self) -> usize {
        self.deltas.len()
    }

    /// The weights that best explain `residual` (68 template-frame
    /// offsets: the frame's aligned landmarks minus a neutral).
    pub fn solve(&self, residual: &[[f32; 2]]) -> Result<Vec<f32>> {
        self.solve_with(&self.gram, residual)
    }

    fn solve_with(&self, gram: &[Vec<f64>], residual: &[[f32; 2]]) -> Result<Vec<f32>> {
        if residual.len() != self.neutral.len() {
            bail!(
                "the fit needs {} landmarks, got {}",
                self.neutral.len(),
                residual.len()
            );
        }
        if residual.iter().flatten().any(|v| !v.is_finite()) {
            bail!("the fit: a landmark is not a finite number");
        }
        let r: Vec<f64> = residual
            .iter()
            .flat_map(|p| [p[0] as f64, p[1] as f64])
            .collect();
        let b: Vec<f64> = self
            .deltas
            .iter()
            .map(|d| d.iter().zip(&r).map(|(x, y)| x * y).sum())
            .collect();
        let n = b.len();
        let mut w = vec![0.0f64; n];
        for _ in 0..SWEEPS {
            let mut moved = 0.0f64;
            for i in 0..n {
                let g = &gram[i];
                let mut rest = b[i];
                for j in 0..n {
                    if j != i {
                        rest -= g[j] * w[j];
                    }
                }
                let v = (rest / g[i]).clamp(0.0, 1.0);
                moved = moved.max((v - w[i]).abs());
                w[i] = v;
            }
            if moved < 1e-6 {
                break;
            }
        }
        Ok(w.into_iter().map(|x| x as f32).collect())
    }

    /// The weights for a frame's landmarks (image pixels), relative to the
    /// character's neutral (`None`) or to the actor's aligned neutral.
    ///
    /// The frame's alignment and the weights are found together: an
    /// expression moves the landmarks' centre and spread, so the frame is
    /// aligned again to the face the weights make, and the weights solved
    /// again, `ALIGN_ROUNDS` times.
    pub fn fit(
        &self,
        landmarks: &[Point],
        template: &Template,
        actor_neutral: Option<&[TemplatePoint]>,
    ) -> Result<Vec<f32>> {
        let mut a = aligned(landmarks, template)?;
        let base = actor_neutral.unwrap_or(&self.neutral);
        if base.len() != a.len() {
            bail!(
                "the actor's neutral has {} points, not {}",
                base.len(),
                a.len()
            );
        }
        let mut w = vec![0.0; self.targets()];
        for round in 0..ALIGN_ROUNDS {
            let r: Vec<[f32; 2]> = a
                .iter()
                .zip(base)
                .map(|(p, q)| [p.0[0] - q.0[0], p.0[1] - q.0[1]])
                .collect();
            w = self.solve(&r)?;
            if round + 1 == ALIGN_ROUNDS {
                break;
            }
            let model = self.posed(base, &w);
            let s = Similarity::fit(landmarks, &model)?;
            a = landmarks.iter().map(|p| s.apply(*p)).collect();
        }
        Ok(w)
    }

    /// `base + sum_i w_i E_i`: a face posed in the template's frame.
    pub fn posed(&self, base: &[TemplatePoint], w: &[f32]) -> Vec<TemplatePoint> {
        base.iter()
            .enumerate()
            .map(|(k, q)| {
                let (mut x, mut y) = (q.0[0] as f64, q.0[1] as f64);
                for (wi, d) in w.iter().zip(&self.deltas) {
                    if *wi != 0.0 {
                        x += *wi as f64 * d[2 * k];
                        y += *wi as f64 * d[2 * k + 1];
                    }
                }
                TemplatePoint([x as f32, y as f32])
            })
            .collect()
    }
}

/// Mean squared distance between two point sets, per point.
pub fn mean_sq(a: &[TemplatePoint], b: &[TemplatePoint]) -> f64 {
    let n = a.len().min(b.len()).max(1);
    a.iter()
        .zip(b)
        .map(|(p, q)| {
            let (dx, dy) = ((p.0[0] - q.0[0]) as f64, (p.0[1] - q.0[1]) as f64);
            dx * dx + dy * dy
        })
        .sum::<f64>()
        / n as f64
}

/// The per-point median of shapes of one length; `None` for none or for
/// shapes of different lengths.
pub fn median_shape(frames: &[&Vec<TemplatePoint>]) -> Option<Vec<TemplatePoint>> {
    let n = frames.first()?.len();
    if frames.iter().any(|f| f.len() != n) {
        return None;
    }
    let median = |mut v: Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    };
    Some(
        (0..n)
            .map(|k| {
                TemplatePoint([
                    median(frames.iter().map(|f| f[k].0[0]).collect()),
                    median(frames.iter().map(|f| f[k].0[1]).collect()),
                ])
            })
            .collect(),
    )
}

/// The ridge the neutral's estimate ranks frames with. Ranking needs the
/// fit to say how far a face is from the character's, identity included;
/// under the solver's stronger ridge the shape of a face unlike the
/// character's costs more weight than a broad smile on it (single_face's
/// estimate then picked its smiling frames).
pub(crate) const RANK_LAMBDA: f64 = 1e-3;

/// The share of an actor's frames the neutral is the median of: those the
/// fit explains with the least expression.
pub(crate) const NEUTRAL_SHARE: f64 = 0.25;

impl Fitter {
    /// An actor's neutral from their frames' aligned landmarks: the per-point
    /// median of the quarter of the frames that need the least expression
    /// (the smallest sum of fitted weights, measured from the character's
    /// neutral). The actor's own face shape adds about the same weights to
    /// every frame, so it does not change which frames those are; a take
    /// that smiles more often than not still yields the resting face, which
    /// a plain median of all frames would not. `None` for no frames.
    pub fn neutral_of(&self, frames: &[Vec<TemplatePoint>]) -> Option<Vec<TemplatePoint>> {
        let template = self.neutral.clone();
        let mut scored: Vec<(f64, &Vec<TemplatePoint>)> = frames
            .iter()
            .filter_map(|f| {
                let pts: Vec<Point> = f.iter().map(|p| p.0).collect();
                let s = Similarity::fit(&pts, &template).ok()?;
                let a: Vec<TemplatePoint> = pts.iter().map(|p| s.apply(*p)).collect();
                let r: Vec<[f32; 2]> = a
                    .iter()
                    .zip(&self.neutral)
                    .map(|(p, q)| [p.0[0] - q.0[0], p.0[1] - q.0[1]])
                    .collect();
                let w = self.solve_with(&self.rank_gram, &r).ok()?;
                Some((w.iter().map(|x| *x as f64).sum(), f))
            })
            .collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0));
        let k = ((scored.len() as f64 * NEUTRAL_SHARE).ceil() as usize).max(1);
        let keep: Vec<&Vec<TemplatePoint>> = scored.iter().take(k).map(|(_, f)| *f).collect();
        median_shape(&keep)
    }
}

/// Rounds of aligning the frame to the fitted face and solving again.
pub(crate) const ALIGN_ROUNDS: usize = 8;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::similarity::landmark_similarity;

    #[test]
    fn synthetic_the_fit_recovers_the_weights_that_posed_the_character() {
        let c = Character::default_character().unwrap();
        let tpl = Template::default_template().unwrap();
        let f = Fitter::new(&c, &tpl).unwrap();
        let n = c.blendshapes.len();
        let mut w = vec![0.0; n];
        w[c.index("jawOpen").unwrap()] = 0.7;
        w[c.index("mouthSmileLeft").unwrap()] = 0.4;
        w[c.index("browInnerUp").unwrap()] = 0.5;
        let posed = character_landmarks(&c, &w).unwrap();
        let got = f.fit(&posed, &tpl, None).unwrap();
        // Other targets may share the motion; what counts is the face they make.
        let refit = character_landmarks(&c, &got).unwrap();
        let sim = landmark_similarity(&posed, &refit, &tpl).unwrap();
        let zero = character_landmarks(&c, &vec![0.0; n]).unwrap();
        let base = landmark_similarity(&posed, &zero, &tpl).unwrap();
        assert!(sim < 0.02 * base, "fit {sim} against zero weights {base}");
        assert!(got[c.index("jawOpen").unwrap()] > 0.5, "{got:?}");
        // The neutral face fits to (near) zero weights.
        let neutral = f.fit(&zero, &tpl, None).unwrap();
        assert!(neutral.iter().all(|x| *x < 0.02), "{neutral:?}");
        assert!(got.iter().all(|x| (0.0..=1.0).contains(x)));
    }

    #[test]
    fn synthetic_an_actors_own_neutral_is_not_read_as_expression() {
        // A face shaped unlike the character (a wider mouth, higher brows),
        // at rest: relative to the character it reads as expression,
        // relative to its own neutral it does not.
        let c = Character::default_character().unwrap();
        let tpl = Template::default_template().unwrap();
        let f = Fitter::new(&c, &tpl).unwrap();
        let n = c.blendshapes.len();
        let zero = character_landmarks(&c, &vec![0.0; n]).unwrap();
        let mut own = zero.clone();
        for (i, p) in own.iter_mut().enumerate() {
            if (48..68).contains(&i) {
                p[0] *= 1.15;
            }
            if (17..27).contains(&i) {
                p[1] -= 4.0;
            }
        }
        let vs_character = f.fit(&own, &tpl, None).unwrap();
        let neutral = aligned(&own, &tpl).unwrap();
        let vs_own = f.fit(&own, &tpl, Some(&neutral)).unwrap();
        let sum = |w: &[f32]| w.iter().sum::<f32>();
        assert!(sum(&vs_character) > 0.3, "{vs_character:?}");
        assert!(sum(&vs_own) < 1e-3, "{vs_own:?}");
    }

    #[test]
    fn synthetic_the_neutral_is_the_resting_face_of_mostly_expressive_frames() {
        let c = Character::default_character().unwrap();
        let tpl = Template::default_template().unwrap();
        let f = Fitter::new(&c, &tpl).unwrap();
        let n = c.blendshapes.len();
        let jaw = c.index("jawOpen").unwrap();
        // 7 resting frames among 14 open-mouthed ones of varying strength:
        // resting is the exception, not the rule.
        let frames: Vec<Vec<TemplatePoint>> = (0..21)
            .map(|k| {
                let mut w = vec![0.0; n];
                if k % 3 != 0 {
                    w[jaw] = 0.3 + 0.03 * k as f32;
                }
                aligned(&character_landmarks(&c, &w).unwrap(), &tpl).unwrap()
            })
            .collect();
        let neutral = f.neutral_of(&frames).unwrap();
        assert!(
            mean_sq(&neutral, &f.neutral) < 1e-6,
            "{}",
            mean_sq(&neutral, &f.neutral)
        );
        assert!(f.neutral_of(&[]).is_none());
    }

    #[test]
    fn synthetic_disallowed_pairs_are_not_both_on() {
        let c = Character::default_character().unwrap();
        let tpl = Template::default_template().unwrap();
        let f = Fitter::new(&c, &tpl).unwrap();
        let Some([a, b]) = c.disallowed.first().cloned() else {
            return;
        };
        let (ia, ib) = (c.index(&a).unwrap(), c.index(&b).unwrap());
        let mut w = vec![0.0; c.blendshapes.len()];
        w[ia] = 1.0;
        w[ib] = 1.0;
        let posed = character_landmarks(&c, &w).unwrap();
        let got = f.fit(&posed, &tpl, None).unwrap();
        assert!(
            got[ia].min(got[ib]) < 0.35,
            "{a} {} and {b} {} both on",
            got[ia],
            got[ib]
        );
    }

    #[test]
    fn property_hostile_landmarks_give_an_error_or_weights_in_range() {
        let c = Character::default_character().unwrap();
        let tpl = Template::default_template().unwrap();
        let f = Fitter::new(&c, &tpl).unwrap();
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut rnd = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 20_000) as f32 / 10.0 - 1000.0
        };
        for k in 0..200 {
            let mut pts: Vec<Point> = (0..68).map(|_| [rnd(), rnd()]).collect();
            match k % 5 {
                0 => pts[k % 68][0] = f32::NAN,
                1 => pts = vec![[3.0, 3.0]; 68],
                2 => pts.truncate(60),
                3 => pts[0][1] = f32::INFINITY,
                _ => {}
            }
            if let Ok(w) = f.fit(&pts, &tpl, None) {
                assert_eq!(w.len(), f.targets());
                assert!(w.iter().all(|x| (0.0..=1.0).contains(x)), "{w:?}");
            }
        }
    }
}

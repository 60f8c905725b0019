//! The landmark-similarity metric (paper §4.3.3): how far the character's
//! expression is from the actor's. Both sets of 68 landmarks are sRT-aligned
//! to one template (the same least-squares similarity as the face stage's)
//! and the metric is the mean over the 68 points of the squared distance
//! between them, in template pixels squared (128x128 frame). Aligning each
//! set on its own removes scale, rotation and translation from either input,
//! so only the shape, the expression, counts.
//!
//! The paper renders its character and detects landmarks on the render; here
//! the character's landmarks are its 68 points posed with the weights and seen
//! from the front ([`character_landmarks`]).

use anyhow::{bail, Result};

use super::Character;
use facereel_face::align::{Similarity, Template};
use facereel_face::{Point, TemplatePoint};

/// The points aligned to the template.
pub fn aligned(points: &[Point], template: &Template) -> Result<Vec<TemplatePoint>> {
    let t = template.points();
    if points.len() != t.len() {
        bail!(
            "landmark similarity needs {} points, got {}",
            t.len(),
            points.len()
        );
    }
    if points
        .iter()
        .any(|p| !p[0].is_finite() || !p[1].is_finite())
    {
        bail!("landmark similarity: a landmark is not a finite number");
    }
    let s = Similarity::fit(points, &t)?;
    Ok(points.iter().map(|p| s.apply(*p)).collect())
}

/// Mean squared distance between `actor` and `character` after aligning each to `template`.
pub fn landmark_similarity(
    actor: &[Point],
    character: &[Point],
    template: &Template,
) -> Result<f64> {
    let a = aligned(actor, template)?;
    let c = aligned(character, template)?;
    let sum: f64 = a
        .iter()
        .zip(&c)
        .map(|(p, q)| {
            let (dx, dy) = (p.0[0] as f64 - q.0[0] as f64, p.0[1] as f64 - q.0[1] as f64);
            dx * dx + dy * dy
        })
        .sum();
    Ok(sum / a.len() as f64)
}

/// The character posed with `weights`, seen from the front: image x = x,
/// image y = -y (the image's y points down). Scale does not matter to the
/// metric, so millimetres serve as pixels.
pub fn character_landmarks(c: &Character, weights: &[f32]) -> Result<Vec<Point>> {
    Ok(c.pose(weights)?.iter().map(|p| [p[0], -p[1]]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn transform(p: &[Point], scale: f32, deg: f32, t: [f32; 2]) -> Vec<Point> {
        let (s, c) = deg.to_radians().sin_cos();
        p.iter()
            .map(|q| {
                [
                    scale * (c * q[0] - s * q[1]) + t[0],
                    scale * (s * q[0] + c * q[1]) + t[1],
                ]
            })
            .collect()
    }

    #[test]
    fn zero_for_identical_shapes_and_blind_to_similarity() {
        let tpl = Template::default_template().unwrap();
        let ch = Character::default_character().unwrap();
        let n = ch.blendshapes.len();
        let neutral = character_landmarks(&ch, &vec![0.0; n]).unwrap();
        assert!(landmark_similarity(&neutral, &neutral, &tpl).unwrap() < 1e-9);
        let mut w = vec![0.0; n];
        w[ch.index("jawOpen").unwrap()] = 0.8;
        w[ch.index("mouthSmileLeft").unwrap()] = 0.5;
        let open = character_landmarks(&ch, &w).unwrap();
        let base = landmark_similarity(&open, &neutral, &tpl).unwrap();
        assert!(base > 1.0, "a different expression scores {base}");
        // Either input moved, turned and scaled: the same value.
        for (s, deg, t) in [
            (3.0, 30.0, [400.0, -20.0]),
            (0.2, -75.0, [5.0, 9.0]),
            (1.0, 180.0, [0.0, 0.0]),
        ] {
            let a = landmark_similarity(&transform(&open, s, deg, t), &neutral, &tpl).unwrap();
            let b = landmark_similarity(&open, &transform(&neutral, s, deg, t), &tpl).unwrap();
            assert!(
                (a - base).abs() < 1e-3 * base && (b - base).abs() < 1e-3 * base,
                "{a} {b} {base}"
            );
        }
        // A stronger expression is further away.
        w[ch.index("jawOpen").unwrap()] = 1.0;
        let wider = character_landmarks(&ch, &w).unwrap();
        assert!(landmark_similarity(&wider, &neutral, &tpl).unwrap() > base);
        // Bad input is an error, not a number.
        assert!(landmark_similarity(&open[..60], &neutral, &tpl).is_err());
        let mut nan = open.clone();
        nan[3][0] = f32::NAN;
        assert!(landmark_similarity(&nan, &neutral, &tpl).is_err());
        assert!(landmark_similarity(&vec![[1.0, 1.0]; 68], &neutral, &tpl).is_err());
    }
}

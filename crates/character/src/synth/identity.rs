//! Synthetic identities: the character's neutral face reshaped the way real
//! people's neutrals differ from it, and the neutral correction the solvers
//! make at run time, so the network is trained on what it is given there.
//!
//! At run time the network sees a frame's aligned landmarks minus the
//! actor's neutral plus the character's (`l2w::solver`). That cancels the
//! actor's face shape only where the frame is seen as the neutral was: a
//! head turned away from the pose the neutral was estimated at shows the
//! shape foreshortened, and the estimate itself is off by a little. What is
//! left is what the network must learn to ignore. Each sample therefore:
//! 1. reshapes the character's neutral into an identity: per face region
//!    (jaw, each brow, nose bridge, nostrils, each eye, outer and inner
//!    lips) a scale along x and y about the region's centre and a shift,
//!    plus a small per-point offset, all Gaussian with the spreads measured
//!    on the catalog's actors ([`Identities::measure`]);
//! 2. poses that face with the sample's expression and head pose (the
//!    expression's deltas are the character's, added to the identity);
//! 3. estimates the identity's neutral as the tool would: the identity at
//!    rest, seen at the footage's mean head pose, aligned, plus the
//!    estimate's own error (per point, measured by estimating an actor's
//!    neutral twice, from alternate seconds of their footage);
//! 4. gives the network the sample minus that neutral plus the character's.
//!
//! Spreads are RMS over actors, not standard deviations: the character is
//! not an average person, and its own distance from real faces is part of
//! what the correction must cancel.

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use facereel_face::align::Similarity;
use facereel_face::TemplatePoint;

/// The regions an identity reshapes, with their iBUG points.
pub(crate) const REGIONS: [(&str, std::ops::RangeInclusive<usize>); 9] = [
    ("jaw", 0..=16),
    ("brow_right", 17..=21),
    ("brow_left", 22..=26),
    ("nose_bridge", 27..=30),
    ("nostrils", 31..=35),
    ("eye_right", 36..=41),
    ("eye_left", 42..=47),
    ("lips_outer", 48..=59),
    ("lips_inner", 60..=67),
];

/// How much one region varies across people, in the template's frame.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RegionSpread {
    /// The region (`jaw`, `left_eye`, ...).
    pub region: String,
    /// RMS of the log of the scale along x and along y.
    pub log_scale: [f64; 2],
    /// RMS of the shift of the region's centre, template px.
    pub shift: [f64; 2],
}

/// The variation of neutral faces the generator draws identities from.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Identities {
    /// Per region.
    pub regions: Vec<RegionSpread>,
    /// RMS per coordinate of what the region model leaves, template px.
    pub detail: f64,
    /// RMS per coordinate of the neutral estimate's error, template px.
    pub estimate: f64,
    /// Where the spreads came from, in words.
    pub from: String,
}

/// One actor's neutrals as measured on the catalog: over all their faces,
/// and twice more, each from every other second of their footage (where
/// there is enough of it), which tells the estimate's own error.
#[derive(Clone, Debug)]
pub struct MeasuredActor {
    /// The neutral over all their faces.
    pub neutral: Vec<TemplatePoint>,
    /// The neutrals of the two halves, where there is footage enough.
    pub halves: Option<(Vec<TemplatePoint>, Vec<TemplatePoint>)>,
}

/// Spreads without footage: what [`Identities::measure`] gives on the
/// sample catalog's two people (py-feat's clips), rounded, the two sides
/// of the face averaged.
pub fn default_identities() -> Identities {
    let r = |name: &str, s: [f64; 2], t: [f64; 2]| RegionSpread {
        region: name.into(),
        log_scale: s,
        shift: t,
    };
    Identities {
        regions: vec![
            r("jaw", [0.03, 0.01], [1.4, 0.35]),
            r("brow_right", [0.08, 0.2], [0.5, 2.2]),
            r("brow_left", [0.08, 0.2], [0.5, 2.2]),
            r("nose_bridge", [0.0, 0.05], [0.95, 0.45]),
            r("nostrils", [0.07, 0.0], [0.8, 0.85]),
            r("eye_right", [0.06, 0.49], [0.8, 2.0]),
            r("eye_left", [0.06, 0.49], [0.8, 2.0]),
            r("lips_outer", [0.2, 0.21], [0.55, 0.9]),
            r("lips_inner", [0.19, 0.0], [0.55, 0.9]),
        ],
        detail: 0.66,
        estimate: 0.75,
        from: "the default (spreads of the sample footage's two people)".into(),
    }
}

/// Regions whose extent along an axis is below this (template px, RMS about
/// the centre) get no scale along it: a near-vertical nose bridge has no
/// width to scale.
const MIN_EXTENT: f64 = 2.0;

/// Least squares of the region model on one axis: `a = ca + s (c - cc)`.
fn axis_fit(a: &[f64], c: &[f64]) -> (f64, f64, f64) {
    let n = a.len().max(1) as f64;
    let (ca, cc) = (a.iter().sum::<f64>() / n, c.iter().sum::<f64>() / n);
    let var: f64 = c.iter().map(|v| (v - cc).powi(2)).sum::<f64>() / n;
    let cov: f64 = a
        .iter()
        .zip(c)
        .map(|(x, y)| (x - ca) * (y - cc))
        .sum::<f64>()
        / n;
    let s = if var.sqrt() < MIN_EXTENT {
        1.0
    } else {
        (cov / var).clamp(0.5, 2.0)
    };
    (s, ca - cc, cc)
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

fn aligned_onto(p: &[TemplatePoint], onto: &[TemplatePoint]) -> Result<Vec<[f64; 2]>> {
    let pts: Vec<facereel_face::Point> = p.iter().map(|q| q.0).collect();
    let s = Similarity::fit(&pts, onto)?;
    Ok(pts
        .iter()
        .map(|q| {
            let t = s.apply(*q).0;
            [t[0] as f64, t[1] as f64]
        })
        .collect())
}

impl Identities {
    /// The spreads of `actors`' neutrals about `character` (its neutral in
    /// the template's frame). Without an actor, `None`; the estimate's
    /// error needs an actor with two takes, and is the default's otherwise.
    pub fn measure(
        actors: &[MeasuredActor],
        character: &[TemplatePoint],
    ) -> Result<Option<Identities>> {
        if character.len() != 68 {
            bail!(
                "the character's neutral has {} points, not 68",
                character.len()
            );
        }
        let actors: Vec<&MeasuredActor> = actors.iter().filter(|a| a.neutral.len() == 68).collect();
        if actors.is_empty() {
            return Ok(None);
        }
        let c: Vec<[f64; 2]> = character
            .iter()
            .map(|p| [p.0[0] as f64, p.0[1] as f64])
            .collect();
        let mut per_region: Vec<[Vec<f64>; 4]> = vec![Default::default(); REGIONS.len()];
        let mut detail = Vec::new();
        for a in &actors {
            let p = aligned_onto(&a.neutral, character)?;
            for (k, (_, range)) in REGIONS.iter().enumerate() {
                let idx: Vec<usize> = range.clone().collect();
                let mut model = Vec::new();
                for axis in 0..2 {
                    let av: Vec<f64> = idx.iter().map(|&i| p[i][axis]).collect();
                    let cv: Vec<f64> = idx.iter().map(|&i| c[i][axis]).collect();
                    let (s, shift, cc) = axis_fit(&av, &cv);
                    per_region[k][axis].push(s.ln());
                    per_region[k][2 + axis].push(shift);
                    model.push((s, shift, cc));
                }
                for &i in &idx {
                    for (axis, (s, shift, cc)) in model.iter().enumerate() {
                        let m = cc + shift + s * (c[i][axis] - cc);
                        detail.push(p[i][axis] - m);
                    }
                }
            }
        }
        // Two estimates from disjoint halves each differ from the truth by
        // the error of a half; their difference over sqrt 2 is that error.
        let mut errors = Vec::new();
        let mut split = 0;
        for a in &actors {
            let Some((x, y)) = a
                .halves
                .as_ref()
                .filter(|(x, y)| x.len() == 68 && y.len() == 68)
            else {
                continue;
            };
            split += 1;
            let (p, q) = (aligned_onto(x, character)?, aligned_onto(y, character)?);
            for (u, v) in p.iter().zip(&q) {
                errors.push((u[0] - v[0]) / std::f64::consts::SQRT_2);
                errors.push((u[1] - v[1]) / std::f64::consts::SQRT_2);
            }
        }
        let (estimate, est_from) = if errors.is_empty() {
            (
                default_identities().estimate,
                "the estimate's error is the default (no actor has footage enough to split)"
                    .to_string(),
            )
        } else {
            (
                rms(&errors),
                format!("the estimate's error from split footage of {split} actor(s)"),
            )
        };
        Ok(Some(Identities {
            regions: REGIONS
                .iter()
                .zip(&per_region)
                .map(|((name, _), v)| RegionSpread {
                    region: name.to_string(),
                    log_scale: [rms(&v[0]), rms(&v[1])],
                    shift: [rms(&v[2]), rms(&v[3])],
                })
                .collect(),
            detail: rms(&detail),
            estimate,
            from: format!(
                "measured on the catalog: the neutrals of {} actor(s); {est_from}",
                actors.len()
            ),
        }))
    }

    /// An identity's offsets from the character's neutral (template px, 68
    /// points) and the error of its neutral's estimate, drawn from `rng`.
    pub fn draw(
        &self,
        character: &[TemplatePoint],
        rng: &mut super::rng::Rng,
    ) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
        let mut z = || rng.normal().clamp(-2.5, 2.5);
        let mut offsets = vec![[0.0f64; 2]; character.len()];
        for (spread, (_, range)) in self.regions.iter().zip(REGIONS.iter()) {
            let idx: Vec<usize> = range.clone().filter(|&i| i < character.len()).collect();
            if idx.is_empty() {
                continue;
            }
            let n = idx.len() as f64;
            for (axis, (ls, sh)) in spread.log_scale.iter().zip(&spread.shift).enumerate() {
                let cc = idx
                    .iter()
                    .map(|&i| character[i].0[axis] as f64)
                    .sum::<f64>()
                    / n;
                let s = (ls * z()).exp();
                let t = sh * z();
                for &i in &idx {
                    offsets[i][axis] += (s - 1.0) * (character[i].0[axis] as f64 - cc) + t;
                }
            }
        }
        for o in offsets.iter_mut() {
            o[0] += self.detail * z();
            o[1] += self.detail * z();
        }
        let error = (0..character.len())
            .map(|_| [self.estimate * z(), self.estimate * z()])
            .collect();
        (offsets, error)
    }

    /// Refuse spreads that are not finite or not small enough to be faces.
    pub fn check(&self) -> Result<()> {
        let ok = |v: f64, max: f64| v.is_finite() && (0.0..=max).contains(&v);
        for r in &self.regions {
            if !(r.log_scale.iter().all(|v| ok(*v, 0.7)) && r.shift.iter().all(|v| ok(*v, 12.0))) {
                bail!(
                    "identity spread of region {} ({:?}, {:?}) is not that of a face",
                    r.region,
                    r.log_scale,
                    r.shift
                );
            }
        }
        if !(ok(self.detail, 6.0) && ok(self.estimate, 6.0)) {
            bail!(
                "identity detail {} / estimate error {} px are not those of a face",
                self.detail,
                self.estimate
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::similarity::{aligned, character_landmarks};
    use crate::Character;
    use facereel_face::align::Template;

    fn character_neutral() -> Vec<TemplatePoint> {
        let c = Character::default_character().unwrap();
        let n = c.blendshapes.len();
        aligned(
            &character_landmarks(&c, &vec![0.0; n]).unwrap(),
            &Template::default_template().unwrap(),
        )
        .unwrap()
    }

    fn apply(c: &[TemplatePoint], o: &[[f64; 2]]) -> Vec<TemplatePoint> {
        c.iter()
            .zip(o)
            .map(|(p, d)| TemplatePoint([p.0[0] + d[0] as f32, p.0[1] + d[1] as f32]))
            .collect()
    }

    #[test]
    fn synthetic_measuring_drawn_identities_gives_back_the_spreads_they_were_drawn_with() {
        let c = character_neutral();
        let draw_many = |truth: &Identities| -> Identities {
            let mut rng = crate::synth::rng::Rng::for_sample(11, 0);
            let actors: Vec<MeasuredActor> = (0..400)
                .map(|_| {
                    let (o, _) = truth.draw(&c, &mut rng);
                    MeasuredActor {
                        neutral: apply(&c, &o),
                        halves: None,
                    }
                })
                .collect();
            Identities::measure(&actors, &c).unwrap().unwrap()
        };
        // The regions' scales and shifts, without per-point detail.
        let truth = Identities {
            detail: 0.0,
            ..default_identities()
        };
        let got = draw_many(&truth);
        got.check().unwrap();
        for (g, t) in got.regions.iter().zip(&truth.regions) {
            for axis in 0..2 {
                // The Gaussians are clipped, and the similarity fit of each
                // actor onto the character moves part of one region's change
                // into the others', so what comes back is near what was put
                // in, not exact.
                let (gs, ts) = (g.log_scale[axis], t.log_scale[axis]);
                assert!(
                    gs <= ts * 1.3 + 0.03 && gs >= ts * 0.6 - 0.01,
                    "{} scale {axis}: {gs} vs {ts}",
                    t.region
                );
                let (gt, tt) = (g.shift[axis], t.shift[axis]);
                assert!(
                    gt <= tt * 1.5 + 0.2 && gt >= tt * 0.5 - 0.1,
                    "{} shift {axis}: {gt} vs {tt}",
                    t.region
                );
            }
        }
        // Scales past the fit's bounds leave a little for the detail.
        assert!(
            got.detail < 0.3 * default_identities().detail,
            "{}",
            got.detail
        );
        assert!(got.from.contains("400 actor"), "{}", got.from);
        // Per-point detail alone: the region model takes a share of it.
        let truth = Identities {
            regions: default_identities()
                .regions
                .into_iter()
                .map(|r| RegionSpread {
                    log_scale: [0.0; 2],
                    shift: [0.0; 2],
                    ..r
                })
                .collect(),
            ..default_identities()
        };
        let got = draw_many(&truth);
        assert!(
            got.detail > 0.65 * truth.detail && got.detail <= truth.detail,
            "{} vs {}",
            got.detail,
            truth.detail
        );
        // The character itself has no spread.
        let same = Identities::measure(
            &[MeasuredActor {
                neutral: c.clone(),
                halves: Some((c.clone(), c.clone())),
            }],
            &c,
        )
        .unwrap()
        .unwrap();
        assert!(same.regions.iter().all(|r| r
            .log_scale
            .iter()
            .chain(&r.shift)
            .all(|v| v.abs() < 1e-3)));
        assert!(same.detail < 1e-3 && same.estimate < 1e-3);
        assert!(Identities::measure(&[], &c).unwrap().is_none());
    }

    #[test]
    fn property_hostile_neutrals_never_give_spreads_that_are_not_faces() {
        let c = character_neutral();
        let mut rng = crate::synth::rng::Rng::for_sample(5, 5);
        for case in 0..200 {
            let k = 1 + case % 4;
            let actors: Vec<MeasuredActor> = (0..k)
                .map(|_| {
                    let neutral: Vec<TemplatePoint> = c
                        .iter()
                        .map(|p| {
                            let big = if case % 3 == 0 { 200.0 } else { 3.0 };
                            TemplatePoint([
                                p.0[0] + (big * rng.normal()) as f32,
                                p.0[1] + (big * rng.normal()) as f32,
                            ])
                        })
                        .collect();
                    MeasuredActor {
                        halves: (case % 2 == 0).then(|| (neutral.clone(), c.clone())),
                        neutral,
                    }
                })
                .collect();
            // Measuring never panics; what it gives is either refused by
            // `check` or drawable into finite offsets.
            let Ok(Some(m)) = Identities::measure(&actors, &c) else {
                continue;
            };
            if m.check().is_ok() {
                let (o, e) = m.draw(&c, &mut rng);
                assert!(o.iter().chain(&e).flatten().all(|v| v.is_finite()));
            }
        }
    }
}

//! Synthetic training data (paper §3.3.2): the character posed with random
//! expressions under natural head poses, seen by a pinhole camera, with the
//! landmark detector's error added, then sRT-aligned to the 128x128
//! template exactly as real landmarks are (`face::align`).
//!
//! Per sample, from its own random stream (seed, index), so sample i is the
//! same whatever the count:
//! 1. expression: k active targets, k uniform in 0..=5; each drawn uniformly
//!    from the targets allowed together with every one already drawn (the
//!    Reasonable-Array is never broken), weight uniform in (0, 1];
//! 2. head pose: drawn from the pose source ([`PoseSource`]), in the face
//!    stage's convention (`face::pose`: yaw > 0 toward the image's left,
//!    pitch > 0 up, roll > 0 clockwise), relative to the line of sight;
//! 3. camera ([`Camera`]): 1280x720 pinhole, focal length the image width
//!    (what `face::pose` assumes for footage), the face 450-1200 mm away and
//!    anywhere in the middle half of the picture;
//! 4. noise ([`Noise`]): per landmark, isotropic Gaussian in image pixels
//!    with a per-region scale, so that the mean point error is `nme` times
//!    the outer-eye-corner distance (NME, the 300-W measure);
//! 5. alignment: `Similarity::fit` onto `models/template68.json`;
//! 6. with identities ([`identity`]), the character's neutral is first
//!    reshaped into a person's, and what is written is what the solvers give
//!    the network at run time: the aligned points minus that person's
//!    estimated neutral plus the character's.

pub mod identity;
pub mod jitter;
pub mod rng;
pub mod write;

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

use crate::{Character, P3};
use facereel_face::align::{Similarity, Template};
use facereel_face::Point;
use rng::Rng;

/// Mixed into the seed for the identities' random stream.
const IDENTITY_STREAM: u64 = 0x1DE7_1713_5EED_0001;

/// Mixed into the seed for the measured expressions' random stream.
const EXPRESSION_STREAM: u64 = 0xE7_9E55_10E5_0002;

/// The most targets one sample has on (paper §3.3.2).
pub(crate) const MAX_ACTIVE: usize = 5;

/// Where head poses come from.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PoseSource {
    /// Poses measured by the face stage on the catalog's real footage, each
    /// drawn with equal chance (the paper's "collection of realistic head poses").
    Catalog {
        /// (yaw, pitch, roll), degrees.
        poses: Vec<[f32; 3]>,
        /// Per-axis mean and standard deviation (yaw, pitch, roll), for the manifest.
        mean: [f32; 3],
        /// See `mean`.
        std: [f32; 3],
    },
    /// Without footage: independent Gaussians per axis (degrees), clipped at 2.5 sigma.
    Default {
        /// Per-axis mean (yaw, pitch, roll).
        mean: [f32; 3],
        /// Per-axis standard deviation.
        std: [f32; 3],
    },
}

impl PoseSource {
    /// Without footage: yaw sd 12, pitch sd 8, roll sd 5 degrees about a frontal face,
    /// the spread of a seated actor talking to a camera.
    pub fn default_source() -> PoseSource {
        PoseSource::Default {
            mean: [0.0, 0.0, 0.0],
            std: [12.0, 8.0, 5.0],
        }
    }

    /// Poses drawn from these (yaw, pitch, roll) triples, as measured on footage.
    pub fn from_poses(poses: Vec<[f32; 3]>) -> Result<PoseSource> {
        if poses.is_empty() {
            bail!("no head poses to sample from");
        }
        let n = poses.len() as f64;
        let mut mean = [0f32; 3];
        let mut std = [0f32; 3];
        for k in 0..3 {
            let m = poses.iter().map(|p| p[k] as f64).sum::<f64>() / n;
            let v = poses.iter().map(|p| (p[k] as f64 - m).powi(2)).sum::<f64>() / n;
            mean[k] = m as f32;
            std[k] = v.sqrt() as f32;
        }
        Ok(PoseSource::Catalog { poses, mean, std })
    }

    fn sample(&self, rng: &mut Rng) -> [f32; 3] {
        match self {
            PoseSource::Catalog { poses, .. } => poses[rng.below(poses.len())],
            PoseSource::Default { mean, std } => {
                let mut p = [0f32; 3];
                for k in 0..3 {
                    let z = rng.normal().clamp(-2.5, 2.5);
                    p[k] = mean[k] + std[k] * z as f32;
                }
                p
            }
        }
    }
}

/// The pinhole camera and where the face is put in front of it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Camera {
    /// Picture width, pixels.
    pub width: u32,
    /// Picture height, pixels.
    pub height: u32,
    /// Focal length in pixels.
    pub focal_px: f64,
    /// Distance from the camera to the head's centre, mm: uniform in this range.
    pub distance_mm: [f64; 2],
    /// The head's centre is uniform within this share of the picture, around its centre.
    pub spread: f64,
}

impl Default for Camera {
    fn default() -> Self {
        Camera {
            width: 1280,
            height: 720,
            focal_px: 1280.0,
            distance_mm: [450.0, 1200.0],
            spread: 0.5,
        }
    }
}

/// Landmark noise shaped like the detector's error.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Noise {
    /// Mean point-to-point error over the outer-eye-corner distance (NME).
    /// `synth` measures it on the catalog's footage ([`jitter`]); the default,
    /// 0.01, is what that measure gives on the sample footage (0.006-0.011
    /// per clip). The error against hand-placed ground truth (the face
    /// stage's 0.05 goal on 300-W faces) is mostly a steady offset per face,
    /// which a network of one character cannot learn from anyway.
    pub nme: f64,
    /// Relative scale of the error per region (jaw, brows, nose, eyes, mouth):
    /// landmark detectors are least sure of the jaw line and the brows.
    pub region_scale: [f64; 5],
}

impl Default for Noise {
    fn default() -> Self {
        Noise {
            nme: 0.01,
            region_scale: [2.0, 1.4, 0.8, 0.7, 0.8],
        }
    }
}

impl Noise {
    /// Per-landmark standard deviation of each coordinate, in units of the
    /// eye-corner distance: the mean of the 68 expected distances equals
    /// `nme` (for a 2-D isotropic Gaussian the mean distance is sigma sqrt(pi/2)).
    pub(crate) fn sigmas(&self) -> Vec<f64> {
        let region = |i: usize| match i {
            0..=16 => 0,
            17..=26 => 1,
            27..=35 => 2,
            36..=47 => 3,
            _ => 4,
        };
        let raw: Vec<f64> = (0..68).map(|i| self.region_scale[region(i)]).collect();
        let mean = raw.iter().sum::<f64>() / 68.0;
        let k = self.nme / mean / (std::f64::consts::PI / 2.0).sqrt();
        raw.iter().map(|r| r * k).collect()
    }
}

/// Everything that fixes a data set besides the seed and count.
#[derive(Clone, Debug)]
pub struct Generator {
    /// The character posed.
    pub character: Character,
    /// Where head poses come from.
    pub poses: PoseSource,
    /// The camera that sees the face.
    pub camera: Camera,
    /// The landmark detector's error added.
    pub noise: Noise,
    /// The template the landmarks are aligned to.
    pub template: Template,
    /// Face-stage angle per character angle, per axis (see [`Generator::pose_gain`]).
    pub pose_gain: [f64; 3],
    allowed: Vec<Vec<bool>>,
    sigmas: Vec<f64>,
    /// Identities to draw each sample's face from, if any.
    pub identities: Option<identity::Identities>,
    /// Expressions measured on real faces (the per-frame fit's weights),
    /// which half the samples take instead of a random one, if any.
    pub expressions: Option<Vec<Vec<f32>>>,
    /// The character's neutral, frontal and aligned: what the solvers add
    /// back after taking an actor's neutral away.
    character_aligned: Vec<facereel_face::TemplatePoint>,
}

/// One synthetic sample.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// One weight per target, in the character's order.
    pub weights: Vec<f32>,
    /// Yaw, pitch, roll as drawn (degrees).
    pub pose: [f32; 3],
    /// The 68 points in image pixels (with noise), before alignment.
    pub image: Vec<Point>,
    /// The 68 points aligned to the 128x128 template: the network's input.
    pub aligned: Vec<[f32; 2]>,
}

type M3 = [[f64; 3]; 3];

fn mul(a: &M3, b: &M3) -> M3 {
    let mut o = [[0.0; 3]; 3];
    for (i, row) in o.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

fn rot_x(d: f64) -> M3 {
    let (s, c) = d.to_radians().sin_cos();
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}
fn rot_y(d: f64) -> M3 {
    let (s, c) = d.to_radians().sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}
fn rot_z(d: f64) -> M3 {
    let (s, c) = d.to_radians().sin_cos();
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// The rotation taking the optical axis onto the direction of `t` (axis z x t).
fn line_of_sight(t: [f64; 3]) -> M3 {
    let n = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
    let d = [t[0] / n, t[1] / n, t[2] / n];
    let axis = [-d[1], d[0], 0.0];
    let s = (axis[0] * axis[0] + axis[1] * axis[1]).sqrt();
    if s < 1e-12 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let k = [axis[0] / s, axis[1] / s, 0.0];
    let ang = d[2].clamp(-1.0, 1.0).acos();
    let (sn, c) = ang.sin_cos();
    let v = 1.0 - c;
    [
        [c + k[0] * k[0] * v, k[0] * k[1] * v, k[1] * sn],
        [k[1] * k[0] * v, c + k[1] * k[1] * v, -k[0] * sn],
        [-k[1] * sn, k[0] * sn, c],
    ]
}

impl Generator {
    /// A generator; refuses a noise level outside [0, 1).
    pub fn new(
        character: Character,
        poses: PoseSource,
        camera: Camera,
        noise: Noise,
    ) -> Result<Generator> {
        if !(noise.nme.is_finite() && noise.nme >= 0.0 && noise.nme < 1.0) {
            bail!("the noise level (NME) must be in [0, 1), not {}", noise.nme);
        }
        let template = Template::default_template()?;
        let allowed = character.allowed_matrix();
        let sigmas = noise.sigmas();
        let mut g = Generator {
            character,
            poses,
            camera,
            noise,
            template,
            pose_gain: [1.0; 3],
            allowed,
            sigmas,
            identities: None,
            expressions: None,
            character_aligned: Vec::new(),
        };
        g.pose_gain = g.measure_pose_gain()?;
        let n = g.character.blendshapes.len();
        g.character_aligned = crate::similarity::aligned(
            &crate::similarity::character_landmarks(&g.character, &vec![0.0; n])?,
            &g.template,
        )?;
        Ok(g)
    }

    /// Draw every sample's face from `identities` (checked first).
    pub fn with_identities(
        mut self,
        identities: Option<identity::Identities>,
    ) -> Result<Generator> {
        if let Some(i) = &identities {
            i.check()?;
        }
        self.identities = identities;
        Ok(self)
    }

    /// Let half the samples take one of `pool`'s expressions (each weight
    /// scaled by a factor in 0.8..1.2), the other half a random one.
    pub fn with_expressions(mut self, pool: Option<Vec<Vec<f32>>>) -> Result<Generator> {
        if let Some(p) = &pool {
            let n = self.character.blendshapes.len();
            if p.is_empty()
                || p.iter()
                    .any(|w| w.len() != n || w.iter().any(|v| !(0.0..=1.0).contains(v)))
            {
                bail!("measured expressions must be {n} weights in [0, 1] each");
            }
        }
        self.expressions = pool;
        Ok(self)
    }

    /// One of the measured expressions, varied, with the Reasonable-Array
    /// enforced (of a disallowed pair both on, the weaker goes).
    fn measured_expression(&self, pool: &[Vec<f32>], rng: &mut Rng) -> Vec<f32> {
        let mut w: Vec<f32> = pool[rng.below(pool.len())]
            .iter()
            .map(|v| (v * (0.8 + 0.4 * rng.unit() as f32)).clamp(0.0, 1.0))
            .collect();
        let n = w.len();
        for i in 0..n {
            for j in i + 1..n {
                if !self.allowed[i][j] && w[i] > 0.0 && w[j] > 0.0 {
                    if w[i] < w[j] {
                        w[i] = 0.0;
                    } else {
                        w[j] = 0.0;
                    }
                }
            }
        }
        w
    }

    /// A template-frame offset as a change of the character's 3-D points
    /// (x left of the face, y up; depth unchanged).
    fn to_character(&self, offsets: &[[f64; 2]]) -> Result<Vec<P3>> {
        let n = self.character.blendshapes.len();
        let zero = crate::similarity::character_landmarks(&self.character, &vec![0.0; n])?;
        let s = Similarity::fit(&zero, &self.template.points())?;
        let d = s.a * s.a + s.b * s.b;
        Ok(offsets
            .iter()
            .map(|o| {
                let (x, y) = (
                    (s.a * o[0] + s.b * o[1]) / d,
                    (-s.b * o[0] + s.a * o[1]) / d,
                );
                [x as f32, -y as f32, 0.0]
            })
            .collect())
    }

    /// The footage's mean head pose, at which an actor's neutral is seen.
    fn rest_pose(&self) -> [f32; 3] {
        match &self.poses {
            PoseSource::Catalog { mean, .. } | PoseSource::Default { mean, .. } => *mean,
        }
    }

    /// The face stage reads head pose against its own 3-D mean face
    /// (`face::pose`), whose depths differ from the character's: turned by
    /// 20 degrees, the default character reads as about 25. Poses drawn from
    /// footage are in the face stage's terms, so each axis is divided by the
    /// gain measured here (least-squares slope of the angle read against
    /// the angle put, -30..30 degrees, neutral face, 800 mm ahead): the face
    /// stage then reads a synthetic face's pose as the pose drawn.
    fn measure_pose_gain(&self) -> Result<[f64; 3]> {
        let mut gain = [1.0; 3];
        for (k, g) in gain.iter_mut().enumerate() {
            let (mut num, mut den) = (0.0, 0.0);
            for a in [-30.0f32, -20.0, -10.0, 10.0, 20.0, 30.0] {
                let mut pose = [0f32; 3];
                pose[k] = a;
                let img = self.project(&self.character.neutral, pose, [0.0, 0.0, 800.0]);
                let Some(p) =
                    facereel_face::pose::head_pose(&img, self.camera.width, self.camera.height)
                else {
                    bail!("the face stage's pose solver fails on the character");
                };
                let read = [p.yaw, p.pitch, p.roll][k] as f64;
                num += read * a as f64;
                den += (a as f64) * (a as f64);
            }
            *g = num / den;
            if !(0.5..2.0).contains(g) {
                bail!("the character's head pose reads {g:.2} times the angle put on axis {k}; its neutral face is not face-like");
            }
        }
        Ok(gain)
    }

    /// Random expression: at most five targets on, every pair allowed.
    pub fn expression(&self, rng: &mut Rng) -> Vec<f32> {
        let n = self.character.blendshapes.len();
        let mut w = vec![0f32; n];
        let k = rng.below(MAX_ACTIVE + 1);
        let mut on: Vec<usize> = Vec::with_capacity(k);
        for _ in 0..k {
            let candidates: Vec<usize> = (0..n)
                .filter(|&j| !on.contains(&j) && on.iter().all(|&i| self.allowed[i][j]))
                .collect();
            if candidates.is_empty() {
                break;
            }
            let j = candidates[rng.below(candidates.len())];
            on.push(j);
            // (0, 1]: 1 - u with u in [0, 1).
            w[j] = (1.0 - rng.unit()) as f32;
        }
        w
    }

    /// The character's points posed by `pose` at `t` (mm, camera axes), projected to pixels.
    pub fn project(&self, points: &[P3], pose: [f32; 3], t: [f64; 3]) -> Vec<Point> {
        let cam = &self.camera;
        // face::pose's convention: R = Rz(roll) Ry(yaw) Rx(-pitch) in camera
        // axes, after the turn toward the line of sight.
        let r = mul(
            &line_of_sight(t),
            &mul(
                &rot_z(pose[2] as f64),
                &mul(&rot_y(pose[0] as f64), &rot_x(-pose[1] as f64)),
            ),
        );
        points
            .iter()
            .map(|p| {
                // Character axes (x left of the face, y up, z toward the viewer)
                // to camera axes (x right, y down, z away from the camera).
                let x = [p[0] as f64, -p[1] as f64, -p[2] as f64];
                let c: Vec<f64> = (0..3)
                    .map(|i| r[i][0] * x[0] + r[i][1] * x[1] + r[i][2] * x[2] + t[i])
                    .collect();
                let z = c[2].max(1.0);
                [
                    (cam.focal_px * c[0] / z + cam.width as f64 / 2.0) as f32,
                    (cam.focal_px * c[1] / z + cam.height as f64 / 2.0) as f32,
                ]
            })
            .collect()
    }

    /// Sample `index` of the data set with seed `seed`.
    pub fn sample(&self, seed: u64, index: u64) -> Result<Sample> {
        let mut rng = Rng::for_sample(seed, index);
        let mut weights = self.expression(&mut rng);
        if let Some(pool) = &self.expressions {
            // Its own stream too, so the rest of the sample is unchanged.
            let mut erng = Rng::for_sample(seed ^ EXPRESSION_STREAM, index);
            if erng.unit() < 0.5 {
                weights = self.measured_expression(pool, &mut erng);
            }
        }
        let pose = self.poses.sample(&mut rng);
        let put = [0, 1, 2].map(|k| (pose[k] as f64 / self.pose_gain[k]) as f32);
        let cam = &self.camera;
        let z = cam.distance_mm[0] + (cam.distance_mm[1] - cam.distance_mm[0]) * rng.unit();
        let off = |size: u32, rng: &mut Rng| {
            (rng.unit() - 0.5) * cam.spread * size as f64 * z / cam.focal_px
        };
        let t = [off(cam.width, &mut rng), off(cam.height, &mut rng), z];
        let mut points = self.character.pose(&weights)?;
        // The identity draws from its own stream, so a set without
        // identities is the same as before they existed.
        let person = match &self.identities {
            Some(ids) => {
                let mut irng = Rng::for_sample(seed ^ IDENTITY_STREAM, index);
                let (offsets, error) = ids.draw(&self.character_aligned, &mut irng);
                let shift = self.to_character(&offsets)?;
                for (p, d) in points.iter_mut().zip(&shift) {
                    p[0] += d[0];
                    p[1] += d[1];
                }
                Some((shift, error))
            }
            None => None,
        };
        let mut image = self.project(&points, put, t);
        let iod = {
            let (a, b) = (image[36], image[45]);
            ((a[0] - b[0]) as f64).hypot((a[1] - b[1]) as f64)
        };
        for (p, s) in image.iter_mut().zip(&self.sigmas) {
            p[0] += (rng.normal() * s * iod) as f32;
            p[1] += (rng.normal() * s * iod) as f32;
        }
        let tpl = self.template.points();
        let sim = Similarity::fit(&image, &tpl)?;
        let mut aligned: Vec<[f32; 2]> = image.iter().map(|p| sim.apply(*p).0).collect();
        if let Some((shift, error)) = person {
            // The person's neutral as the tool estimates it: at rest, at the
            // footage's mean pose, straight ahead, with the estimate's error.
            let rest: Vec<P3> = self
                .character
                .neutral
                .iter()
                .zip(&shift)
                .map(|(p, d)| [p[0] + d[0], p[1] + d[1], p[2]])
                .collect();
            let rp = self.rest_pose();
            let put_rest = [0, 1, 2].map(|k| (rp[k] as f64 / self.pose_gain[k]) as f32);
            let mid = (cam.distance_mm[0] + cam.distance_mm[1]) / 2.0;
            let seen = self.project(&rest, put_rest, [0.0, 0.0, mid]);
            let rs = Similarity::fit(&seen, &tpl)?;
            for (k, a) in aligned.iter_mut().enumerate() {
                let n = rs.apply(seen[k]).0;
                let c = self.character_aligned[k].0;
                a[0] += c[0] - (n[0] + error[k][0] as f32);
                a[1] += c[1] - (n[1] + error[k][1] as f32);
            }
        }
        Ok(Sample {
            weights,
            pose,
            image,
            aligned,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn generator(nme: f64) -> Generator {
        let noise = Noise {
            nme,
            ..Noise::default()
        };
        Generator::new(
            Character::default_character().unwrap(),
            PoseSource::default_source(),
            Camera::default(),
            noise,
        )
        .unwrap()
    }

    #[test]
    fn expressions_keep_the_five_active_rule_and_the_reasonable_array() {
        let g = generator(0.05);
        let m = g.character.allowed_matrix();
        let mut counts = [0usize; MAX_ACTIVE + 1];
        let mut broke_if_unchecked = 0;
        for seed in 0..40u64 {
            for i in 0..250u64 {
                let w = g.expression(&mut Rng::for_sample(seed, i));
                let on: Vec<usize> = (0..w.len()).filter(|&j| w[j] > 0.0).collect();
                assert!(on.len() <= MAX_ACTIVE, "{on:?}");
                counts[on.len()] += 1;
                for &j in &on {
                    assert!(w[j] > 0.0 && w[j] <= 1.0);
                }
                for (a, &i) in on.iter().enumerate() {
                    for &j in &on[a + 1..] {
                        assert!(
                            m[i][j],
                            "{} with {}",
                            g.character.blendshapes[i].name, g.character.blendshapes[j].name
                        );
                    }
                }
                assert!(w.iter().all(|v| *v >= 0.0 && *v <= 1.0));
                // Drawing the same number of targets with no check would break it
                // this often, so the check above is not vacuous.
                let mut r = Rng::for_sample(seed + 1000, i);
                let pick: Vec<usize> = (0..on.len()).map(|_| r.below(w.len())).collect();
                if pick
                    .iter()
                    .enumerate()
                    .any(|(a, &i)| pick[a + 1..].iter().any(|&j| !m[i][j]))
                {
                    broke_if_unchecked += 1;
                }
            }
        }
        // Every count from 0 to 5 occurs, about equally.
        assert!(counts.iter().all(|&c| c > 1400), "{counts:?}");
        assert!(broke_if_unchecked > 100, "{broke_if_unchecked}");
    }

    fn mean_sq(a: &[[f32; 2]], b: &[[f32; 2]]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(p, q)| ((p[0] - q[0]) as f64).powi(2) + ((p[1] - q[1]) as f64).powi(2))
            .sum::<f64>()
            / a.len() as f64
    }

    #[test]
    fn synthetic_an_identity_drawn_in_the_template_frame_is_that_shape_on_the_character() {
        let g = generator(0.0);
        let ids = identity::default_identities();
        let c: Vec<[f32; 2]> = g.character_aligned.iter().map(|p| p.0).collect();
        for i in 0..20 {
            let (o, _) = ids.draw(&g.character_aligned, &mut Rng::for_sample(9, i));
            let want: Vec<[f32; 2]> = c
                .iter()
                .zip(&o)
                .map(|(p, d)| [p[0] + d[0] as f32, p[1] + d[1] as f32])
                .collect();
            let shift = g.to_character(&o).unwrap();
            let person: Vec<Point> = crate::similarity::character_landmarks(
                &g.character,
                &vec![0.0; g.character.blendshapes.len()],
            )
            .unwrap()
            .iter()
            .zip(&shift)
            // character_landmarks is (x, -y) of the 3-D points.
            .map(|(p, d)| [p[0] + d[0], p[1] - d[1]])
            .collect();
            let seen: Vec<[f32; 2]> = crate::similarity::aligned(&person, &g.template)
                .unwrap()
                .iter()
                .map(|p| p.0)
                .collect();
            // Both aligned to the template: the alignment takes out any
            // overall shift, turn and scale of the offsets.
            let want: Vec<[f32; 2]> = crate::similarity::aligned(&want, &g.template)
                .unwrap()
                .iter()
                .map(|p| p.0)
                .collect();
            let (got, apart) = (mean_sq(&seen, &want), mean_sq(&c, &want));
            assert!(got < 0.01 * apart, "{got} vs {apart}");
        }
    }

    #[test]
    fn synthetic_the_neutral_correction_cancels_most_of_an_identity_and_leaves_a_residual() {
        let plain = generator(0.0);
        let exact = identity::Identities {
            estimate: 0.0,
            ..identity::default_identities()
        };
        let with = |ids: identity::Identities| generator(0.0).with_identities(Some(ids)).unwrap();
        let (g, g_exact) = (with(identity::default_identities()), with(exact));
        let (mut raw, mut corrected, mut exact_corrected) = (0.0, 0.0, 0.0);
        for i in 0..400 {
            let (s, e, p) = (
                g.sample(3, i).unwrap(),
                g_exact.sample(3, i).unwrap(),
                plain.sample(3, i).unwrap(),
            );
            // The identity draws from its own stream: expression and pose
            // are the plain set's.
            assert_eq!((&s.weights, s.pose), (&p.weights, p.pose));
            let sim = Similarity::fit(&s.image, &g.template.points()).unwrap();
            let person: Vec<[f32; 2]> = s.image.iter().map(|q| sim.apply(*q).0).collect();
            raw += mean_sq(&person, &p.aligned);
            corrected += mean_sq(&s.aligned, &p.aligned);
            exact_corrected += mean_sq(&e.aligned, &p.aligned);
        }
        eprintln!("identity vs the character's face: {raw:.1}, corrected {corrected:.1}, with an exact neutral {exact_corrected:.1}");
        // An exact neutral leaves only what the head's turn makes of the
        // face shape; the estimate's error adds its own.
        assert!(exact_corrected < 0.25 * raw, "{exact_corrected} vs {raw}");
        assert!(exact_corrected > 0.0 && corrected > exact_corrected);
        assert!(corrected < 0.6 * raw, "{corrected} vs {raw}");
        // Off, the samples are the plain ones, byte for byte.
        let off = generator(0.0).with_identities(None).unwrap();
        assert_eq!(off.sample(3, 7).unwrap(), plain.sample(3, 7).unwrap());
    }

    #[test]
    fn synthetic_measured_expressions_fill_half_the_samples_within_the_reasonable_array() {
        let plain = generator(0.0);
        let n = plain.character.blendshapes.len();
        let m = plain.character.allowed_matrix();
        // A pool whose expressions break the Reasonable-Array on purpose:
        // every target at 0.5.
        let pool = vec![vec![0.5f32; n], {
            let mut w = vec![0.0f32; n];
            w[plain.character.index("jawOpen").unwrap()] = 0.9;
            w
        }];
        let g = generator(0.0).with_expressions(Some(pool.clone())).unwrap();
        let mut taken = 0;
        for i in 0..400u64 {
            let (s, p) = (g.sample(4, i).unwrap(), plain.sample(4, i).unwrap());
            assert_eq!(s.pose, p.pose);
            let on: Vec<usize> = (0..n).filter(|&j| s.weights[j] > 0.0).collect();
            for (a, &x) in on.iter().enumerate() {
                for &y in &on[a + 1..] {
                    assert!(m[x][y], "sample {i}: a disallowed pair on");
                }
            }
            if s.weights != p.weights {
                taken += 1;
                // From the pool, each weight scaled by 0.8..1.2 (or dropped
                // for the Reasonable-Array).
                assert!(
                    pool.iter().any(|q| q.iter().zip(&s.weights).all(|(a, b)| {
                        *b == 0.0 || (*b >= 0.8 * a - 1e-6 && *b <= 1.2 * a + 1e-6)
                    })),
                    "sample {i}: {:?}",
                    s.weights
                );
            }
        }
        assert!((160..240).contains(&taken), "{taken} of 400");
        for bad in [
            vec![],
            vec![vec![0.5; n - 1]],
            vec![vec![1.5; n]],
            vec![vec![f32::NAN; n]],
        ] {
            assert!(generator(0.0).with_expressions(Some(bad)).is_err());
        }
    }

    #[test]
    fn samples_are_reproducible_and_independent_of_each_other() {
        let g = generator(0.05);
        let a = g.sample(7, 123).unwrap();
        assert_eq!(a, g.sample(7, 123).unwrap());
        assert_ne!(a, g.sample(8, 123).unwrap());
        assert_ne!(a, g.sample(7, 124).unwrap());
    }

    #[test]
    fn a_posed_frontal_character_is_read_back_with_its_pose() {
        // The face stage's pose solver, given the projected neutral character,
        // reads the pose the generator drew (after the per-axis gain: its 3-D
        // model is not the character's), in the same sign convention.
        let g = generator(0.0);
        let n = g.character.neutral.clone();
        for pose in [
            [0.0, 0.0, 0.0],
            [20.0, 0.0, 0.0],
            [0.0, 15.0, 0.0],
            [0.0, 0.0, 12.0],
            [-15.0, -10.0, 6.0],
        ] {
            for t in [[0.0, 0.0, 800.0], [150.0, -90.0, 700.0]] {
                let put = [0, 1, 2].map(|k| (pose[k] as f64 / g.pose_gain[k]) as f32);
                let img = g.project(&n, put, t);
                let p = facereel_face::pose::head_pose(&img, 1280, 720).unwrap();
                let got = [p.yaw, p.pitch, p.roll];
                for k in 0..3 {
                    // Single axes come back within 1-2 degrees; mixed ones couple a little more.
                    assert!(
                        (got[k] - pose[k]).abs() < 3.0,
                        "wanted {pose:?} at {t:?}, read {got:?}"
                    );
                }
                // The signs are the face stage's even without the gain.
                let raw =
                    facereel_face::pose::head_pose(&g.project(&n, pose, t), 1280, 720).unwrap();
                for (k, r) in [raw.yaw, raw.pitch, raw.roll].iter().enumerate() {
                    assert!(
                        pose[k] == 0.0 || r.signum() == pose[k].signum(),
                        "{pose:?} read {raw:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn noise_has_the_stated_size_and_alignment_matches_the_template() {
        let g = generator(0.0);
        let neutral = g.project(&g.character.neutral, [0.0; 3], [0.0, 0.0, 800.0]);
        // Without noise and pose, the neutral face aligns onto the template
        // (its x and y are the template's; perspective on its depth adds a little).
        let s = g.sample(1, 0).unwrap();
        assert_eq!(s.aligned.len(), 68);
        let sim = Similarity::fit(&neutral, &g.template.points()).unwrap();
        let rms = (neutral
            .iter()
            .zip(&g.template.points)
            .map(|(p, t)| {
                let q = sim.apply(*p).0;
                (q[0] - t[0]).powi(2) + (q[1] - t[1]).powi(2)
            })
            .sum::<f32>()
            / 68.0)
            .sqrt();
        assert!(rms < 1.0, "neutral vs template {rms} px");
        // Measured NME over many noisy frontal samples is the set one.
        let noisy = generator(0.05);
        let mut rng = Rng::for_sample(3, 3);
        let mut sum = 0.0;
        let mut count = 0.0;
        for _ in 0..200 {
            let mut img = neutral.clone();
            let iod = ((img[36][0] - img[45][0]) as f64).hypot((img[36][1] - img[45][1]) as f64);
            let mut err = 0.0;
            for (p, s) in img.iter_mut().zip(&noisy.sigmas) {
                let (dx, dy) = (rng.normal() * s * iod, rng.normal() * s * iod);
                p[0] += dx as f32;
                p[1] += dy as f32;
                err += dx.hypot(dy);
            }
            sum += err / 68.0 / iod;
            count += 1.0;
        }
        let nme = sum / count;
        assert!((nme - 0.05).abs() < 0.003, "measured NME {nme}");
    }
}

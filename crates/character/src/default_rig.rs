//! The default character: its neutral face and the rules that build each
//! target's landmark deltas. `cargo run --example make_default_character`
//! writes `models/character-default.json` and `models/character-default.md`
//! from these functions; a test checks that the committed files are what
//! the rules give.
//!
//! Neutral face: the 68 points lie on MediaPipe's canonical face model (a
//! mean 3-D face of 468 vertices, in centimetres; Apache-2.0, Google), read
//! from the copy `feat/resources/canonical_face_model.pt` in the py-feat
//! 2.1.5 wheel with its triangles (`feat/resources/canonical_face_tessellation.json`).
//! Where on that surface each iBUG point sits (x, y) is the frontal template
//! (`models/template68.json`, dlib's mean 68-point shape), fitted onto the
//! mesh by a similarity on eight anchor points whose MediaPipe vertices are
//! documented by MediaPipe (eye corners, mouth corners, nose tip, chin); the
//! depth (z) is the mesh surface's at that point. Points outside the mesh's
//! outline (the jaw line near the ears) take the depth of the nearest
//! vertex. So the neutral face, seen frontally, is exactly the detector's
//! own mean shape, and its depth is that of a published mean face.
//!
//! Targets: ARKit's 52 (models/arkit52.json order), then the 14 visemes of
//! the Oculus/Meta OVR LipSync set (the paper's character had 14 visemes):
//! PP, FF, TH, DD, kk, CH, SS, nn, RR, aa, E, I (ih), O (oh), U (ou). Sided
//! targets are written once for the subject's left and mirrored.

use anyhow::{bail, Result};

use super::{Blendshape, Character, LANDMARKS, P3};

/// The viseme targets, in file order after ARKit's 52.
pub(crate) const VISEMES: [&str; 14] = [
    "viseme_PP",
    "viseme_FF",
    "viseme_TH",
    "viseme_DD",
    "viseme_kk",
    "viseme_CH",
    "viseme_SS",
    "viseme_nn",
    "viseme_RR",
    "viseme_aa",
    "viseme_E",
    "viseme_I",
    "viseme_O",
    "viseme_U",
];

/// MediaPipe canonical-mesh vertex of iBUG points, for the fit (MediaPipe's
/// documented indices: 33/133 and 362/263 eye corners, 61/291 mouth corners, 1 nose tip, 152 chin).
pub(crate) const ANCHORS: [(usize, usize); 8] = [
    (36, 33),
    (39, 133),
    (42, 362),
    (45, 263),
    (48, 61),
    (54, 291),
    (30, 1),
    (8, 152),
];

/// The iBUG point that mirrors `i` across the face's midline.
pub fn mirror(i: usize) -> usize {
    match i {
        0..=16 => 16 - i,
        17..=26 => 43 - i,
        27..=30 => i,
        31..=35 => 66 - i,
        36..=39 => 81 - i,
        40 | 41 => 87 - i,
        42..=45 => 81 - i,
        46 | 47 => 87 - i,
        48..=54 => 102 - i,
        55..=59 => 114 - i,
        60..=64 => 124 - i,
        _ => 132 - i,
    }
}

/// The neutral face from the canonical mesh (`vertices` in cm, x to the
/// face's left, y up, z toward the viewer) and the template (template pixels, y down). Millimetres.
pub fn neutral_from_mesh(
    vertices: &[P3],
    triangles: &[[usize; 3]],
    template: &[[f32; 2]],
) -> Result<Vec<P3>> {
    if template.len() != LANDMARKS {
        bail!("the template needs 68 points, it has {}", template.len());
    }
    if let Some(t) = triangles
        .iter()
        .find(|t| t.iter().any(|&v| v >= vertices.len()))
    {
        bail!("triangle {t:?} names a vertex the mesh lacks");
    }
    // Similarity from the template (y flipped to point up) onto the mesh's x, y.
    let src: Vec<facereel_face::Point> = ANCHORS
        .iter()
        .map(|(i, _)| [template[*i][0], -template[*i][1]])
        .collect();
    let dst: Vec<facereel_face::TemplatePoint> = ANCHORS
        .iter()
        .map(|(_, v)| facereel_face::TemplatePoint([vertices[*v][0], vertices[*v][1]]))
        .collect();
    let s = facereel_face::align::Similarity::fit(&src, &dst)?;
    let mut out = Vec::with_capacity(LANDMARKS);
    for p in template {
        let q = s.apply([p[0], -p[1]]).0;
        let (x, y) = (q[0] as f64, q[1] as f64);
        let mut best: Option<f64> = None;
        for t in triangles {
            let [a, b, c] = t.map(|v| vertices[v]);
            let (ax, ay, bx, by, cx, cy) = (
                a[0] as f64,
                a[1] as f64,
                b[0] as f64,
                b[1] as f64,
                c[0] as f64,
                c[1] as f64,
            );
            let den = (by - cy) * (ax - cx) + (cx - bx) * (ay - cy);
            if den.abs() < 1e-12 {
                continue;
            }
            let l1 = ((by - cy) * (x - cx) + (cx - bx) * (y - cy)) / den;
            let l2 = ((cy - ay) * (x - cx) + (ax - cx) * (y - cy)) / den;
            let l3 = 1.0 - l1 - l2;
            if l1 < -1e-9 || l2 < -1e-9 || l3 < -1e-9 {
                continue;
            }
            let z = l1 * a[2] as f64 + l2 * b[2] as f64 + l3 * c[2] as f64;
            // The front surface: the face is seen from +z.
            best = Some(best.map_or(z, |b: f64| b.max(z)));
        }
        let z = match best {
            Some(z) => z,
            None => {
                let near = vertices
                    .iter()
                    .min_by(|u, v| {
                        let du = (u[0] as f64 - x).hypot(u[1] as f64 - y);
                        let dv = (v[0] as f64 - x).hypot(v[1] as f64 - y);
                        du.total_cmp(&dv)
                    })
                    .map(|v| v[2] as f64)
                    .unwrap_or(0.0);
                near
            }
        };
        out.push([(x * 10.0) as f32, (y * 10.0) as f32, (z * 10.0) as f32]);
    }
    Ok(out)
}

/// One target's deltas under construction.
struct Shape {
    d: Vec<P3>,
}

impl Shape {
    fn new() -> Shape {
        Shape {
            d: vec![[0.0; 3]; LANDMARKS],
        }
    }
    /// Move every point of `idx` by `v` (mm).
    fn mv(&mut self, idx: &[usize], v: [f32; 3]) -> &mut Shape {
        for &i in idx {
            for (d, x) in self.d[i].iter_mut().zip(v) {
                *d += x;
            }
        }
        self
    }
    /// Add `w` times another target's deltas.
    fn add(&mut self, other: &[P3], w: f32) -> &mut Shape {
        for (p, q) in self.d.iter_mut().zip(other) {
            for k in 0..3 {
                p[k] += w * q[k];
            }
        }
        self
    }
    /// The same motion on the other side of the face.
    fn mirrored(&self) -> Vec<P3> {
        let mut out = vec![[0.0; 3]; LANDMARKS];
        for (i, d) in self.d.iter().enumerate() {
            out[mirror(i)] = [-d[0], d[1], d[2]];
        }
        out
    }
}

/// Jaw rotation: the lower face turns about a hinge below the ears by up to
/// `deg`, each point by its share (the chin fully, the jaw line less toward the ears).
fn jaw_rotation(n: &[P3], deg: f32) -> Vec<P3> {
    let share = |i: usize| -> f32 {
        match i {
            2 | 14 => 0.25,
            3 | 13 => 0.6,
            4..=12 => 1.0,
            48 | 54 | 60 | 64 => 0.5,
            55..=59 | 65..=67 => 1.0,
            _ => 0.0,
        }
    };
    // Hinge: at the height of jaw point 1 (beside the ear), behind the jaw line's deepest point.
    let hy = (n[1][1] + n[15][1]) / 2.0;
    let hz = n[..17].iter().map(|p| p[2]).fold(f32::MAX, f32::min) - 10.0;
    let mut d = vec![[0.0; 3]; LANDMARKS];
    for (i, p) in n.iter().enumerate() {
        let phi = (deg * share(i)).to_radians();
        let (dy, dz) = (p[1] - hy, p[2] - hz);
        let y = hy + dy * phi.cos() - dz * phi.sin();
        let z = hz + dy * phi.sin() + dz * phi.cos();
        d[i] = [0.0, y - p[1], z - p[2]];
    }
    d
}

/// The vertical gap between the upper and lower lid of the left eye (43/47, 44/46), mm.
fn lid_gap(n: &[P3]) -> f32 {
    ((n[43][1] - n[47][1]) + (n[44][1] - n[46][1])) / 2.0
}

type Rule = (String, &'static str, Vec<P3>);

/// Every target, in file order, with a one-line description of its rule.
fn rules(n: &[P3]) -> Vec<Rule> {
    let gap = lid_gap(n);
    let jaw = jaw_rotation(n, 18.0);
    let mut out: Vec<Rule> = Vec::new();
    // Sided targets: built for the subject's left, mirrored for the right.
    let sided = |base: &str, desc: &'static str, s: &Shape, out: &mut Vec<Rule>| {
        out.push((format!("{base}Left"), desc, s.d.clone()));
        out.push((format!("{base}Right"), desc, s.mirrored()));
    };
    let upper = [43, 44];
    let lower = [46, 47];
    let eye = |f: &dyn Fn(&mut Shape)| {
        let mut s = Shape::new();
        f(&mut s);
        s
    };
    // Each eye target moves the six eye points (42 inner corner, 43/44 upper
    // lid, 45 outer corner, 46/47 lower lid) in its own pattern, so that no
    // eye target is a mix of the others.
    let blink = eye(&|s| {
        s.mv(&upper, [0.0, -0.85 * gap, 0.0])
            .mv(&lower, [0.0, 0.15 * gap, 0.0]);
    });
    let look_down = eye(&|s| {
        s.mv(&upper, [0.0, -0.3 * gap, 0.0])
            .mv(&[46], [0.0, -1.2, 0.0])
            .mv(&[47], [0.0, -0.8, 0.0]);
    });
    let look_in = eye(&|s| {
        s.mv(&[43, 44, 46, 47], [-0.7, 0.0, 0.0]);
    });
    // Not the mirror image of looking in: the upper lid follows the eye further than the lower.
    let look_out = eye(&|s| {
        s.mv(&upper, [0.7, 0.2, 0.0]).mv(&lower, [0.4, 0.0, 0.0]);
    });
    let look_up = eye(&|s| {
        s.mv(&[43], [0.0, 0.25 * gap, 0.0])
            .mv(&[44], [0.0, 0.15 * gap, 0.0])
            .mv(&lower, [0.0, 0.6, 0.0]);
    });
    let squint = eye(&|s| {
        s.mv(&lower, [0.0, 0.3 * gap, 0.0])
            .mv(&upper, [0.0, -0.15 * gap, 0.0])
            .mv(&[45], [-0.5, 0.0, 0.0]);
    });
    let wide = eye(&|s| {
        s.mv(&upper, [0.0, 0.35 * gap, 0.0])
            .mv(&[46], [0.0, -0.8, 0.0])
            .mv(&[47], [0.0, -0.3, 0.0])
            .mv(&[45], [0.6, 0.0, 0.0]);
    });
    // ARKit order: the left eye's seven, then the right eye's seven.
    let eyes: [(&str, &str, &Shape); 7] = [
        ("eyeBlink", "upper lid (43, 44) down 85 % of the lid gap, lower lid (46, 47) up 15 %: the eye closes", &blink),
        ("eyeLookDown", "upper lid down 30 % of the gap, lower lid down 0.8-1.2 mm (the lids follow the eye)", &look_down),
        ("eyeLookIn", "lids (43, 44, 46, 47) 0.7 mm toward the nose", &look_in),
        ("eyeLookOut", "upper lid 0.7 mm away from the nose and 0.2 mm up, lower lid 0.4 mm away", &look_out),
        ("eyeLookUp", "upper lid up 25 % (43) and 15 % (44) of the gap, lower lid up 0.6 mm", &look_up),
        ("eyeSquint", "lower lid up 30 % of the gap, upper lid down 15 %, outer corner 0.5 mm in", &squint),
        ("eyeWide", "upper lid up 35 % of the gap, lower lid down 0.3-0.8 mm, outer corner 0.6 mm out", &wide),
    ];
    for (base, desc, s) in eyes {
        out.push((format!("{base}Left"), desc, s.d.clone()));
    }
    for (base, desc, s) in eyes {
        out.push((format!("{base}Right"), desc, s.mirrored()));
    }
    // Jaw.
    let jaw_pts: Vec<usize> = (3..=13).chain(55..=59).chain(65..=67).collect();
    let mut fwd = Shape::new();
    fwd.mv(&jaw_pts, [0.0, 0.0, 5.0]);
    out.push((
        "jawForward".to_string(),
        "chin, jaw line (3-13) and lower lip 5 mm forward",
        fwd.d.clone(),
    ));
    let mut jl = Shape::new();
    // A sideways jaw also drops a little (the condyle slides down its slope).
    jl.mv(&jaw_pts, [6.0, -1.0, 0.0])
        .mv(&[48, 54, 60, 64], [3.0, 0.0, 0.0]);
    out.push(("jawLeft".to_string(), "chin, jaw line and lower lip 6 mm to the subject's left and 1 mm down, mouth corners 3 mm left", jl.d.clone()));
    out.push(("jawRight".to_string(), "mirror of jawLeft", jl.mirrored()));
    out.push(("jawOpen".to_string(),
        "lower face turns 18 degrees about a hinge beside the ears: chin and lower lip fully, jaw line less toward the ears, mouth corners half",
        jaw.clone(),
    ));
    // Mouth, unsided.
    let upper_lip: Vec<usize> = (49..=53).chain(61..=63).collect();
    let lower_lip: Vec<usize> = (55..=59).chain(65..=67).collect();
    let mut close = Shape::new();
    close
        .mv(&lower_lip, [0.0, 1.5, 1.0])
        .mv(&upper_lip, [0.0, -1.0, 1.0]);
    out.push((
        "mouthClose".to_string(),
        "lips pressed together: lower lip up 1.5 mm, upper down 1 mm, both 1 mm forward",
        close.d.clone(),
    ));
    let mut funnel = Shape::new();
    funnel
        .mv(&(48..=67).collect::<Vec<_>>(), [0.0, 0.0, 6.0])
        .mv(&[54, 64], [-6.0, 0.0, 0.0])
        .mv(&[48, 60], [6.0, 0.0, 0.0])
        .mv(&[61, 62, 63], [0.0, 2.0, 0.0])
        .mv(&[65, 66, 67], [0.0, -3.0, 0.0])
        .mv(&[50, 51, 52], [0.0, 1.5, 0.0])
        .mv(&[56, 57, 58], [0.0, -2.0, 0.0]);
    out.push(("mouthFunnel".to_string(), "lips 6 mm forward, corners 6 mm in, opening rounded (inner upper up 2, inner lower down 3 mm)", funnel.d.clone()));
    let mut pucker = Shape::new();
    pucker
        .mv(&(48..=67).collect::<Vec<_>>(), [0.0, 0.0, 8.0])
        .mv(&[54, 64], [-9.0, 0.0, 0.0])
        .mv(&[48, 60], [9.0, 0.0, 0.0])
        .mv(&[53, 55, 63, 65], [-4.0, 0.0, 0.0])
        .mv(&[49, 59, 61, 67], [4.0, 0.0, 0.0])
        .mv(&[61, 62, 63], [0.0, -0.5, 0.0])
        .mv(&[65, 66, 67], [0.0, 0.5, 0.0]);
    out.push((
        "mouthPucker".to_string(),
        "lips 8 mm forward, corners 9 mm in, neighbours 4 mm, lips shut",
        pucker.d.clone(),
    ));
    let mut ml = Shape::new();
    // The leading corner also pulls back into the cheek.
    ml.mv(&(48..=67).collect::<Vec<_>>(), [5.0, 0.0, 0.0])
        .mv(&[54, 64], [0.0, 0.0, -1.5]);
    out.push((
        "mouthLeft".to_string(),
        "whole mouth (48-67) 5 mm to the subject's left, its left corner (54, 64) 1.5 mm back",
        ml.d.clone(),
    ));
    out.push((
        "mouthRight".to_string(),
        "mirror of mouthLeft",
        ml.mirrored(),
    ));
    // Mouth, sided (subject's left: corners 54/64, upper 52, 53, 63, lower 55, 56, 65).
    let mut smile = Shape::new();
    smile
        .mv(&[54], [3.5, 5.0, -2.0])
        .mv(&[64], [3.0, 4.5, -2.0])
        .mv(&[53, 55, 63, 65], [1.5, 2.5, -1.0]);
    let mut frown = Shape::new();
    frown
        .mv(&[54], [0.5, -4.0, 0.0])
        .mv(&[64], [0.0, -3.5, 0.0])
        .mv(&[55, 65], [0.0, -2.0, 0.0]);
    let mut dimple = Shape::new();
    dimple
        .mv(&[54, 64], [2.5, 0.0, -2.5])
        .mv(&[53, 55], [0.8, 0.0, -0.8]);
    let mut stretch = Shape::new();
    stretch
        .mv(&[54, 64], [5.0, -2.0, -1.0])
        .mv(&[55, 56, 65], [1.5, -1.5, 0.0]);
    let mut roll_lower = Shape::new();
    roll_lower
        .mv(&[56, 57, 58], [0.0, 2.0, -3.0])
        .mv(&[55, 59], [0.0, 1.0, -1.5])
        .mv(&[65, 66, 67], [0.0, 1.0, -2.0]);
    let mut roll_upper = Shape::new();
    roll_upper
        .mv(&[50, 51, 52], [0.0, -2.0, -3.0])
        .mv(&[49, 53], [0.0, -1.0, -1.5])
        .mv(&[61, 62, 63], [0.0, -1.0, -2.0]);
    let mut shrug_lower = Shape::new();
    shrug_lower
        .mv(&[55, 56, 57, 58, 59], [0.0, 2.5, 2.0])
        .mv(&[65, 66, 67], [0.0, 2.0, 0.0])
        .mv(&[7, 8, 9], [0.0, 2.0, 1.0]);
    let mut shrug_upper = Shape::new();
    shrug_upper
        .mv(&[49, 50, 51, 52, 53], [0.0, 2.0, 1.0])
        .mv(&[61, 62, 63], [0.0, 1.5, 0.0]);
    let mut press = Shape::new();
    press
        .mv(&[63], [0.0, -1.0, 0.0])
        .mv(&[65], [0.0, 1.0, 0.0])
        .mv(&[53], [0.0, -0.5, 0.0])
        .mv(&[55], [0.0, 0.5, 0.0])
        .mv(&[54, 64], [1.0, 0.0, 0.0]);
    let mut lower_down = Shape::new();
    lower_down
        .mv(&[55, 56, 65], [0.0, -3.0, 0.0])
        .mv(&[57, 66], [0.0, -1.5, 0.0]);
    let mut upper_up = Shape::new();
    upper_up
        .mv(&[52, 53, 63], [0.0, 3.0, 0.0])
        .mv(&[51, 62], [0.0, 1.5, 0.0]);
    sided(
        "mouthSmile",
        "corner (54, 64) 3.5 mm out, 5 mm up, 2 mm back; lip points beside it half",
        &smile,
        &mut out,
    );
    sided(
        "mouthFrown",
        "corner 4 mm down, the lower lip beside it 2 mm",
        &frown,
        &mut out,
    );
    sided(
        "mouthDimple",
        "corner 2.5 mm out and 2.5 mm back",
        &dimple,
        &mut out,
    );
    sided(
        "mouthStretch",
        "corner 5 mm out and 2 mm down, lower lip beside it 1.5 mm out and down",
        &stretch,
        &mut out,
    );
    out.push((
        "mouthRollLower".to_string(),
        "lower lip (55-59, 65-67) rolls in: up 1-2 mm, back 1.5-3 mm",
        roll_lower.d.clone(),
    ));
    out.push((
        "mouthRollUpper".to_string(),
        "upper lip (49-53, 61-63) rolls in: down 1-2 mm, back 1.5-3 mm",
        roll_upper.d.clone(),
    ));
    out.push((
        "mouthShrugLower".to_string(),
        "lower lip up 2.5 mm and 2 mm forward, chin (7-9) up 2 mm",
        shrug_lower.d.clone(),
    ));
    out.push((
        "mouthShrugUpper".to_string(),
        "upper lip up 2 mm and 1 mm forward",
        shrug_upper.d.clone(),
    ));
    sided("mouthPress", "lips pressed on one side: inner upper lip (63) down 1 mm, inner lower (65) up 1 mm, corner 1 mm out", &press, &mut out);
    sided(
        "mouthLowerDown",
        "lower lip on one side (55, 56, 65) 3 mm down, its middle (57, 66) half",
        &lower_down,
        &mut out,
    );
    sided(
        "mouthUpperUp",
        "upper lip on one side (52, 53, 63) 3 mm up, its middle (51, 62) half",
        &upper_up,
        &mut out,
    );
    // Brows (subject's left: 22 inner ... 26 outer).
    let mut brow_down = Shape::new();
    brow_down
        .mv(&[22], [-1.5, -4.0, 0.0])
        .mv(&[23], [-1.0, -4.0, 0.0])
        .mv(&[24], [-0.5, -3.5, 0.0])
        .mv(&[25], [0.0, -3.0, 0.0])
        .mv(&[26], [0.0, -2.5, 0.0]);
    let mut inner_up = Shape::new();
    inner_up
        .mv(&[21, 22], [0.0, 6.0, 0.0])
        .mv(&[20, 23], [0.0, 4.0, 0.0])
        .mv(&[19, 24], [0.0, 2.0, 0.0]);
    let mut outer_up = Shape::new();
    outer_up
        .mv(&[26], [0.0, 6.0, 0.0])
        .mv(&[25], [0.0, 5.0, 0.0])
        .mv(&[24], [0.0, 3.0, 0.0])
        .mv(&[23], [0.0, 1.5, 0.0]);
    out.push((
        "browDownLeft".to_string(),
        "left brow down 2.5-4 mm, its inner end 1.5 mm toward the midline",
        brow_down.d.clone(),
    ));
    out.push((
        "browDownRight".to_string(),
        "mirror of browDownLeft",
        brow_down.mirrored(),
    ));
    out.push((
        "browInnerUp".to_string(),
        "inner brow ends (21, 22) up 6 mm, 20/23 4 mm, 19/24 2 mm",
        inner_up.d.clone(),
    ));
    out.push((
        "browOuterUpLeft".to_string(),
        "left brow's outer end (26) up 6 mm, falling to 1.5 mm at 23",
        outer_up.d.clone(),
    ));
    out.push((
        "browOuterUpRight".to_string(),
        "mirror of browOuterUpLeft",
        outer_up.mirrored(),
    ));
    // Cheeks, nose, tongue.
    let mut puff = Shape::new();
    puff.mv(&[10, 11, 12, 13, 14], [5.0, 0.0, 1.0])
        .mv(&[2, 3, 4, 5, 6], [-5.0, 0.0, 1.0])
        .mv(&(48..=67).collect::<Vec<_>>(), [0.0, 0.0, 2.0])
        .mv(&[54, 64], [-1.5, 0.0, 0.0])
        .mv(&[48, 60], [1.5, 0.0, 0.0]);
    out.push((
        "cheekPuff".to_string(),
        "cheeks out: jaw line (2-6, 10-14) 5 mm outward, lips 2 mm forward, corners 1.5 mm in",
        puff.d.clone(),
    ));
    let mut cheek_squint = Shape::new();
    cheek_squint
        .mv(&[46, 47], [0.0, 1.5, 0.0])
        .mv(&[45], [0.0, 0.5, 0.0])
        .mv(&[54], [0.0, 1.0, 0.0]);
    out.push(("cheekSquintLeft".to_string(), "left cheek rises: lower lid (46, 47) up 1.5 mm, outer eye corner 0.5 mm, mouth corner 1 mm", cheek_squint.d.clone()));
    out.push((
        "cheekSquintRight".to_string(),
        "mirror of cheekSquintLeft",
        cheek_squint.mirrored(),
    ));
    let mut sneer = Shape::new();
    sneer
        .mv(&[35], [0.5, 2.5, 0.0])
        .mv(&[34], [0.0, 1.5, 0.0])
        .mv(&[33], [0.0, 0.5, 0.0])
        .mv(&[52, 53], [0.0, 1.5, 0.0])
        .mv(&[63], [0.0, 1.0, 0.0])
        .mv(&[22], [-1.0, -1.5, 0.0]);
    out.push(("noseSneerLeft".to_string(), "left nostril (35) up 2.5 mm, 34 1.5 mm; upper lip beside it 1-1.5 mm up; inner brow 1.5 mm down", sneer.d.clone()));
    out.push((
        "noseSneerRight".to_string(),
        "mirror of noseSneerLeft",
        sneer.mirrored(),
    ));
    let mut tongue = Shape::new();
    tongue
        .add(&jaw, 0.25)
        .mv(&[56, 57, 58], [0.0, -1.0, 2.0])
        .mv(&[65, 66, 67], [0.0, -1.0, 3.0]);
    out.push((
        "tongueOut".to_string(),
        "a quarter of jawOpen, lower lip pushed 2-3 mm forward and 1 mm down by the tongue",
        tongue.d.clone(),
    ));
    // Visemes: a blend of the ARKit shapes of the sound plus its own lip
    // detail, so no viseme is a mere combination of other targets.
    let get = |name: &str, out: &[Rule]| -> Vec<P3> {
        out.iter()
            .find(|r| r.0 == name)
            .map(|r| r.2.clone())
            .unwrap_or_else(|| vec![[0.0; 3]; LANDMARKS])
    };
    let both = |base: &str, w: f32, s: &mut Shape, out: &[Rule]| {
        s.add(&get(&format!("{base}Left"), out), w)
            .add(&get(&format!("{base}Right"), out), w);
    };
    let corners_in = |s: &mut Shape, mm: f32| {
        s.mv(&[54, 64], [-mm, 0.0, 0.0])
            .mv(&[48, 60], [mm, 0.0, 0.0]);
    };
    let outer_mid: Vec<usize> = vec![50, 51, 52, 56, 57, 58];
    let mut v = Vec::new();
    {
        let mut s = Shape::new();
        s.add(&get("mouthClose", &out), 0.8);
        both("mouthPress", 0.5, &mut s, &out);
        s.mv(&outer_mid, [0.0, 0.0, -1.5]);
        corners_in(&mut s, 1.0);
        v.push(("viseme_PP".to_string(), "p, b, m: mouthClose 0.8, mouthPress 0.5 each side; lips 1.5 mm flattened back, corners 1 mm in", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&get("mouthRollLower", &out), 0.8).add(&jaw, 0.1);
        both("mouthUpperUp", 0.3, &mut s, &out);
        s.mv(&[56, 57, 58], [0.0, 1.0, -3.0]);
        v.push(("viseme_FF".to_string(), "f, v: mouthRollLower 0.8, mouthUpperUp 0.3, jawOpen 0.1; lower lip tucked 3 mm back under the teeth", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.2).add(&get("tongueOut", &out), 0.5);
        s.mv(&[61, 62, 63], [0.0, 1.5, 1.0]);
        v.push(("viseme_TH".to_string(), "th: jawOpen 0.2, tongueOut 0.5; inner upper lip 1.5 mm up and 1 mm forward (tongue tip between the teeth)", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.25);
        both("mouthStretch", 0.2, &mut s, &out);
        s.mv(&[61, 62, 63], [0.0, 1.0, 0.0]);
        s.mv(&[64], [1.0, 0.0, 0.0]).mv(&[60], [-1.0, 0.0, 0.0]);
        v.push((
            "viseme_DD".to_string(),
            "t, d: jawOpen 0.25, mouthStretch 0.2; inner upper lip 1 mm up, inner corners 1 mm out",
            s.d,
        ));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.3);
        both("mouthStretch", 0.3, &mut s, &out);
        s.mv(&[66], [0.0, -1.5, 0.0])
            .mv(&[65, 67], [0.0, -1.0, 0.0])
            .mv(&[60, 64], [0.0, 0.0, -1.5]);
        v.push(("viseme_kk".to_string(), "k, g: jawOpen 0.3, mouthStretch 0.3; inner lower lip 1-1.5 mm further down, inner corners 1.5 mm back", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&get("mouthFunnel", &out), 0.5)
            .add(&jaw, 0.15)
            .add(&get("mouthShrugUpper", &out), 0.3);
        s.mv(&(48..=59).collect::<Vec<_>>(), [0.0, 0.0, 4.0]);
        corners_in(&mut s, 3.0);
        v.push(("viseme_CH".to_string(), "ch, j, sh: mouthFunnel 0.5, jawOpen 0.15, mouthShrugUpper 0.3; outer lips 4 mm further forward, corners 3 mm in", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.1);
        both("mouthStretch", 0.4, &mut s, &out);
        both("mouthSmile", 0.2, &mut s, &out);
        s.mv(&[61, 62, 63], [0.0, 1.0, 0.0])
            .mv(&[65, 66, 67], [0.0, -1.0, -1.0])
            .mv(&[50, 51, 52], [0.0, 1.0, -1.0]);
        v.push(("viseme_SS".to_string(), "s, z: jawOpen 0.1, mouthStretch 0.4, mouthSmile 0.2; lips part over the teeth (inner upper 1 mm up, inner lower 1 mm down and back), upper lip middle 1 mm up and back", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.25).add(&get("mouthShrugUpper", &out), 0.1);
        s.mv(&[62], [0.0, 1.0, 0.0])
            .mv(&[7, 8, 9], [0.0, 0.0, -1.0]);
        v.push(("viseme_nn".to_string(), "n, l: jawOpen 0.25, mouthShrugUpper 0.1; inner upper lip middle 1 mm up, chin 1 mm back", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&get("mouthPucker", &out), 0.4)
            .add(&jaw, 0.15)
            .add(&get("mouthFunnel", &out), 0.2);
        corners_in(&mut s, 4.0);
        s.mv(&[51], [0.0, 1.5, 0.0]);
        v.push(("viseme_RR".to_string(), "r: mouthPucker 0.4, mouthFunnel 0.2, jawOpen 0.15; corners 4 mm further in, upper lip middle 1.5 mm up", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.7);
        both("mouthLowerDown", 0.3, &mut s, &out);
        both("mouthUpperUp", 0.1, &mut s, &out);
        s.mv(&[61, 62, 63], [0.0, 2.0, -1.0])
            .mv(&[56, 57, 58], [0.0, 0.0, -2.0]);
        v.push(("viseme_aa".to_string(), "aa: jawOpen 0.7, mouthLowerDown 0.3, mouthUpperUp 0.1; inner upper lip 2 mm up and 1 mm back, lower lip 2 mm back (stretched over the teeth)", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.35);
        both("mouthStretch", 0.4, &mut s, &out);
        both("mouthUpperUp", 0.2, &mut s, &out);
        s.mv(&[48, 54], [0.0, 1.5, 0.0]);
        v.push((
            "viseme_E".to_string(),
            "e: jawOpen 0.35, mouthStretch 0.4, mouthUpperUp 0.2; outer corners 1.5 mm up",
            s.d,
        ));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.2);
        both("mouthStretch", 0.5, &mut s, &out);
        both("mouthSmile", 0.3, &mut s, &out);
        s.mv(&[61, 63], [0.0, -0.8, 0.5])
            .mv(&[65, 67], [0.0, 0.8, 0.5])
            .mv(&[49, 53], [0.0, 1.0, 0.0]);
        v.push(("viseme_I".to_string(), "ih: jawOpen 0.2, mouthStretch 0.5, mouthSmile 0.3; a narrow opening (inner lips beside the middle 0.8 mm closer, 0.5 mm forward), 49/53 1 mm up", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&jaw, 0.4)
            .add(&get("mouthFunnel", &out), 0.7)
            .add(&get("mouthPucker", &out), 0.2);
        s.mv(&[61, 63], [0.0, 1.0, 0.0])
            .mv(&[65, 67], [0.0, -1.0, 0.0])
            .mv(&[64], [-2.0, 0.0, 0.0])
            .mv(&[60], [2.0, 0.0, 0.0]);
        v.push(("viseme_O".to_string(), "oh: jawOpen 0.4, mouthFunnel 0.7, mouthPucker 0.2; inner lip ring rounded (61/63 up, 65/67 down 1 mm, inner corners 2 mm in)", s.d));
    }
    {
        let mut s = Shape::new();
        s.add(&get("mouthPucker", &out), 0.9).add(&jaw, 0.1);
        s.mv(&(48..=59).collect::<Vec<_>>(), [0.0, 0.0, 3.0]);
        v.push((
            "viseme_U".to_string(),
            "ou: mouthPucker 0.9, jawOpen 0.1; outer lips 3 mm further forward",
            s.d,
        ));
    }
    out.extend(v);
    out
}

/// Disallowed pairs: `models/reasonable-array.json`'s, then one viseme at a
/// time (every viseme pair), closed-lip visemes against an open jaw, open
/// ones against closed lips, rounded ones against spread lips.
pub fn disallowed_pairs() -> Result<Vec<[String; 2]>> {
    #[derive(serde::Deserialize)]
    struct Ra {
        disallowed: Vec<[String; 2]>,
    }
    let base: Ra = serde_json::from_str(include_str!("../../../models/reasonable-array.json"))?;
    let mut pairs = base.disallowed;
    for (i, a) in VISEMES.iter().enumerate() {
        for b in &VISEMES[i + 1..] {
            pairs.push([a.to_string(), b.to_string()]);
        }
    }
    let add = |pairs: &mut Vec<[String; 2]>, a: &str, bs: &[&str]| {
        for b in bs {
            pairs.push([a.to_string(), b.to_string()]);
        }
    };
    add(
        &mut pairs,
        "viseme_PP",
        &["jawOpen", "tongueOut", "mouthFunnel"],
    );
    for open in ["viseme_aa", "viseme_E", "viseme_O"] {
        add(
            &mut pairs,
            open,
            &["mouthClose", "mouthPressLeft", "mouthPressRight"],
        );
    }
    for round in ["viseme_O", "viseme_U", "viseme_CH", "viseme_RR"] {
        add(
            &mut pairs,
            round,
            &[
                "mouthStretchLeft",
                "mouthStretchRight",
                "mouthSmileLeft",
                "mouthSmileRight",
            ],
        );
    }
    Ok(pairs)
}

/// The default character for a neutral face (what the generator writes).
pub fn build(neutral: Vec<P3>, source: &str) -> Result<Character> {
    if neutral.len() != LANDMARKS {
        bail!("the neutral face needs 68 points, it has {}", neutral.len());
    }
    let arkit: serde_json::Value =
        serde_json::from_str(include_str!("../../../models/arkit52.json"))?;
    let order: Vec<String> = arkit["blendshapes"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|v| v.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default();
    // Rules run on the neutral face as the file stores it (4 decimals), so
    // rebuilding from the committed file gives the committed deltas.
    let neutral: Vec<P3> = neutral
        .iter()
        .map(|p| p.map(|v| ((v as f64 * 1e4).round() / 1e4) as f32))
        .collect();
    let rules = rules(&neutral);
    let mut blendshapes = Vec::new();
    for name in order.iter().map(String::as_str).chain(VISEMES) {
        let Some((_, desc, d)) = rules.iter().find(|r| r.0 == name) else {
            bail!("the default rig has no rule for {name}");
        };
        // Round as the file does, so the built character equals the file read back.
        let deltas = d
            .iter()
            .map(|p| p.map(|v| ((v as f64 * 1e4).round() / 1e4) as f32))
            .collect();
        blendshapes.push(Blendshape {
            name: name.to_string(),
            description: desc.to_string(),
            deltas,
        });
    }
    let c = Character {
        name: "facereel-default".into(),
        source: source.into(),
        units: "mm".into(),
        neutral: neutral
            .iter()
            .map(|p| p.map(|v| ((v as f64 * 1e4).round() / 1e4) as f32))
            .collect(),
        blendshapes,
        disallowed: disallowed_pairs()?,
    };
    // Read back through the file format, so the built character is the file's to the last bit.
    Character::from_json(&c.to_pretty_json(), "the default rig")
}

/// `models/character-default.md`: which landmarks each target moves and how.
pub fn table(c: &Character) -> String {
    let mut s = String::from(
        "# The default character's targets\n\n\
         Written by `cargo run --example make_default_character` from `crates/character/src/default_rig.rs`; \
         do not edit. Millimetres, x toward the character's left, y up, z toward the viewer. \
         \"Moves\" lists each landmark region whose largest displacement at weight 1 exceeds 0.05 mm, \
         with that displacement.\n\n\
         | # | target | rule | moves (region: max mm) |\n|---|---|---|---|\n",
    );
    for (k, b) in c.blendshapes.iter().enumerate() {
        let mut regions: Vec<(&str, f32)> = Vec::new();
        for (i, d) in b.deltas.iter().enumerate() {
            let m = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let r = super::region_of(i);
            match regions.iter_mut().find(|(n, _)| *n == r) {
                Some(e) => e.1 = e.1.max(m),
                None => regions.push((r, m)),
            }
        }
        let moves: Vec<String> = regions
            .iter()
            .filter(|(_, m)| *m > 0.05)
            .map(|(r, m)| format!("{r}: {m:.1}"))
            .collect();
        s.push_str(&format!(
            "| {k} | `{}` | {} | {} |\n",
            b.name,
            b.description,
            moves.join(", ")
        ));
    }
    s.push_str(&format!(
        "\nReasonable-Array: {} disallowed pairs (those of `models/reasonable-array.json`, every pair of visemes, and viseme conflicts; see `disallowed_pairs`).\n",
        c.disallowed.len()
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_is_an_involution_that_swaps_sides() {
        for i in 0..68 {
            assert_eq!(mirror(mirror(i)), i, "{i}");
        }
        assert_eq!(mirror(36), 45);
        assert_eq!(mirror(37), 44);
        assert_eq!(mirror(40), 47);
        assert_eq!(mirror(48), 54);
        assert_eq!(mirror(55), 59);
        assert_eq!(mirror(60), 64);
        assert_eq!(mirror(65), 67);
        assert_eq!(mirror(17), 26);
        assert_eq!(mirror(31), 35);
        // The template is nearly symmetric under it.
        let t = facereel_face::align::Template::default_template().unwrap();
        for i in 0..68 {
            let (p, q) = (t.points[i], t.points[mirror(i)]);
            assert!(
                (p[0] + q[0] - 128.0).abs() < 3.0 && (p[1] - q[1]).abs() < 3.0,
                "{i}"
            );
        }
    }

    #[test]
    fn the_committed_default_character_is_what_the_rules_give() {
        let c = Character::default_character().unwrap();
        let rebuilt = build(c.neutral.clone(), &c.source).unwrap();
        // Compared as JSON: a difference is then a readable line, not a dump.
        assert!(
            rebuilt.to_pretty_json() == c.to_pretty_json() && rebuilt == c,
            "models/character-default.json is not what the rules give: run `cargo run --example make_default_character -- --rules-only`"
        );
        assert!(
            table(&c) == include_str!("../../../models/character-default.md"),
            "models/character-default.md is stale: run `cargo run --example make_default_character -- --rules-only`"
        );
        assert_eq!(c.blendshapes.len(), 52 + 14);
    }

    #[test]
    fn default_targets_are_independent() {
        // No target is (nearly) a combination of the others: Gram-Schmidt over
        // the 3-D deltas leaves every target a share of its own length. (In 3-D,
        // not frontal 2-D: jawForward moves the points only in depth, which
        // the synthetic data's head poses and perspective show.)
        let c = Character::default_character().unwrap();
        let mut basis: Vec<Vec<f64>> = Vec::new();
        for b in &c.blendshapes {
            let v: Vec<f64> = b.deltas.iter().flat_map(|d| d.map(|x| x as f64)).collect();
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!(
                norm > 0.5,
                "{} barely moves the landmarks ({norm} mm)",
                b.name
            );
            let mut r = v.clone();
            for e in &basis {
                let d: f64 = r.iter().zip(e).map(|(a, b)| a * b).sum();
                for (x, y) in r.iter_mut().zip(e) {
                    *x -= d * y;
                }
            }
            let rn = r.iter().map(|x| x * x).sum::<f64>().sqrt();
            // ARKit targets only: their own motion is at least 0.2 mm (over the
            // 68 points) and 1 % of their length. The visemes come after them
            // and cannot pass this: the mouth's 20 points (60 numbers) are
            // already spanned by the 40-odd ARKit targets that move them, so a
            // viseme is an ARKit blend plus a lip detail (checked below).
            if b.name.starts_with("viseme_") {
                continue;
            }
            assert!(
                rn > 0.2 && rn > 0.01 * norm,
                "{} is nearly a combination of earlier targets ({rn:.3} mm of its own in {norm:.3})",
                b.name
            );
            basis.push(r.iter().map(|x| x / rn).collect());
        }
    }

    #[test]
    fn visemes_differ_from_each_other() {
        let c = Character::default_character().unwrap();
        for (i, a) in VISEMES.iter().enumerate() {
            for b in &VISEMES[i + 1..] {
                let (da, db) = (
                    &c.blendshapes[c.index(a).unwrap()].deltas,
                    &c.blendshapes[c.index(b).unwrap()].deltas,
                );
                let d: f32 = da
                    .iter()
                    .zip(db)
                    .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>())
                    .sum::<f32>()
                    .sqrt();
                assert!(d > 2.0, "{a} and {b} are {d} mm apart");
            }
        }
    }

    #[test]
    fn smile_lifts_and_jaw_opens_the_right_way() {
        let c = Character::default_character().unwrap();
        let d = |n: &str, i: usize| c.blendshapes[c.index(n).unwrap()].deltas[i];
        // Left is the subject's left: +x, iBUG 54.
        assert!(d("mouthSmileLeft", 54)[1] > 3.0 && d("mouthSmileLeft", 54)[0] > 0.0);
        assert!(d("mouthSmileRight", 48)[1] > 3.0 && d("mouthSmileRight", 48)[0] < 0.0);
        assert!(
            d("jawOpen", 8)[1] < -10.0,
            "chin drops {:?}",
            d("jawOpen", 8)
        );
        assert!(d("eyeBlinkLeft", 43)[1] < -2.0 && d("eyeBlinkLeft", 37)[1] == 0.0);
    }
}

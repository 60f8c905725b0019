//! Head pose (yaw, pitch, roll) from the 68 landmarks: a perspective-n-point
//! solve (Levenberg-Marquardt over a rotation vector and a translation)
//! against a 3-D mean face, with a pinhole camera whose focal length is the
//! image width and whose centre is the image centre (no calibration is known
//! for footage).
//!
//! The mean face: six points that are stable under expression (nose tip,
//! chin, outer eye corners, mouth corners). Their depths (z) come from the
//! anthropometric head model widely used for landmark head pose (in mm, nose
//! tip at the origin, eye corners 450 apart); their x and y come from the
//! frontal template (dlib's mean 68-point shape, models/template68.json)
//! scaled to that size, so that the mean frontal face reads as yaw = pitch =
//! roll = 0 rather than carrying the generic model's proportions. Brows and
//! lips are left out; the mouth corners are not: a broad smile lifts them and
//! reads as a few degrees of downward pitch (known bias, kept for the paper's
//! use: a distribution of natural head poses).
//!
//! Angles are relative to the line of sight from the camera to the face (so
//! a frontal face reads as frontal wherever it is in the picture), in
//! degrees, camera axes (x right, y down, z into the scene):
//! yaw > 0 when the face turns toward the image's left (the subject's right),
//! pitch > 0 when the face tilts up, roll > 0 when the head leans toward the
//! image's right (clockwise on screen).

use serde::{Deserialize, Serialize};

use super::Point;
use std::sync::OnceLock;

/// iBUG indices of the model points, and their generic 3-D positions (x right in the image, y up, z toward the camera).
const GENERIC: [(usize, [f64; 3]); 6] = [
    (30, [0.0, 0.0, 0.0]),          // nose tip
    (8, [0.0, -330.0, -65.0]),      // chin
    (36, [-225.0, 170.0, -135.0]),  // subject's right eye, outer corner (image left)
    (45, [225.0, 170.0, -135.0]),   // subject's left eye, outer corner
    (48, [-150.0, -150.0, -125.0]), // mouth corner, image left
    (54, [150.0, -150.0, -125.0]),  // mouth corner, image right
];

/// The model: x and y from the template, z from the generic model.
fn model() -> &'static [(usize, [f64; 3]); 6] {
    static MODEL: OnceLock<[(usize, [f64; 3]); 6]> = OnceLock::new();
    MODEL.get_or_init(|| {
        let Ok(t) = super::align::Template::default_template() else {
            return GENERIC;
        };
        let p = |i: usize| [t.points[i][0] as f64, t.points[i][1] as f64];
        let (nose, r, l) = (p(30), p(36), p(45));
        let k = 450.0 / (l[0] - r[0]).hypot(l[1] - r[1]);
        let mut m = GENERIC;
        for (i, xyz) in m.iter_mut() {
            let q = p(*i);
            xyz[0] = (q[0] - nose[0]) * k;
            xyz[1] = -(q[1] - nose[1]) * k;
        }
        m
    })
}

/// The head's rotation, degrees, in the convention of the module's doc.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadPose {
    /// Turn: > 0 toward the image's left (the subject's right).
    pub yaw: f32,
    /// Tilt: > 0 up.
    pub pitch: f32,
    /// Lean: > 0 clockwise in the image.
    pub roll: f32,
    /// RMS reprojection error of the model points, in pixels.
    pub rms_px: f32,
}

type M3 = [[f64; 3]; 3];

fn rodrigues(r: [f64; 3]) -> M3 {
    let th = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if th < 1e-12 {
        return [[1.0, -r[2], r[1]], [r[2], 1.0, -r[0]], [-r[1], r[0], 1.0]];
    }
    let k = [r[0] / th, r[1] / th, r[2] / th];
    let (s, c) = th.sin_cos();
    let v = 1.0 - c;
    [
        [
            c + k[0] * k[0] * v,
            k[0] * k[1] * v - k[2] * s,
            k[0] * k[2] * v + k[1] * s,
        ],
        [
            k[1] * k[0] * v + k[2] * s,
            c + k[1] * k[1] * v,
            k[1] * k[2] * v - k[0] * s,
        ],
        [
            k[2] * k[0] * v - k[1] * s,
            k[2] * k[1] * v + k[0] * s,
            c + k[2] * k[2] * v,
        ],
    ]
}

/// Model point in camera axes (x right, y down, z away from the camera).
fn model_cam(p: [f64; 3]) -> [f64; 3] {
    [p[0], -p[1], -p[2]]
}

struct Camera {
    f: f64,
    cx: f64,
    cy: f64,
}

fn project(params: &[f64; 6], cam: &Camera, out: &mut [f64; 12]) {
    let r = rodrigues([params[0], params[1], params[2]]);
    for (k, (_, p)) in model().iter().enumerate() {
        let x = model_cam(*p);
        let xc = [
            r[0][0] * x[0] + r[0][1] * x[1] + r[0][2] * x[2] + params[3],
            r[1][0] * x[0] + r[1][1] * x[1] + r[1][2] * x[2] + params[4],
            r[2][0] * x[0] + r[2][1] * x[1] + r[2][2] * x[2] + params[5],
        ];
        let z = xc[2].max(1e-6);
        out[2 * k] = cam.f * xc[0] / z + cam.cx;
        out[2 * k + 1] = cam.f * xc[1] / z + cam.cy;
    }
}

/// Solve 6x6 linear system by Gaussian elimination with partial pivoting.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    for i in 0..6 {
        let p = (i..6).max_by(|&x, &y| a[x][i].abs().total_cmp(&a[y][i].abs()))?;
        if a[p][i].abs() < 1e-18 {
            return None;
        }
        a.swap(i, p);
        b.swap(i, p);
        let (pivot, pb) = (a[i], b[i]);
        for (row, bj) in a.iter_mut().zip(b.iter_mut()).skip(i + 1) {
            let f = row[i] / pivot[i];
            for (v, pv) in row.iter_mut().zip(pivot.iter()).skip(i) {
                *v -= f * pv;
            }
            *bj -= f * pb;
        }
    }
    let mut x = [0.0; 6];
    for i in (0..6).rev() {
        let s: f64 = (i + 1..6).map(|k| a[i][k] * x[k]).sum();
        x[i] = (b[i] - s) / a[i][i];
    }
    Some(x)
}

/// Estimate head pose from 68 landmarks in an image of `width` x `height` pixels.
pub fn head_pose(landmarks: &[Point], width: u32, height: u32) -> Option<HeadPose> {
    if landmarks.len() < 68 {
        return None;
    }
    let cam = Camera {
        f: width as f64,
        cx: width as f64 / 2.0,
        cy: height as f64 / 2.0,
    };
    let mut obs = [0f64; 12];
    for (k, (i, _)) in model().iter().enumerate() {
        obs[2 * k] = landmarks[*i][0] as f64;
        obs[2 * k + 1] = landmarks[*i][1] as f64;
    }
    // Start frontal, at the distance that makes the eye corners as far apart as observed.
    let eye_px = (obs[6] - obs[4]).hypot(obs[7] - obs[5]).max(1.0);
    let tz = cam.f * 450.0 / eye_px;
    let mut x = [
        0.0,
        0.0,
        0.0,
        (obs[0] - cam.cx) * tz / cam.f,
        (obs[1] - cam.cy) * tz / cam.f,
        tz,
    ];
    let mut lambda = 1e-3;
    let mut pred = [0f64; 12];
    let cost = |x: &[f64; 6], pred: &mut [f64; 12]| {
        project(x, &cam, pred);
        pred.iter()
            .zip(&obs)
            .map(|(p, o)| (p - o) * (p - o))
            .sum::<f64>()
    };
    let mut c = cost(&x, &mut pred);
    for _ in 0..100 {
        // Numeric Jacobian: steps sized to each parameter's scale.
        let mut jac = [[0f64; 6]; 12];
        for j in 0..6 {
            let h = if j < 3 { 1e-6 } else { 1e-6 * tz.max(1.0) };
            let mut xp = x;
            xp[j] += h;
            let mut pp = [0f64; 12];
            project(&xp, &cam, &mut pp);
            for i in 0..12 {
                jac[i][j] = (pp[i] - pred[i]) / h;
            }
        }
        let mut jtj = [[0f64; 6]; 6];
        let mut jtr = [0f64; 6];
        for i in 0..12 {
            let r = obs[i] - pred[i];
            for a in 0..6 {
                jtr[a] += jac[i][a] * r;
                for b in 0..6 {
                    jtj[a][b] += jac[i][a] * jac[i][b];
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut m = jtj;
            for (d, row) in m.iter_mut().enumerate() {
                row[d] += lambda * jtj[d][d].max(1e-12);
            }
            let Some(dx) = solve6(m, jtr) else { break };
            let mut xn = x;
            for j in 0..6 {
                xn[j] += dx[j];
            }
            let mut pn = [0f64; 12];
            let cn = cost(&xn, &mut pn);
            if cn < c {
                x = xn;
                pred = pn;
                c = cn;
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                break;
            }
            lambda *= 10.0;
        }
        if !improved || c < 1e-14 {
            break;
        }
    }
    // Pose relative to the line of sight to the face, not to the optical axis:
    // a frontal face off the image centre is seen at an angle, and that
    // angle belongs to the camera, not to the head.
    let r = {
        let t = [x[3], x[4], x[5]];
        let n = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt().max(1e-9);
        let d = [t[0] / n, t[1] / n, t[2] / n];
        // Rotation taking the optical axis (0, 0, 1) onto d: axis z x d, angle acos(d.z).
        let axis = [-d[1], d[0], 0.0];
        let s = (axis[0] * axis[0] + axis[1] * axis[1]).sqrt();
        let ang = d[2].clamp(-1.0, 1.0).acos();
        let ray = if s < 1e-12 {
            rodrigues([0.0, 0.0, 0.0])
        } else {
            rodrigues([axis[0] / s * ang, axis[1] / s * ang, 0.0])
        };
        let rr = rodrigues([x[0], x[1], x[2]]);
        let mut m = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = (0..3).map(|k| ray[k][i] * rr[k][j]).sum();
            }
        }
        m
    };
    // R = Rz(roll) * Ry(yaw) * Rx(pitch) in camera axes; signs turned to the documented convention.
    let yaw = (-r[2][0]).clamp(-1.0, 1.0).asin().to_degrees();
    let pitch = r[2][1].atan2(r[2][2]).to_degrees();
    let roll = r[1][0].atan2(r[0][0]).to_degrees();
    Some(HeadPose {
        yaw: yaw as f32,
        // Positive rotation about the camera's x axis (y down) tilts the face down: turn it.
        pitch: -pitch as f32,
        roll: roll as f32,
        rms_px: (c / 6.0).sqrt() as f32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn euler(yaw: f64, pitch: f64, roll: f64) -> M3 {
        let (y, p, r) = (yaw.to_radians(), pitch.to_radians(), roll.to_radians());
        let rx = [
            [1.0, 0.0, 0.0],
            [0.0, p.cos(), -p.sin()],
            [0.0, p.sin(), p.cos()],
        ];
        let ry = [
            [y.cos(), 0.0, y.sin()],
            [0.0, 1.0, 0.0],
            [-y.sin(), 0.0, y.cos()],
        ];
        let rz = [
            [r.cos(), -r.sin(), 0.0],
            [r.sin(), r.cos(), 0.0],
            [0.0, 0.0, 1.0],
        ];
        let mul = |a: M3, b: M3| {
            let mut o = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
                }
            }
            o
        };
        mul(rz, mul(ry, rx))
    }

    /// Landmarks of the model posed by (yaw, pitch, roll) in camera-axis terms, 640x480 camera.
    fn posed(yaw: f64, pitch: f64, roll: f64) -> Vec<Point> {
        project_model(euler(yaw, pitch, roll), [0.0, 0.0, 3000.0])
    }

    /// The model's points rotated by `r`, moved by `t` and seen by a 640x480 camera (f = 640).
    fn project_model(r: M3, t: [f64; 3]) -> Vec<Point> {
        let mut lm = vec![[0.0f32, 0.0]; 68];
        for (i, p) in model().iter() {
            let x = model_cam(*p);
            let xc: Vec<f64> = (0..3)
                .map(|k| r[k][0] * x[0] + r[k][1] * x[1] + r[k][2] * x[2] + t[k])
                .collect();
            lm[*i] = [
                (640.0 * xc[0] / xc[2] + 320.0) as f32,
                (640.0 * xc[1] / xc[2] + 240.0) as f32,
            ];
        }
        lm
    }

    #[test]
    fn recovers_known_poses() {
        for (yaw, pitch, roll) in [
            (0.0, 0.0, 0.0),
            (25.0, -10.0, 5.0),
            (-30.0, 15.0, -12.0),
            (10.0, 20.0, 30.0),
        ] {
            let p = head_pose(&posed(yaw, pitch, roll), 640, 480).unwrap();
            assert!((p.yaw as f64 - yaw).abs() < 0.2, "yaw {yaw}: got {p:?}");
            assert!(
                (p.pitch as f64 + pitch).abs() < 0.2,
                "pitch {pitch}: got {p:?}"
            );
            assert!((p.roll as f64 - roll).abs() < 0.2, "roll {roll}: got {p:?}");
            assert!(p.rms_px < 0.01);
        }
    }

    #[test]
    fn the_frontal_template_reads_as_frontal() {
        let t = crate::align::Template::default_template().unwrap();
        // The template placed in a 640x480 frame, 3x larger, centred.
        let lm: Vec<Point> = t
            .points
            .iter()
            .map(|p| [p[0] * 3.0 + 128.0, p[1] * 3.0 + 48.0])
            .collect();
        let p = head_pose(&lm, 640, 480).unwrap();
        // Perspective on the model's depths leaves a little pitch.
        assert!(
            p.yaw.abs() < 1.0 && p.pitch.abs() < 2.0 && p.roll.abs() < 1.0,
            "{p:?}"
        );
    }

    #[test]
    fn a_face_turned_toward_the_camera_off_centre_reads_frontal() {
        // Put the frontal model up and to the left of the optical axis, turned to face the camera.
        let t = [-900.0, -700.0, 3000.0];
        let n: f64 = t[0] * t[0] + t[1] * t[1] + t[2] * t[2];
        let d = [t[0] / n.sqrt(), t[1] / n.sqrt(), t[2] / n.sqrt()];
        let axis = [-d[1], d[0], 0.0];
        let s = (axis[0] * axis[0] + axis[1] * axis[1]).sqrt();
        let ang = d[2].acos();
        let r = rodrigues([axis[0] / s * ang, axis[1] / s * ang, 0.0]);
        let lm = project_model(r, t);
        let p = head_pose(&lm, 640, 480).unwrap();
        assert!(
            p.yaw.abs() < 0.2 && p.pitch.abs() < 0.2 && p.roll.abs() < 0.2,
            "{p:?}"
        );
    }

    #[test]
    fn image_directions_match_the_documented_signs() {
        // Turning the head toward the image's left moves the nose tip left of the eye midpoint.
        let lm = posed(20.0, 0.0, 0.0);
        let mid = (lm[36][0] + lm[45][0]) / 2.0;
        let p = head_pose(&lm, 640, 480).unwrap();
        assert!(lm[30][0] < mid && p.yaw > 0.0, "{p:?}");
        // Tilting the face up brings the nose tip up toward the eye line.
        let flat = posed(0.0, 0.0, 0.0);
        let up = posed(0.0, -15.0, 0.0);
        let p = head_pose(&up, 640, 480).unwrap();
        assert!(
            up[30][1] - up[36][1] < flat[30][1] - flat[36][1] && p.pitch > 0.0,
            "{p:?}"
        );
        // Clockwise lean on screen: the image-right eye corner drops below the image-left one.
        let lm = posed(0.0, 0.0, 15.0);
        let p = head_pose(&lm, 640, 480).unwrap();
        assert!(lm[45][1] > lm[36][1] && p.roll > 0.0, "{p:?}");
    }
}

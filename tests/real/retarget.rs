//! `facereel retarget` on real footage (py-feat's WolfgangLanger_Pexels.mp4,
//! a closed-eye and an open-eye stretch): geometric blink follows the eyes,
//! weights stay in [0, 1], both formats are well formed, smoothing is EMA.

use crate::common;

use common::*;
use serde_json::Value;

#[test]
fn real_footage_blink_weights_follow_closed_and_open_eyes() {
    let env = Env::new();
    let w = real("WolfgangLanger_Pexels.mp4");
    let w = w.to_str().unwrap();
    env.import_segment(w, "ana", "closed", "1.5", "3.5");
    env.import_segment(w, "ana", "open", "7.0", "9.0");
    env.ok(&["decode", "--workers", "2", "--no-iris"]);
    // Without iris there is no gaze; the other clip's records are complete.
    env.ok(&["faces", "2", "--workers", "2"]);
    let lines = |clip: &str, extra: &[&str]| -> Vec<Value> {
        let mut args = vec!["retarget", clip];
        args.extend_from_slice(extra);
        env.ok(&args)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    };
    let blink = |rows: &[Value]| {
        median(
            rows.iter()
                .filter(|r| r["face"] == true)
                .map(|r| {
                    (r["weights"]["eyeBlinkLeft"].as_f64().unwrap()
                        + r["weights"]["eyeBlinkRight"].as_f64().unwrap())
                        / 2.0
                })
                .collect(),
        )
    };
    let closed = lines("1", &[]);
    let open = lines("2", &[]);
    assert_eq!(closed.len(), 60);
    assert!(blink(&closed) > 0.7, "closed eyes read {}", blink(&closed));
    assert!(blink(&open) < 0.3, "open eyes read {}", blink(&open));
    for r in closed.iter().chain(&open) {
        assert_eq!(r["blink_source"], "geometric");
        for v in r["weights"].as_object().unwrap().values() {
            let v = v.as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{r}");
        }
    }
    // Gaze comes with the iris (clip 2), not without it (clip 1).
    assert!(open[0]["weights"].get("eyeLookInLeft").is_some());
    assert!(closed[0]["weights"].get("eyeLookInLeft").is_none());
    // --ema 1 is no smoothing; with smoothing, a frame is the EMA of raw values.
    let plain = lines("2", &["--ema", "1"]);
    assert!(plain.iter().all(|r| r["weights"] == r["raw"]));
    let k = "eyeBlinkLeft";
    let (a, s0, r1, s1) = (
        0.5,
        open[0]["weights"][k].as_f64().unwrap(),
        open[1]["raw"][k].as_f64().unwrap(),
        open[1]["weights"][k].as_f64().unwrap(),
    );
    assert!(
        (s1 - (a * r1 + (1.0 - a) * s0)).abs() < 1e-4,
        "{s0} {r1} {s1}"
    );

    let csv = env.ok(&["retarget", "2", "--format", "csv"]);
    let mut rows = csv.lines();
    let head: Vec<&str> = rows.next().unwrap().split(',').collect();
    assert_eq!(head.len(), 3 + 52 + 3);
    assert_eq!(head[3], "eyeBlinkLeft");
    assert_eq!(rows.clone().count(), 60);
    assert!(rows.all(|r| r.split(',').count() == head.len()));

    // --landmarks: the box, 68 points and irises, in both formats.
    let with = lines("2", &["--landmarks"]);
    assert_eq!(with[0]["landmarks"].as_array().unwrap().len(), 68);
    assert!(with[0]["box"]["x1"].as_f64().unwrap() > with[0]["box"]["x0"].as_f64().unwrap());
    assert_eq!(with[0]["iris_left"].as_array().unwrap().len(), 5);
    let csv = env.ok(&["retarget", "2", "--format", "csv", "--landmarks"]);
    let mut rows = csv.lines();
    let head: Vec<&str> = rows.next().unwrap().split(',').collect();
    assert_eq!(head.len(), 3 + 52 + 3 + 4 + 136 + 4);
    assert!(head.contains(&"x_67") && head.contains(&"iris_left_y"));
    let first: Vec<&str> = rows.next().unwrap().split(',').collect();
    assert_eq!(first.len(), head.len());
    let x36: f64 = first[head.iter().position(|h| *h == "x_36").unwrap()]
        .parse()
        .unwrap();
    assert!((x36 - with[0]["landmarks"][36][0].as_f64().unwrap()).abs() < 0.1);

    let o = env.run(&["retarget", "2", "--format", "fbx"]);
    assert!(!o.status.success());
    // clap names the values it takes.
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("[possible values: jsonl, csv, livelink]"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );

    // Without calibration (the prior's centroids only) the eyes still read right.
    let off = ["--calibration", "off"];
    let (closed_off, open_off) = (lines("1", &off), lines("2", &off));
    assert!(blink(&closed_off) > 0.7, "{}", blink(&closed_off));
    assert!(blink(&open_off) < 0.3, "{}", blink(&open_off));
    assert_ne!(closed_off, closed, "calibration changed nothing");

    // Several clips: per clip, each starts over (the same as one at a time);
    // per actor, clip 2 inherits what clip 1 taught the K-means.
    let both = lines("1", &["2"]);
    assert_eq!(both.len(), 120);
    let strip = |rows: &[Value]| -> Vec<Value> {
        rows.iter()
            .map(|r| {
                let mut r = r.clone();
                r.as_object_mut().unwrap().remove("source");
                r
            })
            .collect()
    };
    assert_eq!(strip(&both[60..]), strip(&open));
    assert_eq!(both[60]["source"], "2");
    let actor = lines("1", &["2", "--calibration", "actor"]);
    assert_eq!(strip(&actor[..60]), strip(&closed));
    assert_ne!(
        strip(&actor[60..]),
        strip(&open),
        "per-actor calibration carried nothing"
    );

    // Live Link Face's take layout: timecode, count, 52 names, head and eyes.
    let out = env.path("take.csv");
    env.ok(&[
        "retarget",
        "2",
        "--format",
        "livelink",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!env.path("take.csv.part").exists());
    let take = std::fs::read_to_string(&out).unwrap();
    let mut rows = take.lines();
    let head: Vec<&str> = rows.next().unwrap().split(',').collect();
    assert_eq!(head.len(), 2 + 52 + 9);
    assert_eq!(&head[..3], &["Timecode", "BlendShapeCount", "EyeBlinkLeft"]);
    assert_eq!(head[2 + 52], "HeadYaw");
    assert_eq!(head[62], "RightEyeRoll");
    let rows: Vec<Vec<&str>> = rows.map(|r| r.split(',').collect()).collect();
    assert_eq!(rows.len(), 60);
    assert_eq!(rows[30][0], "00:00:01:00.000");
    assert_eq!(rows[31][0], "00:00:01:01.000");
    for r in &rows {
        assert_eq!(r.len(), head.len());
        assert_eq!(r[1], "61");
        assert!(r[2..].iter().all(|v| v.parse::<f64>().is_ok()), "{r:?}");
    }
    let yaw: f64 = rows[10][54].parse().unwrap();
    let deg = open[10]["pose"]["yaw"].as_f64().unwrap();
    assert!(
        (yaw - deg.to_radians()).abs() < 1e-3,
        "{yaw} vs {deg} degrees"
    );
    let blink_ll: f64 = rows[10][2].parse().unwrap();
    assert!((blink_ll - open[10]["weights"]["eyeBlinkLeft"].as_f64().unwrap()).abs() < 1e-3);
    let o = env.run(&["retarget", "1", "2", "--format", "livelink"]);
    assert!(!o.status.success());
}

#[test]
fn real_footage_video_file_retargets_without_a_catalog() {
    let env = Env::new();
    let v = real("single_face.mp4");
    let rows = rows_of(&env.ok(&["retarget", v.to_str().unwrap(), "--workers", "2"]));
    // 72 source frames at 30 fps: 72 rows, in order, each with a face.
    assert_eq!(rows.len(), 72);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r["frame"], i);
        assert_eq!(r["face"], true, "frame {i}");
        assert_eq!(r["blink_source"], "geometric");
        assert!(
            r["weights"].get("eyeLookInLeft").is_some(),
            "no gaze in frame {i}"
        );
        for v in r["weights"].as_object().unwrap().values() {
            assert!((0.0..=1.0).contains(&v.as_f64().unwrap()));
        }
    }
    // A man looking at the camera with open eyes.
    let b = median(
        rows.iter()
            .map(|r| r["weights"]["eyeBlinkLeft"].as_f64().unwrap())
            .collect(),
    );
    assert!(b < 0.4, "open eyes read {b}");
}

#[test]
fn real_footage_a_video_retargets_as_its_catalogued_clip_repeated_pictures_included() {
    // Real footage at 23.976 fps: on the 30 fps grid one frame in five repeats the picture
    // before it. The catalog's decode gives a repeat the record of that picture and
    // `retarget VIDEO` does the same, so with tracking too (where analysing a picture
    // again would follow the face from itself) the two give the same rows.
    let env = Env::new();
    let cut = env.path("cut.mp4");
    let w = real("WolfgangLanger_Pexels.mp4");
    ffmpeg(&[
        "-i",
        w.to_str().unwrap(),
        "-t",
        "1.5",
        "-an",
        "-c:v",
        "libx264",
        cut.to_str().unwrap(),
    ]);
    let cut = cut.to_str().unwrap();
    env.import_take(cut, "ana", "open");
    let report = env.ok(&["decode", "--detect", "track", "--workers", "2"]);
    let all = |args: &[&str]| -> Vec<Value> {
        let mut rows = rows_of(&env.ok(args));
        for r in &mut rows {
            r.as_object_mut().unwrap().remove("source");
        }
        rows
    };
    let catalogued = all(&["retarget", "1", "--workers", "2"]);
    let video = all(&["retarget", cut, "--detect", "track", "--workers", "2"]);
    assert_eq!(catalogued.len(), 45, "{report}");
    // Frames that show the picture before them: the same source timestamp.
    let frames: Vec<Value> = serde_json::from_str(&env.ok(&["frames", "1", "--json"])).unwrap();
    let pts: Vec<i64> = frames
        .iter()
        .map(|f| f["src_pts"].as_i64().unwrap())
        .collect();
    let repeats = pts.windows(2).filter(|p| p[0] == p[1]).count();
    assert!(repeats >= 8, "only {repeats} repeated pictures in {pts:?}");
    for (i, (c, v)) in catalogued.iter().zip(&video).enumerate() {
        assert_eq!(c, v, "frame {i}");
    }
    assert_eq!(video.len(), catalogued.len());
}

#[test]
fn real_footage_face_lost_mid_way_marks_rows_and_restarts_smoothing() {
    let env = Env::new();
    let v = real("single_face.mp4");
    let v = v.to_str().unwrap();
    let cut = env.path("cut.mp4");
    // The real clip, one second of black, the real clip again (synthetic cut).
    ffmpeg(&[
        "-i",
        v,
        "-f",
        "lavfi",
        "-i",
        "color=black:s=640x360:r=30:d=1",
        "-i",
        v,
        "-filter_complex",
        "[0:v]setsar=1,format=yuv420p[a];[1:v]setsar=1,format=yuv420p[b];\
         [2:v]setsar=1,format=yuv420p[c];[a][b][c]concat=n=3:v=1:a=0[v]",
        "-map",
        "[v]",
        "-c:v",
        "libx264",
        cut.to_str().unwrap(),
    ]);
    let rows = rows_of(&env.ok(&["retarget", cut.to_str().unwrap(), "--workers", "2"]));
    assert_eq!(rows.len(), 72 + 30 + 72);
    let face: Vec<bool> = rows.iter().map(|r| r["face"] == true).collect();
    assert!(face[..72].iter().all(|f| *f) && face[102..].iter().all(|f| *f));
    assert!(face[72..102].iter().all(|f| !*f), "{face:?}");
    for r in &rows[72..102] {
        assert!(r["weights"].as_object().unwrap().is_empty(), "{r}");
        assert!(r["pose"]["yaw"].is_null());
    }
    // Smoothing starts over on the first face after the loss, and runs after it.
    assert_eq!(rows[0]["weights"], rows[0]["raw"]);
    assert_eq!(rows[102]["weights"], rows[102]["raw"]);
    assert!((103..174).any(|i| rows[i]["weights"] != rows[i]["raw"]));
}

#[test]
fn a_video_with_no_face_gives_face_absent_rows() {
    let env = Env::new();
    let p = env.path("pattern.mp4");
    synthetic(&p, "30", 2.0, "320x240");
    let o = env.run(&["retarget", p.to_str().unwrap(), "--format", "csv"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = String::from_utf8(o.stdout).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 60);
    assert!(rows.iter().all(|r| r.split(',').nth(2) == Some("0")));
}

#[test]
fn a_file_that_is_not_a_video_is_a_clear_error() {
    let env = Env::new();
    let p = env.path("notes.mp4");
    std::fs::write(&p, "not a video at all").unwrap();
    let o = env.run(&["retarget", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("notes.mp4") && err.contains("not a video"),
        "{err}"
    );
    let o = env.run(&["retarget", "no-such-thing"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("neither a video file nor a clip id"));
}

#[test]
fn a_clip_without_face_records_is_a_clear_error() {
    let env = Env::new();
    let p = env.path("pattern.mp4");
    synthetic(&p, "30", 1.0, "96x64");
    env.import_take(p.to_str().unwrap(), "ana", "open");
    env.ok(&["decode", "--no-faces"]);
    let o = env.run(&["retarget", "1"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("facereel faces 1"));
}

/// Real footage (py-feat's WolfgangLanger_Pexels.mp4: eyes closed while
/// crying, then open, a blink, a downward look): the int8 iris model leaves
/// the eye weights where the float model puts them. Blink and gaze weights
/// move by little on average, and blink on or off (above 0.5) agrees on
/// nearly every frame.
#[test]
fn real_footage_int8_iris_keeps_the_blink_and_gaze_weights() {
    let env = Env::new();
    let v = real("WolfgangLanger_Pexels.mp4");
    let run = |iris: &str| rows_of(&env.ok(&["retarget", v.to_str().unwrap(), "--iris", iris]));
    let (float, int8) = (run("float"), run("int8"));
    assert_eq!(float.len(), int8.len());
    let keys = [
        "eyeBlinkLeft",
        "eyeBlinkRight",
        "eyeLookInLeft",
        "eyeLookOutLeft",
        "eyeLookUpLeft",
        "eyeLookDownLeft",
        "eyeLookInRight",
        "eyeLookOutRight",
        "eyeLookUpRight",
        "eyeLookDownRight",
    ];
    let (mut sum, mut n, mut worst) = (0.0, 0, (0.0f64, ""));
    let (mut agree, mut frames) = (0, 0);
    for (a, b) in float.iter().zip(&int8) {
        assert_eq!(a["face"], b["face"]);
        for k in keys {
            if let (Some(x), Some(y)) = (a["weights"][k].as_f64(), b["weights"][k].as_f64()) {
                let d = (x - y).abs();
                sum += d;
                n += 1;
                if d > worst.0 {
                    worst = (d, k);
                }
            }
        }
        if let (Some(x), Some(y)) = (
            a["weights"]["eyeBlinkLeft"].as_f64(),
            b["weights"]["eyeBlinkLeft"].as_f64(),
        ) {
            frames += 1;
            agree += usize::from((x > 0.5) == (y > 0.5));
        }
    }
    let mean = sum / n.max(1) as f64;
    eprintln!(
        "int8 vs float iris: eye weights {mean:.4} apart on average (largest {:.3}, {}), blink agrees on {agree} of {frames} frames",
        worst.0, worst.1
    );
    assert!(n > 4000, "{n} weights compared");
    assert!(mean < 0.02, "eye weights move by {mean:.4} on average");
    assert!(
        agree as f64 >= 0.98 * frames as f64,
        "blink agrees on {agree} of {frames}"
    );
}

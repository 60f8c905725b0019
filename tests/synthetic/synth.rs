//! `facereel synth`: byte-identical output per seed, the five-active rule and
//! the Reasonable-Array on every written sample, the manifest against its
//! schema, atomic replacement (synthetic data only); and on real footage
//! (py-feat's WolfgangLanger_Pexels.mp4 through the face stage): head poses
//! taken from the catalog, and aligned synthetic landmarks that look like
//! the real ones.

use crate::common;

use common::*;
use facereel::character::Character;
use facereel::synth::{Camera, Generator, Noise, PoseSource};
use serde_json::Value;
use std::path::Path;

fn manifest(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

#[test]
fn synth_is_reproducible_keeps_the_rules_and_replaces_atomically() {
    let env = Env::new();
    let dir = |n: &str| env.path(n);
    let run = |out: &str, samples: &str, seed: &str| {
        env.ok(&[
            "synth",
            "--out",
            dir(out).to_str().unwrap(),
            "--samples",
            samples,
            "--seed",
            seed,
            "--pose",
            "default",
        ])
    };
    run("a", "2000", "5");
    run("b", "2000", "5");
    run("c", "2000", "6");
    run("short", "500", "5");
    for f in ["manifest.json", "landmarks.f32", "weights.f32", "poses.f32"] {
        assert_eq!(
            std::fs::read(dir("a").join(f)).unwrap(),
            std::fs::read(dir("b").join(f)).unwrap(),
            "{f}"
        );
    }
    assert_ne!(
        std::fs::read(dir("a").join("landmarks.f32")).unwrap(),
        std::fs::read(dir("c").join("landmarks.f32")).unwrap()
    );
    // Sample i does not depend on the count: a shorter set is a prefix.
    let a = std::fs::read(dir("a").join("landmarks.f32")).unwrap();
    let s = std::fs::read(dir("short").join("landmarks.f32")).unwrap();
    assert_eq!(&a[..s.len()], &s[..]);

    // The manifest matches its schema and the files.
    let m = manifest(&dir("a"));
    let schema: Value = serde_json::from_str(facereel::synth::write::MANIFEST_SCHEMA).unwrap();
    let v = jsonschema::validator_for(&schema).unwrap();
    let errs: Vec<String> = v.iter_errors(&m).map(|e| e.to_string()).collect();
    assert!(errs.is_empty(), "{errs:?}");
    // No footage to measure the landmark noise on: the default level, said so.
    assert_eq!(m["noise"]["nme"], Noise::default().nme);
    let from = m["noise"]["from"].as_str().unwrap();
    assert!(from.starts_with("the default: fewer than"), "{from}");
    let ch = Character::default_character().unwrap();
    assert_eq!(m["character"]["sha256"], ch.hash());
    assert_eq!(m["pose"]["kind"], "default");
    let t = ch.blendshapes.len();
    assert_eq!(m["files"]["weights"]["shape"], serde_json::json!([2000, t]));
    let lm = floats(&dir("a").join("landmarks.f32"));
    let w = floats(&dir("a").join("weights.f32"));
    assert_eq!(lm.len(), 2000 * 68 * 2);
    assert_eq!(w.len(), 2000 * t);
    assert!(lm
        .iter()
        .all(|x| x.is_finite() && (-20.0..148.0).contains(x)));

    // Every written sample keeps the rules; the counts in the manifest are the files'.
    let allowed = ch.allowed_matrix();
    let mut counts = [0u64; 6];
    for row in w.chunks_exact(t) {
        let on: Vec<usize> = (0..t).filter(|&j| row[j] != 0.0).collect();
        assert!(on.len() <= 5, "{on:?}");
        counts[on.len()] += 1;
        for &j in &on {
            assert!(row[j] > 0.0 && row[j] <= 1.0, "{}", row[j]);
        }
        for (k, &i) in on.iter().enumerate() {
            for &j in &on[k + 1..] {
                assert!(
                    allowed[i][j],
                    "{} with {}",
                    ch.blendshapes[i].name, ch.blendshapes[j].name
                );
            }
        }
    }
    assert_eq!(m["expression"]["active_counts"], serde_json::json!(counts));
    assert!(counts.iter().all(|&c| c > 250), "{counts:?}");
    // Visemes are drawn too.
    let vis = ch.index("viseme_aa").unwrap();
    assert!(w.chunks_exact(t).any(|r| r[vis] > 0.0));

    // A non-empty folder is kept without --force, replaced with it; no temp folder is left.
    let o = env.run(&[
        "synth",
        "--out",
        dir("a").to_str().unwrap(),
        "--samples",
        "10",
        "--pose",
        "default",
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--force"));
    assert_eq!(manifest(&dir("a"))["count"], 2000);
    let j = env.json(&[
        "synth",
        "--out",
        dir("a").to_str().unwrap(),
        "--samples",
        "10",
        "--pose",
        "default",
        "--force",
    ]);
    assert_eq!(j["samples"], 10);
    assert_eq!(manifest(&dir("a"))["count"], 10);
    let leftovers: Vec<String> = std::fs::read_dir(env.dir.path())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // Bad input: no samples, a broken character, a catalog without faces when poses must come from it.
    for (args, want) in [
        (vec!["--samples", "0"], "at least 1"),
        (
            vec!["--character", "/nonexistent.json"],
            "cannot read character file",
        ),
        (vec!["--pose", "catalog"], "no face records"),
        (vec!["--noise-nme=-1"], "NME"),
    ] {
        let mut a = vec!["synth", "--out", "/tmp/never-written"];
        a.extend(args);
        let o = env.run(&a);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(want), "{a:?}: {err}");
    }
    assert!(!Path::new("/tmp/never-written").exists());
}

/// Mean distance per point (template pixels) between two aligned shapes.
fn mean_dist(a: &[[f32; 2]], b: &[[f32; 2]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| ((p[0] - q[0]) as f64).hypot((p[1] - q[1]) as f64))
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn real_footage_poses_drive_synth_and_synthetic_landmarks_look_real() {
    let env = Env::new();
    let w = real("WolfgangLanger_Pexels.mp4");
    env.import_segment(w.to_str().unwrap(), "ana", "open", "7.0", "9.0");
    env.ok(&["decode", "--workers", "2", "--no-iris"]);
    let cat = facereel::catalog::Catalog::open(&env.db()).unwrap();
    let records: Vec<_> = cat
        .faces(1, 0, 10_000)
        .unwrap()
        .into_iter()
        .filter_map(|f| f.record)
        .collect();
    assert!(records.len() > 50, "{} faces", records.len());

    // Poses come from the catalog: its frames and their mean.
    let out = env.path("ds");
    env.ok(&[
        "synth",
        "--out",
        out.to_str().unwrap(),
        "--samples",
        "600",
        "--seed",
        "2",
    ]);
    let m = manifest(&out);
    assert_eq!(m["pose"]["kind"], "catalog");
    assert_eq!(m["pose"]["frames"], records.len());
    // The landmark noise is the face stage's frame-to-frame jitter on this
    // footage: measured (two seconds of a talking face), small beside the
    // 0.05 error against hand-placed points, and not zero (integer points).
    let noise = &m["noise"];
    let from = noise["from"].as_str().unwrap();
    assert!(from.starts_with("measured on the catalog"), "{from}");
    let nme = noise["nme"].as_f64().unwrap();
    assert!((0.002..0.03).contains(&nme), "measured NME {nme}");
    // It is what the library measures on the same records.
    let pts: Vec<i64> = cat
        .frames(1, 0, 10_000)
        .unwrap()
        .iter()
        .map(|f| f.src_pts)
        .collect();
    let faces = cat.faces(1, 0, 10_000).unwrap();
    let (mut runs, mut run) = (Vec::new(), Vec::new());
    for (i, f) in faces.iter().enumerate() {
        if i > 0 && pts[i] == pts[i - 1] {
            continue;
        }
        let bad =
            facereel::face::record::flags::POOR_FIT | facereel::face::record::flags::AT_BORDER;
        match f.record.as_ref().filter(|r| f.found && r.flags & bad == 0) {
            Some(r) => run.push(facereel::l2w::aligned_landmarks(r).unwrap()),
            None => runs.push(std::mem::take(&mut run)),
        }
    }
    runs.push(run);
    let mine = facereel::synth::jitter::measure(&runs).unwrap();
    assert!(
        (mine.noise.nme - nme).abs() < 1e-9,
        "{} vs {nme}",
        mine.noise.nme
    );
    // Asked for, a level is taken as given.
    let given = env.path("given");
    env.ok(&[
        "synth",
        "--out",
        given.to_str().unwrap(),
        "--samples",
        "10",
        "--noise-nme",
        "0.02",
    ]);
    let g = manifest(&given);
    assert_eq!(g["noise"]["nme"], 0.02);
    assert_eq!(g["noise"]["from"], "--noise-nme");
    let mean_yaw = records.iter().map(|r| r.pose.yaw as f64).sum::<f64>() / records.len() as f64;
    assert!((m["pose"]["mean_deg"][0].as_f64().unwrap() - mean_yaw).abs() < 1e-3);
    // The drawn poses are the catalog's, one record each.
    let poses = floats(&out.join("poses.f32"));
    for p in poses.chunks_exact(3).take(50) {
        assert!(
            records
                .iter()
                .any(|r| r.pose.yaw == p[0] && r.pose.pitch == p[1] && r.pose.roll == p[2]),
            "{p:?}"
        );
    }

    // Real aligned landmarks (the stored transform) against the neutral
    // character posed with each frame's own pose, without noise, aligned the same way.
    let g = Generator::new(
        Character::default_character().unwrap(),
        PoseSource::default_source(),
        Camera::default(),
        Noise {
            nme: 0.0,
            ..Noise::default()
        },
    )
    .unwrap();
    let tpl = g.template.points();
    let align = |img: &[[f32; 2]]| -> Vec<[f32; 2]> {
        let s = facereel::face::align::Similarity::fit(img, &tpl).unwrap();
        img.iter().map(|p| s.apply(*p).0).collect()
    };
    let n = g.character.blendshapes.len();
    let mut open_w = vec![0f32; n];
    open_w[g.character.index("jawOpen").unwrap()] = 1.0;
    open_w[g.character.index("mouthSmileLeft").unwrap()] = 1.0;
    open_w[g.character.index("mouthSmileRight").unwrap()] = 1.0;
    let neutral = g.character.pose(&vec![0.0; n]).unwrap();
    let open = g.character.pose(&open_w).unwrap();
    let (mut d_neutral, mut d_open) = (0.0, 0.0);
    for r in &records {
        let real: Vec<[f32; 2]> = r
            .landmarks
            .iter()
            .map(|p| r.transform.apply(*p).0)
            .collect();
        let put = [r.pose.yaw, r.pose.pitch, r.pose.roll];
        let put = [0, 1, 2].map(|k| (put[k] as f64 / g.pose_gain[k]) as f32);
        d_neutral += mean_dist(&real, &align(&g.project(&neutral, put, [0.0, 0.0, 800.0])));
        d_open += mean_dist(&real, &align(&g.project(&open, put, [0.0, 0.0, 800.0])));
    }
    let (d_neutral, d_open) = (
        d_neutral / records.len() as f64,
        d_open / records.len() as f64,
    );
    eprintln!("real vs synthetic neutral {d_neutral:.2} px, vs open smile {d_open:.2} px (mean per point, 128x128)");
    // A real talking face is within 3 px a point of the posed neutral character
    // (the template's face is 96 px wide), and clearly nearer it than an open smile.
    assert!(d_neutral < 3.0, "{d_neutral}");
    assert!(d_open > 1.5 * d_neutral, "{d_open} vs {d_neutral}");

    // Without identities the written set is the character's own face: its
    // mean shape is near the real frames' mean shape.
    let mean_of = |dir: &Path| -> Vec<[f32; 2]> {
        let lm = floats(&dir.join("landmarks.f32"));
        let k = (lm.len() / 136) as f32;
        let mut mean = vec![[0f32; 2]; 68];
        for s in lm.chunks_exact(136) {
            for i in 0..68 {
                mean[i][0] += s[2 * i] / k;
                mean[i][1] += s[2 * i + 1] / k;
            }
        }
        mean
    };
    let plain = env.path("ds-plain");
    env.ok(&[
        "synth",
        "--out",
        plain.to_str().unwrap(),
        "--samples",
        "600",
        "--seed",
        "2",
        "--identities",
        "off",
    ]);
    assert_eq!(manifest(&plain)["identity"]["kind"], "off");
    let mut real_mean = vec![[0f32; 2]; 68];
    for r in &records {
        for (i, p) in r.landmarks.iter().enumerate() {
            let q = r.transform.apply(*p).0;
            real_mean[i][0] += q[0] / records.len() as f32;
            real_mean[i][1] += q[1] / records.len() as f32;
        }
    }
    let d = mean_dist(&mean_of(&plain), &real_mean);
    eprintln!("mean synthetic shape vs mean real shape: {d:.2} px");
    assert!(d < 3.0, "{d}");
    // With identities (the default; spreads measured on this catalog's one
    // actor) the set is what the solvers give the network: real frames
    // minus the actor's neutral plus the character's. Its mean is near the
    // real frames' mean carried that way, nearer than the plain set is to
    // the raw real frames: the actor's own face shape is gone.
    let id = &m["identity"];
    assert_eq!(id["kind"], "drawn", "{id}");
    let from = id["spreads"]["from"].as_str().unwrap();
    assert!(
        from.starts_with("measured on the catalog: the neutrals of 1 actor"),
        "{from}"
    );
    let actor: Vec<[f32; 2]> =
        serde_json::from_value(env.json(&["actor", "neutral", "ana"])["points"].clone()).unwrap();
    let fitter = facereel::character::fit::Fitter::new(&g.character, &g.template).unwrap();
    let carried: Vec<[f32; 2]> = real_mean
        .iter()
        .zip(&actor)
        .zip(&fitter.neutral)
        .map(|((r, a), c)| [r[0] - a[0] + c.0[0], r[1] - a[1] + c.0[1]])
        .collect();
    let d_id = mean_dist(&mean_of(&out), &carried);
    eprintln!("with identities: mean synthetic input vs mean carried real frame: {d_id:.2} px");
    assert!(d_id < d, "{d_id} vs {d}");
    // Half the expressions come from the per-frame fit of this catalog's
    // faces (the default with faces); with --identities off and
    // --expressions paper the set is the paper's own.
    let measured = m["expression"]["measured"]["faces"].as_u64().unwrap();
    assert!(
        measured > 50 && measured as usize <= records.len(),
        "{measured}"
    );
    assert_eq!(
        manifest(&plain)["expression"]["measured"]["faces"].as_u64(),
        Some(measured)
    );
    // Asked for and absent: refused with what to do.
    let bare = Env::new();
    let o = bare.run(&[
        "synth",
        "--out",
        bare.path("y").to_str().unwrap(),
        "--samples",
        "10",
        "--pose",
        "default",
        "--expressions",
        "mixed",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--expressions paper"),
        "{err}"
    );
    let o = bare.run(&[
        "synth",
        "--out",
        bare.path("x").to_str().unwrap(),
        "--samples",
        "10",
        "--pose",
        "default",
        "--identities",
        "catalog",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("--identities default"),
        "{err}"
    );
}
